"""The registry of formula families and of their named classical members.

:data:`FAMILIES` lists the families (one module each: :mod:`optdisc.family_one_step`,
:mod:`optdisc.family_two_step`; the interface is :class:`optdisc.family.FormulaFamily`);
:data:`FORMULAS` their classical members by name. Adding a family means writing its module
and adding it to :data:`FAMILIES`; everything else (the CLI's ``--steps`` and ``--formula``
choices, study validation, the design problem, the stable start, simulation and code
generation) reads it from here.
"""

from __future__ import annotations

from types import MappingProxyType

import casadi as ca

from .errors import ConfigError
from .family import Formula, FormulaFamily, check_beta
from .family_one_step import ONE_STEP
from .family_two_step import TWO_STEP

__all__ = [
    "FAMILIES",
    "FORMULAS",
    "Formula",
    "FormulaFamily",
    "get_family",
    "get_formula",
    "step_choices",
    "check_steps",
    "step_function",
    "check_beta",
]

#: Formula families by name.
FAMILIES = MappingProxyType({f.name: f for f in (ONE_STEP, TWO_STEP)})

#: Named classical members of every family.
FORMULAS = MappingProxyType({m.name: m for f in FAMILIES.values() for m in f.members})


def step_choices() -> tuple[int, ...]:
    """The numbers of steps a family is registered for (the CLI's ``--steps`` choices)."""
    return tuple(sorted({f.steps for f in FAMILIES.values()}))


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
    for f in FAMILIES.values():
        try:
            if not isinstance(key, bool) and bool(key == f.steps):
                return f
        except (TypeError, ValueError):  # an array or another object: not a step count
            break
    raise _bad_steps(key)


def _bad_steps(steps) -> ConfigError:
    choices = " or ".join(str(s) for s in step_choices())
    return ConfigError(f"steps must be {choices}, got {steps!r}")


def check_steps(steps) -> int:
    """Validate a number of steps against the registered families (1: Eq. 47, 2: Eqs.
    48-50)."""
    if isinstance(steps, str):
        raise _bad_steps(steps)
    return int(get_family(steps).steps)


def get_formula(name: str) -> Formula:
    """Look up a named formula; the error lists the known names."""
    key = str(name).lower()
    if key not in FORMULAS:
        raise ConfigError(f"unknown formula {name!r}; known formulas: {', '.join(FORMULAS)}")
    return FORMULAS[key]


def step_function(steps, n: int) -> ca.Function:
    """The update of one real-time frame as a named CasADi ``Function`` (the family's
    :meth:`~optdisc.family.FormulaFamily.frame_function`).

    Inputs ``x`` (state), ``xdot`` (derivative at this frame), ``xdot_prev`` (derivative of
    the previous frame; ignored by the one-step formula), ``beta`` (per-state coefficients) and
    ``dt``; output ``x_next``.
    """
    return get_family(steps).frame_function(n)
