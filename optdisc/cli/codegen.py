"""``optdisc codegen MODEL --fs HZ``: C99 source and header of one real-time frame."""

from __future__ import annotations

import sys
import warnings

from ..design import DEFAULT_SOLVER, SOLVERS
from ..envelope import ScheduleWarning, design_schedule, envelope_grid
from ..errors import ConfigError
from ..export.codegen import generate_c, generate_scheduled_c
from ..families.registry import get_family
from ..model.loading import load_plant
from ..numerics.lyapunov import format_radius
from ..outputs import check_output_dir
from ..problem.augmented import check_fs
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json, parse_sets
from .envelope import parse_schedule
from .options import (
    add_frame_formula_arguments,
    family_from_args,
    frame_formula_from_args,
    schedule_entry_from_args,
)

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser(
        "codegen", help="write C99 code for one real-time frame of a formula",
        description="Write MODEL_frame.c and MODEL_frame.h: the nonlinear right-hand side "
        "(CasADi code generation) and the frame update of the chosen formula, with an init "
        "function from the trim point. Refuses a formula that is unstable on the linearized "
        "model at that frame rate. With --schedule (or a schedule as --design) the "
        "coefficients are a table over one parameter, interpolated linearly in C and held at "
        "the end knots outside them; that parameter is an input of the frame.",
    )
    add_model_arguments(p, fmu=False)  # C needs CasADi expressions: no FMU plants
    add_frame_formula_arguments(p, schedule=True)
    p.add_argument("--solver", choices=tuple(SOLVERS), default=None,
                   help=f"with --schedule: the solver of the knots' designs (default "
                   f"{DEFAULT_SOLVER}, as for optdisc design)")
    p.add_argument("--prefix", default=None,
                   help="C symbol prefix (default: the model name)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the two files")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _schedule_from_args(args):
    """``(plant, schedule, label)`` of ``--schedule`` or of a schedule ``--design``; ``None``
    for a formula of fixed coefficients. Names and values are checked before designing."""
    if args.schedule:
        name, knots = parse_schedule(args.schedule)
        if args.fs is None:
            raise ConfigError("--fs is required with --schedule")
        fs = check_fs(args.fs)
        sets = parse_sets(args.sets)
        if name in sets:
            raise ConfigError(f"parameter {name!r} is given both by --set and by --schedule")
        plant = load_plant(args.model, sets)
        plant.check_expressions("optdisc codegen")
        envelope_grid(plant, {name: knots})  # the name (closest suggested) and the values
        family = family_from_args(args, plant.n)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ScheduleWarning)
            sched = design_schedule(args.model, name, knots, fs, family, solver=args.solver,
                                    overrides=sets)
        for w in caught:
            if isinstance(w.message, ScheduleWarning):
                print(f"optdisc: warning: {w.message}", file=sys.stderr)
        return plant, sched, f"schedule in {name} ({len(knots)} knots)"
    if not args.design:
        return None
    entry = schedule_entry_from_args(args)
    if entry is None:
        return None
    sets = parse_sets(args.sets)
    sched = entry.schedule
    if sched.variable in sets:
        raise ConfigError(f"parameter {sched.variable!r} is the schedule's variable; drop "
                          f"--set {sched.variable}")
    plant = load_plant(args.model, entry.parameters)
    plant.check_expressions("optdisc codegen")
    if sets:
        wanted = load_plant(args.model, {**entry.parameters, **sets})
        for k, q in wanted.parameters.items():
            if q.value != plant.parameters[k].value:
                raise ConfigError(
                    f"the schedule {args.design} was made with {k} = "
                    f"{plant.parameters[k].value!r}, not --set {k}={sets.get(k, q.value)}; drop "
                    "the --set or design the schedule for that value")
    own = plant.parameters.get(sched.variable)
    if own is None or own.choices is not None:
        raise ConfigError(f"the schedule of {args.design} is in {sched.variable!r}, which is "
                          f"not a numeric parameter of model {plant.name!r}")
    return plant, sched, entry.label


def run(args) -> int:
    check_output_dir(args.out, "--out")
    if args.solver is not None and not args.schedule:
        raise ConfigError("--solver is for --schedule (the knots' designs) only")
    args.solver = args.solver or DEFAULT_SOLVER
    scheduled = _schedule_from_args(args)
    if scheduled is not None:
        plant, sched, label = scheduled
        gen = generate_scheduled_c(plant, sched, args.out, prefix=args.prefix)
        own = float(plant.parameters[sched.variable].value)
        outside = not sched.knots[0] <= own <= sched.knots[-1]
        if args.json:
            emit_json(document("codegen", {**gen.as_dict(), "formula": label,
                                            "schedule": sched.as_dict(), "sigma0": own},
                               model=plant.name, parameters=plant_parameters(plant),
                               family=get_family(sched.family or sched.steps)))
            return 0
        print(f"wrote {gen.source} and {gen.header}")
        print(f"  {plant.name}: {gen.steps}-step formula, coefficients scheduled in "
              f"{sched.variable} over {sched.knots.size} knots "
              f"{', '.join(f'{k:g}' for k in sched.knots)} at fs = {sched.fs:g} Hz; linear "
              "between knots, held at the end knots outside them")
        for c in sched.midpoints:
            print(f"  midpoint {sched.variable} = {c.value:g}: J "
                  + (f"{c.J:.6g}" if c.stable else "inf (UNSTABLE)")
                  + f", simulator spectral radius {format_radius(c.simulator_spectral_radius)}")
        print(f"  {gen.prefix}_frame_step uses the coefficients at the model's {sched.variable} "
              f"= {own:g}" + (" (outside the knots: the end knot's)" if outside else ""))
        print(f"  compile: cc -std=c99 -O2 -c {gen.source}   (link with -lm); API: "
              f"{gen.prefix}_frame_init, {gen.prefix}_frame_step_scheduled(s, sigma, u, y)")
        return 0
    ff = frame_formula_from_args(args)
    plant, fs, steps, beta, label = ff.plant, ff.fs, ff.steps, ff.beta, ff.label
    plant.check_expressions("optdisc codegen")
    gen = generate_c(plant, fs, beta, steps, args.out, formula=label, prefix=args.prefix)
    if args.json:
        emit_json(document("codegen", gen.as_dict(), model=plant.name,
                           parameters=plant_parameters(plant), family=get_family(steps)))
        return 0
    print(f"wrote {gen.source} and {gen.header}")
    print(f"  {plant.name}: {gen.steps}-step formula ({label}) at fs = {fs:g} Hz, linearized "
          f"spectral radius {format_radius(gen.spectral_radius)}")
    print(f"  compile: cc -std=c99 -O2 -c {gen.source}   (link with -lm); "
          f"API: {gen.prefix}_frame_init, {gen.prefix}_frame_step")
    return 0
