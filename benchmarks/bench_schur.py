"""Schur solves of the block Lyapunov equations against the doubling sums they replace, timed
in the same run (with the library's BLAS threads: one at these sizes, see
``optdisc.numerics.threads``;
each ratio is the median over alternating rounds, so that a drift in the machine's speed
cancels).

1. The block equations of random stable plants of 42, 50 (the benchmark plant,
   ``random_stable_plant(50, 1, seed=50)``) and 64 states at 50 Hz, two-step, at their stable
   starts: the Sylvester equation of the simulator block S with the exact block E (100 x 55 for
   50 states) and S's own equation (symmetric), for stacks of 1 to 50 right-hand sides. The
   Schur time includes S's Schur form and the leaf factorizations (once per ``Phi_bar``); E's
   Schur form is computed once per problem and not timed.
2. Random stable plants of several sizes (two-step, 50 Hz, the design path's Lyapunov solver
   forced to split): the exact Hessian's stack (``TriangularLyapunov.solve_many``) and one
   design iteration (``adjoint_state`` and ``exact_hessian``), by Schur and by doubling, and one
   iteration with the whole-matrix sum (``DiscreteLyapunov``).
3. The exact Hessian (``hessian_at``, the adjoint state given) of the same plants at their stable
   starts: in the Schur coordinates of the blocks (the default where the stack goes by Schur),
   by the ``P_j`` of the Schur stack solve (``TriangularLyapunov.solve_many``: each right-hand
   side transformed in and out) and with every solve a doubling sum.
4. ``--design``: the 50-state box design, ``design(big, "ipopt-reduced", bounds=(0, 3))``, with
   the Schur path and with doubling: wall time, J, iterations.

Run: ``python benchmarks/bench_schur.py [--design]``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import time

import numpy as np

import optdisc
import optdisc.fidelity
import optdisc.numerics.lyapunov as lyapunov
from optdisc.design.start import stable_start
from optdisc.fidelity import adjoint_state, exact_hessian, hessian_at

__all__ = ["main"]

_DOUBLING = 10**9  # SCHUR_MIN_RHS that sends every solve to the doubling sum


class _Schur:
    """Context: ``SCHUR_MIN_RHS`` set to ``value`` (1: every solve above the Kronecker limit
    by Schur; ``_DOUBLING``: none)."""

    def __init__(self, value):
        self.value = value

    def __enter__(self):
        self.saved = lyapunov.SCHUR_MIN_RHS
        lyapunov.SCHUR_MIN_RHS = self.value

    def __exit__(self, *exc):
        lyapunov.SCHUR_MIN_RHS = self.saved


def _rounds(fns: dict, rounds: int) -> dict:
    """Median time (s) of each callable, timed in alternating rounds."""
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def _rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _block_equations(sizes, rounds: int) -> None:
    from bench_design import random_stable_plant  # the benchmark plant of bench_design

    print("| states | equation | right-hand sides | doubling ms | Schur ms | Schur / doubling "
          "| agreement |")
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        pr = optdisc.make_problem(random_stable_plant(n, 1, seed=n), 50.0, 2)
        st = adjoint_state(pr, stable_start(pr).beta)
        S = st.lyapunov.S
        lower = pr.exact_part.lyapunov
        lower.schur()  # once per problem
        m, e = S.shape[0], lower.F.shape[0]
        rng = np.random.default_rng(5)
        for name, symmetric in ((f"S with E ({m} x {e})", False), (f"S with S ({m} x {m})", True)):
            for k in (1, 5, 10, 15, 20, 25, 30, 50):
                R = rng.standard_normal((k, m, m if symmetric else e))
                if symmetric:
                    R = R + np.swapaxes(R, 1, 2)

                def solve(value, R=R, symmetric=symmetric, S=S, lower=lower):
                    upper = lyapunov.DiscreteLyapunov(S)  # a fresh Phi_bar: Schur form, leaves
                    stein = lyapunov._Stein(upper, upper if symmetric else lower, lambda: 0.0)
                    with _Schur(value):
                        return stein.solve(R, symmetric=symmetric)

                t = _rounds({"d": lambda: solve(_DOUBLING), "s": lambda: solve(1)}, rounds)
                agree = _rel(solve(1), solve(_DOUBLING))
                print(f"| {n} | {name} | {k} | {1e3 * t['d']:.3g} | {1e3 * t['s']:.3g} | "
                      f"{t['s'] / t['d']:.2f} | {agree:.1e} |", flush=True)


def _random_plant(n: int, seed: int):
    from bench_design import random_stable_plant

    return random_stable_plant(n, 1, seed=seed)


def _iteration_row(n: int, rounds: int) -> str:
    pr = optdisc.make_problem(_random_plant(n, n), 50.0, 2)
    b = stable_start(pr).beta
    ex = pr.exact_part
    ex.lyapunov.schur()  # once per problem
    optdisc.fidelity.BLOCK_SOLVE_MIN_SIZE = 0
    with _Schur(_DOUBLING):
        st = adjoint_state(pr, b)
    W = st.F @ st.P @ pr.error_coordinates.N.T
    Qp = np.einsum("ij,kj->jik", pr.Pi, W)
    Qs = Qp + np.swapaxes(Qp, 1, 2)

    def stack(value):  # a fresh solver of Phi_bar (its Schur form and leaves), then the
        with _Schur(value):  # Hessian's stack
            tri = lyapunov.TriangularLyapunov(st.F, ex.top, ex.bottom, ex.lyapunov)
            return tri.solve_many(Qs)

    def iteration(value, split):
        optdisc.fidelity.BLOCK_SOLVE_MIN_SIZE = 0 if split else 10**9
        with _Schur(value):
            return exact_hessian(pr, b, state=adjoint_state(pr, b))[0]

    t_stack = _rounds({"d": lambda: stack(_DOUBLING), "s": lambda: stack(1)}, rounds)
    t_it = _rounds({"w": lambda: iteration(_DOUBLING, False),
                    "d": lambda: iteration(_DOUBLING, True),
                    "s": lambda: iteration(lyapunov.SCHUR_MIN_RHS, True),
                    "a": lambda: iteration(1, True)}, rounds)
    agree = _rel(stack(1), stack(_DOUBLING))
    d, s = t_stack["d"], t_stack["s"]
    return (f"| {n} | {pr.size} | {1e3 * d:.3g} | {1e3 * s:.3g} | {s / d:.2f} | {agree:.1e} | "
            f"{1e3 * t_it['w']:.3g} | {1e3 * t_it['d']:.3g} | {1e3 * t_it['s']:.3g} | "
            f"{1e3 * t_it['a']:.3g} |")


def _iterations(sizes, rounds: int) -> None:
    print("\n| states | size | Hessian stack: doubling ms | Schur ms | ratio | agreement | "
          "iteration (adjoint_state + exact_hessian): whole-matrix ms | blocks, doubling ms "
          "| blocks, Schur for stacks ms | blocks, Schur for all ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    saved = optdisc.fidelity.BLOCK_SOLVE_MIN_SIZE
    try:
        for n in sizes:
            print(_iteration_row(n, rounds), flush=True)
    finally:
        optdisc.fidelity.BLOCK_SOLVE_MIN_SIZE = saved


class _StackFormula:
    """Context: the exact Hessian contracts the ``P_j`` of ``solve_many`` (no Schur
    coordinates)."""

    def __enter__(self):
        self.saved = lyapunov.TriangularLyapunov.stack_by_schur
        lyapunov.TriangularLyapunov.stack_by_schur = lambda tri, k: False

    def __exit__(self, *exc):
        lyapunov.TriangularLyapunov.stack_by_schur = self.saved


def _hessians(sizes, rounds: int) -> None:
    from bench_design import random_stable_plant

    print("\n| states | exact Hessian: Schur coordinates ms | P_j of the Schur stack ms | "
          "all doubling ms | coordinates / P_j | coordinates / doubling | agreement |")
    print("|---|---|---|---|---|---|---|")
    for n in sizes:
        pr = optdisc.make_problem(random_stable_plant(n, 1, seed=n), 50.0, 2)
        b = stable_start(pr).beta
        pr.exact_part.lyapunov.schur()  # once per problem
        methods = {"c": contextlib.nullcontext, "p": _StackFormula,
                   "d": lambda: _Schur(_DOUBLING)}
        times = {name: [] for name in methods}
        values = {}
        for _ in range(rounds):
            for name, context in methods.items():
                st = adjoint_state(pr, b)  # a fresh solver: S's Schur form again
                with context():
                    t0 = time.perf_counter()
                    values[name] = hessian_at(pr, st)
                    times[name].append(time.perf_counter() - t0)
        t = {name: statistics.median(v) for name, v in times.items()}
        agree = max(_rel(values["c"], values["p"]), _rel(values["c"], values["d"]))
        print(f"| {n} | {1e3 * t['c']:.3g} | {1e3 * t['p']:.3g} | {1e3 * t['d']:.3g} | "
              f"{t['c'] / t['p']:.2f} | {t['c'] / t['d']:.2f} | {agree:.1e} |", flush=True)


def _design(rounds: int) -> None:
    from bench_design import random_stable_plant

    big = optdisc.make_problem(random_stable_plant(50, 1, seed=50), 50.0, 2)
    optdisc.design(big, "ipopt-reduced", bounds=(0.0, 3.0))  # warm up (the exact part, CasADi)
    results, times = {}, {"doubling": [], "Schur": []}
    for _ in range(rounds):
        for name, value in (("doubling", _DOUBLING), ("Schur", lyapunov.SCHUR_MIN_RHS)):
            with _Schur(value):
                t0 = time.perf_counter()
                results[name] = optdisc.design(big, "ipopt-reduced", bounds=(0.0, 3.0))
                times[name].append(time.perf_counter() - t0)
    print("\n| 50-state box design | wall s (median) | J | iterations | converged |")
    print("|---|---|---|---|---|")
    for name, res in results.items():
        print(f"| {name} | {statistics.median(times[name]):.3g} | {res.J:.16g} | "
              f"{res.iterations} | {res.converged} |")
    ratio = statistics.median(times["Schur"]) / statistics.median(times["doubling"])
    dJ = abs(results["Schur"].J - results["doubling"].J) / results["doubling"].J
    print(f"Schur / doubling: {ratio:.2f}; J differs by {dJ:.1e} relative")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--design", action="store_true", help="also the 50-state box design")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"machine load (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}; "
          f"SCHUR_MIN_RHS = {lyapunov.SCHUR_MIN_RHS}, _SCHUR_GROUP = {lyapunov._SCHUR_GROUP}\n")
    _block_equations((42, 50, 64), args.rounds)
    _iterations((12, 20, 30, 40, 50), args.rounds)
    _hessians((42, 50, 64), args.rounds)
    if args.design:
        _design(max(1, args.rounds // 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
