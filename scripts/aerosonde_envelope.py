"""Print the Aerosonde's trims and longitudinal modes over its documented envelope.

    python scripts/aerosonde_envelope.py [--va 20:35:7] [--h 0:3000:4] [--json]

For every grid point of airspeed ``Va`` and altitude ``h`` (``LO:HI:N``, linearly spaced):
the trim angle of attack, elevator and throttle, and the two complex pairs of the
linearization, the short period (the faster) and the phugoid, with natural frequency
``|s|`` [rad/s] and damping ratio ``-Re(s)/|s|``; then the range of each over the grid. A point
with an eigenvalue of real part >= 0, modes that are not two complex pairs, or no trim, is
flagged.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

import optdisc


def _grid(text: str) -> np.ndarray:
    lo, hi, n = text.split(":")
    return np.linspace(float(lo), float(hi), int(n))


def modes(eigenvalues) -> dict:
    """``{"short_period": s, "phugoid": s}`` (upper-half-plane eigenvalues, the faster pair
    first), or ``{}`` when the four eigenvalues are not two complex pairs."""
    upper = sorted((s for s in eigenvalues if s.imag > 0), key=abs, reverse=True)
    if len(upper) != 2:
        return {}
    return {"short_period": upper[0], "phugoid": upper[1]}


def scan(vas, hs) -> list[dict]:
    rows = []
    for va in vas:
        for h in hs:
            plant = optdisc.load_plant("aerosonde", {"Va": float(va), "h": float(h)})
            try:
                op = plant.trim()
            except optdisc.TrimError as exc:
                rows.append({"Va": float(va), "h": float(h), "trim_error": str(exc),
                             "stable": False, "two_pairs": False, "eigenvalues": []})
                continue
            ev = plant.linearize(op).eigenvalues
            m = modes(ev)
            rows.append({
                "Va": float(va), "h": float(h),
                "alpha_deg": math.degrees(math.atan2(op.x0[1], op.x0[0])),
                "delta_e_deg": math.degrees(op.u0[0]), "delta_t": float(op.u0[1]),
                "residual": op.residual,
                "eigenvalues": [complex(s) for s in ev],
                "stable": bool(np.all(ev.real < 0)),
                **{f"{k}_omega": abs(s) for k, s in m.items()},
                **{f"{k}_zeta": -s.real / abs(s) for k, s in m.items()},
                "two_pairs": bool(m),
            })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--va", default="20:35:7", help="airspeed grid LO:HI:N [m/s]")
    ap.add_argument("--h", default="0:3000:4", help="altitude grid LO:HI:N [m]")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = scan(_grid(args.va), _grid(args.h))
    if args.json:
        print(json.dumps(optdisc.jsonable({"points": rows}), indent=2))
        return 0
    print(f"{'Va':>5} {'h':>6} {'alpha':>6} {'d_e':>6} {'d_t':>6}  {'short period s':>18} "
          f"{'w_sp':>6} {'z_sp':>5}  {'phugoid s':>18} {'w_ph':>6} {'z_ph':>5}")
    for r in rows:
        sp = [s for s in r["eigenvalues"] if s.imag > 0]
        sp = sorted(sp, key=abs, reverse=True)
        flag = "" if r["stable"] and r["two_pairs"] else "   <-- " + (
            "UNSTABLE" if not r["stable"] else "not two pairs")
        if "trim_error" in r:
            print(f"{r['Va']:5.1f} {r['h']:6.0f} no trim: {r['trim_error']}")
        elif r["two_pairs"]:
            print(f"{r['Va']:5.1f} {r['h']:6.0f} {r['alpha_deg']:6.2f} {r['delta_e_deg']:6.2f} "
                  f"{r['delta_t']:6.3f}  {sp[0].real:8.4f}{sp[0].imag:+9.4f}j "
                  f"{r['short_period_omega']:6.3f} {r['short_period_zeta']:5.3f}  "
                  f"{sp[1].real:8.4f}{sp[1].imag:+9.4f}j {r['phugoid_omega']:6.3f} "
                  f"{r['phugoid_zeta']:5.3f}{flag}")
        else:
            print(f"{r['Va']:5.1f} {r['h']:6.0f} eigenvalues {r['eigenvalues']}{flag}")
    ok = [r for r in rows if r["two_pairs"]]
    for key, what in () if not ok else (("short_period_omega", "short-period |s| [rad/s]"),
                      ("short_period_zeta", "short-period damping ratio"),
                      ("phugoid_omega", "phugoid |s| [rad/s]"),
                      ("phugoid_zeta", "phugoid damping ratio")):
        v = [r[key] for r in ok]
        print(f"{what}: {min(v):.4g} .. {max(v):.4g} (ratio {max(v) / min(v):.3g})")
    worst = max((max(s.real for s in r["eigenvalues"]) for r in rows if r["eigenvalues"]),
                default=float("nan"))
    print(f"all {len(rows)} points stable: {all(r['stable'] for r in rows)}; largest real part "
          f"{worst:.4g} 1/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
