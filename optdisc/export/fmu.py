"""FMI 2.0 Co-Simulation FMUs that run the nonlinear plant with a designed formula.

:func:`build_fmu` packs one real-time frame of the formula (the C of
:func:`optdisc.export.codegen.generate_c`) into a Functional Mock-up Unit any FMI 2.0 tool can load
(FMPy, Simulink, OpenModelica, dSPACE, NI VeriStand, ...):

* ``modelDescription.xml``: the model's inputs (causality ``input``, start at the trim) and
  outputs (``output``), the simulator states (``state.NAME``, local, start at the trim,
  settable before initialization, with the model's bounds as ``min``/``max``), the formula's
  coefficients (``formula.beta.NAME``) and the model parameters (``parameter.NAME``) as
  parameters whose only allowed value is the compiled one (``min = max = start``), a fixed
  communication step ``1/fs`` (``canHandleVariableCommunicationStepSize="false"``), units and
  descriptions where the model declares them, a GUID derived from the content, and the
  design's provenance (optdisc version, family, J, the spectral radius of the whole
  discretization and of its simulator block) in the description and in a vendor annotation;
* ``sources/``: the generated frame, the FMI glue and the FMI 2.0 headers copied from the
  installed FMPy package, listed as source files, so any FMI tool (e.g.
  ``fmpy.build.build_platform_binary``) can compile them;
* ``binaries/linux64/MODEL.so`` compiled with the system C compiler when there is one (on
  Linux x86-64); otherwise the FMU is a source FMU and the result says so.

``modelDescription.xml`` and the glue are rendered from the templates
``modelDescription.xml.in`` and ``fmi2.c.in`` (:mod:`optdisc.export.render`).

Variable names follow the structured naming convention: a model name that is not an FMI
identifier (``[A-Za-z_][A-Za-z0-9_]*``) is sanitized (other characters become ``_``, a leading
digit gets a ``_``), the original name goes into the variable's description, and the mapping
is returned in :attr:`FmuBuild.renamed`; names that collide after sanitizing are refused.

References: FMI 2.0.4 standard, https://fmi-standard.org; FMPy, https://github.com/CATIA-Systems/FMPy.

Examples
--------
>>> from optdisc import load_plant
>>> from optdisc.export.fmu import build_fmu
>>> fmu = build_fmu(load_plant("rotor"), 35.0, [1.5] * 4, 2, "rotor_ab2.fmu",
...                 formula="ab2")                                        # doctest: +SKIP
>>> import fmpy; fmpy.validate_fmu("rotor_ab2.fmu")                       # doctest: +SKIP
[]
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import casadi as ca
import numpy as np

from .._version import __version__
from ..errors import ConfigError, TemplateError, UnstableDesignError
from ..families.registry import get_family
from ..fidelity import evaluate, is_stable
from ..numerics.lyapunov import format_radius
from ..problem.augmented import check_fs, make_problem
from ..problem.environment import Environment
from .codegen import c_identifier, generate_c
from .render import render

__all__ = [
    "FmuBuild",
    "build_fmu",
    "check_fmu_path",
    "fmi_name",
    "coefficients_text",
    "fmi_headers_dir",
    "FMI_PLATFORM",
    "MAX_FRAMES_PER_STEP",
    "FrameDesign",
    "frame_design",
    "write_fmu_zip",
    "frame_glue",
    "dependency_pattern",
    # the pieces the Model Exchange and real-time FMUs (fmu_me, fmu_rt) share
    "FMI_HEADERS",
    "FmiNames",
    "ScalarVariables",
    "finite_or_none",
    "model_description",
    "signal_bounds",
    "signal_description",
    "fmt_real",
    "c_string",
    "c_list",
    "c_bound",
    "xml_text",
    "xml_attributes",
    "xml_element",
    "find_compiler",
    "compile_binary",
    "build_binary",
    "content_guid",
]

#: Most frames one ``fmi2DoStep`` runs: a longer communication step is refused with fmi2Error
#: (a master splits it), so that a step size typed in the wrong unit (``1e12 / fs``) returns
#: at once instead of running for hours.
MAX_FRAMES_PER_STEP = 100_000
#: FMI 2.0 platform folder of the binaries this module compiles.
FMI_PLATFORM = "linux64"
#: The FMI 2.0 headers (from FMPy) copied into an FMU's sources.
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_STRUCTURED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_ZIP_TIME = (2000, 1, 1, 0, 0, 0)  # fixed member times: the same design gives the same bytes


@dataclass(frozen=True)
class FmuBuild:
    """What :func:`build_fmu` wrote."""

    path: Path
    model_identifier: str
    guid: str
    fs: float
    steps: int
    beta: tuple[float, ...]
    formula: str
    family: str
    J: float
    spectral_radius: float
    simulator_spectral_radius: float
    binary: str | None
    binary_note: str
    variables: dict[str, dict]
    renamed: dict[str, str] = field(default_factory=dict)
    order: int = 0
    structure: str = "diagonal"
    coefficients: tuple = ()

    def as_dict(self) -> dict:
        return {
            "path": str(self.path), "model_identifier": self.model_identifier,
            "guid": self.guid, "fs": self.fs, "family": self.family, "steps": self.steps,
            "order": self.order, "structure": self.structure,
            "coefficients": [list(c) for c in self.coefficients], "beta": list(self.beta),
            "formula": self.formula, "J": self.J,
            "spectral_radius": self.spectral_radius,
            "simulator_spectral_radius": self.simulator_spectral_radius,
            "binary": self.binary, "binary_note": self.binary_note,
            "variables": self.variables, "renamed": self.renamed,
        }


def coefficients_text(B) -> str:
    """Step weights as ``--coefficients`` reads them: the numbers of each step (row-major
    for full ``B_j``) separated by commas, the steps by semicolons."""
    return ";".join(",".join(fmt_real(v) for v in np.ravel(Bj)) for Bj in np.asarray(B))


def fmi_name(name: str) -> str:
    """An FMI identifier for a model signal or parameter name (see the module docstring)."""
    text = str(name)
    if _IDENT.fullmatch(text):
        return text
    out = re.sub(r"[^A-Za-z0-9_]", "_", text)
    return "_" + out if not out or out[0].isdigit() else out


def fmi_headers_dir() -> Path:
    """The folder of the FMI 2.0 C headers shipped with the installed FMPy package.

    Raises
    ------
    ConfigError
        FMPy is not installed (``pip install optdisc[fmu]``) or ships no FMI 2.0 headers.
    """
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.origin:
        raise ConfigError("building an FMU needs the FMI headers of FMPy: pip install "
                          "optdisc[fmu] (or pip install fmpy)")
    folder = Path(spec.origin).parent / "c-code"
    missing = [h for h in FMI_HEADERS if not (folder / h).is_file()]
    if missing:
        raise ConfigError(f"the installed FMPy ({folder}) lacks the FMI 2.0 headers {missing}")
    return folder


def check_fmu_path(path) -> Path:
    """An output path ``NAME.fmu`` whose folder exists and is writable (checked before any
    computation)."""
    p = Path(path)
    if p.suffix.lower() != ".fmu":
        raise ConfigError(f"the output {str(p)!r} must be a file name ending in .fmu")
    if p.is_dir():
        raise ConfigError(f"the output {str(p)!r} is a folder, not an .fmu file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"cannot write {str(p)!r}: the folder {str(parent)!r} does not exist")
    try:  # a real probe (permission bits do not tell for root or read-only file systems)
        fd, probe = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"cannot write {str(p)!r}: permission denied")
    return p


def fmt_real(v: float) -> str:
    """``v`` as the shortest text that reads back as the same double (C and XML)."""
    return repr(float(v))


def c_string(text: str) -> str:
    """``text`` as a C string literal."""
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'


def c_list(items, conv) -> str:
    """A C initializer ``{a, b, ...}`` of ``items``, each written by ``conv``."""
    return "{" + ", ".join(conv(v) for v in items) + "}"


def c_bound(v) -> str:
    """A bound as C: the number, or ``HUGE_VAL``/``-HUGE_VAL`` for an infinite one."""
    return repr(float(v)) if np.isfinite(v) else ("HUGE_VAL" if v > 0 else "-HUGE_VAL")


def signal_bounds(plant, names) -> tuple[list[float], list[float]]:
    """The declared ``min`` and ``max`` of the signals ``names`` (infinite where none)."""
    lo, hi = [], []
    for nm in names:
        info = plant.signals.get(nm)
        lo.append(-math.inf if info is None or info.min is None else float(info.min))
        hi.append(math.inf if info is None or info.max is None else float(info.max))
    return lo, hi


class FmiNames:
    """FMI names of the model's signals and parameters, sanitized and checked for
    collisions."""

    def __init__(self, plant, coefficients=None, parameters=None, structured=False):
        self.renamed: dict[str, str] = {}
        self._owner: dict[str, str] = {}
        # structured: the names are an FMU's already (dotted identifiers are kept, a state
        # named state.NAME keeps its name)
        self._structured = structured
        self.u = [self._add(nm, "", f"input {nm!r}") for nm in plant.input_names]
        self.y = [self._add(nm, "", f"output {nm!r}") for nm in plant.output_names]
        self.x = [self._add(nm, "" if structured and str(nm).startswith("state.") else
                            "state.", f"state {nm!r}") for nm in plant.state_names]
        # one coefficient per state: formula.beta.STATE; otherwise the family's names
        # (formula.beta.B0_beta_zeta_ for B0[beta,zeta] of a full structure)
        self.per_state = coefficients is None
        self.coefficients = list(plant.state_names if coefficients is None else coefficients)
        self.beta = [self._add(nm, "formula.beta.", f"coefficient {nm!r}", self.per_state)
                     for nm in self.coefficients]
        self.fs = self._add("fs", "formula.", "frame rate")
        self.steps = self._add("steps", "formula.", "number of steps")
        self.p = {k: self._add(k, "parameter.", f"parameter {k!r}")
                  for k in (plant.parameters if parameters is None else parameters)}

    def _add(self, name, prefix, what, report=True) -> str:
        if any(ch in str(name) for ch in "\r\n\t"):
            raise ConfigError(f"the {what} contains a line break or tab, which no FMI variable "
                              "name may hold; rename it in the model")
        base = (str(name) if self._structured and _STRUCTURED.fullmatch(str(name))
                else fmi_name(name))
        if base != name and report:  # a model name the user will look for
            self.renamed[str(name)] = base
        full = prefix + base
        if full in self._owner:
            raise ConfigError(f"the {what} and the {self._owner[full]} both become the FMI "
                              f"variable {full!r}; rename one of them in the model")
        self._owner[full] = what
        return full


def dependency_pattern(expr, sym) -> np.ndarray:
    """The structural nonzeros of ``d expr / d sym`` as a boolean matrix (rows: the entries
    of ``expr``, columns: those of ``sym``), for SX and MX alike: the ``dependencies`` of a
    ModelStructure."""
    return np.array(ca.DM(ca.jacobian(expr, sym).sparsity(), 1).full() != 0)


def signal_description(plant, kind, name, fmi) -> str:
    """The description of signal ``name`` (``kind``: input, output, state) for its FMI
    variable ``fmi``: the model's, or the kind and name; a renamed one names the model name."""
    info = plant.signals.get(name)
    text = info.description if info is not None and info.description else f"{kind} {name}"
    if fmi.rpartition(".")[2] != name:
        text += f" (model name {name!r})"
    return text


def xml_text(value) -> str:
    """``value`` escaped for a double-quoted XML attribute."""
    return escape(str(value), {'"': "&quot;", "\n": "&#10;", "\r": "&#13;", "\t": "&#9;"})


def xml_attributes(pairs) -> str:
    """`` name="value"`` per pair whose value is not ``None``, escaped."""
    return "".join(f' {k}="{xml_text(v)}"' for k, v in pairs if v is not None)


def xml_element(tag: str, pairs, indent: int) -> str:
    """An empty XML element ``<tag a="..." />`` indented by ``indent`` spaces."""
    return " " * indent + render("element.xml.in", tag=tag,
                                 attributes=xml_attributes(pairs)).rstrip("\n")


class ScalarVariables:
    """The ScalarVariables of a modelDescription in the order they are added: their XML
    (``xml``), the table by FMI name of value reference, causality and type (``table``), the
    1-based index of each that the ModelStructure refers to (``index``) and the units they
    use (``units``)."""

    def __init__(self):
        self.xml: list[str] = []
        self.table: dict[str, dict] = {}
        self.index: dict[str, int] = {}
        self.units: set[str] = set()

    def add(self, name, vr, causality, variability, initial, typ, desc, **attrs) -> None:
        """One variable: its FMI ``name``, value reference, causality, variability, initial
        (None for none), type (Real, Integer, String), description and the attributes of its
        type element (``start``, ``unit``, ``min``, ...; None or "" left out, numbers
        written by :func:`fmt_real`)."""
        values = [(k, v if isinstance(v, str) else fmt_real(v)) for k, v in attrs.items()
                  if v is not None and v != ""]
        self.units.update(v for k, v in values if k == "unit")
        self.xml.append(render(
            "scalar_variable.xml.in", type=typ, attributes=xml_attributes(values),
            variable=xml_attributes([("name", name), ("valueReference", str(vr)),
                                     ("description", desc or None), ("causality", causality),
                                     ("variability", variability), ("initial", initial)]),
        ).rstrip("\n"))
        self.index[name] = len(self.index) + 1
        self.table[name] = {"valueReference": vr, "causality": causality, "type": typ}


def finite_or_none(v: float) -> float | None:
    """A bound for the XML: ``v``, or None (no attribute) when it is infinite."""
    return None if not math.isfinite(v) else v


def model_description(plant, names, op, b, fs, steps, prov, model_id, sources,
                       parameters=None) -> tuple:
    """The values of ``modelDescription.xml.in`` (all but ``guid``), the variable table and
    the values of ``fmi2.c.in`` that describe the variables (all but ``pre``, ``guid``,
    ``max_frames`` and the backend's, :func:`frame_glue`); ``parameters`` (default the
    plant's) are the model parameters listed."""
    sv = ScalarVariables()
    var, bound = sv.add, finite_or_none
    units, variables, table, index = sv.units, sv.xml, sv.table, sv.index
    m, p = plant.m, plant.p
    u_lo, u_hi = signal_bounds(plant, plant.input_names)
    x_lo, x_hi = signal_bounds(plant, plant.state_names)
    vr = 0
    for i, nm in enumerate(plant.input_names):
        var(names.u[i], vr, "input", "continuous", None, "Real",
            signal_description(plant, "input", nm, names.u[i]) + " (sampled once per frame)",
            unit=plant.units.get(nm), min=bound(u_lo[i]), max=bound(u_hi[i]),
            start=float(op.u0[i]))
        vr += 1
    for i, nm in enumerate(plant.output_names):
        var(names.y[i], vr, "output", "discrete", "calculated", "Real",
            signal_description(plant, "output", nm, names.y[i]) + " = h(x, u)",
            unit=plant.units.get(nm))
        vr += 1
    for i, nm in enumerate(plant.state_names):
        var(names.x[i], vr, "local", "discrete", "exact", "Real",
            "simulator state " + signal_description(plant, "state", nm, names.x[i]),
            unit=plant.units.get(nm), min=bound(x_lo[i]), max=bound(x_hi[i]),
            start=float(op.x0[i]))
        vr += 1
    for i, (fmi, nm) in enumerate(zip(names.beta, names.coefficients)):
        what = f"formula coefficient {'of ' if names.per_state else ''}{nm}"
        var(fmi, vr, "parameter", "fixed", "exact", "Real",
            f"{what} (compiled: only this value)",
            min=float(b[i]), max=float(b[i]), start=float(b[i]))
        vr += 1
    var(names.fs, vr, "local", "constant", "exact", "Real",
        "frame rate; the communication step is a whole number of frames 1/fs", unit="Hz",
        start=float(fs))
    vr += 1
    params = plant.parameters if parameters is None else parameters
    real_params = [(k, q) for k, q in params.items() if not isinstance(q.value, str)]
    str_params = [(k, q) for k, q in params.items() if isinstance(q.value, str)]
    for k, q in real_params:
        var(names.p[k], vr, "parameter", "fixed", "exact", "Real",
            (q.description or f"model parameter {k}") + " (compiled: only this value)",
            unit=q.unit or None, min=float(q.value), max=float(q.value), start=float(q.value))
        vr += 1
    for k, q in str_params:
        var(names.p[k], vr, "parameter", "fixed", "exact", "String",
            (q.description or f"model option {k}") + " (compiled: only this value)",
            start=str(q.value))
        vr += 1
    var(names.steps, vr, "local", "constant", "exact", "Integer",
        "1: one-step formula, 2: two-step formula", start=str(int(steps)))
    _, u_sym, _, h = plant.symbols
    hu = dependency_pattern(h, u_sym)
    outputs = [xml_element("Unknown", [
        ("index", str(index[names.y[i]])),
        ("dependencies", " ".join(str(index[names.u[j]]) for j in range(m) if hu[i, j]))], 6)
        for i in range(p)]
    xml_values = {
        "model_name": xml_text(plant.name), "description": xml_text(prov["description"]),
        "generation_tool": xml_text(f"optdisc {prov['optdisc']}"),
        "co_simulation": render(
            "co_simulation.xml.in", model_identifier=xml_text(model_id),
            source_files="\n".join(xml_element("File", [("name", f)], 6) for f in sources),
        ).rstrip("\n"),
        "unit_definitions": render("unit_definitions.xml.in", units="\n".join(
            xml_element("Unit", [("name", u)], 4) for u in sorted(units))).rstrip("\n")
        if units else "",
        "step_size": xml_text(fmt_real(1.0 / fs)),
        "design": xml_attributes((k, str(v)) for k, v in prov["annotation"].items()),
        "model_variables": "\n".join(variables),
        "outputs": "\n".join(outputs),
        "initial_unknowns": "\n".join(xml_element("Unknown", [("index", str(index[names.y[i]]))],
                                                6) for i in range(p)),
    }
    c_values = {
        "u_names": c_list(names.u, c_string), "y_names": c_list(names.y, c_string),
        "x_names": c_list(names.x, c_string),
        "u_min": c_list(u_lo, c_bound), "u_max": c_list(u_hi, c_bound),
        "x_min": c_list(x_lo, c_bound), "x_max": c_list(x_hi, c_bound),
        "np": len(real_params), "ns": len(str_params), "nb": len(names.beta),
        "p_names": c_list([names.p[k] for k, _ in real_params] + ["(none)"], c_string),
        "p_values": c_list([q.value for _, q in real_params] + [0.0], fmt_real),
        "s_names": c_list([names.p[k] for k, _ in str_params] + ["(none)"], c_string),
        "s_values": c_list([q.value for _, q in str_params] + [""], c_string),
    }
    return xml_values, table, c_values


def _render_fmu_texts(xml_values, c_values, pre, guid) -> tuple[str, str]:
    """``modelDescription.xml`` and the FMI glue ``PREFIX_fmi2.c`` with ``guid``."""
    xml = render("modelDescription.xml.in", guid=xml_text(guid), **xml_values)
    try:
        ET.fromstring(xml)
    except ET.ParseError as exc:
        raise TemplateError(f"modelDescription.xml.in rendered to malformed XML: {exc}") from None
    return xml, frame_glue(pre, guid, c_values)


def frame_glue(pre: str, guid: str, c_values: dict) -> str:
    """``PREFIX_fmi2.c``: the Co-Simulation glue ``fmi2.c.in`` around the generated frame
    ``PREFIX_frame.c`` (its backend ``fmi2_frame_head.c.in``, ``fmi2_frame_body.c.in``)."""
    return render(
        "fmi2.c.in", pre=pre, guid=guid, max_frames=MAX_FRAMES_PER_STEP,
        source_doc=f"{pre}_frame.c",
        backend_doc=" * The frame is the generated C of optdisc codegen (" + pre + "_frame.h).",
        backend_head=render("fmi2_frame_head.c.in", pre=pre, P=pre.upper()).rstrip("\n"),
        backend_body=render("fmi2_frame_body.c.in", pre=pre).rstrip("\n"), **c_values)


def find_compiler(compiler) -> tuple[str | None, str]:
    """The C compiler for the binary and a note: ``(None, why)`` for a source FMU
    (``compiler`` False, another platform, no compiler found), else ``(path, "")``;
    ``compiler`` a name or path, or None for ``cc``/``gcc`` on the PATH."""
    if compiler is False:
        return None, "source FMU only (compilation not requested)"
    machine = platform.machine().lower()
    if not sys.platform.startswith("linux") or machine not in ("x86_64", "amd64"):
        return None, (f"source FMU only: binaries are compiled here for {FMI_PLATFORM} "
                      f"(Linux x86-64), not {sys.platform}/{machine}")
    cc = compiler if isinstance(compiler, str) else (shutil.which("cc") or shutil.which("gcc"))
    if cc is None or shutil.which(cc) is None:
        return None, "source FMU only: no C compiler (cc or gcc) found"
    return shutil.which(cc), ""


def compile_binary(cc, src_dir: Path, sources, out: Path, libs=("-lm",)) -> str:
    """Compile ``sources`` (in ``src_dir``) to the shared library ``out``; the compiler's
    warnings, or ``""``.

    Raises
    ------
    ConfigError
        The compiler fails (its command and messages).
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, "-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall",
           "-I", str(src_dir), *[str(src_dir / s) for s in sources], "-o", str(out), *libs]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ConfigError(f"compiling the FMU binary failed ({' '.join(cmd)}):\n{res.stderr}")
    return res.stderr.strip()


def content_guid(texts, extra: bytes = b"") -> str:
    """The FMU's GUID: a UUID of the SHA-256 digest of its artefacts ``texts`` (rendered with
    an empty GUID) and ``extra`` bytes, so the same inputs give the same GUID and other
    inputs another."""
    digest = hashlib.sha256()
    for text in texts:
        digest.update(text.encode("utf-8"))
    digest.update(extra)
    return "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"


def build_binary(compiler, root: Path, sources, model_id: str,
                 libs=("-lm",)) -> tuple[str | None, str]:
    """Compile ``root/sources/SOURCES`` to ``root/binaries/PLATFORM/MODEL.so`` when
    :func:`find_compiler` finds a compiler: the binary's path in the FMU (None for a source
    FMU) and the note that says which.

    Raises
    ------
    ConfigError
        The compiler fails.
    """
    cc, note = find_compiler(compiler)
    if cc is None:
        return None, note
    rel = f"binaries/{FMI_PLATFORM}/{model_id}.so"
    warnings = compile_binary(cc, root / "sources", sources, root / rel, libs=libs)
    return rel, f"compiled for {FMI_PLATFORM} with {Path(cc).name}" + (
        f" (warnings: {warnings})" if warnings else "")


@dataclass(frozen=True)
class FrameDesign:
    """A formula checked for a frame FMU: the family, its checked coefficients, their
    linearized fidelity (J, spectral radii), the FMI names of the plant and the provenance
    written into the FMU (:func:`frame_design`)."""

    plant: object
    fs: float
    family: object
    steps: int
    beta: np.ndarray
    fidelity: object
    J: float
    label: str
    names: FmiNames
    provenance: dict


def frame_design(plant, fs, beta, steps, *, formula: str = "", J: float | None = None,
                 environment=None) -> FrameDesign:
    """Check a formula for a frame FMU: the coefficients fit the family, the formula is stable
    on the linearized plant at ``fs`` (simulator and whole discretization), J is a figure of
    merit (evaluated at ``environment`` unless given), and the plant's names are FMI names.

    Raises
    ------
    UnstableDesignError
        The formula is unstable at ``fs`` (naming the simulator's spectral radius).
    ConfigError
        J not a figure of merit; names that collide as FMI names.
    """
    fs = check_fs(fs)
    fam = get_family(steps)
    steps = int(fam.steps)
    env = environment if environment is not None else Environment()
    problem = make_problem(plant, fs, fam, env)
    per_state = tuple(problem.parameter_names) == tuple(plant.state_names)
    names = FmiNames(plant, None if per_state else tuple(problem.parameter_names))
    b = problem.check_beta(beta)
    fid = evaluate(problem, b)
    rho_sim = fid.simulator_spectral_radius
    if not (fid.stable and is_stable(rho_sim)):
        raise UnstableDesignError(
            f"refusing to build an FMU: the {steps}-step formula with beta = "
            f"{[float(v) for v in b]} at fs = {fs:g} Hz is unstable on the linearized "
            f"{plant.name!r} model (simulator spectral radius {format_radius(rho_sim)}, of "
            f"the whole discretization {format_radius(fid.spectral_radius)}; stable needs "
            "< 1)")
    J_value = float(fid.J) if J is None else float(J)
    if not math.isfinite(J_value) or J_value < 0:
        raise ConfigError(f"the design's J = {J_value!r} is not a figure of merit")
    family = fam.name
    label = formula or family
    if env.prefilter is not None:
        prefilter = "the design's own LTI prefilter"
    elif env.prefilter_order == 0:
        prefilter = "no prefilter"
    else:
        cutoff = env.prefilter_cutoff_hz if env.prefilter_cutoff_hz is not None else fs
        prefilter = f"Butterworth prefilter of order {env.prefilter_order}, cutoff {cutoff:g} Hz"
    prov_text = (
        f"{plant.name} simulated by the {family} formula"
        f"{'' if label == family else ' ' + label} at fs = {fs:g} Hz "
        f"(beta = {', '.join(f'{v:.12g}' for v in b)}): J = {J_value:.9g}, spectral radius "
        f"{fid.spectral_radius:.9f}, simulator spectral radius {rho_sim:.9f}; optdisc "
        f"{__version__}. Feed inputs sampled once per frame after the design's "
        f"{prefilter}; J assumes a {env.hold} reconstruction of the outputs. "
        f"Model: {plant.description or plant.name}")
    prov = {
        "description": prov_text, "optdisc": __version__,
        "annotation": {
            "optdiscVersion": __version__, "model": plant.name, "formula": label,
            "family": family, "steps": steps, "order": int(fam.order),
            "structure": fam.structure, "fs": fmt_real(fs),
            "coefficients": coefficients_text(fam.coefficients(b, plant.n)),
            "beta": " ".join(fmt_real(v) for v in b), "J": fmt_real(J_value),
            "spectralRadius": fmt_real(fid.spectral_radius),
            "simulatorSpectralRadius": fmt_real(rho_sim),
            "prefilter": prefilter, "hold": env.hold,
            "parameters": ", ".join(f"{k}={q.value}" for k, q in plant.parameters.items()),
        },
    }
    return FrameDesign(plant, fs, fam, steps, b, fid, J_value, label, names, prov)


def write_fmu_zip(root: Path, path: Path) -> None:
    """Zip the folder ``root`` into ``path`` (fixed member times and modes, so the same
    content gives the same bytes), replacing it atomically."""
    tmp_zip = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp_zip, "w", zipfile.ZIP_DEFLATED) as zf:
            for f in sorted(p for p in root.rglob("*") if p.is_file()):
                info = zipfile.ZipInfo(f.relative_to(root).as_posix(), _ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, f.read_bytes())
        os.replace(tmp_zip, path)
    except OSError as exc:
        raise ConfigError(f"cannot write {str(path)!r}: {exc}") from None
    finally:
        if tmp_zip.exists():
            tmp_zip.unlink()


def build_fmu(
    plant,
    fs: float,
    beta,
    steps: int,
    out,
    *,
    formula: str = "",
    operating_point=None,
    J: float | None = None,
    environment=None,
    compiler: str | bool | None = None,
) -> FmuBuild:
    """Write an FMI 2.0 Co-Simulation FMU of one frame of the formula on ``plant``.

    Parameters
    ----------
    plant : Plant
        The nonlinear plant (parameter values as built).
    fs : float
        Frame rate, Hz: the FMU's fixed communication step is ``1/fs``.
    beta : array_like
        Coefficients, one per state.
    steps : {1, 2}
    out : path
        The ``.fmu`` file (its folder must exist).
    formula : str
        Name of the formula or design, for the description.
    operating_point : OperatingPoint, optional
        Start values (default ``plant.trim()``).
    J : float, optional
        The design's figure of merit, when known (e.g. from a study); default: evaluated here
        at ``environment``.
    environment : Environment, optional
        Environment of the J evaluation (default: the paper's).
    compiler : str, bool or None
        ``None``: compile with ``cc``/``gcc`` when available; ``False``: source FMU only; a
        string: that compiler.

    Returns
    -------
    FmuBuild

    Raises
    ------
    UnstableDesignError
        The formula is unstable at ``fs`` on the linearized plant (naming the simulator's
        spectral radius).
    ConfigError
        Unwritable output, names that collide as FMI names, FMPy (the FMI headers) missing.
    """
    path = check_fmu_path(out)
    headers = fmi_headers_dir()
    d = frame_design(plant, fs, beta, steps, formula=formula, J=J, environment=environment)
    fs, fam, steps, names, b, fid = d.fs, d.family, d.steps, d.names, d.beta, d.fidelity
    rho_sim, J_value, label, prov = fid.simulator_spectral_radius, d.J, d.label, d.provenance
    family = fam.name
    op = operating_point if operating_point is not None else plant.trim()
    model_id = c_identifier(plant.name)
    sources = [f"{model_id}_frame.c", f"{model_id}_fmi2.c"]
    with tempfile.TemporaryDirectory(prefix="optdisc-fmu-") as tmp:
        root = Path(tmp)
        src_dir = root / "sources"
        gen = generate_c(plant, fs, b, fam, src_dir, formula=label, prefix=model_id,
                         operating_point=op, check_stable=False)
        for hname in FMI_HEADERS:
            shutil.copyfile(headers / hname, src_dir / hname)
        xml_values, table, c_values = model_description(plant, names, op, b, fs, steps, prov,
                                                          model_id, sources)
        # the GUID is the digest of the artefacts rendered with an empty GUID
        guid = content_guid((*_render_fmu_texts(xml_values, c_values, gen.prefix, ""),
                             gen.source.read_text(), gen.header.read_text()))
        xml, glue = _render_fmu_texts(xml_values, c_values, gen.prefix, guid)
        (src_dir / f"{model_id}_fmi2.c").write_text(glue, encoding="utf-8")
        (root / "modelDescription.xml").write_text(xml, encoding="utf-8")
        binary, note = build_binary(compiler, root, sources, model_id)
        write_fmu_zip(root, path)
    return FmuBuild(
        path=path, model_identifier=model_id, guid=guid, fs=fs, steps=steps,
        beta=tuple(float(v) for v in b), formula=label, family=family, J=J_value,
        spectral_radius=float(fid.spectral_radius), simulator_spectral_radius=rho_sim,
        binary=binary, binary_note=note, variables=table, renamed=dict(names.renamed),
        order=int(fam.order), structure=str(fam.structure),
        coefficients=tuple(np.asarray(fam.coefficients(b, plant.n), dtype=float).tolist()),
    )
