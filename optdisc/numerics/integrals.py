"""Integrals of matrix exponentials over one frame, by Taylor series and interval doubling.

The fidelity measure needs, for the continuous augmented matrix ``A`` (Eq. 17) and one frame
``t = dt``:

* ``Phi = exp(A t)`` (Eq. 21);
* ``W = int_0^t exp(A s) Q exp(A^T s) ds`` (Eq. 22, the noise covariance over a frame);
* ``V = int_0^t W(s) ds = int_0^t (t - r) exp(A r) Q exp(A^T r) dr`` (the double integral of
  Eq. 39);
* ``G = int_0^t exp(A^T s) R exp(A s) ds`` (the plant-output block of M, Eq. 38);
* ``F_j = int_0^t (s/t)^j exp(A s) ds`` for ``j = 0..degree`` (the cross terms of M with a
  polynomial hold);
* with ``psi=True``, the same for ``Psi(s) = exp(A s) - I`` without forming the difference:
  ``Psi = Psi(t)``, ``F^Psi_j = int_0^t (s/t)^j Psi(s) ds`` and
  ``G^Psi = int_0^t Psi(s)^T R Psi(s) ds`` (M in error coordinates, where the plant's own
  change over a frame, not its state, is weighted).

Method. Van Loan's block exponentials give these integrals from one exponential of a matrix
that holds ``-A`` (or ``-A^T``) next to ``A``; for a stable plant with a fast mode the ``-A``
block grows like ``exp(|lambda| t)`` and the integral is the difference of overflowing terms.
Here no growing exponential ever appears. The interval is split into ``2^s`` pieces of length
``h`` with ``||A||_1 h <= 1/2``; on a piece every integral is the Taylor series of its integrand,
e.g. ``W(h) = sum_k L^k(Q) h^(k+1)/(k+1)!`` with ``L(X) = A X + X A^T``, which converges in
about 18 terms. The pieces are then joined by exact doubling identities

* ``Phi(2h) = Phi(h)^2``,
* ``W(2h) = W(h) + Phi W(h) Phi^T``,
* ``V(2h) = V(h) + h W(h) + Phi V(h) Phi^T``,
* ``G(2h) = G(h) + Phi^T G(h) Phi``,
* ``int_0^{2h} s^j exp(A s) ds = m_j(h) + Phi sum_k binom(j, k) h^(j-k) m_k(h)``,
* ``Psi(2h) = Psi (2 I + Psi)`` and, from ``Psi(h + u) = Psi(u) Phi(h) + Psi(h)``, the
  analogous identities for the moments of ``Psi`` and for ``G^Psi``,

every one of which adds terms with non-negative weights (positive semidefinite terms for the
Gramians), so nothing cancels and the rounding error grows only with the number of doublings
``s = log2(||A|| t) + 1``. ``Phi`` is the scaling-and-squaring exponential with a Taylor base.

References
----------
C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE Trans. Automat.
Control 23(3), 1978 (the integrals). N. J. Higham, "The scaling and squaring method for the
matrix exponential revisited", SIAM J. Matrix Anal. Appl. 26(4), 2005 (the doubling).

Examples
--------
>>> import numpy as np
>>> out = interval_integrals(np.array([[-1e4]]), 0.01, Q=np.eye(1))
>>> bool(abs(out.W[0, 0] - 0.5e-4) < 1e-18)  # (1 - exp(-200)) / 2e4
True
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np
import scipy.linalg

from .threads import blas_threads

__all__ = ["IntervalIntegrals", "interval_integrals", "expm"]

#: Largest ``||A||_1 h`` of a piece; the Taylor series then converge in under 20 terms.
_PIECE_NORM = 0.5
_MAX_TERMS = 40


@dataclass(frozen=True)
class IntervalIntegrals:
    """The integrals over ``[0, t]`` listed in the module docstring (``None`` where the
    corresponding weight ``Q`` or ``R`` was not given)."""

    t: float
    Phi: np.ndarray
    W: np.ndarray | None
    V: np.ndarray | None
    G: np.ndarray | None
    moments: tuple[np.ndarray, ...]
    doublings: int
    Psi: np.ndarray | None = None
    psi_moments: tuple[np.ndarray, ...] = ()
    G_psi: np.ndarray | None = None


def _series_converged(term: np.ndarray, acc: np.ndarray) -> bool:
    if not term.size:
        return True
    return bool(np.abs(term).max() <= 1e-20 * np.abs(acc).max())


def _terms_needed(nu: float) -> int:
    """The number of terms ``T_k = (A h)^k / k!``, ``k >= 1``, of ``exp(A h)`` for
    ``||A h||_1 = nu <= 1/2``: up to the first ``k`` with ``nu^k / k! <= 0.35e-20``. As
    ``max|T_k| <= ||T_k||_1 <= nu^k / k!`` and every diagonal entry of ``exp(A h)`` is at least
    ``1 - (e^nu - 1) > 0.35``, that term is below ``1e-20`` of the largest entry of the sum."""
    bound, k = 1.0, 0
    while k < _MAX_TERMS - 1:
        k += 1
        bound *= nu / k
        if bound <= 0.35e-20:
            break
    return k


def _piece(A, h, Q, R, degree, nu):
    """Taylor series of every integral over one short piece ``[0, h]``, ``||A h||_1 = nu``.

    The terms ``T_k = (A h)^k / k!`` of ``Phi(h)`` are computed once (as many as
    :func:`_terms_needed`); the moments
    ``m_j = int_0^h s^j exp(A s) ds = sum_k T_k h^(j+1) / (k+j+1)`` and
    ``G = int_0^h exp(A^T s) R exp(A s) ds = h sum_{k,l} T_k^T R T_l / (k+l+1)`` are
    contractions over them (every weight positive)."""
    n = A.shape[0]
    Ah = A * h
    term = np.eye(n)
    terms = []  # T_k, k >= 1; the series of Psi (_piece_psi) are sums of the same terms
    for k in range(1, _terms_needed(nu) + 1):
        term = term @ Ah / k
        terms.append(term)
    T = np.stack([np.eye(n)] + terms)  # (K, n, n), T_0 = I
    Phi = T.sum(axis=0)
    sizes = list(np.abs(T[1:]).max(axis=(1, 2))) if n else [0.0] * len(terms)
    K = T.shape[0]
    order = np.arange(K)
    mom = [np.tensordot(h ** (j + 1) / (order + j + 1.0), T, axes=(0, 0))
           for j in range(degree + 1)]
    W = V = None
    if Q is not None and not np.any(Q):
        W, V = np.zeros((n, n)), np.zeros((n, n))
    elif Q is not None:
        # W = sum_k L^k(Q) h^(k+1) / (k+1)!,  V = sum_k L^k(Q) h^(k+2) / (k+2)!
        Lk = Q * h  # L^k(Q) h^(k+1) / (k+1)!  for k = 0
        W = Lk.copy()
        V = Lk * (h / 2.0)
        for k in range(1, _MAX_TERMS):
            Lk = (A @ Lk + Lk @ A.T) * (h / (k + 1))
            W = W + Lk
            V = V + Lk * (h / (k + 2))
            if _series_converged(Lk, W):
                break
    G = None
    if R is not None:
        weights = h / (order[:, None] + order[None, :] + 1.0)  # (K, K)
        S = np.tensordot(weights, R @ T, axes=(1, 0))  # S_k = sum_l w_kl R T_l
        G = T.reshape(K * n, n).T @ S.reshape(K * n, n)
    return Phi, W, V, G, mom, (T, sizes)


def _piece_psi(A, h, R, degree, terms):
    """Taylor series of ``Psi(h)``, its moments ``int_0^h s^j Psi(s) ds`` and
    ``G^Psi(h) = int_0^h Psi^T R Psi ds = sum_{k,l>=1} (A^T)^k R A^l h^(k+l+1)/(k! l! (k+l+1))``,
    from the terms ``T_k = (A h)^k / k!`` and their sizes that :func:`_piece` computed
    (``terms = (T, sizes)``, ``T_0 = I`` first), continued or cut until a term is below
    ``1e-20`` of the first."""
    n = A.shape[0]
    T_all, sizes = terms
    cut = next((i for i, v in enumerate(sizes) if v <= 1e-20 * sizes[0]), None)
    if cut is not None or not n:
        T = T_all[1:(cut if cut is not None else 0) + 2]
    else:
        kept = list(T_all[1:])
        Ah = A * h
        term = kept[-1]
        for k in range(len(kept) + 1, _MAX_TERMS):
            term = term @ Ah / k
            kept.append(term)
            if _series_converged(term, kept[0]):
                break
        T = np.stack(kept)  # (K, n, n)
    K = T.shape[0]
    k = np.arange(1, K + 1)
    Psi = T.sum(axis=0)
    mom = [np.tensordot(h ** (j + 1) / (k + j + 1.0), T, axes=(0, 0)) for j in range(degree + 1)]
    Gp = None
    if R is not None:
        # sum_{k,l} t_k^T (R t_l) h/(k+l+1) as two contractions over the stacked terms
        weights = h / (k[:, None] + k[None, :] + 1.0)  # (K, K)
        S = np.tensordot(weights, R @ T, axes=(1, 0))  # S_k = sum_l w_kl R t_l
        Gp = T.reshape(K * n, n).T @ S.reshape(K * n, n)
    return Psi, mom, Gp


def interval_integrals(A, t: float, *, Q=None, R=None, degree: int = 0,
                       psi: bool = False) -> IntervalIntegrals:
    """``exp(A t)`` and the frame integrals of the module docstring, without growing terms.

    Parameters
    ----------
    A : (n, n) array_like
        Continuous system matrix (any; the fidelity measure passes stable ones).
    t : float
        Interval length (the frame dt), positive.
    Q : (n, n) array_like, optional
        Weight of the controllability-type integrals ``W`` and ``V``.
    R : (n, n) array_like, optional
        Weight of the observability-type integral ``G``.
    degree : int
        Highest power ``j`` of the normalized moments ``int_0^t (s/t)^j exp(A s) ds``.
    psi : bool
        Also compute the integrals of ``Psi(s) = exp(A s) - I`` (``G^Psi`` needs ``R``).

    Returns
    -------
    IntervalIntegrals
    """
    A = np.asarray(A, dtype=float)
    with blas_threads(A.shape[0] if A.ndim else 0):
        return _integrals(A, t, Q, R, degree, psi)


def _integrals(A, t, Q, R, degree, psi) -> IntervalIntegrals:
    n = A.shape[0]
    Q = None if Q is None else np.asarray(Q, dtype=float)
    R = None if R is None else np.asarray(R, dtype=float)
    norm = float(np.abs(A).sum(axis=0).max()) if n else 0.0
    d = _balancing(A, t, norm)
    if d is not None:
        return _unbalanced(interval_integrals(
            A * (d[None, :] / d[:, None]), t, Q=None if Q is None else Q / np.outer(d, d),
            R=None if R is None else R * np.outer(d, d), degree=degree, psi=psi), d)
    s = max(0, int(np.ceil(np.log2(norm * t / _PIECE_NORM)))) if norm * t > _PIECE_NORM else 0
    h = t / 2.0**s
    Phi, W, V, G, mom, terms = _piece(A, h, Q, R, degree, norm * h)
    zero_Q = Q is not None and not np.any(Q)  # W = V = 0 exactly, over any interval
    two = 2.0 * np.eye(n)
    if psi:
        Psi, pmom, Gp = _piece_psi(A, h, R, degree, terms)
    for _ in range(s):
        if psi:
            # Psi(h + u) = Psi(u) Phi(h) + Psi(h) for u in [0, h]
            if Gp is not None:
                RPsi = R @ Psi
                cross = Phi.T @ pmom[0].T @ RPsi
                Gp = Gp + Phi.T @ Gp @ Phi + cross + cross.T + h * (Psi.T @ RPsi)
            # int_0^h (h + u)^j Psi(h + u) du from the pieces u^k (Psi(u) Phi + Psi), k <= j
            shifted = [pmom[k] @ Phi + h ** (k + 1) / (k + 1) * Psi for k in range(degree + 1)]
            pmom = [pmom[j] + sum(comb(j, k) * h ** (j - k) * shifted[k] for k in range(j + 1))
                    for j in range(degree + 1)]
            Psi = Psi @ (two + Psi)
        if V is not None and not zero_Q:
            V = V + h * W + Phi @ V @ Phi.T
        if W is not None and not zero_Q:
            W = W + Phi @ W @ Phi.T
        if G is not None:
            G = G + Phi.T @ G @ Phi
        shifted = [
            sum(comb(j, k) * h ** (j - k) * mom[k] for k in range(j + 1))
            for j in range(degree + 1)
        ]
        mom = [mom[j] + Phi @ shifted[j] for j in range(degree + 1)]
        Phi = Phi @ Phi
        h *= 2.0
    moments = tuple(mom[j] / t**j for j in range(degree + 1))
    if not psi:
        return IntervalIntegrals(t, Phi, _sym(W), _sym(V), _sym(G), moments, s)
    return IntervalIntegrals(t, Phi, _sym(W), _sym(V), _sym(G), moments, s, Psi,
                             tuple(pmom[j] / t**j for j in range(degree + 1)), _sym(Gp))


#: Balance ``A`` first when that saves at least this many doublings.
_BALANCE_SAVES = 2


def _balancing(A: np.ndarray, t: float, norm: float) -> np.ndarray | None:
    """The diagonal ``d`` (powers of two) of LAPACK's balancing ``D^-1 A D`` when it lowers
    ``||A||_1`` enough to save :data:`_BALANCE_SAVES` doublings, else ``None``.

    A badly scaled ``A`` (an input in other units puts a gain of 1e10 next to entries of 1)
    has a norm that says nothing of its dynamics: the pieces would be ``2^s`` times shorter
    than they need be, and the rounding of ``s`` doublings spoils the integrals (J off by 1e-8
    relative at a gain of 1e10, by 1 % at 1e20). The integrals of the balanced matrix map back
    exactly, as ``D`` is a power-of-two diagonal (see :func:`_unbalanced`)."""
    if A.shape[0] < 2 or norm * t <= _PIECE_NORM * 2.0**_BALANCE_SAVES:
        return None
    Ab, (d, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    if not np.all(np.isfinite(d)) or np.any(d == 0.0):
        return None
    if float(np.abs(Ab).sum(axis=0).max()) * 2.0**_BALANCE_SAVES > norm:
        return None
    return d


def _unbalanced(out: IntervalIntegrals, d: np.ndarray) -> IntervalIntegrals:
    """The integrals of ``A`` from those of ``D^-1 A D``: ``exp(A s) = D exp(A_b s) D^-1``,
    so ``Phi``, ``Psi`` and the moments go to ``D X D^-1``, ``W`` and ``V`` (weight
    ``D^-1 Q D^-1``) to ``D X D``, ``G`` and ``G^Psi`` (weight ``D R D``) to ``D^-1 X D^-1``."""
    sim = np.outer(d, 1.0 / d)
    con = np.outer(d, d)
    obs = 1.0 / con

    def tr(X, scale):
        return None if X is None else X * scale

    return IntervalIntegrals(
        out.t, out.Phi * sim, tr(out.W, con), tr(out.V, con), tr(out.G, obs),
        tuple(m * sim for m in out.moments), out.doublings, tr(out.Psi, sim),
        tuple(m * sim for m in out.psi_moments), tr(out.G_psi, obs))


def _sym(X):
    return None if X is None else 0.5 * (X + X.T)


def expm(A) -> np.ndarray:
    """``exp(A)`` by scaling and squaring with a Taylor base (see :func:`interval_integrals`)."""
    return interval_integrals(A, 1.0).Phi

