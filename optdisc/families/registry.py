"""The registry of formula families and of their named classical members.

:data:`FAMILIES` lists the families (one module each: :mod:`optdisc.families.one_step`,
:mod:`optdisc.families.two_step`; the interface is :class:`optdisc.families.base.FormulaFamily`);
:data:`FORMULAS` their classical members by name. Adding a family means writing its module
and adding it to :data:`FAMILIES`; everything else (the CLI's ``--steps`` and ``--formula``
choices, study validation, the design problem, the stable start, simulation and code
generation) reads it from here.
"""

from __future__ import annotations

from types import MappingProxyType

import casadi as ca
import numpy as np

from ..errors import ConfigError
from .base import Formula, FormulaFamily, check_beta
from .multistep import MAX_STEPS, MULTISTEP_FAMILIES, STRUCTURES, family_name
from .one_step import ONE_STEP
from .two_step import TWO_STEP

__all__ = [
    "FAMILIES",
    "FORMULAS",
    "Formula",
    "FormulaFamily",
    "get_family",
    "family_for",
    "default_order",
    "get_formula",
    "step_choices",
    "check_steps",
    "step_function",
    "check_beta",
]

#: Formula families by name.
FAMILIES = MappingProxyType({f.name: f for f in (ONE_STEP, TWO_STEP, *MULTISTEP_FAMILIES)})

#: Named classical members of every family.
FORMULAS = MappingProxyType({m.name: m for f in FAMILIES.values() for m in f.members})


def step_choices() -> tuple[int, ...]:
    """The numbers of steps a family is registered for (the CLI's ``--steps`` choices)."""
    return tuple(sorted({f.steps for f in FAMILIES.values()}))


def default_order(steps: int) -> int:
    """The default order level of ``steps`` steps: 0 (free) for one step, 1 (consistent)
    otherwise, as the paper's two families."""
    return 0 if int(steps) == 1 else 1


def family_for(steps, order=None, structure: str = "diagonal") -> FormulaFamily:
    """The registered family of ``steps`` steps (1..4) with the order conditions up to
    ``order`` (default :func:`default_order`) and ``structure`` (``"diagonal"`` or
    ``"full"``): the paper's one-step family for (1, 0, diagonal), its two-step family for
    (2, 1, diagonal), an :class:`optdisc.families.multistep.MultistepFamily` otherwise.

    Raises
    ------
    ConfigError
        ``steps`` outside 1..4, ``order`` outside 0..steps, an unknown ``structure``.
    """
    s = check_steps(steps)
    if order is None:
        order = default_order(s)
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not (
            0 <= order <= s):
        raise ConfigError(f"order must be an integer from 0 to the number of steps ({s}), "
                          f"got {order!r}")
    if structure not in STRUCTURES:
        raise ConfigError(f"structure must be one of {', '.join(STRUCTURES)}, got "
                          f"{structure!r}")
    if (s, int(order), structure) == (1, 0, "diagonal"):
        return ONE_STEP
    if (s, int(order), structure) == (2, 1, "diagonal"):
        return TWO_STEP
    return FAMILIES[family_name(s, int(order), structure)]


def get_family(key) -> FormulaFamily:
    """The family named ``key`` (``"two-step"``), registered for ``key`` steps (``2``), or
    ``key`` itself when it is a :class:`FormulaFamily` (an unregistered family works
    everywhere a registered one does)."""
    if isinstance(key, FormulaFamily):
        return key
    if isinstance(key, str):
        if key in FAMILIES:
            return FAMILIES[key]
        raise ConfigError(f"unknown formula family {key!r}; known families: "
                          f"{', '.join(FAMILIES)}")
    return family_for(key)


def _bad_steps(steps) -> ConfigError:
    choices = " or ".join(str(s) for s in step_choices())
    return ConfigError(f"steps must be {choices}, got {steps!r}")


def check_steps(steps) -> int:
    """Validate a number of steps against the registered families (1: Eq. 47, 2: Eqs.
    48-50, 3 and 4: :mod:`optdisc.families.multistep`)."""
    if isinstance(steps, (str, bool)) or not isinstance(steps, (int, np.integer, float)):
        raise _bad_steps(steps)
    try:
        ok = float(steps) == int(steps) and 1 <= int(steps) <= MAX_STEPS
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise _bad_steps(steps)
    return int(steps)


def get_formula(name: str) -> Formula:
    """Look up a named formula; the error lists the known names."""
    key = str(name).lower()
    if key not in FORMULAS:
        raise ConfigError(f"unknown formula {name!r}; known formulas: {', '.join(FORMULAS)}")
    return FORMULAS[key]


def step_function(steps, n: int) -> ca.Function:
    """The update of one real-time frame as a named CasADi ``Function`` (the family's
    :meth:`~optdisc.families.base.FormulaFamily.frame_function`).

    Inputs ``x`` (state), ``xdot`` (derivative at this frame), ``xdot_prev`` (derivative of
    the previous frame; ignored by the one-step formula), ``beta`` (per-state coefficients) and
    ``dt``; output ``x_next``.
    """
    return get_family(steps).frame_function(n)
