"""Closed forms and invariants of the fidelity measure: stability limits of Euler and the
two-step family on x' = -a x, an exact J for a scalar one-step case, Lyapunov residuals,
J >= 0, M symmetric PSD, the unstable answer, and the fast numerical kernels (doubling
Lyapunov solve, numpy expm) against reference implementations."""

from dataclasses import replace

import control
import numpy as np
import pytest
import scipy.linalg as sla

from optdisc.fidelity import (
    STABILITY_MARGIN,
    cost,
    evaluate,
    solve_dlyap,
    spectral_radius,
)
from optdisc.model.loading import load_plant
from optdisc.numerics.integrals import expm
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment, butterworth


def _scalar(a, b=1.0, c=1.0, d=0.0):
    return control.ss([[-a]], [[b]], [[c]], [[d]])


# -- the paper's rotor figures ------------------------------------------------------------

def test_rotor_ab2_stable_at_35hz_unstable_at_30hz():
    plant = load_plant("rotor")
    b = np.full(4, 1.5)
    f35 = evaluate(make_problem(plant, 35.0, 2), b)
    assert f35.stable and 0.999 < f35.spectral_radius < 1.0
    assert f35.J > 0 and np.isfinite(f35.J)
    p30 = make_problem(plant, 30.0, 2)
    f30 = evaluate(p30, b)
    assert not f30.stable and f30.spectral_radius > 1.0
    assert f30.J is None and f30.e_t2 is None and f30.e_ss2 is None
    assert cost(p30, b) == float("inf")


# -- stability limits on x' = -a x -------------------------------------------------------

def _critical_fs(problem_at, beta, lo, hi):
    """Bisect on fs for spectral radius of Phi_bar = 1 (stable above, unstable below)."""
    def rho(fs):
        return spectral_radius(problem_at(fs).phibar(beta))
    assert rho(lo) > 1 > rho(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if rho(mid) > 1:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


def _two_step_h_limit(beta):
    """x_{k+1} = x_k + h [beta (-x_k) + (1 - beta)(-x_{k-1})], h = a dt, has characteristic
    polynomial z^2 - (1 - beta h) z + (1 - beta) h. Jury's conditions for z^2 + a1 z + a0:
    1 + a1 + a0 = h > 0 (always), 1 - a1 + a0 = 2 + (1 - 2 beta) h > 0, |a0| = |1 - beta| h < 1.
    So h < 2 / (2 beta - 1) (beta > 1/2) and h < 1 / |1 - beta| (beta != 1). AB2 (1.5): h < 1."""
    limits = []
    if beta > 0.5:
        limits.append(2.0 / (2.0 * beta - 1.0))
    if beta != 1.0:
        limits.append(1.0 / abs(1.0 - beta))
    return min(limits)


@pytest.mark.parametrize("a", [3.0, 50.0])
@pytest.mark.parametrize("beta", [1.0, 0.6, 1.3])
def test_euler_stability_limit(a, beta):
    """One step: x_{k+1} = (1 - beta a dt) x_k, stable iff beta a dt < 2, i.e. fs > beta a / 2.
    (The prefilter and input model blocks of Phi_bar are exp(A dt) of stable systems, and
    Phi_bar is block triangular, so they do not move the limit.)"""
    sys = _scalar(a)
    env = Environment(input_pole=-0.5)
    fs_c = _critical_fs(lambda fs: make_problem(sys, fs, 1, env), np.array([beta]),
                        0.2 * beta * a, 5.0 * beta * a)
    # the crossing is transversal (rho - 1 ~ 2 (fs_c - fs)/fs_c), so bisection to 1e-13
    # pins fs_c to ~1e-12; 1e-9 allows for round-off in the eigenvalues
    assert fs_c == pytest.approx(beta * a / 2.0, rel=1e-9)


@pytest.mark.parametrize("a", [2.0, 40.0])
@pytest.mark.parametrize("beta", [1.5, 1.25, 1.0, 3.0, 0.2])
def test_two_step_stability_limit(a, beta):
    """Two-step family: fs_c = a / h_c with h_c from Jury's conditions (derived in
    _two_step_h_limit); beta = 0.2 exercises the complex-pair limit |a0| = 1, the others the
    real root crossing z = -1."""
    sys = _scalar(a)
    env = Environment(input_pole=-0.5, prefilter_order=1)
    h_c = _two_step_h_limit(beta)
    fs_c = _critical_fs(lambda fs: make_problem(sys, fs, 2, env), np.array([beta]),
                        0.3 * a / h_c, 3.0 * a / h_c)
    assert fs_c == pytest.approx(a / h_c, rel=1e-9)


def test_unstable_beta_is_reported_unstable_not_raised():
    sys = _scalar(10.0)
    p = make_problem(sys, 10.0, 1, Environment(input_pole=-1.0))  # a dt = 1
    assert evaluate(p, [1.9]).stable  # |1 - 1.9| < 1
    f = evaluate(p, [2.1])  # |1 - 2.1| > 1
    assert not f.stable and f.J is None
    assert f.spectral_radius == pytest.approx(1.1, rel=1e-12)
    assert cost(p, [2.1]) == float("inf")
    # exactly on the boundary (rho = 1 within STABILITY_MARGIN) counts as unstable
    assert not evaluate(p, [2.0]).stable
    assert STABILITY_MARGIN > 0


# -- exact J of a scalar one-step case ------------------------------------------------------

def _closed_form_e_t2(a, b, c, d, p, beta, dt):
    """Scalar plant x' = -a x + b u, y = c x + d u; input u = x_u, x_u' = p x_u, x_u(0) = 1
    (X0 "input": unit variance on x_u); no prefilter (u_f,k = u(t_k)); one-step formula
    x_hat_{k+1} = r x_hat_k + g q^k with r = 1 - beta a dt, g = beta b dt, q = exp(p dt),
    x_hat_0 = 0; zero-order hold y_hat = c x_hat_k + d u(t_k).

    Then u(t_k + tau) = q^k e^{p tau}, x(t_k + tau) = k_x (q^k e^{p tau} - s^k e^{-a tau}) with
    k_x = b / (p + a), s = exp(-a dt), and x_hat_k = g (q^k - r^k) / (q - r). The error on frame
    k is a sum of terms w_i rho_i^k exp(lambda_i tau), so
    e_t2 = sum_ij w_i w_j / (1 - rho_i rho_j) * int_0^dt exp((lambda_i + lambda_j) tau) dtau.
    """
    q, s, r, g = np.exp(p * dt), np.exp(-a * dt), 1 - beta * a * dt, beta * b * dt
    kx = b / (p + a)
    terms = [  # (weight, ratio per frame, exponent in tau)
        (c * kx + d, q, p),  # c x + d u, the q^k e^{p tau} part
        (-c * kx, s, -a),  # c x, the free plant response
        (-c * g / (q - r) - d, q, 0.0),  # -(c x_hat_k + d u_k), q^k part
        (c * g / (q - r), r, 0.0),  # -(c x_hat_k), r^k part
    ]
    total = 0.0
    for wi, ri, li in terms:
        for wj, rj, lj in terms:
            lam = li + lj
            integral = dt if lam == 0 else np.expm1(lam * dt) / lam
            total += wi * wj / (1.0 - ri * rj) * integral
    return total


@pytest.mark.parametrize(
    "a,b,c,d,p,beta,fs",
    [(3.0, 2.0, 1.5, 0.0, -1.0, 1.0, 10.0),
     (3.0, 2.0, 1.5, 0.4, -1.0, 0.8, 10.0),
     (20.0, -1.0, 0.7, 0.0, -0.01, 1.2, 25.0),  # the paper's slow input pole
     (0.5, 1.0, 1.0, -0.3, -4.0, 1.5, 3.0)])
def test_scalar_one_step_J_closed_form(a, b, c, d, p, beta, fs):
    sys = _scalar(a, b, c, d)
    env = Environment(prefilter_order=0, input_pole=p, hold="zoh")
    problem = make_problem(sys, fs, 1, env)
    fid = evaluate(problem, [beta])
    exact = _closed_form_e_t2(a, b, c, d, p, beta, 1.0 / fs)
    # both are exact formulas evaluated in double precision; the closed form sums 16 terms
    # with cancellation of at most a few digits, the library a doubling sum (~1e-13)
    assert fid.e_t2 == pytest.approx(exact, rel=1e-9)
    assert fid.J == pytest.approx(exact, rel=1e-9)


# -- invariants ----------------------------------------------------------------------------

INVARIANT_CASES = [
    ("rotor", 35.0, 2, 1.5, Environment()),
    ("rotor", 40.0, 2, [1.3, 1.6, 1.2, 1.45],
     Environment(alpha=0.3, input_noise=0.2, prefilter_noise=1e-4, discretization_noise=1e-6,
                 hold="foh")),
    ("rotor", 40.0, 2, 1.3, Environment(hold="extrapolate", initial_covariance="sphere")),
    ("rotor", 60.0, 1, 0.9, Environment(alpha=0.0, input_noise=1.0, prefilter_order=0)),
    ("pendulum", 20.0, 2, 1.5, Environment(alpha=0.5, input_noise=0.5, hold="foh")),
    ("two_mass", 1500.0, 2, 1.5, Environment(input_pole=-5.0, initial_covariance="sphere")),
]


@pytest.mark.parametrize("case", INVARIANT_CASES)
def test_invariants(case):
    model, fs, steps, beta, env = case
    problem = make_problem(load_plant(model), fs, steps, env)
    b = problem.check_beta(beta)
    F = problem.phibar(b)
    fid = evaluate(problem, b)
    assert fid.stable
    assert fid.J >= 0 and fid.e_t2 >= 0 and fid.e_ss2 >= 0
    assert cost(problem, b) == pytest.approx(fid.J, rel=1e-10)
    # M symmetric PSD (it is an integral of Cbar^T Cbar): eigenvalues >= -round-off
    M = problem.M
    assert np.array_equal(M, M.T)
    assert np.min(np.linalg.eigvalsh(M)) >= -1e-12 * np.max(np.abs(M))
    for Q in (problem.Z, problem.Theta, problem.X0):
        assert np.allclose(Q, Q.T, rtol=0, atol=1e-15 * max(1.0, np.max(np.abs(Q))))
        assert np.min(np.linalg.eigvalsh(Q)) >= -1e-12 * max(1.0, np.max(np.abs(Q)))
    # Lyapunov residual of Eq. (46), relative to the solution
    P = solve_dlyap(F, problem.Z)
    assert np.max(np.abs(F @ P @ F.T - P + problem.Z)) <= 1e-12 * np.max(np.abs(P))
    assert np.min(np.linalg.eigvalsh(P)) >= -1e-10 * np.max(np.abs(P))
    # J is affine in alpha at fixed fs and beta (Eq. 4)
    if env.alpha not in (0.0, 1.0):
        f0 = evaluate(make_problem(load_plant(model), fs, steps, replace(env, alpha=0.0)), b)
        f1 = evaluate(make_problem(load_plant(model), fs, steps, replace(env, alpha=1.0)), b)
        assert f0.e_ss2 == pytest.approx(fid.e_ss2, rel=1e-10)
        assert f1.e_t2 == pytest.approx(fid.e_t2, rel=1e-10)


# -- numerical kernels ---------------------------------------------------------------------

def _kron_refined(F, Q):
    """Reference Lyapunov solve: (I - F kron F) vec X = vec Q by LU, plus one step of
    iterative refinement on the residual."""
    n = F.shape[0]
    K = np.eye(n * n) - np.kron(F, F)
    lu = sla.lu_factor(K)
    X = sla.lu_solve(lu, Q.reshape(-1)).reshape(n, n)
    R = F @ X @ F.T - X + Q
    X = X + sla.lu_solve(lu, R.reshape(-1)).reshape(n, n)
    return 0.5 * (X + X.T)


@pytest.mark.parametrize("model,fs,beta", [("rotor", 35.0, 1.5), ("rotor", 50.0, 1.2),
                                            ("pendulum", 20.0, 1.5)])
def test_solve_dlyap_matches_kron_reference(model, fs, beta):
    problem = make_problem(load_plant(model), fs, 2, Environment(initial_covariance="sphere"))
    F = problem.phibar(np.full(problem.n, beta))
    for Fm, Q in ((F, problem.Z), (F.T, problem.M)):
        X = solve_dlyap(Fm, Q)
        ref = _kron_refined(Fm, Q)
        # both are accurate to round-off of the sum (~1e-13 relative measured); the issue
        # asks for 1e-10
        assert np.max(np.abs(X - ref)) <= 1e-10 * np.max(np.abs(ref))


def test_solve_dlyap_matches_scipy_on_well_conditioned_random():
    rng = np.random.default_rng(7)
    for n in (1, 3, 8, 17, 25):
        F = rng.normal(size=(n, n))
        F *= 0.9 / spectral_radius(F)
        G = rng.normal(size=(n, n))
        Q = G @ G.T
        X = solve_dlyap(F, Q)
        ref = sla.solve_discrete_lyapunov(F, Q)
        assert np.max(np.abs(X - ref)) <= 1e-10 * np.max(np.abs(ref))
    assert solve_dlyap(np.zeros((0, 0)), np.zeros((0, 0))).shape == (0, 0)


def test_solve_dlyap_converges_in_every_entry():
    """A large fast block beside a small slowly decaying one: the doubling sum must not stop
    when only the large entries have converged (exact: q / (1 - f^2) per diagonal entry)."""
    f = np.array([0.5, 0.9999, -0.99])
    q = np.array([1e12, 1e-6, 3.0])
    X = solve_dlyap(np.diag(f), np.diag(q))
    # the slow entry sums ~1e4 effective terms: round-off ~1e-13 relative
    np.testing.assert_allclose(np.diag(X), q / (1 - f**2), rtol=1e-11)
    assert np.count_nonzero(X - np.diag(np.diag(X))) == 0


def test_expm_matches_scipy():
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 14, 36):
        for scale in (1e-4, 0.05, 0.5, 2.0, 8.0, 60.0):
            A = rng.normal(size=(n, n)) * scale / np.sqrt(n)
            ref = sla.expm(A)
            # relative to the norm: scaling and squaring is accurate to ~ cond * eps
            assert np.max(np.abs(expm(A) - ref)) <= 1e-12 * np.max(np.abs(ref)), (n, scale)
    problem = make_problem(load_plant("rotor"), 35.0, 2)
    ref = sla.expm(problem.Abar * problem.dt)
    assert np.max(np.abs(problem.Phi_c - ref)) <= 1e-12 * np.max(np.abs(ref))


@pytest.mark.parametrize("order", [1, 2, 3, 5])
def test_butterworth_prefilter_magnitude(order):
    """The default prefilter: |H(j w)|^2 = 1 / (1 + (w / w_c)^(2 order)), w_c = 2 pi f_c."""
    fc = 35.0
    f = butterworth(order, fc, 2)
    w = 2 * np.pi * fc * np.array([0.1, 0.5, 1.0, 2.0, 7.0])
    expected = 1.0 / np.sqrt(1.0 + (w / (2 * np.pi * fc)) ** (2 * order))
    eye = np.eye(f.n)
    for k, wk in enumerate(w):
        H = f.C @ np.linalg.solve(1j * wk * eye - f.A, f.B) + f.D  # 2 x 2, diagonal
        np.testing.assert_allclose(np.abs(np.diag(H)), expected[k], rtol=1e-9)
        assert np.max(np.abs(H - np.diag(np.diag(H)))) == 0  # one filter per channel
    assert np.max(np.linalg.eigvals(f.A).real) < 0
