"""Resolve a model reference (``rotor``, ``path/to/plant.py``, ``pkg.module:factory``) to a
Plant."""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import inspect
import os
import sys
from collections.abc import Mapping
from pathlib import Path

from ..bundled import DEFAULT_FACTORY, MODELS_DIR, known_models
from ..errors import (
    ConfigError,
    ModelError,
    ModelNotFoundError,
    OptdiscError,
    UnknownParameterError,
)
from .fmi import is_fmu_reference, load_fmu_plant, parse_fmu_reference
from .linear_file import is_linear_file_reference, load_linear_file
from .parameters import parse_value
from .plant import Plant

__all__ = ["load_plant", "load_factory", "check_overrides", "known_models", "MODELS_DIR",
           "DEFAULT_FACTORY", "FileFactory"]

#: The package the bundled models install as.
MODELS_PACKAGE = "optdisc.models"


#: Model files already executed, by (path, modification time, size): a map or an envelope loads
#: the same file once per point, and re-executing it costs more than the plant it builds. An
#: edited file (new time or size) is executed again.
_FILE_MODULES: dict = {}


def _module_from_path(path: Path):
    try:
        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        key = None
    if key is not None and key in _FILE_MODULES:
        return _FILE_MODULES[key]
    module = _exec_model_file(path)
    if key is not None:
        _FILE_MODULES[key] = module
    return module


def _exec_model_file(path: Path):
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


def _import_module(name: str):
    """Import module ``name`` as ``python -m`` would: from the current directory first.

    The ``optdisc`` console script's ``sys.path`` starts at its own folder, not at the current
    directory, so a ``my_plant:make_plant`` in the current directory would not be found otherwise.
    A top-level package that is already imported (``optdisc`` itself) is not looked up again.
    """
    top = name.partition(".")[0]
    if top not in sys.modules:
        spec = importlib.machinery.PathFinder.find_spec(top, [os.getcwd()])
        if spec is not None and spec.loader is not None:
            module = importlib.util.module_from_spec(spec)
            sys.modules[top] = module
            try:
                spec.loader.exec_module(module)
            except Exception as exc:
                del sys.modules[top]
                raise ModelError(f"model module {top!r} failed to import: {exc}") from exc
    return importlib.import_module(name)


def _bundled_module(name: str):
    """The module of bundled model ``name``, imported as ``optdisc.models.<name>``.

    A source checkout run without installing (``PYTHONPATH=.``) has no ``optdisc.models``
    package; the file in :data:`MODELS_DIR` is loaded instead.
    """
    try:
        return importlib.import_module(f"{MODELS_PACKAGE}.{name}")
    except ModuleNotFoundError as exc:
        if exc.name != MODELS_PACKAGE:
            raise
    return _module_from_path(MODELS_DIR / f"{name}.py")


class FileFactory:
    """The factory of a plant read from a file rather than built by Python code: an FMU
    (:func:`optdisc.model.fmi.load_fmu_plant`, with the selection of its reference) or a
    linear model file (:func:`optdisc.model.linear_file.load_linear_file`).
    ``factory(**overrides)`` reads the file with the overrides (the FMU's parameters)."""

    def __init__(self, ref: str):
        self.ref = ref
        if is_fmu_reference(ref):
            self.path, self._selection = parse_fmu_reference(ref)
        else:
            self.path, self._selection = Path(ref), None

    def __call__(self, **overrides) -> Plant:
        if self._selection is not None:
            return load_fmu_plant(self.path, overrides, self._selection)
        return load_linear_file(self.path, overrides)

    def __repr__(self):
        return f"FileFactory({self.ref!r})"


def load_factory(ref: str):
    """Return ``(factory, label)`` for a model reference.

    ``ref`` is one of: the name of a bundled model (``"rotor"``, also spelt
    ``"optdisc.models.rotor"``); a path to a Python file (``"path/to/my_plant.py"``, optionally
    ``"path.py:factory"``); ``"package.module:factory"``, imported from the current directory
    first, then from ``sys.path`` (``":factory"`` may be omitted for ``make_plant``); a path to
    an FMI 2.0 Model Exchange FMU (``"plant.fmu"``, optionally with the query of
    :func:`optdisc.model.fmi.fmu_reference`); or a path to a linear model file
    (``"ss.json"``, ``"ss.npz"``).
    """
    if not isinstance(ref, str) or not ref.strip():
        raise ModelNotFoundError(f"empty model reference {ref!r}")
    if is_fmu_reference(ref) or is_linear_file_reference(ref):
        factory = FileFactory(ref)
        return factory, factory.path.stem
    target, _, factory_name = ref.partition(":") if not _is_windows_drive(ref) else (ref, "", "")
    factory_name = factory_name or DEFAULT_FACTORY
    path = Path(target)
    if target.startswith(MODELS_PACKAGE + "."):
        bundled = target[len(MODELS_PACKAGE) + 1:]  # "optdisc.models.rotor[:factory]"
    else:
        bundled = target if ":" not in ref else None  # "rotor"; "rotor:f" is a module name
    if target.endswith(".py") or path.is_file():
        if not path.is_file():
            raise ModelNotFoundError(f"model file {target!r} does not exist")
        module = _module_from_path(path.resolve())
        label = path.stem
    elif bundled in known_models():
        module = _bundled_module(bundled)
        label = bundled
    elif "." in target or ":" in ref:
        try:
            module = _import_module(target)
        except ImportError as exc:
            raise ModelNotFoundError(f"cannot import model module {target!r}: {exc}") from None
        label = target.rsplit(".", 1)[-1]
    else:
        known = known_models()
        raise ModelNotFoundError(
            f"unknown model {target!r}. Known models: {', '.join(known) or '(none)'}; "
            "or give a path to a .py file or package.module:factory"
        )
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
    overrides = check_overrides(factory, label, overrides)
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


def check_overrides(factory, label: str, overrides: Mapping[str, object] | None) -> dict:
    """``overrides`` as a dict the factory accepts: each name one of its keyword parameters
    (unless it takes ``**kwargs``), a string parsed as a number where the default is one.

    Raises
    ------
    ConfigError, UnknownParameterError, ParameterValueError
    """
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
    return overrides
