"""The C and XML of the exported artefacts are template files (package data) rendered by one
renderer that refuses any mismatch between a template and its values; no C source lives in
a Python string."""

from __future__ import annotations

import sys
from fnmatch import fnmatch
from pathlib import Path

import pytest

from optdisc.errors import TemplateError
from optdisc.export.render import placeholders, render, template_names

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "optdisc"
TEMPLATES = PACKAGE / "export" / "templates"


def test_no_c_source_in_python():
    """No module of optdisc holds C (``#include``) or a C function signature of the FMI
    interface: the C is in optdisc/export/templates/ or comes from CasADi's code generator."""
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert "#include" not in text, path
        assert "fmi2Status fmi2" not in text, path


def test_templates_are_the_shipped_files_and_package_data():
    on_disk = sorted(p.name for p in TEMPLATES.iterdir() if p.is_file())
    assert list(template_names()) == on_disk
    assert {"frame.c.in", "frame.h.in", "frame_schedule.c.in", "frame_schedule.h.in",
            "fmi2.c.in", "modelDescription.xml.in"} <= set(on_disk)
    data = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    globs = data["tool"]["setuptools"]["package-data"]["optdisc.export"]
    for name in on_disk:
        assert any(fnmatch(f"templates/{name}", g) for g in globs), name


@pytest.mark.parametrize("name", sorted(p.name for p in TEMPLATES.glob("*.in")))
def test_every_template_parses(name):
    """Each shipped template has placeholders only (no stray ``$``) and needs every one."""
    keys = placeholders(name)
    assert keys
    with pytest.raises(TemplateError, match="no value for"):
        render(name)


def test_render_refuses_mismatches():
    keys = sorted(placeholders("element.xml.in"))
    assert keys == ["attributes", "tag"]
    assert render("element.xml.in", tag="File", attributes=' name="a.c"') == \
        '<File name="a.c" />\n'
    with pytest.raises(TemplateError, match="no value for tag"):
        render("element.xml.in", attributes="")
    with pytest.raises(TemplateError, match="no placeholder for extra"):
        render("element.xml.in", tag="File", attributes="", extra="x")
    with pytest.raises(TemplateError, match="not text or integers"):
        render("element.xml.in", tag="File", attributes=1.5)
    with pytest.raises(TemplateError, match="no template 'missing.c.in'"):
        render("missing.c.in")
