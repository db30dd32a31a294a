"""A linear model from a file: ``A, B, C, D`` (and optionally names, units and the operating
point) written by another tool, as JSON or as a NumPy ``.npz`` archive.

The file becomes a :class:`LinearFilePlant`: a :class:`optdisc.Plant` whose equations are
exactly linear, ``f = A (x - x0) + B (u - u0)``, ``h = y0 + C (x - x0) + D (u - u0)``, so
that its trim is the operating point and its linearization the file's matrices, and J, the
designs and the comparisons work on it as on any plant. Commands that need the nonlinear
plant (``simulate``, ``codegen``, ``fmu``) refuse it.

Keys (JSON object or ``.npz`` arrays): ``A`` (n x n), ``B`` (n x m), ``C`` (p x n) are
required; ``D`` (p x m, default zeros), ``x0`` (n), ``u0`` (m), ``y0`` (p) (default zeros),
``state_names``, ``input_names``, ``output_names`` (lists of names, defaults ``x0..``,
``u0..``, ``y0..``), ``state_units``, ``input_units``, ``output_units`` (lists of units in
the same order), ``name`` and ``description`` are optional. A JSON document written by
``optdisc trim --json`` (``"kind": "trim"``) is read as such a file; any other unknown key is
refused.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import LinearModelFileError, ModelNotFoundError, OptdiscError, PlantKindError
from .plant import Plant, SignalInfo, TrimSpec

__all__ = ["LinearFilePlant", "load_linear_file", "is_linear_file_reference",
           "LINEAR_FILE_SUFFIXES"]

#: File suffixes read as linear models.
LINEAR_FILE_SUFFIXES = (".json", ".npz")

_MATRICES = ("A", "B", "C", "D")
_VECTORS = ("x0", "u0", "y0")
_NAMES = ("state_names", "input_names", "output_names")
_UNITS = ("state_units", "input_units", "output_units")
_TEXT = ("name", "description")
_KNOWN = _MATRICES + _VECTORS + _NAMES + _UNITS + _TEXT


def is_linear_file_reference(ref: str) -> bool:
    """True when the model reference ``ref`` is a path ending in ``.json`` or ``.npz``."""
    return isinstance(ref, str) and ref.lower().endswith(LINEAR_FILE_SUFFIXES)


class LinearFilePlant(Plant):
    """A plant given by its linearization only (:func:`load_linear_file`).

    Attributes
    ----------
    source : Path
        The file it was read from.
    """

    def __init__(self, *args, source: Path, **kwargs):
        super().__init__(*args, **kwargs)
        self.source = Path(source)

    def __repr__(self):
        return f"LinearFilePlant({str(self.source)!r}, n={self.n}, m={self.m}, p={self.p})"

    @property
    def origin(self) -> str:
        """``linear model file 'PATH'``: the plant in messages."""
        return f"linear model file {str(self.source)!r}"

    def _refuse(self, purpose: str):
        raise PlantKindError(
            f"{purpose} needs the nonlinear plant, and {str(self.source)!r} is a linear model "
            "file (A, B, C, D only): its equations hold near the operating point only; give "
            "the model itself (a .py model or an FMU)")

    def check_nonlinear(self, purpose: str) -> None:
        """Refuse ``purpose``: a linear model file has no nonlinear equations."""
        self._refuse(purpose)

    def check_expressions(self, purpose: str) -> None:
        """Refuse ``purpose``: a linear model file has no nonlinear equations."""
        self._refuse(purpose)


def _read(path: Path) -> dict:
    where = f"linear model file {str(path)!r}"
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise LinearModelFileError(f"{where} is not readable JSON: {exc}") from None
        if not isinstance(data, dict):
            raise LinearModelFileError(f"{where} must hold one JSON object with keys A, B, C "
                                       f"(D, ...), got {type(data).__name__}")
        if data.get("kind") == "trim":  # optdisc trim --json: its report keys are extra
            data = {k: v for k, v in data.items() if k in _KNOWN or k == "model"}
            if "model" in data:
                data.setdefault("name", data.pop("model"))
        return data
    try:
        with np.load(path, allow_pickle=False) as archive:
            return {k: archive[k] for k in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise LinearModelFileError(f"{where} is not a readable .npz archive: {exc}") from None


def _matrix(data, key, shape, where) -> np.ndarray:
    try:
        M = np.array(data[key], dtype=float)
    except (TypeError, ValueError):
        raise LinearModelFileError(f"{where}: {key} must be a matrix of numbers") from None
    if M.ndim == 1 and shape[0] == 1 and shape[1] is not None:
        M = M.reshape(1, -1)
    if M.ndim != 2 or M.shape[0] != shape[0] or (shape[1] is not None and M.shape[1] != shape[1]):
        want = f"{shape[0]} x {shape[1] if shape[1] is not None else 'm'}"
        raise LinearModelFileError(f"{where}: {key} has shape {M.shape}, expected {want}")
    _finite(M, key, where)
    return M


def _finite(M, key, where):
    bad = np.argwhere(~np.isfinite(np.atleast_1d(M)))
    if bad.size:
        idx = tuple(int(i) for i in bad[0])
        raise LinearModelFileError(f"{where}: {key}{list(idx)} = {np.atleast_1d(M)[idx]} is not "
                                   "finite")


def _vector(data, key, size, where) -> np.ndarray:
    if key not in data:
        return np.zeros(size)
    try:
        v = np.array(data[key], dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise LinearModelFileError(f"{where}: {key} must be a list of numbers") from None
    if v.size != size:
        raise LinearModelFileError(f"{where}: {key} has {v.size} entries, expected {size}")
    _finite(v, key, where)
    return v


def _strings(data, key, size, where) -> tuple[str, ...] | None:
    if key not in data:
        return None
    value = data[key]
    items = [value] if isinstance(value, str) else list(np.asarray(value).reshape(-1))
    if not all(isinstance(s, (str, np.str_)) for s in items):
        raise LinearModelFileError(f"{where}: {key} must be a list of strings")
    if len(items) != size:
        raise LinearModelFileError(f"{where}: {key} has {len(items)} entries "
                                   f"{[str(s) for s in items]}, expected {size}")
    return tuple(str(s) for s in items)


def load_linear_file(path, overrides=None) -> LinearFilePlant:
    """The plant of the linear model file at ``path`` (see the module docstring for its
    keys).

    Raises
    ------
    ModelNotFoundError
        No file at ``path``.
    LinearModelFileError
        The file is unreadable, lacks ``A``, ``B`` or ``C``, has an unknown key, an entry of
        the wrong shape or length, or a non-finite number; ``overrides`` are given (the file
        has no parameters). The message names the file and the key.
    """
    path = Path(path)
    where = f"linear model file {str(path)!r}"
    if not path.is_file():
        raise ModelNotFoundError(f"{where} does not exist")
    if overrides:
        raise LinearModelFileError(f"{where} has no parameters to --set "
                                   f"({', '.join(map(str, overrides))})")
    data = _read(path)
    unknown = sorted(set(data) - set(_KNOWN))
    if unknown:
        raise LinearModelFileError(f"{where}: unknown key(s) {', '.join(unknown)}; the keys "
                                   f"are {', '.join(_KNOWN)}")
    missing = [k for k in ("A", "B", "C") if k not in data]
    if missing:
        raise LinearModelFileError(f"{where} lacks the key(s) {', '.join(missing)} (A, B and C "
                                   "are required; D defaults to zeros)")
    A0 = np.array(data["A"], dtype=object)
    n = A0.shape[0] if A0.ndim >= 1 else 0
    A = _matrix(data, "A", (n, n), where)
    B = _matrix(data, "B", (n, None), where)
    m = B.shape[1]
    C0 = np.array(data["C"], dtype=object)
    p = (C0.shape[0] if C0.ndim == 2 else 1) if C0.ndim >= 1 else 0
    C = _matrix(data, "C", (p, n), where)
    D = _matrix(data, "D", (p, m), where) if "D" in data else np.zeros((p, m))
    if min(n, m, p) == 0:
        raise LinearModelFileError(f"{where}: needs states, inputs and outputs; A, B, C give "
                                   f"n={n}, m={m}, p={p}")
    x0, u0, y0 = (_vector(data, k, s, where) for k, s in zip(_VECTORS, (n, m, p)))
    names = [_strings(data, k, s, where) for k, s in zip(_NAMES, (n, m, p))]
    units = [_strings(data, k, s, where) for k, s in zip(_UNITS, (n, m, p))]
    for k in _TEXT:
        if k in data and not isinstance(data[k], (str, np.str_, np.ndarray)):
            raise LinearModelFileError(f"{where}: {k} must be a string")
    name = str(data.get("name", path.stem))
    defaults = (tuple(f"x{i}" for i in range(n)), tuple(f"u{i}" for i in range(m)),
                tuple(f"y{i}" for i in range(p)))
    names = [given or default for given, default in zip(names, defaults)]
    signals = {}
    for group, group_units in zip(names, units):
        for nm, unit in zip(group, group_units or ()):
            if unit:
                signals[nm] = SignalInfo(unit)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    dx, du = x - ca.DM(x0), u - ca.DM(u0)
    rhs = ca.mtimes(ca.DM(A), dx) + ca.mtimes(ca.DM(B), du)
    out = ca.DM(y0) + ca.mtimes(ca.DM(C), dx) + ca.mtimes(ca.DM(D), du)
    trim = TrimSpec(fixed=dict(zip(names[1], map(float, u0))),
                    guess=dict(zip(names[0], map(float, x0))))
    text = str(data.get("description", "")) or (
        f"linear model read from {path.name} (A, B, C, D at an operating point)")
    try:
        return LinearFilePlant(x, u, rhs, out, source=path, name=name, state_names=names[0],
                               input_names=names[1], output_names=names[2], trim=trim,
                               description=text, signals=signals)
    except OptdiscError as exc:  # the Plant's checks: names repeated, no input dependence
        raise LinearModelFileError(f"{where}: {exc}") from None

