"""``optdisc codegen MODEL --fs HZ``: C99 source and header of one real-time frame."""

from __future__ import annotations

from ..codegen import generate_c
from ..outputs import check_output_dir
from . import add_model_arguments, emit_json
from .options import add_frame_formula_arguments, frame_formula_from_args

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
    add_frame_formula_arguments(p)
    p.add_argument("--prefix", default=None,
                   help="C symbol prefix (default: the model name)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the two files")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_dir(args.out, "--out")
    ff = frame_formula_from_args(args)
    plant, fs, steps, beta, label = ff.plant, ff.fs, ff.steps, ff.beta, ff.label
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
