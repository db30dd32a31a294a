"""Full-space IPOPT design (optdisc.design.ipopt_full): stationarity and local optimality at
the answer, the unbounded-below trap without the stability certificate, the certificate's
algebra, failures, and agreement with scipy on a random plant."""

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.optimize as sopt

from optdisc.design import design, ipopt_full
from optdisc.design.ipopt_full import DEFAULT_IPOPT_OPTIONS, GRAD_RTOL, FullSpaceNLP
from optdisc.errors import ConfigError, ParameterValueError, SolverError, UnstableDesignError
from optdisc.fidelity import (
    STABILITY_MARGIN,
    cost,
    cost_and_gradient,
    is_stable,
    spectral_radius,
)
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

#: The paper's published coefficients, in our state order (paper[[1, 0, 3, 2]]): a stable
#: design at those rates that ours must not be worse than.
PAPER_BETA = {30.0: np.array([1.78325, 1.00791, 1.65778, 1.41291])[[1, 0, 3, 2]],
              25.0: np.array([1.75576, 0.91654, 1.66885, 1.42628])[[1, 0, 3, 2]]}


def solve(problem, beta0=None, **options):
    """The full-space solver through :func:`optdisc.design.design` (options checked there)."""
    return design(problem, "ipopt", beta0=beta0, **options)


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


def _random_stable_plant(rng, n, m):
    X = rng.standard_normal((n, n))
    Y = rng.standard_normal((n, n))
    A = -(X @ X.T) / n - 0.5 * np.eye(n) + 2.0 * (Y - Y.T) / np.sqrt(n)
    p = min(n, 2)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.zeros((p, m))


@pytest.mark.parametrize("steps,fs", [(2, 30.0), (2, 25.0), (1, 30.0), (1, 25.0)])
def test_rotor_answer_stable_stationary_and_locally_optimal(rotor, steps, fs):
    """At 30 and 25 Hz AB2 and two-step Euler are unstable (rho 1.024 / 1.0055 at 30 Hz), so
    the two-step cases also exercise the automatic stable start."""
    problem = make_problem(rotor, fs, steps)
    r = solve(problem)
    assert r.solver == "ipopt" and r.converged and r.stable
    assert spectral_radius(problem.phibar(r.beta)) < 1.0 - STABILITY_MARGIN
    # J as fidelity computes it (finish recomputes it; check against the one-solve cost)
    assert r.J == pytest.approx(cost(problem, r.beta), rel=1e-12)
    # Stationary: the solver accepts an answer when |grad|_inf <= GRAD_RTOL * J with the
    # same adjoint formula; recomputed here by fidelity.cost_and_gradient (10x margin for the
    # rounding of two fresh Lyapunov solves; J ~ 0.07-0.22 here).
    g = cost_and_gradient(problem, r.beta).gradient
    assert np.max(np.abs(g)) <= 10 * GRAD_RTOL * r.J
    # Locally optimal: J grows along +-h on every axis and along random directions. With a
    # gradient below 1e-7 J, h = 1e-3 (inf-norm of the step) and a Hessian whose smallest
    # eigenvalue is 0.14-0.46 J in these four cases (measured by central differences of the
    # adjoint gradient), the increase 0.5 h^2 lambda >= 7e-8 J dominates the first-order term
    # (<= 4e-10 J for 4 states) and the rounding of J (~1e-15 J).
    rng = np.random.default_rng(int(fs) * 10 + steps)
    dirs = np.vstack([np.eye(problem.n), -np.eye(problem.n),
                      rng.standard_normal((8, problem.n))])
    for d in dirs:
        d = 1e-3 * d / np.max(np.abs(d))
        assert cost(problem, r.beta + d) > r.J, d
    if steps == 2:  # not worse than the paper's own answer at these rates
        assert r.J <= cost(problem, PAPER_BETA[fs])


def test_trap_without_certificate_walks_into_instability(rotor):
    """One-step 30 Hz from the stable beta = 0.5 (rho 0.99967, J 2.94): the NLP without the
    certificate and without the box ends outside the stable set with an indefinite P and a
    hugely negative objective, which no stable design can have (P >= 0, M >= 0, const >= 0
    give J >= 0). Where it ends depends on IPOPT's path (and that on rounding: BLAS threads):
    at an unstable beta (spectral radius above 1), or at beta = 0 to 1e-18, where the
    simulator is the identity and its spectral radius is 1.0 exactly (marginal: not stable,
    P of order 1e15 and indefinite). Either is a point no stable design can be, which is what
    the test proves; it asserts it by the library's one definition of stable."""
    problem = make_problem(rotor, 30.0, 1)
    nlp = FullSpaceNLP(problem, certificate=False)
    solver = ca.nlpsol("trap", "ipopt", nlp.nlp,
                       {"ipopt": {**DEFAULT_IPOPT_OPTIONS, "max_iter": 500},
                        "print_time": False, "error_on_fail": False})
    st = nlp.start(np.full(4, 0.5))
    lbx, ubx, lbg, ubg = nlp.bounds(st["c"])
    sol = solver(x0=st["x0"], lam_g0=st["lam_g0"], p=st["p"], lbx=lbx, ubx=ubx, lbg=lbg,
                 ubg=ubg)
    beta, P, _ = nlp.split(sol["x"], st["p"])
    assert not is_stable(spectral_radius(problem.phibar(beta)))
    w = np.linalg.eigvalsh(P)
    assert w[0] < 0 < w[-1]
    assert float(np.sum(P * problem.M)) + problem.const < -1.0
    # the certificate excludes unstable designs: at AB2 at 30 Hz two-step (rho 1.024, a
    # well-conditioned Lyapunov operator) the certificate's equation has a unique solution S
    # and it is indefinite, so no R with R R^T = S exists: the point is infeasible
    two = make_problem(rotor, 30.0, 2)
    idx = ipopt_full.certificate_index(two, "block")
    F = two.phibar(np.full(4, 1.5))[np.ix_(idx, idx)]
    assert spectral_radius(F) > 1.0
    S = sla.solve_discrete_lyapunov(F, np.eye(idx.size))
    assert np.min(np.linalg.eigvalsh(0.5 * (S + S.T))) < 0
    # solve() never hands such a point back: without certificate and box it raises (IPOPT
    # does not even converge there); with the certificate the same single solve also fails
    # rather than return an unstable design; with the certificate and the default box it
    # finds the stable optimum.
    with pytest.raises((SolverError, UnstableDesignError)):
        solve(problem, 0.5, certificate=False, trust_radius=None, ipopt={"max_iter": 500})
    try:
        r = solve(problem, 0.5, trust_radius=None, ipopt={"max_iter": 500})
        assert r.stable
    except SolverError as exc:
        assert "return status" in str(exc)
    r = solve(problem, 0.5)
    assert r.stable and r.converged
    assert np.max(np.abs(cost_and_gradient(problem, r.beta).gradient)) <= 10 * GRAD_RTOL * r.J


def test_simulator_block_carries_every_beta_dependent_eigenvalue(rotor):
    """The default certificate covers only x_hat (and x_hat_prev): Phi_bar is block upper
    triangular, so its spectrum is the simulator block's plus a beta-independent stable rest."""
    for steps in (1, 2):
        problem = make_problem(rotor, 30.0, steps)
        idx = ipopt_full.certificate_index(problem, "block")
        assert idx.size == steps * problem.n
        rest = np.setdiff1d(np.arange(problem.size), idx)
        rng = np.random.default_rng(steps)
        for _ in range(3):
            F = problem.phibar(rng.uniform(0.5, 2.0, problem.n))
            assert not np.any(F[np.ix_(rest, idx)])
            ev = np.sort_complex(np.linalg.eigvals(F))
            parts = np.sort_complex(np.concatenate([np.linalg.eigvals(F[np.ix_(idx, idx)]),
                                                    np.linalg.eigvals(F[np.ix_(rest, rest)])]))
            assert np.allclose(ev, parts, atol=1e-9)
        assert spectral_radius(problem.Phi[np.ix_(rest, rest)]) < 1.0


def test_start_is_feasible_and_multipliers_are_exact(rotor):
    """The start: every constraint holds (Lyapunov solves), and with the multipliers from the
    adjoint L the Lagrangian is stationary in P and R (only the beta block of its gradient,
    the reduced gradient dJ/dbeta, is left)."""
    problem = make_problem(rotor, 35.0, 2)
    nlp = FullSpaceNLP(problem)
    st = nlp.start(np.full(4, 1.5))
    x, p = nlp.nlp["x"], nlp.nlp["p"]
    lam = ca.SX.sym("lam", nlp.nlp["g"].numel())
    lag = nlp.nlp["f"] + ca.dot(lam, nlp.nlp["g"])
    fun = ca.Function("kkt", [x, p, lam], [nlp.nlp["g"], ca.gradient(lag, x)])
    g, dl = (np.asarray(v).ravel() for v in fun(st["x0"], st["p"], st["lam_g0"]))
    # residual of the Lyapunov solves, rows scaled by 1/(d_i d_j) (entries of order one)
    assert np.max(np.abs(g)) <= 1e-9
    scale = st["p"][1]  # objective scale 1/J
    assert np.max(np.abs(dl[nlp.n_beta:])) <= 1e-8 * np.max(np.abs(st["lam_g0"]))
    grad = cost_and_gradient(problem, np.full(4, 1.5)).gradient
    np.testing.assert_allclose(dl[: nlp.n_beta] / scale, grad, rtol=1e-7,
                               atol=1e-10 * np.max(np.abs(grad)))
    # the certificate block: S = R R^T >= c I at the start (every Cholesky pivot >= sqrt c)
    _, _, R = nlp.split(st["x0"], st["p"])
    assert np.min(np.diag(R)) >= np.sqrt(st["c"]) * (1 - 1e-12)


def test_iteration_limit_returns_unconverged_last_iterate(rotor):
    # the caller's iteration limit is not a failure: IPOPT's last iterate comes back marked
    # not converged, its J recomputed by finish() (other IPOPT failures raise SolverError
    # naming the status: tests/test_design_ipopt.py::test_ipopt_failure_status_in_message)
    problem = make_problem(rotor, 35.0, 2)
    r = solve(problem, max_iter=2)
    assert not r.converged and r.stable and r.iterations == 2
    assert r.stop_reason == "iteration-limit" and "Maximum_Iterations_Exceeded" in r.stop_detail
    assert r.J == pytest.approx(cost(problem, r.beta), rel=1e-12)
    # the same limit through ipopt={...} counts as the caller's too
    r2 = solve(problem, ipopt={"max_iter": 2})
    assert not r2.converged
    np.testing.assert_array_equal(r2.beta, r.beta)


def test_bad_input(rotor):
    problem = make_problem(rotor, 30.0, 2)
    with pytest.raises(UnstableDesignError, match=r"spectral radius 1\.024"):
        solve(problem, beta0=[1.5] * 4)  # AB2 at 30 Hz
    with pytest.raises(ParameterValueError, match="unknown option.*tol"):
        solve(problem, tol=1e-3)
    with pytest.raises(ConfigError, match="certificate must be"):
        solve(problem, certificate="sometimes")
    with pytest.raises(ParameterValueError, match="trust_radius"):
        solve(problem, trust_radius=-1.0)
    with pytest.raises(ParameterValueError, match="IPOPT has no option 'bogus_option'"):
        solve(problem, beta0=PAPER_BETA[30.0], ipopt={"bogus_option": 1})


@pytest.mark.parametrize("seed,n,steps,fs", [(315, 3, 1, 20.0), (316, 3, 2, 20.0),
                                             (21, 2, 1, 50.0)])
def test_random_plant_matches_nelder_mead(seed, n, steps, fs):
    """Seeded random stable plants: scipy's Nelder-Mead on fidelity.cost (no derivatives, no
    NLP) from the same start reaches the same J to 1e-8 relative. (Measured on the 3-state
    cases: Nelder-Mead stops at its budget of 3000 evaluations with J within 1e-11 relative
    of IPOPT's and beta within 4e-6: J is flat to second order at the minimum, so beta is
    compared only to 1e-4.) The 2-state 50 Hz case has J = 6e-5 and ends by the stalled
    refinement rule (STALL_RTOL)."""
    rng = np.random.default_rng(seed)
    problem = make_problem(_random_stable_plant(rng, n, 1), fs, steps)
    r = solve(problem)
    assert r.stable and r.converged
    J0 = cost(problem, r.beta0)
    nm = sopt.minimize(lambda b: cost(problem, b) / J0, r.beta0, method="Nelder-Mead",
                       options={"xatol": 1e-9, "fatol": 1e-13, "maxfev": 3000})
    J_nm = nm.fun * J0
    assert abs(J_nm - r.J) <= 1e-8 * r.J, (J_nm, r.J)
    # IPOPT's answer is not worse, up to the rounding of J itself: for the 2-state 50 Hz case
    # J evaluated at betas 1e-12 apart scatters by up to 5e-10 relative (measured; P large,
    # J = tr(P M) small), and Nelder-Mead picks the low end of that scatter.
    assert r.J <= J_nm * (1 + 1e-9)
    np.testing.assert_allclose(nm.x, r.beta, atol=1e-4)


def test_full_certificate_agrees_on_a_small_plant():
    """The certificate on all of Phi_bar (the original form) gives the same answer as
    the simulator-block certificate where it is well conditioned (small random plant)."""
    rng = np.random.default_rng(2718)
    problem = make_problem(_random_stable_plant(rng, 2, 1), 20.0, 1)
    a = solve(problem)
    b = solve(problem, certificate="full")
    assert "certificate block" in a.stop_detail and "certificate full" in b.stop_detail
    assert a.stable and b.stable and a.converged and b.converged
    assert abs(a.J - b.J) <= 1e-9 * a.J


def test_solver_cache_reuses_and_releases():
    """A second design of the same problem reuses the built solver (same answer), and the
    cache does not keep a problem alive once the caller drops it."""
    import gc
    import weakref

    rng = np.random.default_rng(99)
    problem = make_problem(_random_stable_plant(rng, 2, 1), 20.0, 2)
    a = solve(problem)
    assert problem in ipopt_full._CACHE
    b = solve(problem)
    assert len(ipopt_full._CACHE[problem]) == 1
    np.testing.assert_array_equal(a.beta, b.beta)  # deterministic: same solver, same start
    gc.collect()  # first drop problems of earlier tests that were only waiting for the gc
    n_before = len(ipopt_full._CACHE)
    ref = weakref.ref(problem)
    del problem
    gc.collect()
    assert ref() is None and len(ipopt_full._CACHE) == n_before - 1
