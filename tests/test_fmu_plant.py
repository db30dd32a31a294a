"""FMI 2.0 Model Exchange FMUs as plants: a hand-written C FMU (tests/data/oscillator_fmu, built
by the system compiler and validated by FMPy) trimmed, linearized (directional derivatives and
central differences), evaluated, designed for, mapped and simulated as the same equations
written as a CasADi model; the CLI's FMU options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from _oscillator_fmu import (  # noqa: E402
    CC,
    DEFAULTS,
    F_START,
    build,
    casadi_plant,
    model_description,
)
from fmpy.validation import validate_fmu  # noqa: E402

import optdisc  # noqa: E402
from optdisc import load_plant  # noqa: E402
from optdisc.analysis.fidelity_map import GridSpec, fidelity_map  # noqa: E402
from optdisc.cli import main  # noqa: E402
from optdisc.design import design  # noqa: E402
from optdisc.errors import PlantKindError, UnknownParameterError  # noqa: E402
from optdisc.model.fmi import FmuPlant, FmuSelection, load_fmu_plant, read_fmu  # noqa: E402

pytestmark = pytest.mark.skipif(CC is None or fmpy.platform != "linux64",
                                reason="needs a C compiler and linux64 FMU binaries")

FS = 20.0


@pytest.fixture(scope="session")
def osc(tmp_path_factory):
    """The oscillator FMU with and without directional derivatives, validated by FMPy."""
    folder = tmp_path_factory.mktemp("oscillator")
    tunable = model_description()
    for var in tunable.getroot().find("ModelVariables"):
        if var.get("causality") == "parameter":
            var.set("variability", "tunable")
    fmus = {"directional": build(folder, "osc"),
            "plain": build(folder, "osc_plain", directional=False),
            "tunable": build(folder, "osc_tunable", tree=tunable)}
    for path in fmus.values():
        assert validate_fmu(str(path)) == []
    return fmus


def closed_form(**overrides):
    """The trim state x0 and A, B, C, D of the oscillator at F = 1, in closed form."""
    p = {**DEFAULTS, **overrides}
    roots = np.roots([p["k3"], 0.0, p["k"], -F_START])
    x0 = float(roots[np.argmin(np.abs(roots.imag))].real)
    a21, a22, b = -(p["k"] + 3 * p["k3"] * x0 ** 2) / p["m"], -p["c"] / p["m"], 1 / p["m"]
    A = np.array([[0.0, 1.0], [a21, a22]])
    B = np.array([[0.0], [b]])
    return x0, A, B, np.array([[1.0, 0.0], [a21, a22]]), np.array([[0.0], [b]])


def test_description_from_the_model_description(osc):
    desc = read_fmu(osc["directional"])
    assert desc.fmi_version == "2.0" and desc.model_identifier == "oscillator"
    assert desc.provides_directional_derivative
    assert not read_fmu(osc["plain"]).provides_directional_derivative
    assert [v.name for v in desc.states] == ["x", "v"]
    assert [v.name for v in desc.derivatives] == ["der(x)", "der(v)"]
    assert [(v.name, v.value_reference, v.unit, v.start) for v in desc.inputs] == [
        ("F", 4, "N", 1.0)]
    assert [v.name for v in desc.outputs] == ["y", "a"]
    assert {v.name: v.start for v in desc.parameters} == DEFAULTS
    assert desc.states[0].nominal == 0.5 and desc.states[0].description == "position"


def test_plant_signals_and_parameters(osc):
    plant = load_plant(str(osc["directional"]))
    assert isinstance(plant, FmuPlant) and plant.jacobian == "directional"
    assert (plant.state_names, plant.input_names, plant.output_names) == (
        ("x", "v"), ("F",), ("y", "a"))
    assert plant.units == {"x": "m", "v": "m/s", "F": "N", "y": "m", "a": "m/s2"}
    assert plant.signals["F"].description == "applied force"
    assert {k: q.value for k, q in plant.parameters.items()} == DEFAULTS
    assert plant.parameter_values == DEFAULTS and plant.held_inputs == {}


def test_trim_and_directional_linearization_match_closed_form(osc):
    plant = load_plant(str(osc["directional"]))
    op = plant.trim()
    x0, *mats = closed_form()
    assert abs(op.x0[0] - x0) < 1e-12 and abs(op.x0[1]) < 1e-12
    lin = plant.linearize(op)
    assert lin.method == "directional derivatives" and lin.error_estimate == 0.0
    for got, want in zip((lin.A, lin.B, lin.C, lin.D), mats):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_the_jacobian_is_the_fmus_own(tmp_path):
    """An FMU whose directional derivatives are off by 1e-3 gives A, B, C, D off by exactly that
    where its ModelStructure declares a dependency (they are its fmi2GetDirectionalDerivative,
    not differences); central differences do not see the offset."""
    path = str(build(tmp_path, "offset", defines=("OSC_DD_OFFSET=1e-3",)))
    _, *mats = closed_form()
    declared = (np.array([[0, 1], [1, 1]]), np.array([[0], [1]]), np.array([[1, 0], [1, 1]]),
                np.array([[0], [1]]))
    for jacobian, offset in (("directional", 1e-3), ("differences", 0.0)):
        lin = load_fmu_plant(path, None, FmuSelection(jacobian=jacobian)).linearize()
        for got, want, mask in zip((lin.A, lin.B, lin.C, lin.D), mats, declared):
            np.testing.assert_allclose(got, want + offset * mask, rtol=0, atol=1e-8)


@pytest.mark.parametrize("which", ["plain", "directional"])
def test_central_differences_report_an_honest_estimate(osc, which):
    """Without directional derivatives (or with them switched off) the Jacobians are central
    differences; the true error is below the reported estimate, which is small."""
    plant = load_fmu_plant(osc[which], {"k": 9.0},
                           FmuSelection(jacobian="auto" if which == "plain" else "differences"))
    assert plant.jacobian == "differences"
    lin = plant.linearize()
    x0, *mats = closed_form(k=9.0)
    assert abs(lin.x0[0] - x0) < 1e-12
    assert lin.method == "central differences"
    true_error = max(float(np.max(np.abs(g - w)))
                     for g, w in zip((lin.A, lin.B, lin.C, lin.D), mats))
    assert true_error <= lin.error_estimate < 1e-8


def test_a_fine_table_gets_an_honest_estimate_of_j(osc, tmp_path):
    """Equations rounded to 1e-14 (a fine table: noise the rounding bound does not cover)
    give entry estimates above the entries' true errors and a J whose reported error from
    the linearization is above its true difference to the exact Jacobians' J, and still
    accepted."""
    fine = load_fmu_plant(build(tmp_path, "fine", directional=False,
                                defines=("OSC_ROUGH=1e-14",)))
    exact = load_fmu_plant(osc["directional"])
    lin, ref = fine.linearize(), exact.linearize()
    E = np.abs(np.block([[M - R for M, R in zip(lin.displaced[:2], (lin.A, lin.B))],
                         [M - R for M, R in zip(lin.displaced[2:], (lin.C, lin.D))]]))
    got = np.block([[lin.A, lin.B], [lin.C, lin.D]])
    want = np.block([[ref.A, ref.B], [ref.C, ref.D]])
    assert np.all(np.abs(got - want) <= E)
    beta = optdisc.get_formula("ab2").beta_vector(2)
    fid = optdisc.evaluate(optdisc.make_problem(fine, FS, 2), beta)
    J0 = optdisc.evaluate(optdisc.make_problem(exact, FS, 2), beta).J
    assert abs(fid.J - J0) <= fid.J_linearization_error <= 1e-6 * fid.J


def test_J_and_design_equal_the_casadi_model(osc):
    """J of AB2 to 1e-9 (directional derivatives) and 1e-6 (central differences), the
    IPOPT design to 1e-7, against the same equations as a CasADi plant."""
    ref = casadi_plant()
    ab2 = optdisc.get_formula("AB2").beta_vector(2)
    want = optdisc.evaluate(optdisc.make_problem(ref, FS, 2), ab2).J
    for ref_, tol in ((str(osc["directional"]), 1e-9),
                      (str(osc["directional"]) + "?jacobian=differences", 1e-6)):
        got = optdisc.evaluate(optdisc.make_problem(load_plant(ref_), FS, 2), ab2).J
        assert abs(got - want) <= tol * want
    d_ref = design(optdisc.make_problem(ref, FS, 2), "ipopt")
    d_fmu = design(optdisc.make_problem(load_plant(str(osc["directional"])), FS, 2), "ipopt")
    assert d_ref.converged and d_fmu.converged
    np.testing.assert_allclose(d_fmu.beta, d_ref.beta, rtol=0, atol=1e-7)


def test_tunable_parameters_are_set(osc):
    """Parameters of variability tunable (inputs of CasADi's FMU function unless given) take
    the values set, as fixed ones do."""
    ab2 = optdisc.get_formula("AB2").beta_vector(2)
    want = optdisc.evaluate(optdisc.make_problem(casadi_plant(k=9.0, c=1.0), FS, 2), ab2).J
    plant = load_plant(str(osc["tunable"]), {"k": 9.0, "c": 1.0})
    got = optdisc.evaluate(optdisc.make_problem(plant, FS, 2), ab2).J
    assert abs(got - want) <= 1e-9 * want


def test_simulate_steps_the_fmu(osc):
    ref = casadi_plant()
    beta = optdisc.get_formula("AB2").beta_vector(2)
    a = optdisc.simulate(load_plant(str(osc["directional"])), FS, beta, 2,
                         input_signal="step:0.5@0.05", t_end=2.0)
    b = optdisc.simulate(ref, FS, beta, 2, input_signal="step:0.5@0.05", t_end=2.0)
    assert not a.diverged and a.frames == b.frames == 40
    assert abs(a.error_integral - b.error_integral) <= 1e-8 * b.error_integral


def test_map_over_fmu_parameters(osc, tmp_path):
    """A fidelity map over two FMU parameters (point by point) equals the CasADi model's J."""
    res = fidelity_map(str(osc["directional"]), FS,
                       [GridSpec("k", 6.0, 10.0, 2), GridSpec("c", 1.0, 1.4, 2)], formula="ab2")
    assert set(res.status.reshape(-1)) == {"ok"}
    ab2 = optdisc.get_formula("AB2").beta_vector(2)
    for i, k in enumerate((6.0, 10.0)):
        for j, c in enumerate((1.0, 1.4)):
            want = optdisc.evaluate(optdisc.make_problem(casadi_plant(k=k, c=c), FS, 2), ab2).J
            assert abs(res.J[i, j] - want) <= 1e-9 * want


def test_structured_parameter_names(tmp_path, capsys):
    """A parameter named as Modelica tools name them (``spring.k``) is set, listed and mapped
    over."""
    tree = model_description()
    for var in tree.getroot().find("ModelVariables"):
        if var.get("name") == "k":
            var.set("name", "spring.k")
    path = build(tmp_path, "structured", tree=tree)
    plant = load_plant(str(path), {"spring.k": 9.0})
    assert plant.parameters["spring.k"].value == 9.0
    res = fidelity_map(str(path), FS, [GridSpec("spring.k", 6.0, 10.0, 2)], formula="ab2")
    ab2 = optdisc.get_formula("AB2").beta_vector(2)
    for i, k in enumerate((6.0, 10.0)):
        want = optdisc.evaluate(optdisc.make_problem(casadi_plant(k=k), FS, 2), ab2).J
        assert abs(res.J[i] - want) <= 1e-9 * want
    code, out, err = cli(capsys, "design", path, "--fs", FS, "--envelope", "spring.k=6,10")
    assert code == 0, err


def test_selection_and_trim_options(osc):
    path = str(osc["directional"])
    plant = load_fmu_plant(path, None, FmuSelection(outputs=("y",)))
    assert plant.output_names == ("y",) and plant.p == 1
    # an output fixed, the input free: F = k x + k3 x^3 at x = 0.2
    op = load_fmu_plant(path, None, FmuSelection(trim_free=("F",),
                                                 trim_fix=(("y", 0.2),))).trim()
    assert abs(op.x0[0] - 0.2) < 1e-12 and abs(op.u0[0] - (8 * 0.2 + 0.5 * 0.2 ** 3)) < 1e-12
    with pytest.raises(UnknownParameterError, match=r"osc\.fmu.*no real input 'G'.*F"):
        load_fmu_plant(path, None, FmuSelection(inputs=("G",)))
    with pytest.raises(UnknownParameterError, match=r"osc\.fmu.*no real parameter 'kk'"):
        load_plant(path, {"kk": 1.0})
    with pytest.raises(PlantKindError, match="CasADi expressions"):
        load_plant(path).check_expressions("optdisc codegen")


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_trim_design_and_refusals(osc, capsys, tmp_path):
    path = osc["directional"]
    code, out, _ = cli(capsys, "trim", path, "--json", "--fmu-jacobian", "differences",
                       "--set", "k=9")
    rep = json.loads(out)
    assert code == 0 and rep["jacobian_method"] == "central differences"
    assert 0 < rep["jacobian_error_estimate"] < 1e-8 and rep["parameters"]["k"] == 9.0
    code, out, _ = cli(capsys, "trim", path, "--trim-free", "F", "--trim-fix", "y=0.2",
                       "--outputs", "y", "--json")
    rep = json.loads(out)
    assert code == 0 and rep["output_names"] == ["y"] and abs(rep["x0"][0] - 0.2) < 1e-12
    code, out, _ = cli(capsys, "design", path, "--fs", FS, "--json")
    rep = json.loads(out)
    assert code == 0 and rep["converged"] and rep["jacobian_method"] == "directional derivatives"
    code, out, _ = cli(capsys, "evaluate", path, "--fs", FS, "--formula", "AB2")
    assert code == 0 and "A, B, C, D by directional derivatives" in out
    code, out, err = cli(capsys, "compare", path, "--fs", FS, "--solvers", "ipopt,newton")
    assert code == 0 and "| 20 | 2 | newton | converged |" in out, err
    code, out, err = cli(capsys, "simulate", path, "--fs", FS, "--formula", "AB2", "--input",
                         "step:0.5@0.05", "--t-end", "1", "--json")
    assert code == 0 and not json.loads(out)["diverged"], err
    code, _, err = cli(capsys, "codegen", path, "--fs", FS, "--formula", "AB2", "--out",
                       tmp_path / "c")
    assert code == 2 and "CasADi expressions" in err and "osc.fmu" in err
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())
    code, _, err = cli(capsys, "trim", "rotor", "--inputs", "theta")
    assert code == 2 and "--inputs apply to FMU plants" in err


def test_envelope_design_over_an_fmu_parameter(osc, capsys, tmp_path):
    """The envelope design over the FMU's stiffness equals the CasADi model's."""
    model = tmp_path / "osc_model.py"
    model.write_text("from _oscillator_fmu import casadi_plant as make_plant\n")
    docs = []
    for ref in (osc["directional"], model):
        code, out, err = cli(capsys, "design", ref, "--fs", FS, "--envelope", "k=6,10", "--json")
        assert code == 0, err
        docs.append(json.loads(out))
    fmu, cas = docs
    assert abs(fmu["sum"] - cas["sum"]) <= 1e-9 * cas["sum"]
    np.testing.assert_allclose(fmu["beta"], cas["beta"], rtol=0, atol=1e-7)


def test_study_of_an_fmu_next_to_the_study_file(osc, tmp_path):
    """A study's relative FMU reference (with a selection query) is resolved against the
    study file's folder, and the study runs."""
    import shutil

    from optdisc.study.run import run_study
    from optdisc.study.spec import load_study

    shutil.copy(osc["directional"], tmp_path / "osc.fmu")
    (tmp_path / "s.toml").write_text(
        'name = "fmu"\n[model]\nref = "osc.fmu?outputs=y"\nparameters = { k = 9.0 }\n'
        '[design]\nrates = [20]\nformulas = ["two-step"]\nsolvers = ["ipopt"]\n')
    study = load_study(tmp_path / "s.toml")
    assert study.model.ref == str(tmp_path / "osc.fmu") + "?outputs=y"
    res = run_study(study, tmp_path / "out", progress="none", plots=False)
    rec = res.record("fs20-two-step-ipopt")
    plant = load_fmu_plant(osc["directional"], {"k": 9.0}, FmuSelection(outputs=("y",)))
    want = design(optdisc.make_problem(plant, FS, 2), "ipopt")
    assert rec.status == "ok", rec.error
    assert abs(rec.result["J"] - want.J) <= 1e-9 * want.J


def test_reference_round_trip_and_refusals(osc):
    """A selection survives its model reference; asking for directional derivatives an FMU
    does not provide, or a bad query, is refused."""
    from optdisc.errors import ParameterValueError
    from optdisc.model.fmi import fmu_reference, parse_fmu_reference

    sel = FmuSelection(inputs=("F",), outputs=("y", "a"), trim_free=("F",),
                       trim_fix=(("y", 0.2), ("v", -1e-3)), jacobian="differences")
    ref = fmu_reference("dir/p q.fmu", sel)
    assert parse_fmu_reference(ref) == (Path("dir/p q.fmu"), sel)
    assert fmu_reference("p.fmu") == "p.fmu"
    with pytest.raises(ParameterValueError, match="does not provide directional derivatives"):
        load_fmu_plant(osc["plain"], None, FmuSelection(jacobian="directional"))
    with pytest.raises(ParameterValueError, match="unknown key 'input'"):
        load_plant(str(osc["directional"]) + "?input=F")
    with pytest.raises(ParameterValueError, match="both free"):
        load_fmu_plant(osc["directional"], None,
                       FmuSelection(trim_free=("F",), trim_fix=(("F", 1.0),)))
