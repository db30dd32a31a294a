"""Typed solver options: the kinds of value an option takes and the field of an options class.

Each solver of :data:`optdisc.design.SOLVERS` declares its options as a frozen dataclass whose
fields are made by :func:`option`: the default, a one-line doc and the kind of value (its type
and valid range). :func:`optdisc.design.registry.parse_options` checks a mapping of options
against that class, so the API, studies and the CLI refuse an unknown option, a value of the
wrong type or one out of range by one rule and in one message form.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import difflib
import io
import math
import numbers
import os
import sys
import tempfile
from collections.abc import Mapping

import casadi as ca
import numpy as np

from ..errors import SolverOptionError

__all__ = [
    "Kind",
    "Count",
    "Real",
    "Flag",
    "Choice",
    "Pair",
    "IpoptTable",
    "Callback",
    "option",
    "OptionSpec",
    "option_specs",
    "suggest",
    "check_ipopt_options",
]


def _typename(value) -> str:
    return type(value).__name__


def suggest(name: str, known) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``known`` to ``name`` (empty if none)."""
    close = difflib.get_close_matches(str(name), [str(k) for k in known], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class Kind:
    """The kind of value an option takes: :meth:`check` returns the value to use or raises
    :class:`~optdisc.errors.SolverOptionError` naming ``key`` and the value; :attr:`text`
    describes the valid values in words (for docs and help)."""

    text = "a value"
    #: Whether a study file (TOML) can hold a value of this kind.
    toml = True

    def check(self, value, key: str):  # pragma: no cover - every kind overrides it
        raise NotImplementedError


def _is_int(value) -> bool:
    return isinstance(value, (numbers.Integral, np.integer)) and not isinstance(
        value, (bool, np.bool_))


def _is_real(value) -> bool:
    return isinstance(value, (numbers.Real, np.number)) and not isinstance(
        value, (bool, np.bool_, complex, np.complexfloating))


@dataclasses.dataclass(frozen=True)
class Count(Kind):
    """An integer of at least ``low`` (an iteration limit: at least one iteration)."""

    low: int = 1

    @property
    def text(self) -> str:
        return f"integer >= {self.low}"

    def check(self, value, key: str) -> int:
        if not _is_int(value):
            raise SolverOptionError(f"{key} must be an integer, got {value!r} "
                                    f"({_typename(value)})")
        if value < self.low:
            raise SolverOptionError(f"{key} must be >= {self.low}, got {value!r}")
        return int(value)


@dataclasses.dataclass(frozen=True)
class Real(Kind):
    """A finite real number in ``[low, high]`` (``strict``: ``low`` itself excluded; ``None``:
    no bound)."""

    low: float | None = None
    high: float | None = None
    strict: bool = False

    @property
    def text(self) -> str:
        if self.low is not None and self.high is not None:
            return f"number in [{self.low:g}, {self.high:g}]"
        if self.low is not None:
            return f"number {'>' if self.strict else '>='} {self.low:g}"
        return "finite number"

    def check(self, value, key: str) -> float:
        if not _is_real(value):
            raise SolverOptionError(f"{key} must be a number, got {value!r} "
                                    f"({_typename(value)})")
        v = float(value)
        if not math.isfinite(v):
            raise SolverOptionError(f"{key} must be finite, got {value!r}")
        low_ok = self.low is None or (v > self.low if self.strict else v >= self.low)
        if not (low_ok and (self.high is None or v <= self.high)):
            if self.low is not None and self.high is not None and not self.strict:
                raise SolverOptionError(f"{key} must lie in [{self.low:g}, {self.high:g}], got "
                                        f"{value!r}")
            raise SolverOptionError(f"{key} must be a {self.text}, got {value!r}")
        return v


@dataclasses.dataclass(frozen=True)
class Flag(Kind):
    """``True`` or ``False``."""

    text = "boolean"

    def check(self, value, key: str) -> bool:
        if not isinstance(value, (bool, np.bool_)):
            raise SolverOptionError(f"{key} must be true or false, got {value!r} "
                                    f"({_typename(value)})")
        return bool(value)


@dataclasses.dataclass(frozen=True)
class Choice(Kind):
    """One of the strings ``values`` (``booleans``: ``True`` and ``False`` stand for the first
    and the last)."""

    values: tuple[str, ...]
    booleans: bool = False

    @property
    def text(self) -> str:
        names = ", ".join(f'"{v}"' for v in self.values[:-1]) + f' or "{self.values[-1]}"'
        return names + (" (or a boolean)" if self.booleans else "")

    def check(self, value, key: str) -> str:
        if self.booleans and isinstance(value, (bool, np.bool_)):
            return self.values[0] if value else self.values[-1]
        if not isinstance(value, str) or value not in self.values:
            raise SolverOptionError(
                f"{key} must be one of {', '.join(map(repr, self.values))}, got {value!r}"
                f"{suggest(value, self.values) if isinstance(value, str) else ''}")
        return value


@dataclasses.dataclass(frozen=True)
class Pair(Kind):
    """Two finite numbers ``(lo, hi)`` with ``lo < hi`` (a box on every coefficient)."""

    text = "pair [lo, hi] of numbers, lo < hi"

    def check(self, value, key: str) -> tuple[float, float]:
        if isinstance(value, (str, Mapping)) or not hasattr(value, "__len__") or len(value) != 2:
            raise SolverOptionError(f"{key} must be a pair [lo, hi], got {value!r}")
        lo, hi = (Real().check(v, f"{key}[{i}]") for i, v in enumerate(value))
        if not lo < hi:
            raise SolverOptionError(f"{key} must have lo < hi, got {value!r}")
        return lo, hi


@dataclasses.dataclass(frozen=True)
class IpoptTable(Kind):
    """A table of IPOPT's own options, each checked by IPOPT
    (:func:`check_ipopt_options`)."""

    text = "table of IPOPT's own options"

    def check(self, value, key: str) -> dict:
        check_ipopt_options(value, key)
        return dict(value)


@dataclasses.dataclass(frozen=True)
class Callback(Kind):
    """A callable (API only: a study file cannot hold one)."""

    text = "callable"
    toml = False

    def check(self, value, key: str):
        if not callable(value):
            raise SolverOptionError(f"{key} must be callable, got {value!r} "
                                    f"({_typename(value)})")
        return value


def option(default, doc: str, kind: Kind, *, nullable: bool = False, cli: str | None = None):
    """A field of a solver's options dataclass.

    Parameters
    ----------
    default
        The value when the option is not given (``None``: the solver's own rule, told by
        ``doc``).
    doc : str
        One line: what the option does.
    kind : Kind
        The type and valid range of a value.
    nullable : bool
        ``None`` is a value with a meaning of its own (told by ``doc``). Elsewhere ``None``
        stands for the default.
    cli : str, optional
        The ``optdisc design`` flag that sets the option, when there is one.
    """
    return dataclasses.field(default=default, metadata={
        "doc": doc, "kind": kind, "nullable": nullable or default is None, "cli": cli})


@dataclasses.dataclass(frozen=True)
class OptionSpec:
    """One option of a solver: its name, type annotation, default, one-line doc, kind of
    value, whether ``None`` is valid and the CLI flag that sets it (``None``: none)."""

    name: str
    type: str
    default: object
    doc: str
    kind: Kind
    nullable: bool
    cli: str | None

    def check(self, value, key: str | None = None):
        """``value`` checked against the option's kind, naming ``key`` (default: the option's
        name) in the error; ``None`` is kept where it is a value of the option
        (:attr:`nullable`) and stands for the default elsewhere."""
        if value is None:
            return None if self.nullable else self.default
        return self.kind.check(value, self.name if key is None else key)


def option_specs(options_class) -> tuple[OptionSpec, ...]:
    """The :class:`OptionSpec` of every field of a solver's options dataclass, in order."""
    return tuple(
        OptionSpec(f.name, str(f.type), f.default, f.metadata["doc"], f.metadata["kind"],
                   f.metadata["nullable"], f.metadata["cli"])
        for f in dataclasses.fields(options_class))


def _flush_c_stdout() -> None:
    """``fflush(NULL)``: C's buffered output reaches its file descriptors now."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to call: nothing buffered
        pass


#: What CasADi's type assertion on an IPOPT option value asks for, in words.
_IPOPT_TYPES = {"is_double()": "a number", "is_int()": "an integer", "is_string()": "a string"}


def check_ipopt_options(opts, key: str = "ipopt") -> None:
    """Refuse IPOPT options that IPOPT does not know or whose value it refuses, naming
    ``key.option``, the value and IPOPT's reason: each option is tried on a one-variable
    problem (IPOPT's own check, whose report it prints on the C-level stdout, captured here).

    Raises
    ------
    SolverOptionError
    """
    if not isinstance(opts, dict):
        raise SolverOptionError(f"{key} must be a table of IPOPT options, got "
                                f"{opts!r} ({type(opts).__name__})")
    x = ca.SX.sym("x")
    for name, value in opts.items():
        where = f"{key}.{name}"
        if not isinstance(name, str):
            raise SolverOptionError(f"{key}: IPOPT option names are strings, got {name!r}")
        if not isinstance(value, (bool, str, int, float)):
            raise SolverOptionError(f"{where} must be a number, string or boolean, got "
                                    f"{value!r} ({type(value).__name__})")
        if isinstance(value, float) and not math.isfinite(value):
            raise SolverOptionError(f"{where} must be finite, got {value!r}")
        with tempfile.TemporaryFile(mode="w+b") as out:
            sys.stdout.flush()  # Python's buffered text goes out before fd 1 is redirected
            saved = os.dup(1)
            text = io.StringIO()  # CasADi prints IPOPT's report through sys.stdout
            try:
                os.dup2(out.fileno(), 1)
                with contextlib.redirect_stdout(text):
                    ca.nlpsol("ipopt_option_check", "ipopt", {"x": x, "f": x * x},
                              {"ipopt": {"print_level": 0, "sb": "yes", name: value},
                               "print_time": False})
                failure = None
            except RuntimeError as exc:
                failure = str(exc).strip()
            finally:
                _flush_c_stdout()  # IPOPT's report is in C's stdout buffer (a pipe: full)
                os.dup2(saved, 1)
                os.close(saved)
            if failure is None:
                continue
            out.seek(0)
            printed = text.getvalue() + out.read().decode(errors="replace")
            report = [line.strip() for line in printed.splitlines()
                      if line.strip() and not line.startswith("#")]
        if "No such IPOPT option" in failure:
            raise SolverOptionError(f"{where} = {value!r}: IPOPT has no option {name!r}")
        wanted = next((w for a, w in _IPOPT_TYPES.items() if a in failure), None)
        if wanted is not None or "type mismatch" in failure:
            raise SolverOptionError(
                f"{where} = {value!r}: IPOPT's option {name!r} takes "
                f"{wanted or 'a value of another type (a number or a string)'}")
        detail = "; ".join(report[:1] + report[-1:]) if report else failure.splitlines()[-1]
        raise SolverOptionError(f"{where} = {value!r} is refused by IPOPT: {detail}")
