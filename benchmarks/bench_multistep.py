"""Wall time of the rotor's four-step free design (16 coefficients) by the reduced-space
IPOPT solver (target <= 200 ms) and by the paper's algorithm, beside the two-step design
(the baseline, 4 coefficients) measured in the same run.

Each design starts from AB2 embedded in the family (``B_2 = B_3 = 0``); the best of
``--repeats`` runs is printed, with the ratio to the two-step baseline.

Run: ``python benchmarks/bench_multistep.py [--fs HZ] [--repeats N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

from optdisc.design import design
from optdisc.families.registry import family_for
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

TARGET_MS = 200.0


def _best(problem, solver, beta0, repeats, **opts):
    best, res = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        res = design(problem, solver, beta0=beta0, **opts)
        best = min(best, time.perf_counter() - t)
    return best * 1e3, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fs", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    plant = load_plant("rotor")
    two = make_problem(plant, args.fs, 2)
    fam = family_for(4, 0)
    four = make_problem(plant, args.fs, fam)
    ab2 = dict(fam.start_candidates(plant.n))["ab2 (B_j = 0 for j >= 2)"]
    base_ms, base = _best(two, "ipopt-reduced", [1.5] * 4, args.repeats)
    red_ms, red = _best(four, "ipopt-reduced", ab2, args.repeats)
    pap_ms, pap = _best(four, "paper", ab2, 1)
    out = {"fs": args.fs, "coefficients": four.n_params,
           "two_step_reduced_ms": base_ms, "four_step_reduced_ms": red_ms,
           "ratio_to_two_step": red_ms / base_ms, "target_ms": TARGET_MS,
           "meets_target": red_ms <= TARGET_MS, "four_step_J": red.J, "two_step_J": base.J,
           "paper_ms": pap_ms, "paper_iterations": pap.iterations,
           "paper_converged": pap.converged, "paper_J": pap.J}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"rotor at {args.fs:g} Hz: four-step free design ({four.n_params} coefficients)")
        print(f"  ipopt-reduced {red_ms:8.1f} ms (target {TARGET_MS:g} ms: "
              f"{'met' if red_ms <= TARGET_MS else 'NOT met'}), J {red.J:.10g}")
        print(f"  two-step baseline {base_ms:8.1f} ms, ratio {red_ms / base_ms:.2f}, J "
              f"{base.J:.10g}")
        print(f"  paper's algorithm {pap_ms:8.1f} ms, {pap.iterations} iterations, "
              f"{'converged' if pap.converged else 'NOT converged'}, J {pap.J:.10g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
