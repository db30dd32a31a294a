"""Command-line options shared by the commands that build a design problem."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bundle import find_design
from ..environment import Environment
from ..errors import ConfigError
from ..formulas import FORMULAS, check_steps, get_formula, step_choices
from ..holds import HOLDS
from ..loading import load_plant
from ..problem import DesignProblem, check_fs, make_problem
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


def add_formula_arguments(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """``--formula NAME | --beta B1,...`` and ``--steps``."""
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--formula", help=f"named formula: {', '.join(FORMULAS)}")
    g.add_argument("--beta", help="coefficients, one per state in the model's state order")
    p.add_argument("--steps", type=int, choices=step_choices(), default=None,
                   help="one- or two-step formula (default: the named formula's, else 2)")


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


def steps_from_args(args) -> int:
    if getattr(args, "formula", None):
        f = get_formula(args.formula)
        if args.steps is not None and args.steps != f.steps:
            raise ConfigError(
                f"formula {f.name!r} is a {f.steps}-step formula; "
                f"--steps {args.steps} contradicts it"
            )
        return f.steps
    return check_steps(args.steps if args.steps is not None else 2)


def problem_from_args(args, fs=None) -> tuple[DesignProblem, object]:
    """Load the model and build the design problem from the parsed arguments."""
    plant = load_plant(args.model, parse_sets(args.sets))
    fs = check_fs(args.fs if fs is None else fs)
    problem = make_problem(plant, fs, steps_from_args(args), environment_from_args(args))
    return problem, plant


def beta_from_args(args, problem: DesignProblem) -> np.ndarray:
    if getattr(args, "formula", None):
        return get_formula(args.formula).beta_vector(problem.n)
    return problem.check_beta(parse_float_list(args.beta, "--beta"))


def add_frame_formula_arguments(p: argparse.ArgumentParser) -> None:
    """``--fs``, ``--formula | --beta | --design RESULTS.json#ID`` and ``--steps``: the formula
    of a real-time frame (``optdisc codegen``, ``optdisc fmu``)."""
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--formula", help=f"named formula: {', '.join(FORMULAS)}")
    g.add_argument("--beta", "--coefficients", dest="beta",
                   help="coefficients, one per state in the model's state order")
    g.add_argument("--design", metavar="RESULTS.json#ID",
                   help="a design of a study bundle, e.g. results/rotor/results.json#"
                   "fs30-two-step-paper")
    p.add_argument("--steps", type=int, choices=step_choices(), default=None,
                   help="number of steps of the formula family (default: the formula's or the "
                   "design's, else 2)")


@dataclass(frozen=True)
class FrameFormula:
    """A formula resolved from :func:`add_frame_formula_arguments`: the plant it runs on, the
    frame rate, the family's number of steps, its coefficients and, for ``--design``, the
    design's J and environment (``None`` otherwise)."""

    plant: object
    fs: float
    steps: int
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
    """A ``--design RESULTS.json#ID`` checked against ``MODEL``, ``--fs`` and ``--steps``: its
    frame rate, steps, coefficients, label, J, environment and model parameters."""

    fs: float
    steps: int
    beta: np.ndarray
    label: str
    J: float | None
    environment: Environment
    parameters: dict


def design_entry_from_args(args) -> DesignEntry:
    """Read ``args.design``; a design for another model, or ``--fs``/``--steps`` other than
    the design's, is refused naming both."""
    entry, data = find_design(args.design)
    s = entry["settings"]
    study_model = data["study"]["settings"]["model"]
    ref = s.get("model", study_model.get("ref"))
    if args.model != ref and Path(args.model).resolve() != Path(str(ref)).resolve():
        raise ConfigError(f"the design {args.design} was made for model {ref!r}, not "
                          f"{args.model!r}")
    _check_same("--fs", args.fs, s["fs"], args.design)
    _check_same("--steps", args.steps, s["steps"], args.design)
    result = entry["result"]
    return DesignEntry(float(s["fs"]), int(s["steps"]), np.asarray(result["beta"], dtype=float),
                       f"{args.design.rpartition('/')[2]} ({entry['kind']})", result.get("J"),
                       Environment(**s.get("environment", {})),
                       dict(s.get("parameters", study_model.get("parameters", {}))))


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
        return FrameFormula(plant, d.fs, d.steps, d.beta, d.label, d.J, d.environment)
    if args.fs is None:
        raise ConfigError("--fs is required (unless --design gives it)")
    fs = check_fs(args.fs)
    if args.formula:
        f = get_formula(args.formula)
        if args.steps is not None and args.steps != f.steps:
            raise ConfigError(f"formula {f.name!r} is a {f.steps}-step formula; --steps "
                              f"{args.steps} contradicts it")
        plant = load_plant(args.model, sets)
        return FrameFormula(plant, fs, f.steps, f.beta_vector(plant.n), f.name, None, None)
    steps = check_steps(args.steps if args.steps is not None else 2)
    beta = np.asarray(parse_float_list(args.beta, "--beta"), dtype=float)
    return FrameFormula(load_plant(args.model, sets), fs, steps, beta, f"beta = {args.beta}",
                        None, None)
