"""The reference docs match the code, and docs quote numbers only from committed output.

Numbers a doc copies from a command's output sit between marker comments naming the committed
output file and the command that writes it::

    <!-- numbers from docs/envelope/rotor/summary.md, written by optdisc run rotor_envelope -->
    ...
    <!-- /numbers -->

and every number between them must be a rounding of a number printed in that file. Outside
such blocks the solver and speed docs quote no timings and no iteration or solve counts
(those are machine- and version-dependent: the benchmarks and the committed outputs print
them)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from optdisc.cli import build_parser
from optdisc.design import SOLVERS

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"

BLOCK = re.compile(r"<!-- numbers from (\S+), written by ([^\n]+?) -->(.*?)<!-- /numbers -->",
                   re.S)
NUMBER = re.compile(r"(?<![\w.])\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _without_blocks(text: str) -> str:
    return BLOCK.sub("", text)


def _half_unit(token: str) -> float:
    """Half a unit in the last quoted digit of ``token`` (0.005 for "99.08", 5e-12 for
    "7.0e-10"): a quoted number is a rounding of a printed one."""
    mantissa, _, exponent = token.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def _numbers_missing(block: str, output: str) -> list[str]:
    printed = [float(y) for y in NUMBER.findall(output)]
    missing = []
    for x in sorted(set(NUMBER.findall(block))):
        q, tol = float(x), _half_unit(x) * (1.0 + 1e-9)
        if not any(abs(y - q) <= tol for y in printed):
            missing.append(x)
    return missing


def _blocks():
    for md in sorted(DOCS.rglob("*.md")):
        for m in BLOCK.finditer(md.read_text(encoding="utf-8")):
            yield md, m


BLOCKS = list(_blocks())


def test_docs_have_number_blocks():
    # the checker must see the blocks it checks (a regex that matched nothing would pass)
    files = {md.name for md, _ in BLOCKS}
    assert {"design.md", "envelope.md"} <= files


@pytest.mark.parametrize("md, m", BLOCKS,
                         ids=[f"{md.relative_to(ROOT)}:{i}" for i, (md, _) in enumerate(BLOCKS)])
def test_quoted_numbers_are_in_the_committed_output(md, m):
    source, command, block = m.group(1), m.group(2), m.group(3)
    out = ROOT / source
    assert out.is_file(), f"{md.relative_to(ROOT)}: no committed output {source}"
    assert source.split("/")[0] == "docs" and command.strip(), (source, command)
    missing = _numbers_missing(block, out.read_text(encoding="utf-8"))
    assert not missing, f"{md.relative_to(ROOT)}: numbers not in {source}: {missing}"


def test_number_check_catches_a_number_not_in_the_output():
    assert _numbers_missing("J 0.0379 after 9 iterations, 7.0e-10", "J 0.0379 ... 9 it") == \
        ["7.0e-10"]
    # roundings of printed numbers pass, other numbers do not
    assert _numbers_missing("spread 7.0e-10, sum 99.08, radius 0.968",
                            "largest 7.01e-10. | 9.907854e+01 | 0.968467 |") == []
    assert _numbers_missing("sum 99.09", "| 9.907854e+01 |") == ["99.09"]


#: Timings and iteration or solve counts in prose: what the benchmarks and committed outputs
#: print, not docs.
MEASURED = [
    r"\d\s*(?:ms|ns|µs)\b",
    r"\d[\d.]*\s*s\b[^.\n|]{0,40}\b(?:wall|run|took|takes)\b",
    r"\b(?:wall|took|takes|run time)\b[^.\n|]{0,40}\b\d[\d.]*\s*s\b",
    r"\b\d[\d,]*\s+(?:iterations|it|Newton steps)\b",
    r"\b\d[\d,]*\s+(?:Lyapunov\s+)?solves\b",
    r"\d[\d.]*\s*solve-equivalents",
]


def _measured(text: str) -> list[str]:
    text = _without_blocks(text)
    return [m.group(0) for p in MEASURED for m in re.finditer(p, text)]


@pytest.mark.parametrize("name", ["design.md", "envelope.md", "multistep.md", "maps.md",
                                  "codegen.md", "solvers/comparison.md"])
def test_docs_quote_no_timings_or_iteration_counts(name):
    found = _measured((DOCS / name).read_text(encoding="utf-8"))
    assert not found, f"docs/{name}: {found}"


def test_measured_pattern_catches_timings():
    assert _measured("the design takes 11.1 ms and 9 iterations (57 Lyapunov solves)") == \
        ["1 ms", "9 iterations", "57 Lyapunov solves"]
    assert _measured("Total run time 343 s.") == ["run time 343 s"]


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sub.choices


def test_cli_reference_lists_every_command():
    text = (DOCS / "cli.md").read_text(encoding="utf-8")
    rows = set(re.findall(r"^\| `(\w+)`", text, re.M))
    assert set(_subcommands()) <= rows, set(_subcommands()) - rows


def test_codegen_synopsis_names_every_option():
    text = (DOCS / "codegen.md").read_text(encoding="utf-8")
    synopsis = re.search(r"## CLI reference\n\n```\n(optdisc codegen .*?)```", text, re.S).group(1)
    parser = _subcommands()["codegen"]
    for action in parser._actions:
        longs = [o for o in action.option_strings if o.startswith("--") and o != "--help"]
        for opt in longs:
            assert opt in synopsis, opt
            assert f"| `{opt}" in text, f"{opt} has no row in the option table"
            if action.choices:
                shown = "{" + ",".join(str(c) for c in action.choices) + "}"
                assert f"{opt} {shown}" in synopsis, (opt, shown)


def test_studies_doc_lists_every_solver_and_its_options():
    text = (DOCS / "studies.md").read_text(encoding="utf-8")
    row = re.search(r"^\| `solvers` \|.*$", text, re.M).group(0)
    for name in SOLVERS:
        assert f"`{name}`" in row, name
    for name, spec in SOLVERS.items():
        for opt in spec.option_specs:
            if opt.kind.toml:  # a study file can set it
                assert re.search(rf"^\| `{re.escape(name)}` \| `{opt.name}` \|", text, re.M), \
                    f"no solver-options row for {name}.{opt.name}"


def test_design_doc_calls_ipopt_reduced_reduced_space():
    text = (DOCS / "design.md").read_text(encoding="utf-8")
    assert not re.search(r"full[- ]space\s+`?ipopt-reduced", text)
    assert re.search(r"reduced-space\s+`ipopt-reduced`", text)
