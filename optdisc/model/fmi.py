"""FMI 2.0 Model Exchange FMUs as plants: the modelDescription read and checked by FMPy, the
equations evaluated by CasADi's ``DaeBuilder`` FMU import.

:func:`read_fmu` reads and validates an FMU (:class:`FmuDescription`: its identity and its
states, inputs, outputs and parameters with value references, units, descriptions, start and
nominal values). :func:`load_fmu_plant` turns it into an :class:`FmuPlant`, an
:class:`optdisc.Plant` on CasADi ``MX`` symbols whose right-hand side and outputs are one
CasADi Function calling the FMU's binary (it sets the states and inputs and reads the
derivatives and outputs by their value references). Its trim is
CasADi's Newton rootfinder, as for every plant; its Jacobians come from the FMU's
``fmi2GetDirectionalDerivative`` where the FMU provides it, otherwise from central
differences with a step chosen from the nominal values and an error estimate
(:attr:`optdisc.Linearization.error_estimate`), with the Jacobians moved by it
(:attr:`optdisc.Linearization.displaced`) from which the accuracy guard estimates J's error
from the linearization (:attr:`optdisc.fidelity.Fidelity.J_linearization_error`).

A model reference (``MODEL`` of every command) that ends in ``.fmu`` is an FMU plant; the
choice of inputs, outputs, trim and Jacobian rides in the reference as a query,
``plant.fmu?inputs=F&trim-fix=y%3D0.1`` (:func:`fmu_reference`, :func:`parse_fmu_reference`),
so that maps and envelopes, which load the plant point by point, build the same plant.

Not supported (refused by :func:`read_fmu`, naming the file): FMI 1.0 and 3.0,
co-simulation-only FMUs, FMUs with event indicators (state events); an FMU's time events and
algebraic loops are not visible in its modelDescription and are not handled.
"""

from __future__ import annotations

import difflib
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from urllib.parse import parse_qsl, urlencode
from xml.etree import ElementTree

import casadi as ca
import numpy as np

from ..errors import (
    FmuError,
    ModelNotFoundError,
    ParameterValueError,
    PlantKindError,
    TrimError,
    UnknownParameterError,
    message_line,
)
from .parameters import Parameter, is_parameter_name, parse_value
from .plant import (
    Linearization,
    OperatingPoint,
    Plant,
    SignalInfo,
    TrimSpec,
    make_linearization,
)

__all__ = ["FmuVariable", "FmuDescription", "FmuSelection", "FmuPlant", "read_fmu",
           "load_fmu_plant", "fmu_reference", "parse_fmu_reference", "is_fmu_reference",
           "parse_trim_fix", "JACOBIANS"]

#: How an FMU plant's Jacobians are computed: ``auto`` (directional derivatives where the FMU
#: provides them, else central differences), ``directional`` (required), ``differences``.
JACOBIANS = ("auto", "directional", "differences")


@dataclass(frozen=True)
class FmuVariable:
    """One real variable of an FMU's modelDescription.

    ``start`` and ``nominal`` are ``None`` where the modelDescription gives none; ``min`` and
    ``max`` likewise.
    """

    name: str
    value_reference: int
    causality: str
    variability: str
    unit: str = ""
    description: str = ""
    start: float | None = None
    nominal: float | None = None
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class FmuDescription:
    """What :func:`read_fmu` reads from an FMU and checks.

    ``states`` and ``derivatives`` are in the order of the modelDescription's
    ``<Derivatives>`` (the order of ``fmi2GetDerivatives``); ``inputs`` and ``parameters`` are
    the real variables of causality ``input`` and ``parameter``; ``outputs`` the real
    variables of ``<Outputs>``.
    """

    path: Path
    fmi_version: str
    model_name: str
    model_identifier: str
    guid: str
    generation_tool: str
    description: str
    provides_directional_derivative: bool
    states: tuple[FmuVariable, ...]
    derivatives: tuple[FmuVariable, ...]
    inputs: tuple[FmuVariable, ...]
    outputs: tuple[FmuVariable, ...]
    parameters: tuple[FmuVariable, ...]
    platform: str

    def variable(self, name: str) -> FmuVariable:
        """The state, input, output or parameter ``name``.

        Raises
        ------
        UnknownParameterError
            No variable of that name; the message names the file and lists the known ones.
        """
        for group in (self.states, self.inputs, self.outputs, self.parameters):
            for v in group:
                if v.name == name:
                    return v
        known = [v.name for g in (self.states, self.inputs, self.outputs, self.parameters)
                 for v in g]
        raise UnknownParameterError(f"FMU {str(self.path)!r} has no variable {name!r}. Known "
                                    f"variables: {', '.join(known)}")


@dataclass(frozen=True)
class FmuSelection:
    """Which part of an FMU becomes the plant, and how it is trimmed and linearized.

    Parameters
    ----------
    inputs, outputs : tuple of str, optional
        The FMU inputs and outputs the plant has (default: all); the other inputs are held at
        their start values.
    trim_free : tuple of str
        Inputs the trim solves for (the others are held at their start values).
    trim_fix : tuple of (str, float)
        States, inputs or outputs the trim holds at a value (a fixed output is one trim
        equation ``y - value = 0``).
    jacobian : str
        One of :data:`JACOBIANS`.
    """

    inputs: tuple[str, ...] | None = None
    outputs: tuple[str, ...] | None = None
    trim_free: tuple[str, ...] = ()
    trim_fix: tuple[tuple[str, float], ...] = ()
    jacobian: str = "auto"


def _float(text) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _variable(v) -> FmuVariable:
    return FmuVariable(name=str(v.name), value_reference=int(v.valueReference),
                       causality=str(v.causality), variability=str(v.variability),
                       unit=str(v.unit or ""), description=str(v.description or ""),
                       start=_float(v.start), nominal=_float(v.nominal), min=_float(v.min),
                       max=_float(v.max))


def _fmpy():
    try:
        import fmpy
        from fmpy.model_description import read_model_description
    except ImportError:
        raise FmuError("reading an FMU needs FMPy: pip install optdisc[fmu] (or pip install "
                       "fmpy)") from None
    return fmpy, read_model_description


def read_fmu(path) -> FmuDescription:
    """Read and check the FMU at ``path`` as a Model Exchange plant.

    Raises
    ------
    ModelNotFoundError
        No file at ``path``.
    FmuError
        The file is not a zip archive, has no or a malformed ``modelDescription.xml``, is not
        FMI 2.0, has no Model Exchange interface, has event indicators, has no states, or has
        no binary for this platform; the message names the file.
    """
    path = Path(path)
    where = f"FMU {str(path)!r}"
    if not path.is_file():
        raise ModelNotFoundError(f"{where} does not exist")
    st = path.stat()
    key = (str(path), str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _DESCRIPTIONS:
        _DESCRIPTIONS[key] = _read_fmu(path, where)
    return _DESCRIPTIONS[key]


#: FMUs already read and checked, by (path as given, resolved path, modification time, size):
#: a map or an envelope loads the plant once per point.
_DESCRIPTIONS: dict = {}


def _read_fmu(path: Path, where: str) -> FmuDescription:
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError) as exc:
        raise FmuError(f"{where} is not a readable zip archive ({exc}); an FMU is a zip file "
                       "of modelDescription.xml and binaries/") from None
    if bad is not None:
        raise FmuError(f"{where}: the archive member {bad!r} is corrupt")
    if "modelDescription.xml" not in names:
        raise FmuError(f"{where} has no modelDescription.xml at the top of its archive")
    # the version first, from the root element: FMPy validates each version by its own rules
    try:
        with zipfile.ZipFile(path) as archive:
            root = ElementTree.fromstring(archive.read("modelDescription.xml"))
    except ElementTree.ParseError as exc:
        raise FmuError(f"{where}: its modelDescription.xml is not well-formed XML: "
                       f"{exc}") from None
    version = str(root.get("fmiVersion"))
    if version != "2.0":
        raise FmuError(f"{where} is an FMI {version} FMU; optdisc loads FMI 2.0 Model "
                       "Exchange FMUs only (FMI 1.0 and 3.0 are not supported)")
    fmpy, read_model_description = _fmpy()
    try:
        md = read_model_description(str(path), validate=True)
    except Exception as exc:  # FMPy's schema and consistency checks
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        detail = "; ".join(lines[:4]) or type(exc).__name__
        raise FmuError(f"{where}: its modelDescription.xml is malformed: {detail}") from None
    if md.modelExchange is None:
        raise FmuError(f"{where} is a co-simulation-only FMU: it has no Model Exchange "
                       "interface, so its derivatives cannot be read; export the model as a "
                       "Model Exchange FMU")
    if int(md.numberOfEventIndicators or 0) > 0:
        raise FmuError(f"{where} has {md.numberOfEventIndicators} event indicators (state "
                       "events): the formula steps fixed frames and cannot locate events; "
                       "optdisc loads continuous FMUs without events only")
    ident = str(md.modelExchange.modelIdentifier)
    platform = str(fmpy.platform)
    binary = f"binaries/{platform}/{ident}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/")
                       and n.count("/") >= 2 and n.split("/")[1]})
        raise FmuError(f"{where} has no binary for this platform ({binary}); it has binaries "
                       f"for: {', '.join(have) or '(none)'}")
    derivatives = tuple(_variable(d.variable) for d in md.derivatives)
    if not derivatives:
        raise FmuError(f"{where} has no continuous states (an empty <Derivatives>)")
    states = tuple(_variable(d.variable.derivative) for d in md.derivatives)
    real = [v for v in md.modelVariables if v.type == "Real"]
    return FmuDescription(
        path=path, fmi_version=version, model_name=str(md.modelName),
        model_identifier=ident, guid=str(md.guid),
        generation_tool=str(md.generationTool or ""), description=str(md.description or ""),
        provides_directional_derivative=bool(md.modelExchange.providesDirectionalDerivative),
        states=states, derivatives=derivatives,
        inputs=tuple(_variable(v) for v in real if v.causality == "input"),
        outputs=tuple(_variable(o.variable) for o in md.outputs if o.variable.type == "Real"),
        parameters=tuple(_variable(v) for v in real if v.causality == "parameter"),
        platform=platform)


# -- the model reference ------------------------------------------------------------------

def is_fmu_reference(ref: str) -> bool:
    """True when the model reference ``ref`` names an FMU (a path ending in ``.fmu``, with or
    without a selection query)."""
    return isinstance(ref, str) and ref.partition("?")[0].lower().endswith(".fmu")


def fmu_reference(path, selection: FmuSelection | None = None) -> str:
    """The model reference of the FMU at ``path`` with ``selection``: the path, and the
    choices that differ from the defaults as a query (``plant.fmu?inputs=F,G``)."""
    s = selection or FmuSelection()
    pairs = []
    if s.inputs is not None:
        pairs.append(("inputs", ",".join(s.inputs)))
    if s.outputs is not None:
        pairs.append(("outputs", ",".join(s.outputs)))
    if s.trim_free:
        pairs.append(("trim-free", ",".join(s.trim_free)))
    if s.trim_fix:
        pairs.append(("trim-fix", ",".join(f"{k}={v!r}" for k, v in s.trim_fix)))
    if s.jacobian != "auto":
        pairs.append(("jacobian", s.jacobian))
    return str(path) + ("?" + urlencode(pairs) if pairs else "")


def _names_list(text: str, what: str, ref: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise ParameterValueError(f"FMU reference {ref!r}: {what} lists no names")
    return names


def parse_trim_fix(items: Sequence[str], what: str = "--trim-fix") -> tuple[tuple[str, float],
                                                                          ...]:
    """``["y=0.1", "v=0"]`` as ``(("y", 0.1), ("v", 0.0))``.

    Raises
    ------
    ParameterValueError
        An item is not ``NAME=VALUE`` with a finite number.
    """
    out = []
    for item in items:
        name, eq, value = str(item).partition("=")
        if not eq or not name.strip():
            raise ParameterValueError(f"{what} expects NAME=VALUE, got {item!r}")
        out.append((name.strip(), parse_value(name.strip(), value.strip())))
    return tuple(out)


def parse_fmu_reference(ref: str) -> tuple[Path, FmuSelection]:
    """The path and the :class:`FmuSelection` of an FMU model reference.

    Raises
    ------
    ParameterValueError
        An unknown query key, an empty name list, a bad ``trim-fix`` value or ``jacobian``.
    """
    path, _, query = ref.partition("?")
    fields_ = {}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query)):
        if key in ("inputs", "outputs", "trim-free"):
            fields_[key.replace("-", "_")] = _names_list(value, key, ref)
        elif key == "trim-fix":
            fields_["trim_fix"] = parse_trim_fix(_names_list(value, key, ref), "trim-fix")
        elif key == "jacobian":
            if value not in JACOBIANS:
                raise ParameterValueError(f"FMU reference {ref!r}: jacobian must be one of "
                                          f"{', '.join(JACOBIANS)}, got {value!r}")
            fields_["jacobian"] = value
        else:
            raise ParameterValueError(f"FMU reference {ref!r}: unknown key {key!r} (known: "
                                      "inputs, outputs, trim-free, trim-fix, jacobian)")
    return Path(path), FmuSelection(**fields_)


# -- the plant ----------------------------------------------------------------------------

#: DaeBuilder instances by (resolved path, modification time, size): a map or an envelope
#: builds the plant once per point, and the import (unzipping, parsing, loading the binary)
#: costs more than the plant. Each build sets every parameter before creating its Function,
#: which is a snapshot of the instance.
_BUILDERS: dict = {}


def _builder(desc: FmuDescription):
    st = desc.path.stat()
    key = (str(desc.path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _BUILDERS:
        try:
            _BUILDERS[key] = ca.DaeBuilder(desc.model_identifier, str(desc.path.resolve()))
        except RuntimeError as exc:
            raise FmuError(f"FMU {str(desc.path)!r}: CasADi cannot import it: "
                           f"{message_line(exc)}") from None
    return _BUILDERS[key]


class FmuPlant(Plant):
    """A plant whose equations are an FMU's: a :class:`optdisc.Plant` on ``MX`` symbols whose
    ``rhs`` and ``outputs`` call the FMU binary.

    Built by :func:`load_fmu_plant`. Besides a Plant's members it records where it came from,
    for exporters and reports.

    Attributes
    ----------
    fmu : FmuDescription
        The FMU read by :func:`read_fmu`.
    selection : FmuSelection
        The inputs, outputs, trim and Jacobian choice it was built with.
    parameter_values : dict of str to float
        Every real parameter of the FMU as set (start values with the overrides applied).
    held_inputs : dict of str to float
        The FMU inputs that are not inputs of the plant, at the values they are held at.
    jacobian : str
        ``"directional"`` or ``"differences"``: how :meth:`linearize` computes ``A, B, C, D``.
    """

    def __init__(self, states, inputs, rhs, outputs, *, fmu: FmuDescription,
                 selection: FmuSelection, parameter_values: Mapping[str, float],
                 held_inputs: Mapping[str, float], jacobian: str, nominal_x, nominal_u,
                 **plant):
        super().__init__(states, inputs, rhs, outputs, **plant)
        self.fmu = fmu
        self.selection = selection
        self.parameter_values = dict(parameter_values)
        self.held_inputs = dict(held_inputs)
        self.jacobian = jacobian
        self._nominal = np.concatenate([nominal_x, nominal_u])

    def __repr__(self):
        return f"FmuPlant({str(self.fmu.path)!r}, n={self.n}, m={self.m}, p={self.p})"

    def check_expressions(self, purpose: str) -> None:
        """Refuse ``purpose``: an FMU plant's equations are the FMU's binary, not CasADi
        expressions that C code can be generated from."""
        raise PlantKindError(
            f"{purpose} needs the plant's CasADi expressions, and the plant "
            f"{self.name!r} is the FMU {str(self.fmu.path)!r}, whose equations are its "
            "binary; give the model as CasADi equations (a .py model)")

    @property
    def origin(self) -> str:
        """``FMU 'PATH'``: the plant in messages."""
        return f"FMU {str(self.fmu.path)!r}"

    def _where(self) -> str:
        return self.origin

    def _evaluate(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        """``f(x, u)`` and ``h(x, u)`` from the FMU, each finite, or an :class:`FmuError`
        naming the first non-finite derivative or output."""
        try:
            f = self.rhs_function(x, u).full().reshape(-1)
            h = self.output_function(x, u).full().reshape(-1)
        except RuntimeError as exc:
            raise FmuError(f"{self._where()}: a call into the FMU failed (fmi2Error) at "
                           f"{_point(self, x, u)}: {message_line(exc)}") from None
        derivatives = [d.name for d in self.fmu.derivatives]
        for values, names, what in ((f, derivatives, "derivative"),
                                    (h, list(self.output_names), "output")):
            bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
            if bad:
                raise FmuError(f"{self._where()}: the {what} {names[bad[0]]} is "
                               f"{values[bad[0]]} at {_point(self, x, u)}")
        return f, h

    def trim(self, spec: TrimSpec | None = None, *, tol: float = 1e-10,
             max_iter: int = 100) -> OperatingPoint:
        """:meth:`optdisc.Plant.trim`, with the FMU evaluated at the starting guess first.

        Raises
        ------
        FmuError
            The FMU fails (``fmi2Error``) or returns non-finite derivatives at the guess.
        TrimError
            As :meth:`optdisc.Plant.trim`; the message names the FMU file.
        """
        use = self.trim_spec if spec is None else self._as_trim_spec(spec)
        self._check_trim_spec(use)
        values = {**{k: 0.0 for k in self.state_names + self.input_names},
                  **{k: float(v) for k, v in use.guess.items()},
                  **{k: float(v) for k, v in use.fixed.items()}}
        x = np.array([values[k] for k in self.state_names])
        u = np.array([values[k] for k in self.input_names])
        self._evaluate(x, u)
        try:
            return super().trim(use, tol=tol, max_iter=max_iter)
        except TrimError as exc:
            raise TrimError(f"{self._where()}: {exc}") from None

    def linearize(self, point: OperatingPoint | tuple | None = None) -> Linearization:
        """``A, B, C, D`` at ``point`` (default: the default trim) from the FMU's directional
        derivatives, or by central differences (:attr:`jacobian`).

        The central differences of step ``h_j = eps^(1/3) max(|z_j|, nominal_j)`` per
        variable ``z_j`` (``nominal_j`` the modelDescription's nominal value, else 1) are
        extrapolated with those of step ``2 h_j`` (Richardson). The error estimate of an entry
        is the difference between the two, plus the rounding bound ``8 eps F / h_j`` (``F``
        the largest magnitude of ``f`` and ``h`` at the points evaluated), plus ``1.5 d_i /
        h_j`` for noise in the row's function (tables, internal solvers), ``d_i`` the largest
        magnitude of its fourth difference over the columns (``h_j^4`` times a fourth
        derivative where the function is smooth; noise of size ``d`` moves the extrapolated
        difference by at most ``1.5 d / h_j``); ``error_estimate`` is the largest.
        ``displaced`` moves each entry by its own estimate towards the step-``h`` difference:
        J evaluated with the derivatives by each variable so moved estimates J's error from
        the linearization, and the accuracy guard refuses a J whose estimate exceeds
        :data:`optdisc.fidelity.LINEARIZATION_RTOL` of J (a relative test, so scaling the
        FMU's outputs does not change the verdict; a test on the Jacobian's own entries would
        compare entries of different units).

        Raises
        ------
        FmuError
            A call into the FMU fails or returns non-finite values.
        """
        if point is None:
            point = self.trim()
        x0, u0 = (point.x0, point.u0) if isinstance(point, OperatingPoint) else point
        x0 = self._vec(x0, self.n, "x0")
        u0 = self._vec(u0, self.m, "u0")
        if self.jacobian == "directional":
            try:
                lin = super().linearize((x0, u0))
            except RuntimeError as exc:
                raise FmuError(f"{self._where()}: fmi2GetDirectionalDerivative failed at "
                               f"{_point(self, x0, u0)}: {message_line(exc)}") from None
            return replace(lin, method="directional derivatives")
        z0 = np.concatenate([x0, u0])
        n = self.n
        eps = np.finfo(float).eps
        center = np.concatenate(self._evaluate(x0, u0))
        cols, errors, lower, steps, fourth = [], [], [], [], []
        for j in range(z0.size):
            h = eps ** (1 / 3) * max(abs(z0[j]), self._nominal[j])
            values = {0: center}
            for k in (-2, -1, 1, 2):
                z = z0.copy()
                z[j] += k * h
                f, y = self._evaluate(z[:n], z[n:])
                values[k] = np.concatenate([f, y])
            d1 = (values[1] - values[-1]) / (2 * h)
            d2 = (values[2] - values[-2]) / (4 * h)
            scale = max(float(np.max(np.abs(v))) for v in values.values())
            cols.append((4 * d1 - d2) / 3)
            errors.append(np.abs(d1 - d2) + 8 * eps * scale / h)
            lower.append(np.where(d1 >= d2, 1.0, -1.0))
            steps.append(h)
            fourth.append(np.abs(values[2] - 4 * values[1] + 6 * values[0] - 4 * values[-1]
                                 + values[-2]))
        J = np.column_stack(cols)
        # the noise of each row (tables, internal solvers): its largest fourth difference
        # over the columns, which is h^4 times a fourth derivative where the row is smooth;
        # noise of that size moves the extrapolated difference by up to 1.5 noise / h
        noise = np.max(np.column_stack(fourth), axis=1)
        err = np.column_stack(errors) + 1.5 * np.outer(noise, 1.0 / np.asarray(steps))
        moved = J + np.column_stack(lower) * err

        def blocks(M):
            return M[:n, :n], M[:n, n:], M[n:, :n], M[n:, n:]

        return make_linearization(self.name, *blocks(J), x0, u0, self.state_names,
                                  self.input_names, self.output_names,
                                  method="central differences",
                                  error_estimate=float(np.max(err)),
                                  displaced=blocks(moved), origin=self.origin)


def _point(plant, x, u) -> str:
    return ", ".join(f"{k}={float(v):.6g}" for k, v in
                     zip(plant.state_names + plant.input_names, list(x) + list(u)))


def load_fmu_plant(path, overrides: Mapping[str, object] | None = None,
                   selection: FmuSelection | None = None) -> FmuPlant:
    """The plant of the FMI 2.0 Model Exchange FMU at ``path``.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    overrides : mapping name -> number or str, optional
        Values of the FMU's real parameters (``--set NAME=VALUE``).
    selection : FmuSelection, optional
        Inputs, outputs, trim and Jacobian choice (default: every input and output, the trim
        at the inputs' start values from the states' start values, directional derivatives
        where the FMU provides them).

    Returns
    -------
    FmuPlant

    Raises
    ------
    ModelNotFoundError, FmuError
        As :func:`read_fmu`; CasADi cannot import the FMU.
    UnknownParameterError
        An override, input, output or trim name the FMU does not have; the message names the
        file and lists the known names.
    ParameterValueError
        A value that is not a finite number; ``jacobian="directional"`` for an FMU without
        directional derivatives.
    """
    desc = read_fmu(path)
    sel = selection or FmuSelection()
    where = f"FMU {str(desc.path)!r}"
    if sel.jacobian not in JACOBIANS:
        raise ParameterValueError(f"jacobian must be one of {', '.join(JACOBIANS)}, got "
                                  f"{sel.jacobian!r}")
    if sel.jacobian == "directional" and not desc.provides_directional_derivative:
        raise ParameterValueError(f"{where} does not provide directional derivatives "
                                  "(providesDirectionalDerivative); use jacobian 'auto' or "
                                  "'differences'")
    jacobian = ("directional" if sel.jacobian != "differences"
                and desc.provides_directional_derivative else "differences")
    params = {v.name: v for v in desc.parameters}
    values = {k: (v.start if v.start is not None else 0.0) for k, v in params.items()}
    for key, value in dict(overrides or {}).items():
        if key not in params:
            close = difflib.get_close_matches(str(key), list(params), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else "."
            raise UnknownParameterError(
                f"{where} has no real parameter {key!r}{hint} Known parameters: "
                f"{', '.join(params) or '(none)'}")
        values[key] = parse_value(key, value)
    all_inputs = {v.name: v for v in desc.inputs}
    if not all_inputs:
        raise FmuError(f"{where} has no real inputs; a plant needs at least one input")
    outputs_all = {v.name: v for v in desc.outputs}
    chosen_in = _choose(sel.inputs, all_inputs, "input", where)
    chosen_out = _choose(sel.outputs, outputs_all, "output", where)
    if not chosen_out:
        raise FmuError(f"{where} has no real outputs; a plant needs at least one output")
    dae = _builder(desc)
    for k, v in values.items():
        dae.set(k, v)
    dae_x, dae_u, dae_y = list(dae.x()), list(dae.u()), list(dae.y())
    state_names = [v.name for v in desc.states]
    if dae_x != state_names:
        raise FmuError(f"{where}: CasADi reads the states {dae_x}, the modelDescription "
                       f"{state_names}")
    opts = {"uses_directional_derivatives": jacobian == "directional"}
    try:
        fn = dae.create("fmu", ["x", "u"], ["ode", "y"], opts)
    except RuntimeError as exc:
        raise FmuError(f"{where}: CasADi cannot create its function: {message_line(exc)}") from None
    x = ca.MX.sym("x", len(state_names))
    u = ca.MX.sym("u", len(chosen_in))
    start = {k: (v.start if v.start is not None else 0.0) for k, v in all_inputs.items()}
    held = {k: start.get(k, 0.0) for k in dae_u if k not in chosen_in}  # non-real: 0
    u_full = ca.vertcat(*[u[chosen_in.index(k)] if k in chosen_in else ca.MX(held[k])
                          for k in dae_u])
    out = fn(x=x, u=u_full)
    y_rows = [dae_y.index(k) for k in chosen_out]
    h = ca.vertcat(*[out["y"][i] for i in y_rows])
    spec = _trim_spec(desc, sel, h, state_names, chosen_in, chosen_out, start, where)
    signals = {v.name: _signal(v) for v in (*desc.states, *(all_inputs[k] for k in chosen_in),
                                             *(outputs_all[k] for k in chosen_out))}
    plant_params = {k: Parameter(k, values[k], params[k].unit, params[k].description)
                    for k in params if is_parameter_name(k)}
    tool = f" by {desc.generation_tool}" if desc.generation_tool else ""
    text = (f"FMU {desc.path.name} ({desc.model_name}, FMI {desc.fmi_version} Model Exchange"
            f"{tool})" + (f": {desc.description}" if desc.description else ""))
    return FmuPlant(
        x, u, out["ode"], h, fmu=desc, selection=sel, parameter_values=values,
        held_inputs=held, jacobian=jacobian,
        nominal_x=[_nominal(v) for v in desc.states],
        nominal_u=[_nominal(all_inputs[k]) for k in chosen_in],
        name=desc.model_name, state_names=state_names, input_names=chosen_in,
        output_names=chosen_out, parameters=plant_params, trim=spec, description=text,
        signals=signals)


def _nominal(v: FmuVariable) -> float:
    return abs(v.nominal) if v.nominal else 1.0


def _signal(v: FmuVariable) -> SignalInfo:
    lo, hi = v.min, v.max
    if lo is not None and hi is not None and not lo < hi:
        lo = hi = None
    return SignalInfo(v.unit, v.description, lo, hi)


def _choose(names, table: Mapping, what: str, where: str) -> list[str]:
    if names is None:
        return list(table)
    for k in names:
        if k not in table:
            raise UnknownParameterError(f"{where} has no real {what} {k!r}. Its {what}s: "
                                        f"{', '.join(table) or '(none)'}")
    if len(set(names)) != len(names):
        raise ParameterValueError(f"{where}: the {what}s {list(names)} repeat a name")
    return list(names)


def _trim_spec(desc, sel, h, state_names, inputs, outputs, start, where) -> TrimSpec:
    for k in sel.trim_free:
        if k not in inputs:
            raise UnknownParameterError(f"{where}: --trim-free names {k!r}, which is not an "
                                        f"input of the plant ({', '.join(inputs)})")
    both = sorted(set(sel.trim_free) & {k for k, _ in sel.trim_fix})
    if both:
        raise ParameterValueError(f"{where}: {', '.join(both)} both free (--trim-free) and "
                                  "fixed (--trim-fix) in the trim")
    fixed = {k: start[k] for k in inputs if k not in sel.trim_free}
    equations = {}
    for k, value in sel.trim_fix:
        if k in state_names or k in inputs:
            fixed[k] = value
        elif k in outputs:
            equations[f"{k} = {value:g}"] = h[outputs.index(k)] - value
        else:
            raise UnknownParameterError(
                f"{where}: --trim-fix names {k!r}, which is neither a state, an input nor an "
                f"output of the plant ({', '.join(state_names + inputs + outputs)})")
    guess = {v.name: v.start for v in desc.states if v.start is not None}
    guess.update({k: start[k] for k in sel.trim_free})
    return TrimSpec(fixed=fixed, guess={k: v for k, v in guess.items() if k not in fixed},
                    equations=equations)
