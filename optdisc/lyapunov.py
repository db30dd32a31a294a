"""Stability of a discretization and the discrete Lyapunov sum ``X = sum_k F^k Q F^kT``."""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg.lapack

from .errors import SolverError

__all__ = [
    "STABILITY_MARGIN",
    "is_stable",
    "spectral_radius",
    "solve_dlyap",
    "DiscreteLyapunov",
    "TriangularLyapunov",
    "KRONECKER_MAX_UNKNOWNS",
]

#: A discretization counts as stable when its spectral radius is below ``1 - STABILITY_MARGIN``.
STABILITY_MARGIN = 1e-9

_DOUBLING_MAX_ITERATIONS = 64  # rho^(2^64) < eps for any rho < 1 - 1e-15

#: Largest number of unknowns of a block equation of :class:`TriangularLyapunov` solved
#: directly (one LU factorization of its Kronecker matrix, then a triangular solve per
#: right-hand side) instead of by doubling. Measured with ``python
#: benchmarks/bench_envelope.py``: on the rotor (blocks of 8 and 9 states: 64, 72 and 81
#: unknowns) the direct solves make the two-step design's Lyapunov work several times
#: cheaper than the doubling sums, whose numpy calls per iteration dominate at these sizes;
#: an LU of 128 unknowns still costs about one small doubling sum.
KRONECKER_MAX_UNKNOWNS = 128


def is_stable(rho: float) -> bool:
    """The one definition of a stable discretization: spectral radius below
    ``1 - STABILITY_MARGIN``."""
    return bool(rho < 1.0 - STABILITY_MARGIN)


def spectral_radius(F: np.ndarray) -> float:
    """Largest eigenvalue modulus of ``F``."""
    return float(np.max(np.abs(np.linalg.eigvals(F)))) if F.size else 0.0


def _doubling_sum(power_a, power_b, R, radius) -> np.ndarray:
    """``Y = sum_k A^k R B^kT`` by doubling, ``Y <- Y + A_j Y B_j^T`` with ``A_j = A^(2^j)``
    from ``power_a(j)`` (likewise B), for one right-hand side (``R`` 2-D) or a stack (3-D, each
    stopping when its own sum no longer changes in any entry).

    Raises
    ------
    SolverError
        The sum does not converge or is not finite (``radius()`` names the spectral radius).
    """
    X = np.array(R, dtype=float)
    if X.size == 0:
        return X
    stack = X.ndim == 3
    if not stack:
        X = X[None]
    active = np.arange(X.shape[0])
    for j in range(_DOUBLING_MAX_ITERATIONS):
        A, B = power_a(j), power_b(j)
        Xa = X[active]
        with np.errstate(over="ignore", invalid="ignore"):
            X_next = Xa + A @ Xa @ B.T
        if not np.isfinite(X_next.sum()):  # one reduction: inf or nan anywhere shows
            X[active] = X_next
            break  # diverging (not stable): reported below
        # stop when the sum no longer changes in any entry (not only relative to the
        # largest: a small, slowly decaying block must converge too); A^(2^k) falls doubly
        # exponentially, so this costs a few iterations beyond the largest entries'
        same = np.all(X_next == Xa, axis=(1, 2))
        X[active[~same]] = X_next[~same]
        active = active[~same]
        if not active.size:
            break
    else:
        raise SolverError(
            "discrete Lyapunov solve did not converge (is Phi_bar stable? spectral radius "
            f"{radius():.12g})"
        )
    if not np.all(np.isfinite(X)):
        raise SolverError("discrete Lyapunov solve diverged (is Phi_bar stable? spectral "
                          f"radius {radius():.12g})")
    return X if stack else X[0]


class DiscreteLyapunov:
    """Solves ``F X F^T - X + Q = 0`` (and, with ``transpose=True``, ``F^T X F - X + Q = 0``)
    for many right-hand sides with one stable ``F``.

    Method: Smith's doubling iteration ``X <- X + A X A^T``, ``A <- A^2`` (from ``X = Q``,
    ``A = F``), which sums ``X = sum_k F^k Q F^kT`` in ``log2`` of the number of frames the
    slowest mode needs to decay (18 iterations for the rotor at 35 Hz, rho = 0.9997). The
    powers ``F^(2^j)`` are computed once and kept (their transposes serve the transposed
    equation), so further right-hand sides cost only the sums.

    The doubling sum is used instead of ``scipy.linalg.solve_discrete_lyapunov`` (and instead
    of a Schur form of its bilinear transform ``(F + I)^-1 (F - I)``) because the bilinear
    transform loses accuracy when rho is close to 1: on the two-mass drive at 1200 Hz
    (two-step, rho ~ 0.9996) it leaves a residual of 1e-3 and an error of 1.6e-5 in J (J is a
    small difference of large covariances there), against < 1e-9 for the doubling sum
    (checked against brute-force simulation and residuals in the tests).

    Examples
    --------
    >>> import numpy as np
    >>> lyap = DiscreteLyapunov(np.array([[0.5]]))
    >>> float(lyap.solve(np.array([[3.0]]))[0, 0])
    4.0
    """

    def __init__(self, F: np.ndarray):
        self.F = np.array(F, dtype=float)
        self._powers = [self.F]
        self._stein = None

    def stein(self) -> _Stein:
        """``X = F X F^T + R`` as a :class:`_Stein` (direct when small), built once."""
        if self._stein is None:
            self._stein = _Stein(self, self, self.radius)
        return self._stein

    def _power(self, j: int, transpose: bool) -> np.ndarray:
        while len(self._powers) <= j:
            A = self._powers[-1]
            self._powers.append(A @ A)
        # (F^T)^(2^j) = (F^(2^j))^T: one set of powers serves both equations
        return self._powers[j].T if transpose else self._powers[j]

    def power(self, transpose: bool = False):
        """``j -> F^(2^j)`` (or its transpose), computed once per ``j``."""
        return lambda j: self._power(j, transpose)

    def radius(self) -> float:
        return spectral_radius(self.F)

    def solve(self, Q: np.ndarray, transpose: bool = False) -> np.ndarray:
        """The symmetrized solution ``X`` for right-hand side ``Q``.

        Raises
        ------
        SolverError
            The sum does not converge (``F`` not stable) or is not finite.
        """
        pw = self.power(transpose)
        X = _doubling_sum(pw, pw, Q, self.radius)
        return 0.5 * (X + X.T) if X.size else X

    def solve_many(self, Qs, transpose: bool = False) -> np.ndarray:
        """:meth:`solve` for a stack of right-hand sides ``Qs`` (shape ``(k, N, N)``), summed
        together: the same iteration per right-hand side (each stops when its own sum no
        longer changes), with one batched product per step for all of them.

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        pw = self.power(transpose)
        X = _doubling_sum(pw, pw, Qs, self.radius)
        return 0.5 * (X + np.swapaxes(X, 1, 2)) if X.size else X


class _Stein:
    """``Y = A Y B^T + R`` (``transpose``: ``Y = A^T Y B + R``) for one pair of square blocks,
    ``A`` and ``B`` the matrices of the :class:`DiscreteLyapunov` objects ``a`` and ``b``.

    With at most :data:`KRONECKER_MAX_UNKNOWNS` unknowns it is solved directly: row-major
    ``vec(A Y B^T) = (A kron B) vec(Y)``, so ``(I - A kron B) vec(Y) = vec(R)`` with one LU
    factorization (the transposed equation is the transposed system, the same factors);
    otherwise by the doubling sum with ``a``'s and ``b``'s powers. The direct solve needs
    ``rho(A) rho(B) < 1`` (the caller's stability check); it does not test it.
    """

    def __init__(self, a: DiscreteLyapunov, b: DiscreteLyapunov, radius):
        self.a, self.b, self.radius = a, b, radius
        self.shape = (a.F.shape[0], b.F.shape[0])
        p, q = self.shape
        self.lu = None
        if 0 < p * q <= KRONECKER_MAX_UNKNOWNS:
            kron = (a.F[:, None, :, None] * b.F[None, :, None, :]).reshape(p * q, p * q)
            lu, piv, info = scipy.linalg.lapack.dgetrf(np.eye(p * q) - kron)
            if info != 0:  # a singular system: 1 - lam mu = 0, not stable
                raise SolverError("discrete Lyapunov solve failed (is Phi_bar stable? spectral "
                                  f"radius {radius():.12g})")
            self.lu = (lu, piv)

    def solve(self, R: np.ndarray, transpose: bool = False) -> np.ndarray:
        """``Y`` for ``R`` (one right-hand side, 2-D, or a stack, 3-D).

        Raises
        ------
        SolverError
            The solution is not finite (or, by doubling, the sum does not converge).
        """
        if self.lu is None:
            return _doubling_sum(self.a.power(transpose), self.b.power(transpose), R,
                                 self.radius)
        p, q = self.shape
        R = np.asarray(R, dtype=float)
        stack = R.ndim == 3
        rhs = R.reshape(-1, p * q).T
        Y, _ = scipy.linalg.lapack.dgetrs(*self.lu, rhs, trans=1 if transpose else 0)
        if not np.all(np.isfinite(Y)):
            raise SolverError("discrete Lyapunov solve diverged (is Phi_bar stable? spectral "
                              f"radius {self.radius():.12g})")
        Y = Y.T.reshape(-1, p, q)
        return Y if stack else Y[0]


def _as_slice(idx: np.ndarray) -> slice | None:
    """``idx`` as a basic slice when it is a contiguous ascending range, else ``None``."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return None


def _block_index(rows: np.ndarray, cols: np.ndarray) -> tuple:
    """``(..., rows, cols)`` for indexing one block of a matrix or a stack of them: basic
    slices (a view, no copy) where both index sets are contiguous, else ``np.ix_``."""
    r, c = _as_slice(rows), _as_slice(cols)
    if r is not None and c is not None:
        return (Ellipsis, r, c)
    return (Ellipsis,) + np.ix_(rows, cols)


@functools.lru_cache(maxsize=64)
def _split_index(top: bytes, bottom: bytes) -> dict:
    """The four block indices of :class:`TriangularLyapunov` for the index sets ``top`` and
    ``bottom`` (their int64 bytes), built once per split: every ``Phi_bar`` of a problem has
    the same."""
    t, b = np.frombuffer(top, dtype=np.int64), np.frombuffer(bottom, dtype=np.int64)
    return {"tt": _block_index(t, t), "tb": _block_index(t, b),
            "bt": _block_index(b, t), "bb": _block_index(b, b)}


class TriangularLyapunov:
    """The Lyapunov equations of a block upper triangular ``F = [[S, C], [0, E]]`` (rows and
    columns ``top``, then ``bottom``; ``F[bottom, top] = 0``) solved block by block, with
    ``E``'s solver (a :class:`DiscreteLyapunov`: its powers, or its direct factorization)
    shared by every ``F`` with that block.

    ``Phi_bar`` has this form: the simulator block ``S`` depends on the coefficients, the
    exactly discretized rest ``E`` does not. ``F X F^T - X + Q = 0`` splits into
    ``E X_bb E^T - X_bb + Q_bb = 0`` (solved once per problem when ``Q`` is fixed, passed as
    ``bottom``), the Sylvester equation ``S X_tb E^T - X_tb + (Q_tb + C X_bb E^T) = 0`` and
    ``S X_tt S^T - X_tt + (Q_tt + S X_tb C^T + C X_bt S^T + C X_bb C^T) = 0``; the transposed
    equation ``F^T L F - L + M = 0`` into ``L_tt`` (with ``S`` only), then ``L_tb``, then
    ``L_bb`` (with ``E``). A block equation of at most :data:`KRONECKER_MAX_UNKNOWNS`
    unknowns is solved directly (the LU of its Kronecker matrix, once per ``F``, serves every
    right-hand side and both equations); a larger one is a doubling sum, the Sylvester one
    converging at the rate ``rho(S) rho(E)``, so the slow exact modes (rho(E) near 1) cost
    their iterations only in the once-per-problem ``E`` solves and in ``L_bb``.
    """

    def __init__(self, F: np.ndarray, top: np.ndarray, bottom: np.ndarray,
                 lower: DiscreteLyapunov):
        self.F = np.asarray(F, dtype=float)
        self.top = np.asarray(top, dtype=np.int64)
        self.bottom = np.asarray(bottom, dtype=np.int64)
        self._ix = _split_index(self.top.tobytes(), self.bottom.tobytes())
        self.S = self.F[self._ix["tt"]]
        self.C = self.F[self._ix["tb"]]
        self.upper = DiscreteLyapunov(self.S)
        self.lower = lower
        self._tt = _Stein(self.upper, self.upper, self.radius)
        self._tb = _Stein(self.upper, lower, self.radius)

    def radius(self) -> float:
        return spectral_radius(self.F)

    def _assemble(self, Xtt, Xtb, Xbb, k=None) -> np.ndarray:
        N = self.F.shape[0]
        X = np.zeros((N, N) if k is None else (k, N, N))
        ix = self._ix
        X[ix["tt"]] = Xtt
        X[ix["tb"]] = Xtb
        X[ix["bt"]] = np.swapaxes(Xtb, -1, -2)
        if Xbb is not None:
            X[ix["bb"]] = Xbb
        return X

    def solve(self, Q: np.ndarray, transpose: bool = False,
              bottom: np.ndarray | None = None) -> np.ndarray:
        """The symmetrized solution of ``F X F^T - X + Q = 0`` (``transpose``: of
        ``F^T X F - X + Q = 0``); ``bottom`` is ``X``'s bottom block when known (the
        non-transposed equation: it depends on ``E`` and ``Q`` only).

        Raises
        ------
        SolverError
            A sum does not converge (``F`` not stable) or is not finite.
        """
        Q = np.asarray(Q, dtype=float)
        Qtt, Qtb, Qbb = Q[self._ix["tt"]], Q[self._ix["tb"]], Q[self._ix["bb"]]
        S, C, E = self.S, self.C, self.lower.F
        if not transpose:
            Xbb = self.lower.solve(Qbb) if bottom is None else bottom
            Xtb = self._tb.solve(Qtb + C @ Xbb @ E.T)
            cross = S @ Xtb @ C.T
            Xtt = self._tt.solve(Qtt + cross + cross.T + C @ Xbb @ C.T)
        else:
            Xtt = self._tt.solve(Qtt, transpose=True)
            Xtb = self._tb.solve(Qtb + S.T @ Xtt @ C, transpose=True)
            cross = C.T @ Xtb @ E
            Xbb = self.lower.stein().solve(Qbb + C.T @ Xtt @ C + cross + cross.T,
                                           transpose=True)
        Xtt = 0.5 * (Xtt + Xtt.T)
        Xbb = 0.5 * (Xbb + Xbb.T)
        return self._assemble(Xtt, Xtb, Xbb)

    def solve_many(self, Qs) -> np.ndarray:
        """:meth:`solve` (not transposed) for a stack of right-hand sides whose bottom blocks
        are zero (the exact Hessian's: ``dPhi_bar/dbeta`` has simulator rows only); the bottom
        blocks of the solutions are then zero.

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        Qs = np.asarray(Qs, dtype=float)
        if Qs.size == 0:
            return Qs
        Xtb = self._tb.solve(Qs[self._ix["tb"]])
        cross = self.S @ Xtb @ self.C.T
        Xtt = self._tt.solve(Qs[self._ix["tt"]] + cross + np.swapaxes(cross, 1, 2))
        Xtt = 0.5 * (Xtt + np.swapaxes(Xtt, 1, 2))
        return self._assemble(Xtt, Xtb, None, k=Qs.shape[0])


def solve_dlyap(F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Solve ``F X F^T - X + Q = 0`` (``F`` stable) and return the symmetrized X.

    One right-hand side of :class:`DiscreteLyapunov` (Smith's doubling sum; see there for the
    method and why it replaces ``scipy.linalg.solve_discrete_lyapunov``).

    Raises
    ------
    SolverError
        The sum does not converge (``F`` not stable) or is not finite.
    """
    return DiscreteLyapunov(F).solve(Q)
