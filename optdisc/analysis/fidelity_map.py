"""Fidelity maps: J and the spectral radii of one formula over a grid of model parameters.

Each grid point is the model at that point's parameter values, trimmed with its own default
trim, linearized and assembled into a design problem at the frame rate and environment of the
map; :func:`optdisc.fidelity.evaluate` then gives J (or none, when the simulation is unstable)
and both spectral radii. A model defined once with its parameters
(:class:`optdisc.model.parametric.Model`) is trimmed and linearized by one rootfinder and one
Jacobian Function built for the whole grid; a factory written as a plain function is built
point by point. A point that cannot be evaluated does not stop the map: its ``status`` says
why and ``reasons`` holds the message.

Statuses
--------
``"ok"``
    Stable; ``J`` holds J to its stated accuracy.
``"unstable"``
    The formula is unstable there (``spectral_radius >= 1``); J is infinite, stored as NaN.
``"inaccurate"``
    ``evaluate`` raised :class:`~optdisc.errors.NumericalAccuracyError`: the value is not J
    to the stated accuracy, so none is stored (the spectral radii are).
``"trim_failed"``, ``"plant_unstable"``, ``"model_error"``
    No operating point (:class:`~optdisc.errors.TrimError`), a linearization that is not
    asymptotically stable (:class:`~optdisc.errors.UnstablePlantError`), or the model refused
    the point's parameter values; nothing numeric is stored.

Examples
--------
>>> from optdisc.analysis.fidelity_map import GridSpec, fidelity_map
>>> fmap = fidelity_map("rotor", 35.0, [GridSpec("W", 12000.0, 22000.0, 3)], formula="ab2")
>>> fmap.shape, list(fmap.status)
((3,), ['ok', 'ok', 'ok'])
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import (
    ConfigError,
    NumericalAccuracyError,
    OptdiscError,
    ParameterValueError,
    TrimError,
    UnknownParameterError,
    UnstablePlantError,
    message_line,
)
from ..families.registry import check_steps, get_formula
from ..fidelity import STABILITY_MARGIN, evaluate, simulator_spectral_radius, spectral_radius
from ..model.loading import load_plant
from ..model.parameters import is_parameter_name
from ..model.parametric import PointLinearizer
from ..problem.augmented import check_fs, make_problem
from ..problem.environment import Environment

__all__ = ["GridSpec", "GridAxis", "FidelityMap", "fidelity_map", "MAX_POINTS",
           "STATUSES"]

#: Largest number of grid points a map may have (the product over its axes).
MAX_POINTS = 100_000

#: The point statuses, in the order used for counts.
STATUSES = ("ok", "unstable", "inaccurate", "trim_failed", "plant_unstable", "model_error")


@dataclass(frozen=True)
class GridSpec:
    """One grid axis as asked for: ``n`` values of parameter ``name`` from ``lo`` to ``hi``
    (linearly spaced; ``n = 1`` is the single value ``lo``, and then ``hi`` must equal it)."""

    name: str
    lo: float
    hi: float
    n: int

    def __post_init__(self):
        text = f"{self.name}={self.lo!r}:{self.hi!r}:{self.n!r}"
        if not is_parameter_name(self.name):
            raise ConfigError(f"grid {text}: {self.name!r} is not a parameter name")
        for what, v in (("LO", self.lo), ("HI", self.hi)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"grid {text}: {what} = {v!r} is not a finite number")
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ConfigError(f"grid {text}: N = {self.n!r} must be a whole number >= 1")
        if self.n > MAX_POINTS:
            raise ConfigError(f"grid {text}: N = {self.n} points exceeds the limit of "
                              f"{MAX_POINTS:,} points per map")
        if self.n == 1 and self.hi != self.lo:
            raise ConfigError(f"grid {text}: one point needs LO = HI")
        if self.n > 1 and not self.lo < self.hi:
            raise ConfigError(f"grid {text}: need LO < HI for N > 1")

    @property
    def values(self) -> np.ndarray:
        return np.linspace(float(self.lo), float(self.hi), int(self.n))


@dataclass(frozen=True)
class GridAxis:
    """A grid axis with the model parameter's unit and description."""

    name: str
    values: np.ndarray
    unit: str = ""
    description: str = ""

    @property
    def label(self) -> str:
        """``"W [lb]"`` (``"W"`` for a dimensionless parameter)."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


@dataclass(frozen=True)
class FidelityMap:
    """J and the spectral radii of one formula over a grid of model parameters.

    The arrays have the grid's shape, ``(n1,)`` or ``(n1, n2)``, indexed like the axes. ``J``
    is NaN where the status is not ``"ok"``; the spectral radii are NaN where no problem could
    be assembled (``trim_failed``, ``plant_unstable``, ``model_error``).
    """

    model: str
    fs: float
    steps: int
    formula: str
    beta: np.ndarray
    state_names: tuple[str, ...]
    axes: tuple[GridAxis, ...]
    J: np.ndarray
    spectral_radius: np.ndarray
    simulator_spectral_radius: np.ndarray
    J_error_bound: np.ndarray
    status: np.ndarray
    reasons: np.ndarray
    environment: Environment
    output_units: tuple[str, ...] = ()
    fixed: Mapping[str, object] = field(default_factory=dict)
    marks: tuple[dict, ...] = ()

    @property
    def shape(self) -> tuple[int, ...]:
        return self.J.shape

    def counts(self) -> dict[str, int]:
        """Number of points of each status."""
        return {s: int(np.sum(self.status == s)) for s in STATUSES}

    def points(self) -> list[dict]:
        """One dict per point (grid order, last axis fastest): ``parameters``, ``status``,
        ``J``, both spectral radii, ``J_error_bound`` and ``reason`` (None where absent)."""

        def num(a, idx):
            v = float(a[idx])
            return v if math.isfinite(v) else None

        out = []
        for idx in np.ndindex(*self.shape):
            out.append({
                "parameters": {ax.name: float(ax.values[i]) for ax, i in zip(self.axes, idx)},
                "status": str(self.status[idx]),
                "J": num(self.J, idx),
                "spectral_radius": num(self.spectral_radius, idx),
                "simulator_spectral_radius": num(self.simulator_spectral_radius, idx),
                "J_error_bound": num(self.J_error_bound, idx),
                "reason": str(self.reasons[idx]) or None,
            })
        return out

    def as_dict(self) -> dict:
        """Everything of the map as plain types (for JSON)."""
        return {
            "model": self.model,
            "fs": self.fs,
            "steps": self.steps,
            "formula": self.formula,
            "beta": [float(b) for b in self.beta],
            "state_names": list(self.state_names),
            "output_units": list(self.output_units),
            "fixed_parameters": dict(self.fixed),
            "environment": _environment_dict(self.environment),
            "axes": [{"name": a.name, "unit": a.unit, "description": a.description,
                      "values": [float(v) for v in a.values]} for a in self.axes],
            "design_points": [dict(m) for m in self.marks],
            "counts": self.counts(),
            "points": self.points(),
        }

    def write_csv(self, path) -> None:
        """One row per point: the grid parameters (unit in the header), status, J, the
        spectral radii, J's error bound and the reason; absent numbers are empty cells."""
        import csv

        head = [a.label for a in self.axes] + [
            "status", "J", "spectral_radius", "simulator_spectral_radius", "J_error_bound",
            "reason"]
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(head)
            for pt in self.points():
                w.writerow([repr(v) for v in pt["parameters"].values()] + [pt["status"]] + [
                    "" if pt[k] is None else repr(pt[k])
                    for k in ("J", "spectral_radius", "simulator_spectral_radius",
                              "J_error_bound")] + [pt["reason"] or ""])


def _environment_dict(env: Environment) -> dict:
    from dataclasses import asdict

    return asdict(env)


def _check_environment(env: Environment, fs: float, steps: int, m: int) -> None:
    """Raise the environment's own error (a prefilter or input model J cannot resolve at
    ``fs``) once, before the grid, instead of at every point: the problem is assembled for a
    first-order plant with pole ``-fs`` rad/s (one frame's time constant) and the model's
    ``m`` inputs, which every environment that is valid at ``fs`` accepts."""
    plant = (np.array([[-fs]]), np.ones((1, m)), np.ones((1, 1)), np.zeros((1, m)))
    make_problem(plant, fs, steps, env)


def check_grid_names(grids: Sequence[GridSpec], parameters: Mapping, fixed: Mapping,
                     model: str) -> None:
    """Refuse a grid parameter the model does not have (suggesting the closest name), an
    option parameter, a repeated axis or one also fixed by an override."""
    names = [g.name for g in grids]
    if len(set(names)) != len(names):
        raise ConfigError(f"grid axes repeat a parameter: {', '.join(names)}")
    for g in grids:
        if g.name not in parameters:
            close = difflib.get_close_matches(g.name, list(parameters), n=1)
            if not close:
                low = {k.lower(): k for k in parameters}
                close = [low[g.name.lower()]] if g.name.lower() in low else []
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise UnknownParameterError(
                f"model {model!r} has no parameter {g.name!r} to grid over{hint} Known "
                f"parameters: {', '.join(parameters) or '(none)'}")
        q = parameters[g.name]
        if getattr(q, "choices", None) is not None:
            raise ConfigError(f"parameter {g.name!r} of model {model!r} is an option "
                              f"({', '.join(q.choices)}), not a number to grid over")
        if g.name in fixed:
            raise ConfigError(f"parameter {g.name!r} is both a grid axis and set to "
                              f"{fixed[g.name]!r}; drop one")


def fidelity_map(
    model: str,
    fs: float,
    grids: Sequence[GridSpec],
    *,
    formula: str | None = None,
    beta=None,
    steps: int | None = None,
    env: Environment | None = None,
    overrides: Mapping[str, object] | None = None,
    marks: Sequence[Mapping[str, float]] = (),
    progress: Callable | None = None,
) -> FidelityMap:
    """Evaluate one formula over a one- or two-parameter grid of a model.

    Parameters
    ----------
    model : str
        A model reference as for :func:`optdisc.load_plant` (``"rotor"``, a path, ...).
    fs : float
        Frame rate [Hz].
    grids : sequence of GridSpec
        One or two axes; the grid is their product (at most :data:`MAX_POINTS` points).
    formula : str, optional
        A named formula (``"ab2"``); or give ``beta``.
    beta : array_like, optional
        Coefficients, one per state.
    steps : {1, 2}, optional
        Formula steps (default: the named formula's, else 2).
    env : Environment, optional
        The environment of every point (default ``Environment()``).
    overrides : mapping, optional
        Parameter values held fixed over the map (``--set``).
    marks : sequence of mapping
        Parameter values of points to mark on the plot (design points).
    progress : callable, optional
        ``progress(iterable, total)`` wrapping the loop over points (e.g. ``tqdm``).

    Returns
    -------
    FidelityMap

    Raises
    ------
    ConfigError, UnknownParameterError
        Bad grids, formula or coefficients, before any point is computed. Failures at a
        single point are recorded in the map instead.
    """
    grids = tuple(grids)
    if not 1 <= len(grids) <= 2:
        raise ConfigError(f"a fidelity map has one or two grid axes, got {len(grids)}")
    if not all(isinstance(g, GridSpec) for g in grids):
        raise ConfigError("grids must be GridSpec objects (optdisc.analysis.fidelity_map.GridSpec)")
    total = math.prod(g.n for g in grids)
    if total > MAX_POINTS:
        raise ConfigError(
            f"the grid {' x '.join(str(g.n) for g in grids)} has {total:,} points, more than "
            f"the limit of {MAX_POINTS:,}; use fewer points per axis")
    fs = check_fs(fs)
    if (formula is None) == (beta is None):
        raise ConfigError("give exactly one of formula and beta")
    if formula is not None:
        f = get_formula(formula)
        if steps is not None and check_steps(steps) != f.steps:
            raise ConfigError(f"formula {f.name!r} is a {f.steps}-step formula; steps = "
                              f"{steps} contradicts it")
        steps, label = f.steps, f.name
    else:
        steps = check_steps(2 if steps is None else steps)
        try:
            beta = np.asarray(beta, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f"beta {beta!r} is not a sequence of numbers") from None
        label = "beta = " + ",".join(f"{b:g}" for b in beta)
    env = env if env is not None else Environment()
    fixed = dict(overrides or {})
    base = load_plant(model, fixed)  # checks --set and gives the parameters' units
    check_grid_names(grids, base.parameters, fixed, base.name)
    if formula is not None:
        b = get_formula(formula).beta_vector(base.n)
    else:
        b = beta
        if b.size != base.n or not np.all(np.isfinite(b)):
            raise ConfigError(
                f"beta has {b.size} entries {list(b)}; model {base.name!r} needs {base.n} "
                f"finite coefficients, one per state ({', '.join(base.state_names)})")
    _check_environment(env, fs, steps, base.m)
    for m in marks:
        missing = [g.name for g in grids if g.name not in m]
        if missing:
            raise ConfigError(f"mark {dict(m)} has no value for grid axis {missing[0]!r}")
    axes = tuple(GridAxis(g.name, g.values, base.parameters[g.name].unit,
                          base.parameters[g.name].description) for g in grids)
    shape = tuple(g.n for g in grids)
    J, rho, rho_sim, bound = (np.full(shape, np.nan) for _ in range(4))
    status = np.full(shape, "", dtype=object)
    reasons = np.full(shape, "", dtype=object)
    indices = list(np.ndindex(*shape))
    it = progress(indices, len(indices)) if progress is not None else indices
    points = PointLinearizer(model, [ax.name for ax in axes], fixed)
    for idx in it:
        point = {ax.name: float(ax.values[i]) for ax, i in zip(axes, idx)}
        try:
            problem = make_problem(points.linearize(point), fs, steps, env)
        except TrimError as exc:
            status[idx], reasons[idx] = "trim_failed", message_line(exc, last=False)
            continue
        except UnstablePlantError as exc:
            status[idx], reasons[idx] = "plant_unstable", message_line(exc, last=False)
            continue
        except (ParameterValueError, OptdiscError) as exc:
            status[idx], reasons[idx] = "model_error", message_line(exc, last=False)
            continue
        try:
            fid = evaluate(problem, b)
        except NumericalAccuracyError as exc:
            F = problem.phibar_error(b)
            rho[idx] = spectral_radius(F)
            rho_sim[idx] = simulator_spectral_radius(problem, F)
            status[idx], reasons[idx] = "inaccurate", message_line(exc, last=False)
            continue
        rho[idx], rho_sim[idx] = fid.spectral_radius, fid.simulator_spectral_radius
        if fid.stable:
            J[idx], bound[idx], status[idx] = fid.J, fid.J_error_bound, "ok"
        else:
            status[idx] = "unstable"
            reasons[idx] = (f"the formula is unstable: spectral radius "
                            f"{fid.spectral_radius:.9f} is not below 1 - {STABILITY_MARGIN:g}")
    return FidelityMap(
        model=base.name, fs=fs, steps=steps, formula=label, beta=b,
        state_names=tuple(base.state_names), axes=axes, J=J, spectral_radius=rho,
        simulator_spectral_radius=rho_sim, J_error_bound=bound, status=status,
        reasons=reasons, environment=env, fixed=fixed,
        output_units=tuple(base.signals[o].unit if o in base.signals else ""
                           for o in base.output_names),
        marks=tuple({k: float(v) for k, v in m.items()} for m in marks))
