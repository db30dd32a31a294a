"""Imports go one way along the data path (docs/architecture.md): no module of optdisc imports
from a later stage or from the CLI, and the import graph has no cycles.

The imports are read from the source with ``ast`` (module-level and function-level ones
alike: a lazy import is still a dependency)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "optdisc"
ARCHITECTURE = PACKAGE.parent / "docs" / "architecture.md"


def _stage_order() -> tuple[str, ...]:
    """The stages in data-path order, read from the layering diagram of docs/architecture.md
    (the first fenced block: one row per stage, ``  NAME  | ...``). ``base`` is the top-level
    modules of optdisc, ``api`` its ``__init__``, every other name a subpackage."""
    text = ARCHITECTURE.read_text(encoding="utf-8")
    block = text.split("```", 2)[1]
    return tuple(m.group(1) for m in re.finditer(r"^  ([a-z_]+) +\|", block, flags=re.M))


STAGE_NAMES = _stage_order()
SUBPACKAGES = sorted(p.parent.name for p in PACKAGE.glob("*/__init__.py"))


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = rel.parts
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(("optdisc",) + parts) if parts != ("__init__",) else "optdisc"


def _stage(module: str) -> int:
    """Stage of ``optdisc.X[.Y]``: the subpackage ``X``, the base stage for a top-level module
    (``__main__`` belongs to the CLI), the API for the package itself."""
    if module == "optdisc":
        return STAGE_NAMES.index("api")
    top = module.split(".")[1]
    if top == "__main__":
        return STAGE_NAMES.index("cli")
    if top in SUBPACKAGES:
        if top not in STAGE_NAMES:
            raise AssertionError(
                f"subpackage optdisc.{top} has no stage: add it to the layering diagram of "
                "docs/architecture.md")
        return STAGE_NAMES.index(top)
    if (PACKAGE / f"{top}.py").is_file():
        return STAGE_NAMES.index("base")
    raise AssertionError(f"optdisc.{top} is neither a module nor a subpackage of optdisc")


def _imports(path: Path, module: str) -> set[str]:
    """The optdisc modules ``path`` imports (``from . import name`` resolved to the
    submodule when ``name`` is one, else to the package)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    is_pkg = path.name == "__init__.py"
    here = module.split(".") if is_pkg else module.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "optdisc")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "optdisc":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if _exists(sub) else target)
    found.discard(module)
    return found


def _exists(module: str) -> bool:
    rel = Path(*module.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").is_file() or (PACKAGE / rel / "__init__.py").is_file()


def _graph() -> dict[str, set[str]]:
    return {(m := _module_name(p)): _imports(p, m) for p in sorted(PACKAGE.rglob("*.py"))}


GRAPH = _graph()


def test_every_module_has_a_stage():
    for module in GRAPH:
        _stage(module)


def test_the_stages_are_the_subpackages():
    """The diagram names each subpackage once, besides the base and API stages, and the CLI
    comes last."""
    assert len(set(STAGE_NAMES)) == len(STAGE_NAMES), STAGE_NAMES
    assert sorted(set(STAGE_NAMES) - {"base", "api"}) == SUBPACKAGES
    assert STAGE_NAMES[0] == "base" and STAGE_NAMES[-2:] == ("api", "cli")


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_go_down_the_data_path(module):
    """A module imports only from its own stage or earlier ones (the CLI is the last stage:
    nothing imports from it; the public API imports every stage but the CLI)."""
    mine = _stage(module)
    later = sorted(f"{dep} ({STAGE_NAMES[_stage(dep)]})" for dep in GRAPH[module]
                   if _stage(dep) > mine)
    assert not later, (f"{module} ({STAGE_NAMES[mine]}) imports from a later stage: "
                       f"{', '.join(later)}")


def test_no_import_cycles():
    graph = {m: {d for d in deps if d in GRAPH} for m, deps in GRAPH.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m):
        state[m] = 1
        path.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = path[path.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        path.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_the_checker_sees_imports():
    """The scan is not vacuous: known edges are found, including relative and lazy ones."""
    assert "optdisc.problem.augmented" in GRAPH["optdisc.fidelity"]
    assert "optdisc.numerics.lyapunov" in GRAPH["optdisc.problem.augmented"]
    assert "optdisc.fidelity" in GRAPH["optdisc.export.codegen"]  # a function-level import
    assert "optdisc.design.checks" in GRAPH["optdisc.design.ipopt_reduced"]
    assert _stage("optdisc.numerics.lyapunov") == STAGE_NAMES.index("numerics")
    assert _stage("optdisc.errors") == STAGE_NAMES.index("base")


SCRIPTS = PACKAGE.parent / "scripts"


@pytest.mark.parametrize("script", sorted(p.name for p in SCRIPTS.glob("*.py")))
def test_scripts_use_only_the_public_api(script):
    """The examples in scripts/ import ``optdisc`` itself, never a submodule, and use only
    names of ``optdisc.__all__``."""
    import optdisc

    tree = ast.parse((SCRIPTS / script).read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("optdisc"):
            raise AssertionError(f"{script}: from {node.module} import ...: use import optdisc")
        if isinstance(node, ast.Import):
            for a in node.names:
                assert not a.name.startswith("optdisc."), f"{script}: import {a.name}"
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id == "optdisc"):
            assert node.attr in optdisc.__all__, f"{script}: optdisc.{node.attr} not public"
