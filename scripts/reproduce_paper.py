"""Reproduce the paper's Section IV:
``python scripts/reproduce_paper.py [--out DIR] [--solver S] [--check-solver S]``.

The same run as ``optdisc reproduce`` (same options), through the Python API; needs optdisc
installed (``pip install -e .``).
"""

import argparse
import sys

import optdisc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/reproduce", help="output folder (created)")
    ap.add_argument("--solver", default="paper", help="solver of the 30 and 25 Hz designs")
    ap.add_argument("--check-solver", default="ipopt-reduced", help="the second solver")
    args = ap.parse_args(argv)
    result = optdisc.reproduce(args.out, solver=args.solver, check_solver=args.check_solver,
                               progress=lambda msg: print(f"reproduce: {msg}", file=sys.stderr))
    print(f"wrote {args.out}/report.md, report.json and {len(result.figures)} figures "
          f"in {result.wall_s:.1f} s")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except optdisc.OptdiscError as exc:
        sys.exit(f"reproduce_paper: error: {exc}")
