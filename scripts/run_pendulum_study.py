"""A study of the nonlinear pendulum, built in code rather than read from a file.

Shows the API behind ``studies/pendulum.toml``: load the study, change it with
``dataclasses.replace`` (here: only the paper's solver, to be quick), run it on the default
process pool, and read the result records.

    python scripts/run_pendulum_study.py [OUT_DIR]
"""

import dataclasses
import sys
from pathlib import Path

import optdisc

STUDY = Path(__file__).resolve().parent.parent / "studies" / "pendulum.toml"


def main(out_dir="results/pendulum") -> int:
    study = optdisc.load_study(STUDY)
    study = dataclasses.replace(
        study, design=dataclasses.replace(study.design, solvers=("paper",)))
    result = optdisc.run_study(study, out_dir, jobs=2)
    for r in result.records:
        if r.ok and r.kind == "design":
            beta = ", ".join(f"{name} {b:.4f}" for name, b in r.result["beta_by_state"].items())
            print(f"{r.id:<24} J = {r.result['J']:.4e}   beta: {beta}")
        elif r.ok:
            J = r.result["J"]
            print(f"{r.id:<24} J = {J:.4e}" if J is not None else f"{r.id:<24} unstable")
        else:
            print(f"{r.id:<24} FAILED: {r.error}")
    print(f"bundle: {out_dir}/summary.md")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
