"""The free (order 0) multistep families on the rotor: the reduced-space design's second phase
with its barrier start and diverging-coefficient stop, side by side with IPOPT's defaults.

Run ``python benchmarks/bench_free.py`` (``--quick``: 18, 25 and 35 Hz only). For each rate
and family (two and three steps, no order condition: every step weight free) it designs
from the default start with ``ipopt-reduced`` twice: as shipped (second phase
``mu_init = SECOND_PHASE_MU * J(beta0)``, coefficients stopped at ``DIVERGING_BETA``) and with
IPOPT's own ``mu_init = 0.1`` and ``diverging_iterates_tol = 1e20`` (the previous path), each
capped at ``--cap`` seconds of IPOPT wall time. It prints iterations, J, the answer's
distance to the margin, the wall time, or the error.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

from optdisc.design import design
from optdisc.design.checks import LemmaWarning, design_margin
from optdisc.design.ipopt_reduced import DIVERGING_BETA, SECOND_PHASE_MU
from optdisc.errors import OptdiscError
from optdisc.families.registry import family_for
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

__all__ = ["main"]

#: The previous path: IPOPT's own barrier start and divergence threshold.
PREVIOUS = {"mu_init": 0.1, "diverging_iterates_tol": 1e20}


#: How a design that raised ended: a fragment of its message and the table's word for it.
_STOPS = (("diverge", "coefficients diverge"), ("WallTime", "wall-time cap"),
          ("Error_In_Step", "Error_In_Step_Computation"),
          ("an unstable beta", "unstable answer"))


def cell(problem, ipopt: dict) -> tuple[str, float]:
    t0 = time.perf_counter()
    try:
        r = design(problem, "ipopt-reduced", ipopt=ipopt)
    except OptdiscError as exc:
        text = str(exc)
        why = next((label for key, label in _STOPS if key in text), type(exc).__name__)
        return f"stopped: {why}", time.perf_counter() - t0
    wall = time.perf_counter() - t0
    gap = 1.0 - design_margin(problem) - r.simulator_spectral_radius
    where = "on the margin" if abs(gap) <= 1e-8 else f"inside (gap {gap:.2g})"
    state = "converged" if r.converged else "NOT converged"
    return f"{r.iterations} it, J {r.J:.8f}, {where}, {state}", wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="18, 25 and 35 Hz only")
    ap.add_argument("--cap", type=float, default=20.0, help="IPOPT wall-time cap per design (s)")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", LemmaWarning)
    rotor = load_plant("rotor", {})
    rates = (18, 25, 35) if args.quick else (18, 20, 22, 25, 28, 30, 35, 40, 45)
    print(f"## Rotor, free families (order 0), ipopt-reduced from the default start; second "
          f"phase mu_init = {SECOND_PHASE_MU:g} J(beta0), coefficients stopped at "
          f"{DIVERGING_BETA:g}; previous: IPOPT's mu_init 0.1, no stop; cap {args.cap:g} s")
    print("| fs (Hz) | steps | now | wall (s) | previous | wall (s) |")
    print("|---|---|---|---|---|---|")
    totals = [0.0, 0.0]
    for steps in (2, 3):
        for fs in rates:
            problem = make_problem(rotor, float(fs), family_for(steps, 0))
            now, t_now = cell(problem, {"max_wall_time": args.cap})
            old, t_old = cell(problem, {**PREVIOUS, "max_wall_time": args.cap})
            totals[0] += t_now
            totals[1] += t_old
            print(f"| {fs} | {steps} | {now} | {t_now:.2f} | {old} | {t_old:.2f} |", flush=True)
    print(f"\ntotal wall: now {totals[0]:.1f} s, previous {totals[1]:.1f} s "
          f"(ratio {totals[1] / totals[0]:.1f}); machine load after the run: "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
