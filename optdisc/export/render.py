"""The C and XML templates of the exported artefacts and their one renderer.

The generated C frame (:mod:`optdisc.export.codegen`), the FMI 2.0 interface and the
``modelDescription.xml`` of an FMU (:mod:`optdisc.export.fmu`) are template files shipped as package
data in ``optdisc/export/templates/`` (``NAME.c.in``, ``NAME.h.in``, ``NAME.xml.in``). A template is
the artefact's text with ``${name}`` placeholders (:class:`string.Template` syntax; ``$$`` is
a literal ``$``). :func:`render` fills every placeholder at once and refuses a placeholder
without a value and a value without a placeholder, so a template and its caller cannot drift
apart silently; the rendered text is written as it is, never edited afterwards.
"""

from __future__ import annotations

import string
from functools import cache
from importlib import resources

from ..errors import TemplateError

__all__ = ["render", "template_names", "placeholders", "TEMPLATE_PACKAGE", "TEMPLATE_FOLDER"]

#: The package and folder holding the templates (package data).
TEMPLATE_PACKAGE = "optdisc.export"
TEMPLATE_FOLDER = "templates"


@cache
def template_names() -> tuple[str, ...]:
    """The file names of the shipped templates, sorted."""
    folder = resources.files(TEMPLATE_PACKAGE) / TEMPLATE_FOLDER
    return tuple(sorted(p.name for p in folder.iterdir() if p.name.endswith(".in")))


@cache
def _text(name: str) -> str:
    return (resources.files(TEMPLATE_PACKAGE) / TEMPLATE_FOLDER / name).read_text(
        encoding="utf-8")


def _template(name: str) -> string.Template:
    if name not in template_names():
        raise TemplateError(f"no template {name!r}; shipped: {', '.join(template_names())}")
    return string.Template(_text(name))


def placeholders(name: str) -> frozenset[str]:
    """The placeholder names of template ``name``.

    Raises
    ------
    TemplateError
        The template has a ``$`` that is neither a placeholder nor ``$$``.
    """
    t = _template(name)
    found = set()
    for m in t.pattern.finditer(t.template):
        if m.group("invalid") is not None:
            line = t.template.count("\n", 0, m.start()) + 1
            raise TemplateError(f"template {name!r} line {line}: a '$' that is not a "
                                "placeholder (write $$ for a literal $)")
        key = m.group("named") or m.group("braced")
        if key:
            found.add(key)
    return frozenset(found)


def render(name: str, **values) -> str:
    """Template ``name`` with every placeholder replaced by its value.

    Parameters
    ----------
    name : str
        A file of :func:`template_names`, e.g. ``"frame.c.in"``.
    **values : str or int
        One value per placeholder: the text it stands for (numbers are formatted by the
        caller, so the rendering never chooses a precision).

    Raises
    ------
    TemplateError
        A placeholder has no value, a value has no placeholder, or a value is neither text
        nor an integer.
    """
    wanted = placeholders(name)
    missing, extra = sorted(wanted - values.keys()), sorted(values.keys() - wanted)
    if missing or extra:
        raise TemplateError(
            f"template {name!r}: " + "; ".join(
                part for part in (f"no value for {', '.join(missing)}" if missing else "",
                                  f"no placeholder for {', '.join(extra)}" if extra else "")
                if part))
    bad = sorted(k for k, v in values.items()
                 if isinstance(v, bool) or not isinstance(v, (str, int)))
    if bad:
        raise TemplateError(f"template {name!r}: the values of {', '.join(bad)} are not text "
                            "or integers")
    return _template(name).substitute({k: str(v) for k, v in values.items()})
