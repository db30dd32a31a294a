"""Scaling benchmark: the cost of J, its gradient and the default design against plant size.

Run ``python benchmarks/bench_scaling.py`` (``--quick``: n = 4, 10, 25 only, no rich families,
no study). Prints in one run, for the rotor (n = 4, two-step, 30 Hz) and the seeded random
plants of ``benchmarks/bench_design.py`` (two-step, 50 Hz) with n = 10, 25, 50, 100: the
augmented size, one Lyapunov solve of that size (``solve_dlyap`` of ``Phi_bar`` at the
start, one BLAS thread as in the library's kernels: the unit "eq"), J alone, J with its
gradient (the design path's calls) and J's exact Hessian in eq, and one default design (no
options: wall time, iterations (per phase where the first hands over), eq, whether the
coefficient range was imposed, the coefficients' span and how many lie on the range, the
simulator radius against ``1 - margin``); then the rotor's two rich-family designs as
``optdisc design`` runs them
(``--fs 35 --steps 1 --structure full`` and ``--fs 25 --steps 2 --order 0``: the multi-start
search, through the API, and the command's own wall time as a new process), and a
``--jobs 2`` study of the rotor at 25, 30 and 35 Hz with the default two-step family and
both rich families. The machine's load (``os.getloadavg``) is
printed before and after.

``--out DIR`` writes the table (``DIR/scaling.md``) and the log-log plot of design time
against n with the fitted exponent (``DIR/design_scaling.png``); ``--doc docs/design.md``
copies the table into that file's block of numbers quoted from ``docs/solvers/scaling.md``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from bench_design import random_stable_plant  # the benchmark plants (run from benchmarks/)
from threadpoolctl import threadpool_limits

from optdisc.design import design
from optdisc.design.checks import LemmaWarning, design_margin
from optdisc.design.search import search
from optdisc.design.start import stable_start
from optdisc.fidelity import adjoint_state, cost, hessian_at, value_and_gradient
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import solve_dlyap
from optdisc.problem.augmented import make_problem

__all__ = ["main"]

SIZES = (4, 10, 25, 50, 100)
QUICK_SIZES = (4, 10, 25)
#: (label, frame rate, family) of the rotor's rich-family designs.
RICH = (("rotor --fs 35 --steps 1 --structure full", 35.0, "1-step-order0-full"),
        ("rotor --fs 25 --steps 2 --order 0", 25.0, "2-step-order0"))
#: The files ``--out DIR`` writes, and the markers of the block ``--doc`` replaces (a block of
#: numbers quoted from the committed output, as tests/test_docs_reference.py checks).
TABLE, FIGURE = "scaling.md", "design_scaling.png"
MARK = ("<!-- numbers from docs/solvers/scaling.md, written by python "
        "benchmarks/bench_scaling.py --out docs/solvers --doc docs/design.md -->",
        "<!-- /numbers -->")


def load() -> str:
    a, b, c = os.getloadavg()
    return f"{a:.2f} {b:.2f} {c:.2f} (1, 5, 15 min) on {os.cpu_count()} cores"


def median_time(f, repeats: int) -> float:
    """The median CPU time of this process over ``repeats`` calls of ``f`` (after one): the
    kernels run with one thread, so on a shared machine their CPU time is their cost, where
    wall time would add the other jobs' share of the cores."""
    f()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        f()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def problem_of(n: int):
    if n == 4:
        return "rotor, 30 Hz", make_problem(load_plant("rotor", {}), 30.0, 2)
    return "random, 50 Hz", make_problem(random_stable_plant(n, 1, seed=n), 50.0, 2)


def size_row(n: int) -> dict:
    what, problem = problem_of(n)
    beta = stable_start(problem).beta
    F = problem.phibar(beta)
    repeats = 20 if problem.size < 100 else 5
    with threadpool_limits(1):
        eq = median_time(lambda: solve_dlyap(F, problem.Z), repeats)
    t_J = median_time(lambda: cost(problem, beta), repeats)
    t_Jg = median_time(lambda: value_and_gradient(problem, adjoint_state(problem, beta)),
                       repeats)
    st = adjoint_state(problem, beta)
    with threadpool_limits(1):  # as inside a design (hessian_at itself does not set it)
        t_H = median_time(lambda: hessian_at(problem, st), max(3, repeats // 4))
    t0, c0 = time.perf_counter(), time.process_time()
    r = design(problem)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    margin = design_margin(problem)
    return {"n": n, "what": what, "size": problem.size, "eq": eq, "J": t_J / eq,
            "Jg": t_Jg / eq, "H": t_H / eq, "wall": wall, "cpu": cpu, "it": r.iterations,
            "design_eq": cpu / eq,
            "converged": r.converged, "lo": float(r.beta.min()), "hi": float(r.beta.max()),
            "on": len(r.on_bounds), "n_params": problem.n_params, "ranged": bool(r.bounds),
            "rho": r.simulator_spectral_radius, "top": 1.0 - margin, "result": r,
            "phases": tuple(p.iterations for p in r.phases)}


def command_wall(label: str, repeats: int = 3) -> float:
    """The median wall time of ``optdisc design LABEL --json`` as a new process (imports,
    model, search, output), after one run that writes the bytecode caches (a user's
    installation has them; ``PYTHONDONTWRITEBYTECODE`` is dropped for these runs)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    cmd = [sys.executable, "-m", "optdisc", "design", *label.split(), "--json"]
    times = []
    for k in range(repeats + 1):
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
        if k:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def rich_row(label: str, fs: float, family: str) -> dict:
    problem = make_problem(load_plant("rotor", {}), fs, family)
    t0 = time.perf_counter()
    found = search(problem, None, starts=4, seed=0)
    wall = time.perf_counter() - t0
    r = found.best
    return {"label": label, "wall": wall, "command": command_wall(label), "runs": found.runs,
            "it": r.iterations, "J": r.J, "converged": r.converged}


STUDY = """name = "scaling-rotor"
description = "bench_scaling: the rotor's default and rich-family designs as a study"
[model]
ref = "rotor"
[design]
rates = [25, 30, 35]
formulas = ["two-step", "1-step-order0-full", "2-step-order0"]
solvers = ["ipopt-reduced"]
compare = []
"""


def study_rows(jobs: int) -> tuple[float, list]:
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    study = parse_study(STUDY, "bench_scaling")
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        res = run_study(study, Path(out) / "study", jobs=jobs, progress="none", plots=False,
                        yes=True)
        wall = time.perf_counter() - t0
    rows = []
    for rec in res.records:
        J = rec.result.get("J") if rec.ok and rec.result else None
        rows.append((rec.id, rec.status if rec.ok else f"{rec.status}: {rec.error}",
                     rec.wall_s, J))
    return wall, rows


def iterations(row) -> str:
    """A design's iterations, with those of each phase where more than one ran (the first
    phase, then the margin phase with the coefficient range where it was imposed)."""
    phases = row["phases"]
    return f"{row['it']}" if len(phases) < 2 else \
        f"{row['it']} ({' + '.join(str(k) for k in phases)})"


def table(rows, rich, study, jobs) -> str:
    out = ["| n | plant | augmented size | one Lyapunov solve (ms) | J (eq) | J + gradient (eq) "
           "| exact Hessian (eq) "
           "| design wall (s) | design CPU (s) | iterations (per phase) | design (eq) "
           "| converged "
           "| range imposed | beta range | on the range | simulator radius / 1 - margin |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['n']} | {r['what']} | {r['size']} | {r['eq'] * 1e3:.2f} | "
                   f"{r['J']:.2f} | {r['Jg']:.2f} | {r['H']:.2f} | {r['wall']:.2f} | "
                   f"{r['cpu']:.2f} | {iterations(r)} | "
                   f"{r['design_eq']:.0f} | {'yes' if r['converged'] else 'NO'} | "
                   f"{'yes' if r['ranged'] else 'no'} | "
                   f"[{r['lo']:.3f}, {r['hi']:.3f}] | {r['on']} of {r['n_params']} | "
                   f"{r['rho']:.6f} / {r['top']:.6f} |")
    if rich:
        out += ["", "| rotor rich-family design (multi-start search) | API wall (s) | "
                "command wall (s) | runs | iterations (best) | J | converged |",
                "|---|---|---|---|---|---|---|"]
        for r in rich:
            out.append(f"| `optdisc design {r['label']}` | {r['wall']:.2f} | "
                       f"{r['command']:.2f} | {r['runs']} | {r['it']} | {r['J']:.10g} | "
                       f"{'yes' if r['converged'] else 'NO'} |")
    if study is not None:
        wall, srows = study
        out += ["", f"`--jobs {jobs}` study of the rotor (ipopt-reduced from the default start, "
                f"no search): wall {wall:.2f} s for {len(srows)} designs, their own wall "
                f"times summing to {sum(w for _, _, w, _ in srows):.2f} s", "",
                "| task | status | wall in its worker (s) | J |", "|---|---|---|---|"]
        for tid, status, w, J in srows:
            out.append(f"| {tid} | {status} | {w:.2f} | "
                       f"{'' if J is None else f'{J:.10g}'} |")
    return "\n".join(out)


def fitted_exponent(rows) -> float:
    pts = [(r["n"], r["cpu"]) for r in rows if r["n"] >= 10]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def figure(rows, path: Path, exponent: float, when: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    n = np.array([r["n"] for r in rows], dtype=float)
    wall = np.array([r["wall"] for r in rows])
    cpu = np.array([r["cpu"] for r in rows])
    eq = np.array([r["eq"] for r in rows])
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    ax.loglog(n, cpu, "o-", label="default design, CPU time")
    ax.loglog(n, wall, "^:", label="default design, wall time (shared machine)")
    ax.loglog(n, 300 * eq, "s--", label="300 Lyapunov solves of the same size (CPU)")
    fit = [r for r in rows if r["n"] >= 10]
    if len(fit) >= 2 and np.isfinite(exponent):
        nf = np.array([r["n"] for r in fit], dtype=float)
        c = np.exp(np.mean(np.log([r["cpu"] for r in fit]) - exponent * np.log(nf)))
        ax.loglog(nf, c * nf ** exponent, "-", color="gray", lw=0.8,
                  label=f"fit n >= 10: CPU time ~ n^{exponent:.2f}")
    ax.set_xticks(n)
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("plant states n")
    ax.set_ylabel("time (s)")
    ax.set_title("Default design (ipopt-reduced), two-step family\n"
                 f"rotor at 30 Hz (n = 4), random plants at 50 Hz; {when}", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_doc(path: Path, text: str) -> None:
    doc = path.read_text()
    pattern = re.compile(re.escape(MARK[0]) + ".*?" + re.escape(MARK[1]), re.S)
    if not pattern.search(doc):
        raise SystemExit(f"{path} has no bench_scaling markers")
    path.write_text(pattern.sub(lambda _: f"{MARK[0]}\n{text}\n{MARK[1]}", doc))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="n = 4, 10, 25 only; no rich families, no study")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the study")
    ap.add_argument("--out", type=Path, help=f"write {TABLE} and {FIGURE} into this folder")
    ap.add_argument("--doc", type=Path, help="copy the table into this Markdown file's block")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", LemmaWarning)
    before = load()
    print(f"machine load before the run: {before}", flush=True)
    rows = []
    for n in QUICK_SIZES if args.quick else SIZES:
        rows.append(size_row(n))
        r = rows[-1]
        print(f"n = {n}: size {r['size']}, eq {r['eq'] * 1e3:.2f} ms, J {r['J']:.2f} eq, "
              f"J+g {r['Jg']:.2f} eq, design {r['wall']:.2f} s ({r['it']} it, "
              f"{r['design_eq']:.0f} eq)", flush=True)
    rich = [] if args.quick else [rich_row(*spec) for spec in RICH]
    study = None if args.quick else study_rows(args.jobs)
    after = load()
    exponent = fitted_exponent(rows)
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    text = (f"Measured {when} by `python benchmarks/bench_scaling.py"
            f"{' --quick' if args.quick else ''}` on a machine shared with other jobs; load "
            f"before {before}, after {after}. eq = one Lyapunov solve of the same augmented "
            f"size in the same run; the kernels' and the designs' eq in CPU time of this "
            f"process (one thread), wall time beside.\n\n{table(rows, rich, study, args.jobs)}"
            f"\n\n"
            f"Fitted exponent of the design's CPU time against n (n >= 10): {exponent:.2f}.")
    print()
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / TABLE).write_text(f"# Scaling of the default design\n\n{text}\n")
        figure(rows, args.out / FIGURE, exponent, f"load {before.split(' (')[0]}")
        print(f"wrote {args.out / TABLE} and {args.out / FIGURE}")
    if args.doc is not None:
        write_doc(args.doc, text)
        print(f"wrote the table into {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
