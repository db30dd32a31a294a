"""Closed-form integrals of matrix exponentials (Van Loan block exponentials)."""

from __future__ import annotations

from math import comb, factorial

import numpy as np
import scipy.linalg as sla

__all__ = [
    "expm_gramian",
    "expm_output_gramian",
    "expm_moments",
    "integrated_gramian",
]


def expm_gramian(A: np.ndarray, Q: np.ndarray, t: float):
    """``(exp(A t), W(t))`` with ``W(t) = int_0^t exp(A s) Q exp(A^T s) ds`` (Eq. 22)."""
    n = A.shape[0]
    H = np.zeros((2 * n, 2 * n))
    H[:n, :n] = -A
    H[:n, n:] = Q
    H[n:, n:] = A.T
    E = sla.expm(H * t)
    F22 = E[n:, n:]
    Phi = F22.T
    W = Phi @ E[:n, n:]
    return Phi, 0.5 * (W + W.T)


def expm_output_gramian(A: np.ndarray, CtC: np.ndarray, t: float) -> np.ndarray:
    """``int_0^t exp(A^T s) CtC exp(A s) ds``."""
    n = A.shape[0]
    H = np.zeros((2 * n, 2 * n))
    H[:n, :n] = -A.T
    H[:n, n:] = CtC
    H[n:, n:] = A
    E = sla.expm(H * t)
    G = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (G + G.T)


def expm_moments(A: np.ndarray, t: float, degree: int) -> list[np.ndarray]:
    """``[int_0^t (s/t)^j exp(A s) ds for j = 0..degree]`` from one block exponential.

    The chain ``[[A, I, 0, ...], [0, 0, I, ...], ...]`` has top-row blocks
    ``F_k = int_0^t exp(A r) (t - r)^(k-1) / (k-1)! dr``; the moments follow by expanding
    ``r^j = (t - (t - r))^j`` binomially.
    """
    n = A.shape[0]
    d = degree + 1
    H = np.zeros(((d + 1) * n, (d + 1) * n))
    H[:n, :n] = A
    eye = np.eye(n)
    for k in range(d):
        H[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = eye
    E = sla.expm(H * t)
    F = [E[:n, (k + 1) * n : (k + 2) * n] for k in range(d)]  # F[k] ~ (t-r)^k / k!
    out = []
    for j in range(d):
        acc = np.zeros((n, n))
        for k in range(j + 1):
            # int exp(A r) (t - r)^k dr = k! F[k]
            acc += comb(j, k) * t ** (j - k) * (-1) ** k * factorial(k) * F[k]
        out.append(acc / t**j)
    return out


def integrated_gramian(A: np.ndarray, W_t: np.ndarray, Q: np.ndarray, t: float) -> np.ndarray:
    """``V = int_0^t W(s) ds`` for ``W(s)`` of :func:`expm_gramian`.

    Integrating ``W' = A W + W A^T + Q`` from 0 to ``t`` gives ``A V + V A^T = W(t) - t Q``, a
    continuous Lyapunov equation with a unique solution when ``A`` is asymptotically stable.
    This is the double integral of Eq. (39) in closed form.
    """
    V = sla.solve_continuous_lyapunov(A, W_t - t * Q)
    return 0.5 * (V + V.T)
