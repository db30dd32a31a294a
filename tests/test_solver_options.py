"""Every option of every registered solver, in the manner of python-control's kwargs test: each
is documented (its field's one-line doc and a row of the option table of docs/studies.md),
reaches the solver from the API, from a study file and from the command line where it has a
flag, and an unknown option or a refused value is refused alike from all three (the same
error type, the same message after the place it names). Driven by the registry: a new
solver or option is covered without touching this file, except for a sample value
(:data:`SAMPLES`), whose absence fails :func:`test_every_option_has_a_sample_value`."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from optdisc.cli import build_parser, main
from optdisc.design import DEFAULT_SOLVER, SOLVERS, design, registry
from optdisc.errors import SolverOptionError
from optdisc.problem.augmented import make_problem
from optdisc.study.run import study_tasks
from optdisc.study.spec import parse_study

DOCS = Path(__file__).resolve().parent.parent / "docs"

#: A valid value of each option, other than its default (so that reaching the solver shows).
SAMPLES = {
    "max_iter": 2, "rtol": 1e-12, "gtol": 1e-9, "eps_min": 1e-12, "noise": 1e-8,
    "auto_start": True, "progress": print, "margin": 1e-3, "certificate": "full",
    "certificate_scale": 2.0, "scale_p": False, "trust_radius": 0.5, "max_outer": 3,
    "ipopt": {"tol": 1e-9}, "hessian": "exact", "bounds": (0.0, 3.0), "fallback": False,
}

#: (solver, option) for every option of every solver.
OPTIONS = [(name, opt) for name, spec in SOLVERS.items() for opt in spec.option_specs]
IDS = [f"{name}.{opt.name}" for name, opt in OPTIONS]

STUDY = """
name = "s"
[model]
ref = "spring_mass"
[design]
rates = [20]
formulas = ["two-step"]
solvers = ["{solver}"]
[design.options.{solver}]
{line}
"""


class Reached(Exception):
    """Raised by the stand-in solve: the options instance reached the solver."""

    def __init__(self, options):
        super().__init__("reached")
        self.options = options


@pytest.fixture
def reach(monkeypatch):
    """Every registered solve replaced by one that raises :class:`Reached` with its options."""
    def fake(problem, beta0, options):
        raise Reached(options)

    for name, spec in SOLVERS.items():
        monkeypatch.setitem(registry.SOLVERS, name, dataclasses.replace(spec, solve=fake))


@pytest.fixture(scope="module")
def problem():
    A, B, C = [[-1.0, 1.0], [-4.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]]
    return make_problem((A, B, C), 20.0, 2)


def _toml(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _same(got, want) -> bool:
    if isinstance(want, tuple):
        return isinstance(got, (tuple, list)) and tuple(got) == want
    return got == want


def test_every_option_has_a_sample_value():
    for name, opt in OPTIONS:
        assert opt.name in SAMPLES, f"add a sample value of {name}.{opt.name} to SAMPLES"
        value = SAMPLES[opt.name]
        assert not _same(opt.default, value), (name, opt.name, "the sample is the default")
        assert _same(opt.check(value), value), (name, opt.name)


@pytest.mark.parametrize("name,opt", OPTIONS, ids=IDS)
def test_option_documented(name, opt):
    doc = opt.doc
    assert doc and "\n" not in doc and doc == doc.strip() and len(doc) <= 160, (name, opt.name)
    assert "|" not in doc  # it is a cell of a Markdown table
    text = (DOCS / "studies.md").read_text(encoding="utf-8")
    row = re.search(rf"^\| `{re.escape(name)}` \| `{opt.name}` \| (.*)$", text, re.M)
    assert row, f"docs/studies.md has no row for {name}.{opt.name}"
    assert opt.kind.text in row.group(1) and doc in row.group(1), (row.group(0), opt)


@pytest.mark.parametrize("name,opt", OPTIONS, ids=IDS)
def test_option_reaches_the_solver_from_the_api(reach, problem, name, opt):
    with pytest.raises(Reached) as got:
        design(problem, name, **{opt.name: SAMPLES[opt.name]})
    options = got.value.options
    assert isinstance(options, SOLVERS[name].options)
    assert _same(getattr(options, opt.name), SAMPLES[opt.name])
    others = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)
              if f.name != opt.name}
    assert others == {f.name: f.default for f in dataclasses.fields(options)
                      if f.name != opt.name}


@pytest.mark.parametrize("name,opt", OPTIONS, ids=IDS)
def test_option_reaches_the_task_from_a_study(name, opt):
    line = f"{opt.name} = {_toml(SAMPLES[opt.name])}"
    if not opt.kind.toml:  # a callable: a study file has no value for it
        with pytest.raises(SolverOptionError, match=rf"design\.options\.{re.escape(name)}\."
                                                    rf"{opt.name} must be callable"):
            parse_study(STUDY.format(solver=name, line=f"{opt.name} = 1"), source="s.toml")
        return
    study = parse_study(STUDY.format(solver=name, line=line), source="s.toml")
    assert _same(study.design.options[name][opt.name], SAMPLES[opt.name])
    (task,) = [t for t in study_tasks(study) if t.get("solver") == name]
    assert _same(task["options"][opt.name], SAMPLES[opt.name])
    checked = registry.parse_options(name, task["options"])
    assert _same(getattr(checked, opt.name), SAMPLES[opt.name])


def _cli_args(opt) -> list[str]:
    value = SAMPLES[opt.name]
    if isinstance(value, bool):
        assert value is True  # a store_true flag
        return [opt.cli]
    if isinstance(value, tuple):
        return [f"{opt.cli}={','.join(str(v) for v in value)}"]
    return [opt.cli, str(value)]


CLI_OPTIONS = [(n, o) for n, o in OPTIONS if o.cli is not None]


def test_cli_flags_exist():
    assert CLI_OPTIONS
    parser = build_parser()
    design_parser = parser._subparsers._group_actions[0].choices["design"]
    flags = {s for a in design_parser._actions for s in a.option_strings}
    for name, opt in CLI_OPTIONS:
        assert opt.cli in flags, (name, opt.name, opt.cli)
    solver = next(a for a in design_parser._actions if "--solver" in a.option_strings)
    assert tuple(solver.choices) == tuple(SOLVERS)
    for name, spec in SOLVERS.items():
        assert f"{name}: {spec.summary}" in solver.help
    assert f"default {DEFAULT_SOLVER}" in solver.help


@pytest.mark.parametrize("name,opt", CLI_OPTIONS, ids=[f"{n}.{o.name}" for n, o in CLI_OPTIONS])
def test_option_reaches_the_solver_from_the_cli(reach, name, opt):
    with pytest.raises(Reached) as got:
        main(["design", "spring_mass", "--fs", "20", "--solver", name, *_cli_args(opt)])
    assert _same(getattr(got.value.options, opt.name), SAMPLES[opt.name])


@pytest.mark.parametrize("name", list(SOLVERS))
def test_unknown_option_refused_alike(problem, tmp_path, capsys, name):
    with pytest.raises(SolverOptionError) as api:
        design(problem, name, max_itr=5)
    with pytest.raises(SolverOptionError) as study:
        parse_study(STUDY.format(solver=name, line="max_itr = 5"), source="s.toml")
    path = tmp_path / "s.toml"
    path.write_text(STUDY.format(solver=name, line="max_itr = 5"), encoding="utf-8")
    code = main(["run", str(path), "--out", str(tmp_path / "bundle")])
    err = capsys.readouterr().err
    core = str(api.value)
    assert core.startswith("unknown option 'max_itr' (did you mean 'max_iter'?) for solver "
                           f"'{name}'; valid options: "), core
    for opt in SOLVERS[name].option_names:
        assert re.search(rf"\b{opt}\b", core), (opt, core)
    assert str(study.value) == f"s.toml: [design.options.{name}]: {core}"
    assert code == 2 and f"[design.options.{name}]: {core}" in err, err


@pytest.mark.parametrize("name", list(SOLVERS))
def test_max_iter_rule_alike(problem, tmp_path, capsys, name):
    """One rule for max_iter: an integer >= 1, refused alike by the API, studies, the CLI."""
    if not SOLVERS[name].has_option("max_iter"):
        pytest.skip(f"{name} has no max_iter")
    for bad in (0, -3):
        with pytest.raises(SolverOptionError) as api:
            design(problem, name, max_iter=bad)
        with pytest.raises(SolverOptionError) as study:
            parse_study(STUDY.format(solver=name, line=f"max_iter = {bad}"), source="s.toml")
        code = main(["design", "spring_mass", "--fs", "20", "--solver", name, "--max-iter",
                     str(bad)])
        err = capsys.readouterr().err
        tail = f"must be >= 1, got {bad}"
        assert str(api.value) == f"max_iter {tail}"
        assert str(study.value) == f"s.toml: design.options.{name}.max_iter {tail}"
        assert code == 2 and f"--max-iter {tail}" in err, err
    for bad in (2.5, "10", True):
        with pytest.raises(SolverOptionError, match=r"max_iter must be an integer, got"):
            design(problem, name, max_iter=bad)


@pytest.mark.parametrize("name,opt", OPTIONS, ids=IDS)
def test_none_is_the_default_unless_a_value(name, opt):
    got = getattr(registry.parse_options(name, {opt.name: None}), opt.name)
    assert got is None if opt.nullable else _same(got, opt.default)


def test_capabilities_derived():
    """The lists read elsewhere come from the entries: Lemma checks, bounds, envelopes, cost."""
    from optdisc.design.checks import __all__ as checks_all
    from optdisc.envelope import ENVELOPE_SOLVERS, OBJECTIVES
    from optdisc.study.run import COST_RANK

    assert "LEMMA_SOLVERS" not in checks_all
    assert registry.LEMMA_SOLVERS == tuple(n for n, s in SOLVERS.items() if s.lemma_checks)
    assert registry.solvers_with("bounds") == tuple(
        n for n, s in SOLVERS.items() if "bounds" in s.option_names)
    assert ENVELOPE_SOLVERS == {o: tuple(n for n, s in SOLVERS.items() if o in s.envelope)
                                for o in OBJECTIVES}
    assert set(COST_RANK) == set(SOLVERS)
    assert DEFAULT_SOLVER in SOLVERS and "sum" in SOLVERS[DEFAULT_SOLVER].envelope
