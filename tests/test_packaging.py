"""Packaging: one top-level package, the bundled models and studies by name, declared runtime
dependencies, ``optdisc --version``. (``.ci/run`` builds the wheel and runs it from another
folder; these tests check the source side.)"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import optdisc
from optdisc.bundled import MODELS_DIR, STUDIES_DIR, known_models, known_studies, study_path
from optdisc.cli import main
from optdisc.errors import ConfigError
from optdisc.study.spec import load_study

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_only_top_level_package_is_optdisc():
    st = PYPROJECT["tool"]["setuptools"]
    assert {p.split(".")[0] for p in st["packages"]} == {"optdisc"}
    for package, folder in st["package-dir"].items():
        assert package in st["packages"] and (ROOT / folder).is_dir(), (package, folder)
    assert st["package-dir"] == {"optdisc.models": "models", "optdisc.studies": "studies"}
    assert st["package-data"]["optdisc.studies"] == ["*.toml"]
    # every folder of optdisc/ with Python files is listed (else the wheel would miss it)
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "optdisc").rglob("*.py")}
    assert found <= set(st["packages"]), found - set(st["packages"])


def test_bundled_folders_are_the_repository_folders():
    assert MODELS_DIR == ROOT / "models" and STUDIES_DIR == ROOT / "studies"
    assert set(known_models()) == {p.stem for p in MODELS_DIR.glob("[!_]*.py")}
    assert set(known_studies()) == {p.stem for p in STUDIES_DIR.glob("*.toml")}
    assert {"rotor", "pendulum", "two_mass", "spring_mass"} <= set(known_studies())


def _third_party_imports(folder: Path) -> set[str]:
    names = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"optdisc", "__future__"}


def test_runtime_imports_are_runtime_dependencies():
    """Every third-party module that optdisc/ and models/ import is a runtime dependency, or
    belongs to an optional feature extra (``dask``, ``fmu``) whose absence the feature reports;
    never only in the test extra: tqdm draws the progress bar of ``optdisc run``."""
    features = [r for name, reqs in PYPROJECT["project"]["optional-dependencies"].items()
                if name != "test" for r in reqs]
    declared = {re.split(r"[<>=!~;\[ ]", d)[0].lower()
                for d in [*PYPROJECT["project"]["dependencies"], *features]}
    # "dask[distributed]" brings the distribution "distributed" too
    declared |= {e.strip().lower() for d in features for e in
                 re.findall(r"\[([^\]]*)\]", d) for e in e.split(",")}
    dists = importlib.metadata.packages_distributions()
    used = _third_party_imports(ROOT / "optdisc") | _third_party_imports(ROOT / "models")
    assert "tqdm" in used
    for module in used:
        assert {d.lower() for d in dists.get(module, [module])} & declared, module


def test_one_test_extra():
    """One ``test`` extra (no duplicate ``dev``); every other extra is an optional feature whose
    requirements the test extra also installs, so the tests exercise it."""
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert "test" in extras and "dev" not in extras
    for name, reqs in extras.items():
        for req in reqs:
            assert req in extras["test"], (name, req)


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"optdisc {optdisc.__version__}"
    assert PYPROJECT["project"]["dynamic"] == ["version"]  # one source: optdisc.__version__


def test_study_by_name_or_path(tmp_path, monkeypatch):
    assert study_path("rotor") == STUDIES_DIR / "rotor.toml"
    by_name, by_path = load_study("rotor"), load_study(STUDIES_DIR / "rotor.toml")
    assert by_name.source == "rotor" and replace(by_name, source=by_path.source) == by_path
    # a file of that name in the current directory is a path, and wins
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rotor").write_text(
        'name = "mine"\n[model]\nref = "spring_mass"\n[design]\nrates = [10]\n')
    assert load_study("rotor").name == "mine"
    with pytest.raises(ConfigError,
                       match=r"'rotr' does not exist.*bundled study \(aerosonde_envelope, pend"):
        load_study("rotr")


def test_cli_run_list(capsys):
    assert main(["run", "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == known_studies()


def test_cli_run_without_study_is_an_error(capsys):
    assert main(["run"]) == 2
    assert "give a study file or the name of a bundled study" in capsys.readouterr().err


def test_cli_run_bundled_study_by_name(tmp_path, capsys):
    assert main(["run", "spring_mass", "--out", str(tmp_path / "b"), "--no-plots",
                 "--quiet"]) == 0
    assert "study 'spring_mass'" in capsys.readouterr().out
    assert (tmp_path / "b" / "results.json").is_file()


def test_no_test_module_imports_another():
    """Test modules share helpers only through conftest.py and tests/_*.py."""
    tests = ROOT / "tests"
    test_modules = {p.stem for p in tests.glob("test_*.py")}
    for path in tests.glob("test_*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[-1] not in test_modules, (path.name, name)
