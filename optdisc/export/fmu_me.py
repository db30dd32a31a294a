"""FMI 2.0 Model Exchange FMUs of a CasADi plant, alone or with the frame FMU's Co-Simulation.

:func:`build_me_fmu` writes an FMU whose Model Exchange interface is the plant itself, for any
FMI 2.0 importer with its own integrator (FMPy with CVode, Dymola, OpenModelica, Simulink,
...):

* continuous states ``state.NAME`` (start at the trim), their derivatives
  ``der(state.NAME) = f(x, u)``, the inputs (start at the trim) and the outputs
  ``y = h(x, u)``, with units, descriptions and declared bounds from the plant's
  :class:`~optdisc.model.plant.SignalInfo`;
* the model's declared parameters, with their units and descriptions. Given the model's
  :class:`~optdisc.model.parametric.ParametricEquations` (a :class:`~optdisc.Model`'s
  ``f(x, u, p)``, ``h(x, u, p)``) the numeric ones are parameters of variability ``fixed``:
  an importer sets them before ``fmi2ExitInitializationMode`` and ``f``, ``h`` and the exact
  Jacobians are evaluated at the values set. ``fixed`` rather than ``tunable`` because the
  start values of the states and inputs are the trim at the start values of the parameters
  (a rootfinder in Python, not in the FMU), so a parameter changed during a simulation would
  leave no steady start; an importer that trims itself (``optdisc trim plant.fmu --set``)
  finds the new one. The model's ``check`` (a negative mass refused) does not run in the
  FMU, which refuses only non-finite values. Options (parameters with ``choices``) and the
  parameters of a plant of a plain factory (numbers inside its expressions) are compiled:
  variability ``fixed`` with ``min = max = start``, so another value is another FMU
  (``optdisc fmu MODEL --interface me --set NAME=VALUE``);
* ``fmi2GetDirectionalDerivative`` from CasADi's exact Jacobians ``A, B, C, D``
  (``providesDirectionalDerivative="true"``) and a ``ModelStructure`` whose ``Outputs``,
  ``Derivatives`` and ``InitialUnknowns`` list the dependencies read from the expressions'
  sparsity (:func:`~optdisc.export.fmu.dependency_pattern`);
* ``fmi2GetFMUstate``/``fmi2SetFMUstate``/``fmi2FreeFMUstate`` (a copy of the mode, time,
  states, inputs and parameters; ``canGetAndSetFMUstate="true"``, no serialization);
* no event indicators and no discrete states: the plant is an ODE ``x' = f(x, u)``.

With a formula (``fs``, ``beta``, ``steps``) the same FMU also has the Co-Simulation interface
of :func:`optdisc.export.fmu.build_fmu` (``--interface both``): a Co-Simulation instance is the
frame FMU, compiled from the same sources with its FMI functions renamed (template
``fmi2cs.c.in``), and the formula's coefficients, ``formula.fs`` and ``formula.steps`` are
variables of both interfaces. The C is rendered from the templates ``fmi2me.c.in``,
``fmi2cs.c.in`` and ``modelDescription_me.xml.in`` (:mod:`optdisc.export.render`).
"""

from __future__ import annotations

import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .._version import __version__
from ..errors import ConfigError, TemplateError
from .codegen import c_identifier, generate_c
from .fmu import (
    FMI_HEADERS,
    FmiNames,
    ScalarVariables,
    build_binary,
    c_bound,
    c_list,
    c_string,
    check_fmu_path,
    content_guid,
    dependency_pattern,
    finite_or_none,
    fmi_headers_dir,
    fmt_real,
    frame_design,
    frame_glue,
    model_description,
    signal_bounds,
    signal_description,
    write_fmu_zip,
    xml_attributes,
    xml_element,
    xml_text,
)
from .render import render

__all__ = ["ModelExchangeBuild", "build_me_fmu", "INTERFACES"]

#: The ``--interface`` choices of ``optdisc fmu``: the frame FMU (Co-Simulation), the plant
#: (Model Exchange), or one FMU with both.
INTERFACES = ("cs", "me", "both")


@dataclass(frozen=True)
class ModelExchangeBuild:
    """What :func:`build_me_fmu` wrote: the file, its identifier and GUID, its interfaces
    (``"ModelExchange"``, and ``"CoSimulation"`` with a formula), the binary (``None`` for a
    source FMU) and why, the variables by FMI name (value reference, causality, type), the
    sanitized model names, the exposed parameters and those of them that take other values
    (``tunable``: variability ``fixed``, set before initialization), and for both
    interfaces the formula's fs, family, coefficients and J."""

    path: Path
    model_identifier: str
    guid: str
    interfaces: tuple[str, ...]
    binary: str | None
    binary_note: str
    variables: dict[str, dict]
    renamed: dict[str, str]
    parameters: tuple[str, ...]
    cosimulation: dict | None = None
    tunable: tuple[str, ...] = ()

    def as_dict(self) -> dict:
        return {
            "path": str(self.path), "model_identifier": self.model_identifier,
            "guid": self.guid, "interfaces": list(self.interfaces), "binary": self.binary,
            "binary_note": self.binary_note, "variables": self.variables,
            "renamed": self.renamed, "parameter_variables": list(self.parameters),
            "settable_parameters": list(self.tunable),
            "cosimulation": self.cosimulation,
        }


def _functions(plant, pre: str, equations):
    """CasADi Functions of ``f``, ``h`` and the dense Jacobians ``A, B, C, D`` of ``(x, u, p)``
    (SX: flat C), with ``p`` the parameters of ``equations`` (none without them)."""
    if equations is not None:
        x, u, p = equations.states, equations.inputs, equations.parameters
        f, h = equations.rhs, equations.outputs
    else:
        x, u, f, h = plant.symbols
        p = type(x).sym("p", 0)
    args, names = [x, u, p], ["x", "u", "p"]
    rhs = ca.Function(f"{pre}_me_rhs", args, [ca.densify(f)], names, ["xdot"])
    out = ca.Function(f"{pre}_me_output", args, [ca.densify(h)], names, ["y"])
    jac = ca.Function(f"{pre}_me_jac", args,
                      [ca.densify(ca.jacobian(f, x)), ca.densify(ca.jacobian(f, u)),
                       ca.densify(ca.jacobian(h, x)), ca.densify(ca.jacobian(h, u))],
                      names, ["A", "B", "C", "D"])
    if isinstance(x, ca.MX):
        rhs, out, jac = rhs.expand(), out.expand(), jac.expand()
    return rhs, out, jac


def _check_equations(plant, equations, real_params) -> None:
    """``equations`` are the plant's with its numeric parameters, in its order, symbolic."""
    want = tuple(k for k, _ in real_params)
    if tuple(equations.names) != want:
        raise ConfigError(f"the parametric equations of {plant.name!r} have the parameters "
                          f"{', '.join(equations.names) or '(none)'}; the FMU needs its numeric "
                          f"parameters {', '.join(want) or '(none)'} in that order")
    sizes = (equations.states.numel(), equations.inputs.numel(), equations.outputs.numel())
    if sizes != (plant.n, plant.m, plant.p):
        raise ConfigError(f"the parametric equations of {plant.name!r} have {sizes[0]} states, "
                          f"{sizes[1]} inputs and {sizes[2]} outputs; the plant {plant.n}, "
                          f"{plant.m} and {plant.p}")


def _variables(plant, names, op, design, tunable: bool):
    """The ScalarVariables (XML), the variable table, the value-reference bases, the
    ModelStructure elements and the parameter lists of the FMU."""
    n, m, p = plant.n, plant.m, plant.p
    sv = ScalarVariables()
    var, bound = sv.add, finite_or_none
    units, xml, table, index = sv.units, sv.xml, sv.table, sv.index

    u_lo, u_hi = signal_bounds(plant, plant.input_names)
    x_lo, x_hi = signal_bounds(plant, plant.state_names)
    nb = len(names.beta) if design is not None else 0
    real_params = [(k, q) for k, q in plant.parameters.items() if not isinstance(q.value, str)]
    str_params = [(k, q) for k, q in plant.parameters.items() if isinstance(q.value, str)]
    vr = {"u": 0, "y": m, "x": m + p}
    vr["beta"] = vr["x"] + n
    vr["fs"] = vr["beta"] + nb
    vr["p"] = vr["fs"] + (1 if design is not None else 0)
    vr["s"] = vr["p"] + len(real_params)
    vr["steps"] = vr["s"] + len(str_params)
    vr["der"] = vr["steps"] + (1 if design is not None else 0)
    for i, nm in enumerate(plant.input_names):
        var(names.u[i], vr["u"] + i, "input", "continuous", None, "Real",
            signal_description(plant, "input", nm, names.u[i]), unit=plant.units.get(nm),
            min=bound(u_lo[i]), max=bound(u_hi[i]), start=float(op.u0[i]))
    for i, nm in enumerate(plant.output_names):
        var(names.y[i], vr["y"] + i, "output", "continuous", "calculated", "Real",
            signal_description(plant, "output", nm, names.y[i]) + " = h(x, u)",
            unit=plant.units.get(nm))
    for i, nm in enumerate(plant.state_names):
        var(names.x[i], vr["x"] + i, "local", "continuous", "exact", "Real",
            "continuous state " + signal_description(plant, "state", nm, names.x[i]),
            unit=plant.units.get(nm), min=bound(x_lo[i]), max=bound(x_hi[i]),
            start=float(op.x0[i]))
    if design is not None:
        for i, (fmi, nm) in enumerate(zip(names.beta, names.coefficients)):
            what = f"formula coefficient {'of ' if names.per_state else ''}{nm}"
            b = float(design.beta[i])
            var(fmi, vr["beta"] + i, "parameter", "fixed", "exact", "Real",
                f"{what} of the Co-Simulation frame (compiled: only this value)",
                min=b, max=b, start=b)
        var(names.fs, vr["fs"], "local", "constant", "exact", "Real",
            "frame rate of the Co-Simulation interface; its communication step is a whole "
            "number of frames 1/fs", unit="Hz", start=float(design.fs))
    for j, (k, q) in enumerate(real_params):
        what = q.description or f"model parameter {k}"
        if tunable:
            var(names.p[k], vr["p"] + j, "parameter", "fixed", "exact", "Real", what,
                unit=q.unit or None, start=float(q.value))
        else:
            var(names.p[k], vr["p"] + j, "parameter", "fixed", "exact", "Real",
                what + " (compiled: only this value)", unit=q.unit or None,
                min=float(q.value), max=float(q.value), start=float(q.value))
    for j, (k, q) in enumerate(str_params):
        var(names.p[k], vr["s"] + j, "parameter", "fixed", "exact", "String",
            (q.description or f"model option {k}") + " (compiled: only this value)",
            start=str(q.value))
    if design is not None:
        var(names.steps, vr["steps"], "local", "constant", "exact", "Integer",
            "steps of the Co-Simulation frame's formula", start=str(int(design.steps)))
    for i in range(n):
        var(f"der({names.x[i]})", vr["der"] + i, "local", "continuous", "calculated", "Real",
            f"time derivative of {names.x[i]}", derivative=str(index[names.x[i]]))
    x_sym, u_sym, f, h = plant.symbols

    def deps(px, pu, i):
        known = [index[names.x[j]] for j in range(n) if px[i, j]]
        known += [index[names.u[j]] for j in range(m) if pu[i, j]]
        return " ".join(str(k) for k in sorted(known))

    fx, fu = dependency_pattern(f, x_sym), dependency_pattern(f, u_sym)
    hx, hu = dependency_pattern(h, x_sym), dependency_pattern(h, u_sym)
    y_deps = [(index[names.y[i]], deps(hx, hu, i)) for i in range(p)]
    der_deps = [(index[f"der({names.x[i]})"], deps(fx, fu, i)) for i in range(n)]

    def unknowns(rows):
        return "\n".join(xml_element("Unknown", [("index", str(k)), ("dependencies", d)], 6)
                         for k, d in rows)

    structure = {"outputs": unknowns(y_deps), "derivatives": unknowns(der_deps),
                 "initial_unknowns": unknowns(sorted(y_deps + der_deps))}
    return xml, table, vr, structure, units, real_params, str_params


def build_me_fmu(
    plant,
    out,
    *,
    fs: float | None = None,
    beta=None,
    steps=None,
    formula: str = "",
    operating_point=None,
    J: float | None = None,
    environment=None,
    compiler: str | bool | None = None,
    equations=None,
) -> ModelExchangeBuild:
    """Write an FMI 2.0 Model Exchange FMU of ``plant`` (with a formula: also Co-Simulation).

    Parameters
    ----------
    plant : Plant
        The nonlinear plant (parameter values as built).
    out : path
        The ``.fmu`` file (its folder must exist).
    fs, beta, steps : optional
        A formula as for :func:`optdisc.export.fmu.build_fmu`: all three give one FMU with
        both interfaces, none the Model Exchange FMU alone.
    formula, J, environment
        The formula's name, J and environment, as for :func:`~optdisc.export.fmu.build_fmu`.
    operating_point : OperatingPoint, optional
        Start values (default ``plant.trim()``).
    compiler : str, bool or None
        As for :func:`~optdisc.export.fmu.build_fmu`.
    equations : ParametricEquations, optional
        The plant's equations with its numeric parameters symbolic
        (:meth:`optdisc.Model.parametric_equations`, in the plant's parameter order): the
        FMU's parameters then take any finite value before initialization and ``f``, ``h``
        and the Jacobians are evaluated at it. Without them (a plant of a plain factory) the
        parameters are compiled. Model Exchange alone: the Co-Simulation frame is compiled
        at the plant's parameter values.

    Returns
    -------
    ModelExchangeBuild

    Raises
    ------
    ConfigError
        A formula given in part, or with ``equations``; equations that are not the plant's;
        unwritable output; names that collide as FMI names; FMPy (the FMI headers) missing.
    UnstableDesignError
        With a formula: it is unstable at ``fs`` on the linearized plant.
    """
    given = [k for k, v in (("fs", fs), ("beta", beta), ("steps", steps)) if v is not None]
    if given and len(given) != 3:
        raise ConfigError(f"the Co-Simulation part needs fs, beta and steps; only "
                          f"{', '.join(given)} given (give none for Model Exchange alone)")
    if given and equations is not None:
        raise ConfigError("the Co-Simulation frame is compiled at the plant's parameter "
                          "values; parametric equations are for Model Exchange alone")
    path = check_fmu_path(out)
    headers = fmi_headers_dir()
    design = (frame_design(plant, fs, beta, steps, formula=formula, J=J,
                           environment=environment) if given else None)
    names = design.names if design is not None else FmiNames(plant)
    op = operating_point if operating_point is not None else plant.trim()
    pre = model_id = c_identifier(plant.name)
    rhs, outf, jac = _functions(plant, pre, equations)
    cg = ca.CodeGenerator(f"{pre}_fmi2me.c", {"with_header": True, "casadi_real": "double",
                                               "prefix": f"{pre}_me_casadi_"})
    for fun in (rhs, outf, jac):
        cg.add(fun)
    sz = {k: max(1, *(getattr(fun, f"sz_{k}")() for fun in (rhs, outf, jac)))
          for k in ("arg", "res", "iw", "w")}
    xml_vars, table, vr, structure, units, real_params, str_params = _variables(
        plant, names, op, design, equations is not None)
    if equations is not None:
        _check_equations(plant, equations, real_params)
    interfaces = ("ModelExchange",) + (("CoSimulation",) if design is not None else ())
    sources = ([f"{pre}_frame.c", f"{pre}_fmi2cs.c"] if design is not None else []) + [
        f"{pre}_fmi2me.c"]
    source_files = "\n".join(xml_element("File", [("name", s)], 6) for s in sources)
    blocks = [render("model_exchange.xml.in", model_identifier=xml_text(model_id),
                     source_files=source_files).rstrip("\n")]
    if design is not None:
        blocks.append(render("co_simulation.xml.in", model_identifier=xml_text(model_id),
                             source_files=source_files).rstrip("\n"))
    me_text = (f"{plant.name}: the CasADi model as an FMI 2.0 Model Exchange FMU (continuous "
               "states, exact directional derivatives, start values at the trim, parameters "
               + ("settable before initialization, the start values being the trim at "
                  "their start values" if equations is not None else "compiled") + "); "
               f"optdisc {__version__}.")
    description = me_text + (" Co-Simulation: " + design.provenance["description"]
                             if design is not None else
                             f" Model: {plant.description or plant.name}")
    annotation = {"optdiscVersion": __version__, "model": plant.name,
                  "interfaces": " ".join(interfaces),
                  "parameters": ", ".join(f"{k}={q.value}" for k, q in plant.parameters.items())}
    if design is not None:
        annotation.update({k: v for k, v in design.provenance["annotation"].items()
                           if k not in annotation})
    default = [("startTime", "0.0")] + ([("stepSize", fmt_real(1.0 / design.fs))]
                                        if design is not None else [])
    xml_values = {
        "model_name": xml_text(plant.name), "description": xml_text(description),
        "generation_tool": xml_text(f"optdisc {__version__}"),
        "interfaces": "\n".join(blocks),
        "unit_definitions": render("unit_definitions.xml.in", units="\n".join(
            xml_element("Unit", [("name", u)], 4) for u in sorted(units))).rstrip("\n")
        if units else "",
        "default_experiment": xml_attributes(default),
        "annotation": xml_attributes((k, str(v)) for k, v in annotation.items()),
        "model_variables": "\n".join(xml_vars), **structure,
    }
    nb = len(names.beta) if design is not None else 0
    c_values = {
        "pre": pre, "model_comment": repr(str(plant.name).replace("*/", "* /")),
        "casadi_version": ca.__version__, "casadi_code": cg.dump(),
        "nx": plant.n, "nu": plant.m, "ny": plant.p, "np": len(real_params),
        "ns": len(str_params), "nb": nb, "p_tunable": 1 if equations is not None else 0,
        "has_cs": 1 if design is not None else 0,
        "sz_arg": sz["arg"], "sz_res": sz["res"], "sz_iw": sz["iw"], "sz_w": sz["w"],
        **{f"vr_{k}": v for k, v in vr.items()},
        "u_names": c_list(names.u, c_string), "y_names": c_list(names.y, c_string),
        "x_names": c_list(names.x, c_string),
        "x0": c_list(op.x0, c_bound), "u0": c_list(op.u0, c_bound),
        "p_names": c_list([names.p[k] for k, _ in real_params] + ["(none)"], c_string),
        "p_values": c_list([q.value for _, q in real_params] + [0.0], fmt_real),
        "s_names": c_list([names.p[k] for k, _ in str_params] + ["(none)"], c_string),
        "s_values": c_list([q.value for _, q in str_params] + [""], c_string),
        "beta_values": c_list(list(design.beta if design is not None else []) + [0.0], fmt_real),
        "fs_value": fmt_real(design.fs if design is not None else 0.0),
        "steps_value": int(design.steps) if design is not None else 0,
    }
    with tempfile.TemporaryDirectory(prefix="optdisc-fmu-") as tmp:
        root = Path(tmp)
        src_dir = root / "sources"
        src_dir.mkdir()
        frame_texts: list[str] = []
        cs_values = None
        if design is not None:
            gen = generate_c(plant, design.fs, design.beta, design.family, src_dir,
                             formula=design.label, prefix=pre, operating_point=op,
                             check_stable=False)
            frame_texts = [gen.source.read_text(), gen.header.read_text()]
            _, _, cs_values = model_description(plant, names, op, design.beta, design.fs,
                                                 design.steps, design.provenance, model_id,
                                                 sources)
        for hname in FMI_HEADERS:
            shutil.copyfile(headers / hname, src_dir / hname)

        def texts(guid):
            xml = render("modelDescription_me.xml.in", guid=xml_text(guid), **xml_values)
            try:
                ET.fromstring(xml)
            except ET.ParseError as exc:
                raise TemplateError("modelDescription_me.xml.in rendered to malformed XML: "
                                    f"{exc}") from None
            out = {"modelDescription.xml": xml,
                   f"sources/{pre}_fmi2me.c": render("fmi2me.c.in", guid=guid, **c_values)}
            if cs_values is not None:
                out[f"sources/{pre}_fmi2.c"] = frame_glue(pre, guid, cs_values)
                out[f"sources/{pre}_fmi2cs.c"] = render("fmi2cs.c.in", pre=pre)
            return out

        # the GUID is the digest of the artefacts rendered with an empty GUID
        guid = content_guid((*texts("").values(), *frame_texts))
        for rel, text in texts(guid).items():
            (root / rel).write_text(text, encoding="utf-8")
        binary, note = build_binary(compiler, root, sources, model_id)
        write_fmu_zip(root, path)
    cosim = None
    if design is not None:
        fam = design.family
        cosim = {"fs": design.fs, "family": fam.name, "steps": design.steps,
                 "order": int(fam.order), "structure": str(fam.structure),
                 "beta": [float(v) for v in design.beta], "formula": design.label,
                 "J": design.J, "spectral_radius": float(design.fidelity.spectral_radius),
                 "simulator_spectral_radius":
                     float(design.fidelity.simulator_spectral_radius),
                 "coefficients": np.asarray(fam.coefficients(design.beta, plant.n),
                                            dtype=float).tolist()}
    return ModelExchangeBuild(
        path=path, model_identifier=model_id, guid=guid, interfaces=interfaces,
        binary=binary, binary_note=note, variables=table, renamed=dict(names.renamed),
        parameters=tuple(names.p[k] for k in plant.parameters), cosimulation=cosim,
        tunable=tuple(names.p[k] for k, _ in real_params) if equations is not None else ())
