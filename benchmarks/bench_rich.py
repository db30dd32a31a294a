"""The rotor's rich-family designs by the multi-start search: probed (every start after the
first answer a probe of ``PROBE_ITER`` iterations, stopped when it cannot win, a best answer
on the design margin polished there) against every start run to its end (``probe_iter=0``),
in one run.

Run ``python benchmarks/bench_rich.py`` (``--repeats N``: the best of N per row). For the
full one-step family at 35 Hz and the free two-step family at 25 Hz (the defaults of
``optdisc design rotor --fs 35 --steps 1 --structure full`` and ``--fs 25 --steps 2 --order
0``: 4 random starts, seed 0) it prints the wall time of the search, the same in "eq" (one
Lyapunov solve of the problem's augmented size at the answer, measured in the same run:
the machine is shared, so read the ratios), the solver runs, the probes stopped, the best J
and its relative difference from the exhaustive search's, and the load average.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

from optdisc.design.search import search
from optdisc.families.registry import family_for
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import solve_dlyap
from optdisc.problem.augmented import make_problem

__all__ = ["main"]

#: (label, fs, steps, order, structure) of the designs timed.
CASES = (("full one-step", 35.0, 1, 0, "full"), ("free two-step", 25.0, 2, 0, "diagonal"))


def lyap_time(problem, beta, repeats=50) -> float:
    F = problem.phibar(beta)
    t0 = time.perf_counter()
    for _ in range(repeats):
        solve_dlyap(F, problem.Z)
    return (time.perf_counter() - t0) / repeats


def timed(problem, repeats, **kw):
    best, res = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = search(problem, starts=4, seed=0, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rotor = load_plant("rotor", {})
    print("| family | fs (Hz) | search | wall (s) | eq | runs | probes stopped | J | "
          "J / J(every start) - 1 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, fs, steps, order, structure in CASES:
        problem = make_problem(rotor, fs, family_for(steps, order, structure))
        t_all, every = timed(problem, args.repeats, probe_iter=0)
        t_new, probed = timed(problem, args.repeats)
        eq = lyap_time(problem, probed.best.beta)
        for name, t, r in (("every start", t_all, every), ("probed", t_new, probed)):
            print(f"| {label} | {fs:g} | {name} | {t:.2f} | {t / eq:.0f} | {r.runs} | "
                  f"{r.pruned} | {r.best.J:.12g} | {r.best.J / every.best.J - 1:.1e} |",
                  flush=True)
        print(f"<!-- {label}: one Lyapunov solve of size {problem.size}: {eq * 1e3:.3f} ms; "
              f"probed / every start: {t_new / t_all:.2f} -->")
    print(f"\nload average after the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
