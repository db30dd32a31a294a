"""Command-line options shared by the commands that build a design problem."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..envelope import Schedule
from ..errors import ConfigError
from ..families.multistep import STRUCTURES
from ..families.registry import (
    FORMULAS,
    check_steps,
    family_for,
    get_family,
    get_formula,
    step_choices,
)
from ..model.fmi import is_fmu_reference, parse_fmu_reference, read_fmu
from ..model.loading import load_plant
from ..problem.augmented import DesignProblem, check_fs, make_problem
from ..problem.environment import Environment
from ..problem.holds import HOLDS
from ..study.bundle import read_design
from . import parse_sets

__all__ = [
    "add_environment_arguments",
    "add_formula_arguments",
    "environment_from_args",
    "problem_from_args",
    "beta_from_args",
    "parse_float_list",
    "add_frame_formula_arguments",
    "FrameFormula",
    "frame_formula_from_args",
    "DesignEntry",
    "design_entry_from_args",
    "ScheduleEntry",
    "schedule_entry_from_args",
    "add_family_arguments",
    "family_from_args",
    "parse_coefficients",
    "PointFormula",
    "point_formula_from_args",
    "stored_design_defaults",
    "jacobian_record",
    "print_jacobian_note",
]


def parse_float_list(text: str, what: str) -> list[float]:
    """``"1.5,1.2"`` -> ``[1.5, 1.2]`` with a clear error naming ``what``."""
    out = []
    for item in str(text).split(","):
        item = item.strip()
        try:
            v = float(item)
        except ValueError:
            raise ConfigError(f"{what}: {item!r} is not a number (in {text!r})") from None
        if not np.isfinite(v):
            raise ConfigError(f"{what}: {item!r} is not finite")
        out.append(v)
    return out


def add_environment_arguments(p: argparse.ArgumentParser) -> None:
    """``--alpha``, prefilter, input model, noise and hold options (defaults: the paper's
    Section IV set-up, see :class:`optdisc.Environment`)."""
    d = Environment()
    g = p.add_argument_group("environment (defaults: the paper's Section IV set-up)")
    g.add_argument("--alpha", type=float, default=d.alpha,
                   help=f"weight of the transient error in J (default {d.alpha})")
    g.add_argument("--prefilter-order", type=int, default=d.prefilter_order,
                   help=f"Butterworth prefilter order, 0 = none (default {d.prefilter_order})")
    g.add_argument("--prefilter-cutoff-hz", type=float, default=None,
                   help="prefilter cutoff in Hz (default: equal to fs)")
    g.add_argument("--input-pole", type=float, default=d.input_pole,
                   help=f"pole of the first-order input model, rad/s (default {d.input_pole})")
    g.add_argument("--input-noise", type=float, default=0.0,
                   help="intensity W of the input-model noise (default 0)")
    g.add_argument("--prefilter-noise", type=float, default=0.0,
                   help="intensity Pi of the prefilter measurement noise (default 0)")
    g.add_argument("--discretization-noise", type=float, default=0.0,
                   help="covariance W_I of the discretization noise (default 0)")
    g.add_argument("--initial-covariance", choices=("input", "sphere"), default="input",
                   help="X0: unit variance on the input-model state (default) or uniform on the "
                   "unit sphere of the augmented state")
    g.add_argument("--hold", choices=tuple(HOLDS), default=d.hold,
                   help=f"output reconstruction (default {d.hold})")


def add_family_arguments(p: argparse.ArgumentParser, *, steps_default=None) -> None:
    """``--steps S`` (1..4), ``--order P`` and ``--structure diagonal|full``."""
    p.add_argument("--steps", type=int, choices=step_choices(), default=steps_default,
                   help="steps of the open formula, 1..4 (default: the named formula's, "
                   "else 2)")
    p.add_argument("--order", type=int, default=None,
                   help="order conditions imposed per state: 0 free, 1 consistent "
                   "(sum_j B_j = I), up to --steps (only AB-s); default 0 for one step, "
                   "1 otherwise (the paper's families)")
    p.add_argument("--structure", choices=STRUCTURES, default=None,
                   help="coefficient structure: one coefficient per state and step "
                   "(diagonal, default) or an n x n matrix per step (full)")


def add_formula_arguments(p: argparse.ArgumentParser, *, required: bool = True,
                          design: bool = False) -> None:
    """``--formula NAME | --beta B1,... | --coefficients "B0;B1;..."`` (with ``design``, also
    ``| --design FILE``) and the family options."""
    g = p.add_mutually_exclusive_group(required=required)
    if design:
        g.add_argument("--design", metavar="FILE[#KEY]",
                       help="the coefficients of a saved design: the --json output of optdisc "
                       "design (also --envelope, --schedule), evaluate or compare "
                       "(FILE#SOLVER[@FS] for a row), or RESULTS.json#ID of a study bundle; "
                       "its model parameters, frame rate and environment are the defaults")
    g.add_argument("--formula", help=f"named formula: {', '.join(FORMULAS)}")
    g.add_argument("--beta", help="the family's free coefficients, comma-separated (one per "
                   "state for the paper's families)")
    g.add_argument("--coefficients", metavar="B0;B1;...",
                   help="step weights of any s-step formula: comma-separated numbers per "
                   "step (n for diagonal B_j, n*n row-major for full), semicolons between "
                   "steps; --order (default 0) says which conditions they must satisfy")
    add_family_arguments(p)


def parse_coefficients(text: str, n: int) -> tuple[np.ndarray, str]:
    """``"B0;B1;..."`` -> the step weights (shape ``(s, n)`` or ``(s, n, n)``) and the
    structure (``"diagonal"`` for n numbers per step, ``"full"`` for n*n)."""
    groups = [parse_float_list(g, f"--coefficients step {j}")
              for j, g in enumerate(str(text).split(";"))]
    s = len(groups)
    if not 1 <= s <= max(step_choices()):
        raise ConfigError(f"--coefficients gives {s} steps (semicolon-separated groups); "
                          f"1 to {max(step_choices())} are possible: {text!r}")
    counts = {len(g) for g in groups}
    if len(counts) != 1 or counts.pop() not in (n, n * n):
        raise ConfigError(
            f"--coefficients: each step needs {n} numbers (diagonal B_j) or {n * n} (full "
            f"B_j, row-major), the same for every step; got {[len(g) for g in groups]} in "
            f"{text!r}")
    B = np.array(groups)
    if B.shape[1] == n:
        return B, "diagonal"
    return B.reshape(s, n, n), "full"


def family_from_args(args, n: int | None = None):
    """The formula family the arguments select (named formula, ``--coefficients`` or
    ``--steps/--order/--structure``); ``n`` states for ``--coefficients``."""
    order = getattr(args, "order", None)
    structure = getattr(args, "structure", None)
    if getattr(args, "formula", None):
        f = get_formula(args.formula)
        fam = get_family(f.family)
        for opt, given, own in (("--steps", args.steps, fam.steps), ("--order", order,
                                 fam.order), ("--structure", structure, fam.structure)):
            if given is not None and given != own:
                raise ConfigError(f"formula {f.name!r} belongs to the {fam.name} family "
                                  f"({opt} {own}); {opt} {given} contradicts it")
        return fam
    if getattr(args, "coefficients", None):
        if n is None:
            raise ConfigError("--coefficients needs the model's state count")
        B, st = parse_coefficients(args.coefficients, n)
        if structure is not None and structure != st and n > 1:
            raise ConfigError(f"--coefficients gives {st} B_j; --structure {structure} "
                              "contradicts it")
        if args.steps is not None and args.steps != B.shape[0]:
            raise ConfigError(f"--coefficients gives {B.shape[0]} steps; --steps "
                              f"{args.steps} contradicts it")
        return family_for(B.shape[0], 0 if order is None else order, st)
    steps = check_steps(args.steps if args.steps is not None else 2)
    return family_for(steps, order, structure or "diagonal")


def environment_from_args(args) -> Environment:
    return Environment(
        alpha=args.alpha,
        prefilter_order=args.prefilter_order,
        prefilter_cutoff_hz=args.prefilter_cutoff_hz,
        input_pole=args.input_pole,
        input_noise=args.input_noise,
        prefilter_noise=args.prefilter_noise,
        discretization_noise=args.discretization_noise,
        initial_covariance=args.initial_covariance,
        hold=args.hold,
    )


def jacobian_record(problem: DesignProblem, fidelity) -> dict:
    """How the problem's linearization is computed and what it does to J: ``jacobian_method``
    and ``jacobian_error_estimate`` of :class:`optdisc.Linearization`, and
    ``J_linearization_error`` of ``fidelity`` (a :class:`~optdisc.fidelity.Fidelity` or a
    design result; ``None`` for exact Jacobians); a result document's keys."""
    lin = problem.linearization
    return {"jacobian_method": lin.method if lin is not None else "exact",
            "jacobian_error_estimate": lin.error_estimate if lin is not None else 0.0,
            "J_linearization_error": getattr(fidelity, "J_linearization_error", None)}


def print_jacobian_note(record: dict) -> None:
    """One line saying how A, B, C, D were computed, unless exactly (by automatic
    differentiation); J's estimated error from them is printed beside J."""
    if record["jacobian_method"] != "exact":
        print(f"A, B, C, D by {record['jacobian_method']} (estimated largest error of an entry "
              f"{record['jacobian_error_estimate']:.1e})")


def problem_from_args(args, fs=None) -> tuple[DesignProblem, object]:
    """Load the model and build the design problem from the parsed arguments."""
    plant = load_plant(args.model, parse_sets(args.sets))
    fs = check_fs(args.fs if fs is None else fs)
    family = family_from_args(args, plant.n)
    problem = make_problem(plant, fs, family, environment_from_args(args))
    return problem, plant


def beta_from_args(args, problem: DesignProblem) -> np.ndarray:
    if getattr(args, "formula", None):
        return get_formula(args.formula).beta_vector(problem.n)
    if getattr(args, "coefficients", None):
        B, _ = parse_coefficients(args.coefficients, problem.n)
        return problem.check_beta(problem.family.parameters_from_coefficients(B, problem.n))
    return problem.check_beta(parse_float_list(args.beta, "--beta"))


def add_frame_formula_arguments(p: argparse.ArgumentParser, *, schedule: bool = False,
                                required: bool = True) -> None:
    """``--fs``, ``--formula | --beta | --coefficients | --design RESULTS.json#ID`` and the
    family options: the formula of a real-time frame (``optdisc codegen``, ``optdisc fmu``);
    with ``schedule``, also ``--schedule NAME=K1,K2,...`` (a schedule designed here); with
    ``required=False`` the command checks itself whether it needs a formula."""
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--formula", help=f"named formula: {', '.join(FORMULAS)}")
    g.add_argument("--beta", help="the family's free coefficients, comma-separated (one per "
                   "state for the paper's families)")
    g.add_argument("--coefficients", metavar="B0;B1;...",
                   help="step weights of an s-step formula: comma-separated numbers per step, "
                   "semicolons between steps")
    g.add_argument("--design", metavar="FILE[#KEY]",
                   help="a saved design: the --json output of optdisc design, evaluate or "
                   "compare (FILE#SOLVER[@FS] for a row), or a design of a study bundle, e.g. "
                   "results/rotor/results.json#fs30-two-step-paper" + (
                       "; or a schedule: a schedule task of an envelope study, or a file "
                       "saved by optdisc design --schedule ... --json" if schedule else ""))
    if schedule:
        g.add_argument("--schedule", metavar="NAME=K1,K2,...",
                       help="design at the knots of one parameter (increasing) and emit the "
                       "interpolated schedule (the parameter is an input of the frame)")
    add_family_arguments(p)


@dataclass(frozen=True)
class FrameFormula:
    """A formula resolved from :func:`add_frame_formula_arguments`: the plant it runs on, the
    frame rate, the family's number of steps, its coefficients and, for ``--design``, the
    design's J and environment (``None`` otherwise)."""

    plant: object
    fs: float
    steps: object
    beta: np.ndarray
    label: str
    J: float | None
    environment: Environment | None


def _check_same(name, given, stored, ref):
    if given is not None and given != stored:
        raise ConfigError(f"{name} {given:g} contradicts the design {ref} ({name} {stored:g}); "
                          f"leave {name} out")


@dataclass(frozen=True)
class DesignEntry:
    """A ``--design`` of fixed coefficients checked against ``MODEL``, ``--fs`` and
    ``--steps``: its frame rate, steps, family, coefficients, label, J, environment (``None``
    where the document records none) and model parameters."""

    fs: float
    steps: int
    beta: np.ndarray
    label: str
    J: float | None
    environment: Environment | None
    parameters: dict
    family: object = None


def _check_model(args, ref, also=()) -> None:
    """Refuse a design made for another model than ``MODEL``: a design names its plant's
    name, which for an FMU plant is the FMU's ``modelName`` (accepted for that FMU with any
    selection)."""
    if ref is None or ref in also:
        return
    model = args.model
    if is_fmu_reference(model):
        path, _ = parse_fmu_reference(model)
        if ref == read_fmu(path).model_name:
            return
        model = str(path)
    if model != ref and Path(model).resolve() != Path(str(ref)).resolve():
        raise ConfigError(f"the design {args.design} was made for model {ref!r}, not "
                          f"{args.model!r}")


def _check_family(args, family, ref) -> None:
    """``--steps``, ``--order`` and ``--structure``, when given, must be the design's."""
    for opt, given, own in (("--steps", getattr(args, "steps", None), family.steps),
                            ("--order", getattr(args, "order", None), family.order),
                            ("--structure", getattr(args, "structure", None),
                             family.structure)):
        if given is not None and given != own:
            raise ConfigError(f"{opt} {given} contradicts the design {ref} ({opt} {own}); "
                              f"leave {opt} out")


def design_entry_from_args(args, also=()) -> DesignEntry:
    """Read ``args.design`` (any document :func:`optdisc.study.bundle.read_design` reads); a
    design for another model than ``MODEL`` (or one of the names ``also``: the model name
    inside an FMU), or ``--fs``/``--steps``/``--order``/``--structure`` other than the
    design's, is refused naming both."""
    d = read_design(args.design)
    _check_model(args, d.model, tuple(also))
    if d.schedule is not None:
        raise ConfigError(f"the design {args.design} is a coefficient schedule in "
                          f"{d.schedule.variable!r}; only `optdisc codegen`, `optdisc "
                          "evaluate` and `optdisc simulate` take schedules (give a design of "
                          "fixed coefficients)")
    _check_same("--fs", args.fs, d.fs, args.design)
    _check_family(args, d.family, args.design)
    return DesignEntry(d.fs, int(d.family.steps), d.beta, d.label, d.J, d.environment,
                       dict(d.parameters), d.family)


def frame_formula_from_args(args) -> FrameFormula:
    """Resolve ``--formula``/``--beta``/``--design`` with ``--fs``, ``--steps`` and ``--set``.

    A ``--design`` must be for ``MODEL``; ``--fs``, ``--steps`` and ``--set`` values other than
    the design's are refused, naming both.
    """
    sets = parse_sets(args.sets)
    if args.design:
        d = design_entry_from_args(args)
        plant = load_plant(args.model, d.parameters)
        if sets:
            wanted = load_plant(args.model, {**d.parameters, **sets})
            for k, q in wanted.parameters.items():
                made = plant.parameters[k].value
                if q.value != made:
                    raise ConfigError(
                        f"the design {args.design} was made with {k} = {made!r}, not --set "
                        f"{k}={sets.get(k, q.value)}; drop the --set or design for that value")
        return FrameFormula(plant, d.fs, d.family, d.beta, d.label, d.J, d.environment)
    plant = load_plant(args.model, sets)
    g = given_formula_from_args(args, plant.n)
    return FrameFormula(plant, g.fs, g.family, g.beta, g.label, None, None)


@dataclass(frozen=True)
class GivenFormula:
    """A formula given by ``--formula``, ``--beta`` or ``--coefficients`` with ``--fs`` and the
    family options: frame rate, family, coefficients and label."""

    fs: float
    family: object
    beta: np.ndarray
    label: str


def given_formula_from_args(args, n: int) -> GivenFormula:
    """The formula of ``--formula``/``--beta``/``--coefficients`` with ``--fs`` and the family
    options for a plant of ``n`` continuous states (a Plant's, or an FMU's before it is
    loaded).

    Raises
    ------
    ConfigError
        No ``--fs``; options that give no formula of the family for ``n`` states.
    """
    if args.fs is None:
        raise ConfigError("--fs is required (unless --design gives it)")
    fs = check_fs(args.fs)
    family = family_from_args(args, n)
    if args.formula:
        beta, label = get_formula(args.formula).beta_vector(n), args.formula
    elif getattr(args, "coefficients", None):
        B, _ = parse_coefficients(args.coefficients, n)
        beta = family.parameters_from_coefficients(B, n)
        label = f"coefficients = {args.coefficients}"
    else:
        beta, label = parse_float_list(args.beta, "--beta"), f"beta = {args.beta}"
    return GivenFormula(fs, family, np.asarray(beta, dtype=float), label)


@dataclass(frozen=True)
class ScheduleEntry:
    """A ``--design`` that is a coefficient schedule: the schedule and the model parameters it
    was designed with (besides its variable)."""

    schedule: Schedule
    parameters: dict
    label: str


def schedule_entry_from_args(args) -> ScheduleEntry | None:
    """The schedule of ``args.design``, or ``None`` when it names a design of fixed
    coefficients.

    ``args.design`` is ``RESULTS.json#ID`` of a schedule task of an envelope study bundle, or
    a file written by ``optdisc design MODEL --schedule ... --json``. The schedule must be for
    ``MODEL``; ``--fs`` and ``--steps``, when given, must be its own.
    """
    ref = args.design
    d = read_design(ref)
    if d.schedule is None:
        return None
    _check_model(args, d.model)
    sched = d.schedule
    _check_same("--fs", args.fs, sched.fs, ref)
    _check_same("--steps", args.steps, sched.steps, ref)
    return ScheduleEntry(sched, dict(d.parameters), d.label)


@dataclass(frozen=True)
class PointFormula:
    """The formula of ``--formula``/``--beta``/``--coefficients``/``--design`` on the
    design problem it is evaluated in (``optdisc evaluate``, ``optdisc simulate``)."""

    problem: DesignProblem
    plant: object
    beta: np.ndarray
    label: str | None


def stored_design_defaults(args, d):
    """The plant parameters, frame rate, environment and family of the stored design ``d``
    with the command line's ``--set``, ``--fs`` and environment options over them (the
    environment options count as given where they differ from the defaults)."""
    _check_model(args, d.model)
    params = {**d.parameters, **parse_sets(args.sets)}
    fs = check_fs(d.fs if args.fs is None else args.fs)
    given = environment_from_args(args)
    env = d.environment if given == Environment() and d.environment is not None else given
    if d.schedule is not None:
        family = get_family(d.schedule.family or d.schedule.steps)
    else:
        family = d.family
    _check_family(args, family, args.design)
    return params, fs, env, family


def point_formula_from_args(args) -> PointFormula:
    """The formula the arguments give and its design problem; a ``--design`` schedule runs
    its coefficients at the model's value of its variable."""
    if not getattr(args, "design", None):
        if args.fs is None:
            raise ConfigError("--fs is required (unless --design gives it)")
        problem, plant = problem_from_args(args)
        coefficients = getattr(args, "coefficients", None)
        label = args.formula or (f"coefficients = {coefficients}" if coefficients else None)
        return PointFormula(problem, plant, beta_from_args(args, problem), label)
    d = read_design(args.design)
    params, fs, env, family = stored_design_defaults(args, d)
    plant = load_plant(args.model, params)
    problem = make_problem(plant, fs, family, env)
    if d.schedule is not None:
        own = plant.parameters.get(d.schedule.variable)
        if own is None or own.choices is not None:
            raise ConfigError(f"the schedule of {args.design} is in "
                              f"{d.schedule.variable!r}, which is not a numeric parameter of "
                              f"model {plant.name!r}")
        beta = d.schedule.beta_at(float(own.value))
    else:
        beta = d.beta
    return PointFormula(problem, plant, problem.check_beta(beta), d.label)
