"""The one-step family (Eq. 47): ``x_{k+1} = x_k + dt B x'_k`` with a coefficient per state."""

from __future__ import annotations

import casadi as ca
import numpy as np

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

__all__ = ["OneStepFamily", "ONE_STEP"]


class OneStepFamily(FormulaFamily):
    """``x_{k+1} = x_k + dt diag(beta) x'_k`` (Eq. 47); ``beta = 1`` is forward Euler.

    The augmented state keeps no previous frame, so ``Phi`` is the identity on ``x_hat`` and
    ``N = dt [A S_xhat + B U_s]``.
    """

    name = "one-step"
    steps = 1
    lags = 0
    description = "one-step formulas x+ = x + dt B x'_k (Eq. 47)"
    update_text = "x_{k+1} = x_k + dt*beta .* xdot_k"
    members = (Formula("euler", 1, 1.0, "forward Euler, one-step, beta = 1", "one-step"),
               Formula("ab1", 1, 1.0, "Adams-Bashforth 1 (forward Euler), beta = 1",
                       "one-step"))

    def coefficient_range(self) -> tuple[float, float]:
        """``(0, 2/c)`` with ``c = FAST_MODE_STEP``: on ``x' = lambda x`` with ``lambda dt =
        -c`` the formula is ``z = 1 - beta c``, inside the unit circle iff ``0 < beta <
        2/c``, for every mode up to ``c``. Euler (1) lies well inside (0, 6)."""
        return (0.0, 2.0 / FAST_MODE_STEP)

    def coefficients(self, beta, n: int) -> np.ndarray:
        return np.asarray(beta, dtype=float).reshape(1, n)

    def parameters_from_coefficients(self, B, n: int) -> np.ndarray:
        return check_beta(np.asarray(B, dtype=float).reshape(-1), n)

    def matrices(self, ctx: FrameContext) -> FamilyMatrices:
        lay, dt = ctx.layout, ctx.dt
        n, size = lay.xhat.size, lay.size
        Phi = np.zeros((size, size))
        Phi[np.ix_(lay.xhat, lay.xhat)] = np.eye(n)
        N = np.zeros((n, size))
        N[:, lay.xhat] = dt * ctx.A
        N[:, lay.eta] = dt * ctx.B @ ctx.Us_eta
        return FamilyMatrices(Phi, self.coefficient_matrix(lay, n), N, None)

    def frame_function(self, n: int) -> ca.Function:
        inputs = x, xd, _, beta, dt = frame_inputs(n, n, n)
        return frame_function("one_step_frame", inputs, x + dt * beta * xd)


#: The registered one-step family.
ONE_STEP = OneStepFamily()
