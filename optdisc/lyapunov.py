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


class DiscreteLyapunov:
    """Solves ``F X F^T - X + Q = 0`` (and, with ``transpose=True``, ``F^T X F - X + Q = 0``)
    for many right-hand sides with one stable ``F``.

    Method: Smith's doubling iteration ``X <- X + A X A^T``, ``A <- A^2`` (from ``X = Q``,
    ``A = F``), which sums ``X = sum_k F^k Q F^kT`` in ``log2`` of the number of frames the
    slowest mode needs to decay (18 iterations for the rotor at 35 Hz, rho = 0.9997). The
    powers ``F^(2^j)`` are computed once and kept, so further right-hand sides cost only the
    sums; each solve is the same sequence of operations as :func:`solve_dlyap`.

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

    def solve(self, Q: np.ndarray, transpose: bool = False) -> np.ndarray:
        """The symmetrized solution ``X`` for right-hand side ``Q``.

        Raises
        ------
        SolverError
            The sum does not converge (``F`` not stable) or is not finite.
        """
        X = np.array(Q, dtype=float)
        if X.size == 0:
            return X
        for j in range(_DOUBLING_MAX_ITERATIONS):
            A = self._power(j, transpose)
            with np.errstate(over="ignore", invalid="ignore"):
                X_next = X + A @ X @ A.T
            if not np.isfinite(X_next.sum()):  # one reduction: inf or nan anywhere shows
                break  # diverging (F not stable): reported below
            # stop when the sum no longer changes in any entry (not only relative to the
            # largest: a small, slowly decaying block must converge too); A^(2^k) falls doubly
            # exponentially, so this costs a few iterations beyond the largest entries'
            if np.array_equal(X_next, X):
                break
            X = X_next
        else:
            raise SolverError(
                "discrete Lyapunov solve did not converge (is Phi_bar stable? spectral radius "
                f"{spectral_radius(self.F):.12g})"
            )
        if not np.all(np.isfinite(X)) or not np.all(np.isfinite(X_next)):
            raise SolverError("discrete Lyapunov solve diverged (is Phi_bar stable? spectral "
                              f"radius {spectral_radius(self.F):.12g})")
        return 0.5 * (X + X.T)

    def solve_many(self, Qs, transpose: bool = False) -> np.ndarray:
        """:meth:`solve` for a stack of right-hand sides ``Qs`` (shape ``(k, N, N)``), summed
        together: the same iteration per right-hand side (each stops when its own sum no
        longer changes), with one batched product per step for all of them.

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        X = np.array(Qs, dtype=float)
        if X.size == 0:
            return X
        active = np.arange(X.shape[0])
        for j in range(_DOUBLING_MAX_ITERATIONS):
            A = self._power(j, transpose)
            Xa = X[active]
            with np.errstate(over="ignore", invalid="ignore"):
                X_next = Xa + A @ Xa @ A.T
            if not np.isfinite(X_next.sum()):  # one reduction: inf or nan anywhere shows
                X[active] = X_next
                break  # diverging (F not stable): reported below
            same = np.all(X_next == Xa, axis=(1, 2))
            X[active[~same]] = X_next[~same]
            active = active[~same]
            if not active.size:
                break
        else:
            raise SolverError(
                "discrete Lyapunov solve did not converge (is Phi_bar stable? spectral radius "
                f"{spectral_radius(self.F):.12g})"
            )
        if not np.all(np.isfinite(X)):
            raise SolverError("discrete Lyapunov solve diverged (is Phi_bar stable? spectral "
                              f"radius {spectral_radius(self.F):.12g})")
        return 0.5 * (X + np.swapaxes(X, 1, 2))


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
