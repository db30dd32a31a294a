"""``optdisc design MODEL --fs HZ``: the optimal coefficients beta (Section III)."""

from __future__ import annotations

import sys
import warnings

import numpy as np

from ..design import DEFAULT_SOLVER, SOLVERS, design
from ..design.checks import LemmaWarning
from ..design.registry import check_option, get_solver, solvers_with, solvers_with_option
from ..design.search import check_search_options, search
from ..errors import ConfigError, ParameterValueError
from ..families.registry import check_steps
from ..numerics.lyapunov import format_radius
from ..problem.augmented import check_fs
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json
from .envelope import add_envelope_arguments, add_objective_arguments, run_schedule
from .envelope import run_design as run_envelope_design
from .options import (
    add_environment_arguments,
    add_family_arguments,
    jacobian_record,
    parse_float_list,
    print_jacobian_note,
    problem_from_args,
)

__all__ = ["register", "add_solver_arguments", "solver_options", "check_flag",
           "EXIT_UNCONVERGED", "print_lemma_warnings"]

#: Exit status when a design stopped without converging (iteration limit) and
#: ``--allow-unconverged`` was not given.
EXIT_UNCONVERGED = 3


def add_solver_arguments(p) -> None:
    """``--steps``, ``--beta0``, ``--auto-start``, ``--max-iter``, ``--allow-unconverged``."""
    add_family_arguments(p, steps_default=2)
    p.add_argument("--beta0", default=None, metavar="B1,...",
                   help="stable starting coefficients, one per state (default: automatic "
                   "stable start)")
    p.add_argument("--auto-start", action="store_true",
                   help="if --beta0 is unstable, search for a stable start instead of failing")
    p.add_argument("--margin", type=float, default=None, metavar="DELTA",
                   help="design margin: keep the simulator spectral radius at or below "
                   "1 - DELTA (default: no simulator mode decays 100 times slower than the "
                   f"plant's slowest; solvers {', '.join(solvers_with('margin'))})")
    p.add_argument("--max-iter", type=int, default=None,
                   help="iteration limit (default: each solver's own)")
    p.add_argument("--allow-unconverged", action="store_true",
                   help=f"exit 0 even when the iteration limit is reached (default: exit "
                   f"{EXIT_UNCONVERGED})")


def check_flag(solver: str | None, name: str, value, flag: str):
    """The value of the flag ``flag`` that sets solver option ``name``, checked by the
    option's rule in the solver registry (``solver``: ``None`` for every solver that has the
    option, e.g. ``optdisc compare``'s).

    Raises
    ------
    SolverOptionError
        The value is refused (the message names ``flag``).
    ConfigError
        ``solver`` has no such option.
    """
    having = solvers_with_option(name)
    if solver is not None and solver not in having:
        either = ", ".join(having[:-1]) + (" or " if len(having) > 1 else "") + having[-1]
        raise ConfigError(f"{flag} needs --solver {either}; the {solver} solver has no {name} "
                          "option")
    return check_option(solver or having[0], name, value, flag)


def solver_options(args, solver: str | None = None) -> dict:
    """Solver keyword options from the parsed arguments (``solver``: the one they are for,
    ``None`` for several), each checked by its rule in the solver registry."""
    opts = {"auto_start": bool(args.auto_start)}
    if args.max_iter is not None:
        opts["max_iter"] = check_flag(solver, "max_iter", args.max_iter, "--max-iter")
    if getattr(args, "margin", None) is not None:
        opts["margin"] = check_flag(solver, "margin", args.margin, "--margin")
    return opts


def print_lemma_warnings(caught) -> None:
    """Print the Lemma warnings caught during a command as ``optdisc: warning: ...``, each
    distinct one (solver and failing conditions) once, with every frame rate it occurred at."""
    rates = {}
    for w in caught:
        if isinstance(w.message, LemmaWarning):
            key = (w.message.solver, w.message.failed)
            first, fs = rates.setdefault(key, (w.message, []))
            if w.message.fs not in fs:
                fs.append(w.message.fs)
    for first, fs in rates.values():
        print(f"optdisc: warning: {first.describe(fs)}", file=sys.stderr)


def register(sub) -> None:
    p = sub.add_parser("design", help="optimal coefficients beta at a frame rate")
    add_model_arguments(p)
    p.add_argument("--fs", type=float, required=True, help="frame rate in Hz")
    p.add_argument("--solver", choices=tuple(SOLVERS), default=None,
                   help="; ".join(f"{name}: {spec.summary}" for name, spec in SOLVERS.items())
                   + f" (default {DEFAULT_SOLVER}; see docs/design.md)")
    add_solver_arguments(p)
    add_environment_arguments(p)
    add_envelope_arguments(p)
    add_objective_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--history", action="store_true",
                   help="with --json: include the per-iteration history")
    p.add_argument("--starts", type=int, default=None, metavar="K",
                   help="search: classical members, the nested and diagonal families' "
                   "optima and K seeded random starts (default 4 for families with several "
                   "coefficients per state, else 0: one start); reports the distinct minima")
    p.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    p.add_argument("--bounds", default=None, metavar="LO,HI",
                   help="keep every coefficient in [LO, HI], e.g. 0,3 (solvers "
                   f"{', '.join(solvers_with('bounds'))}; see docs/design.md: a "
                   "box-constrained optimum where one ends on a bound)")
    p.set_defaults(func=run, formula=None)


def _bounds(args) -> tuple[float, float] | None:
    """``--bounds LO,HI`` as a pair, checked before any design: two finite numbers, LO < HI,
    with a solver that takes a box (:attr:`~optdisc.design.registry.SolverSpec.bounds`) and a
    single-point design."""
    if args.bounds is None:
        return None
    lo_hi = parse_float_list(args.bounds, "--bounds")
    if len(lo_hi) != 2 or not lo_hi[0] < lo_hi[1]:
        raise ConfigError(f"--bounds needs LO,HI with LO < HI, got {args.bounds!r}")
    bounds = check_flag(args.solver, "bounds", tuple(lo_hi), "--bounds")
    if args.envelope or args.schedule is not None:
        raise ConfigError("--bounds applies to single-point designs; the envelope and "
                          "schedule designs have no box")
    return bounds


def _progress_printer(solver: str):
    """Per-iteration progress line on stderr (the paper's algorithm can take thousands of
    iterations: there only iterations 0-9 and every 100th are printed)."""
    sparse = get_solver(solver).sparse_progress

    def show(rec):
        if sparse and rec.iteration >= 10 and rec.iteration % 100:
            return
        eps = "" if rec.epsilon != rec.epsilon else f"  eps {rec.epsilon:.3g}"
        print(f"[{solver}] iter {rec.iteration:5d}  J {rec.J:.10e}  |grad| "
              f"{rec.gradient_norm:.3e}{eps}", file=sys.stderr, flush=True)

    return show


def _check_numeric_options(args) -> None:
    """Every numeric option of ``optdisc design`` checked before the model is loaded: the
    frame rate, the search's counts and seed, the iteration limit and the margin; the search's
    options are refused with ``--envelope`` and ``--schedule``, the margin with
    ``--schedule`` (an envelope design keeps every point within it)."""
    check_fs(args.fs)
    try:
        check_search_options(0 if args.starts is None else args.starts, args.seed)
    except ParameterValueError as exc:
        raise ConfigError(f"--{exc}") from None
    if args.max_iter is not None:
        check_flag(args.solver, "max_iter", args.max_iter, "--max-iter")
    if args.margin is not None:
        check_flag(args.solver, "margin", args.margin, "--margin")
    if args.envelope or args.schedule is not None:
        given = [opt for opt, on in (("--starts", args.starts is not None),
                                     ("--seed", args.seed != 0),
                                     ("--margin", args.margin is not None
                                      and args.schedule is not None)) if on]
        if given:
            raise ConfigError(f"{', '.join(given)}: single-point designs only; the "
                              f"{'--envelope' if args.envelope else '--schedule'} design "
                              "takes none of them")


def run(args) -> int:
    check_steps(args.steps)
    if args.solver is None:
        args.solver = DEFAULT_SOLVER
    _check_numeric_options(args)
    bounds = _bounds(args)
    if args.schedule is not None:
        return run_schedule(args, EXIT_UNCONVERGED)
    if args.envelope:
        return run_envelope_design(args, EXIT_UNCONVERGED)
    if args.weights is not None or args.objective != "sum":
        raise ConfigError("--objective and --weights need --envelope NAME=V1,V2,...")
    problem, plant = problem_from_args(args)
    beta0 = None if args.beta0 is None else problem.check_beta(
        parse_float_list(args.beta0, "--beta0"))
    opts = solver_options(args, args.solver)
    if bounds is not None:
        opts["bounds"] = bounds
    if not args.json:
        opts["progress"] = _progress_printer(args.solver)
    starts = args.starts
    if starts is None:
        starts = 4 if problem.n_params > problem.n and beta0 is None else 0
    found = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LemmaWarning)
        if starts or (beta0 is None and problem.n_params > problem.n):
            opts.pop("progress", None)
            opts.pop("auto_start", None)
            found = search(problem, args.solver, starts=starts, seed=args.seed, **opts)
            res = found.best
        else:
            res = design(problem, args.solver, beta0=beta0, **opts)
    print_lemma_warnings(caught)
    status = 0 if (res.converged or args.allow_unconverged) else EXIT_UNCONVERGED
    jac = jacobian_record(problem, res)
    if args.json:
        emit_json(document(
            "design", {**res.as_dict(history=args.history),
                       **({} if found is None else {
                           "distinct_minima": found.distinct_minima, "minima": found.minima,
                           "search_runs": found.runs, "search_failed": found.failed,
                           "search_unconverged": found.unconverged,
                           "search_pruned": found.pruned}),
                       "augmented_size": problem.size, **jac},
            model=plant.name, parameters=plant_parameters(plant), environment=problem.env,
            family=problem.family))
        return status
    print(f"model {plant.name}, fs = {problem.fs:g} Hz, {problem.steps}-step formula, "
          f"solver {res.solver}")
    print_jacobian_note(jac)
    names = problem.parameter_names
    w = max(len(s) for s in names)
    print(f"  {'coefficient':<{w}}  {'beta0':>12}  {'beta':>12}")
    for name, b0, b in zip(names, res.beta0, res.beta):
        print(f"  {name:<{w}}  {b0:12.6f}  {b:12.8f}")
    for j, Bj in enumerate(res.coefficients):
        print(f"  B{j} = {np.array2string(np.asarray(Bj), precision=8)}")
    lin = ("" if res.J_linearization_error is None else
           f"; estimated error from the linearization {res.J_linearization_error:.1e}")
    print(f"J      = {res.J:.10e}   (alpha = {problem.env.alpha:g}{lin})")
    print(f"e_ss2  = {res.e_ss2:.6e}")
    print(f"e_t2   = {res.e_t2:.6e}")
    print(f"spectral radius {format_radius(res.spectral_radius)} "
          f"({'stable' if res.stable else 'UNSTABLE'})"
          f", simulator block {format_radius(res.simulator_spectral_radius)}"
          f", |grad|_inf {res.gradient_norm:.2e}")
    print(f"{res.iterations} iterations, {res.evaluations} evaluations, "
          f"{res.lyapunov_solves} Lyapunov solves, {res.wall_s * 1e3:.1f} ms")
    if get_solver(res.solver).lemma_checks:  # the others: "controllable", "observable" in --json
        print(f"Lemma: {{Phi_bar, Z}} "
              f"{'controllable' if res.controllable else 'NOT controllable'}, "
              f"{{M, Phi_bar}} {'observable' if res.observable else 'NOT observable'}")
    print(f"{'converged' if res.converged else 'NOT CONVERGED'}: {res.message}")
    if found is not None:
        minima = (f"{found.distinct_minima} distinct minima: J = "
                  f"{', '.join(f'{j:.6g}' for j in found.minima)}" if found.minima
                  else "no run converged")
        stopped = (f"; {found.pruned} probe(s) stopped on their way to the best minimum"
                   if found.pruned else "")
        print(f"search: {found.runs} runs ({found.failed} failed, {found.unconverged} not "
              f"converged), {minima}{stopped}")
    return status
