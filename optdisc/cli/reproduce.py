"""``optdisc reproduce [--out DIR]``: the paper's Section IV end to end (figures and report)."""

from __future__ import annotations

import sys

from ..design import DEFAULT_SOLVER, PAPER_SOLVER
from ..study.bundle import stamp
from . import emit_json

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's rotor example: Figs. 2-5, J and beta against fs, report",
        description="Designs at 30 and 25 Hz against the paper's, AB2 stability, the 29% "
        "claim, the readings of the open modelling choices and the nonlinear time histories; "
        "writes PNG figures, report.md and report.json into the output folder.",
    )
    p.add_argument("--out", default="out/reproduce", metavar="DIR",
                   help="output folder (default out/reproduce; created)")
    p.add_argument("--solver", default=PAPER_SOLVER,
                   help=f"solver of the 30 and 25 Hz designs (default {PAPER_SOLVER}, the "
                   "paper's algorithm)")
    p.add_argument("--check-solver", default=DEFAULT_SOLVER,
                   help=f"second solver for the 30 and 25 Hz designs (default {DEFAULT_SOLVER})")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--beyond", action="store_true",
                   help="also sweep the open s-step families (s = 1..4, every order, "
                   "diagonal and full) for the section 'Beyond the paper' (minutes)")
    p.add_argument("--json", action="store_true", help="print the report's summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..design import SOLVERS
    from ..errors import ConfigError
    from ..outputs import check_output_dir
    from ..paper.reproduce import reproduce

    for opt, name in (("--solver", args.solver), ("--check-solver", args.check_solver)):
        if name not in SOLVERS:  # before the work
            raise ConfigError(f"{opt}: unknown solver {name!r}; known solvers: "
                              f"{', '.join(SOLVERS)}")
    check_output_dir(args.out, "--out")  # before the work
    progress = None if (args.quiet or args.json) else (
        lambda msg: print(f"reproduce: {msg}", file=sys.stderr, flush=True))
    result = reproduce(args.out, solver=args.solver, check_solver=args.check_solver,
                       progress=progress, beyond=args.beyond)
    if args.json:
        emit_json(stamp("reproduction", {**result.summary(), "out": args.out}))
        return 0
    print(f"wrote {args.out}/report.md, report.json and {len(result.figures)} figures "
          f"in {result.wall_s:.1f} s")
    return 0
