"""The exact discretization of the linearized plant as a formula family: the reference the
open formulas are compared with (the ZOH equivalent a linear simulator would run)."""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .base import FamilyMatrices, FormulaFamily

__all__ = ["ExactZOH"]


class ExactZOH(FormulaFamily):
    """The exactly discretized linearized plant, ``x_hat+ = e^(A dt) x_hat + int_0^dt
    e^(A s) ds B u_f,k``: what a linear simulator would run (the ZOH equivalent), fed the same
    sampled prefilter output. A reference, not an open formula: no free coefficient."""

    name = "exact-zoh"
    steps = 1
    lags = 0
    description = "exactly discretized linearized plant (ZOH equivalent)"

    def parameter_names(self, state_names):
        return ()

    def check_parameters(self, beta, state_names):
        return np.zeros(0)

    def matrices(self, ctx):
        lay, n, m = ctx.layout, ctx.A.shape[0], ctx.B.shape[1]
        E = sla.expm(np.block([[ctx.A, ctx.B], [np.zeros((m, n + m))]]) * ctx.dt)
        Phi = np.zeros((lay.size, lay.size))
        Phi[np.ix_(lay.xhat, lay.xhat)] = E[:n, :n]
        Phi[lay.xhat, :] += E[:n, n:] @ ctx.Us
        return FamilyMatrices(Phi, np.zeros((lay.size, 0)), np.zeros((0, lay.size)), None)
