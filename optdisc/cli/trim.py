"""``optdisc trim MODEL``: operating point and exact linearization of a model."""

from __future__ import annotations

import numpy as np

from ..model.loading import load_plant
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json, parse_sets

__all__ = ["register", "trim_report"]


def register(sub) -> None:
    p = sub.add_parser("trim", help="trim a model and print its exact linearization")
    add_model_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def trim_report(model: str, overrides) -> dict:
    """Trim and linearize ``model``; the dict printed by ``optdisc trim --json``."""
    plant = load_plant(model, overrides)
    op = plant.trim()
    lin = plant.linearize(op)
    ev = lin.eigenvalues
    return document("trim", {
        "description": plant.description,
        "state_names": list(plant.state_names),
        "input_names": list(plant.input_names),
        "output_names": list(plant.output_names),
        "parameter_info": {k: {"unit": q.unit, "description": q.description}
                           for k, q in plant.parameters.items()},
        "x0": op.x0,
        "u0": op.u0,
        "y0": op.y0,
        "trim_residual": op.residual,
        "trim_free": list(op.free),
        "A": lin.A,
        "B": lin.B,
        "C": lin.C,
        "D": lin.D,
        "jacobian_method": lin.method,
        "jacobian_error_estimate": lin.error_estimate,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
        "stable": lin.is_stable,
    }, model=plant.name, parameters=plant_parameters(plant))


def _table(title, names, values, unit_of=None):
    lines = [title]
    width = max(len(n) for n in names)
    for n, v in zip(names, values):
        lines.append(f"  {n:<{width}}  {v: .10g}")
    return "\n".join(lines)


def _matrix(name, M, rows, cols):
    lines = [f"{name} ="]
    cw = max(12, *(len(c) + 1 for c in cols))
    rw = max(len(r) for r in rows)
    lines.append(" " * (rw + 2) + "".join(f"{c:>{cw}}" for c in cols))
    for r, row in zip(rows, np.atleast_2d(M)):
        lines.append(f"  {r:<{rw}}" + "".join(f"{v:>{cw}.5g}" for v in row))
    return "\n".join(lines)


def run(args) -> int:
    rep = trim_report(args.model, parse_sets(args.sets))
    if args.json:
        emit_json(rep)
        return 0
    print(f"model: {rep['model']}")
    if rep["parameters"]:
        print("parameters:")
        for k, value in rep["parameters"].items():
            q = rep["parameter_info"][k]
            unit = f" [{q['unit']}]" if q["unit"] else ""
            print(f"  {k} = {value}{unit}  {q['description']}")
    print(f"trim residual: {rep['trim_residual']:.3e} (free: {', '.join(rep['trim_free'])})")
    print(_table("operating point, states:", rep["state_names"], rep["x0"]))
    print(_table("operating point, inputs:", rep["input_names"], rep["u0"]))
    s, i, o = rep["state_names"], rep["input_names"], rep["output_names"]
    print(_matrix("A", rep["A"], s, s))
    print(_matrix("B", rep["B"], s, i))
    print(_matrix("C", rep["C"], o, s))
    print(_matrix("D", rep["D"], o, i))
    if rep["jacobian_method"] != "exact":
        print(f"A, B, C, D by {rep['jacobian_method']} (estimated largest error of an entry "
              f"{rep['jacobian_error_estimate']:.1e})")
    print("eigenvalues of A:")
    for re, im in rep["eigenvalues"]:
        wn = np.hypot(re, im)
        zeta = -re / wn if wn > 0 else float("nan")
        print(f"  {re: .6g} {im:+.6g}j   |s| = {wn:.5g} rad/s   damping = {zeta:.4g}")
    print("asymptotically stable" if rep["stable"] else "NOT asymptotically stable")
    return 0
