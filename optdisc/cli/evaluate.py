"""``optdisc evaluate MODEL --fs HZ``: the fidelity J of a formula."""

from __future__ import annotations

import numpy as np

from ..fidelity import evaluate
from ..numerics.lyapunov import format_radius
from ..study.bundle import document, plant_parameters, read_design
from . import add_model_arguments, emit_json
from .envelope import add_envelope_arguments, grid_of
from .envelope import run_evaluate as run_envelope_evaluate
from .options import (
    add_environment_arguments,
    add_formula_arguments,
    jacobian_record,
    point_formula_from_args,
    print_jacobian_note,
)

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="fidelity J of a formula at a frame rate")
    add_model_arguments(p)
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    add_formula_arguments(p, design=True)
    add_environment_arguments(p)
    add_envelope_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    if not args.envelope and args.design:
        points = read_design(args.design).points  # an envelope design: its own grid
        args.envelope = grid_of(points)
    if args.envelope:
        return run_envelope_evaluate(args)
    pf = point_formula_from_args(args)
    problem, plant, beta = pf.problem, pf.plant, pf.beta
    fid = evaluate(problem, beta)
    jac = jacobian_record(problem, fid)
    B = problem.family.coefficients(beta, problem.n)
    if args.json:
        emit_json(document(
            "evaluation", {"formula": args.formula, "label": pf.label,
                           "coefficients": np.asarray(B, dtype=float),
                           "beta": [float(b) for b in beta],
                           "parameter_names": list(problem.parameter_names),
                           "state_names": list(problem.state_names), "fs": problem.fs,
                           **fid.record(), "augmented_size": problem.size, **jac},
            model=plant.name, parameters=plant_parameters(plant), environment=problem.env,
            family=problem.family))
        return 0
    print(f"model {plant.name}, fs = {problem.fs:g} Hz, {problem.steps}-step formula, "
          f"family {problem.family.name}" + (f" ({pf.label})" if pf.label else ""))
    print_jacobian_note(jac)
    names = problem.parameter_names
    w = max((len(s) for s in names), default=0)
    for name, b in zip(names, beta):
        print(f"  beta[{name:<{w}}] = {b:.6g}")
    for j, Bj in enumerate(B):
        print(f"  B{j} = {np.array2string(np.asarray(Bj), precision=6)}")
    print(f"spectral radius of Phi_bar: {format_radius(fid.spectral_radius)}"
          f" ({'stable' if fid.stable else 'UNSTABLE'}); of the simulator block: "
          f"{format_radius(fid.simulator_spectral_radius)} (the formula's own margin)")
    if fid.stable:
        lin = ("" if fid.J_linearization_error is None else
               f", from the linearization {fid.J_linearization_error:.1e}")
        print(f"J     = {fid.J:.6e}   (alpha = {problem.env.alpha:g}; estimated error "
              f"{fid.J_error_bound:.1e}{lin})")
        print(f"e_ss2 = {fid.e_ss2:.6e}   (mean-squared steady-state error)")
        print(f"e_t2  = {fid.e_t2:.6e}   (integral squared transient error)")
    else:
        print("J is infinite: the simulation error grows without bound")
    return 0
