"""Design-study files (TOML): the plant, frame rates, formulas, solvers, environment and scenario.

A study file describes every design and evaluation of one study; :func:`load_study` reads and
validates it up front, and every error names the offending key and value (with the closest
known key when a key is misspelt). The format, section by section::

    name = "rotor-paper"                 # required: identifies the study (and its bundle)
    description = "..."                  # optional
    confirm_large = false                # optional: run more than 10,000 tasks without --yes

    [model]
    ref = "rotor"                        # required: models/ name, path to a .py, pkg.mod:factory,
                                         #   an FMU (.fmu) or a linear model file (.json, .npz)
    parameters = { inflow = "frozen" }   # optional factory keyword overrides

    [design]
    rates = [18, 20, 25]                 # required, frame rates in Hz (non-empty)
    formulas = ["one-step", "two-step"]  # optimized families (default both)
    solvers = ["paper"]                  # keys of optdisc.design.SOLVERS (default: DEFAULT_SOLVER)
    compare = ["euler", "ab2"]           # named classical formulas evaluated (default none)

    [design.options.paper]               # optional options per solver (its options class)
    max_iter = 200

    [environment]                        # optional; keys and defaults of optdisc.Environment
    alpha = 1.0
    hold = "zoh"

    [scenario]                           # optional; time-domain step responses
    rates = [25, 30]                     # rates plotted (default: none, no step responses)
    step = { theta = 0.05236 }           # input step added to the trim value (per input name)
    step_time = 0.05                     # s
    duration = 2.0                       # s

An *envelope study* (:mod:`optdisc.study.envelope_study`) has an ``[envelope]`` table instead of a
scenario: at every rate, the classical formulas, the single-point design, the envelope designs
and a schedule are compared over the operating points of a grid::

    [envelope]
    grid = { Va = [20, 27.5, 35], h = [0, 3000] }   # required: the product, first slowest
    objectives = ["sum", "max"]          # envelope designs (default both; [] for none)
    single_point = true                  # the design at the model's parameters (default)
    schedule = { Va = [20, 27.5, 35] }   # optional: knots of one parameter, increasing

    [envelope.map]                       # optional: heatmaps over a finer grid
    grid = { Va = [20, 35, 16], h = [0, 3000, 7] }  # LO, HI, N per axis (one or two axes)
    rates = [5]                          # of design.rates (default: every rate)

Relative model paths are resolved against the study file's folder.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from ..bundled import study_path
from ..design.registry import DEFAULT_SOLVER, SOLVERS, parse_options
from ..errors import ConfigError, OptdiscError
from ..families.registry import FAMILIES
from ..model.fmi import is_fmu_reference
from ..model.linear_file import is_linear_file_reference
from ..problem.environment import Environment

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = [
    "ModelSpec",
    "DesignSpec",
    "ScenarioSpec",
    "EnvelopeSpec",
    "Study",
    "load_study",
    "parse_study",
    "FORMULA_FAMILIES",
    "ENVIRONMENT_KEYS",
    "check_solver_options",
]

#: Optimized formula families a study may name (:data:`optdisc.families.registry.FAMILIES`), and
#: their
#: number of steps.
FORMULA_FAMILIES = {name: family.steps for name, family in FAMILIES.items()}
#: The families a study designs when it names none: the paper's two.
DEFAULT_FAMILIES = ("one-step", "two-step")

#: Keys of ``[environment]`` (the fields of :class:`optdisc.Environment` that a TOML file can
#: hold: scalars, per-channel lists and strings; LTI prefilters and input models need the API).
ENVIRONMENT_KEYS = (
    "alpha",
    "prefilter_order",
    "prefilter_cutoff_hz",
    "input_pole",
    "input_noise",
    "prefilter_noise",
    "discretization_noise",
    "initial_covariance",
    "hold",
)

_TOP_KEYS = ("name", "description", "confirm_large", "model", "design", "environment",
             "scenario", "envelope")
_MODEL_KEYS = ("ref", "parameters")
_DESIGN_KEYS = ("rates", "formulas", "solvers", "compare", "options")
_SCENARIO_KEYS = ("rates", "step", "step_time", "duration")
_ENVELOPE_KEYS = ("grid", "objectives", "single_point", "schedule", "map")
_MAP_KEYS = ("grid", "rates")
#: Objectives of an envelope study's multi-point designs (:data:`optdisc.envelope.OBJECTIVES`).
ENVELOPE_OBJECTIVES = ("sum", "max")


#: A study name: one path component of letters, digits, ``.``, ``_`` and ``-``, starting with a
#: letter or digit (the default bundle folder is ``results/<name>``).
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")


def check_study_name(name: str, source: str = "") -> str:
    """``name`` if it is a single safe path component (see :data:`_NAME`: no ``/``, ``..``,
    spaces or leading dot), else a :class:`ConfigError` naming it."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ConfigError(
            f"{_where(source, 'name')}: {name!r} is not a valid study name: use letters, "
            "digits, '.', '_' and '-' (at most 128, starting with a letter or digit); it "
            "names the bundle folder results/<name>")
    return name


def _where(source: str, key: str) -> str:
    return f"{source}: {key}" if source else key


def _suggest(key: str, known) -> str:
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_keys(table: Mapping, known, section: str, source: str) -> None:
    for key in table:
        if key not in known:
            label = f"[{section}]" if section else "top level"
            raise ConfigError(
                f"{_where(source, label)}: unknown key {key!r}{_suggest(key, known)}; "
                f"known keys: {', '.join(known)}"
            )


def _typename(value) -> str:
    return type(value).__name__


def _number(value, key: str, source: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(
            f"{_where(source, key)} must be a number, got {value!r} ({_typename(value)})"
        )
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{_where(source, key)} must be finite, got {value!r}")
    if positive and v <= 0:
        raise ConfigError(f"{_where(source, key)} must be positive, got {value!r}")
    return v


def _string(value, key: str, source: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(
            f"{_where(source, key)} must be a string, got {value!r} ({_typename(value)})"
        )
    return value


def _list(value, key: str, source: str) -> list:
    if not isinstance(value, list):
        raise ConfigError(
            f"{_where(source, key)} must be a list, got {value!r} ({_typename(value)})"
        )
    return value


def _table(value, key: str, source: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(
            f"{_where(source, key)} must be a table, got {value!r} ({_typename(value)})"
        )
    return value


def _rates(value, key: str, source: str, *, allow_empty: bool) -> tuple[float, ...]:
    items = _list(value, key, source)
    if not items and not allow_empty:
        raise ConfigError(f"{_where(source, key)} is empty: give at least one frame rate in Hz")
    rates = tuple(_number(v, f"{key}[{i}]", source, positive=True) for i, v in enumerate(items))
    seen: set[float] = set()
    dup = sorted({r for r in rates if r in seen or seen.add(r)})
    if dup:
        raise ConfigError(f"{_where(source, key)} lists {dup} more than once")
    return rates


def _names(value, key: str, source: str, known, *, allow_empty: bool) -> tuple[str, ...]:
    items = _list(value, key, source)
    if not items and not allow_empty:
        raise ConfigError(f"{_where(source, key)} is empty; choose from {', '.join(known)}")
    out = []
    for i, item in enumerate(items):
        name = _string(item, f"{key}[{i}]", source)
        if name not in known:
            raise ConfigError(
                f"{_where(source, f'{key}[{i}]')}: unknown name {name!r}{_suggest(name, known)}; "
                f"known: {', '.join(known)}"
            )
        if name in out:
            raise ConfigError(f"{_where(source, key)} lists {name!r} more than once")
        out.append(name)
    return tuple(out)


def _plain(value, key: str, source: str):
    """TOML values the settings may hold: numbers, strings, booleans, lists of them."""
    if isinstance(value, (bool, int, float, str)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{_where(source, key)} must be finite, got {value!r}")
        return value
    if isinstance(value, list):
        return [_plain(v, f"{key}[{i}]", source) for i, v in enumerate(value)]
    raise ConfigError(
        f"{_where(source, key)} must be a number, string, boolean or list, got {value!r} "
        f"({_typename(value)})"
    )


def check_solver_options(solver: str, options: Mapping, source: str = "") -> dict:
    """Validate the options of ``solver`` against its options class in the solver registry
    (:func:`optdisc.design.registry.parse_options`: the rule of the API and the CLI too).

    Returns
    -------
    dict
        The options as plain TOML/JSON values, as written.

    Raises
    ------
    ConfigError
        An unknown solver; :class:`~optdisc.errors.SolverOptionError` (a ConfigError) for an
        unknown option or a value of the wrong type or range, naming the key
        ``design.options.<solver>.<key>`` and the value.
    """
    if solver not in SOLVERS:
        raise ConfigError(
            f"{_where(source, '[design.options]')}: unknown solver {solver!r}"
            f"{_suggest(solver, SOLVERS)}; known: {', '.join(SOLVERS)}"
        )
    if not isinstance(options, Mapping):
        raise ConfigError(f"{_where(source, f'design.options.{solver}')} must be a table, got "
                          f"{options!r} ({_typename(options)})")
    parse_options(solver, options, prefix=_where(source, f"design.options.{solver}."),
                  where=_where(source, f"[design.options.{solver}]") + ": ")
    return {k: dict(v) if isinstance(v, Mapping) else list(v) if isinstance(v, list) else v
            for k, v in options.items()}


@dataclass(frozen=True)
class ModelSpec:
    """The plant: a model reference and factory keyword overrides (plain TOML values)."""

    ref: str
    parameters: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.ref, str) or not self.ref.strip():
            raise ConfigError(f"model.ref must be a non-empty string, got {self.ref!r}")
        if not isinstance(self.parameters, Mapping):
            raise ConfigError(f"model.parameters must be a table, got {self.parameters!r}")
        for k, v in self.parameters.items():
            _plain(v, f"model.parameters.{k}", "")


@dataclass(frozen=True)
class DesignSpec:
    """Frame rates, optimized families, solvers, classical formulas and solver options."""

    rates: tuple[float, ...]
    formulas: tuple[str, ...] = DEFAULT_FAMILIES
    solvers: tuple[str, ...] = (DEFAULT_SOLVER,)
    compare: tuple[str, ...] = ()
    options: Mapping[str, Mapping[str, object]] = field(default_factory=dict)

    def __post_init__(self):
        from ..families.registry import FORMULAS

        _rates(list(self.rates), "design.rates", "", allow_empty=False)
        _names(list(self.formulas), "design.formulas", "", FORMULA_FAMILIES, allow_empty=True)
        _names(list(self.solvers), "design.solvers", "", SOLVERS, allow_empty=True)
        _names(list(self.compare), "design.compare", "", FORMULAS, allow_empty=True)
        if self.formulas and not self.solvers:
            raise ConfigError("design.solvers is empty but design.formulas asks for designs")
        if not (self.formulas and self.solvers) and not self.compare:
            raise ConfigError("the study has nothing to do: no formulas/solvers and no compare")
        for solver, opts in self.options.items():
            check_solver_options(solver, opts)


@dataclass(frozen=True)
class ScenarioSpec:
    """The time-domain scenario: input step (added to the trim input), its time, the horizon and
    the frame rates whose step responses are plotted."""

    rates: tuple[float, ...] = ()
    step: Mapping[str, float] = field(default_factory=dict)
    step_time: float = 0.05
    duration: float = 2.0

    def __post_init__(self):
        _rates(list(self.rates), "scenario.rates", "", allow_empty=True)
        for k, v in self.step.items():
            _number(v, f"scenario.step.{k}", "")
        _number(self.step_time, "scenario.step_time", "")
        if self.step_time < 0:
            raise ConfigError(f"scenario.step_time must be >= 0, got {self.step_time!r}")
        _number(self.duration, "scenario.duration", "", positive=True)
        if self.rates and not self.step:
            raise ConfigError(
                "scenario.step: missing: the step responses at scenario.rates need an input "
                "step, e.g. step = { theta = 0.0524 } (added to the trim input; a number applies "
                "to every input)"
            )
        if self.step_time >= self.duration:
            raise ConfigError(
                f"scenario.step_time ({self.step_time!r}) must be before the end of the horizon "
                f"(scenario.duration = {self.duration!r})"
            )
        from ..analysis.simulate import MAX_FRAMES

        if self.rates and self.duration * max(self.rates) > MAX_FRAMES:
            raise ConfigError(
                f"scenario.duration = {self.duration:g} s at {max(self.rates):g} Hz needs "
                f"{math.ceil(self.duration * max(self.rates)):,} frames, more than the "
                f"simulation's limit of {MAX_FRAMES:,}; shorten the horizon (at most "
                f"{MAX_FRAMES / max(self.rates):g} s at that rate)")


def _values(value, key: str, source: str, *, increasing: bool = False) -> tuple[float, ...]:
    """A non-empty list of finite numbers without repeats (strictly increasing if asked)."""
    items = _list(value, key, source)
    if not items:
        raise ConfigError(f"{_where(source, key)} is empty: give at least one value")
    vals = tuple(_number(v, f"{key}[{i}]", source) for i, v in enumerate(items))
    if len(set(vals)) != len(vals):
        raise ConfigError(f"{_where(source, key)} lists a value more than once: {list(vals)}")
    if increasing:
        if len(vals) < 2:
            raise ConfigError(f"{_where(source, key)}: a schedule needs at least two knots, "
                              f"got {list(vals)}")
        if any(b <= a for a, b in zip(vals, vals[1:])):
            raise ConfigError(f"{_where(source, key)}: knots must be increasing, got "
                              f"{list(vals)}")
    return vals


def _map_axis(value, key: str, source: str) -> tuple[float, float, int]:
    """``[LO, HI, N]`` of a map axis, checked as :class:`optdisc.analysis.fidelity_map.GridSpec`."""
    from ..analysis.fidelity_map import GridSpec

    items = _list(value, key, source)
    if len(items) != 3:
        raise ConfigError(f"{_where(source, key)} must be [LO, HI, N] (N values from LO to HI), "
                          f"got {value!r}")
    lo, hi = (_number(v, f"{key}[{i}]", source) for i, v in enumerate(items[:2]))
    n = items[2]
    if isinstance(n, bool) or not isinstance(n, int):
        raise ConfigError(f"{_where(source, f'{key}[2]')} (N) must be a whole number, got "
                          f"{n!r} ({_typename(n)})")
    try:
        GridSpec(key.rpartition(".")[2], lo, hi, n)
    except ConfigError as exc:
        raise ConfigError(f"{_where(source, key)}: {exc}") from None
    return (lo, hi, n)


@dataclass(frozen=True)
class EnvelopeSpec:
    """The operating points of an envelope study and what is compared over them.

    Attributes
    ----------
    grid : mapping of str to tuple of float
        Parameter values; the points are the product, first name slowest.
    objectives : tuple of str
        Envelope designs (``"sum"``, ``"max"``; :func:`optdisc.envelope.design_envelope`).
    single_point : bool
        Compare the design at the model's own parameters.
    schedule : mapping of str to tuple of float
        ``{variable: knots}`` of a schedule (empty: none).
    map_grid : mapping of str to (LO, HI, N)
        Axes of the heatmaps (:func:`optdisc.analysis.fidelity_map.fidelity_map`; empty: none).
    map_rates : tuple of float
        Rates whose heatmaps are drawn.
    """

    grid: Mapping[str, tuple]
    objectives: tuple[str, ...] = ENVELOPE_OBJECTIVES
    single_point: bool = True
    schedule: Mapping[str, tuple] = field(default_factory=dict)
    map_grid: Mapping[str, tuple] = field(default_factory=dict)
    map_rates: tuple[float, ...] = ()

    def __post_init__(self):
        if not isinstance(self.grid, Mapping) or not self.grid:
            raise ConfigError(f"envelope.grid must be a non-empty table of parameter values, "
                              f"got {self.grid!r}")
        for k, v in self.grid.items():
            _values(list(v), f"envelope.grid.{k}", "")
        _names(list(self.objectives), "envelope.objectives", "", ENVELOPE_OBJECTIVES,
               allow_empty=True)
        if not isinstance(self.single_point, bool):
            raise ConfigError(f"envelope.single_point must be true or false, got "
                              f"{self.single_point!r}")
        if len(self.schedule) > 1:
            raise ConfigError(f"envelope.schedule schedules one parameter, got "
                              f"{', '.join(self.schedule)}")
        for k, v in self.schedule.items():
            _values(list(v), f"envelope.schedule.{k}", "", increasing=True)
        if len(self.map_grid) > 2:
            raise ConfigError(f"envelope.map.grid has {len(self.map_grid)} axes; a heatmap "
                              "has one or two")
        for k, v in self.map_grid.items():
            _map_axis(list(v), f"envelope.map.grid.{k}", "")
        _rates(list(self.map_rates), "envelope.map.rates", "", allow_empty=True)
        if self.map_rates and not self.map_grid:
            raise ConfigError("envelope.map.rates without envelope.map.grid")

    @property
    def points(self) -> int:
        return math.prod(len(v) for v in self.grid.values())

    def settings(self) -> dict:
        return {"grid": {k: list(v) for k, v in self.grid.items()},
                "objectives": list(self.objectives), "single_point": self.single_point,
                "schedule": {k: list(v) for k, v in self.schedule.items()},
                "map": {"grid": {k: list(v) for k, v in self.map_grid.items()},
                        "rates": list(self.map_rates)}}


def _parse_envelope(e, design: DesignSpec, params: Mapping, source: str) -> EnvelopeSpec:
    from ..design.registry import envelope_solvers

    e = _table(e, "envelope", source)
    _check_keys(e, _ENVELOPE_KEYS, "envelope", source)
    if "grid" not in e:
        raise ConfigError(f"{_where(source, 'envelope.grid')}: missing: give the operating "
                          "points, e.g. grid = { W = [12000, 17000, 22000] }")
    grid_t = _table(e["grid"], "envelope.grid", source)
    if not grid_t:
        raise ConfigError(f"{_where(source, 'envelope.grid')} is empty: give at least one "
                          "parameter and its values")
    grid = {k: _values(v, f"envelope.grid.{k}", source) for k, v in grid_t.items()}
    both = sorted(set(grid) & set(params))
    if both:
        raise ConfigError(f"{_where(source, 'envelope.grid')}: parameter {both[0]!r} is also "
                          "set in model.parameters; drop one")
    objectives = _names(e.get("objectives", list(ENVELOPE_OBJECTIVES)), "envelope.objectives",
                        source, ENVELOPE_OBJECTIVES, allow_empty=True)
    single = e.get("single_point", True)
    if not isinstance(single, bool):
        raise ConfigError(f"{_where(source, 'envelope.single_point')} must be true or false, "
                          f"got {single!r} ({_typename(single)})")
    sched_t = _table(e.get("schedule", {}), "envelope.schedule", source)
    if len(sched_t) > 1:
        raise ConfigError(f"{_where(source, 'envelope.schedule')} schedules one parameter, got "
                          f"{', '.join(sched_t)}")
    schedule = {k: _values(v, f"envelope.schedule.{k}", source, increasing=True)
                for k, v in sched_t.items()}
    if set(schedule) & set(params):
        raise ConfigError(f"{_where(source, 'envelope.schedule')}: parameter "
                          f"{next(iter(schedule))!r} is also set in model.parameters; drop one")
    map_t = _table(e.get("map", {}), "envelope.map", source)
    _check_keys(map_t, _MAP_KEYS, "envelope.map", source)
    map_grid_t = _table(map_t.get("grid", {}), "envelope.map.grid", source)
    if map_t and not map_grid_t:
        raise ConfigError(f"{_where(source, 'envelope.map.grid')}: missing or empty: give one "
                          "or two axes, e.g. grid = { W = [12000, 22000, 11] }")
    if len(map_grid_t) > 2:
        raise ConfigError(f"{_where(source, 'envelope.map.grid')} has {len(map_grid_t)} axes; "
                          "a heatmap has one or two")
    map_grid = {k: _map_axis(v, f"envelope.map.grid.{k}", source) for k, v in map_grid_t.items()}
    if set(map_grid) & set(params):
        raise ConfigError(f"{_where(source, 'envelope.map.grid')}: parameter "
                          f"{sorted(set(map_grid) & set(params))[0]!r} is also set in "
                          "model.parameters; drop one")
    map_rates = _rates(map_t.get("rates", list(design.rates) if map_grid else []),
                       "envelope.map.rates", source, allow_empty=True)
    extra = [r for r in map_rates if r not in design.rates]
    if extra:
        raise ConfigError(f"{_where(source, 'envelope.map.rates')}: {extra[0]:g} Hz is not one "
                          f"of design.rates ({', '.join(f'{r:g}' for r in design.rates)})")
    if map_rates and not map_grid:
        raise ConfigError(f"{_where(source, 'envelope.map.rates')} without envelope.map.grid")
    for solver in design.solvers:
        for objective in objectives:
            if solver not in envelope_solvers(objective):
                raise ConfigError(
                    f"{_where(source, 'envelope.objectives')}: the {objective!r} envelope "
                    f"design needs solver {' or '.join(map(repr, envelope_solvers(objective)))}"
                    f"; design.solvers lists {solver!r} (drop it or the objective)")
    if map_grid:
        from ..families.registry import get_family, get_formula

        for fam in design.formulas:
            if get_family(FAMILIES[fam].steps) is not FAMILIES[fam]:
                raise ConfigError(
                    f"{_where(source, 'envelope.map')}: the maps evaluate the family registered "
                    f"for {FAMILIES[fam].steps} steps, not {fam!r}; drop the map or the family")
        for name in design.compare:
            f = get_formula(name)
            if get_family(f.steps).name != f.family:
                raise ConfigError(f"{_where(source, 'envelope.map')}: formula {name!r} is not "
                                  f"of the family registered for {f.steps} steps")
    if not (design.compare or single or objectives or schedule):
        raise ConfigError(f"{_where(source, '[envelope]')}: nothing to compare: no "
                          "design.compare, single_point false, no objectives and no schedule")
    return EnvelopeSpec(grid, objectives, single, schedule, map_grid, map_rates)


@dataclass(frozen=True)
class Study:
    """A validated design study.

    Attributes
    ----------
    name : str
    description : str
    confirm_large : bool
        Run a study of more than :data:`optdisc.study.run.LARGE_STUDY` tasks without asking.
    model : ModelSpec
    design : DesignSpec
    environment : mapping
        Keyword arguments of :class:`optdisc.Environment` (validated by building one).
    scenario : ScenarioSpec
    source : str
        The file the study was read from ("" when built in code).
    envelope : EnvelopeSpec or None
        An envelope study's operating points and comparisons (:mod:`optdisc.study.envelope_study`).
    """

    name: str
    model: ModelSpec
    design: DesignSpec
    environment: Mapping[str, object] = field(default_factory=dict)
    scenario: ScenarioSpec = field(default_factory=ScenarioSpec)
    description: str = ""
    source: str = ""
    confirm_large: bool = False
    envelope: EnvelopeSpec | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ConfigError(f"study name must be a non-empty string, got {self.name!r}")
        check_study_name(self.name)
        if not isinstance(self.confirm_large, bool):
            raise ConfigError(f"confirm_large must be true or false, got {self.confirm_large!r}")
        for key in self.environment:
            if key not in ENVIRONMENT_KEYS:
                raise ConfigError(
                    f"[environment]: unknown key {key!r}{_suggest(key, ENVIRONMENT_KEYS)}; "
                    f"known keys: {', '.join(ENVIRONMENT_KEYS)}"
                )
        self.make_environment()
        if self.envelope is not None and self.scenario.rates:
            raise ConfigError("an envelope study has no [scenario] (its step responses are of "
                              "single designs); drop scenario.rates")
        missing = [r for r in self.scenario.rates if r not in self.design.rates]
        if missing:
            raise ConfigError(
                f"scenario.rates: {', '.join(f'{r:g}' for r in missing)} Hz "
                f"{'is' if len(missing) == 1 else 'are'} not among design.rates "
                f"({', '.join(f'{r:g}' for r in self.design.rates)} Hz): a step response "
                "simulates the formulas designed or evaluated at its rate; add the rate to "
                "design.rates or drop it from scenario.rates")

    def make_environment(self) -> Environment:
        """The :class:`optdisc.Environment` of the study (errors name the ``[environment]``
        key)."""
        try:
            return Environment(**dict(self.environment))
        except OptdiscError as exc:
            raise ConfigError(f"{_where(self.source, '[environment]')}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"{_where(self.source, '[environment]')}: invalid value ({exc}) in "
                f"{dict(self.environment)!r}"
            ) from None

    def settings(self) -> dict:
        """Everything that determines the study's results, as plain JSON-able data."""
        return {
            "name": self.name,
            "model": {"ref": self.model.ref, "parameters": dict(self.model.parameters)},
            "design": {
                "rates": list(self.design.rates),
                "formulas": list(self.design.formulas),
                "solvers": list(self.design.solvers),
                "compare": list(self.design.compare),
                "options": {k: dict(v) for k, v in self.design.options.items()},
            },
            "environment": dict(self.environment),
            "scenario": {**asdict(self.scenario), "rates": list(self.scenario.rates),
                         "step": dict(self.scenario.step)},
            **({"envelope": self.envelope.settings()} if self.envelope is not None else {}),
        }

    def with_rates(self, rates) -> Study:
        """The same study at a subset of its frame rates (``optdisc run --rates``): the
        designs and evaluations at ``rates`` only, the step responses and heatmaps at those of
        their rates that remain. The identity is unchanged, so a run of the whole study into
        the same folder reuses these tasks.

        Raises
        ------
        ConfigError
            A rate that is not one of ``design.rates`` (named), or none given.
        """
        chosen = _rates(list(rates), "--rates", "", allow_empty=False)
        extra = [r for r in chosen if r not in self.design.rates]
        if extra:
            raise ConfigError(
                f"--rates: {', '.join(f'{r:g}' for r in extra)} Hz "
                f"{'is' if len(extra) == 1 else 'are'} not among the design.rates of study "
                f"{self.name!r} ({', '.join(f'{r:g}' for r in self.design.rates)} Hz)")
        keep = tuple(r for r in self.design.rates if r in chosen)  # in the study's order
        envelope = self.envelope
        if envelope is not None:
            envelope = replace(envelope, map_rates=tuple(r for r in envelope.map_rates
                                                         if r in keep))
        return replace(self, design=replace(self.design, rates=keep),
                       scenario=replace(self.scenario, rates=tuple(
                           r for r in self.scenario.rates if r in keep)),
                       envelope=envelope)

    @property
    def identity(self) -> str:
        """A short hash of the study's name and model (reference and parameters): a results
        folder holding another identity belongs to a different study."""
        ident = {"name": self.name, "model": self.settings()["model"]}
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def parse_study(text: str, source: str = "", base_dir: Path | None = None) -> Study:
    """Parse and validate a study from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        Name of the file for error messages.
    base_dir : pathlib.Path, optional
        Folder relative model paths are resolved against.

    Raises
    ------
    ConfigError
        Not TOML, unknown keys, wrong types, a missing model or an empty rate list.
    """
    if not isinstance(text, str):
        raise ConfigError(f"parse_study: text must be the TOML document as a str (load_study "
                          f"reads a file), got {type(text).__name__} {text!r:.60}")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source or 'study'}: not a valid TOML file: {exc}") from None
    _check_keys(data, _TOP_KEYS, "", source)
    if "name" not in data:
        raise ConfigError(f"{_where(source, 'name')}: missing: give the study a name")
    name = check_study_name(_string(data["name"], "name", source), source)
    description = _string(data.get("description", ""), "description", source)
    confirm_large = data.get("confirm_large", False)
    if not isinstance(confirm_large, bool):
        raise ConfigError(f"{_where(source, 'confirm_large')} must be true or false, got "
                          f"{confirm_large!r} ({_typename(confirm_large)})")

    if "model" not in data:
        raise ConfigError(
            f"{_where(source, '[model]')}: missing: add a [model] table with ref = \"rotor\" "
            "(a models/ name, a .py path or package.module:factory)"
        )
    model_t = _table(data["model"], "model", source)
    _check_keys(model_t, _MODEL_KEYS, "model", source)
    if "ref" not in model_t:
        raise ConfigError(f"{_where(source, 'model.ref')}: missing: name the model")
    ref = _string(model_t["ref"], "model.ref", source)
    if not ref.strip():
        raise ConfigError(f"{_where(source, 'model.ref')} is empty: name the model")
    if base_dir is not None and (ref.endswith(".py") or ".py:" in ref):
        path, sep, factory = ref.partition(".py")
        p = Path(path + ".py")
        if not p.is_absolute():
            ref = str((base_dir / p).resolve()) + factory
    elif base_dir is not None and (is_fmu_reference(ref) or is_linear_file_reference(ref)):
        path, sep, query = ref.partition("?")  # an FMU's selection query stays as it is
        if not Path(path).is_absolute():
            ref = str((base_dir / path).resolve()) + sep + query
    params = _table(model_t.get("parameters", {}), "model.parameters", source)
    params = {k: _plain(v, f"model.parameters.{k}", source) for k, v in params.items()}

    if "design" not in data:
        raise ConfigError(f"{_where(source, '[design]')}: missing: add a [design] table with rates")
    d = _table(data["design"], "design", source)
    _check_keys(d, _DESIGN_KEYS, "design", source)
    if "rates" not in d:
        raise ConfigError(f"{_where(source, 'design.rates')}: missing: list the frame rates in Hz")
    from ..families.registry import FORMULAS

    rates = _rates(d["rates"], "design.rates", source, allow_empty=False)
    formulas = _names(d.get("formulas", list(DEFAULT_FAMILIES)), "design.formulas", source,
                      FORMULA_FAMILIES, allow_empty=True)
    solvers = _names(d.get("solvers", [DEFAULT_SOLVER]), "design.solvers", source, SOLVERS,
                     allow_empty=True)
    compare = _names(d.get("compare", []), "design.compare", source, FORMULAS, allow_empty=True)
    options_t = _table(d.get("options", {}), "design.options", source)
    options = {}
    for solver, opts in options_t.items():
        opts = _table(opts, f"design.options.{solver}", source)
        options[solver] = check_solver_options(solver, opts, source)

    env_t = _table(data.get("environment", {}), "environment", source)
    _check_keys(env_t, ENVIRONMENT_KEYS, "environment", source)
    env = {}
    for k, v in env_t.items():
        env[k] = _plain(v, f"environment.{k}", source)
        if k in ("alpha", "input_pole", "prefilter_cutoff_hz"):
            _number(v, f"environment.{k}", source)
        elif k == "prefilter_order" and (isinstance(v, bool) or not isinstance(v, int)):
            raise ConfigError(
                f"{_where(source, 'environment.prefilter_order')} must be an integer, got {v!r} "
                f"({_typename(v)})"
            )
        elif k == "hold":
            _string(v, "environment.hold", source)

    sc = _table(data.get("scenario", {}), "scenario", source)
    _check_keys(sc, _SCENARIO_KEYS, "scenario", source)
    step_t = sc.get("step", {})
    if isinstance(step_t, (int, float)) and not isinstance(step_t, bool):
        step = {"*": _number(step_t, "scenario.step", source)}
    else:
        step_t = _table(step_t, "scenario.step", source)
        step = {k: _number(v, f"scenario.step.{k}", source) for k, v in step_t.items()}
    scenario_kw = {"rates": _rates(sc.get("rates", []), "scenario.rates", source,
                                   allow_empty=True), "step": step}
    for k in ("step_time", "duration"):
        if k in sc:
            scenario_kw[k] = _number(sc[k], f"scenario.{k}", source)
    envelope = None
    if "envelope" in data:
        if sc:
            raise ConfigError(f"{_where(source, '[scenario]')}: an envelope study has no "
                              "scenario (its step responses are of single designs); drop it")
        try:
            design_spec = DesignSpec(rates, formulas, solvers, compare, options)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}" if source else str(exc)) from None
        envelope = _parse_envelope(data["envelope"], design_spec, params, source)
    try:
        return Study(
            name=name,
            description=description,
            model=ModelSpec(ref, params),
            design=DesignSpec(rates, formulas, solvers, compare, options),
            environment=env,
            scenario=ScenarioSpec(**scenario_kw),
            source=source,
            confirm_large=confirm_large,
            envelope=envelope,
        )
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if not source or msg.startswith(source) else f"{source}: {msg}") \
            from None


def load_study(path) -> Study:
    """Read and validate a study file (see the module docstring for the format).

    ``path`` is a path to the file or the name of a bundled study (``"rotor"``; see
    :func:`optdisc.bundled.known_studies`).

    Raises
    ------
    ConfigError
        The file is missing, not TOML or invalid; the message names the key and the value.
    """
    p = study_path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read study file {str(path)!r}: {exc}") from None
    return parse_study(text, source=str(path), base_dir=p.resolve().parent)
