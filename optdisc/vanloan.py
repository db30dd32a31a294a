"""Closed-form integrals of matrix exponentials (Van Loan block exponentials)."""

from __future__ import annotations

from math import comb, factorial

import numpy as np
import scipy.linalg as sla

__all__ = [
    "expm",
    "expm_gramian",
    "expm_output_gramian",
    "expm_moments",
    "integrated_gramian",
]


# Pade coefficients and 1-norm thresholds of Higham (2005), "The scaling and squaring method
# for the matrix exponential revisited", SIAM J. Matrix Anal. Appl. 26(4), Table 2.3.
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
        110880.0, 3960.0, 90.0, 1.0),
}
_B13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
        40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA = ((3, 1.495585217958292e-2), (5, 2.539398330063230e-1), (7, 9.504178996162932e-1),
          (9, 2.097847961257068e0))
_THETA13 = 5.371920351148152e0


def expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with Pade approximants (Higham 2005).

    Written with numpy only: on this project's small matrices ``scipy.linalg.expm`` spends
    most of its time in threaded LAPACK/BLAS calls, which stall when the cores are busy and
    dominate the set-up of a design problem (``python benchmarks/bench_fidelity.py`` times the
    set-up). Agrees with ``scipy.linalg.expm`` to round-off (tested).
    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    eye = np.eye(n)
    norm = np.abs(A).sum(axis=0).max() if n else 0.0
    for m, theta in _THETA:
        if norm <= theta:
            b = _PADE[m]
            powers = [eye, A @ A]  # A^0, A^2, ..., A^(m-1)
            for _ in range((m - 1) // 2 - 1):
                powers.append(powers[-1] @ powers[1])
            U = A @ sum(b[2 * k + 1] * powers[k] for k in range(len(powers)))
            V = sum(b[2 * k] * powers[k] for k in range(len(powers)))
            return np.linalg.solve(V - U, V + U)
    s = max(0, int(np.ceil(np.log2(norm / _THETA13))))
    A = A / 2.0**s
    b = _B13
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
             + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


def expm_gramian(A: np.ndarray, Q: np.ndarray, t: float):
    """``(exp(A t), W(t))`` with ``W(t) = int_0^t exp(A s) Q exp(A^T s) ds`` (Eq. 22)."""
    n = A.shape[0]
    H = np.zeros((2 * n, 2 * n))
    H[:n, :n] = -A
    H[:n, n:] = Q
    H[n:, n:] = A.T
    E = expm(H * t)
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
    E = expm(H * t)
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
    E = expm(H * t)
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
