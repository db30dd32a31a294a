"""One- and two-step open integration formulas (Eqs. 47-50) and their registry of named
members."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np

from .errors import ConfigError, DimensionError, ParameterValueError

__all__ = ["Formula", "FORMULAS", "get_formula", "step_function", "check_beta", "check_steps"]


def check_steps(steps) -> int:
    """Validate the number of steps of the formula family (1: Eq. 47, 2: Eqs. 48-50)."""
    if steps not in (1, 2):
        raise ConfigError(f"steps must be 1 or 2, got {steps!r}")
    return int(steps)


def check_beta(beta, n: int, names=None) -> np.ndarray:
    """Return ``beta`` as a float vector of length ``n`` (a scalar is broadcast); booleans and
    complex numbers are refused."""
    kinds = ({beta.dtype.kind} if isinstance(beta, np.ndarray)
             else {np.asarray(v).dtype.kind for v in np.asarray(beta, dtype=object).ravel()})
    try:
        arr = np.asarray(beta, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if kinds & {"b", "c"}:
        what = "booleans" if "b" in kinds else "complex numbers"
        raise ParameterValueError(f"beta must be real numbers, not {what}: got {beta!r}")
    if arr is None:
        raise ParameterValueError(f"beta must be real numbers, got {beta!r}")
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim != 1:
        raise DimensionError(f"beta must be a vector, got an array of shape {arr.shape}")
    if arr.size != n:
        label = f" ({', '.join(names)})" if names is not None else ""
        raise DimensionError(f"beta has {arr.size} entries, expected one per state: {n}{label}")
    if not np.all(np.isfinite(arr)):
        raise ParameterValueError(f"beta is not finite: {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Formula:
    """A named member of the one- or two-step family.

    ``x_{k+1} = x_k + dt [B x'_k + (I - B) x'_{k-1}]`` for ``steps == 2`` (J. M. Smith's
    T-integration per state) and ``x_{k+1} = x_k + dt B x'_k`` for ``steps == 1``, with the
    same coefficient ``beta`` on every state.
    """

    name: str
    steps: int
    beta: float
    description: str

    def beta_vector(self, n: int) -> np.ndarray:
        """The coefficient vector for ``n`` states."""
        return np.full(n, float(self.beta))


FORMULAS = MappingProxyType(
    {
        f.name: f
        for f in (
            Formula("euler", 1, 1.0, "forward Euler, one-step, beta = 1"),
            Formula("ab2", 2, 1.5, "Adams-Bashforth 2: x+ = x + dt (1.5 x'_k - 0.5 x'_{k-1})"),
            Formula("euler2", 2, 1.0, "forward Euler written as a two-step member (beta = 1)"),
            Formula(
                "ab2-half", 2, 1.25,
                "two-step member half way between Euler and AB2 (beta = 1.25)",
            ),
        )
    }
)


def get_formula(name: str) -> Formula:
    """Look up a named formula; the error lists the known names."""
    key = str(name).lower()
    if key not in FORMULAS:
        raise ConfigError(f"unknown formula {name!r}; known formulas: {', '.join(FORMULAS)}")
    return FORMULAS[key]


def step_function(steps: int, n: int) -> ca.Function:
    """The update of one real-time frame as a named CasADi ``Function``.

    Inputs ``x`` (state), ``xdot`` (derivative at this frame), ``xdot_prev`` (derivative of
    the previous frame; ignored by the one-step formula), ``beta`` (per-state coefficients) and
    ``dt``; output ``x_next``.
    """
    steps = check_steps(steps)
    x = ca.SX.sym("x", n)
    xd = ca.SX.sym("xdot", n)
    xdp = ca.SX.sym("xdot_prev", n)
    beta = ca.SX.sym("beta", n)
    dt = ca.SX.sym("dt")
    if steps == 1:
        x_next = x + dt * beta * xd
        name = "one_step_frame"
    else:
        x_next = x + dt * (beta * xd + (1 - beta) * xdp)
        name = "two_step_frame"
    return ca.Function(
        name, [x, xd, xdp, beta, dt], [x_next],
        ["x", "xdot", "xdot_prev", "beta", "dt"], ["x_next"],
    )
