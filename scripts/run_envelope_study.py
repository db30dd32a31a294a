"""The bundled envelope studies: the rotor over gross weight and rotor speed, the Aerosonde
over airspeed and altitude.

Runs ``studies/rotor_envelope.toml`` or ``studies/aerosonde_envelope.toml`` (the same as
``optdisc run rotor_envelope`` or ``optdisc run aerosonde_envelope``) on two worker processes
and prints, per frame rate and formula, the stable points and the sum and worst J over them.
The bundle (results.json, summary.md, summary.csv, heatmaps) goes to
``results/<study>_envelope`` or the folder given.

    python scripts/run_envelope_study.py [rotor|aerosonde] [OUT_DIR]
"""

import sys

import optdisc


def main(which="rotor", out_dir=None) -> int:
    study = optdisc.load_study(f"{which}_envelope")
    out_dir = out_dir or f"results/{which}_envelope"
    result = optdisc.run_study(study, out_dir, jobs=2)
    print(f"{len(result.records)} tasks in {result.wall_s:.1f} s; bundle in {out_dir}/")
    for r in result.records:
        if not r.ok:
            print(f"FAILED {r.id}: {r.error}")
            continue
        f = r.result
        total = "inf" if f["sum"] is None else f"{f['sum']:.6g}"
        worst = "inf" if f["max"] is None else f"{f['max']:.6g}"
        print(f"{r.settings['fs']:>5g} Hz  {f['label']:<16} stable at {f['stable_points']:>3}/"
              f"{f['n_points']}  sum J {total:>12}  max J {worst:>12}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
