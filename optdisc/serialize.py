"""JSON of results: plain values (numpy arrays as lists, inf/nan as null) written and read
back, and the software versions a result was computed with."""

from __future__ import annotations

import json
import platform
import sys
from collections.abc import Mapping
from pathlib import PurePath

import numpy as np

from .errors import SerializationError

__all__ = ["jsonable", "dumps", "emit_json", "read_json", "software_versions"]


def jsonable(obj):
    """``obj`` with numpy arrays and scalars as plain lists and numbers, non-finite floats as
    ``None``, complex numbers as ``[re, im]``, paths as strings and mapping keys as strings.

    Raises
    ------
    SerializationError
        ``obj`` holds a value with no JSON form (an arbitrary object).
    """
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (complex, np.complexfloating)):
        return [float(obj.real), float(obj.imag)]
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    if isinstance(obj, PurePath):
        return str(obj)
    raise SerializationError(f"jsonable: {type(obj).__name__} {_short(obj)} has no JSON form "
                             "(numbers, strings, booleans, None, numpy arrays and scalars, "
                             "paths, and dicts, lists and tuples of them have)")


def _short(obj) -> str:
    text = repr(obj)
    return text if len(text) <= 60 else text[:57] + "..."


def dumps(obj, **kwargs) -> str:
    """``json.dumps(jsonable(obj))`` with ``allow_nan=False`` (strict JSON)."""
    return json.dumps(jsonable(obj), allow_nan=False, **kwargs)


def emit_json(obj, stream=None) -> None:
    """Print ``obj`` as one JSON object (numpy arrays become nested lists, inf/nan null)."""
    stream = stream or sys.stdout
    json.dump(jsonable(obj), stream, indent=2, allow_nan=False)
    stream.write("\n")


def read_json(path, what: str = "JSON file"):
    """The JSON document in ``path`` (as :func:`dumps` and :func:`emit_json` write it).

    Raises
    ------
    ConfigError
        ``path`` is missing, unreadable or not JSON (the message names ``what`` and the path).
    """
    from pathlib import Path

    from .errors import ConfigError

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} {str(p)!r} does not exist (or is not a file)")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{what} {str(p)!r} is not readable JSON: {exc}") from None


def software_versions() -> dict:
    """Versions of python, numpy, scipy, casadi, control, matplotlib and optdisc, and the
    platform."""
    import casadi
    import control
    import matplotlib
    import scipy

    from ._version import __version__

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "control": control.__version__,
        "matplotlib": matplotlib.__version__,
        "optdisc": __version__,
        "platform": platform.platform(),
    }
