"""Resolve a model reference (``rotor``, ``path/to/plant.py``, ``pkg.module:factory``) to a
Plant."""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from collections.abc import Mapping
from pathlib import Path

from .errors import (
    ConfigError,
    ModelError,
    ModelNotFoundError,
    OptdiscError,
    UnknownParameterError,
)
from .parameters import parse_value
from .plant import Plant

__all__ = ["load_plant", "load_factory", "known_models", "MODELS_DIR", "DEFAULT_FACTORY"]

#: The folder of bundled models (``models/`` at the project's top level, installed as the
#: ``models`` package).
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_FACTORY = "make_plant"


def known_models() -> list[str]:
    """Names of the models in ``models/`` (every ``*.py`` with a ``make_plant``)."""
    if not MODELS_DIR.is_dir():
        return []
    return sorted(
        p.stem
        for p in MODELS_DIR.glob("*.py")
        if not p.stem.startswith("_") and DEFAULT_FACTORY in p.read_text(encoding="utf-8")
    )


def _module_from_path(path: Path):
    name = "optdisc_user_model_" + "".join(c if c.isalnum() else "_" for c in str(path))
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ModelNotFoundError(f"cannot load model file {str(path)!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as exc:
        del sys.modules[name]
        raise ModelError(
            f"model file {str(path)!r} failed to import: {_describe(exc)}"
        ) from exc
    return module


def load_factory(ref: str):
    """Return ``(factory, label)`` for a model reference.

    ``ref`` is one of: the name of a file in ``models/`` (``"rotor"``); a path to a Python file
    (``"path/to/my_plant.py"``, optionally ``"path.py:factory"``); or ``"package.module:factory"``
    (``":factory"`` may be omitted for ``make_plant``).
    """
    if not isinstance(ref, str) or not ref.strip():
        raise ModelNotFoundError(f"empty model reference {ref!r}")
    target, _, factory_name = ref.partition(":") if not _is_windows_drive(ref) else (ref, "", "")
    factory_name = factory_name or DEFAULT_FACTORY
    path = Path(target)
    if target.endswith(".py") or path.is_file():
        if not path.is_file():
            raise ModelNotFoundError(f"model file {target!r} does not exist")
        module = _module_from_path(path.resolve())
        label = path.stem
    elif "." in target or ":" in ref:
        try:
            module = importlib.import_module(target)
        except ImportError as exc:
            raise ModelNotFoundError(f"cannot import model module {target!r}: {exc}") from None
        label = target.rsplit(".", 1)[-1]
    else:
        known = known_models()
        if target not in known:
            raise ModelNotFoundError(
                f"unknown model {target!r}. Known models: {', '.join(known) or '(none)'}; "
                "or give a path to a .py file or package.module:factory"
            )
        module = _module_from_path(MODELS_DIR / f"{target}.py")
        label = target
    factory = getattr(module, factory_name, None)
    if factory is None or not callable(factory):
        raise ModelError(
            f"model {ref!r} has no factory function {factory_name!r}() returning an "
            "optdisc.Plant"
        )
    return factory, label


def _is_windows_drive(ref: str) -> bool:
    return len(ref) > 2 and ref[1] == ":" and ref[2] in "\\/"


def _describe(exc: BaseException) -> str:
    """``TypeName: message`` (CasADi's multi-line messages reduced to their last line)."""
    if isinstance(exc, SystemExit):
        return f"SystemExit (sys.exit({exc.code!r}) called)"
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[-1]}" if lines else type(exc).__name__


def _source_of(factory) -> str:
    try:
        return inspect.getsourcefile(factory) or "?"
    except TypeError:
        return "?"


def load_plant(ref: str, overrides: Mapping[str, object] | None = None) -> Plant:
    """Load a model and build its plant with parameter ``overrides``.

    Raises
    ------
    ModelNotFoundError, ModelError, UnknownParameterError, ParameterValueError
    """
    factory, label = load_factory(ref)
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ConfigError(
            f"load_plant: overrides must be a mapping of parameter name to value, e.g. "
            f"{{'Omega': 25.0}}; got {type(overrides).__name__} {overrides!r}"
        )
    overrides = dict(overrides or {})
    if overrides:
        sig = inspect.signature(factory)
        takes_kwargs = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
        if not takes_kwargs:
            for key in overrides:
                if key not in sig.parameters:
                    known = ", ".join(sig.parameters) or "(none)"
                    raise UnknownParameterError(
                        f"model {label!r} has no parameter {key!r}. Known parameters: {known}"
                    )
                default = sig.parameters[key].default
                if isinstance(overrides[key], str) and isinstance(default, (int, float)):
                    overrides[key] = parse_value(key, overrides[key])  # "--set k=2" -> 2.0
    try:
        plant = factory(**overrides)
    except OptdiscError:
        raise
    except (Exception, SystemExit) as exc:  # anything a user's factory raises, CasADi's too
        raise ModelError(
            f"model {ref!r} ({_source_of(factory)}): building the plant failed: "
            f"{_describe(exc)}"
        ) from exc
    if not isinstance(plant, Plant):
        raise ModelError(
            f"factory of model {ref!r} returned {type(plant).__name__}, not an optdisc.Plant"
        )
    return plant
