"""Command-line interface: ``optdisc SUBCOMMAND ...`` (also ``python -m optdisc``)."""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from dataclasses import replace

from .._version import __version__
from ..errors import ConfigError, OptdiscError
from ..model.fmi import (
    JACOBIANS,
    fmu_reference,
    is_fmu_reference,
    parse_fmu_reference,
    parse_trim_fix,
)
from ..serialize import emit_json

__all__ = ["main", "COMMANDS", "add_model_arguments", "model_reference", "parse_sets",
           "emit_json"]

#: Subcommand modules in ``optdisc.cli``; each defines ``register(subparsers)`` which adds a
#: parser whose ``func(args) -> int`` runs the command.
COMMANDS = ("trim", "evaluate", "design", "compare", "simulate", "reproduce", "run", "codegen",
            "fmu", "map")


def add_model_arguments(parser: argparse.ArgumentParser, *, fmu: bool = True) -> None:
    """The ``MODEL`` positional argument, ``--set NAME=VALUE`` overrides and, with ``fmu``, the
    options of FMU plants (``--inputs``, ``--outputs``, ``--trim-free``, ``--trim-fix``,
    ``--fmu-jacobian``), which :func:`main` folds into the model reference (a command that
    cannot take an FMU plant leaves them out)."""
    parser.add_argument(
        "model", metavar="MODEL",
        help="a bundled model (e.g. rotor or optdisc.models.rotor), a path to a .py file, "
        "package.module:factory (looked up in the current directory first), an FMI 2.0 Model "
        "Exchange FMU (plant.fmu) or a linear model file (ss.json, ss.npz: A, B, C, D)",
    )
    parser.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
        help="override a model parameter (repeatable; of an FMU: a real parameter)",
    )
    if not fmu:
        return
    group = parser.add_argument_group("FMU plants (MODEL ending in .fmu)")
    group.add_argument("--inputs", dest="fmu_inputs", default=None, metavar="NAME,...",
                       help="the FMU inputs the plant has (default all; the others are held at "
                       "their start values)")
    group.add_argument("--outputs", dest="fmu_outputs", default=None, metavar="NAME,...",
                       help="the FMU outputs the plant has (default all)")
    group.add_argument("--trim-free", dest="fmu_trim_free", default=None, metavar="NAME,...",
                       help="inputs the trim solves for (default none: every input at its start "
                       "value)")
    group.add_argument("--trim-fix", dest="fmu_trim_fix", action="append", default=[],
                       metavar="NAME=VALUE",
                       help="a state, input or output the trim holds at VALUE (repeatable)")
    group.add_argument("--fmu-jacobian", choices=JACOBIANS, default="auto",
                       help="A, B, C, D from the FMU's directional derivatives ('directional'), "
                       "by central differences ('differences'), or the first where the FMU "
                       "provides it ('auto', default)")


def model_reference(args) -> str:
    """``args.model`` with the FMU options of :func:`add_model_arguments` folded in (the
    reference :func:`optdisc.load_plant` reads).

    Raises
    ------
    ConfigError
        An FMU option is given for a model that is not an FMU.
    """
    given = [flag for flag, value in (("--inputs", args.fmu_inputs),
                                      ("--outputs", args.fmu_outputs),
                                      ("--trim-free", args.fmu_trim_free),
                                      ("--trim-fix", args.fmu_trim_fix),
                                      ("--fmu-jacobian", args.fmu_jacobian != "auto"))
             if value]
    if not given:
        return args.model
    if not is_fmu_reference(args.model):
        raise ConfigError(f"{', '.join(given)} apply to FMU plants (a MODEL ending in .fmu), "
                          f"not to {args.model!r}")
    path, selection = parse_fmu_reference(args.model)

    def names(text):
        return None if text is None else tuple(n.strip() for n in text.split(",") if n.strip())

    selection = replace(
        selection,
        inputs=names(args.fmu_inputs) if args.fmu_inputs is not None else selection.inputs,
        outputs=names(args.fmu_outputs) if args.fmu_outputs is not None else selection.outputs,
        trim_free=names(args.fmu_trim_free) or selection.trim_free,
        trim_fix=parse_trim_fix(args.fmu_trim_fix) or selection.trim_fix,
        jacobian=args.fmu_jacobian if args.fmu_jacobian != "auto" else selection.jacobian)
    return fmu_reference(path, selection)


def parse_sets(items) -> dict[str, str]:
    """``["Omega=26.5", ...]`` -> ``{"Omega": "26.5"}`` (values parsed by the model)."""
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise OptdiscError(f"--set expects NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out


#: A value that starts with "-" but is a number or a comma-separated list of numbers, in any
#: notation: "-1e-3", "-.5", "-1.5,2,-3e2". argparse's own pattern knows only "-12" and "-1.5",
#: so "--input-pole -1e-3" would be read as an unknown option.
_NEGATIVE_NUMBERS = re.compile(
    r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,-?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$"
)


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, taking negative numbers in e-notation (and comma lists of numbers)
    as option values; subcommand parsers inherit it."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBERS


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser of every command, or of the one the arguments ``argv`` name (their first
    word that is not an option): a run imports only its own command's module, ``--help``
    without a command every module."""
    parser = ArgumentParser(
        prog="optdisc",
        description="Design and evaluate open multistep integration formulas for real-time "
        "simulation.",
    )
    parser.add_argument("--version", action="version", version=f"optdisc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    words = [a for a in (argv or ()) if not a.startswith("-")]
    named = words[:1] if words and words[0] in COMMANDS else COMMANDS
    for name in named:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    """Entry point. User errors print ``optdisc: error: ...`` and return 2, without a
    traceback."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        if hasattr(args, "fmu_inputs"):
            args.model = model_reference(args)
        return int(args.func(args) or 0)
    except OptdiscError as exc:
        print(f"optdisc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("optdisc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
