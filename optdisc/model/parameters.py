"""Named, unit-carrying model parameters and the checking of user overrides."""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from ..errors import ParameterValueError, UnknownParameterError

__all__ = ["Parameter", "resolve_parameters", "parse_value", "is_parameter_name"]

#: A parameter name: a Python identifier, or a structured name of identifiers joined by dots
#: with optional integer subscripts, as FMUs of Modelica models name their parameters
#: (``spring.c``, ``body.r_0[1]``).
_NAME = re.compile(r"[A-Za-z_]\w*(\[\d+(,\d+)*\])?(\.[A-Za-z_]\w*(\[\d+(,\d+)*\])?)*")


def is_parameter_name(name) -> bool:
    """True when ``name`` can name a parameter: an ASCII Python identifier, or identifiers
    joined by dots with optional integer subscripts (``spring.c``, ``body.r_0[1]``)."""
    return isinstance(name, str) and _NAME.fullmatch(name) is not None and name.isascii()


@dataclass(frozen=True)
class Parameter:
    """One named model parameter.

    Parameters
    ----------
    name : str
        Identifier used in overrides (``--set name=value``); a structured name
        (``spring.c``, ``body.r_0[1]``) is accepted too.
    value : float or str
        Default value. A string value makes the parameter a model *option*; then ``choices``
        lists the allowed values.
    unit : str
        Unit of the value (free text, e.g. ``"rad/s"``); ``""`` for dimensionless.
    description : str
        One line for reports.
    choices : tuple of str, optional
        Allowed values of an option parameter.
    """

    name: str
    value: float | str
    unit: str = ""
    description: str = ""
    choices: tuple[str, ...] | None = None

    def __post_init__(self):
        if not is_parameter_name(self.name):
            raise ParameterValueError(f"parameter name {self.name!r} is not an identifier")
        if self.choices is not None:
            if self.value not in self.choices:
                raise ParameterValueError(
                    f"parameter {self.name}: default {self.value!r} not in {self.choices}"
                )
        else:
            object.__setattr__(self, "value", _check_number(self.name, self.value))

    def with_value(self, value) -> Parameter:
        """Return a copy with ``value`` checked (and parsed from a string if needed)."""
        if self.choices is not None:
            v = str(value)
            if v not in self.choices:
                raise ParameterValueError(
                    f"parameter {self.name}: {v!r} is not one of {', '.join(self.choices)}"
                )
            return Parameter(self.name, v, self.unit, self.description, self.choices)
        return Parameter(self.name, parse_value(self.name, value), self.unit, self.description)


def _check_number(name, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterValueError(f"parameter {name}: value {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterValueError(f"parameter {name}: value {value!r} is not finite")
    return v


def parse_value(name: str, value) -> float:
    """Parse ``value`` (number or string) as a finite float, naming ``name`` on failure."""
    if isinstance(value, str):
        try:
            v = float(value)
        except ValueError:
            raise ParameterValueError(
                f"parameter {name}: {value!r} is not a number"
            ) from None
        return _check_number(name, v)
    return _check_number(name, value)


def resolve_parameters(
    declared: Iterable[Parameter], overrides: Mapping[str, object] | None = None
) -> dict[str, Parameter]:
    """Apply ``overrides`` to the ``declared`` parameters.

    Returns a dict ``name -> Parameter`` in declaration order. Raises
    :class:`UnknownParameterError` for a name that is not declared (with the closest
    match suggested) and :class:`ParameterValueError` for a bad value.
    """
    params = {p.name: p for p in declared}
    for key, value in (overrides or {}).items():
        if key not in params:
            close = difflib.get_close_matches(key, list(params), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            known = ", ".join(params) or "(none)"
            raise UnknownParameterError(
                f"unknown parameter {key!r}{hint} Known parameters: {known}"
            )
        params[key] = params[key].with_value(value)
    return params
