"""Designs over a flight envelope: one formula for several operating points, and scheduled
coefficients interpolated between designs.

An envelope is the same model at several parameter values (the product of a grid per
parameter, :func:`envelope_grid`); each point has its own trim and linearization and the same
environment and frame rate (:func:`make_envelope`). A multi-point design
(:func:`design_envelope`) chooses one coefficient vector ``beta`` for all of them:

* ``objective="sum"``: minimize ``sum_i w_i J_i(beta)``, the
  :class:`~optdisc.design.objective.SumObjective` of the points (:func:`envelope_objective`):
  its gradient, Eq. (65) matrix and exact Hessian are the weighted sums of the points', so
  every registered solver with the ``"sum"`` envelope capability (the paper's algorithm,
  ``ipopt-reduced``, ``newton``: :attr:`optdisc.design.registry.SolverSpec.envelope`) runs
  on it as on one point, with the same start search, design margin (the smallest of the
  points', at every point), stopping rules and options.
* ``objective="max"``: minimize ``max_i w_i J_i(beta)`` as the epigraph NLP
  ``min t  s.t.  w_i J_i(beta) <= t`` (one constraint per point; smooth, unlike the max),
  solved by IPOPT with the J_i, their gradients and exact Hessians from CasADi callbacks.
  It starts from the sum design (by ``ipopt-reduced``), with multipliers from non-negative
  least squares on the epigraph's optimality conditions there
  (:func:`_epigraph_multipliers`). From poorer starts (or with IPOPT's zero multipliers) the
  first steps leave the feasible set far behind and meet unstable points. On some problems
  it still stops at the iteration limit (rotor one-step, 30 Hz, alpha = 0.5 with input
  noise, W = 12000 and 22000 lb); the result is then ``converged=False`` (exit status 3 on
  the command line), never a converged answer.

Every point must stay stable: a trial ``beta`` unstable at any point, or whose J fails the
accuracy guard of :mod:`optdisc.fidelity` at any point, counts as a failed evaluation (IPOPT
cuts its step back, the paper's line search halves it). The answer is re-evaluated point by
point with :func:`optdisc.fidelity.evaluate`; a guard failure there raises.

The full-space solver (``"ipopt"``) is refused for envelopes: it carries P and a stability
certificate as NLP variables and converges only through a sequence of trust-box solves each
started exactly feasible (see :mod:`optdisc.design.ipopt_full`); an envelope of K points
multiplies those unknowns by K (K x 171 for the rotor two-step) and its globalization is built
for one point. The reduced-space solvers handle any number of points at the cost of two
Lyapunov solves per point and evaluation.

A schedule (:func:`design_schedule`) designs at each knot of one parameter and interpolates
the coefficients linearly between knots (clamped outside); J of the interpolated coefficients
is checked at the midpoints between knots, with a :class:`ScheduleWarning` where a midpoint
is unstable. :func:`optdisc.export.codegen.generate_scheduled_c` emits it as C.

Example
-------
>>> import optdisc
>>> env = optdisc.make_envelope("rotor", {"W": [12000, 22000]}, 30.0)
>>> res = optdisc.design_envelope(env)
>>> res.converged and all(p.stable for p in res.points)
True
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..design import DEFAULT_SOLVER, design
from ..design.callbacks import RadiusValues, VectorCallback
from ..design.ipopt_reduced import IPOPT_DEFAULTS, barrier_start
from ..design.objective import SameLayout, SumObjective
from ..design.registry import envelope_solvers, get_solver, parse_options
from ..design.result import Outcome, Phase
from ..design.scale import reference_J
from ..errors import (
    ConfigError,
    NothingToOptimiseError,
    NumericalAccuracyError,
    OptdiscError,
    ParameterValueError,
    SolverError,
    TrimError,
    UnknownParameterError,
    UnstableDesignError,
    UnstablePlantError,
)
from ..fidelity import (
    FIDELITY_KEYS,
    Fidelity,
    evaluate,
)
from ..model.loading import load_plant
from ..model.parametric import PointLinearizer
from ..numerics.threads import blas_threads
from ..problem.augmented import check_fs, make_problem
from ..problem.environment import Environment

__all__ = [
    "OBJECTIVES",
    "ENVELOPE_SOLVERS",
    "EnvelopeProblem",
    "PointFidelity",
    "EnvelopeFidelity",
    "EnvelopeDesign",
    "Schedule",
    "ScheduleCheck",
    "ScheduleWarning",
    "envelope_grid",
    "make_envelope",
    "evaluate_envelope",
    "design_envelope",
    "design_schedule",
    "point_label",
    "envelope_objective",
    "check_envelope_options",
]

#: Objectives of a multi-point design.
OBJECTIVES = ("sum", "max")

#: Solvers per objective, from the solver registry (:attr:`optdisc.design.registry.SolverSpec.
#: envelope`; the full-space NLP is refused: module docstring).
ENVELOPE_SOLVERS = {objective: envelope_solvers(objective) for objective in OBJECTIVES}


def point_label(parameters: Mapping[str, float]) -> str:
    """``"W=12000, Omega=27"``: an operating point in messages."""
    return ", ".join(f"{k}={v:g}" for k, v in parameters.items())


def envelope_grid(model, axes: Mapping[str, Sequence[float]]) -> tuple[dict, ...]:
    """The operating points of the product grid ``axes`` (parameter name -> values), first
    name slowest.

    Raises
    ------
    UnknownParameterError
        A name is not a numeric parameter of ``model`` (the closest one is suggested).
    ParameterValueError
        No axes, an empty axis, a non-numeric or non-finite value, or a repeated value.
    """
    if not isinstance(axes, Mapping) or not axes:
        raise ParameterValueError("an envelope needs at least one parameter with values, e.g. "
                                  "{'W': [12000, 16400, 22000]}")
    plant = load_plant(model) if isinstance(model, str) else model
    known = {k for k, p in plant.parameters.items() if p.choices is None}
    values = {}
    for name, vals in axes.items():
        if name not in known:
            close = difflib.get_close_matches(str(name), sorted(known), n=1, cutoff=0.4)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UnknownParameterError(
                f"model {plant.name!r} has no numeric parameter {name!r}{hint}; known: "
                f"{', '.join(sorted(known)) or '(none)'}")
        try:
            arr = [float(v) for v in vals]
        except (TypeError, ValueError):
            raise ParameterValueError(
                f"envelope parameter {name}: values must be numbers, got {vals!r}") from None
        if not arr:
            raise ParameterValueError(f"envelope parameter {name} has no values")
        bad = [v for v in arr if not math.isfinite(v)]
        if bad:
            raise ParameterValueError(f"envelope parameter {name}: value {bad[0]!r} is not "
                                      f"finite")
        if len(set(arr)) != len(arr):
            raise ParameterValueError(f"envelope parameter {name}: repeated value in {arr}")
        values[str(name)] = arr
    names = list(values)
    return tuple(dict(zip(names, combo)) for combo in itertools.product(*values.values()))


@dataclass(frozen=True)
class EnvelopeProblem(SameLayout):
    """The design problems of an envelope's operating points.

    Attributes
    ----------
    model : str or Plant factory reference
    points : tuple of dict
        Parameter values of each point (only the envelope's parameters).
    problems : tuple of DesignProblem
        One per point, same frame rate, formula family and environment.
    weights : numpy.ndarray
        Non-negative weight of each point (default all 1).
    fs : float
    """

    model: str
    points: tuple
    problems: tuple
    weights: np.ndarray
    fs: float


def _check_weights(weights, k: int) -> np.ndarray:
    if weights is None:
        return np.ones(k)
    try:
        w = np.asarray([float(v) for v in weights])
    except (TypeError, ValueError):
        raise ParameterValueError(f"weights must be numbers, got {weights!r}") from None
    if w.size != k:
        raise ParameterValueError(f"{w.size} weight(s) given for {k} operating point(s); give "
                                  f"one per point (the grid's product order)")
    bad = np.flatnonzero(~np.isfinite(w) | (w < 0))
    if bad.size:
        raise ParameterValueError(f"weight {float(w[bad[0]])!r} of point {bad[0] + 1} is "
                                  f"negative or not finite; weights must be finite and >= 0")
    if not np.any(w > 0):
        raise ParameterValueError("every weight is zero: nothing to optimise")
    return w


def make_envelope(model, envelope, fs, steps=2, env: Environment | None = None, *,
                  weights=None, overrides: Mapping | None = None) -> EnvelopeProblem:
    """Trim, linearize and build the design problem at every point of an envelope.

    The points are trimmed and linearized by :class:`optdisc.model.parametric.PointLinearizer`: one
    parametric plant for all of them when the model is a :class:`optdisc.model.parametric.Model`,
    else the plant point by point.

    Parameters
    ----------
    model : str
        Model reference (as :func:`optdisc.load_plant`).
    envelope : mapping or sequence of mappings
        ``{name: values}`` (the product grid, :func:`envelope_grid`) or the points themselves.
    fs : float
        Frame rate, Hz.
    steps : int, str or FormulaFamily
    env : Environment, optional
    weights : sequence of float, optional
        One non-negative weight per point.
    overrides : mapping, optional
        Further parameter values common to every point.

    Raises
    ------
    UnknownParameterError, ParameterValueError
        Bad grid or weights.
    TrimError, UnstablePlantError
        A point's trim fails or its plant is unstable (the point is named).
    """
    fs = check_fs(fs)
    if isinstance(envelope, Mapping):
        points = envelope_grid(model, envelope)
    else:
        points = tuple(dict(p) for p in envelope)
        if not points:
            raise ParameterValueError("an envelope needs at least one operating point")
        axes = {}
        for p in points:
            for k, v in p.items():
                axes.setdefault(k, []).append(v)
        envelope_grid(model, {k: sorted(set(v)) for k, v in axes.items()})  # names, values
    w = _check_weights(weights, len(points))
    common = dict(overrides or {})
    env = env if env is not None else Environment()
    problems = []
    linearizer = PointLinearizer(model, list(dict.fromkeys(k for p in points for k in p)),
                                 common)
    for p in points:
        try:
            problems.append(make_problem(linearizer.linearize(p), fs, steps, env))
        except (TrimError, UnstablePlantError, ParameterValueError) as exc:
            raise type(exc)(f"operating point {point_label(p)}: {exc}") from exc
    for p, prob in zip(points, problems):
        if not np.any(prob.Z) and not prob.const:
            raise NothingToOptimiseError(f"operating point {point_label(p)}: J is identically "
                                         f"zero (no excitation)")
    return EnvelopeProblem(str(model), points, tuple(problems), w, fs)


@dataclass(frozen=True)
class PointFidelity:
    """J and the spectral radii of one formula at one operating point (J ``None`` when
    unstable)."""

    parameters: dict
    J: float | None
    stable: bool
    spectral_radius: float
    simulator_spectral_radius: float
    e_ss2: float | None
    e_t2: float | None
    J_error_bound: float | None = None

    @classmethod
    def of(cls, parameters, fid: Fidelity) -> PointFidelity:
        """The point ``parameters`` with the :class:`~optdisc.fidelity.Fidelity` ``fid``."""
        return cls(dict(parameters), fid.J, bool(fid.stable), float(fid.spectral_radius),
                   float(fid.simulator_spectral_radius), fid.e_ss2, fid.e_t2,
                   fid.J_error_bound)

    def record(self) -> dict:
        """The fidelity record (:data:`~optdisc.fidelity.FIDELITY_KEYS`)."""
        return {k: getattr(self, k) for k in FIDELITY_KEYS}

    def as_dict(self) -> dict:
        return {"parameters": dict(self.parameters), **self.record()}


def _points(ep: EnvelopeProblem, beta) -> tuple[PointFidelity, ...]:
    out = []
    for p, prob in zip(ep.points, ep.problems):
        try:
            f = evaluate(prob, beta)
        except NumericalAccuracyError as exc:
            raise NumericalAccuracyError(f"operating point {point_label(p)}: {exc}") from exc
        out.append(PointFidelity.of(p, f))
    return tuple(out)


def _objective_value(points, weights, objective: str) -> float:
    if not all(p.stable for p in points):
        return float("inf")
    vals = weights * np.array([p.J for p in points])
    return float(np.sum(vals) if objective == "sum" else np.max(vals))


@dataclass(frozen=True)
class EnvelopeFidelity:
    """One coefficient vector evaluated at every point of an envelope.

    ``sum`` and ``max`` are of the weighted J (``inf`` when any point is unstable).
    """

    beta: np.ndarray
    parameter_names: tuple[str, ...]
    points: tuple[PointFidelity, ...]
    weights: np.ndarray
    sum: float
    max: float
    fs: float
    steps: int

    @property
    def stable(self) -> bool:
        return all(p.stable for p in self.points)

    def as_dict(self) -> dict:
        return {"beta": [float(b) for b in self.beta],
                "parameter_names": list(self.parameter_names),
                "points": [p.as_dict() for p in self.points],
                "weights": [float(w) for w in self.weights], "stable": self.stable,
                "sum": self.sum, "max": self.max, "fs": self.fs, "steps": self.steps}


def evaluate_envelope(ep: EnvelopeProblem, beta) -> EnvelopeFidelity:
    """J and the spectral radii of ``beta`` at every point of ``ep``.

    Raises
    ------
    NumericalAccuracyError
        A stable point's J fails the accuracy guard (the point is named).
    """
    b = ep.check_beta(beta)
    pts = _points(ep, b)
    return EnvelopeFidelity(b, ep.parameter_names, pts, ep.weights,
                            _objective_value(pts, ep.weights, "sum"),
                            _objective_value(pts, ep.weights, "max"), ep.fs, ep.steps)


@dataclass(frozen=True)
class EnvelopeDesign(Outcome):
    """A multi-point design.

    Attributes
    ----------
    beta : numpy.ndarray
        The coefficients (layout ``parameter_names``).
    parameter_names : tuple of str
    points : tuple of PointFidelity
        J and the spectral radii at each point (:func:`optdisc.fidelity.evaluate`).
    weights : numpy.ndarray
    objective : str
        ``"sum"`` or ``"max"`` (of the weighted J).
    value : float
        The objective at ``beta``.
    solver : str
    converged : bool
    iterations, evaluations : int
    wall_s : float
    fs : float
    steps : int
    beta0 : numpy.ndarray
    family, order, structure : str, int, str
        The formula family's registered name, order conditions and structure.
    coefficients : numpy.ndarray
        The step weights at ``beta`` (as :attr:`optdisc.design.DesignResult.coefficients`).
    start, phases, stop_reason, stop_detail, on_bounds, bounds, notes
        The structured outcome, as for :class:`optdisc.design.DesignResult` (for the max
        objective the epigraph NLP is the last phase, after the sum design it starts from);
        :attr:`message` is their rendering.
    """

    beta: np.ndarray
    parameter_names: tuple[str, ...]
    points: tuple[PointFidelity, ...]
    weights: np.ndarray
    objective: str
    value: float
    solver: str
    converged: bool
    iterations: int
    evaluations: int
    wall_s: float
    fs: float
    steps: int
    beta0: np.ndarray
    family: str = ""
    order: int = 0
    structure: str = "diagonal"
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    @property
    def stable(self) -> bool:
        return all(p.stable for p in self.points)

    def as_dict(self) -> dict:
        return {"family": self.family, "steps": int(self.steps), "order": int(self.order),
                "structure": self.structure,
                "coefficients": np.asarray(self.coefficients, dtype=float).tolist(),
                "beta": [float(b) for b in self.beta],
                "parameter_names": list(self.parameter_names),
                "points": [p.as_dict() for p in self.points],
                "weights": [float(w) for w in self.weights], "objective": self.objective,
                "value": self.value, "sum": _objective_value(self.points, self.weights, "sum"),
                "max": _objective_value(self.points, self.weights, "max"),
                "stable": self.stable, "solver": self.solver,
                "converged": self.converged, **self.outcome(),
                "iterations": self.iterations, "evaluations": self.evaluations,
                "wall_s": self.wall_s, "fs": self.fs,
                "beta0": [float(b) for b in self.beta0]}


def envelope_objective(ep: EnvelopeProblem) -> SumObjective:
    """The weighted sum of J over the points of ``ep``
    (:class:`~optdisc.design.objective.SumObjective`, the points named in its messages): the
    objective every registered solver with the ``"sum"`` envelope capability minimizes."""
    return SumObjective(ep.problems, ep.weights, [point_label(p) for p in ep.points])


class _PointValues:
    """The weighted J_i of every point, their gradients and exact Hessians, for the
    epigraph's CasADi callbacks (:class:`~optdisc.design.callbacks.VectorCallback`), times
    ``scale`` (``1 / J_ref``, so that IPOPT's tolerances are relative to J's scale; see
    :mod:`optdisc.design.scale`). A beta unstable at a point, or whose J there fails the
    accuracy guard, gives non-finite values (IPOPT cuts its step back)."""

    def __init__(self, objective: SumObjective):
        self.objective = objective
        self.n, self.m = objective.n_params, len(objective.problems)
        self.scale = 1.0
        self.key = self.state = self.value = self.hkey = self.hvalue = None
        self.evaluations = self.failures = 0

    def _at(self, b):
        key = b.tobytes()
        if key != self.key:
            self.key = key
            self.evaluations += 1
            try:
                self.state = self.objective.state(b)
                self.value = self.objective.point_values(self.state)
            except (UnstableDesignError, NumericalAccuracyError):
                self.failures += 1
                self.state = self.value = None
        return self.value

    def f(self, b):
        v = self._at(b)
        return np.full(self.m, np.inf) if v is None else self.scale * v[0]

    def jac(self, b):
        v = self._at(b)
        return np.full((self.m, self.n), np.nan) if v is None else self.scale * v[1]

    def hess(self, b):
        key = b.tobytes()
        if key != self.hkey:
            self.hkey = key
            self.hvalue = None
            if self._at(b) is not None:
                try:
                    self.hvalue = self.objective.point_hessians(self.state)
                except (UnstableDesignError, NumericalAccuracyError):
                    pass
        if self.hvalue is None:
            return np.full((self.m, self.n, self.n), np.nan)
        return self.scale * self.hvalue


#: The epigraph's start: t0 = (1 + _EPI_MU) max_i w_i J_i, IPOPT's initial barrier parameter
#: barrier_start(t0) (the same relative 1e-4), and warm-start pushes of _EPI_PUSH (the start
#: is a near-optimal point with its multipliers; IPOPT's default pushes of 1e-3 move it off
#: that).
_EPI_MU, _EPI_PUSH = 1e-4, 1e-8


def _epigraph_multipliers(values, b0, t0) -> np.ndarray:
    """Starting multipliers of ``w_i J_i(beta) - t <= 0`` at ``(b0, t0)``: non-negative least
    squares on the stationarity conditions ``sum lam_i = 1``, ``sum lam_i w_i grad J_i = 0``
    and the complementarity ``lam_i (t0 - w_i J_i) = 0`` (relative to t0).

    IPOPT's default (zero) leaves the Lagrangian's Hessian in beta zero (t is linear), and
    equal multipliers put weight on constraints far from active: in both cases the first
    steps leave the feasible set far behind and meet unstable trial points.
    """
    v, G = values.f(b0), values.jac(b0)
    k = v.size
    A = np.vstack([G.T / t0, np.ones((1, k)), 10.0 * np.diag((t0 - v) / t0)])
    rhs = np.concatenate([np.zeros(G.shape[1]), [1.0], np.zeros(k)])
    import scipy.optimize as sopt  # here, not at the top: 0.16 s of start-up
    lam, _ = sopt.nnls(A, rhs)
    return lam


def _solve_epigraph(objective: SumObjective, b0, options, progress):
    """The worst-case design: ``min t  s.t.  w_i J_i(beta) <= t`` and every point's simulator
    radius within the design margin, by IPOPT from ``b0`` (see the module docstring)."""
    n, k = objective.n_params, len(objective.problems)
    values = _PointValues(objective)
    fun = VectorCallback("envelope_max", values)
    radii = VectorCallback("envelope_rho_sim", RadiusValues(objective.problems, n))
    # IPOPT sees the objective over its value at the start (optdisc.design.scale)
    values.scale = 1.0 / reference_J(np.max(values.f(b0)))
    beta = ca.MX.sym("beta", n)
    opts = {**IPOPT_DEFAULTS, **(options.ipopt or {})}
    if options.max_iter is not None:
        opts["max_iter"] = int(options.max_iter)
    # min t  s.t.  w_i J_i(beta) - t + s_i = 0, s_i >= 0: explicit slacks, so that the
    # start carries the multipliers of every constraint and of its slack's bound
    t, slack = ca.MX.sym("t"), ca.MX.sym("s", k)
    nlp = {"x": ca.vertcat(beta, t, slack), "f": t,
           "g": ca.vertcat(fun(beta) - t + slack, radii(beta))}
    v0 = values.f(b0)
    lam = _epigraph_multipliers(values, b0, float(np.max(v0)))
    t0 = float(np.max(v0)) * (1.0 + _EPI_MU)
    x0 = np.concatenate([b0, [t0], t0 - v0])
    # CasADi's sign convention: lam_x < 0 on an active lower bound; lam_g = -d f/d g
    bounds = {"lbg": np.concatenate([np.zeros(k), np.full(k, -np.inf)]),
              "ubg": np.concatenate([np.zeros(k), 1.0 - objective.margins(options.margin)]),
              "lbx": np.concatenate([np.full(n + 1, -np.inf), np.zeros(k)]),
              "lam_g0": np.concatenate([lam, np.zeros(k)]),
              "lam_x0": np.concatenate([np.zeros(n + 1), -lam])}
    opts.update({"warm_start_init_point": "yes", "mu_init": barrier_start(t0),
                 "warm_start_bound_push": _EPI_PUSH, "warm_start_mult_bound_push": _EPI_PUSH,
                 "warm_start_slack_bound_push": _EPI_PUSH, "warm_start_bound_frac": _EPI_PUSH,
                 "warm_start_slack_bound_frac": _EPI_PUSH})
    solver = ca.nlpsol("envelope_ipopt", "ipopt", nlp,
                       {"ipopt": opts, "print_time": False, "error_on_fail": False,
                        "show_eval_warnings": False})
    sol = solver(x0=ca.DM(x0), **bounds)
    stats = solver.stats()
    status = stats.get("return_status", "unknown")
    x = np.asarray(sol["x"], dtype=float).ravel()[:n]
    iters = int(stats.get("iter_count", 0))
    if progress is not None:
        progress(iters, float(sol["f"]) / values.scale, float("nan"))
    if not stats.get("success", False):
        if status == "Maximum_Iterations_Exceeded":
            return x, iters, values.evaluations, False, f"IPOPT status {status}"
        raise SolverError(f"IPOPT (envelope, objective max) failed at fs = {objective.fs:g} "
                          f"Hz: return status {status} after {iters} iterations "
                          f"({values.failures} evaluations unstable at some point)")
    return x, iters, values.evaluations, True, (
        f"IPOPT status {status}; {values.failures} trial point(s) unstable at some operating "
        f"point (cut back)")


def check_envelope_options(objective: str, solver: str) -> None:
    """Raise :class:`ConfigError` unless ``solver`` can minimize ``objective`` over an
    envelope (see :data:`ENVELOPE_SOLVERS`)."""
    if objective not in OBJECTIVES:
        raise ConfigError(f"unknown objective {objective!r}; choose one of "
                          f"{', '.join(OBJECTIVES)}")
    spec = get_solver(solver)
    if objective not in spec.envelope:
        raise ConfigError(
            f"objective {objective!r} needs solver "
            f"{' or '.join(map(repr, ENVELOPE_SOLVERS[objective]))}, not {solver!r}"
            + (f": {spec.envelope_note}" if spec.envelope_note else ""))


def design_envelope(ep: EnvelopeProblem, objective: str = "sum", solver: str = DEFAULT_SOLVER,
                    beta0=None, *, progress=None, **options) -> EnvelopeDesign:
    """One coefficient vector for every point of ``ep`` (see the module docstring).

    Parameters
    ----------
    ep : EnvelopeProblem
    objective : {"sum", "max"}
        Weighted sum of J (every solver with the ``"sum"`` envelope capability of
        :data:`optdisc.design.registry.SOLVERS`), or worst weighted J (epigraph NLP,
        ``"ipopt-reduced"`` only).
    solver : str
        A registered solver whose :attr:`~optdisc.design.registry.SolverSpec.envelope`
        holds ``objective`` (the full-space ``"ipopt"`` has none).
    beta0 : array_like, optional
        A start stable at every point (default: the automatic start of
        :func:`optdisc.design.start.stable_start` over all points).
    progress : callable, optional
        Called as ``progress(iteration, value, gradient_norm)``.
    **options
        The solver's options (:func:`optdisc.design.registry.parse_options`), e.g.
        ``max_iter``, ``margin``; ``progress`` here replaces the solver's own.

    Raises
    ------
    ConfigError
        Unknown objective, or a solver the objective does not support.
    SolverOptionError
        An option the solver does not know, or a value out of its range.
    NoStableStartError, UnstableDesignError
        No start stable at every point (the failing point is named).
    SolverError
        The solver failed, or the answer is unstable at a point.
    """
    if not isinstance(ep, EnvelopeProblem):
        raise ConfigError(f"design_envelope needs an EnvelopeProblem (make_envelope), got "
                          f"{type(ep).__name__}")
    check_envelope_options(objective, solver)
    opts = parse_options(solver, options)  # the one rule
    if progress is not None:
        opts = dataclasses.replace(
            opts, progress=lambda rec: progress(rec.iteration, rec.J, rec.gradient_norm))
    target = envelope_objective(ep)
    t0 = time.perf_counter()
    with blas_threads(max(p.size for p in ep.problems)):  # see optdisc.numerics.threads
        res = get_solver(solver).solve(target, beta0, opts)
        beta, iters, evals, conv = res.beta, res.iterations, res.evaluations, res.converged
        phases, reason, detail = tuple(res.phases), res.stop_reason, res.stop_detail
        on_bounds, bounds = tuple(res.on_bounds), tuple(res.bounds)
        if objective == "max" and len(ep.points) > 1:
            # The epigraph NLP from a poor start wanders (IPOPT trades constraint violation for
            # t and meets unstable trial points); the sum design is smooth and close to the
            # worst-case one, so the epigraph starts from it.
            start = res.beta if res.converged else res.beta0
            beta, it_e, ev_e, conv, detail = _solve_epigraph(target, start, opts, progress)
            iters, evals = iters + it_e, evals + ev_e
            origin = "sum design" if res.converged else "common start"
            phases = (*phases[:-1], Phase(phases[-1].solver if phases else solver,
                                          phases[-1].iterations if phases else res.iterations,
                                          f"{res.stop_detail}; the worst-case (epigraph) NLP "
                                          f"starts from the {origin}"),
                      Phase("ipopt (epigraph, max)", it_e, detail))
            reason = "converged" if conv else "iteration-limit"
            on_bounds = bounds = ()  # the sum design's, not the worst-case answer's
        pts = _points(ep, beta)
        unstable = [point_label(p.parameters) for p in pts if not p.stable]
        if unstable:
            raise SolverError(f"the envelope design beta = {beta.tolist()} is unstable at "
                              f"operating point(s) {'; '.join(unstable)}")
    return EnvelopeDesign(
        beta=ep.check_beta(beta), parameter_names=ep.parameter_names, points=pts,
        weights=ep.weights, objective=objective,
        value=_objective_value(pts, ep.weights, objective), solver=solver,
        converged=bool(conv), iterations=int(iters), evaluations=int(evals),
        wall_s=time.perf_counter() - t0, fs=ep.fs, steps=ep.steps, beta0=res.beta0,
        **family_fields(ep.problems[0], beta), start=res.start, phases=phases,
        stop_reason=reason, stop_detail=detail, on_bounds=on_bounds,
        bounds=bounds, notes=tuple(res.notes))


def family_fields(problem, beta) -> dict:
    """``family``, ``order``, ``structure`` and the step weights ``coefficients`` of
    ``problem``'s family at ``beta`` (the fields every design record carries)."""
    fam = problem.family
    return {"family": str(fam.name), "order": int(fam.order), "structure": str(fam.structure),
            "coefficients": np.asarray(fam.coefficients(beta, problem.n), dtype=float)}


def _family_name(problem) -> str:
    """The registered name of ``problem``'s family (``""`` for an unregistered one)."""
    from ..families.registry import FAMILIES

    fam = problem.family
    return next((k for k, f in FAMILIES.items() if f is fam), "")


class ScheduleWarning(UserWarning):
    """The interpolated coefficients of a schedule are unstable between two knots."""


@dataclass(frozen=True)
class ScheduleCheck:
    """J of the interpolated coefficients at one value of the scheduling variable."""

    value: float
    beta: np.ndarray
    J: float | None
    stable: bool
    spectral_radius: float
    simulator_spectral_radius: float
    e_ss2: float | None = None
    e_t2: float | None = None
    J_error_bound: float | None = None

    def as_dict(self) -> dict:
        return {"value": self.value, "beta": [float(b) for b in self.beta],
                **{k: getattr(self, k) for k in FIDELITY_KEYS}}


@dataclass(frozen=True)
class Schedule:
    """Coefficients designed at the knots of one parameter, interpolated linearly between
    them and held constant outside the knots.

    Attributes
    ----------
    variable : str
        The scheduling parameter (e.g. ``"W"``).
    knots : numpy.ndarray
        Increasing knot values.
    betas : numpy.ndarray
        ``(len(knots), n_params)``: the design at each knot.
    knot_J : numpy.ndarray
        J of each knot's design at its knot.
    midpoints : tuple of ScheduleCheck
        The interpolated coefficients checked halfway between neighbouring knots.
    parameter_names : tuple of str
    fs : float
    steps : int
    family : str
        The formula family's registered name (``""``: the family registered for ``steps``).
    knot_points : tuple of PointFidelity
        The fidelity record of each knot's design at its knot.
    coefficients : numpy.ndarray
        The step weights of each knot's design: ``(len(knots), steps, n)`` (diagonal) or
        ``(len(knots), steps, n, n)`` (full), in state order.
    order : int
    structure : str
        The family's order conditions and structure.
    """

    variable: str
    knots: np.ndarray
    betas: np.ndarray
    knot_J: np.ndarray
    midpoints: tuple
    parameter_names: tuple
    fs: float
    steps: int
    family: str = ""
    knot_points: tuple = ()
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    order: int = 0
    structure: str = "diagonal"

    def beta_at(self, value: float) -> np.ndarray:
        """The interpolated coefficients at ``value`` (clamped to the end knots)."""
        v = float(value)
        if not math.isfinite(v):
            raise ParameterValueError(f"schedule variable {self.variable} = {value!r} is not "
                                      f"finite")
        k, B = self.knots, self.betas
        if v <= k[0]:
            return B[0].copy()
        if v >= k[-1]:
            return B[-1].copy()
        j = int(np.searchsorted(k, v, side="left")) - 1  # k[j] < v <= k[j + 1]
        t = (v - k[j]) / (k[j + 1] - k[j])  # the same operations as the generated C
        return B[j] + t * (B[j + 1] - B[j])

    @property
    def stable(self) -> bool:
        return all(c.stable for c in self.midpoints)

    def as_dict(self) -> dict:
        """The schedule as plain data: the family (``family``, ``steps``, ``order``,
        ``structure``), the knots, each knot's ``coefficients`` (step weights) and ``betas``,
        each knot's fidelity record (``knot_points``) and the midpoint checks."""
        return {"family": self.family, "steps": self.steps, "order": int(self.order),
                "structure": self.structure, "variable": self.variable,
                "knots": self.knots.tolist(),
                "coefficients": np.asarray(self.coefficients, dtype=float).tolist(),
                "betas": self.betas.tolist(), "knot_J": self.knot_J.tolist(),
                "knot_points": [p.as_dict() for p in self.knot_points],
                "midpoints": [c.as_dict() for c in self.midpoints],
                "parameter_names": list(self.parameter_names), "fs": self.fs,
                "stable": self.stable}

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "schedule") -> Schedule:
        """The schedule of :meth:`as_dict` (after :func:`optdisc.serialize.dumps` and
        ``json.loads``: an unstable midpoint's J is ``None``).

        Raises
        ------
        ConfigError
            A field is missing or malformed, the knots are fewer than two or not increasing,
            or the table does not have one row of ``len(parameter_names)`` finite numbers per
            knot; the message names ``source`` and the field.
        """
        def bad(field, why):
            raise ConfigError(f"{source}: not a schedule: field {field!r} {why}")

        if not isinstance(data, Mapping):
            bad("(top level)", f"is not a table (got {type(data).__name__})")
        for key in ("variable", "knots", "betas", "parameter_names", "fs", "steps"):
            if key not in data:
                bad(key, "is missing")
        if not isinstance(data["variable"], str) or not data["variable"]:
            bad("variable", f"is not a parameter name (got {data['variable']!r})")

        def numbers(value, field):
            if not isinstance(value, list) or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                bad(field, f"is not a list of numbers (got {value!r:.80})")
            arr = np.array(value, dtype=float)
            if not np.all(np.isfinite(arr)):
                bad(field, "holds a value that is not finite")
            return arr

        knots = numbers(data["knots"], "knots")
        if knots.size < 2 or np.any(np.diff(knots) <= 0):
            bad("knots", f"must be at least two increasing values, got {knots.tolist()}")
        names = data["parameter_names"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            bad("parameter_names", f"is not a list of names (got {names!r:.80})")
        rows = data["betas"]
        if not isinstance(rows, list) or len(rows) != knots.size:
            bad("betas", f"must have one row per knot ({knots.size})")
        betas = np.array([numbers(r, f"betas[{i}]") for i, r in enumerate(rows)])
        if betas.shape != (knots.size, len(names)):
            bad("betas", f"must have {len(names)} coefficients per knot "
                         f"({', '.join(names)}), got shape {list(betas.shape)}")
        fs, steps = data["fs"], data["steps"]
        if isinstance(fs, bool) or not isinstance(fs, (int, float)) or not fs > 0:
            bad("fs", f"is not a positive frame rate (got {fs!r})")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            bad("steps", f"is not a number of steps (got {steps!r})")
        knot_J = data.get("knot_J")
        knot_J = (np.full(knots.size, np.nan) if knot_J is None else
                  np.array([np.nan if v is None else float(v) for v in knot_J]))
        mids = []
        for i, c in enumerate(data.get("midpoints") or ()):
            try:
                mids.append(ScheduleCheck(float(c["value"]), np.array(c["beta"], dtype=float),
                                          None if c["J"] is None else float(c["J"]),
                                          bool(c["stable"]), float(c["spectral_radius"]),
                                          float(c["simulator_spectral_radius"]),
                                          c.get("e_ss2"), c.get("e_t2"),
                                          c.get("J_error_bound")))
            except (KeyError, TypeError, ValueError):
                bad(f"midpoints[{i}]", "is malformed")
        family = data.get("family") or ""
        if not isinstance(family, str):
            bad("family", f"is not a family name (got {family!r})")
        pts = []
        for i, c in enumerate(data.get("knot_points") or ()):
            try:
                pts.append(PointFidelity(dict(c["parameters"]), c["J"], bool(c["stable"]),
                                         float(c["spectral_radius"]),
                                         float(c["simulator_spectral_radius"]), c.get("e_ss2"),
                                         c.get("e_t2"), c.get("J_error_bound")))
            except (KeyError, TypeError, ValueError):
                bad(f"knot_points[{i}]", "is malformed")
        coefficients = np.asarray(data.get("coefficients") or np.zeros((0, 0, 0)), dtype=float)
        return cls(data["variable"], knots, betas, knot_J, tuple(mids), tuple(names),
                   float(fs), int(steps), family, tuple(pts), coefficients,
                   int(data.get("order") or 0), str(data.get("structure") or "diagonal"))


def design_schedule(model, variable: str, knots, fs, steps=2, env: Environment | None = None,
                    *, solver: str = DEFAULT_SOLVER, overrides: Mapping | None = None,
                    **options) -> Schedule:
    """Design at each knot of ``variable`` and check the interpolation at the midpoints.

    Each knot's design starts from the previous knot's answer when that is stable there
    (else from the automatic stable start). A midpoint where the interpolated coefficients
    are unstable gets a :class:`ScheduleWarning` and ``stable=False`` in its check.

    Raises
    ------
    UnknownParameterError, ParameterValueError
        Bad variable or knots (fewer than two, not finite, not strictly increasing).
    SolverError
        A knot's design did not converge.
    """
    try:
        vals = [float(v) for v in knots]
    except (TypeError, ValueError):
        raise ParameterValueError(f"knots of {variable} must be a sequence of numbers, got "
                                  f"{knots!r}") from None
    drop = next((i for i in range(1, len(vals)) if not vals[i] > vals[i - 1]), None)
    if drop is not None or not all(math.isfinite(v) for v in vals):
        raise ParameterValueError(
            f"knots of {variable} must be finite and strictly increasing (the order of the "
            f"coefficient table), got {vals}"
            + (f": {vals[drop]:g} follows {vals[drop - 1]:g}" if drop is not None else ""))
    if len(vals) < 2:
        raise ParameterValueError(f"a schedule needs at least two knots of {variable}, got "
                                  f"{list(knots)!r}")
    ep = make_envelope(model, {variable: vals}, fs, steps, env, overrides=overrides)
    betas, knot_J, prev, knot_points = [], [], None, []
    for p, prob in zip(ep.points, ep.problems):
        try:
            res = design(prob, solver, beta0=prev, auto_start=True, **options)
        except OptdiscError as exc:
            raise type(exc)(f"schedule knot {point_label(p)}: {exc}") from exc
        if not res.converged:
            raise SolverError(f"schedule knot {point_label(p)}: the design did not converge "
                              f"({res.message})")
        betas.append(res.beta)
        knot_J.append(res.J)
        knot_points.append(PointFidelity.of(p, res.fidelity))
        prev = res.beta
    betas = np.array(betas)
    sched = Schedule(variable, np.array(vals), betas, np.array(knot_J), (), ep.parameter_names,
                     ep.fs, ep.steps)
    mids = [0.5 * (a + b) for a, b in zip(vals[:-1], vals[1:])]
    mep = make_envelope(model, {variable: mids}, fs, steps, env, overrides=overrides)
    checks = []
    for v, prob in zip(mids, mep.problems):
        b = sched.beta_at(v)
        f = evaluate(prob, b)
        checks.append(ScheduleCheck(v, b, f.J, bool(f.stable), float(f.spectral_radius),
                                    float(f.simulator_spectral_radius), f.e_ss2, f.e_t2,
                                    f.J_error_bound))
        if not f.stable:
            warnings.warn(ScheduleWarning(
                f"the interpolated schedule is unstable at {variable} = {v:g} (spectral "
                f"radius {f.spectral_radius:.6g}); add a knot there"), stacklevel=2)
    fam = ep.problems[0].family
    coefficients = np.array([fam.coefficients(b, ep.problems[0].n) for b in betas], dtype=float)
    return Schedule(variable, np.array(vals), betas, np.array(knot_J), tuple(checks),
                    ep.parameter_names, ep.fs, ep.steps, _family_name(ep.problems[0]),
                    tuple(knot_points), coefficients, int(fam.order), str(fam.structure))
