"""``optdisc fmu MODEL --fs HZ --out NAME.fmu``: an FMI 2.0 Co-Simulation FMU of the frame."""

from __future__ import annotations

from ..export.fmu import build_fmu, check_fmu_path, fmi_headers_dir
from ..families.registry import get_family
from ..problem.environment import Environment
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json
from .options import add_frame_formula_arguments, frame_formula_from_args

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
    add_frame_formula_arguments(p)
    p.add_argument("--out", required=True, metavar="NAME.fmu", help="the FMU file to write")
    p.add_argument("--source-only", action="store_true",
                   help="do not compile binaries/linux64 (a source FMU)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    check_fmu_path(args.out)  # before anything is computed
    fmi_headers_dir()
    ff = frame_formula_from_args(args)
    ff.plant.check_nonlinear("optdisc fmu")
    plant, fs, steps, beta, label, J, env = (ff.plant, ff.fs, ff.steps, ff.beta, ff.label, ff.J,
                                             ff.environment)
    res = build_fmu(plant, fs, beta, steps, args.out, formula=label, J=J, environment=env,
                    compiler=False if args.source_only else None)
    if args.json:
        emit_json(document("fmu", res.as_dict(), model=plant.name,
                           parameters=plant_parameters(plant),
                           environment=env if env is not None else Environment(),
                           family=get_family(steps)))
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
