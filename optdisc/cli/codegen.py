"""``optdisc codegen MODEL --fs HZ``: C99 source and header of one real-time frame."""

from __future__ import annotations

from pathlib import Path

from ..bundle import find_design
from ..codegen import generate_c
from ..errors import ConfigError
from ..formulas import FORMULAS, check_steps, get_family, get_formula, step_choices
from ..loading import load_plant
from ..outputs import check_output_dir
from ..problem import check_fs
from . import add_model_arguments, emit_json, parse_sets
from .options import parse_float_list

__all__ = ["register"]


def register(sub) -> None:
    p = sub.add_parser(
        "codegen", help="write C99 code for one real-time frame of a formula",
        description="Write MODEL_frame.c and MODEL_frame.h: the nonlinear right-hand side "
        "(CasADi code generation) and the frame update of the chosen formula, with an init "
        "function from the trim point. Refuses a formula that is unstable on the linearized "
        "model at that frame rate.",
    )
    add_model_arguments(p)
    p.add_argument("--fs", type=float, default=None,
                   help="frame rate in Hz (required unless --design gives it)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--formula", help=f"named formula: {', '.join(FORMULAS)}")
    g.add_argument("--beta", help="coefficients, one per state in the model's state order")
    g.add_argument("--design", metavar="RESULTS.json#ID",
                   help="a design of a study bundle, e.g. results/rotor/results.json#"
                   "fs30-two-step-paper")
    p.add_argument("--steps", type=int, choices=step_choices(), default=None,
                   help="one- or two-step formula (default: the formula's or the design's, "
                   "else 2)")
    p.add_argument("--prefix", default=None,
                   help="C symbol prefix (default: the model name)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the two files")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _check_same(name, given, stored, ref):
    if given is not None and given != stored:
        raise ConfigError(f"{name} {given:g} contradicts the design {ref} ({name} {stored:g}); "
                          f"leave {name} out")


def run(args) -> int:
    check_output_dir(args.out, "--out")
    overrides = parse_sets(args.sets)
    if args.design:
        entry, data = find_design(args.design)
        s = entry["settings"]
        study_model = data["study"]["settings"]["model"]
        ref = s.get("model", study_model.get("ref"))
        if args.model != ref and Path(args.model).resolve() != Path(ref).resolve():
            raise ConfigError(f"the design {args.design} was made for model {ref!r}, not "
                              f"{args.model!r}")
        _check_same("--fs", args.fs, s["fs"], args.design)
        _check_same("--steps", args.steps, s["steps"], args.design)
        # the design's own parameter overrides, then any --set on top
        overrides = {**s.get("parameters", study_model.get("parameters", {})), **overrides}
        fs, steps = float(s["fs"]), int(s["steps"])
        beta = entry["result"]["beta"]
        label = f"{args.design.rpartition('/')[2]} ({entry['kind']})"
    else:
        if args.fs is None:
            raise ConfigError("--fs is required (unless --design gives it)")
        fs = check_fs(args.fs)
        if args.formula:
            f = get_formula(args.formula)
            if args.steps is not None and args.steps != f.steps:
                raise ConfigError(f"formula {f.name!r} is a {f.steps}-step formula; --steps "
                                  f"{args.steps} contradicts it")
            steps, beta, label = get_family(f.family), None, f.name
        else:
            steps = check_steps(args.steps if args.steps is not None else 2)
            beta, label = parse_float_list(args.beta, "--beta"), f"beta = {args.beta}"
    plant = load_plant(args.model, overrides)
    if beta is None:
        beta = get_formula(args.formula).beta_vector(plant.n)
    gen = generate_c(plant, fs, beta, steps, args.out, formula=label, prefix=args.prefix)
    if args.json:
        emit_json(gen.as_dict())
        return 0
    print(f"wrote {gen.source} and {gen.header}")
    print(f"  {plant.name}: {gen.steps}-step formula ({label}) at fs = {fs:g} Hz, linearized "
          f"spectral radius {gen.spectral_radius:.6f}")
    print(f"  compile: cc -std=c99 -O2 -c {gen.source}   (link with -lm); "
          f"API: {gen.prefix}_frame_init, {gen.prefix}_frame_step")
    return 0
