"""The rotor study of the paper: 12 frame rates, one- and two-step formulas, three solvers.

Reads ``studies/rotor.toml``, runs it on two worker processes and prints, per frame rate, the
fidelity J of the best optimized two-step formula beside AB2. The bundle (results.json,
summary.md, summary.csv, plots) goes to ``results/rotor`` (or the folder given as argument).

    python scripts/run_rotor_study.py [OUT_DIR]
"""

import sys
from pathlib import Path

import optdisc

STUDY = Path(__file__).resolve().parent.parent / "studies" / "rotor.toml"


def main(out_dir="results/rotor") -> int:
    study = optdisc.load_study(STUDY)
    result = optdisc.run_study(study, out_dir, jobs=2)
    print(f"{len(result.records)} tasks in {result.wall_s:.1f} s; bundle in {out_dir}/")
    print(f"{'fs (Hz)':>8} {'best two-step J':>16} {'solver':>14} {'AB2 J':>12}")
    for fs in study.design.rates:
        label = f"fs{fs:g}"
        designs = [r for r in result.records if r.ok and r.kind == "design"
                   and r.settings["fs"] == fs and r.settings["steps"] == 2]
        best = min(designs, key=lambda r: r.result["J"], default=None)
        ab2 = result.record(f"{label}-ab2")
        ab2_J = ab2.result["J"] if ab2.ok else None
        print(f"{fs:>8g} {best.result['J'] if best else float('nan'):>16.6g} "
              f"{best.settings['solver'] if best else '-':>14} "
              f"{'unstable' if ab2_J is None else format(ab2_J, '.6g'):>12}")
    for r in result.failed:
        print(f"FAILED {r.id}: {r.error}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
