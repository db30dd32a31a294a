"""The one discrete Lyapunov solver (optdisc.numerics.lyapunov): the shared-F solver of the exact
Hessian is the same doubling sum as the one of J, and stays accurate near rho = 1."""

import numpy as np
import pytest
import scipy.linalg as sla

from optdisc.errors import SolverError
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import DiscreteLyapunov, is_stable, solve_dlyap, spectral_radius
from optdisc.problem.augmented import make_problem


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


def test_spectral_radius_by_lapack_is_numpys():
    """spectral_radius calls LAPACK's dgeev directly for finite real matrices: the same radius
    as numpy's eigenvalues to rounding (seeded random matrices, sizes 1-40, including
    defective and complex-pair cases), and non-finite input is a ParameterValueError naming
    the entry."""
    rng = np.random.default_rng(11)
    cases = [rng.standard_normal((n, n)) for n in (1, 2, 3, 8, 17, 40)]
    cases += [np.array([[0.9, 1.0], [0.0, 0.9]]), np.array([[0.0, -1.0], [1.0, 0.0]]),
              np.zeros((3, 3)), np.asfortranarray(rng.standard_normal((9, 9)))]
    for F in cases:
        ref = float(np.max(np.abs(np.linalg.eigvals(F))))
        assert spectral_radius(F) == pytest.approx(ref, rel=1e-13, abs=1e-15)
    assert spectral_radius(np.zeros((0, 0))) == 0.0
    from optdisc.errors import ParameterValueError

    with pytest.raises(ParameterValueError, match=r"F\[0, 0\] = nan"):
        spectral_radius(np.array([[np.nan, 0.0], [0.0, 1.0]]))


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


def _force(monkeypatch, method, group=3):
    """Send the block equations of TriangularLyapunov to ``method``: "direct" (the default for
    small blocks), "doubling" (KRONECKER_MAX_UNKNOWNS at 0) or "schur" (also SCHUR_MIN_RHS at
    1, and index groups of ``group``, so that small blocks have several)."""
    import optdisc.numerics.lyapunov

    if method != "direct":
        monkeypatch.setattr(optdisc.numerics.lyapunov, "KRONECKER_MAX_UNKNOWNS", 0)
    if method == "schur":
        monkeypatch.setattr(optdisc.numerics.lyapunov, "SCHUR_MIN_RHS", 1)
        monkeypatch.setattr(optdisc.numerics.lyapunov, "_SCHUR_GROUP", group)
    elif method == "doubling":
        monkeypatch.setattr(optdisc.numerics.lyapunov, "SCHUR_MIN_RHS", 10**9)


def _block_triangular(rho_exact):
    """A seeded 13 x 13 block upper triangular ``F`` (simulator rows ``top``, radius 0.8; the
    exact block ``E`` with one mode at ``rho_exact`` and the rest at 0.6), with its generator
    for further draws: ``(rng, N, top, bottom, F, E)``."""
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
    return rng, N, top, bottom, F, E


@pytest.mark.parametrize("method", ["direct", "doubling", "schur"])
@pytest.mark.parametrize("rho_exact", [0.9, 0.9997])
def test_block_triangular_solver_against_the_whole_matrix_sum(rho_exact, method, monkeypatch):
    """TriangularLyapunov (simulator block, then Sylvester, then the exact block) against
    DiscreteLyapunov on a random block upper triangular F whose exact block has a slow mode
    (rho_exact), rows of the two blocks interleaved as in Phi_bar: both equations, one and
    many right-hand sides (bottom blocks zero, as the exact Hessian's), and the bottom block
    passed in. The block equations (36, 42 and 49 unknowns) are solved directly, by doubling
    or by their Schur forms (groups of 3 indices: several column groups per equation).
    Tolerance 1e-12 relative: the condition of these equations is about 1 / (1 - rho^2) <= 2e3
    here, times eps (measured: at most 2.1e-14, by each method)."""
    from optdisc.numerics.lyapunov import TriangularLyapunov

    _force(monkeypatch, method)

    rng, N, top, bottom, F, E = _block_triangular(rho_exact)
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
    assert (tri._tt.lu is not None) == (method == "direct")
    schur = bool(tri._tt._work[False]) and bool(tri._tb._work[True])
    assert schur == (method == "schur")
    if schur:
        assert len(tri.upper.schur().groups) > 1 and len(lower.schur().groups) > 1


@pytest.mark.parametrize("rho_exact", [0.9, 0.9997])
def test_stack_solve_in_schur_coordinates(rho_exact, monkeypatch):
    """TriangularLyapunov.solve_many_schur (the exact Hessian's stack given and returned in the
    Schur coordinates of S and E) against the whole-matrix doubling sum of the same stack,
    transformed: on the random block upper triangular F of the test above (rows of the two
    blocks interleaved, groups of 3 indices), four rank-2 right-hand sides with zero bottom
    blocks, passed both as plain arrays and as the views the recursion reads without a copy.
    Tolerance 1e-12 relative as above (measured: at most 5e-15); Z_tt is symmetric to the bit.
    Where the block equations are solved directly it refuses the stack."""
    import optdisc.numerics.lyapunov
    from optdisc.numerics.lyapunov import TriangularLyapunov

    _force(monkeypatch, "schur")
    rng, N, top, bottom, F, E = _block_triangular(rho_exact)
    tri = TriangularLyapunov(F, top, bottom, DiscreteLyapunov(E))
    a, w = rng.normal(size=(2, 4, N))
    a[:, bottom] = 0.0
    Qs = np.einsum("ki,kj->kij", a, w)
    Qs = Qs + np.swapaxes(Qs, 1, 2)
    X = DiscreteLyapunov(F).solve_many(Qs)
    assert tri.stack_by_schur(4)
    sa, sb = tri.schur_forms()
    Ua, Ub = sa.U, sb.U
    Rtt = Ua.T @ Qs[:, top[:, None], top] @ Ua
    Rtb = Ua.T @ Qs[:, top[:, None], bottom] @ Ub
    views = (np.ascontiguousarray(Rtt.transpose(2, 0, 1)).transpose(1, 2, 0),
             np.ascontiguousarray(Rtb.transpose(2, 0, 1)).transpose(1, 2, 0))
    for args in ((Rtt, Rtb), views):
        Ztt, Ztb = tri.solve_many_schur(*args)
        assert np.array_equal(Ztt, np.swapaxes(Ztt, 1, 2))
        for Y, ref in ((Ua @ Ztt @ Ua.T, X[:, top[:, None], top]),
                       (Ua @ Ztb @ Ub.T, X[:, top[:, None], bottom])):
            assert np.max(np.abs(Y - ref)) <= 1e-12 * np.max(np.abs(X))
    monkeypatch.setattr(optdisc.numerics.lyapunov, "KRONECKER_MAX_UNKNOWNS", 128)
    direct = TriangularLyapunov(F, top, bottom, DiscreteLyapunov(E))
    assert not direct.stack_by_schur(4)
    with pytest.raises(SolverError, match="not solved by Schur forms"):
        direct.solve_many_schur(Rtt, Rtb)


def test_design_path_block_solve_on_a_large_plant():
    """At an augmented size above BLOCK_SOLVE_MIN_SIZE the design path (J, gradient, exact
    Hessian) splits; it matches the whole-matrix sum and evaluate's J to 1e-11 relative, and
    the exact Hessian (its stack by the Schur path) matches central differences."""
    import control

    from optdisc.design.start import stable_start
    from optdisc.fidelity import (
        BLOCK_SOLVE_MIN_SIZE,
        adjoint_state,
        cost_and_gradient,
        evaluate,
        exact_hessian,
    )
    from optdisc.numerics.lyapunov import SCHUR_MIN_RHS, TriangularLyapunov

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
    # its stack (one right-hand side per coefficient) went by the Schur path
    assert b.size >= SCHUR_MIN_RHS and st.lyapunov._tt._work[False]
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


def _hessian_stack(pr, st):
    """The exact Hessian's right-hand sides at ``st`` (as optdisc.design.ipopt_reduced builds
    them): ``pi_j w_j^T + w_j pi_j^T`` with ``w_j = F P nu_j``."""
    W = st.F @ st.P @ pr.error_coordinates.N.T
    Qp = np.einsum("ij,kj->jik", pr.Pi, W)
    return Qp + np.swapaxes(Qp, 1, 2)


def test_schur_solves_of_the_50_state_plant_agree_with_doubling(monkeypatch, benchmark_plant):
    """The 50-state benchmark plant (two-step, 50 Hz, stable start; size 155 = 100 simulator +
    55 exact states): the exact Hessian's 50 right-hand sides, which the default thresholds send
    to the Schur path (both block equations), against the doubling sums, and the residual of
    every solution against all of Phi_bar. Tolerance 10 eps / (1 - rho(S) rho(F)) = 1.05e-13
    relative: the computed Schur forms are exact for matrices within a few eps of S and E, and
    the solutions move by about that over 1 - rho(S) rho(E) (measured: 3e-14; residuals
    5e-15)."""
    import optdisc.numerics.lyapunov
    from optdisc.design.start import stable_start
    from optdisc.fidelity import adjoint_state
    from optdisc.numerics.lyapunov import TriangularLyapunov

    pr = make_problem(benchmark_plant, 50.0, 2)
    st = adjoint_state(pr, stable_start(pr).beta)
    ex = pr.exact_part
    Qs = _hessian_stack(pr, st)
    assert Qs.shape[0] >= optdisc.numerics.lyapunov.SCHUR_MIN_RHS
    tri = TriangularLyapunov(st.F, ex.top, ex.bottom, ex.lyapunov)
    X1 = tri.solve_many(Qs)
    assert tri._tt._work[False] and tri._tb._work[False]  # both by Schur
    monkeypatch.setattr(optdisc.numerics.lyapunov, "SCHUR_MIN_RHS", 10**9)
    X0 = TriangularLyapunov(st.F, ex.top, ex.bottom, ex.lyapunov).solve_many(Qs)
    rho_S = spectral_radius(tri.S)
    tol = 10 * np.finfo(float).eps / (1.0 - rho_S * spectral_radius(st.F))
    assert 1e-13 < tol < 1.1e-13
    assert np.max(np.abs(X1 - X0)) <= tol * np.max(np.abs(X0))
    F = st.F
    res = np.abs(F @ X1 @ F.T - X1 + Qs).max(axis=(1, 2)) / np.abs(X1).max(axis=(1, 2))
    assert np.all(res < 1e-13)


def test_hessian_in_schur_coordinates_on_the_50_state_plant(monkeypatch, benchmark_plant):
    """The exact Hessian of the 50-state benchmark plant (two-step, 50 Hz, stable start), whose
    stack goes in the Schur coordinates of S and E (no P_j formed), against the Hessian with
    every block solve a doubling sum (the stack then by TriangularLyapunov.solve_many and the
    P_j contracted as they are). Tolerance 10 eps / (1 - rho(S) rho(F)) = 1.05e-13 relative,
    the stack solve's (measured: 2.3e-14)."""
    import optdisc.numerics.lyapunov
    from optdisc.design.start import stable_start
    from optdisc.fidelity import adjoint_state, hessian_at

    pr = make_problem(benchmark_plant, 50.0, 2)
    st = adjoint_state(pr, stable_start(pr).beta)
    tri = st.lyapunov
    assert tri.stack_by_schur(pr.n_params)
    calls = []
    real = type(tri).solve_many_schur
    monkeypatch.setattr(type(tri), "solve_many_schur",
                        lambda self, *a: calls.append(1) or real(self, *a))
    H1 = hessian_at(pr, st)
    assert calls == [1]
    monkeypatch.setattr(optdisc.numerics.lyapunov, "SCHUR_MIN_RHS", 10**9)
    assert not tri.stack_by_schur(pr.n_params)
    H0 = hessian_at(pr, st)
    assert calls == [1] and not np.array_equal(H1, H0)
    tol = 10 * np.finfo(float).eps / (1.0 - spectral_radius(tri.S) * spectral_radius(st.F))
    assert np.max(np.abs(H1 - H0)) <= tol * np.max(np.abs(H0))
    assert np.array_equal(H1, H1.T)


def _mp_stein(A, B, R, dps=40):
    """``sum_k A^k R B^kT`` by doubling in ``dps``-digit mpmath (independent of the library)."""
    import mpmath as mp

    with mp.workdps(dps):
        A, B, X = (mp.matrix(M.tolist()) for M in (A, B, R))
        tol = mp.mpf(10) ** (4 - dps)
        for _ in range(80):
            X_next = X + A * X * B.T
            A, B = A * A, B * B
            if mp.mnorm(X_next - X, 1) <= tol * mp.mnorm(X_next, 1):
                return np.array(X_next.tolist(), dtype=float)
            X = X_next
    raise AssertionError("the mpmath sum did not converge")


def _block_with_pairs(rng, n, rho, pairs):
    """A non-normal ``n x n`` matrix with ``pairs`` complex pairs, the first of modulus ``rho``,
    the others at most 0.95, the remaining eigenvalues real (|.| <= 0.9)."""
    D = np.zeros((n, n))
    for k in range(pairs):
        r, th = (rho if k == 0 else rng.uniform(0.3, 0.95)), rng.uniform(0.05, 1.0)
        D[2 * k:2 * k + 2, 2 * k:2 * k + 2] = r * np.array([[np.cos(th), np.sin(th)],
                                                            [-np.sin(th), np.cos(th)]])
    for i in range(2 * pairs, n):
        D[i, i] = rng.uniform(-0.9, 0.9)
    V = rng.normal(size=(n, n)) + 3.0 * np.eye(n)
    return V @ D @ np.linalg.inv(V)


@pytest.mark.parametrize("seed", [11, 12])
def test_schur_solves_near_rho_one_against_mpmath(seed, monkeypatch):
    """Both diagonal blocks with a complex pair at 1 - rho = 1e-4 (a high frame rate) and
    non-normal: TriangularLyapunov by Schur (column groups of 2: several groups, 2x2 blocks at
    group edges), both equations and a stack of indefinite rank-2 right-hand sides as the exact
    Hessian's, and by doubling, against a 40-digit mpmath doubling sum. Tolerance
    10 eps / (1 - rho^2) = 1.1e-11 relative: the computed Schur forms are exact for matrices
    within a few eps of S and E, and the solutions move by about that over 1 - rho^2
    (measured: Schur at most 5.3e-12, doubling at most 6e-13)."""
    from optdisc.numerics.lyapunov import TriangularLyapunov

    rng = np.random.default_rng(seed)
    nt, nb = (6, 6) if seed == 11 else (7, 5)
    N = nt + nb
    top = np.sort(rng.choice(N, nt, replace=False))
    bottom = np.setdiff1d(np.arange(N), top)
    F = np.zeros((N, N))
    F[np.ix_(top, top)] = _block_with_pairs(rng, nt, 1.0 - 1e-4, nt // 2)
    F[np.ix_(bottom, bottom)] = E = _block_with_pairs(rng, nb, 1.0 - 1e-4, 2)
    F[np.ix_(top, bottom)] = rng.normal(size=(nt, nb))
    rho = spectral_radius(F)
    assert 0.9999 - 1e-9 < rho < 1.0
    tol = 10 * np.finfo(float).eps / (1.0 - rho**2)
    Q = rng.normal(size=(N, N))
    Q = Q @ Q.T
    a, b = rng.normal(size=(2, 3, N))
    a[:, bottom] = 0.0  # the Hessian's right-hand sides have zero bottom blocks
    Qs = np.einsum("ki,kj->kij", a, b)
    Qs = Qs + np.swapaxes(Qs, 1, 2)
    ref = {tr: _mp_stein(F.T if tr else F, F.T if tr else F, Q) for tr in (False, True)}
    ref_many = np.array([_mp_stein(F, F, R) for R in Qs])
    for method in ("schur", "doubling"):
        with monkeypatch.context() as mpatch:
            _force(mpatch, method, group=2)
            tri = TriangularLyapunov(F, top, bottom, DiscreteLyapunov(E))
            for tr in (False, True):
                X = tri.solve(Q, transpose=tr)
                assert np.max(np.abs(X - ref[tr])) <= tol * np.max(np.abs(ref[tr])), (method, tr)
            X = tri.solve_many(Qs)
            err = np.abs(X - ref_many).max(axis=(1, 2)) / np.abs(ref_many).max(axis=(1, 2))
            assert np.all(err <= tol), method
            assert bool(tri._tt._work[False]) == (method == "schur")


def test_rotor_design_path_by_schur(monkeypatch):
    """The rotor two-step at 30 Hz (blocks of 8 and 9 states) with the Kronecker limit at 0 and
    every block solve by Schur (column groups of 3): P, L and the exact Hessian against the
    default path (each block equation directly, by the LU of its Kronecker matrix) and P
    against a 40-digit mpmath sum over all of Phi_bar. Tolerance 1e-12 relative (measured:
    P 1.2e-13, L 4.2e-13, the Hessian 2.9e-13 against the direct blocks; P 1.9e-13 against
    mpmath, the direct blocks' P 1.1e-13)."""
    import optdisc.fidelity
    from optdisc.fidelity import adjoint_state, exact_hessian

    pr = make_problem(load_plant("rotor"), 30.0, 2)
    b = np.array([0.98, 1.8, 1.42, 1.68])  # near the design's answer
    st0 = adjoint_state(pr, b)
    H0, _ = exact_hessian(pr, b, state=st0)
    _force(monkeypatch, "schur")
    monkeypatch.setattr(optdisc.fidelity, "BLOCK_SOLVE_MIN_SIZE", 0)  # keep the block path
    st1 = adjoint_state(pr, b)
    H1, _ = exact_hessian(pr, b, state=st1)
    assert st1.lyapunov._tt._work[False] and st1.lyapunov._tt._work[True]
    for X1, X0 in ((st1.P, st0.P), (st1.L, st0.L), (H1, H0)):
        assert np.max(np.abs(X1 - X0)) <= 1e-12 * np.max(np.abs(X0))
    P = _mp_stein(st1.F, st1.F, pr.error_coordinates.Z)
    assert np.max(np.abs(st1.P - P)) <= 1e-12 * np.max(np.abs(P))


def test_schur_solve_failures_are_solver_errors(monkeypatch):
    """A Schur solve of a pair with rho(A) rho(B) >= 1 (no convergent sum: doubling would
    diverge), one whose right-hand side is not finite and one of a matrix that is not (no
    Schur form) raise SolverError, as the other methods do."""
    from optdisc.numerics.lyapunov import _Stein

    _force(monkeypatch, "schur")
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6))
    A *= 1.02 / spectral_radius(A)
    unstable = DiscreteLyapunov(A)
    with pytest.raises(SolverError, match="is Phi_bar stable"):
        _Stein(unstable, unstable, unstable.radius).solve(np.eye(6))
    A *= 0.5
    stable = DiscreteLyapunov(A)
    R = np.eye(6)
    R[2, 3] = np.nan
    with pytest.raises(SolverError, match="is not finite although its matrix is stable"):
        _Stein(stable, stable, stable.radius).solve(R)
    A[1, 1] = np.inf
    broken = DiscreteLyapunov(A)
    with pytest.raises(SolverError, match="no Schur form"):
        _Stein(broken, stable, lambda: float("inf")).solve(np.eye(6))


def test_schur_form_of_the_transpose_and_its_groups():
    """The Schur form of F^T built from F's (indices reversed) reproduces F^T with a quasi upper
    triangular factor, and no index group of either splits a 2x2 block."""
    from optdisc.numerics.lyapunov import _SchurForm

    rng = np.random.default_rng(4)
    F = rng.normal(size=(23, 23))
    s = _SchurForm.of(F)
    for form, M in ((s, F), (s.transposed(), F.T)):
        T, U = form.T, form.U
        assert np.max(np.abs(U @ T @ U.T - M)) <= 1e-13 * np.max(np.abs(M))
        assert np.all(np.tril(T, -2) == 0.0)
        sub = np.flatnonzero(np.diag(T, -1))
        assert sub.size and np.all(np.diff(sub) > 1)  # 2x2 blocks, none overlapping
        starts = [g.start for g in form.groups]
        assert starts[0] == 0 and form.groups[-1].stop == 23
        assert not set(starts) & set(sub + 1)  # no group starts at a 2x2 block's second row
    assert s.transposed().transposed() is s
    assert s.radius == pytest.approx(spectral_radius(F), rel=1e-12)


def _interleaved(rng, n):
    """A random ``n x n`` matrix of radius 0.9 whose unsorted real Schur form interleaves 1x1
    and 2x2 diagonal blocks."""
    for _ in range(100):
        F = rng.normal(size=(n, n))
        F *= 0.9 / spectral_radius(F)
        T, _ = sla.schur(F, output="real")
        from optdisc.numerics.lyapunov import _block_runs

        if len(_block_runs(T)) >= 4:
            return F
    raise AssertionError("no matrix with interleaved blocks")


@pytest.mark.parametrize("s", [1, 2])
def test_column_factors_are_the_kronecker_matrices(s):
    """_ColumnFactors of one column group (a column block of s columns) against the Kronecker
    matrix I - T_a[:n, :n] kron T_bb it factors, on an unsorted Schur form whose 1x1 and 2x2
    blocks interleave (several runs) and for fewer rows than T_a has: D^-1 M is unit upper
    triangular where the solve reads it, and the solve is M^-1 Y (np.linalg.solve). Tolerance
    1e-13 relative (these matrices have condition numbers below 1e2)."""
    from optdisc.numerics.lyapunov import _ColumnFactors, _SchurForm

    rng = np.random.default_rng(5)
    Ta, _ = sla.schur(_interleaved(rng, 9), output="real")
    sa = _SchurForm(Ta, np.eye(9))
    blocks = [b for b in sa.blocks if b[1] == s]
    c0 = blocks[0][0]
    n = next(st for st, _ in sa.blocks if st > c0 + 2) if c0 + 2 < 9 else 9
    f = _ColumnFactors(sa, Ta, [blocks[0]], n, lambda: 0.0, {})
    Tbb = Ta[c0:c0 + s, c0:c0 + s]
    M = np.eye(n * s) - np.kron(Ta[:n, :n], Tbb)
    Y = rng.normal(size=(n * s, 7))
    X = f.solve(c0, np.asfortranarray(Y.copy()))
    assert np.max(np.abs(X - np.linalg.solve(M, Y))) <= 1e-13 * np.max(np.abs(X))
    U = np.triu(f.U[s][0], 1) + np.eye(n * s)
    D = M @ np.linalg.inv(U)  # block diagonal, over T_a's blocks times s
    runs = [(st * s, z * s) for st, z in sa.blocks if st < n]
    mask = np.zeros_like(D, dtype=bool)
    for st, c in runs:
        mask[st:st + c, st:st + c] = True
    assert np.max(np.abs(D[~mask])) <= 1e-13 * np.max(np.abs(M))


@pytest.mark.parametrize("sort", [True, False])
def test_schur_forms_and_their_runs(sort, monkeypatch):
    """The Schur forms of the solver put the complex pairs first (two runs of diagonal blocks;
    the unsorted form, taken where reordering fails, interleaves them) and reproduce F; a
    Stein solve by either form, symmetric or not, with column groups of 2 matches the
    Kronecker solve to 1e-12 relative (condition about 1 / (1 - 0.81): measured at most
    4.4e-15)."""
    import optdisc.numerics.lyapunov
    from optdisc.numerics.lyapunov import _SchurForm, _Stein

    rng = np.random.default_rng(6)
    F, G = _interleaved(rng, 9), _interleaved(rng, 7)
    if not sort:
        monkeypatch.setattr(sla, "schur", lambda A, output, sort=None, _s=sla.schur:
                            (_ for _ in ()).throw(np.linalg.LinAlgError("no swap"))
                            if sort is not None else _s(A, output=output))
    form = _SchurForm.of(F)
    assert np.max(np.abs(form.U @ form.T @ form.U.T - F)) <= 1e-14 * np.max(np.abs(F)) * 9
    pairs = [z for _, _, z in form.runs]
    assert (pairs == [2, 1]) if sort else (len(pairs) >= 4)
    monkeypatch.setattr(optdisc.numerics.lyapunov, "_SCHUR_GROUP", 2)
    a, b = DiscreteLyapunov(F), DiscreteLyapunov(G)
    R = rng.normal(size=(9, 9))
    for other, Q, symmetric in ((b, R[:, :7], False), (a, R + R.T, True)):
        stein = _Stein(a, other, lambda: 0.0)
        for transpose in (False, True):
            A_, B_ = (F.T, other.F.T) if transpose else (F, other.F)
            ref = np.linalg.solve(np.eye(Q.size) - np.kron(A_, B_), Q.ravel()).reshape(Q.shape)
            Y = stein._schur_solve(Q[None], transpose, symmetric)[0]
            assert np.max(np.abs(Y - ref)) <= 1e-12 * np.max(np.abs(ref))



@pytest.mark.parametrize("big", [1e140, 1e200, 1e300])
def test_spectral_radius_of_a_matrix_with_huge_entries(big):
    # A triangular matrix's eigenvalues are its diagonal: LAPACK's internal scaling of
    # entries above ~1e138 returned 7.4e-63 for [[0.5, 1e200], [0, 0.5]].
    for F in (np.array([[0.5, big], [0.0, 0.5]]), [[0.5, big], [0.0, 0.5]]):
        assert spectral_radius(F) == pytest.approx(0.5, rel=1e-15)
    F = np.array([[0.3, big, 0.0], [0.0, -0.9, 1.0], [0.0, 0.0, 0.2]])
    assert spectral_radius(F) == pytest.approx(0.9, rel=1e-15)


def test_spectral_radius_scales_exactly_with_the_matrix():
    # Scaling by a power of two is exact, so the radius of 2^k F is 2^k times that of F.
    rng = np.random.default_rng(7)
    F = rng.standard_normal((9, 9))
    rho = spectral_radius(F)
    for k in (500, 900):
        assert spectral_radius(np.ldexp(F, k)) == pytest.approx(np.ldexp(rho, k), rel=1e-14)
