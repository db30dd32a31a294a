"""``--envelope NAME=V1,V2,...`` for ``optdisc design`` and ``optdisc evaluate``: one formula
over the product grid of operating points."""

from __future__ import annotations

import sys
import warnings

from ..design.registry import get_solver
from ..envelope import (
    OBJECTIVES,
    ScheduleWarning,
    check_envelope_options,
    design_envelope,
    design_schedule,
    evaluate_envelope,
    family_fields,
    make_envelope,
    point_label,
)
from ..errors import ConfigError
from ..families.registry import get_formula
from ..model.loading import load_plant
from ..numerics.lyapunov import format_radius
from ..study.bundle import document, read_design
from ..study.envelope_study import scheduled_points
from . import emit_json, parse_sets
from .options import (
    environment_from_args,
    family_from_args,
    parse_coefficients,
    parse_float_list,
    stored_design_defaults,
)

__all__ = ["add_envelope_arguments", "add_objective_arguments", "envelope_from_args", "grid_of",
           "parse_schedule", "run_design", "run_evaluate", "run_schedule"]


def add_envelope_arguments(p) -> None:
    """``--envelope NAME=V1,V2,...`` (repeatable; the grid is the product)."""
    p.add_argument("--envelope", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="operating points: a model parameter and its values (repeatable: the "
                   "grid is the product, first parameter slowest); --set values are common "
                   "to every point")


def add_objective_arguments(p) -> None:
    """``--objective sum|max`` and ``--weights`` (with ``--envelope``)."""
    p.add_argument("--objective", choices=OBJECTIVES, default="sum",
                   help="with --envelope: weighted sum of J (default) or worst weighted J")
    p.add_argument("--weights", default=None, metavar="W1,...",
                   help="with --envelope: one non-negative weight per point (default all 1)")
    p.add_argument("--schedule", default=None, metavar="NAME=K1,K2,...",
                   help="designs at the knots of one parameter, interpolated linearly, checked "
                   "at the midpoints between knots")


def _parse_axes(items) -> dict:
    axes = {}
    for item in items:
        name, eq, values = str(item).partition("=")
        name = name.strip()
        if not eq or not name:
            raise ConfigError(f"--envelope expects NAME=V1,V2,..., got {item!r}")
        if name in axes:
            raise ConfigError(f"--envelope {name} given twice")
        if not values.strip():
            raise ConfigError(f"--envelope {name}: no values (give NAME=V1,V2,...)")
        axes[name] = parse_float_list(values, f"--envelope {name}")
    return axes


def parse_schedule(text, what: str = "--schedule") -> tuple[str, list[float]]:
    """``"W=12000,17000,22000"`` -> ``("W", [12000.0, 17000.0, 22000.0])``: at least two
    finite knots, strictly increasing (the order of the C table)."""
    name, eq, values = str(text).partition("=")
    name = name.strip()
    if not eq or not name or not values.strip():
        raise ConfigError(f"{what} expects NAME=K1,K2,... (at least two knots), got {text!r}")
    knots = parse_float_list(values, f"{what} {name}")
    if len(knots) < 2:
        raise ConfigError(f"{what} {name}: a schedule needs at least two knots, got "
                          f"{values.strip()!r}")
    drop = next((i for i in range(1, len(knots)) if not knots[i] > knots[i - 1]), None)
    if drop is not None:
        raise ConfigError(f"{what} {name}: knots must be strictly increasing, but "
                          f"{knots[drop]:g} follows {knots[drop - 1]:g} in {values.strip()!r}")
    return name, knots


def envelope_from_args(args, stored=None):
    """The :class:`~optdisc.envelope.EnvelopeProblem` of the parsed arguments and the model
    parameters common to its points; ``stored``, a :class:`~optdisc.study.bundle.StoredDesign`,
    gives the model parameters (but the envelope's axes), frame rate, environment and family
    where the arguments do not."""
    axes = _parse_axes(args.envelope)
    sets = parse_sets(args.sets)
    both = sorted(set(axes) & set(sets))
    if both:
        raise ConfigError(f"parameter {both[0]!r} is given both by --set and by --envelope")
    weights = getattr(args, "weights", None)
    if weights is not None:
        weights = parse_float_list(weights, "--weights")
    if stored is not None:
        params, fs, env, family = stored_design_defaults(args, stored)
        params = {k: v for k, v in params.items() if k not in axes}
        return make_envelope(args.model, axes, fs, family, env, weights=weights,
                             overrides=params), params
    if args.fs is None:
        raise ConfigError("--fs is required (unless --design gives it)")
    n = load_plant(args.model, sets).n if getattr(args, "coefficients", None) else None
    return make_envelope(args.model, axes, args.fs, family_from_args(args, n),
                         environment_from_args(args), weights=weights, overrides=sets), sets


def grid_of(points) -> list[str]:
    """The ``--envelope NAME=V1,...`` arguments whose product grid is ``points`` (the
    operating points of an envelope design, in its order)."""
    names = list(points[0]) if points else []
    axes = {k: list(dict.fromkeys(float(p[k]) for p in points)) for k in names}
    return [f"{k}={','.join(repr(v) for v in vals)}" for k, vals in axes.items()]


def _document(kind, args, ep, parameters, body: dict) -> dict:
    """The JSON document of an envelope command: the model with the parameters common to
    every point (each point's own are in ``points``)."""
    prob = ep.problems[0]
    return document(kind, {**body, "state_names": list(ep.state_names)}, model=args.model,
                    parameters=parameters, environment=prob.env, family=prob.family)


def _print_points(points, weights) -> None:
    w = max(len(point_label(p.parameters)) for p in points)
    print(f"  {'point':<{w}}  {'weight':>6}  {'J':>14}  {'rho':>9}  {'rho_sim':>9}")
    for p, wt in zip(points, weights):
        J = f"{p.J:14.8e}" if p.stable else f"{'inf':>14}"
        print(f"  {point_label(p.parameters):<{w}}  {wt:6g}  {J}  {p.spectral_radius:9.6f}  "
              f"{p.simulator_spectral_radius:9.6f}{'' if p.stable else '  UNSTABLE'}")


def run_design(args, exit_unconverged: int) -> int:
    """``optdisc design MODEL --envelope ...``."""
    if args.beta0 is not None:
        raise ConfigError("--beta0 with --envelope: not supported (the start is searched "
                          "over every point)")
    check_envelope_options(args.objective, args.solver)
    ep, common = envelope_from_args(args)

    sparse = get_solver(args.solver).sparse_progress

    def show(it, value, gnorm):
        if sparse and 10 <= it and it % 100:
            return
        print(f"[{args.solver}] iter {it:5d}  {args.objective} J {value:.10e}", file=sys.stderr,
              flush=True)

    # the solver options the command line sets (checked before the model was loaded)
    opts = {name: value for name, value in (("max_iter", args.max_iter),
                                            ("margin", args.margin)) if value is not None}
    res = design_envelope(ep, args.objective, args.solver,
                          progress=None if args.json else show, **opts)
    status = 0 if (res.converged or args.allow_unconverged) else exit_unconverged
    if args.json:
        emit_json(_document("envelope-design", args, ep, common, res.as_dict()))
        return status
    print(f"model {args.model}, fs = {ep.fs:g} Hz, {ep.steps}-step formula, {len(ep.points)} "
          f"operating points, objective {res.objective}, solver {res.solver}")
    for name, b in zip(res.parameter_names, res.beta):
        print(f"  beta[{name}] = {b:.10f}")
    _print_points(res.points, res.weights)
    print(f"{res.objective} of weighted J = {res.value:.10e}; {res.iterations} iterations, "
          f"{res.evaluations} evaluations, {res.wall_s * 1e3:.1f} ms")
    print(f"{'converged' if res.converged else 'NOT CONVERGED'}: {res.message}")
    return status


def run_evaluate(args) -> int:
    """``optdisc evaluate MODEL --envelope ... (--formula F | --beta B | --coefficients C |
    --design FILE)``; a schedule's coefficients are each point's own."""
    stored = read_design(args.design) if getattr(args, "design", None) else None
    ep, common = envelope_from_args(args, stored)
    n = ep.problems[0].n
    if stored is not None and stored.schedule is not None:
        sched = stored.schedule
        own = float(load_plant(args.model, stored_design_defaults(args, stored)[0])
                    .parameters[sched.variable].value)
        points = scheduled_points(ep, sched, own)
        fid = None
    else:
        if stored is not None:
            beta = stored.beta
        elif args.formula:
            beta = get_formula(args.formula).beta_vector(n)
        elif getattr(args, "coefficients", None):
            B, _ = parse_coefficients(args.coefficients, n)
            beta = ep.problems[0].family.parameters_from_coefficients(B, n)
        else:
            beta = parse_float_list(args.beta, "--beta")
        fid = evaluate_envelope(ep, ep.check_beta(beta))
        points = fid.points
    if args.json:
        body = (fid.as_dict() if fid is not None else
                {"schedule": stored.schedule.as_dict(), "fs": ep.fs,
                 "points": [p.as_dict() for p in points], "weights": ep.weights,
                 "stable": all(p.stable for p in points)})
        if fid is not None:
            body.update(family_fields(ep.problems[0], fid.beta))
        emit_json(_document("envelope-evaluation", args, ep, common,
                            {"formula": args.formula, **body}))
        return 0
    print(f"model {args.model}, fs = {ep.fs:g} Hz, {ep.steps}-step formula"
          + (f" ({args.formula})" if args.formula else "") + f", {len(ep.points)} points")
    _print_points(points, ep.weights)
    if fid is None:
        print("coefficients of the schedule at each point's own "
              f"{stored.schedule.variable}")
    elif fid.stable:
        print(f"sum of weighted J = {fid.sum:.10e}, max = {fid.max:.10e}")
    else:
        print("unstable at some point: J is infinite there")
    return 0


def run_schedule(args, exit_unconverged: int) -> int:
    """``optdisc design MODEL --schedule NAME=K1,K2,...``."""
    if args.envelope or args.weights is not None or args.objective != "sum":
        raise ConfigError("--schedule takes neither --envelope, --weights nor --objective")
    if args.beta0 is not None:
        raise ConfigError("--beta0 with --schedule: not supported (each knot starts from the "
                          "previous knot's design)")
    name, knots = parse_schedule(args.schedule)
    sets = parse_sets(args.sets)
    if name in sets:
        raise ConfigError(f"parameter {name!r} is given both by --set and by --schedule")
    opts = {} if args.max_iter is None else {"max_iter": args.max_iter}  # checked by the caller
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ScheduleWarning)
        sched = design_schedule(args.model, name, knots, args.fs, family_from_args(args),
                                environment_from_args(args), solver=args.solver,
                                overrides=sets, **opts)
    for w in caught:
        if isinstance(w.message, ScheduleWarning):
            print(f"optdisc: warning: {w.message}", file=sys.stderr)
    if args.json:
        emit_json(document("schedule", {**sched.as_dict(), "solver": args.solver},
                           model=args.model, parameters=sets,
                           environment=environment_from_args(args),
                           family=family_from_args(args)))
        return 0
    print(f"model {args.model}, fs = {sched.fs:g} Hz, {sched.steps}-step formula, schedule in "
          f"{sched.variable} ({sched.knots.size} knots), solver {args.solver}")
    head = "".join(f"  {n:>12}" for n in sched.parameter_names)
    print(f"  {'knot':>10}{head}  {'J':>14}")
    for k, b, J in zip(sched.knots, sched.betas, sched.knot_J):
        print(f"  {k:10g}" + "".join(f"  {v:12.8f}" for v in b) + f"  {J:14.8e}")
    print("midpoints (interpolated coefficients):")
    for c in sched.midpoints:
        J = f"{c.J:14.8e}" if c.stable else f"{'inf':>14}"
        print(f"  {c.value:10g}  J {J}  rho {format_radius(c.spectral_radius)}  rho_sim "
              f"{format_radius(c.simulator_spectral_radius)}{'' if c.stable else '  UNSTABLE'}")
    return 0
