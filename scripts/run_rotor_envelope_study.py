"""The rotor's envelope study: AB2, the hover design, envelope designs and a schedule over
gross weight W 12,000-22,000 lb and rotor speed Omega 95-105 % of 27 rad/s.

At each frame rate (default 20, 25, 30, 35 Hz) the two-step formulas below are evaluated at
every point of the 5 x 5 grid (W = 12000, 14500, 17000, 19500, 22000 lb; Omega = 25.65,
26.325, 27, 27.675, 28.35 rad/s):

* ``ab2``: Adams-Bashforth 2;
* ``hover``: the single-point design at the model's default (W = 16400 lb, Omega = 27 rad/s);
* ``envelope-sum``, ``envelope-max``: one formula for all 25 points, minimizing the sum and
  the worst J over them (``optdisc.design_envelope``);
* ``schedule-Omega``: designs at Omega = 25.65, 27, 28.35 rad/s (W = 16400 lb) interpolated
  linearly in Omega (``optdisc.design_schedule``), each point using the coefficients at its
  own Omega.

The bundle folder (default ``results/rotor_envelope``)::

    envelope.json   settings, software versions and, per frame rate and formula: the
                    coefficients (per point for the schedule), every point's parameters, J,
                    spectral radius and simulator spectral radius, the sum and max of J,
                    the points where it is unstable, the wall time
    points.csv      one row per frame rate, formula and point (full precision)
    summary.md      per frame rate: stable points, sum and max of J, where each formula
                    loses stability; then J and the simulator radius per point

    python scripts/run_rotor_envelope_study.py [--out DIR] [--fs 20,25,30,35] [--json]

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
import os
import sys
import time
from pathlib import Path

import optdisc

MODEL = "rotor"
W = (12000.0, 14500.0, 17000.0, 19500.0, 22000.0)  # lb
OMEGA = tuple(round(27.0 * f, 6) for f in (0.95, 0.975, 1.0, 1.025, 1.05))  # rad/s
SCHEDULE_KNOTS = (OMEGA[0], OMEGA[2], OMEGA[-1])
FORMULAS = ("ab2", "hover", "envelope-sum", "envelope-max", "schedule-Omega")


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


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
    """Each point evaluated with the schedule's coefficients at its own Omega."""
    out = []
    for p, prob in zip(ep.points, ep.problems):
        f = optdisc.evaluate(prob, sched.beta_at(p["Omega"]))
        out.append(optdisc.PointFidelity(dict(p), f.J, bool(f.stable), float(f.spectral_radius),
                                         float(f.simulator_spectral_radius), f.e_ss2, f.e_t2))
    return tuple(out)


def study_at(fs: float, log) -> dict:
    """Every formula of the study at frame rate ``fs``."""
    t0 = time.perf_counter()
    ep = optdisc.make_envelope(MODEL, {"W": list(W), "Omega": list(OMEGA)}, fs)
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
        log(f"fs {fs:g} Hz  {name:<15} stable at {row['stable_points']}/{len(ep.points)}  "
            f"sum J {row['sum'] if row['sum'] is not None else 'inf'}  ({row['wall_s']:.2f} s)"
            + (f"  {row['error']}" if row["error"] else ""))

    def ab2():
        b = optdisc.get_formula("ab2").beta_vector(ep.problems[0].n)
        return b, optdisc.evaluate_envelope(ep, b).points, {}

    def hover():
        res = optdisc.design(optdisc.make_problem(optdisc.load_plant(MODEL), fs, 2))
        return res.beta, optdisc.evaluate_envelope(ep, res.beta).points, {
            "converged": res.converged}

    def envelope(objective):
        def make():
            res = optdisc.design_envelope(ep, objective)
            return res.beta, res.points, {"converged": res.converged,
                                          "iterations": res.iterations}
        return make

    def schedule():
        sched = optdisc.design_schedule(MODEL, "Omega", SCHEDULE_KNOTS, fs)
        return None, _scheduled_points(ep, sched), {"schedule": sched.as_dict()}

    timed("ab2", ab2)
    timed("hover", hover)
    timed("envelope-sum", envelope("sum"))
    timed("envelope-max", envelope("max"))
    timed("schedule-Omega", schedule)
    return {"fs": fs, "build_s": build, "formulas": rows}


def _where_unstable(points) -> str:
    """``"-"``, ``"every point"`` or the unstable Omega values by W."""
    if not points:
        return "-"
    if len(points) == len(W) * len(OMEGA):
        return "every point"
    by_w = {}
    for p in points:
        by_w.setdefault(p["W"], []).append(p["Omega"])
    return "; ".join(f"W={w:g}: Omega=" + ", ".join(f"{o:g}" for o in om)
                     for w, om in by_w.items())


def _fmt(v, spec=".6e") -> str:
    return "inf" if v is None else format(v, spec)


def summary_md(results) -> str:
    out = io.StringIO()
    out.write("# Rotor envelope study\n\n")
    out.write(f"Model `{MODEL}`, two-step formulas, grid W = {', '.join(f'{w:g}' for w in W)} lb "
              f"x Omega = {', '.join(f'{o:g}' for o in OMEGA)} rad/s ({len(W) * len(OMEGA)} "
              "points). Written by `scripts/run_rotor_envelope_study.py`.\n\n")
    for r in results:
        out.write(f"## fs = {r['fs']:g} Hz\n\n")
        out.write("| formula | stable points | sum J | max J | max simulator radius | "
                  "unstable at | wall s |\n|---|---|---|---|---|---|---|\n")
        for f in r["formulas"]:
            where = _where_unstable(f["unstable_at"])
            if f["error"]:
                where = f["error"]
            out.write(f"| {f['formula']} | {f['stable_points']}/{len(W) * len(OMEGA)} | "
                      f"{_fmt(f['sum'])} | {_fmt(f['max'])} | "
                      f"{_fmt(f['max_simulator_spectral_radius'], '.6f')} | {where} | "
                      f"{f['wall_s']:.2f} |\n")
        names = [f["formula"] for f in r["formulas"] if not f["error"]]
        out.write("\nJ per point (simulator spectral radius in brackets; inf: unstable)\n\n")
        out.write("| W (lb) | Omega (rad/s) | " + " | ".join(names) + " |\n|---|---|"
                  + "---|" * len(names) + "\n")
        by = {f["formula"]: f["points"] for f in r["formulas"] if not f["error"]}
        for i, (w, om) in enumerate((w, o) for w in W for o in OMEGA):
            cells = [f"{_fmt(by[n][i]['J'], '.5e')} ({by[n][i]['simulator_spectral_radius']:.4f})"
                     for n in names]
            out.write(f"| {w:g} | {om:g} | " + " | ".join(cells) + " |\n")
        out.write("\n")
    return out.getvalue()


def points_csv(results) -> str:
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["fs_hz", "formula", "W_lb", "Omega_rad_s", "stable", "J", "spectral_radius",
                "simulator_spectral_radius"])
    for r in results:
        for f in r["formulas"]:
            for p in f["points"]:
                w.writerow([repr(r["fs"]), f["formula"], repr(p["parameters"]["W"]),
                            repr(p["parameters"]["Omega"]), p["stable"],
                            "inf" if p["J"] is None else repr(p["J"]),
                            repr(p["spectral_radius"]), repr(p["simulator_spectral_radius"])])
    return out.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/rotor_envelope", help="bundle folder")
    ap.add_argument("--fs", default="20,25,30,35", help="frame rates, Hz (comma list)")
    ap.add_argument("--json", action="store_true", help="print envelope.json to stdout")
    args = ap.parse_args(argv)
    try:
        rates = [float(v) for v in args.fs.split(",")]
    except ValueError:
        print(f"error: --fs {args.fs!r} is not a comma list of numbers", file=sys.stderr)
        return 2
    if not rates or any(not (r > 0 and r < float("inf")) for r in rates):
        print(f"error: --fs {args.fs!r}: frame rates must be positive and finite",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"error: --out {str(out)!r} exists and is not a folder", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK):
        print(f"error: --out {str(out)!r} is not writable", file=sys.stderr)
        return 2

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    results = [study_at(fs, log) for fs in rates]
    doc = {"study": "rotor-envelope", "model": MODEL, "grid": {"W": W, "Omega": OMEGA},
           "schedule_knots": {"Omega": SCHEDULE_KNOTS}, "formulas": FORMULAS,
           "software": optdisc.software_versions(),
           "wall_s": time.perf_counter() - t0, "rates": results}
    text = json.dumps(optdisc.jsonable(doc), indent=2, allow_nan=False) + "\n"
    _write(out / "envelope.json", text)
    _write(out / "points.csv", points_csv(results))
    _write(out / "summary.md", summary_md(results))
    log(f"bundle in {out}/ ({doc['wall_s']:.1f} s)")
    if args.json:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
