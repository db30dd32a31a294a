"""The two-mass drive study on a Dask cluster (a local one here; give a scheduler address to
use a real one), then C code for the best two-step design at 2 kHz.

    python scripts/run_two_mass_study.py [OUT_DIR] [SCHEDULER_ADDRESS]

Needs ``dask[distributed]`` (``pip install -e .[dev]``).
"""

import sys
from pathlib import Path

from distributed import Client, LocalCluster

import optdisc

STUDY = Path(__file__).resolve().parent.parent / "studies" / "two_mass.toml"


def main(out_dir="results/two_mass", scheduler=None) -> int:
    study = optdisc.load_study(STUDY)
    cluster = None if scheduler else LocalCluster(n_workers=2, threads_per_worker=1)
    with Client(scheduler or cluster) as client:
        result = optdisc.run_study(study, out_dir, executor=client.get_executor())
    if cluster is not None:
        cluster.close()
    print(f"{len(result.records)} tasks in {result.wall_s:.1f} s, {len(result.failed)} failed; "
          f"bundle in {out_dir}/")
    designs = [r for r in result.records if r.ok and r.kind == "design"
               and r.settings["fs"] == 2000 and r.settings["steps"] == 2]
    if designs:
        best = min(designs, key=lambda r: r.result["J"])
        plant = optdisc.load_plant(study.model.ref, study.model.parameters)
        code = optdisc.generate_c(plant, 2000, best.result["beta"], 2, Path(out_dir) / "c",
                          formula=best.id)
        print(f"C frame of {best.id} (J = {best.result['J']:.4e}): {code.source}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
