"""Design benchmarks: the three solvers side by side (rotor at 30 Hz, random plants by size).

Run ``python benchmarks/bench_design.py`` (``--quick`` for a shorter size table). Prints
median wall times of the whole :func:`optdisc.design.design` call, iterations and Lyapunov
solves, the time of one Lyapunov solve of the same size, and time against plant size.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import numpy as np

from optdisc.design import design
from optdisc.design.checks import LemmaWarning
from optdisc.design.start import stable_start
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import solve_dlyap
from optdisc.problem.augmented import make_problem

__all__ = ["random_stable_plant", "main"]

SOLVERS = ("paper", "ipopt", "ipopt-reduced")


def random_stable_plant(n: int, m: int = 1, seed: int = 0):
    """Seeded random stable (A, B, C, D), p = min(n, 2) outputs.

    ``A = -X X^T / n - 0.5 I + 2 (Y - Y^T) / sqrt(n)`` (X, Y standard normal): the symmetric part
    is negative definite, so every eigenvalue has real part <= -0.5 (measured for the seeded
    plants n = 4..50: real parts in [-3.6, -1.0], imaginary parts up to 5.1 rad/s, the fastest
    |lambda| 3.9-5.3 rad/s). Like ``control.rss`` the poles are well inside the stable half
    plane with random B, C; unlike it, their spread does not grow with n, so one frame rate
    suits every size. At the table's 50 Hz the fastest pole is |lambda| dt ~ 0.1 rad per frame
    (about 60 frames per period of the fastest mode: ordinary real-time practice); the rotor's
    fastest pole is at 0.46 at 60 Hz and 0.93 at 30 Hz. Checked that this choice does not make
    the large-n trouble (see ipopt_reduced's module docstring) easier to dodge: with A rescaled
    to a fastest pole of 0.5 rad per frame the unbounded 16-state design did not converge in
    60 s either (with the box (0, 3): 0.68 s).
    """
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, n))
    Y = rng.standard_normal((n, n))
    A = -(X @ X.T) / n - 0.5 * np.eye(n) + 2.0 * (Y - Y.T) / np.sqrt(n)
    p = min(n, 2)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.zeros((p, m))


def timed(problem, solver, repeats):
    times, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = design(problem, solver)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def lyap_time(problem, beta, repeats=50):
    F = problem.phibar(beta)
    t0 = time.perf_counter()
    for _ in range(repeats):
        solve_dlyap(F, problem.Z)
    return (time.perf_counter() - t0) / repeats


def rotor_table(repeats):
    problem = make_problem(load_plant("rotor", {}), 30.0, 2)
    print(f"## Rotor, two-step, 30 Hz (augmented size {problem.size}); median of {repeats}")
    rows = []
    for s in SOLVERS:
        rows.append((s, *timed(problem, s, repeats if s != "paper" else max(1, repeats // 5))))
    t1 = lyap_time(problem, rows[-1][2].beta)
    print(f"one Lyapunov solve of size {problem.size}: {t1 * 1e3:.3f} ms")
    print("| solver | median wall (ms) | iterations | Lyapunov solves | wall in Lyapunov solves"
          " | J |")
    print("|---|---|---|---|---|---|")
    for s, t, r in rows:
        print(f"| {s} | {t * 1e3:.1f} | {r.iterations} | {r.lyapunov_solves} | {t / t1:.0f} | "
              f"{r.J:.10g} |")
    best = min(rows, key=lambda x: x[1])
    print(f"fastest: {best[0]} {best[1] * 1e3:.1f} ms (target <= 50 ms: "
          f"{'met' if best[1] <= 0.05 else 'NOT met'})\n")


#: Box of the bounded reduced-space columns (see optdisc.design.ipopt_reduced, "Bounds").
BOX = (0.0, 3.0)

#: Columns of the size table: label -> (solver, options).
COLUMNS = {
    "paper": ("paper", {}),
    "ipopt": ("ipopt", {}),
    "ipopt-reduced": ("ipopt-reduced", {}),
    "ipopt-reduced box (0, 3)": ("ipopt-reduced", {"bounds": BOX}),
    "ipopt-reduced box, L-BFGS": ("ipopt-reduced", {"bounds": BOX, "hessian": "limited-memory"}),
}


def size_table(sizes, full_limit_s, paper_limit_s, fs, cap_s):
    print(f"## Random stable single-input plants, two-step, fs = {fs:g} Hz: wall time (s)")
    print("| n | augmented size | one Lyapunov solve (ms) | " + " | ".join(COLUMNS)
          + " | max rel dJ, unbounded (converged) | J box / J unbounded best |")
    print("|---|---|---|" + "---|" * (len(COLUMNS) + 2))
    skip = set()
    limits = {"paper": paper_limit_s, "ipopt": full_limit_s}
    for n in sizes:
        problem = make_problem(random_stable_plant(n, 1, seed=n), fs, 2)
        cells, Js, Jbox = [], [], []
        for label, (s, opts) in COLUMNS.items():
            if label in skip:
                cells.append("skipped")
                continue
            if s == "ipopt-reduced":
                opts = {**opts, "ipopt": {"max_wall_time": cap_s}}
            t0 = time.perf_counter()
            try:
                r = design(problem, s, **opts)
            except Exception as exc:  # report, keep benchmarking
                t = time.perf_counter() - t0
                why = "wall-time cap" if "WallTime" in str(exc) else type(exc).__name__
                cells.append(f"stopped at {t:.0f} s ({why})")
                continue
            t = time.perf_counter() - t0
            if r.converged:
                (Jbox if "bounds" in opts else Js).append(r.J)
            on = " on bounds" if "on the bounds" in r.message else ""
            cells.append(f"{t:.3f} ({r.iterations} it{'' if r.converged else ', NOT conv.'}"
                         f"{on})")
            if t > limits.get(label, float("inf")):
                skip.add(label)
        t1 = lyap_time(problem, stable_start(problem).beta, repeats=10)
        spread = (max(Js) - min(Js)) / min(Js) if Js else float("nan")  # converged only
        ratio = f"{min(Jbox) / min(Js):.6f}" if Js and Jbox else "n/a"
        print(f"| {n} | {problem.size} | {t1 * 1e3:.2f} | " + " | ".join(cells)
              + f" | {spread:.1e} | {ratio} |", flush=True)
    print(f"(reduced-space designs capped at {cap_s:g} s of IPOPT wall time; a solver is "
          f"skipped for the larger sizes once one design takes longer than its limit: "
          f"full-space IPOPT {full_limit_s:g} s, the paper's algorithm "
          f"{paper_limit_s:g} s; 'on bounds': some coefficient ended on the box, a "
          f"box-constrained optimum, not comparable with the unbounded columns)\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--quick", action="store_true", help="sizes 2, 4, 8, 16 only")
    ap.add_argument("--full-limit", type=float, default=5.0,
                    help="stop the full-space solver after a size taking longer (s)")
    ap.add_argument("--paper-limit", type=float, default=20.0,
                    help="stop the paper's algorithm after a size taking longer (s)")
    ap.add_argument("--cap", type=float, default=60.0,
                    help="IPOPT wall-time cap (s) for the reduced-space designs of the size table")
    ap.add_argument("--fs", type=float, default=50.0, help="frame rate of the random plants")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", LemmaWarning)
    rotor_table(args.repeats)
    sizes = (2, 4, 8, 16) if args.quick else (2, 4, 8, 16, 20, 32, 50)
    print(f"machine load before the run (uptime): {os.getloadavg()[0]:.2f} "
          f"{os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} on {os.cpu_count()} cores\n")
    size_table(sizes, args.full_limit, args.paper_limit, args.fs, args.cap)
    print(f"machine load after the run (uptime): {os.getloadavg()[0]:.2f} "
          f"{os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
