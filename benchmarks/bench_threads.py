"""BLAS threads by problem size: the numeric kernels with one BLAS thread against the BLAS
libraries' own setting (all cores), timed in the same run, in alternating rounds (each ratio
is the median over the rounds, so that a drift in the machine's speed cancels).

``optdisc.numerics.threads`` runs every kernel below ``BLAS_THREADS_MIN_SIZE`` (augmented size) with
one thread; this script sets the threshold out of reach (one thread) and to 0 (the
libraries' setting) in turn. Kernels, on the random stable plants of ``bench_design.py``
(two-step, 50 Hz, at their stable starts) by size: building the problem (the frame
integrals), J with its accuracy guard (``evaluate``, the whole-matrix Lyapunov sum) and one
design iteration (adjoint state, J and gradient, exact Hessian); and the rotor's two-step
design at 30 Hz by the default solver (``optdisc design rotor --fs 30``). A ratio above 1
means that the libraries' threads are slower than one thread; the rule's threshold belongs
above the largest size whose ratios are above 1.

Run: ``python benchmarks/bench_threads.py [--large] [--rounds R]`` (``--large`` adds plants
of 200 and 260 states, augmented sizes near 600 and 800: a few minutes).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import optdisc
import optdisc.numerics.threads as threads
from optdisc.design.start import stable_start
from optdisc.fidelity import adjoint_state, cost_and_gradient, evaluate, hessian_at

__all__ = ["main"]

_ONE = 10**9  # BLAS_THREADS_MIN_SIZE out of reach: one thread everywhere
_DEFAULT = 0  # every size keeps the libraries' setting


def _timed(fn, repeats: int) -> float:
    """Best of ``repeats`` calls (seconds): the least disturbed by other jobs."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _ratios(kernels: dict, rounds: int, repeats: int) -> dict:
    """``{name: (median ratio default / one thread, best time with one thread)}``."""
    ratios = {name: [] for name in kernels}
    one = {name: float("inf") for name in kernels}
    kept = threads.BLAS_THREADS_MIN_SIZE
    try:
        for r in range(rounds):
            order = (_ONE, _DEFAULT) if r % 2 == 0 else (_DEFAULT, _ONE)
            times = {}
            for threshold in order:
                threads.BLAS_THREADS_MIN_SIZE = threshold
                for name, fn in kernels.items():
                    times[name, threshold] = _timed(fn, repeats)
            for name in kernels:
                ratios[name].append(times[name, _DEFAULT] / times[name, _ONE])
                one[name] = min(one[name], times[name, _ONE])
    finally:
        threads.BLAS_THREADS_MIN_SIZE = kept
    return {name: (statistics.median(ratios[name]), one[name]) for name in kernels}


def _plant_kernels(n: int) -> tuple[int, dict]:
    from bench_design import random_stable_plant

    plant = random_stable_plant(n, 1, seed=n)
    problem = optdisc.make_problem(plant, 50.0, 2)
    beta = stable_start(problem).beta

    def iteration():
        st = adjoint_state(problem, beta)
        cost_and_gradient(problem, beta, with_hessian=False, state=st)
        hessian_at(problem, st)

    return problem.size, {
        "problem (frame integrals)": lambda: optdisc.make_problem(plant, 50.0, 2),
        "J (evaluate)": lambda: evaluate(problem, beta),
        "design iteration": iteration,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--large", action="store_true", help="add augmented sizes near 600, 800")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    args = ap.parse_args(argv)
    sizes = (4, 16, 32, 64, 128) + ((200, 260) if args.large else ())
    cores = os.cpu_count()
    print(f"BLAS threads: default against one; {cores} cores, load average "
          f"{os.getloadavg()[0]:.1f} at the start; BLAS_THREADS_MIN_SIZE = "
          f"{threads.BLAS_THREADS_MIN_SIZE}")
    print("\n| states | augmented size | kernel | one thread | default / one |")
    print("|---|---|---|---|---|")
    worst_loss = 0
    for n in sizes:
        size, kernels = _plant_kernels(n)
        repeats = 3 if size < 300 else 1
        for name, (ratio, t_one) in _ratios(kernels, args.rounds, repeats).items():
            print(f"| {n} | {size} | {name} | {1e3 * t_one:.3g} ms | {ratio:.2f} |", flush=True)
            if ratio > 1.0:
                worst_loss = max(worst_loss, size)
    rotor = optdisc.make_problem(optdisc.load_plant("rotor"), 30.0, 2)
    (ratio, t_one), = _ratios({"design": lambda: optdisc.design(rotor)}, args.rounds,
                              3).values()
    print(f"| rotor | {rotor.size} | design, 30 Hz, default solver | {1e3 * t_one:.3g} ms | "
          f"{ratio:.2f} |")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end. Largest size where the "
          f"default threads were slower: {worst_loss or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
