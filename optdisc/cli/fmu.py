"""``optdisc fmu MODEL --out NAME.fmu``: FMI 2.0 FMUs of the frame (Co-Simulation), of the plant
(Model Exchange), of both, and real-time FMUs of a Model Exchange FMU plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..export.fmu import build_fmu, check_fmu_path, fmi_headers_dir
from ..export.fmu_me import INTERFACES, build_me_fmu
from ..export.fmu_rt import build_rt_fmu
from ..families.registry import get_family
from ..model.fmi import is_fmu_reference, parse_fmu_reference, read_fmu
from ..model.loading import load_plant
from ..model.parametric import load_parametric_equations
from ..problem.environment import Environment
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json, parse_sets
from .options import (
    add_frame_formula_arguments,
    design_entry_from_args,
    frame_formula_from_args,
    given_formula_from_args,
)

__all__ = ["register"]

_FORMULA_FLAGS = (("--fs", "fs"), ("--formula", "formula"), ("--beta", "beta"),
                  ("--coefficients", "coefficients"), ("--design", "design"),
                  ("--steps", "steps"), ("--order", "order"), ("--structure", "structure"))


def register(sub) -> None:
    p = sub.add_parser(
        "fmu", help="write an FMI 2.0 FMU: the frame (Co-Simulation), the plant (Model "
        "Exchange) or both; or a real-time FMU of a plant FMU",
        description="Write NAME.fmu. --interface cs (default): a Co-Simulation FMU whose every "
        "communication step of 1/fs runs one real-time frame of the formula on the nonlinear "
        "model (the C of 'optdisc codegen' plus FMI glue); refuses a formula that is unstable "
        "on the linearized model at that frame rate, naming the simulator spectral radius. "
        "--interface me: a Model Exchange FMU of the plant itself (states, derivatives, "
        "outputs, parameters, exact directional derivatives), no formula. --interface both: "
        "one FMU with both. MODEL a Model Exchange FMU (PLANT.fmu): a Co-Simulation FMU that "
        "contains it and steps its equations with the formula. Each has modelDescription.xml, "
        "sources/ and, when a C compiler is present, binaries/linux64/.",
    )
    add_model_arguments(p)
    p.add_argument("--interface", choices=INTERFACES, default="cs",
                   help="cs: the formula's frame as Co-Simulation (default; needs a formula); "
                   "me: the plant as Model Exchange (no formula); both: one FMU with both")
    add_frame_formula_arguments(p, required=False)
    p.add_argument("--out", required=True, metavar="NAME.fmu", help="the FMU file to write")
    p.add_argument("--source-only", action="store_true",
                   help="do not compile binaries/linux64 (a source FMU)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _given(args) -> list[str]:
    return [flag for flag, key in _FORMULA_FLAGS if getattr(args, key, None) is not None]


def _check_options(args) -> None:
    """The interface and the formula options agree (before anything is loaded)."""
    given = _given(args)
    formula = [f for f in given if f in ("--formula", "--beta", "--coefficients", "--design")]
    is_fmu = is_fmu_reference(args.model)
    if args.interface == "me":
        if given:
            raise ConfigError(
                f"--interface me writes the plant alone (Model Exchange: the importing tool "
                f"integrates it), so {', '.join(given)} (a formula for the real-time frame) "
                "has no meaning there; drop it, or use --interface both for one FMU with the "
                "plant and the frame")
        if is_fmu:
            raise ConfigError(f"{args.model} is an FMU already; --interface me exports a "
                              "CasADi model (a bundled name, a .py file or module:factory)")
    elif not formula:
        raise ConfigError(
            f"--interface {args.interface} needs the formula of the real-time frame: "
            "--formula NAME, --beta B1,..., --coefficients B0;B1;... (each with --fs) or "
            "--design FILE" + ("" if args.interface == "both" or is_fmu else
                               "; or --interface me for the plant alone"))
    if is_fmu and args.interface == "both":
        raise ConfigError(f"{args.model} is an FMU: a real-time FMU of it is Co-Simulation "
                          "only (leave --interface out)")


def _plant_fmu_formula(args, plant_fmu):
    """The formula for the real-time FMU of ``plant_fmu`` (an FmuDescription): fs, family,
    beta, label, J and environment; a --design must be for the FMU's model (its name or its
    path) and have its number of states."""
    state_names = [v.name for v in plant_fmu.states]
    n = len(state_names)
    if args.design:
        d = design_entry_from_args(args, also=(plant_fmu.model_name, str(plant_fmu.path)))
        fs, family, beta, label, J, env = d.fs, d.family, d.beta, d.label, d.J, d.environment
    else:
        g = given_formula_from_args(args, n)
        fs, family, beta, label, J, env = g.fs, g.family, g.beta, g.label, None, None
    beta = np.asarray(beta, dtype=float)
    want = len(family.parameter_names(state_names))
    if beta.size != want:
        raise ConfigError(
            f"the formula {label} has {beta.size} coefficients; the {family.name} family on "
            f"the {n} continuous states of {plant_fmu.path} ({', '.join(state_names)}) has "
            f"{want}: it was designed for a model with another number of states")
    return fs, family, beta, label, J, env


def run(args) -> int:
    _check_options(args)
    check_fmu_path(args.out)  # before anything is computed
    fmi_headers_dir()
    compiler = False if args.source_only else None
    if is_fmu_reference(args.model):
        plant_fmu = read_fmu(parse_fmu_reference(args.model)[0])
        fs, family, beta, label, J, env = _plant_fmu_formula(args, plant_fmu)
        plant = load_plant(args.model, parse_sets(args.sets))
        res = build_rt_fmu(plant, plant_fmu, fs, beta, family, args.out, formula=label, J=J,
                           environment=env, compiler=compiler)
        return _report_frame(args, res, plant, fs, family, label, env,
                             f" around the Model Exchange FMU {Path(args.model).name}")
    if args.interface == "me":
        sets = parse_sets(args.sets)
        plant = load_plant(args.model, sets)
        plant.check_nonlinear("optdisc fmu --interface me")
        plant.check_expressions("optdisc fmu --interface me")
        res = build_me_fmu(plant, args.out, compiler=compiler,
                           equations=load_parametric_equations(args.model, sets))
        if args.json:
            return _emit_json(res, plant)
        print(f"wrote {res.path} (FMI 2.0 Model Exchange, model identifier "
              f"{res.model_identifier}, GUID {res.guid})")
        print(f"  {plant.name}: {plant.n} continuous states, {plant.m} inputs, {plant.p} "
              f"outputs, {len(res.parameters)} parameters ({len(res.tunable)} settable before "
              "initialization, the others compiled), exact directional derivatives")
        return _print_binary(res)
    ff = frame_formula_from_args(args)
    ff.plant.check_nonlinear("optdisc fmu")
    ff.plant.check_expressions("optdisc fmu")
    plant, fs, steps, beta, label, J, env = (ff.plant, ff.fs, ff.steps, ff.beta, ff.label, ff.J,
                                             ff.environment)
    if args.interface == "both":
        res = build_me_fmu(plant, args.out, fs=fs, beta=beta, steps=steps, formula=label, J=J,
                           environment=env, compiler=compiler)
        if args.json:
            return _emit_json(res, plant, env, steps)
        cs = res.cosimulation
        print(f"wrote {res.path} (FMI 2.0 Model Exchange and Co-Simulation, model identifier "
              f"{res.model_identifier}, GUID {res.guid})")
        print(f"  Model Exchange: {plant.name}, {plant.n} continuous states, exact directional "
              "derivatives")
        print(f"  Co-Simulation: {cs['family']} formula {label} at fs = {fs:g} Hz "
              f"(communication step {1.0 / fs:.9g} s), J = {cs['J']:.6g}, spectral radius "
              f"{cs['spectral_radius']:.6f}, simulator spectral radius "
              f"{cs['simulator_spectral_radius']:.6f}")
        return _print_binary(res)
    res = build_fmu(plant, fs, beta, steps, args.out, formula=label, J=J, environment=env,
                    compiler=compiler)
    return _report_frame(args, res, plant, fs, steps, label, env, "")


def _emit_json(res, plant, env=None, steps=None) -> int:
    """Print the ``fmu`` document of ``res``; with a formula (``steps`` its family) its
    environment and family too."""
    formula = {} if steps is None else {
        "environment": env if env is not None else Environment(), "family": get_family(steps)}
    emit_json(document("fmu", res.as_dict(), model=plant.name,
                       parameters=plant_parameters(plant), **formula))
    return 0


def _print_binary(res) -> int:
    """The last lines of a report: the binary's note and the model names renamed."""
    print(f"  {res.binary_note}")
    for old, new in res.renamed.items():
        print(f"  model name {old!r} is the FMI name {new!r}")
    return 0


def _report_frame(args, res, plant, fs, steps, label, env, around: str) -> int:
    if args.json:
        return _emit_json(res, plant, env, steps)
    print(f"wrote {res.path} (FMI 2.0 Co-Simulation{around}, model identifier "
          f"{res.model_identifier}, GUID {res.guid})")
    print(f"  {plant.name}: {res.family} formula {label} at fs = {fs:g} Hz "
          f"(communication step {1.0 / fs:.9g} s), J = {res.J:.6g}, spectral radius "
          f"{res.spectral_radius:.6f}, simulator spectral radius "
          f"{res.simulator_spectral_radius:.6f}")
    return _print_binary(res)
