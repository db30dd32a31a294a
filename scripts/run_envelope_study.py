"""An envelope study: AB2, the single-point design, envelope designs and a schedule over a
grid of operating points; by default the rotor over gross weight W 12,000-22,000 lb and rotor
speed Omega 95-105 % of 27 rad/s.

At each frame rate (default 20, 25, 30, 35 Hz) the two-step formulas below are evaluated at
every point of the grid (default 5 x 5: W = 12000, 14500, 17000, 19500, 22000 lb; Omega =
25.65, 26.325, 27, 27.675, 28.35 rad/s):

* ``ab2``: Adams-Bashforth 2;
* ``single-point``: the design at the model's default parameters (for the rotor hover at
  W = 16400 lb, Omega = 27 rad/s);
* ``envelope-sum``, ``envelope-max``: one formula for all points, minimizing the sum and the
  worst J over them (``optdisc.design_envelope``);
* ``schedule-NAME``: designs at the knots of one parameter (default Omega = 25.65, 27,
  28.35 rad/s; the other parameters at the model's defaults), interpolated linearly
  (``optdisc.design_schedule``); each point uses the coefficients at its own value.

The bundle folder (default ``results/rotor_envelope``)::

    envelope.json   settings, software versions and, per frame rate and formula: the
                    coefficients (the schedule's table for the schedule), every point's
                    parameters, J, spectral radius and simulator spectral radius, the sum and
                    max of J, the points where it is unstable, the wall time
    points.csv      one row per frame rate, formula and point (full precision)
    summary.md      per frame rate: stable points, sum and max of J, where each formula
                    loses stability; then J and both spectral radii per point

    python scripts/run_envelope_study.py [--out DIR] [--fs 20,25,30,35] [--json]
        [--model MODEL --envelope NAME=V1,... [--envelope NAME2=...] --schedule NAME=K1,...]

Why a script and not a ``studies/*.toml`` file: a study file sweeps frame rates with one
design task per rate, family and solver, and its bundle is J against fs; an envelope design
is one task over all points with a per-point bundle, which the study format, runner and
bundle would need a new task kind and a new bundle layout for.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from pathlib import Path

import optdisc

ROTOR_ENVELOPE = ("W=12000,14500,17000,19500,22000",
                  "Omega=" + ",".join(f"{27.0 * f:g}" for f in (0.95, 0.975, 1.0, 1.025, 1.05)))
ROTOR_SCHEDULE = "Omega=25.65,27,28.35"


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _parse_axis(text: str, what: str) -> tuple[str, list[float]]:
    name, eq, values = text.partition("=")
    if not eq or not name.strip() or not values.strip():
        raise SystemExit(f"error: {what} expects NAME=V1,V2,..., got {text!r}")
    try:
        vals = [float(v) for v in values.split(",")]
    except ValueError:
        raise SystemExit(f"error: {what} {text!r}: values must be numbers") from None
    if not all(math.isfinite(v) for v in vals):
        raise SystemExit(f"error: {what} {text!r}: values must be finite")
    return name.strip(), vals


def _row(name, beta, points, wall, error=None) -> dict:
    stable = [p for p in points if p.stable]
    Js = [p.J for p in stable]
    all_stable = bool(points) and len(stable) == len(points)
    return {
        "formula": name,
        "beta": None if beta is None else [float(b) for b in beta],
        "points": [p.as_dict() for p in points],
        "stable_points": len(stable),
        "sum": sum(Js) if all_stable else None,
        "max": max(Js) if all_stable else None,
        "unstable_at": [p.parameters for p in points if not p.stable],
        "max_simulator_spectral_radius": max((p.simulator_spectral_radius for p in points),
                                             default=None),
        "wall_s": wall,
        "error": error,
    }


def _scheduled_points(ep, sched):
    """Each point evaluated with the schedule's coefficients at its own value."""
    out = []
    for p, prob in zip(ep.points, ep.problems):
        f = optdisc.evaluate(prob, sched.beta_at(p[sched.variable]))
        out.append(optdisc.PointFidelity(dict(p), f.J, bool(f.stable), float(f.spectral_radius),
                                         float(f.simulator_spectral_radius), f.e_ss2, f.e_t2))
    return tuple(out)


def study_at(model, axes, schedule, fs: float, log) -> dict:
    """Every formula of the study at frame rate ``fs``."""
    t0 = time.perf_counter()
    ep = optdisc.make_envelope(model, axes, fs)
    build = time.perf_counter() - t0
    rows = []

    def timed(name, make):
        t = time.perf_counter()
        try:
            beta, points, extra = make()
            row = _row(name, beta, points, time.perf_counter() - t)
            row.update(extra)
        except optdisc.OptdiscError as exc:
            row = _row(name, None, (), time.perf_counter() - t, f"{type(exc).__name__}: {exc}")
        rows.append(row)
        log(f"fs {fs:g} Hz  {name:<16} stable at {row['stable_points']}/{len(ep.points)}  "
            f"sum J {row['sum'] if row['sum'] is not None else 'inf'}  ({row['wall_s']:.2f} s)"
            + (f"  {row['error']}" if row["error"] else ""))

    def ab2():
        b = optdisc.get_formula("ab2").beta_vector(ep.problems[0].n)
        return b, optdisc.evaluate_envelope(ep, b).points, {}

    def single():
        res = optdisc.design(optdisc.make_problem(optdisc.load_plant(model), fs, 2))
        return res.beta, optdisc.evaluate_envelope(ep, res.beta).points, {
            "converged": res.converged}

    def envelope(objective):
        def make():
            res = optdisc.design_envelope(ep, objective)
            return res.beta, res.points, {"converged": res.converged,
                                          "iterations": res.iterations}
        return make

    def scheduled():
        sched = optdisc.design_schedule(model, schedule[0], schedule[1], fs)
        return None, _scheduled_points(ep, sched), {"schedule": sched.as_dict()}

    timed("ab2", ab2)
    timed("single-point", single)
    timed("envelope-sum", envelope("sum"))
    timed("envelope-max", envelope("max"))
    if schedule is not None:
        timed(f"schedule-{schedule[0]}", scheduled)
    return {"fs": fs, "build_s": build, "formulas": rows}


def _label(p) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in p.items())


def _where_unstable(points, total) -> str:
    """``"-"``, ``"every point"`` or the unstable points, grouped by the first parameter."""
    if not points:
        return "-"
    if len(points) == total:
        return "every point"
    first = next(iter(points[0]))
    groups = {}
    for p in points:
        rest = {k: v for k, v in p.items() if k != first}
        groups.setdefault(p[first], []).append(_label(rest))
    return "; ".join(f"{first}={v:g}" + (": " + ", ".join(r for r in rest if r)
                                          if any(rest) else "")
                     for v, rest in groups.items())


def _fmt(v, spec=".6e") -> str:
    return "inf" if v is None else format(v, spec)


def summary_md(model, axes, units, results) -> str:
    out = io.StringIO()
    total = math.prod(len(v) for v in axes.values())
    grid = " x ".join(f"{k} = {', '.join(f'{v:g}' for v in vals)}"
                      + (f" {units[k]}" if units.get(k) else "") for k, vals in axes.items())
    out.write(f"# Envelope study: {model}\n\nTwo-step formulas over the grid {grid} ({total} "
              "points). Written by `scripts/run_envelope_study.py`.\n\n")
    for r in results:
        out.write(f"## fs = {r['fs']:g} Hz\n\n")
        out.write("| formula | stable points | sum J | max J | max simulator radius | "
                  "unstable at | wall s |\n|---|---|---|---|---|---|---|\n")
        for f in r["formulas"]:
            where = f["error"] or _where_unstable(f["unstable_at"], total)
            out.write(f"| {f['formula']} | {f['stable_points']}/{total} | "
                      f"{_fmt(f['sum'])} | {_fmt(f['max'])} | "
                      f"{_fmt(f['max_simulator_spectral_radius'], '.6f')} | {where} | "
                      f"{f['wall_s']:.2f} |\n")
        names = [f["formula"] for f in r["formulas"] if not f["error"]]
        out.write("\nJ per point, in brackets the spectral radius of Phi_bar / of its simulator "
                  "block (inf: unstable)\n\n")
        heads = [f"{k} ({units[k]})" if units.get(k) else k for k in axes]
        out.write("| " + " | ".join(heads + names) + " |\n|"
                  + "---|" * (len(heads) + len(names)) + "\n")
        by = {f["formula"]: f["points"] for f in r["formulas"] if not f["error"]}
        first = by[names[0]] if names else []
        for i, p in enumerate(first):
            cells = [f"{_fmt(by[n][i]['J'], '.5e')} ({by[n][i]['spectral_radius']:.4f} / "
                     f"{by[n][i]['simulator_spectral_radius']:.4f})" for n in names]
            out.write("| " + " | ".join([f"{v:g}" for v in p["parameters"].values()] + cells)
                      + " |\n")
        out.write("\n")
    return out.getvalue()


def points_csv(axes, results) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["fs_hz", "formula", *axes, "stable", "J", "spectral_radius",
                "simulator_spectral_radius"])
    for r in results:
        for f in r["formulas"]:
            for p in f["points"]:
                w.writerow([repr(r["fs"]), f["formula"],
                            *(repr(p["parameters"][k]) for k in axes), p["stable"],
                            "inf" if p["J"] is None else repr(p["J"]),
                            repr(p["spectral_radius"]), repr(p["simulator_spectral_radius"])])
    return out.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/rotor_envelope", help="bundle folder")
    ap.add_argument("--fs", default="20,25,30,35", help="frame rates, Hz (comma list)")
    ap.add_argument("--model", default="rotor", help="model (default rotor)")
    ap.add_argument("--envelope", action="append", default=None, metavar="NAME=V1,...",
                    help="grid axis (repeatable; default the rotor's W x Omega)")
    ap.add_argument("--schedule", default=None, metavar="NAME=K1,...",
                    help="knots of the schedule (default the rotor's Omega knots; 'none' for "
                    "no schedule)")
    ap.add_argument("--json", action="store_true", help="print envelope.json to stdout")
    args = ap.parse_args(argv)
    try:
        rates = [float(v) for v in args.fs.split(",")]
    except ValueError:
        print(f"error: --fs {args.fs!r} is not a comma list of numbers", file=sys.stderr)
        return 2
    if not rates or any(not (0 < r < math.inf) for r in rates):
        print(f"error: --fs {args.fs!r}: frame rates must be positive and finite",
              file=sys.stderr)
        return 2
    rotor = args.model == "rotor"
    axes = dict(_parse_axis(t, "--envelope") for t in
                (args.envelope or (ROTOR_ENVELOPE if rotor else ())))
    if not axes:
        print("error: give the grid with --envelope NAME=V1,V2,...", file=sys.stderr)
        return 2
    sched_text = args.schedule if args.schedule is not None else (
        ROTOR_SCHEDULE if rotor else "none")
    schedule = None if sched_text == "none" else _parse_axis(sched_text, "--schedule")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"error: --out {str(out)!r} exists and is not a folder", file=sys.stderr)
        return 2
    try:
        plant = optdisc.load_plant(args.model)
        optdisc.envelope_grid(plant, axes)  # parameter names and values, before computing
        if schedule is not None:
            optdisc.envelope_grid(plant, {schedule[0]: schedule[1]})
    except optdisc.OptdiscError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK):
        print(f"error: --out {str(out)!r} is not writable", file=sys.stderr)
        return 2
    units = {k: plant.parameters[k].unit for k in axes}

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    try:
        results = [study_at(args.model, axes, schedule, fs, log) for fs in rates]
    except optdisc.OptdiscError as exc:  # a point's trim or plant (named)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    doc = {"study": "envelope", "model": args.model, "grid": axes, "units": units,
           "schedule": None if schedule is None else {schedule[0]: schedule[1]},
           "software": optdisc.software_versions(), "wall_s": time.perf_counter() - t0,
           "rates": results}
    text = json.dumps(optdisc.jsonable(doc), indent=2, allow_nan=False) + "\n"
    _write(out / "envelope.json", text)
    _write(out / "points.csv", points_csv(axes, results))
    _write(out / "summary.md", summary_md(args.model, axes, units, results))
    log(f"bundle in {out}/ ({doc['wall_s']:.1f} s)")
    if args.json:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
