"""Timing of the fidelity measure on the rotor two-step problem (augmented size 17).

Targets: one J evaluation ``cost(problem, beta)`` for a new beta <= 0.5 ms; the
set-up ``make_problem`` for a new fs <= 20 ms; both printed beside one
``scipy.linalg.solve_discrete_lyapunov`` call of the same size. Medians of many repeats with
``time.perf_counter``; every repeat uses a new beta (or fs) so nothing is cached.

Run: ``python benchmarks/bench_fidelity.py [--repeats N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np
import scipy.linalg as sla

from optdisc.fidelity import cost, cost_and_gradient, evaluate, solve_dlyap, spectral_radius
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

COST_TARGET_MS = 0.5
SETUP_TARGET_MS = 20.0


def _median_ms(fn, args_list):
    fn(*args_list[0])  # warm-up
    times = []
    for args in args_list:
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000, help="repeats of the fast calls")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    n_fast = max(10, args.repeats)
    n_setup = max(10, args.repeats // 10)

    plant = load_plant("rotor")
    lin = plant.linearize()
    problem = make_problem(lin, 35.0, 2)
    assert problem.size == 17
    rng = np.random.default_rng(0)
    # new betas near AB2, all stable at 35 Hz (the AB2 spectral radius is 0.9997)
    betas = [np.full(4, 1.5) + rng.uniform(-0.05, 0.0, 4) for _ in range(n_fast)]
    fss = [35.0 + 10.0 * k / n_setup for k in range(n_setup)]
    Z = problem.Z

    rows = {}
    rows["cost(problem, beta)"] = _median_ms(lambda b: cost(problem, b), [(b,) for b in betas])
    rows["make_problem(linearization, fs)"] = _median_ms(
        lambda fs: make_problem(lin, fs, 2), [(fs,) for fs in fss])
    Fs = [problem.phibar(b) for b in betas]
    rows["scipy.linalg.solve_discrete_lyapunov (17x17)"] = _median_ms(
        sla.solve_discrete_lyapunov, [(Fi, Z) for Fi in Fs])
    rows["optdisc solve_dlyap (17x17)"] = _median_ms(solve_dlyap, [(Fi, Z) for Fi in Fs])
    rows["spectral_radius (17x17)"] = _median_ms(spectral_radius, [(Fi,) for Fi in Fs])
    rows["evaluate(problem, beta)"] = _median_ms(
        lambda b: evaluate(problem, b), [(b,) for b in betas[: n_fast // 4]])
    rows["cost_and_gradient(problem, beta)"] = _median_ms(
        lambda b: cost_and_gradient(problem, b), [(b,) for b in betas[: n_fast // 4]])
    rows["make_problem(plant, fs) incl. trim+linearize"] = _median_ms(
        lambda fs: make_problem(plant, fs, 2), [(fs,) for fs in fss[: max(10, n_setup // 4)]])

    lyap = rows["scipy.linalg.solve_discrete_lyapunov (17x17)"][0]
    c = rows["cost(problem, beta)"][0]
    s = rows["make_problem(linearization, fs)"][0]
    result = {
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, "
                   f"python {platform.python_version()}",
        "repeats": {"fast": n_fast, "setup": n_setup},
        "median_ms": {k: v[0] for k, v in rows.items()},
        "min_ms": {k: v[1] for k, v in rows.items()},
        "cost_ms": c,
        "cost_target_ms": COST_TARGET_MS,
        "cost_over_scipy_dlyap": c / lyap,
        "setup_ms": s,
        "setup_target_ms": SETUP_TARGET_MS,
        "setup_over_scipy_dlyap": s / lyap,
        "cost_meets_target": c <= COST_TARGET_MS,
        "setup_meets_target": s <= SETUP_TARGET_MS,
        "J_ab2_35Hz": evaluate(problem, np.full(4, 1.5)).J,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"rotor two-step problem, augmented size {problem.size}; {result['machine']}")
    print(f"medians over {n_fast} (fast calls) / {n_setup} (set-up) repeats, new beta or fs "
          "each time\n")
    w = max(len(k) for k in rows)
    print(f"{'':<{w}}  {'median ms':>10}  {'min ms':>8}  {'/ scipy dlyap':>13}")
    for k, (med, mn) in rows.items():
        print(f"{k:<{w}}  {med:>10.4f}  {mn:>8.4f}  {med / lyap:>13.2f}")
    print()
    print(f"J evaluation: {c:.4f} ms (target <= {COST_TARGET_MS} ms): "
          f"{'met' if result['cost_meets_target'] else 'MISSED'}")
    print(f"set-up for a new fs: {s:.3f} ms (target <= {SETUP_TARGET_MS} ms): "
          f"{'met' if result['setup_meets_target'] else 'MISSED'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
