"""Speed of envelope work against the targets of the envelope issue, each as a ratio to one
discrete Lyapunov solve of the problem's augmented size measured in the same run.

Targets: the rotor two-step design at 30 Hz by the default solver (``newton``) in at most 50
Lyapunov-solve equivalents, beside ipopt-reduced's (the solve: ``optdisc.solve_dlyap``, the
whole-matrix doubling sum that :func:`optdisc.evaluate` uses, timed in rounds alternating
with the designs so that a drift in the machine's speed cancels;
``scipy.linalg.solve_discrete_lyapunov``'s time is printed beside it); an envelope design over
25 rotor operating points in at most 1 s; a J map of 1,000 grid points in at most 2 s; the
50-state benchmark plant with the box (0, 3) in at most 2 s (``--large``, with the 50-state
plant's unbounded design: where its infimum lies; it takes about two minutes). Also J and
gradient by the block-by-block Lyapunov solve against the whole-matrix sum it replaced, timed
and compared in the same run. Prints measured against target, and ``met`` or ``NOT met``,
with the machine load. The map is also computed with every point's plant built, trimmed and
assembled by itself (the path before parametric plants, :mod:`optdisc.model.parametric`), timed in
the same run, and its J compared.

Run: ``python benchmarks/bench_envelope.py [--large] [--breakdown]`` (``--breakdown``: the
rotor design's time by stage, by ipopt-reduced).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import scipy.linalg

import optdisc
from optdisc.analysis.fidelity_map import GridSpec, fidelity_map
from optdisc.design import DEFAULT_SOLVER
from optdisc.design.ipopt_reduced import clear_cache
from optdisc.design.start import stable_start
from optdisc.envelope import design_envelope, make_envelope
from optdisc.families.registry import get_formula
from optdisc.numerics.lyapunov import DiscreteLyapunov

__all__ = ["main"]


def _lyap_ms(problem, beta, repeats=200) -> float:
    F = problem.phibar(beta)
    optdisc.solve_dlyap(F, problem.Z)
    t0 = time.perf_counter()
    for _ in range(repeats):
        optdisc.solve_dlyap(F, problem.Z)
    return 1e3 * (time.perf_counter() - t0) / repeats


def _solve_equivalents(problem, beta, repeats, cold=False,
                       solver=DEFAULT_SOLVER) -> tuple[float, float, float]:
    """Median over ``repeats`` rounds of (design time / one Lyapunov solve's time), each round
    timing one design by ``solver`` (default: the default solver) and, right after it, 50
    solves of the full augmented size, so that a drift in the machine's speed cancels; with
    the median design time (ms) and the median time of one solve (ms). ``cold``: each design
    builds its IPOPT solver (the cache of built solvers is cleared before it), as the first
    design of a shape in a process does."""
    ratios, designs, solves = [], [], []
    for _ in range(repeats):
        if cold:
            clear_cache()
        t0 = time.perf_counter()
        optdisc.design(problem, solver)
        designs.append(time.perf_counter() - t0)
        solves.append(1e-3 * _lyap_ms(problem, beta, 50))
        ratios.append(designs[-1] / solves[-1])
    return (statistics.median(ratios), 1e3 * statistics.median(designs),
            1e3 * statistics.median(solves))


class _Quartic:
    """A 4-variable objective (0.5 b^T D b + sum b^4) with its exact derivatives, handed to
    IPOPT through the same callbacks as a design: the cost of IPOPT and CasADi alone."""

    m, n = 1, 4

    def __init__(self):
        self.D = np.diag(np.arange(1.0, 5.0))

    def f(self, b):
        return np.array([0.5 * b @ self.D @ b + np.sum(b ** 4)])

    def jac(self, b):
        return (self.D @ b + 4.0 * b ** 3)[None, :]

    def hess(self, b):
        return (self.D + np.diag(12.0 * b ** 2))[None]


def _ipopt_floor() -> tuple[float, int]:
    """Median time (s) of solving the :class:`_Quartic` NLP as a design's first phase is
    solved: the design's IPOPT options, its objective, gradient and Hessian callbacks and its
    iteration callback (recording each iterate), the solver built once; and its iteration
    count."""
    import casadi as ca

    from optdisc.design.callbacks import ObjectiveGradient, ObjectiveHessian, VectorCallback
    from optdisc.design.ipopt_reduced import IPOPT_DEFAULTS, _Iter

    quartic = _Quartic()

    class Oracle:  # the design oracle's interface for the iteration callback
        limit = None

        def __call__(self, b):
            return quartic.f(b)[0], quartic.jac(b)[0]

    x = ca.MX.sym("x", 4)
    keep = (VectorCallback("f", quartic), ObjectiveGradient(quartic), ObjectiveHessian(quartic),
            _Iter(4, Oracle(), [], None))  # kept alive while IPOPT calls them
    solver = ca.nlpsol("floor", "ipopt", {"x": x, "f": keep[0](x)},
                       {"ipopt": IPOPT_DEFAULTS, "print_time": False, "grad_f": keep[1],
                        "hess_lag": keep[2], "iteration_callback": keep[3]})

    def run():
        solver(x0=np.full(4, 3.0))
        return int(solver.stats()["iter_count"])

    iters = run()
    return _median_s(run, 50), iters


def _median_s(fn, repeats) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _map_point_by_point(model, fs, grids, formula) -> np.ndarray:
    """J over the grid with each point's plant built, trimmed and assembled by itself (NaN
    where there is none): the path every point took before the parametric plant."""
    beta = get_formula(formula).beta_vector(optdisc.load_plant(model).n)
    J = np.full(tuple(g.n for g in grids), np.nan)
    for idx in np.ndindex(*J.shape):
        params = {g.name: float(g.values[i]) for g, i in zip(grids, idx)}
        try:
            fid = optdisc.evaluate(optdisc.make_problem(optdisc.load_plant(model, params), fs,
                                                        get_formula(formula).steps), beta)
        except optdisc.OptdiscError:
            continue
        if fid.stable:
            J[idx] = fid.J
    return J


def _whole_matrix_sensitivity(problem, beta):
    """J and its gradient with both Lyapunov equations summed over the whole of Phi_bar
    (:class:`optdisc.numerics.lyapunov.DiscreteLyapunov`): the design path before the block-by-block
    solve (:class:`optdisc.numerics.lyapunov.TriangularLyapunov`)."""
    ec = problem.error_coordinates
    F = problem.phibar_error(beta)
    lyap = DiscreteLyapunov(F)
    P, L = lyap.solve(ec.Z), lyap.solve(ec.M, transpose=True)
    rows = problem.coefficient_rows
    grad = 2.0 * np.einsum("ij,ij->i", L[rows, :] @ (F @ P), ec.N)
    return float(np.sum(P * ec.M)) + problem.const, grad


def _compare_paths(problem, beta, repeats):
    """Median times of J and gradient by the block solve and by the whole-matrix sum, and
    their agreement."""
    from optdisc.fidelity import cost_and_gradient

    new = cost_and_gradient(problem, beta, with_hessian=False)
    J_old, g_old = _whole_matrix_sensitivity(problem, beta)
    t_new = _median_s(lambda: cost_and_gradient(problem, beta, with_hessian=False), repeats)
    t_old = _median_s(lambda: _whole_matrix_sensitivity(problem, beta), repeats)
    dJ = abs(new.J - J_old) / J_old
    dg = float(np.max(np.abs(new.gradient - g_old)) / np.max(np.abs(g_old)))
    return t_new, t_old, dJ, dg


def _iteration_by_size() -> None:
    """One design iteration's numerics (adjoint state, J and gradient, exact Hessian) on the
    random plants of bench_design by size, with the design path solving block by block
    against the whole-matrix sum (``optdisc.fidelity.BLOCK_SOLVE_MIN_SIZE`` set to 0 and
    out of reach in turn), at the plants' stable starts: where the block solve starts to pay."""
    from bench_design import random_stable_plant

    import optdisc.fidelity as fidelity
    from optdisc.fidelity import hessian_at

    kept = fidelity.BLOCK_SOLVE_MIN_SIZE
    print("\n| n | augmented size | iteration, whole-matrix sum | iteration, block by block | "
          "ratio | J and gradient alone: ratio |")
    print("|---|---|---|---|---|---|")
    try:
        for n in (8, 12, 16, 24, 32, 40):  # from n = 8: blocks too large to solve directly
            p = optdisc.make_problem(random_stable_plant(n, 1, seed=n), 50.0, 2)
            b = stable_start(p).beta
            times = {}
            for name, threshold in (("whole", 10 ** 9), ("block", 0)):
                fidelity.BLOCK_SOLVE_MIN_SIZE = threshold

                def grad(p=p, b=b):
                    st = fidelity.adjoint_state(p, b)
                    fidelity.cost_and_gradient(p, b, with_hessian=False, state=st)
                    return st

                times[name] = _median_s(lambda p=p, grad=grad: hessian_at(p, grad()), 7)
                times[name + " J"] = _median_s(grad, 7)
            print(f"| {n} | {p.size} | {1e3 * times['whole']:.3g} ms | "
                  f"{1e3 * times['block']:.3g} ms | {times['block'] / times['whole']:.2f} | "
                  f"{times['block J'] / times['whole J']:.2f} |")
    finally:
        fidelity.BLOCK_SOLVE_MIN_SIZE = kept


def _breakdown(problem, rounds: int) -> None:
    """Where the rotor design's time goes in ipopt-reduced: its stages timed by wrapping the
    names it calls (in this process only), over ``rounds`` designs, as ms per design and as
    solve-equivalents (each design followed by 20 solves of the full augmented size, timed
    apart, so that a drift in the machine's speed cancels). The IPOPT line is the nlpsol
    calls less the callbacks' stages inside them (IPOPT, CasADi and the callbacks' own
    bookkeeping)."""
    import importlib

    import casadi as ca

    ir = importlib.import_module("optdisc.design.ipopt_reduced")
    spent: dict[str, float] = {}
    calls: dict[str, int] = {}

    def timed(name, fn):
        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t0
                calls[name] = calls.get(name, 0) + 1
        return wrapper

    stages = {"adjoint_state": "J's Lyapunov solves and their checks (adjoint_state)",
              "value_and_gradient": "J and gradient from them (value_and_gradient)",
              "hessian_at": "exact Hessians (hessian_at)",
              "resolve_start": "start (resolve_start)",
              "finish": "final evaluate, gradient and Lemma tests (finish)"}
    saved = {name: getattr(ir, name) for name in stages}
    solver_call = ca.Function.__call__

    def call(self, *a, **k):
        if not self.name().startswith("ipopt_reduced"):
            return solver_call(self, *a, **k)
        return timed("nlpsol", solver_call)(self, *a, **k)

    try:
        for name in stages:
            setattr(ir, name, timed(name, saved[name]))
        ca.Function.__call__ = call
        total = solves = 0.0
        for _ in range(rounds):
            t0 = time.perf_counter()
            optdisc.design(problem, "ipopt-reduced")
            total += time.perf_counter() - t0
            solves += 20 * _lyap_ms(problem, np.full(4, 1.25), 20)
        total *= 1e3 / rounds
        t_solve_ms = solves / (20 * rounds)
    finally:
        for name, fn in saved.items():
            setattr(ir, name, fn)
        ca.Function.__call__ = solver_call
    per = {k: 1e3 * v / rounds for k, v in spent.items()}
    inside = sum(per.get(k, 0.0) for k in ("adjoint_state", "value_and_gradient", "hessian_at"))
    rows = [(stages[k], per.get(k, 0.0), calls.get(k, 0) / rounds) for k in stages]
    rows.append(("IPOPT, CasADi and the callbacks' bookkeeping (nlpsol calls less the stages "
                 "inside them)", per.get("nlpsol", 0.0) - inside, calls.get("nlpsol", 0) / rounds))
    rows.append(("the rest (problem checks, result)", total - per.get("nlpsol", 0.0)
                 - per.get("resolve_start", 0.0) - per.get("finish", 0.0), 1.0))
    print(f"\nRotor two-step 30 Hz ipopt-reduced design by stage ({rounds} designs with timing "
          f"wrappers: "
          f"{total:.3g} ms each; one solve {t_solve_ms:.3g} ms)\n")
    print("| stage | ms per design | solve-equivalents | calls per design |")
    print("|---|---|---|---|")
    for what, ms, n in rows:
        print(f"| {what} | {ms:.3g} | {ms / t_solve_ms:.3g} | {n:.3g} |")


def _line(what, measured, target, unit):
    verdict = "met" if measured <= target else "NOT met"
    print(f"| {what} | {measured:.3g} {unit} | <= {target:g} {unit} | {verdict} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--large", action="store_true", help="also the 50-state box design")
    ap.add_argument("--sizes", action="store_true",
                    help="also one design iteration block by block against the whole-matrix "
                         "sum, by plant size")
    ap.add_argument("--breakdown", action="store_true",
                    help="also the rotor design's time by stage")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"machine load (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    rotor = optdisc.make_problem(optdisc.load_plant("rotor"), 30.0, 2)
    t_lyap = _lyap_ms(rotor, np.full(4, 1.25))
    F = rotor.phibar(np.full(4, 1.25))
    t_scipy = _median_s(lambda: scipy.linalg.solve_discrete_lyapunov(F, rotor.Z), 200)
    print(f"one Lyapunov solve, rotor two-step at 30 Hz (size {rotor.size}): {t_lyap:.3f} ms "
          f"(optdisc.solve_dlyap, the baseline; scipy.linalg.solve_discrete_lyapunov: "
          f"{1e3 * t_scipy:.3f} ms)\n")
    print("| case | measured | target | |")
    print("|---|---|---|---|")
    default = optdisc.design(rotor)  # warm up: the default solver (newton)
    ratio, t_design, t_solve = _solve_equivalents(rotor, np.full(4, 1.25), 4 * args.repeats,
                                                  solver=DEFAULT_SOLVER)
    path = "Newton alone" if default.message.startswith("Newton") else "handed over to IPOPT"
    _line(f"rotor two-step 30 Hz design, default solver ({DEFAULT_SOLVER}: exact-Hessian Newton "
          f"steps, ipopt-reduced where they cannot go; here {path}, {default.iterations} "
          f"iterations, J {default.J:.16g}; {t_design:.3g} ms, one solve {t_solve:.3g} ms in "
          f"the same rounds; {t_design / (1e3 * t_scipy):.3g} scipy solves)", ratio, 50,
          "solve-equivalents")
    ipopt = optdisc.design(rotor, "ipopt-reduced")
    ratio_i, t_ipopt, t_solve_i = _solve_equivalents(rotor, np.full(4, 1.25), 4 * args.repeats,
                                                     solver="ipopt-reduced")
    print(f"| the same design by ipopt-reduced (IPOPT's iterations, the previous default; "
          f"{ipopt.iterations} iterations, J {ipopt.J:.16g}; {t_ipopt:.3g} ms, one solve "
          f"{t_solve_i:.3g} ms; its IPOPT solver built by an earlier design of the shape) | "
          f"{ratio_i:.3g} solve-equivalents | | |")
    ratio_c, t_cold, _ = _solve_equivalents(rotor, np.full(4, 1.25), 2 * args.repeats,
                                            cold=True, solver="ipopt-reduced")
    print(f"| the same ipopt-reduced design building its IPOPT solver (the first of its shape in "
          f"a process) | {ratio_c:.3g} solve-equivalents ({t_cold:.3g} ms) | | |")
    t_floor, it_floor = _ipopt_floor()
    print(f"| IPOPT and CasADi alone: a 4-variable quartic solved as a design's first phase, "
          f"{it_floor} iterations (the ipopt-reduced design: {ipopt.iterations}) | "
          f"{1e3 * t_floor:.3g} ms = {1e3 * t_floor / t_solve:.3g} solve-equivalents | | |")
    axes = {"W": [12000, 14500, 17000, 19500, 22000],
            "Omega": [25.65, 26.325, 27.0, 27.675, 28.35]}
    ep = make_envelope("rotor", axes, 30.0, 2)
    t_env = _median_s(lambda: design_envelope(ep, "sum"), max(1, args.repeats // 2))
    # the seconds targets also in rotor solves, a figure that a slower machine scales less
    _line(f"envelope design, 25 rotor points (sum, ipopt-reduced; problems built once; "
          f"{1e3 * t_env / t_lyap:.4g} rotor solves)", t_env, 1.0, "s")
    grids = [GridSpec("W", 12000.0, 22000.0, 40), GridSpec("Omega", 25.65, 28.35, 25)]
    t0 = time.perf_counter()
    fmap = fidelity_map("rotor", 30.0, grids, formula="ab2")
    t_map = time.perf_counter() - t0
    _line(f"J map of 1,000 rotor points (one parametric trim and Jacobian; assemble, evaluate "
          f"each; {1e3 * t_map / t_lyap:.4g} rotor solves)", t_map, 2.0, "s")
    t0 = time.perf_counter()
    J_each = _map_point_by_point("rotor", 30.0, grids, "ab2")
    t_each = time.perf_counter() - t0
    ok = fmap.status == "ok"
    same = (np.array_equal(ok, np.isfinite(J_each))
            and np.allclose(fmap.J[ok], J_each[ok], rtol=1e-12, atol=0.0))
    print(f"| the same map, each point built by itself (make_problem(load_plant(...)), "
          f"evaluate) | {t_each:.3g} s | {t_each / t_map:.3g} x the map | "
          f"{'same J (1e-12)' if same else 'J DIFFERS'} |")
    t_new, t_old, dJ, dg = _compare_paths(rotor, np.full(4, 1.25), 20)
    print(f"| J and gradient, rotor: design path (block by block, each block directly) against the "
          f"whole-matrix sum | "
          f"{1e3 * t_new:.3g} ms | {1e3 * t_old:.3g} ms ({t_old / t_new:.3g} x) | "
          f"J differs {dJ:.1e}, gradient {dg:.1e} |")
    if args.sizes:
        _iteration_by_size()
    if args.large:
        from bench_design import random_stable_plant  # the benchmark plant of bench_design

        big = optdisc.make_problem(random_stable_plant(50, 1, seed=50), 50.0, 2)
        t_new, t_old, dJ, dg = _compare_paths(big, stable_start(big).beta, 3)
        print(f"| J and gradient, 50-state plant (size {big.size}): block solve against the "
              f"whole-matrix sum | {1e3 * t_new:.3g} ms | {1e3 * t_old:.3g} ms "
              f"({t_old / t_new:.3g} x) | J differs {dJ:.1e}, gradient {dg:.1e} |")
        t0 = time.perf_counter()
        try:
            res = optdisc.design(big, "ipopt-reduced", bounds=(0.0, 3.0))
        except optdisc.OptdiscError as exc:  # e.g. the answer's J fails the accuracy guard
            print(f"| 50-state plant, box (0, 3), ipopt-reduced: FAILED after "
                  f"{time.perf_counter() - t0:.3g} s ({type(exc).__name__}: {exc}) | | <= 2 s "
                  "| NOT met |")
        else:
            _line(f"50-state plant, box (0, 3), ipopt-reduced ({res.iterations} iterations, "
                  f"{'converged' if res.converged else 'NOT converged'})",
                  time.perf_counter() - t0, 2.0, "s")
        # the unbounded case (the default imposes the coefficient range; a box at the
        # divergence limit gives the unbounded problem back): where does J's infimum lie?
        t0 = time.perf_counter()
        try:
            res = optdisc.design(big, "ipopt-reduced", bounds=(-1e3, 1e3))
        except optdisc.OptdiscError as exc:
            print(f"| 50-state plant, unbounded: FAILED after {time.perf_counter() - t0:.3g} s "
                  f"({type(exc).__name__}: {exc}) | | | |")
        else:
            print(f"| 50-state plant, unbounded, ipopt-reduced: "
                  f"{'converged' if res.converged else 'NOT converged'} after "
                  f"{res.iterations} iterations, J {res.J:.6g}, beta in [{res.beta.min():.3g}, "
                  f"{res.beta.max():.3g}], simulator radius {res.simulator_spectral_radius:.9g}"
                  f" ({'on' if 'on the simulator margin' in res.message else 'off'} the "
                  f"margin) | {time.perf_counter() - t0:.3g} s | | |")
    if args.breakdown:
        _breakdown(rotor, 20 * args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
