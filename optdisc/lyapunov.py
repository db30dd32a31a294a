"""Stability of a discretization and the discrete Lyapunov sum ``X = sum_k F^k Q F^kT``."""

from __future__ import annotations

import numpy as np

from .errors import SolverError

__all__ = [
    "STABILITY_MARGIN",
    "is_stable",
    "spectral_radius",
    "solve_dlyap",
    "DiscreteLyapunov",
    "TriangularLyapunov",
]

#: A discretization counts as stable when its spectral radius is below ``1 - STABILITY_MARGIN``.
STABILITY_MARGIN = 1e-9

_DOUBLING_MAX_ITERATIONS = 64  # rho^(2^64) < eps for any rho < 1 - 1e-15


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


class TriangularLyapunov:
    """The Lyapunov equations of a block upper triangular ``F = [[S, C], [0, E]]`` (rows and
    columns ``top``, then ``bottom``; ``F[bottom, top] = 0``) solved block by block, with
    ``E``'s powers from a :class:`DiscreteLyapunov` shared by every ``F`` with that block.

    ``Phi_bar`` has this form: the simulator block ``S`` depends on the coefficients, the
    exactly discretized rest ``E`` does not. ``F X F^T - X + Q = 0`` splits into
    ``E X_bb E^T - X_bb + Q_bb = 0`` (solved once per problem when ``Q`` is fixed, passed as
    ``bottom``), the Sylvester equation ``S X_tb E^T - X_tb + (Q_tb + C X_bb E^T) = 0`` and
    ``S X_tt S^T - X_tt + (Q_tt + S X_tb C^T + C X_bt S^T + C X_bb C^T) = 0``; the transposed
    equation ``F^T L F - L + M = 0`` into ``L_tt`` (with ``S`` only), then ``L_tb``, then
    ``L_bb`` (with ``E``). Each part is a doubling sum (:class:`DiscreteLyapunov`), the
    Sylvester one converging at the rate ``rho(S) rho(E)``, so the slow exact modes (rho(E)
    near 1) cost their iterations only in the once-per-problem ``E`` solves and in ``L_bb``.
    """

    def __init__(self, F: np.ndarray, top: np.ndarray, bottom: np.ndarray,
                 lower: DiscreteLyapunov):
        self.F = np.asarray(F, dtype=float)
        self.top, self.bottom = np.asarray(top), np.asarray(bottom)
        self.S = self.F[np.ix_(self.top, self.top)]
        self.C = self.F[np.ix_(self.top, self.bottom)]
        self.upper = DiscreteLyapunov(self.S)
        self.lower = lower

    def radius(self) -> float:
        return spectral_radius(self.F)

    def _assemble(self, Xtt, Xtb, Xbb, k=None) -> np.ndarray:
        N = self.F.shape[0]
        t, b = self.top, self.bottom
        shape = (N, N) if k is None else (k, N, N)
        X = np.zeros(shape)
        if k is None:
            X[np.ix_(t, t)] = Xtt
            X[np.ix_(t, b)] = Xtb
            X[np.ix_(b, t)] = Xtb.T
            X[np.ix_(b, b)] = Xbb
        else:
            X[:, t[:, None], t[None, :]] = Xtt
            X[:, t[:, None], b[None, :]] = Xtb
            X[:, b[:, None], t[None, :]] = np.swapaxes(Xtb, 1, 2)
            if Xbb is not None:
                X[:, b[:, None], b[None, :]] = Xbb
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
        t, b = self.top, self.bottom
        Qtt, Qtb, Qbb = Q[np.ix_(t, t)], Q[np.ix_(t, b)], Q[np.ix_(b, b)]
        S, C, E = self.S, self.C, self.lower.F
        up, lo = self.upper, self.lower
        if not transpose:
            Xbb = lo.solve(Qbb) if bottom is None else bottom
            Xtb = _doubling_sum(up.power(), lo.power(), Qtb + C @ Xbb @ E.T, self.radius)
            cross = S @ Xtb @ C.T
            Xtt = _doubling_sum(up.power(), up.power(),
                                Qtt + cross + cross.T + C @ Xbb @ C.T, self.radius)
        else:
            Xtt = _doubling_sum(up.power(True), up.power(True), Qtt, self.radius)
            Xtb = _doubling_sum(up.power(True), lo.power(True), Qtb + S.T @ Xtt @ C,
                                self.radius)
            cross = C.T @ Xtb @ E
            Xbb = _doubling_sum(lo.power(True), lo.power(True),
                                Qbb + C.T @ Xtt @ C + cross + cross.T, self.radius)
        Xtt = 0.5 * (Xtt + Xtt.T)
        Xbb = 0.5 * (Xbb + Xbb.T)
        return self._assemble(Xtt, Xtb, Xbb)

    def solve_many(self, Qs, transpose: bool = False) -> np.ndarray:
        """:meth:`solve` for a stack of right-hand sides whose bottom blocks are zero (the
        exact Hessian's: ``dPhi_bar/dbeta`` has simulator rows only). Non-transposed, the
        bottom blocks of the solutions are then zero; transposed, they are not computed (left
        zero: the Hessian reads the top rows only).

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        Qs = np.asarray(Qs, dtype=float)
        if Qs.size == 0:
            return Qs
        t, b = self.top, self.bottom
        Qtt = Qs[:, t[:, None], t[None, :]]
        Qtb = Qs[:, t[:, None], b[None, :]]
        S, C = self.S, self.C
        up, lo = self.upper, self.lower
        if not transpose:
            Xtb = _doubling_sum(up.power(), lo.power(), Qtb, self.radius)
            cross = S @ Xtb @ C.T
            Xtt = _doubling_sum(up.power(), up.power(), Qtt + cross + np.swapaxes(cross, 1, 2),
                                self.radius)
        else:
            Xtt = _doubling_sum(up.power(True), up.power(True), Qtt, self.radius)
            Xtb = _doubling_sum(up.power(True), lo.power(True), Qtb + S.T @ Xtt @ C,
                                self.radius)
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
