"""Real-time FMUs of FMU plants: a designed formula stepping a Model Exchange FMU's equations.

:func:`build_rt_fmu` writes an FMI 2.0 Co-Simulation FMU that contains a plant's Model
Exchange FMU (its whole archive, binary included, under ``resources/plant/``) and advances it
one real-time frame per ``fmi2DoStep`` of ``1/fs`` with the designed open formula, any family
(full coefficient matrices, three and four steps): the update is the family's CasADi frame
function, compiled by CasADi's code generator as in :mod:`optdisc.export.codegen`. Its glue
(the frame FMU's template ``fmi2.c.in`` with the backend ``fmi2_plant_head.c.in``,
``fmi2_plant_body.c.in``) loads the plant's binary with ``dlopen`` at ``fmi2Instantiate``
from the FMU's resource location, brings the plant instance to continuous-time mode at
``fmi2ExitInitializationMode`` and then, each frame ``k``, sets the plant's time, continuous
states ``x_k`` and inputs and calls its ``fmi2GetDerivatives`` once; the outputs are the
plant's ``fmi2GetReal`` at the current state and the inputs last set. Its variables, guards
and conventions are those of the frame FMU of :func:`optdisc.export.fmu.build_fmu` (the
communication step a whole number of frames ``1/fs``, a non-finite or out-of-bounds input
refused with ``fmi2Error``, a state leaving its bounds or not finite discarded with
``fmi2Discard``, FMU state get/set): only the source of ``f`` and ``h`` differs.

The plant FMU is described by :func:`optdisc.model.fmi.read_fmu` (its
:class:`~optdisc.model.fmi.FmuDescription`: identifier, GUID, value references); the plant the
formula is checked on is normally the :class:`~optdisc.model.fmi.FmuPlant` loaded from it,
whose parameter overrides and held inputs the real-time FMU sets before the plant's
initialization.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigError
from ..model.fmi import FmuDescription
from .codegen import _update_function, c_identifier
from .fmu import (
    FMI_HEADERS,
    FMI_PLATFORM,
    MAX_FRAMES_PER_STEP,
    FmiNames,
    FmuBuild,
    build_binary,
    c_list,
    check_fmu_path,
    content_guid,
    fmi_headers_dir,
    fmt_real,
    frame_design,
    model_description,
    write_fmu_zip,
)
from .render import render

__all__ = ["build_rt_fmu"]


def _plant_calls(plant, fmu: FmuDescription) -> tuple[list[int], list[int], list]:
    """The FMU's value references of the plant's inputs and outputs (by name, in the plant's
    order) and the (value reference, value) pairs set before its initialization: parameters
    set away from their start values and FMU inputs the plant holds (an
    :class:`~optdisc.model.fmi.FmuPlant`'s ``parameter_values`` and ``held_inputs``).

    Raises
    ------
    ConfigError
        Counts that differ between ``plant`` and the FMU, a name the FMU does not have, or no
        binary for this platform.
    """
    where = f"the plant FMU {str(fmu.path)!r}"
    if len(fmu.states) != plant.n:
        raise ConfigError(f"{where} has {len(fmu.states)} continuous states; the plant "
                          f"{plant.name!r} of the formula has {plant.n}")
    if fmu.platform != FMI_PLATFORM:
        raise ConfigError(f"{where} is loaded for {fmu.platform}; the real-time FMU is "
                          f"compiled for {FMI_PLATFORM}")
    inputs = {v.name: v for v in fmu.inputs}
    outputs = {v.name: v for v in fmu.outputs}
    for names, table, what in ((plant.input_names, inputs, "input"),
                               (plant.output_names, outputs, "output")):
        missing = [nm for nm in names if nm not in table]
        if missing:
            raise ConfigError(f"{where} has no {what} {missing[0]!r} (the plant's); its "
                              f"{what}s: {', '.join(table) or '(none)'}")
    u_vr = [inputs[nm].value_reference for nm in plant.input_names]
    y_vr = [outputs[nm].value_reference for nm in plant.output_names]
    params = {v.name: v for v in fmu.parameters}
    init = [(params[k].value_reference, float(v))
            for k, v in getattr(plant, "parameter_values", {}).items()
            if k in params and params[k].start != v]
    init += [(inputs[k].value_reference, float(v))
             for k, v in getattr(plant, "held_inputs", {}).items() if k in inputs]
    return u_vr, y_vr, init


def build_rt_fmu(
    plant,
    plant_fmu: FmuDescription,
    fs: float,
    beta,
    steps,
    out,
    *,
    formula: str = "",
    operating_point=None,
    J: float | None = None,
    environment=None,
    compiler: str | bool | None = None,
) -> FmuBuild:
    """Write a Co-Simulation FMU that runs the formula on the plant FMU's equations.

    Parameters
    ----------
    plant : Plant
        The plant the formula is checked on (stability, J) and whose trim gives the start
        values: the :class:`~optdisc.model.fmi.FmuPlant` loaded from ``plant_fmu`` (or the
        CasADi model it was exported from). Its inputs and outputs are FMU variables of the
        same names; it has the FMU's number of continuous states.
    plant_fmu : FmuDescription
        The Model Exchange FMU (:func:`optdisc.model.fmi.read_fmu`); its archive is copied
        into the new FMU.
    fs, beta, steps, out, formula, operating_point, J, environment, compiler
        As for :func:`optdisc.export.fmu.build_fmu`.

    Returns
    -------
    FmuBuild
        ``binary`` is the wrapper's own; the plant's is under ``resources/plant/``.

    Raises
    ------
    ConfigError
        Counts that differ between ``plant`` and the FMU, no binary for this platform, an
        unwritable output, FMPy missing.
    UnstableDesignError
        The formula is unstable at ``fs`` on the linearized plant.
    """
    path = check_fmu_path(out)
    headers = fmi_headers_dir()
    u_vr, y_vr, init = _plant_calls(plant, plant_fmu)
    d = frame_design(plant, fs, beta, steps, formula=formula, J=J, environment=environment)
    fam, b = d.family, d.beta
    names = FmiNames(plant, None if d.names.per_state else tuple(d.names.coefficients),
                   parameters={}, structured=True)
    op = operating_point if operating_point is not None else plant.trim()
    pre = c_identifier(plant.name)
    model_id = f"{pre}_rt"
    update = _update_function(fam, plant.n, f"{model_id}_update")
    cg = ca.CodeGenerator(f"{model_id}_fmi2.c", {"with_header": True, "casadi_real": "double",
                                                   "prefix": f"{model_id}_casadi_"})
    cg.add(update)
    sources = [f"{model_id}_fmi2.c"]
    prov = dict(d.provenance)
    prov["description"] = (f"{d.provenance['description']} The equations are the Model "
                           f"Exchange FMU {plant_fmu.model_name!r} (identifier "
                           f"{plant_fmu.model_identifier}, GUID {plant_fmu.guid}) in "
                           "resources/plant/, stepped by the formula.")
    prov["annotation"] = {**d.provenance["annotation"],
                          "plantFmu": plant_fmu.model_identifier, "plantGuid": plant_fmu.guid}
    xml_values, table, c_values = model_description(plant, names, op, b, d.fs, d.steps, prov,
                                                      model_id, sources, parameters={})
    lags = fam.derivative_memory
    backend = {
        "casadi_code": cg.dump(), "casadi_version": ca.__version__, "family": fam.name,
        "nx": plant.n, "nu": plant.m, "ny": plant.p, "memory": max(int(lags), 1),
        "fs": fmt_real(d.fs), "dt": fmt_real(1.0 / d.fs), "steps": int(d.steps),
        "sz_arg": max(update.sz_arg(), 5), "sz_res": max(update.sz_res(), 1),
        "sz_iw": max(update.sz_iw(), 1), "sz_w": max(update.sz_w(), 1),
        "plant_id": plant_fmu.model_identifier, "plant_guid": plant_fmu.guid,
        "platform": FMI_PLATFORM,
        "beta": c_list(list(b) if b.size else [0.0], fmt_real),
        "x0": c_list(op.x0, fmt_real), "u0": c_list(op.u0, fmt_real),
        "plant_u_vr": c_list(u_vr, str), "plant_y_vr": c_list(y_vr, str),
        "ninit": len(init), "plant_init_vr": c_list([r for r, _ in init] + [0], str),
        "plant_init_value": c_list([v for _, v in init] + [0.0], fmt_real),
        "nbeta": max(int(b.size), 1),  # C has no empty array: no coefficient is one 0
    }
    head = render("fmi2_plant_head.c.in", **backend).rstrip("\n")
    body = render("fmi2_plant_body.c.in", pre=model_id).rstrip("\n")
    doc = (f" * The frame steps the equations of the Model Exchange FMU "
           f"{repr(plant_fmu.model_name).replace('*/', '* /')} (resources/plant/): each frame\n"
           " * sets its time, continuous states and inputs and calls its fmi2GetDerivatives "
           "once.")

    def texts(guid):
        xml = render("modelDescription.xml.in", guid=guid, **xml_values)
        glue = render("fmi2.c.in", pre=model_id, guid=guid, max_frames=MAX_FRAMES_PER_STEP,
                      source_doc=f"the formula on the FMU {plant_fmu.model_identifier}",
                      backend_doc=doc, backend_head=head, backend_body=body, **c_values)
        return xml, glue

    guid = content_guid(texts(""), plant_fmu.path.read_bytes())
    with tempfile.TemporaryDirectory(prefix="optdisc-fmu-") as tmp:
        root = Path(tmp)
        src_dir = root / "sources"
        src_dir.mkdir()
        for hname in FMI_HEADERS:
            shutil.copyfile(headers / hname, src_dir / hname)
        xml, glue = texts(guid)
        (root / "modelDescription.xml").write_text(xml, encoding="utf-8")
        (src_dir / sources[0]).write_text(glue, encoding="utf-8")
        with zipfile.ZipFile(plant_fmu.path) as zf:
            zf.extractall(root / "resources" / "plant")
        (root / "resources" / "plant" / "resources").mkdir(exist_ok=True)
        binary, note = build_binary(compiler, root, sources, model_id, libs=("-lm", "-ldl"))
        write_fmu_zip(root, path)
    fid = d.fidelity
    return FmuBuild(
        path=path, model_identifier=model_id, guid=guid, fs=d.fs, steps=d.steps,
        beta=tuple(float(v) for v in b), formula=d.label, family=fam.name, J=d.J,
        spectral_radius=float(fid.spectral_radius),
        simulator_spectral_radius=float(fid.simulator_spectral_radius), binary=binary,
        binary_note=note, variables=table, renamed=dict(names.renamed), order=int(fam.order),
        structure=str(fam.structure),
        coefficients=tuple(np.asarray(fam.coefficients(b, plant.n), dtype=float).tolist()),
    )
