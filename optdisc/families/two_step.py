"""The two-step family under Eq. (50): ``x_{k+1} = x_k + dt [B x'_k + (I - B) x'_{k-1}]``."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ParameterValueError
from .base import (
    FAST_MODE_STEP,
    FamilyMatrices,
    Formula,
    FormulaFamily,
    FrameContext,
    check_beta,
    frame_function,
    frame_inputs,
)

__all__ = ["TwoStepFamily", "TWO_STEP"]


class TwoStepFamily(FormulaFamily):
    """J. M. Smith's T-integration per state: ``x_{k+1} = x_k + dt [diag(beta) x'_k +
    diag(1 - beta) x'_{k-1}]`` (Eqs. 48-50); ``beta = 1.5`` is Adams-Bashforth 2.

    The consistency condition ``beta_{k-1} = 1 - beta_k`` leaves one free coefficient per
    state: the ``x'_{k-1}`` part is in ``Phi`` and ``N = dt [A (S_k - S_{k-1}) + B (U_s -
    U_s,prev)]``. The augmented state keeps ``x_hat_{k-1}`` and the previous frame's values
    of the states the sampled input reads (Eq. 55).
    """

    name = "two-step"
    steps = 2
    lags = 1
    description = "two-step formulas x+ = x + dt [B x'_k + (I - B) x'_{k-1}] (Eqs. 48-50)"
    update_text = "x_{k+1} = x_k + dt*(beta .* xdot_k + (1 - beta) .* xdot_{k-1})"
    members = (
        Formula("ab2", 2, 1.5, "Adams-Bashforth 2: x+ = x + dt (1.5 x'_k - 0.5 x'_{k-1})",
                "two-step"),
        Formula("euler2", 2, 1.0, "forward Euler written as a two-step member (beta = 1)",
                "two-step"),
        Formula("ab2-half", 2, 1.25,
                "two-step member half way between Euler and AB2 (beta = 1.25)", "two-step"),
    )

    order = 1

    def coefficient_range(self) -> tuple[float, float]:
        """``(1 - 1/c, 1/c + 1/2)`` with ``c = FAST_MODE_STEP``: on ``x' = lambda x`` with
        ``lambda dt = -c`` the formula is ``z^2 - (1 - beta c) z + c (1 - beta) = 0``, whose
        roots lie inside the unit circle (Jury) iff ``|c (1 - beta)| < 1`` and ``2 + c - 2
        beta c > 0``; the interval shrinks as ``c`` grows, so it holds for every mode up to
        ``c``. AB2 (1.5) and Euler (1) lie well inside (-2, 3.5)."""
        c = FAST_MODE_STEP
        return (1.0 - 1.0 / c, 1.0 / c + 0.5)

    def coefficients(self, beta, n: int) -> np.ndarray:
        b = np.asarray(beta, dtype=float).reshape(n)
        return np.vstack([b, 1.0 - b])

    def parameters_from_coefficients(self, B, n: int) -> np.ndarray:
        B = np.asarray(B, dtype=float).reshape(2, n)
        worst = float(np.max(np.abs(B.sum(axis=0) - 1.0)))
        if not worst <= 1e-12:
            raise ParameterValueError(
                f"two-step coefficients must satisfy B_0 + B_1 = I (Eq. 50); off by {worst:.3g}"
                "; give --order 0 for the free two-step family")
        return check_beta(B[0], n)

    def matrices(self, ctx: FrameContext) -> FamilyMatrices:
        lay, dt, A, B = ctx.layout, ctx.dt, ctx.A, ctx.B
        n, size, m = lay.xhat.size, lay.size, ctx.Us_eta.shape[0]
        xhat, xhat_prev, hist, eta = lay.xhat, lay.xhat_prev, lay.hist, lay.eta
        Us = ctx.Us
        Us_prev = np.zeros((m, size))  # u_f,k-1 from the history block
        Us_prev[:, hist] = ctx.Us_eta[:, ctx.input_reads]
        Phi = np.zeros((size, size))
        Phi[np.ix_(xhat, xhat)] = np.eye(n)
        Phi[np.ix_(xhat, xhat_prev)] = dt * A
        Phi[xhat, :] += dt * B @ Us_prev
        Phi[np.ix_(xhat_prev, xhat)] = np.eye(n)
        Phi[np.ix_(hist, eta[ctx.input_reads])] = np.eye(hist.size)
        N = np.zeros((n, size))
        N[:, xhat] = dt * A
        N[:, xhat_prev] = -dt * A
        N += dt * B @ (Us - Us_prev)
        S_prev = np.zeros((n, size))
        S_prev[:, xhat_prev] = np.eye(n)
        return FamilyMatrices(Phi, self.coefficient_matrix(lay, n), N, S_prev)

    def frame_function(self, n: int) -> ca.Function:
        inputs = x, xd, xdp, beta, dt = frame_inputs(n, n, n)
        return frame_function("two_step_frame", inputs,
                              x + dt * (beta * xd + (1 - beta) * xdp))


#: The registered two-step family.
TWO_STEP = TwoStepFamily()
