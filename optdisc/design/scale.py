"""The reference J that every J-space tolerance of the solvers is relative to.

J carries units: the output's squared (the error weight M is ``C^T C`` in output units), and
through the input model the input's. Scaling the output matrix by ``s`` scales J, its gradient
and its Hessian by ``s^2`` and leaves the minimizing beta unchanged; so does a change of input
units; a diagonal change of state units leaves J itself unchanged (the coefficients act per
state). beta holds dimensionless formula weights, so a tolerance on beta (a step length, a
bound, a trust box) is absolute; a tolerance on J, its gradient or a barrier weighed against
J must be relative to a J. Each solver takes the J of its start, ``J_ref``
(:func:`reference_J`), and works on ``J / J_ref``: the NLP objectives handed to IPOPT, the
gradient tests (``|dJ/dbeta|_inf <= tol J_ref``), the barrier starts. ``J_ref`` scales
exactly with J (it is not rounded, e.g. to a power of two: a rounded reference differs from
the scaled one by up to a factor 2, which changes IPOPT's constrained path). Other tests are
relative to the current J (the line searches' rounding slack, the relative change in J).
"""

from __future__ import annotations

import math

__all__ = ["reference_J"]


def reference_J(J0: float) -> float:
    """The reference J of a design started where J is ``J0``: ``J0`` itself; 1 where ``J0`` is
    zero or not finite (no scale to take: a zero J at a stable start is already its
    minimum)."""
    J0 = float(J0)
    if not (math.isfinite(J0) and J0 > 0.0):
        return 1.0
    return J0
