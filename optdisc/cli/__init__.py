"""Command-line interface: ``optdisc SUBCOMMAND ...`` (also ``python -m optdisc``)."""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from .._version import __version__
from ..errors import OptdiscError
from ..serialize import emit_json

__all__ = ["main", "COMMANDS", "add_model_arguments", "parse_sets", "emit_json"]

#: Subcommand modules in ``optdisc.cli``; each defines ``register(subparsers)`` which adds a
#: parser whose ``func(args) -> int`` runs the command.
COMMANDS = ("trim", "evaluate", "design", "compare", "simulate", "reproduce", "run", "codegen",
            "fmu", "map")


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``MODEL`` positional argument and ``--set NAME=VALUE`` overrides."""
    parser.add_argument(
        "model", metavar="MODEL",
        help="a bundled model (e.g. rotor or optdisc.models.rotor), a path to a .py file, or "
        "package.module:factory (looked up in the current directory first)",
    )
    parser.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="NAME=VALUE",
        help="override a model parameter (repeatable)",
    )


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


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="optdisc",
        description="Design and evaluate open multistep integration formulas for real-time "
        "simulation.",
    )
    parser.add_argument("--version", action="version", version=f"optdisc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    """Entry point. User errors print ``optdisc: error: ...`` and return 2, without a
    traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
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
