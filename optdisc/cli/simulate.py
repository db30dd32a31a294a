"""``optdisc simulate MODEL --fs HZ``: the nonlinear plant against its real-time simulation."""

from __future__ import annotations

from ..analysis.simulate import EVALUATIONS_PER_FRAME, MAX_EVALUATIONS, MAX_FRAMES, simulate
from ..outputs import check_output_file, plot_formats
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json
from .options import add_environment_arguments, add_formula_arguments, point_formula_from_args

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="time history of the nonlinear plant against the real-time simulation",
        description="Integrate the nonlinear plant accurately (solve_ivp DOP853, or Radau "
        "when the plant or prefilter is stiff over the horizon; rtol 1e-10, atol 1e-12, split "
        "at the input step; an overflowing state, or more than "
        f"max({MAX_EVALUATIONS:,}, {EVALUATIONS_PER_FRAME} per frame) right-hand-side "
        "evaluations, is an error) and run the real-time simulation: prefiltered "
        "input sampled at fs, the formula stepped with the nonlinear right-hand side (one "
        "derivative per frame), output through the hold. Prints the squared-error integral "
        "and whether the simulation diverged.",
    )
    add_model_arguments(p)
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    add_formula_arguments(p, design=True)
    p.add_argument(
        "--input", default="step:0.01@0.05", metavar="SPEC",
        help="input in deviation from trim: step:AMPL@T0 or exp:AMPL@T0:POLE; AMPL in the "
        "input's units (rad for the rotor's theta: a 3-degree step at 0.05 s is "
        "step:0.05236@0.05, or step:3deg@0.05), T0 in s (default step:0.01@0.05)",
    )
    p.add_argument("--t-end", type=float, default=1.0,
                   help=f"horizon in s (default 1; at most {MAX_FRAMES} frames)")
    p.add_argument("--plot", metavar="FILE.png", help="write the time history as a PNG")
    p.add_argument("--degrees", action="store_true",
                   help="plot the outputs in degrees (they are angles in rad)")
    add_environment_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.plot is not None:
        check_output_file(args.plot, "--plot", plot_formats())  # fail before the work
    pf = point_formula_from_args(args)
    plant, fs, family, env = pf.plant, pf.problem.fs, pf.problem.family, pf.problem.env
    steps = family.steps
    res = simulate(plant, fs, pf.beta, family, env, args.input, args.t_end)
    out = res.as_dict()
    out["formula"] = args.formula
    if args.plot is not None:
        from ..analysis.plotting import plot_time_history

        label = args.formula or "beta = [" + ", ".join(f"{b:g}" for b in res.beta) + "]"
        plot_time_history(res, args.plot, units=plant.units, degrees=args.degrees,
                          title=f"{plant.name}: {label}, {steps}-step, {fs:g} Hz")
        out["plot"] = str(args.plot)
    if args.json:
        emit_json(document("simulation", out, model=plant.name,
                           parameters=plant_parameters(plant), environment=env, family=family))
        return 0
    print(f"model {plant.name}, fs = {fs:g} Hz, {steps}-step formula"
          + (f" ({args.formula})" if args.formula else "") + f", hold {res.hold}")
    print(f"input {res.input.describe()}, horizon {res.t_end:g} s ({res.frames} frames)")
    if res.diverged:
        print(f"DIVERGED at t = {res.diverged_at:.4g} s (simulator state error above "
              f"{res.divergence_bound:.3g}); integral of e^T e up to then = "
              f"{res.error_integral_partial:.6e}")
    else:
        print(f"integral of e^T e dt = {res.error_integral:.6e}")
    w = max(len(s) for s in res.output_names)
    for name, v in zip(res.output_names, out["max_abs_error"]):
        print(f"  max |e[{name:<{w}}]| = {v:.6e}")
    if args.plot is not None:
        print(f"wrote {args.plot}")
    return 0
