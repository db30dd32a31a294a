"""Compare the design solvers on the rotor and look for multiple local minima.

    python scripts/compare_solvers.py --out DIR [--rates 18,20,...] [--starts 20]

Writes ``DIR/comparison.md`` and ``DIR/comparison.json``: every solver from its default start
at every rate, for the one- and two-step formulas (the same rows as ``optdisc compare``); the
s-step families of ``--families`` (default the consistent and second-order three- and four-step
families) over the same rates, IPOPT reduced and full space from the default start and the
paper's algorithm from the reduced answer perturbed by 1e-3 (from AB2 its Eq. 65 step needs
more than 10000 iterations on these families); and a multi-start study: ``--starts`` seeded
random stable starts per case (beta uniform in ``[0, 2.5]^n``, unstable draws rejected),
each designed by ``ipopt-reduced`` and by the
paper's algorithm; distinct answers (relative difference in J above 1e-6) are local minima.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import optdisc

__all__ = ["main", "random_stable_starts", "multistart", "multistep_agreement"]

RATES = (18, 20, 22, 25, 28, 30, 32, 35, 40, 45, 50, 60)
MULTISTART_RATES = (18, 30, 45)
FAMILIES = ("3-step-order1", "4-step-order1", "3-step-order2", "4-step-order2")
#: Two answers are the same local minimum when their J agree to this (the required agreement
#: between solvers).
SAME_J = 1e-6


def random_stable_starts(problem, count, seed, low=0.0, high=2.5, max_draws=20000):
    """``count`` seeded random stable beta (uniform in ``[low, high]^n``, rejection)."""
    rng = np.random.default_rng(seed)
    out, draws = [], 0
    while len(out) < count and draws < max_draws:
        b = rng.uniform(low, high, problem.n)
        draws += 1
        if optdisc.is_stable(optdisc.spectral_radius(problem.phibar(b))):
            out.append(b)
    return out, draws


def multistart(problem, count, seed, solvers=("ipopt-reduced", "paper")):
    """Design from ``count`` random stable starts; distinct minima by J (``SAME_J``)."""
    starts, draws = random_stable_starts(problem, count, seed)
    results = []
    for b0 in starts:
        for s in solvers:
            try:
                r = optdisc.design(problem, s, beta0=b0)
            except optdisc.OptdiscError as exc:
                results.append({"solver": s, "beta0": b0, "error": str(exc)})
                continue
            results.append({"solver": s, "beta0": b0, "J": r.J, "beta": r.beta,
                            "converged": r.converged, "iterations": r.iterations})
    Js = sorted(x["J"] for x in results if "J" in x and x["converged"])
    minima = []
    for J in Js:
        if not minima or (J - minima[-1]["J"]) / minima[-1]["J"] > SAME_J:
            minima.append({"J": J, "count": 0})
        minima[-1]["count"] += 1
    for m in minima:
        m["beta"] = next(x["beta"] for x in results
                         if "J" in x and abs(x["J"] - m["J"]) / m["J"] <= SAME_J)
        # a local minimum, not a saddle: exact Hessian positive definite, gradient ~ 0
        H, sens = optdisc.exact_hessian(problem, m["beta"])
        m["min_hessian_eig"] = float(np.linalg.eigvalsh(H).min())
        m["gradient_norm"] = float(np.max(np.abs(sens.gradient)))
    return {"fs": problem.fs, "steps": problem.steps, "starts": len(starts), "draws": draws,
            "runs": len(results), "failures": sum("error" in x for x in results),
            "unconverged": sum(("J" in x) and not x["converged"] for x in results),
            "minima": minima, "spread_rel_J": (Js[-1] - Js[0]) / Js[0] if Js else None}


def multistep_agreement(plant, family: str, fs: float, seed: int) -> dict:
    """The three solvers on one s-step family at one rate (module docstring)."""
    problem = optdisc.make_problem(plant, fs, family)
    row = {"family": family, "fs": fs}
    try:
        red = optdisc.design(problem, "ipopt-reduced")
    except optdisc.OptdiscError as exc:
        return {**row, "error": f"ipopt-reduced: {exc}"}
    rng = np.random.default_rng(seed)
    out = {"ipopt-reduced": red}
    for name, b0 in (("ipopt", None),
                     ("paper", red.beta + 1e-3 * rng.normal(size=red.beta.size))):
        try:
            out[name] = optdisc.design(problem, name, beta0=b0)
        except optdisc.OptdiscError as exc:
            row[f"{name}_error"] = str(exc)
    for name, r in out.items():
        row[name] = {"J": r.J, "converged": r.converged, "iterations": r.iterations,
                     "simulator_spectral_radius": r.simulator_spectral_radius}
    Js = [r.J for r in out.values() if r.converged and r.stable]
    row["rel_spread"] = (max(Js) - min(Js)) / min(Js) if len(Js) == len(out) == 3 else None
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--rates", default=",".join(map(str, RATES)))
    ap.add_argument("--multistart-rates", default=",".join(map(str, MULTISTART_RATES)))
    ap.add_argument("--starts", type=int, default=20, help="random starts per case")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--families", default=",".join(FAMILIES),
                    help="s-step families compared over the rates (empty: none)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", optdisc.LemmaWarning)
    args.out.mkdir(parents=True, exist_ok=True)
    plant = optdisc.load_plant("rotor", {})
    rates = [float(x) for x in args.rates.split(",") if x.strip()]
    ms_rates = [float(x) for x in args.multistart_rates.split(",") if x.strip()]

    rows, md = [], ["# Design solvers compared on the rotor", ""]
    t0 = time.perf_counter()
    for steps in (1, 2):
        srows = []
        for fs in rates:
            print(f"compare: {steps}-step, {fs:g} Hz", file=sys.stderr, flush=True)
            srows.extend(optdisc.compare_problem(optdisc.make_problem(plant, fs, steps),
                                                 tuple(optdisc.SOLVERS)))
        rows.extend(srows)
        worst = max((r.rel_dJ for r in srows if np.isfinite(r.rel_dJ)), default=float("nan"))
        md += [f"## {steps}-step formula, default starts", "",
               optdisc.comparison_table(srows, plant.state_names, timings=False), "",
               f"Largest relative difference in J from the best: {worst:.2e}.", ""]

    fams = [f for f in args.families.split(",") if f.strip()]
    agree = []
    if fams:
        md += ["## s-step families, all solvers", "",
               "IPOPT reduced and full space from the default start; the paper's algorithm "
               "from the reduced answer perturbed by 1e-3 (seeded). Spread: (max J - min J) / "
               "min J over the three, when all converged.", "",
               "| family | fs (Hz) | J ipopt-reduced | J ipopt | J paper | converged (red, "
               "full, paper) | spread |", "|---|---|---|---|---|---|---|"]
    for fam in fams:
        for fs in rates:
            print(f"multistep: {fam}, {fs:g} Hz", file=sys.stderr, flush=True)
            row = multistep_agreement(plant, fam, fs, args.seed + int(10 * fs))
            agree.append(row)
            if "error" in row:
                md.append(f"| {fam} | {fs:g} | {row['error'][:80]} | | | | |")
                continue
            cells = []
            for name in ("ipopt-reduced", "ipopt", "paper"):
                cells.append(f"{row[name]['J']:.10g}" if name in row else
                             f"error: {row.get(name + '_error', '')[:60]}")
            conv = ", ".join("yes" if row.get(n, {}).get("converged") else "no"
                             for n in ("ipopt-reduced", "ipopt", "paper"))
            spread = "-" if row["rel_spread"] is None else f"{row['rel_spread']:.1e}"
            md.append(f"| {fam} | {fs:g} | {' | '.join(cells)} | {conv} | {spread} |")
    spreads = [r["rel_spread"] for r in agree if r.get("rel_spread") is not None]
    if fams:
        md += ["", f"{len(spreads)} of {len(agree)} cases with all three converged; largest "
               f"spread {max(spreads):.2e}." if spreads else "No case with all three converged.",
               ""]

    ms = []
    md += ["## Multi-start: local minima", "",
           f"{args.starts} seeded random stable starts per case (beta uniform in [0, 2.5]^4), "
           f"each designed by ipopt-reduced and by the paper's algorithm (seed {args.seed}).",
           "", "| fs (Hz) | steps | starts (draws) | runs | failed | not converged | "
           "distinct minima (J: count) | relative spread of J |",
           "|---|---|---|---|---|---|---|---|"]
    for steps in (1, 2):
        for fs in ms_rates:
            print(f"multistart: {steps}-step, {fs:g} Hz", file=sys.stderr, flush=True)
            m = multistart(optdisc.make_problem(plant, fs, steps), args.starts,
                           args.seed + int(10 * fs) + steps)
            ms.append(m)
            mins = "; ".join(f"{x['J']:.10g}: {x['count']} (beta "
                             + ", ".join(f"{b:.4f}" for b in x["beta"])
                             + f"; min eig of Hessian {x['min_hessian_eig']:.2e}, |grad| "
                             f"{x['gradient_norm']:.1e})" for x in m["minima"])
            spread = "-" if m["spread_rel_J"] is None else f"{m['spread_rel_J']:.1e}"
            md.append(f"| {fs:g} | {steps} | {m['starts']} ({m['draws']}) | {m['runs']} | "
                      f"{m['failures']} | {m['unconverged']} | {mins} | {spread} |")
    print(f"run time {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    (args.out / "comparison.md").write_text("\n".join(md) + "\n")
    doc = {"model": "rotor", "state_names": list(plant.state_names),
           "rows": [{k: v for k, v in r.as_dict().items() if k != "wall_s"} for r in rows],
           "multistep": agree, "multistart": ms}
    (args.out / "comparison.json").write_text(
        json.dumps(optdisc.jsonable(doc), indent=2, allow_nan=False) + "\n")
    print(f"wrote {args.out / 'comparison.md'} and {args.out / 'comparison.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
