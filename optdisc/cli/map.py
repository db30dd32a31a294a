"""``optdisc map MODEL --fs HZ --grid NAME=LO:HI:N``: a fidelity map over model parameters."""

from __future__ import annotations

import math
import time
from pathlib import Path

from ..analysis.fidelity_map import GridSpec, fidelity_map
from ..errors import ConfigError
from ..model.loading import load_plant
from ..outputs import check_output_dir
from ..problem.environment import Environment
from ..study.bundle import stamp
from . import add_model_arguments, emit_json, parse_sets
from .options import (
    add_environment_arguments,
    add_formula_arguments,
    design_entry_from_args,
    environment_from_args,
    parse_float_list,
)

__all__ = ["register", "parse_grid"]

#: Points that could not be evaluated listed in the text output (all are in map.csv).
_SHOWN = 10


def parse_grid(text: str) -> GridSpec:
    """``"W=12000:22000:11"`` -> ``GridSpec("W", 12000.0, 22000.0, 11)``.

    Raises
    ------
    ConfigError
        The text is not ``NAME=LO:HI:N``, a bound is not a finite number, ``N`` is not a whole
        number in ``1..MAX_POINTS``, or the bounds are not increasing.
    """
    name, eq, rest = str(text).partition("=")
    parts = rest.split(":")
    if not eq or not name.strip() or len(parts) != 3:
        raise ConfigError(f"--grid expects NAME=LO:HI:N (e.g. W=12000:22000:11), got {text!r}")
    name = name.strip()
    bounds = []
    for what, item in zip(("LO", "HI"), parts[:2]):
        try:
            v = float(item)
        except ValueError:
            raise ConfigError(f"--grid {text!r}: {what} {item.strip()!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"--grid {text!r}: {what} {item.strip()!r} is not finite")
        bounds.append(v)
    try:
        n = int(parts[2])
    except ValueError:
        raise ConfigError(f"--grid {text!r}: N {parts[2].strip()!r} is not a whole number") \
            from None
    return GridSpec(name, bounds[0], bounds[1], n)


def register(sub) -> None:
    p = sub.add_parser(
        "map", help="J and the spectral radii of a formula over a grid of model parameters",
        description="Evaluate one formula over a one- or two-parameter grid of the model's "
        "parameters (each point trimmed, linearized and assembled at the frame rate) and "
        "write DIR/map.csv, DIR/map.json and DIR/map.png: J on a log colour scale and the "
        "simulator spectral radius, with the stability boundary (simulator spectral radius = "
        "1), unstable or failed points hatched and named, and design points marked. A point "
        "whose trim fails, whose plant is unstable or whose J is not accurate is recorded "
        "with the reason; the map is still written.",
    )
    add_model_arguments(p)
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=LO:HI:N",
                   help="a grid axis: N values of parameter NAME from LO to HI (once or twice)")
    add_formula_arguments(p, required=False)
    p.add_argument("--design", metavar="FILE[#KEY]",
                   help="the coefficients, frame rate and environment of a saved design (the "
                   "--json output of optdisc design, evaluate or compare, or RESULTS.json#ID "
                   "of a study bundle; its parameter values are marked on the map)")
    add_environment_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder for map.csv, map.json and map.png")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _from_design(args):
    """``(fs, steps, beta, label, env, design_parameters)`` of ``--design``; the environment
    options, if given, must be the design's."""
    d = design_entry_from_args(args)
    given = environment_from_args(args)
    if given != Environment() and given != d.environment:
        raise ConfigError(f"the environment options contradict the design {args.design}, "
                          "whose environment the map uses; leave them out")
    return d.fs, d.steps, d.beta, d.label, d.environment, d.parameters


def _progress(items, total):
    from tqdm import tqdm

    return tqdm(items, total=total, desc="map", unit="point", leave=False, disable=None)


def run(args) -> int:
    check_output_dir(args.out, "--out")  # before anything is computed
    if not args.grid:
        raise ConfigError("give at least one --grid NAME=LO:HI:N")
    if len(args.grid) > 2:
        raise ConfigError(f"a map has one or two --grid axes, got {len(args.grid)}")
    grids = [parse_grid(g) for g in args.grid]
    given = [o for o, v in (("--formula", args.formula), ("--beta", args.beta),
                            ("--design", args.design)) if v]
    if len(given) != 1:
        raise ConfigError("give exactly one of --formula, --beta and --design"
                          + (f" (got {', '.join(given)})" if given else ""))
    sets = parse_sets(args.sets)
    marks = []
    formula = beta = None
    if args.design:
        fs, steps, beta, label, env, design_params = _from_design(args)
        defaults = load_plant(args.model, design_params).parameters
        names = [g.name for g in grids]
        # the grid replaces the design's own value of a gridded parameter (marked instead)
        overrides = {**{k: v for k, v in design_params.items() if k not in names}, **sets}
        if all(n in defaults for n in names):  # unknown names are refused by the map itself
            marks = [{n: float(defaults[n].value) for n in names}]
    else:
        if args.fs is None:
            raise ConfigError("--fs is required (unless --design gives it)")
        fs, steps, env, overrides = args.fs, args.steps, environment_from_args(args), sets
        if args.formula:
            formula, label = args.formula, args.formula
        else:
            beta, label = parse_float_list(args.beta, "--beta"), f"beta = {args.beta}"
    start = time.perf_counter()
    fmap = fidelity_map(args.model, fs, grids, formula=formula, beta=beta, steps=steps, env=env,
                        overrides=overrides, marks=marks, progress=_progress)
    elapsed = time.perf_counter() - start
    if args.design:
        from dataclasses import replace

        fmap = replace(fmap, formula=label)
    from ..analysis.plotting import plot_fidelity_map

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"csv": out / "map.csv", "json": out / "map.json", "png": out / "map.png"}
    fmap.write_csv(files["csv"])
    with open(files["json"], "w", encoding="utf-8") as fh:
        emit_json(stamp("map", fmap.as_dict()), fh)
    plot_fidelity_map(fmap, files["png"])
    counts = fmap.counts()
    if args.json:
        emit_json(stamp("map", {**fmap.as_dict(),
                                "files": {k: str(v) for k, v in files.items()},
                                "elapsed_s": elapsed}))
        return 0
    total = sum(counts.values())
    print(f"{fmap.model}: {fmap.formula} ({fmap.steps}-step) at fs = {fmap.fs:g} Hz over "
          + " x ".join(f"{a.label} {a.values[0]:g}..{a.values[-1]:g} ({a.values.size})"
                       for a in fmap.axes)
          + f": {total} points in {elapsed:.2f} s")
    print("  " + ", ".join(f"{k} {v}" for k, v in counts.items() if v))
    if counts["ok"]:
        import numpy as np

        J = fmap.J[np.isfinite(fmap.J)]
        print(f"  J from {J.min():.4g} to {J.max():.4g} over the stable points")
    failed = [pt for pt in fmap.points() if pt["status"] not in ("ok", "unstable")]
    for pt in failed[:_SHOWN]:
        where = ", ".join(f"{k}={v:g}" for k, v in pt["parameters"].items())
        print(f"  {pt['status']} at {where}: {pt['reason']}")
    if len(failed) > _SHOWN:
        print(f"  ... and {len(failed) - _SHOWN} more points not evaluated (see map.csv)")
    print(f"wrote {files['csv']}, {files['json']} and {files['png']}")
    return 0
