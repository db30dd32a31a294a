"""The one discrete Lyapunov solver (optdisc.lyapunov): the shared-F solver of the exact
Hessian is the same doubling sum as the one of J, and stays accurate near rho = 1."""

import numpy as np
import pytest
import scipy.linalg as sla

from optdisc.errors import SolverError
from optdisc.loading import load_plant
from optdisc.lyapunov import DiscreteLyapunov, is_stable, solve_dlyap, spectral_radius
from optdisc.problem import make_problem


def _rel_residual(F, X, Q):
    return np.linalg.norm(F @ X @ F.T - X + Q) / np.linalg.norm(X)


@pytest.fixture(scope="module")
def near_one():
    """Two-mass drive at 1200 Hz, two-step AB2: rho = 0.99999, where the bilinear transform
    of scipy's solver loses digits (the case the doubling sum is used for)."""
    pr = make_problem(load_plant("two_mass"), 1200.0, 2)
    F = pr.phibar(np.full(pr.n, 1.5))
    rho = spectral_radius(F)
    assert 0.9999 < rho < 1.0 and is_stable(rho)
    return pr, F


def test_shared_solver_is_the_doubling_sum_of_J(near_one):
    pr, F = near_one
    lyap = DiscreteLyapunov(F)
    # the same operations as solve_dlyap, so the same bits, for any order of right-hand sides
    for Q in (pr.Z, pr.M, pr.Theta + pr.X0):
        assert np.array_equal(lyap.solve(Q), solve_dlyap(F, Q))
    assert np.array_equal(lyap.solve(pr.M, transpose=True), solve_dlyap(F.T, pr.M))


@pytest.mark.parametrize("transpose", [False, True])
def test_indefinite_right_hand_sides_near_rho_one(near_one, transpose):
    """The exact Hessian's right-hand sides are rank-2 and indefinite: the residual stays at
    round-off (relative 1e-13 allows a few hundred eps of a sum of ~20 products), and is no
    worse than that of scipy's bilinear-transform solver on the same equation."""
    _, F = near_one
    FF = F.T if transpose else F
    rng = np.random.default_rng(7)
    lyap = DiscreteLyapunov(F)
    for _ in range(3):
        a, b = rng.standard_normal((2, F.shape[0]))
        Q = np.outer(a, b) + np.outer(b, a)
        X = lyap.solve(Q, transpose=transpose)
        res = _rel_residual(FF, X, Q)
        assert res < 1e-13
        Xs = sla.solve_discrete_lyapunov(FF, Q)
        assert res <= _rel_residual(FF, Xs, Q)


def test_unstable_F_raises():
    """The sum of an unstable F overflows: a named error, not an infinite covariance."""
    with np.errstate(over="ignore", invalid="ignore"), \
            pytest.raises(SolverError, match="discrete Lyapunov solve"):
        DiscreteLyapunov(np.array([[1.01]])).solve(np.eye(1))


@pytest.mark.parametrize("transpose", [False, True])
def test_batched_solves_are_the_single_solves(near_one, transpose):
    """solve_many (the exact Hessian's n right-hand sides at once) does each right-hand
    side's own iteration: the same bits as one solve at a time."""
    _, F = near_one
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((2, 5, F.shape[0]))
    Qs = np.einsum("ki,kj->kij", a, b)
    Qs = Qs + np.swapaxes(Qs, 1, 2)
    lyap = DiscreteLyapunov(F)
    many = lyap.solve_many(Qs, transpose=transpose)
    assert np.array_equal(many, np.array([lyap.solve(Q, transpose=transpose) for Q in Qs]))


@pytest.mark.parametrize("direct", [True, False])
@pytest.mark.parametrize("rho_exact", [0.9, 0.9997])
def test_block_triangular_solver_against_the_whole_matrix_sum(rho_exact, direct, monkeypatch):
    """TriangularLyapunov (simulator block, then Sylvester, then the exact block) against
    DiscreteLyapunov on a random block upper triangular F whose exact block has a slow mode
    (rho_exact), rows of the two blocks interleaved as in Phi_bar: both equations, one and
    many right-hand sides (bottom blocks zero, as the exact Hessian's), and the bottom block
    passed in. The block equations (36, 42 and 49 unknowns) are solved directly, or, with
    KRONECKER_MAX_UNKNOWNS at 0, by doubling. Tolerance 1e-12 relative: the condition of
    these equations is about 1 / (1 - rho^2) <= 2e3 here, times eps."""
    import optdisc.lyapunov
    from optdisc.lyapunov import TriangularLyapunov

    if not direct:
        monkeypatch.setattr(optdisc.lyapunov, "KRONECKER_MAX_UNKNOWNS", 0)

    rng = np.random.default_rng(7)
    N, top = 13, np.array([0, 2, 3, 7, 8, 11])
    bottom = np.setdiff1d(np.arange(N), top)
    F = np.zeros((N, N))
    S = rng.normal(size=(top.size, top.size))
    F[np.ix_(top, top)] = 0.8 * S / spectral_radius(S)
    E = rng.normal(size=(bottom.size, bottom.size))
    E = 0.6 * E / spectral_radius(E)
    E[0, :], E[:, 0] = 0.0, 0.0
    E[0, 0] = rho_exact
    F[np.ix_(bottom, bottom)] = E
    F[np.ix_(top, bottom)] = rng.normal(size=(top.size, bottom.size))
    lower = DiscreteLyapunov(E)
    tri = TriangularLyapunov(F, top, bottom, lower)
    whole = DiscreteLyapunov(F)
    Q = rng.normal(size=(N, N))
    Q = Q @ Q.T
    for transpose in (False, True):
        X0, X1 = whole.solve(Q, transpose=transpose), tri.solve(Q, transpose=transpose)
        assert np.max(np.abs(X1 - X0)) <= 1e-12 * np.max(np.abs(X0))
        Ft = F.T if transpose else F
        assert _rel_residual(Ft, X1, Q) < 1e-13
    Xb = lower.solve(Q[np.ix_(bottom, bottom)])
    assert np.array_equal(tri.solve(Q, bottom=Xb), tri.solve(Q))
    Qs = rng.normal(size=(3, N, N))
    Qs = Qs + np.swapaxes(Qs, 1, 2)
    Qs[:, bottom[:, None], bottom[None, :]] = 0.0
    X0, X1 = whole.solve_many(Qs), tri.solve_many(Qs)
    assert np.max(np.abs(X1 - X0)) <= 1e-12 * np.max(np.abs(X0))
    assert (tri._tt.lu is not None) == direct


def test_design_path_block_solve_on_a_large_plant():
    """At an augmented size above BLOCK_SOLVE_MIN_SIZE the design path (J, gradient, exact
    Hessian) splits; it matches the whole-matrix sum and evaluate's J to 1e-11 relative."""
    import control

    from optdisc.design.ipopt_reduced import exact_hessian
    from optdisc.design.start import stable_start
    from optdisc.fidelity import BLOCK_SOLVE_MIN_SIZE, adjoint_state, cost_and_gradient, evaluate
    from optdisc.lyapunov import TriangularLyapunov

    rng = np.random.default_rng(3)
    n = 42
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    pr = make_problem(control.ss(A, rng.normal(size=(n, 1)), rng.normal(size=(1, n)),
                                 np.zeros((1, 1))), 20.0, 2)
    assert pr.size >= BLOCK_SOLVE_MIN_SIZE
    b = stable_start(pr).beta
    st = adjoint_state(pr, b)
    assert isinstance(st.lyapunov, TriangularLyapunov)
    s = cost_and_gradient(pr, b, state=st)
    ec = pr.error_coordinates
    whole = DiscreteLyapunov(st.F)
    P, L = whole.solve(ec.Z), whole.solve(ec.M, transpose=True)
    assert np.max(np.abs(st.P - P)) <= 1e-11 * np.max(np.abs(P))
    assert np.max(np.abs(st.L - L)) <= 1e-11 * np.max(np.abs(L))
    assert s.J == pytest.approx(evaluate(pr, b).J, rel=1e-11)
    H, _ = exact_hessian(pr, b, state=st)
    # one direction of the Hessian against central differences of the adjoint gradient
    # (h = 1e-5: truncation ~ h^2, rounding ~ eps |g| / h, both below 1e-6 of |H d|)
    d = rng.normal(size=b.size)
    d /= np.linalg.norm(d)
    h = 1e-5
    fd = (cost_and_gradient(pr, b + h * d).gradient
          - cost_and_gradient(pr, b - h * d).gradient) / (2 * h)
    assert np.max(np.abs(H @ d - fd)) <= 1e-6 * np.max(np.abs(H @ d))


@pytest.mark.parametrize("n", [3, 17, 155])
def test_psd_guard_decides_as_the_eigenvalues_do(n):
    """The covariance guard's PSD test (a shifted Cholesky, eigenvalues when it fails) passes
    a matrix whose smallest eigenvalue is -0.9 of the tolerance -1e3 N eps top and refuses
    one at -1.1 (top: the largest entry's magnitude); PSD and singular matrices pass."""
    from optdisc.errors import NumericalAccuracyError
    from optdisc.fidelity import _psd, check_accuracy

    rng = np.random.default_rng(n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    w = rng.uniform(0.1, 1.0, n)
    w[0] = 0.0
    X = (Q * w) @ Q.T
    top = float(np.max(np.abs(X)))
    tau = 1e3 * n * np.finfo(float).eps * top
    assert _psd(X, top)  # singular PSD
    for factor, ok in ((0.9, True), (1.1, False)):
        Xs = X - factor * tau * np.outer(Q[:, 0], Q[:, 0])
        Xs = 0.5 * (Xs + Xs.T)
        assert _psd(Xs, float(np.max(np.abs(Xs)))) is ok
    F = np.zeros((n, n))  # X = Q solves X = F X F^T + Q
    bad = X - 1.1 * tau * np.outer(Q[:, 0], Q[:, 0])
    bad = 0.5 * (bad + bad.T)
    with pytest.raises(NumericalAccuracyError, match="not symmetric positive semidefinite"):
        check_accuracy(F, bad, bad, "X")
    check_accuracy(F, X, X, "X")
