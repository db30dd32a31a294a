"""The models and studies that ship with optdisc: where they are and what they are called.

The repository keeps them in the top-level folders ``models/`` and ``studies/``; an install puts
them inside the package as ``optdisc.models`` and ``optdisc.studies`` (a package-dir mapping in
``pyproject.toml``), so the wheel's only top-level package is ``optdisc``. The folders are found
inside the installed package first, else beside it (a source checkout or an editable install).

Examples
--------
>>> from optdisc.bundled import known_models, known_studies, study_path
>>> "rotor" in known_models() and "rotor" in known_studies()
True
>>> study_path("rotor").name
'rotor.toml'
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ConfigError

__all__ = ["MODELS_DIR", "STUDIES_DIR", "DEFAULT_FACTORY", "known_models", "known_studies",
           "study_path"]

#: The function a model file defines to build its plant, unless the reference names another.
DEFAULT_FACTORY = "make_plant"


def _bundled_dir(name: str) -> Path:
    package = Path(__file__).resolve().parent
    installed = package / name  # a wheel install: site-packages/optdisc/<name>
    return installed if installed.is_dir() else package.parent / name  # the repository's folder


#: The folder of the bundled models (``optdisc.models``).
MODELS_DIR = _bundled_dir("models")
#: The folder of the bundled study files (``optdisc.studies``).
STUDIES_DIR = _bundled_dir("studies")


def known_models() -> list[str]:
    """Names of the bundled models (every ``*.py`` in :data:`MODELS_DIR` with a ``make_plant``)."""
    if not MODELS_DIR.is_dir():
        return []
    return sorted(
        p.stem
        for p in MODELS_DIR.glob("*.py")
        if not p.stem.startswith("_") and DEFAULT_FACTORY in p.read_text(encoding="utf-8")
    )


def known_studies() -> list[str]:
    """Names of the bundled studies (the ``*.toml`` files in :data:`STUDIES_DIR`)."""
    if not STUDIES_DIR.is_dir():
        return []
    return sorted(p.stem for p in STUDIES_DIR.glob("*.toml"))


def study_path(ref: str | os.PathLike) -> Path:
    """The study file ``ref`` names: a path to a file, else the name of a bundled study.

    Raises
    ------
    ConfigError
        ``ref`` is neither an existing file nor a bundled study; the message lists the bundled
        ones.
    """
    path = Path(ref)
    if path.is_file():
        return path
    if isinstance(ref, str) and ref in known_studies():
        return STUDIES_DIR / f"{ref}.toml"
    raise ConfigError(
        f"study file {str(ref)!r} does not exist, and it is not a bundled study "
        f"({', '.join(known_studies()) or 'none'}; see optdisc run --list)"
    )
