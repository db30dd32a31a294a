"""``optdisc fmu MODEL --fs HZ --out NAME.fmu``: an FMI 2.0 Co-Simulation FMU of the frame."""

from __future__ import annotations

from pathlib import Path

from ..bundle import find_design
from ..environment import Environment
from ..errors import ConfigError
from ..fmu import build_fmu, check_fmu_path, fmi_headers_dir
from ..formulas import check_steps, get_formula
from ..loading import load_plant
from ..problem import check_fs
from . import add_model_arguments, emit_json, parse_sets
from .options import parse_float_list

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser(
        "fmu", help="write an FMI 2.0 Co-Simulation FMU that runs the plant with a formula",
        description="Write NAME.fmu: an FMI 2.0 Co-Simulation FMU whose every communication "
        "step of 1/fs runs one real-time frame of the formula on the nonlinear model (the C "
        "of 'optdisc codegen' plus FMI glue), with modelDescription.xml, sources/ and, when a "
        "C compiler is present, binaries/linux64/. Refuses a formula that is unstable on the "
        "linearized model at that frame rate, naming the simulator spectral radius.",
    )
    add_model_arguments(p)
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--formula", help="named formula (euler, ab2, ...)")
    g.add_argument("--beta", "--coefficients", dest="beta",
                   help="coefficients, one per state in the model's state order")
    g.add_argument("--design", metavar="RESULTS.json#ID",
                   help="a design of a study bundle, e.g. results/rotor/results.json#"
                   "fs30-two-step-paper")
    p.add_argument("--steps", type=int, choices=(1, 2), default=None,
                   help="one- or two-step formula (default: the formula's or the design's, "
                   "else 2)")
    p.add_argument("--out", required=True, metavar="NAME.fmu", help="the FMU file to write")
    p.add_argument("--source-only", action="store_true",
                   help="do not compile binaries/linux64 (a source FMU)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _check_same(name, given, stored, ref):
    if given is not None and given != stored:
        raise ConfigError(f"{name} {given:g} contradicts the design {ref} ({name} {stored:g}); "
                          f"leave {name} out")


def _design(args, sets):
    """``(plant, fs, steps, beta, label, J, environment)`` of ``--design``; refuses another
    model and ``--set`` values other than the design's."""
    entry, data = find_design(args.design)
    s = entry["settings"]
    study_model = data["study"]["settings"]["model"]
    ref = s.get("model", study_model.get("ref"))
    if args.model != ref and Path(args.model).resolve() != Path(str(ref)).resolve():
        raise ConfigError(f"the design {args.design} was made for model {ref!r}, not "
                          f"{args.model!r}")
    _check_same("--fs", args.fs, s["fs"], args.design)
    _check_same("--steps", args.steps, s["steps"], args.design)
    design_params = dict(s.get("parameters", study_model.get("parameters", {})))
    plant = load_plant(args.model, design_params)
    if sets:
        wanted = load_plant(args.model, {**design_params, **sets})
        for k, q in wanted.parameters.items():
            made = plant.parameters[k].value
            if q.value != made:
                raise ConfigError(
                    f"the design {args.design} was made with {k} = {made!r}, not --set "
                    f"{k}={sets.get(k, q.value)}; drop the --set or design for that value")
    label = f"{args.design.rpartition('/')[2]} ({entry['kind']})"
    result = entry["result"]
    env = Environment(**s.get("environment", {}))
    return (plant, float(s["fs"]), int(s["steps"]), result["beta"], label, result.get("J"),
            env)


def run(args) -> int:
    sets = parse_sets(args.sets)
    check_fmu_path(args.out)  # before anything is computed
    fmi_headers_dir()
    J, env = None, None
    if args.design:
        plant, fs, steps, beta, label, J, env = _design(args, sets)
    else:
        if args.fs is None:
            raise ConfigError("--fs is required (unless --design gives it)")
        fs = check_fs(args.fs)
        if args.formula:
            f = get_formula(args.formula)
            if args.steps is not None and args.steps != f.steps:
                raise ConfigError(f"formula {f.name!r} is a {f.steps}-step formula; --steps "
                                  f"{args.steps} contradicts it")
            steps, label = f.steps, f.name
        else:
            steps = check_steps(args.steps if args.steps is not None else 2)
            label = f"beta = {args.beta}"
            beta = parse_float_list(args.beta, "--beta")
        plant = load_plant(args.model, sets)
        if args.formula:
            beta = get_formula(args.formula).beta_vector(plant.n)
    res = build_fmu(plant, fs, beta, steps, args.out, formula=label, J=J, environment=env,
                    compiler=False if args.source_only else None)
    if args.json:
        emit_json(res.as_dict())
        return 0
    print(f"wrote {res.path} (FMI 2.0 Co-Simulation, model identifier "
          f"{res.model_identifier}, GUID {res.guid})")
    print(f"  {plant.name}: {res.family} formula {label} at fs = {fs:g} Hz "
          f"(communication step {1.0 / fs:.9g} s), J = {res.J:.6g}, spectral radius "
          f"{res.spectral_radius:.6f}, simulator spectral radius "
          f"{res.simulator_spectral_radius:.6f}")
    print(f"  {res.binary_note}")
    for old, new in res.renamed.items():
        print(f"  model name {old!r} is the FMI name {new!r}")
    return 0
