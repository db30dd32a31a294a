"""dJ/dbeta (adjoint, Eq. 62-63) and the Eq. (65) matrix against central differences and
CasADi automatic differentiation of an independently written J(beta)."""

import casadi as ca
import control
import numpy as np
import pytest

from optdisc.errors import UnstableDesignError
from optdisc.fidelity import (
    adjoint_state,
    cost,
    cost_and_gradient,
    newton_matrix,
    value_and_gradient,
)
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment

CASES = [
    # (id, model, fs, steps, beta, env)
    ("rotor-ab2-35Hz", "rotor", 35.0, 2, [1.5, 1.5, 1.5, 1.5], Environment()),
    ("rotor-2step-noise-foh", "rotor", 40.0, 2, [1.3, 1.6, 1.2, 1.45],
     Environment(alpha=0.4, input_noise=0.3, discretization_noise=1e-6, input_pole=-2.0,
                 hold="foh")),
    ("rotor-1step-sphere", "rotor", 60.0, 1, [0.9, 1.0, 1.1, 0.95],
     Environment(input_pole=-2.0, initial_covariance="sphere", prefilter_order=1)),
    ("pendulum-2step-extrapolate", "pendulum", 20.0, 2, [1.4, 1.3],
     Environment(alpha=0.7, input_noise=0.5, hold="extrapolate", input_pole=-1.0)),
    ("two_mass-ab2", "two_mass", 1500.0, 2, [1.5, 1.4, 1.45, 1.5],
     Environment(input_pole=-5.0, prefilter_order=1)),
]


@pytest.fixture(scope="module")
def problems():
    out = {}
    for cid, model, fs, steps, beta, env in CASES:
        out[cid] = (make_problem(load_plant(model), fs, steps, env), np.asarray(beta, float))
    return out


def _casadi_J(problem):
    """J(beta) built symbolically: Phi_bar(beta) = Phi + Pi diag(beta) N as an MX expression,
    the Lyapunov equation solved as the linear system (I - F kron F) vec P = vec Z (column-major
    vec, so vec(F P F^T) = (F kron F) vec P), then tr(P M) + const."""
    n, N = problem.n, problem.size
    b = ca.MX.sym("beta", n)
    F = ca.DM(problem.Phi) + ca.mtimes(ca.DM(problem.Pi), ca.mtimes(ca.diag(b), ca.DM(problem.N)))
    K = ca.DM.eye(N * N) - ca.kron(F, F)
    P = ca.reshape(ca.solve(K, ca.vec(ca.DM(problem.Z)), "lapacklu"), N, N)
    J = ca.trace(ca.mtimes(P, ca.DM(problem.M))) + problem.const
    return b, F, J


@pytest.mark.parametrize("cid", [c[0] for c in CASES])
def test_value_and_gradient_is_cost_and_gradient(cid, problems):
    """The design iterations' J and gradient (no paper-coordinate matrices) are those of
    cost_and_gradient, bit for bit, from one adjoint state."""
    problem, beta = problems[cid]
    st = adjoint_state(problem, beta)
    J, g = value_and_gradient(problem, st)
    s = cost_and_gradient(problem, beta, state=st)
    assert J == s.J and np.array_equal(g, s.gradient)


@pytest.mark.parametrize("cid", [c[0] for c in CASES])
def test_gradient_matches_central_differences(cid, problems):
    problem, beta = problems[cid]
    s = cost_and_gradient(problem, beta)
    assert s.J == pytest.approx(cost(problem, beta), rel=1e-12)
    # central differences with h = 1e-5 per coefficient: truncation ~ h^2 |J'''| / 6 and
    # round-off ~ eps |J| / h. J is a smooth rational function of beta whose third derivative
    # is of the size of its first few (a few x |J| on these cases), so both are ~1e-10 |J|, and
    # 1e-6 relative to the gradient's largest entry leaves a wide margin while still catching a
    # wrong term (a missing factor or a dropped B would be O(1) off).
    h = 1e-5
    fd = np.empty(problem.n)
    for i in range(problem.n):
        e = np.zeros(problem.n)
        e[i] = h
        fd[i] = (cost(problem, beta + e) - cost(problem, beta - e)) / (2 * h)
    scale = np.max(np.abs(fd))
    assert scale > 0
    assert np.max(np.abs(s.gradient - fd)) <= 1e-6 * scale, (s.gradient, fd)


@pytest.mark.parametrize("cid", ["rotor-ab2-35Hz", "rotor-2step-noise-foh",
                                 "pendulum-2step-extrapolate", "rotor-1step-sphere"])
def test_gradient_and_eq65_match_casadi(cid, problems):
    problem, beta = problems[cid]
    s = cost_and_gradient(problem, beta)
    b, F, J = _casadi_J(problem)
    fun = ca.Function("J", [b], [J, ca.gradient(J, b)])
    J_ad, g_ad = (np.asarray(v).ravel() for v in fun(beta))
    # the kron system I - F kron F is badly conditioned (cond ~1e20 at rotor AB2 35 Hz, where
    # rho = 0.9997); solved by LAPACK's pivoted LU it agrees with the doubling sum to ~5e-10 on J
    # (the doubling sum agrees with a 40-digit mpmath sum to 1e-13). CasADi's default symbolic
    # solver of MX systems loses another two digits there, hence lapacklu.
    assert s.J == pytest.approx(float(J_ad[0]), rel=1e-8)
    assert np.max(np.abs(s.gradient - g_ad)) <= 1e-7 * np.max(np.abs(g_ad))

    # Eq. (65): Hessian of the Lagrangian (59) in beta with P and L held at their values
    P, L = ca.DM(s.P), ca.DM(s.L)
    Z = ca.DM(problem.Z)
    lag = ca.trace(ca.mtimes(P, ca.DM(problem.M))) + ca.trace(
        ca.mtimes(ca.mtimes(ca.mtimes(F, P), F.T) - P + Z, L.T)
    )
    H_ad = np.asarray(ca.Function("H", [b], [ca.hessian(lag, b)[0]])(beta))
    # the Lagrangian is quadratic in beta, so AD gives the exact matrix; the only error is
    # round-off in forming the products
    assert np.max(np.abs(s.hessian - H_ad)) <= 1e-10 * np.max(np.abs(H_ad))
    np.testing.assert_allclose(newton_matrix(problem, beta), s.hessian, rtol=0, atol=0)


def test_adjoint_lyapunov_residuals(problems):
    for problem, beta in problems.values():
        s = cost_and_gradient(problem, beta)
        F = problem.phibar(beta)
        # residuals relative to the size of the solution (doubling sum: round-off level)
        rP = np.max(np.abs(F @ s.P @ F.T - s.P + problem.Z))
        rL = np.max(np.abs(F.T @ s.L @ F - s.L + problem.M))
        assert rP <= 1e-12 * np.max(np.abs(s.P))
        assert rL <= 1e-12 * np.max(np.abs(s.L))
        # the Lagrangian is stationary in L and P: L = sum F^T^k M F^k is PSD (M is), and so
        # is P; J = tr(P M) = tr(L Z) (the dual form) to round-off
        assert np.sum(s.L * problem.Z) + problem.const == pytest.approx(s.J, rel=1e-10)
        assert np.min(np.linalg.eigvalsh(s.L)) >= -1e-10 * np.max(np.abs(s.L))
        # the Eq. (65) matrix is symmetric PSD (Hadamard product of two PSD matrices, Schur)
        H = s.hessian
        # (symmetric up to the round-off of the two matrix products N P N^T)
        assert np.allclose(H, H.T, rtol=0, atol=1e-12 * np.max(np.abs(H)))
        assert np.min(np.linalg.eigvalsh(H)) >= -1e-10 * np.max(np.abs(H))


def test_gradient_on_unstable_beta_raises():
    problem = make_problem(load_plant("rotor"), 30.0, 2)
    with pytest.raises(UnstableDesignError, match="unstable discretization"):
        cost_and_gradient(problem, np.full(4, 1.5))


def test_gradient_of_scalar_closed_form():
    """Scalar Euler plant without prefilter: the adjoint gradient against a 4th-order
    central difference (error O(h^4) ~ 1e-12 relative at h = 1e-3, round-off ~ 1e-13/h)."""
    sys = control.ss([[-3.0]], [[2.0]], [[1.5]], [[0.0]])
    problem = make_problem(sys, 10.0, 1, Environment(prefilter_order=0, input_pole=-1.0))
    beta = np.array([0.8])
    g = cost_and_gradient(problem, beta).gradient[0]
    h = 1e-3
    f = [cost(problem, beta + k * h) for k in (-2, -1, 1, 2)]
    fd4 = (f[0] - 8 * f[1] + 8 * f[2] - f[3]) / (12 * h)
    assert g == pytest.approx(fd4, rel=1e-8)


@pytest.mark.parametrize("family,fs,seed", [("two-step", 25.0, 0), ("2-step-order0", 25.0, 1),
                                            ("3-step-order0-full", 40.0, 2),
                                            ("4-step-order1", 60.0, 3)])
def test_simulator_radius_derivatives_match_differences(family, fs, seed):
    """The margin constraint's gradient and Hessian (eigenvalue perturbation through the
    reduced resolvent) against central differences of the radius itself: first differences
    for the gradient (h = 1e-6: truncation ~ h^2 times the third derivative, ~1e-11;
    rounding eps / h ~ 2e-10), second differences for the Hessian at h = 1e-3 and h / 2,
    Richardson-extrapolated (truncation O(h^4), rounding eps / h^2 ~ 1e-9), at a classical
    member (whose spurious roots at 0 are multiple: the case an eigenvector-basis formula
    gets wrong) and at a perturbed point."""
    from optdisc.design.start import resolve_start
    from optdisc.families.registry import get_family
    from optdisc.fidelity import simulator_radius_derivatives, simulator_spectral_radius

    pr = make_problem(load_plant("rotor"), fs, get_family(family))
    rng = np.random.default_rng(seed)
    b_start = resolve_start(pr, None).beta
    for b in (b_start, b_start + 0.02 * rng.normal(size=b_start.size)):
        rho, g, H = simulator_radius_derivatives(pr, b)

        def f(x):
            return simulator_spectral_radius(pr, pr.phibar(x))

        assert rho == pytest.approx(f(b), rel=1e-14)
        E = np.eye(b.size)
        h = 1e-6
        fd = np.array([(f(b + h * e) - f(b - h * e)) / (2 * h) for e in E])
        assert np.max(np.abs(g - fd)) <= 1e-8 * (1 + np.max(np.abs(g)))

        def second(x, h):
            units = np.eye(x.size)
            return np.array([[(f(x + h * ei + h * ej) - f(x + h * ei - h * ej)
                               - f(x - h * ei + h * ej) + f(x - h * ei - h * ej)) / (4 * h * h)
                              for ej in units] for ei in units])

        H2 = (4.0 * second(b, 5e-4) - second(b, 1e-3)) / 3.0
        assert np.max(np.abs(H - H2)) <= 1e-6 * (1 + np.max(np.abs(H)))
