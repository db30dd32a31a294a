"""FMI 2.0 Model Exchange FMUs of CasADi plants (alone and with the frame's Co-Simulation) and
real-time Co-Simulation FMUs of a Model Exchange FMU plant, checked by FMPy: validation,
CVode against an accurate integration of the CasADi plant, directional derivatives against
the exact linearization, and the real-time FMU against optdisc's stepping of the CasADi
model."""

from __future__ import annotations

import ctypes
import json
import shutil
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from _fmu_checks import build_with_fmpy, family_frames  # noqa: E402
from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi2 import FMU2Model  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from optdisc.cli import main  # noqa: E402
from optdisc.export.fmu_me import build_me_fmu  # noqa: E402
from optdisc.model.loading import load_plant  # noqa: E402
from optdisc.study.bundle import read_design  # noqa: E402

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")

# (model, input steps, step time s, horizon s): a 3-degree pitch step of the rotor; an elevator
# step of the Aerosonde with the throttle held
ME_CASES = {
    "rotor": (np.deg2rad([3.0]), 0.5, 3.0),
    "aerosonde": (np.array([np.deg2rad(-1.0), 0.0]), 1.0, 6.0),
}
FRAMES = 300
STEP_FRAME = 20


@pytest.fixture(scope="session")
def me_fmus(tmp_path_factory):
    """model -> (path, plant): the rotor by the CLI (its parameters settable), the Aerosonde
    by the function without parametric equations (its parameters compiled)."""
    d = tmp_path_factory.mktemp("me")
    out = {}
    assert main(["fmu", "rotor", "--interface", "me", "--out", str(d / "rotor.fmu")]) == 0
    out["rotor"] = (d / "rotor.fmu", load_plant("rotor"))
    plant = load_plant("aerosonde")
    build_me_fmu(plant, d / "aerosonde.fmu")
    out["aerosonde"] = (d / "aerosonde.fmu", plant)
    return out


@pytest.fixture(scope="session")
def both_fmu(tmp_path_factory):
    path = tmp_path_factory.mktemp("both") / "rotor.fmu"
    assert main(["fmu", "rotor", "--interface", "both", "--fs", "35", "--formula", "ab2",
                 "--out", str(path)]) == 0
    return path


@pytest.fixture(scope="session")
def design30(tmp_path_factory):
    """``optdisc design rotor --fs 30 --json``, saved as D.json."""
    import contextlib
    import io

    path = tmp_path_factory.mktemp("design") / "D.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["design", "rotor", "--fs", "30", "--json"]) == 0
    path.write_text(buf.getvalue())
    return path


@pytest.fixture(scope="session")
def rt_fmu(tmp_path_factory, me_fmus, design30):
    """``optdisc fmu rotor_me.fmu --design D.json --out rt.fmu``: the rotor's ME FMU (loaded
    as an FMU plant, which checks the formula and gives the trim) wrapped with the 30 Hz
    two-step design."""
    path = tmp_path_factory.mktemp("rt") / "rt.fmu"
    assert main(["fmu", str(me_fmus["rotor"][0]), "--design", str(design30), "--out",
                 str(path)]) == 0
    return path, read_design(str(design30))


def _by_name(path):
    return {v.name: v for v in read_model_description(str(path)).modelVariables}


@pytest.mark.parametrize("model", sorted(ME_CASES))
def test_me_fmu_validates_and_describes_the_plant(me_fmus, model):
    path, plant = me_fmus[model]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    assert md.modelExchange is not None and md.coSimulation is None
    assert md.modelExchange.providesDirectionalDerivative is True
    assert md.numberOfEventIndicators == 0
    by = _by_name(path)
    op = plant.trim()
    assert [d.variable.derivative.name for d in md.derivatives] == [
        f"state.{s}" for s in plant.state_names]
    for nm, x0 in zip(plant.state_names, op.x0):
        v = by[f"state.{nm}"]
        assert v.variability == "continuous" and float(v.start) == x0
        info = plant.signals.get(nm)
        if info is not None and info.unit:
            assert v.unit == info.unit
    for nm, u0 in zip(plant.input_names, op.u0):
        assert by[nm].causality == "input" and float(by[nm].start) == u0
    for k, q in plant.parameters.items():
        v = by[f"parameter.{k}"]
        assert v.causality == "parameter" and v.variability == "fixed"
        if isinstance(q.value, str):
            continue
        assert float(v.start) == float(q.value)
        if model == "rotor":  # by the CLI, with the Model's parametric equations: settable
            assert v.min is None and v.max is None
        else:  # build_me_fmu without them: compiled
            assert float(v.min) == float(v.max) == float(q.value)
    # dependencies of the derivatives are the nonzero pattern of [A B] at the trim
    lin = plant.linearize()
    index = {v.name: i + 1 for i, v in enumerate(md.modelVariables)}
    for i, d in enumerate(md.derivatives):
        deps = {v.name for v in d.dependencies}
        for j, nm in enumerate(plant.state_names):
            if lin.A[i, j] != 0:
                assert f"state.{nm}" in deps
        for j, nm in enumerate(plant.input_names):
            if lin.B[i, j] != 0:
                assert nm in deps
    assert index  # every unknown names a variable


def _accurate(plant, delta, ts, times):
    """x(t) of the CasADi plant at ``times`` (input u0 before ``ts``, u0 + delta after) by
    scipy's DOP853 at rtol 1e-13."""
    op = plant.trim()
    out = np.empty((times.size, plant.n))
    x = op.x0.copy()
    for lo, hi, u in ((0.0, ts, op.u0), (ts, times[-1], op.u0 + delta)):
        sel = (times >= lo) & (times <= hi)
        sol = solve_ivp(lambda t, z, u=u: plant.rhs(z, u), (lo, hi), x, method="DOP853",
                        rtol=1e-13, atol=1e-14, dense_output=True)
        assert sol.success
        out[sel] = sol.sol(times[sel]).T
        x = sol.y[:, -1]
    return out


@pytest.mark.parametrize("model", sorted(ME_CASES))
def test_cvode_on_the_me_fmu_matches_the_accurate_simulation(me_fmus, model):
    """FMPy's CVode (rtol 1e-12) on the ME FMU against DOP853 on the CasADi plant, same input
    step: every state to 1e-8 of its largest excursion from the trim (the step moves it)."""
    path, plant = me_fmus[model]
    delta, ts, t_end = ME_CASES[model]
    op = plant.trim()
    dtype = [("time", float)] + [(nm, float) for nm in plant.input_names]
    sig = np.array([(0.0, *op.u0), (ts, *op.u0), (ts, *(op.u0 + delta)),
                    (t_end, *(op.u0 + delta))], dtype=dtype)
    states = [f"state.{s}" for s in plant.state_names]
    res = simulate_fmu(str(path), fmi_type="ModelExchange", solver="CVode",
                       relative_tolerance=1e-12, stop_time=t_end, output_interval=0.01,
                       input=sig, output=states + list(plant.output_names))
    t = res["time"]
    X_fmu = np.column_stack([res[s] for s in states])
    X_ref = _accurate(plant, delta, ts, t)
    scale = np.max(np.abs(X_ref - op.x0), axis=0)
    assert np.all(scale > 1e-6)  # the step moved every state
    err = np.max(np.abs(X_fmu - X_ref), axis=0) / scale
    assert np.all(err <= 1e-8), err
    Y_ref = np.array([plant.output(x, op.u0 + (delta if tk > ts else 0.0))
                      for x, tk in zip(X_ref, t)])
    Y_fmu = np.column_stack([res[nm] for nm in plant.output_names])
    keep = t != ts  # at the step time FMPy records both sides
    yscale = np.maximum(np.max(np.abs(Y_ref - op.y0), axis=0), 1e-12)
    assert np.all(np.max(np.abs(Y_fmu[keep] - Y_ref[keep]), axis=0) / yscale <= 1e-8)


class _Model:
    """One FMU2Model instance in continuous-time mode."""

    def __init__(self, path, start=None):
        md = read_model_description(str(path))
        self.md = md
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(path)),
                             modelIdentifier=md.modelExchange.modelIdentifier,
                             instanceName="jac")
        self.fmu.instantiate()
        if start:
            self.fmu.setReal([self.vr[k] for k in start], [float(v) for v in start.values()])
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.fmu.newDiscreteStates()
        self.fmu.enterContinuousTimeMode()

    def jacobian(self, unknowns, knowns):
        cols = []
        for k in knowns:
            cols.append(self.fmu.getDirectionalDerivative(
                [self.vr[u] for u in unknowns], [self.vr[k]], [1.0]))
        return np.array(cols).T

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("model", sorted(ME_CASES))
def test_directional_derivatives_are_the_exact_linearization(me_fmus, model):
    """fmi2GetDirectionalDerivative, column by column, equals A, B, C, D of
    ``plant.linearize()`` at the trim and the plant's Jacobians away from it (1e-12 of each
    matrix's largest entry: the same CasADi expressions, compiled)."""
    path, plant = me_fmus[model]
    m = _Model(path)
    try:
        xs = [f"state.{s}" for s in plant.state_names]
        der = [f"der({s})" for s in xs]
        us, ys = list(plant.input_names), list(plant.output_names)

        def check(want):
            for got, ref in zip((m.jacobian(der, xs), m.jacobian(der, us), m.jacobian(ys, xs),
                                 m.jacobian(ys, us)), want):
                tol = 1e-12 * max(np.max(np.abs(ref)), 1.0)
                np.testing.assert_allclose(got, ref, rtol=0, atol=tol)

        lin = plant.linearize()
        check((lin.A, lin.B, lin.C, lin.D))
        op = plant.trim()
        x1 = op.x0 + 0.05 * (1.0 + np.abs(op.x0))
        u1 = op.u0 + 0.01
        m.fmu.setContinuousStates((ctypes.c_double * plant.n)(*x1), plant.n)
        m.fmu.setReal([m.vr[u] for u in us], u1.tolist())
        check([J.full() for J in plant.jacobian_function(x1, u1)])
        # and the derivatives themselves at that point (the same compiled expressions)
        dx = (ctypes.c_double * plant.n)()
        m.fmu.getDerivatives(dx, plant.n)
        np.testing.assert_allclose(np.array(dx), plant.rhs(x1, u1), rtol=1e-14, atol=1e-14)
    finally:
        m.close()


def test_both_interfaces_in_one_fmu(both_fmu, me_fmus, tmp_path):
    """--interface both: FMPy validates it; its Co-Simulation is the frame FMU (the same
    frames as `optdisc fmu` with the same formula, bit for bit) and its Model Exchange the
    plant (the same derivatives and directional derivatives)."""
    assert validate_fmu(str(both_fmu)) == []
    md = read_model_description(str(both_fmu), validate=True)
    assert md.modelExchange is not None and md.coSimulation is not None
    assert float(md.defaultExperiment.stepSize) == 1.0 / 35.0
    cs_only = tmp_path / "cs.fmu"
    assert main(["fmu", "rotor", "--fs", "35", "--formula", "ab2", "--out", str(cs_only)]) == 0
    plant = load_plant("rotor")
    op = plant.trim()
    dt = 1.0 / 35.0
    sig = np.array([(0.0, op.u0[0]), ((STEP_FRAME - 0.5) * dt, op.u0[0]),
                    ((STEP_FRAME - 0.5) * dt, op.u0[0] + 0.05), ((FRAMES + 1) * dt,
                                                                 op.u0[0] + 0.05)],
                   dtype=[("time", float), ("theta", float)])
    out = ["beta", "zeta"] + [f"state.{s}" for s in plant.state_names]
    a = simulate_fmu(str(both_fmu), fmi_type="CoSimulation", stop_time=FRAMES * dt,
                     output_interval=dt, input=sig, output=out)
    b = simulate_fmu(str(cs_only), stop_time=FRAMES * dt, output_interval=dt, input=sig,
                     output=out)
    for nm in out:
        np.testing.assert_array_equal(a[nm], b[nm])
    assert np.ptp(a["state.beta"]) > 1e-4
    m = _Model(both_fmu)
    try:
        lin = plant.linearize()
        xs = [f"state.{s}" for s in plant.state_names]
        got = m.jacobian([f"der({s})" for s in xs], xs)
        np.testing.assert_allclose(got, lin.A, rtol=0, atol=1e-12 * np.max(np.abs(lin.A)))
    finally:
        m.close()


def test_rt_fmu_of_the_me_fmu_equals_optdisc_stepping(rt_fmu):
    """The rotor's ME FMU wrapped with the 30 Hz two-step design, run by FMPy over 300 frames
    with a pitch step: FMPy validates it, and every state and output equals optdisc's stepping
    of the CasADi rotor to 1e-9 of the signal's largest value. As for the frame FMU, FMPy's
    record at t_k holds x_k, y = h(x_k, u_{k-1}) and u_{k-1} (the outputs are read after the
    step, with the inputs last set)."""
    path, d = rt_fmu
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    assert md.coSimulation is not None and md.modelExchange is None
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert {"resources/plant/binaries/linux64/rotor.so",
            "resources/plant/modelDescription.xml"} <= names
    plant = load_plant("rotor")
    fs = d.fs
    op = plant.trim()
    dt = 1.0 / fs
    delta = np.deg2rad(3.0)
    ts = (STEP_FRAME - 0.5) * dt
    sig = np.array([(0.0, op.u0[0]), (ts, op.u0[0]), (ts, op.u0[0] + delta),
                    ((FRAMES + 1) * dt, op.u0[0] + delta)],
                   dtype=[("time", float), ("theta", float)])
    states = [f"state.{s}" for s in plant.state_names]
    res = simulate_fmu(str(path), stop_time=FRAMES * dt, output_interval=dt, input=sig,
                       output=list(plant.output_names) + ["theta"] + states)
    assert res.shape == (FRAMES + 1,)
    U_rec = res["theta"].reshape(-1, 1)
    X_py = family_frames(plant, fs, d.family, d.beta, U_rec[1:])
    Y_py = np.array([plant.output(X_py[k], U_rec[k]) for k in range(FRAMES + 1)])
    X_fmu = np.column_stack([res[s] for s in states])
    Y_fmu = np.column_stack([res[nm] for nm in plant.output_names])
    for got, want in ((X_fmu, X_py), (Y_fmu, Y_py)):
        scale = np.max(np.abs(want), axis=0)
        err = np.max(np.abs(got - want), axis=0) / scale
        assert np.all(err <= 1e-9), err
    assert np.ptp(X_py, axis=0).max() > 1e-3  # the step did something


def test_rt_fmu_guards(rt_fmu):
    """The frame FMU's guards: a communication step other than 1/fs and a NaN input are
    fmi2Error, with the state unchanged."""
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    path, d = rt_fmu
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="g")
    s.instantiate()
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        x0 = s.getReal([vr["state.beta"]])
        with pytest.raises(FMICallException):
            s.doStep(0.0, 0.7 / d.fs)
        s.setReal([vr["theta"]], [float("nan")])
        with pytest.raises(FMICallException):
            s.doStep(0.0, 1.0 / d.fs)
        assert s.getReal([vr["state.beta"]]) == x0
    finally:
        s.freeInstance()


def test_rt_fmu_instances_keep_their_own_plant_and_reset(rt_fmu):
    """Two instances in one process (each its own instance of the plant FMU), stepped
    interleaved with different inputs, keep their own states; the one with the trim input
    stays at the trim; fmi2Reset and a new initialization start again from the trim."""
    from fmpy.fmi2 import FMU2Slave

    path, d = rt_fmu
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unz = extract(str(path))
    op = load_plant("rotor").trim()
    dt = 1.0 / d.fs
    slaves = []
    for name in ("a", "b"):
        s = FMU2Slave(guid=md.guid, unzipDirectory=unz,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves.append(s)
    a, b = slaves
    try:
        a.setReal([vr["theta"]], [op.u0[0] + 0.05])
        for k in range(30):
            for s in slaves:
                s.doStep(k * dt, dt)
        xa = np.array(a.getReal([vr[f"state.{n}"] for n in ("beta", "zeta")]))
        xb = np.array(b.getReal([vr[f"state.{n}"] for n in ("beta", "zeta")]))
        np.testing.assert_allclose(xb, op.x0[[0, 2]], rtol=0, atol=1e-12)
        assert np.max(np.abs(xa - xb)) > 1e-3
        a.reset()
        a.setupExperiment(startTime=0.0)
        a.enterInitializationMode()
        a.exitInitializationMode()
        np.testing.assert_allclose(a.getReal([vr["state.beta"]]), [op.x0[0]], atol=1e-12)
        a.doStep(0.0, dt)
        np.testing.assert_allclose(a.getReal([vr["state.beta"]]), [op.x0[0]], atol=1e-12)
    finally:
        for s in slaves:
            s.freeInstance()


def test_cli_refuses_bad_combinations_before_writing(tmp_path, capsys, me_fmus, design30):
    out = tmp_path / "x.fmu"
    cases = [
        (["fmu", "rotor", "--interface", "me", "--fs", "30"], "--interface me"),
        (["fmu", "rotor", "--interface", "me", "--formula", "ab2"], "--formula"),
        (["fmu", "rotor", "--interface", "both"], "needs the formula"),
        (["fmu", "rotor"], "needs the formula"),
        (["fmu", str(me_fmus["rotor"][0]), "--interface", "me"], "an FMU already"),
        (["fmu", str(me_fmus["rotor"][0]), "--interface", "both", "--design", str(design30)],
         "Co-Simulation only"),
        (["fmu", str(me_fmus["aerosonde"][0]), "--design", str(design30)],
         "made for model 'rotor'"),
    ]
    for argv, msg in cases:
        assert main([*argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)
        assert not out.exists()


def test_cli_rt_refuses_a_cs_only_fmu_and_another_state_count(tmp_path, capsys, me_fmus):
    cs = tmp_path / "cs.fmu"
    assert main(["fmu", "rotor", "--fs", "35", "--formula", "ab2", "--out", str(cs)]) == 0
    out = tmp_path / "x.fmu"
    assert main(["fmu", str(cs), "--fs", "35", "--formula", "ab2", "--out", str(out)]) == 2
    assert "no Model Exchange interface" in capsys.readouterr().err
    # a design of the 4-state rotor for the 2-state pendulum's FMU
    pend = tmp_path / "pendulum.fmu"
    assert main(["fmu", "pendulum", "--interface", "me", "--out", str(pend)]) == 0
    assert main(["fmu", str(pend), "--fs", "100", "--beta", "1.5,1.5,1.5,1.5", "--out",
                 str(out)]) == 2
    assert "another number of states" in capsys.readouterr().err
    assert not out.exists()


def test_cli_me_json(tmp_path, capsys):
    out = tmp_path / "p.fmu"
    assert main(["fmu", "pendulum", "--interface", "me", "--json", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "fmu" and doc["model"] == "pendulum"
    assert doc["interfaces"] == ["ModelExchange"] and doc["cosimulation"] is None
    assert set(doc["parameters"]) == set(load_plant("pendulum").parameters)
    assert validate_fmu(str(out)) == []


def test_rt_fmu_coefficients_are_the_design(rt_fmu):
    """formula.beta.STATE of the FMU plant's states (its own names: state.beta, ...) are the
    design's coefficients, fixed parameters of that value only."""
    path, d = rt_fmu
    coeffs = [v for v in read_model_description(str(path)).modelVariables
              if v.name.startswith("formula.beta.")]
    plant = load_plant("rotor")
    assert [v.name for v in coeffs] == [f"formula.beta.state.{s}" for s in plant.state_names]
    for v, b in zip(coeffs, d.beta):
        assert v.causality == "parameter" and float(v.start) == float(v.min) == float(v.max) == b


@pytest.mark.parametrize("model", sorted(ME_CASES))
def test_me_fmu_loaded_back_is_the_casadi_plant(me_fmus, model):
    """The ME FMU loaded as an FMU plant (optdisc.model.fmi, directional derivatives): the
    same trim to 1e-12 and A, B, C, D to 1e-10 of each matrix's largest entry as the CasADi
    model, and the same J of AB2 to 1e-9 (relative)."""
    from optdisc.fidelity import evaluate
    from optdisc.problem.augmented import make_problem

    path, plant = me_fmus[model]
    fp = load_plant(str(path))
    assert fp.jacobian == "directional"
    op, op2 = plant.trim(), fp.trim()
    for a, b in ((op2.x0, op.x0), (op2.u0, op.u0)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(b))))
    lin, lin2 = plant.linearize(), fp.linearize()
    for a, b in ((lin2.A, lin.A), (lin2.B, lin.B), (lin2.C, lin.C), (lin2.D, lin.D)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(b))))
    fs = 35.0 if model == "rotor" else 50.0  # AB2 is stable at both
    beta = np.full(plant.n, 1.5)
    J = evaluate(make_problem(plant, fs, 2), beta).J
    J2 = evaluate(make_problem(fp, fs, 2), beta).J
    assert J is not None and J2 is not None and abs(J2 - J) <= 1e-9 * abs(J)


@pytest.mark.skipif(shutil.which("cmake") is None, reason="FMPy's build step needs cmake")
def test_source_fmu_with_both_interfaces_built_by_fmpy(both_fmu, tmp_path):
    """FMPy's own CMake build compiles the listed sources of the source FMU with both
    interfaces (the Co-Simulation part included by MODEL_fmi2cs.c): it validates, and its
    Model Exchange derivatives and Co-Simulation frames are those of the FMU compiled here."""
    src_fmu = tmp_path / "src.fmu"
    assert main(["fmu", "rotor", "--interface", "both", "--fs", "35", "--formula", "ab2",
                 "--out", str(src_fmu), "--source-only"]) == 0
    unz = build_with_fmpy(src_fmu, tmp_path)
    assert validate_fmu(str(unz)) == []
    dt = 1.0 / 35.0
    out = ["beta", "zeta", "state.beta_dot"]
    start = {"state.beta": 0.09}  # off the trim (0.0795 rad), so that the states move
    kw = dict(fmi_type="CoSimulation", stop_time=50 * dt, output_interval=dt, output=out,
              start_values=start)
    a, b = simulate_fmu(str(unz), **kw), simulate_fmu(str(both_fmu), **kw)
    assert np.ptp(b["state.beta_dot"]) > 1e-3
    for nm in out:
        np.testing.assert_allclose(a[nm], b[nm], rtol=1e-14, atol=0)
    kw = dict(fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
              stop_time=1.0, output_interval=0.1, output=out, start_values=start)
    a, b = simulate_fmu(str(unz), **kw), simulate_fmu(str(both_fmu), **kw)
    assert np.ptp(b["state.beta_dot"]) > 1e-3
    for nm in out:
        np.testing.assert_allclose(a[nm], b[nm], rtol=1e-12, atol=1e-15)


def test_rt_fmu_of_a_full_three_step_formula(me_fmus, tmp_path):
    """Any family wraps an FMU plant: AB3 written as full 4 x 4 coefficient matrices at
    300 Hz (--coefficients with 16 numbers per step), 300 frames from a state off the trim,
    equals optdisc's stepping (three-step frame function, two previous derivatives) of the
    CasADi rotor to 1e-9."""
    plant = load_plant("rotor")
    eye = np.eye(plant.n).ravel()
    text = ";".join(",".join(repr(float(c * v)) for v in eye) for c in (23 / 12, -16 / 12, 5 / 12))
    path = tmp_path / "rt3.fmu"
    assert main(["fmu", str(me_fmus["rotor"][0]), "--fs", "300", "--coefficients", text,
                 "--order", "0", "--out", str(path)]) == 0
    assert validate_fmu(str(path)) == []
    from optdisc.cli.options import parse_coefficients
    from optdisc.families.registry import family_for

    B, structure = parse_coefficients(text, plant.n)
    fam = family_for(3, 0, structure)
    beta = fam.parameters_from_coefficients(B, plant.n)
    fs = 300.0
    dt = 1.0 / fs
    op = plant.trim()
    x_start = op.x0 + np.array([0.01, 0.0, 0.0, 0.0])
    states = [f"state.{s}" for s in plant.state_names]
    res = simulate_fmu(str(path), stop_time=FRAMES * dt, output_interval=dt,
                       output=states, start_values={states[0]: x_start[0]})
    # reference from the same start state (the history starts at f(x_start, u0))
    X = [x_start]
    x, hist = x_start.copy(), np.tile(plant.rhs(x_start, op.u0), 2)
    step = fam.frame_function(plant.n)
    for _ in range(FRAMES):
        xdot = plant.rhs(x, op.u0)
        x = step(x, xdot, hist, beta, dt).full().ravel()
        hist = np.concatenate([xdot, hist[:plant.n]])
        X.append(x)
    X = np.array(X)
    X_fmu = np.column_stack([res[s] for s in states])
    scale = np.max(np.abs(X), axis=0)
    assert np.all(np.max(np.abs(X_fmu - X), axis=0) / scale <= 1e-9)
    assert np.ptp(X[:, 1]) > 1e-3


def test_rt_fmu_of_a_hand_written_fmu_with_a_parameter_set(tmp_path):
    """The real-time FMU of an FMU written by another tool (the hand-written C oscillator of
    tests/data, whose output a = v' feeds its input F through), with --set k=10 (set in the
    embedded plant before its initialization) and AB2 at 50 Hz: 300 frames with a force step
    equal optdisc's stepping of the oscillator's CasADi equations at k = 10 to 1e-9."""
    from _oscillator_fmu import build, casadi_plant

    plant_fmu = build(tmp_path, "oscillator")
    path = tmp_path / "rt.fmu"
    assert main(["fmu", str(plant_fmu), "--set", "k=10", "--fs", "50", "--formula", "ab2",
                 "--out", str(path)]) == 0
    assert validate_fmu(str(path)) == []
    plant = casadi_plant(k=10.0)
    fs, dt = 50.0, 1.0 / 50.0
    op = plant.trim()
    ts = (STEP_FRAME - 0.5) * dt
    sig = np.array([(0.0, op.u0[0]), (ts, op.u0[0]), (ts, op.u0[0] + 2.0),
                    ((FRAMES + 1) * dt, op.u0[0] + 2.0)], dtype=[("time", float), ("F", float)])
    states = ["state.x", "state.v"]
    res = simulate_fmu(str(path), stop_time=FRAMES * dt, output_interval=dt, input=sig,
                       output=states + ["y", "a", "F"])
    U_rec = res["F"].reshape(-1, 1)
    X_py = family_frames(plant, fs, 2, np.full(2, 1.5), U_rec[1:])  # AB2: beta = 1.5
    Y_py = np.array([plant.output(X_py[k], U_rec[k]) for k in range(FRAMES + 1)])
    for got, want in ((np.column_stack([res[s] for s in states]), X_py),
                      (np.column_stack([res["y"], res["a"]]), Y_py)):
        scale = np.max(np.abs(want), axis=0)
        assert np.all(np.max(np.abs(got - want), axis=0) / scale <= 1e-9)
    # at k = 8 (the FMU's own value) the trim would be x = 1/8, not 1/10
    np.testing.assert_allclose(res["state.x"][0], op.x0[0], rtol=1e-12)
    assert abs(op.x0[0] - 0.1) < 1e-3


def test_an_mx_plant_exports_with_its_dependencies(tmp_path):
    """A plant on MX symbols (expanded to SX for the C): its ME FMU validates, the
    ModelStructure has the direct feedthrough of u into y1 and none into y0, and CVode on it
    matches the accurate simulation; its frame FMU builds too."""
    import casadi as ca

    from optdisc import Plant
    from optdisc.export.fmu import build_fmu

    x, u = ca.MX.sym("x", 2), ca.MX.sym("u")
    plant = Plant(x, u, ca.vertcat(x[1], -4 * x[0] - 0.4 * x[1] + u), ca.vertcat(x[0], x[1] + u),
                  name="mx-osc")
    path = build_me_fmu(plant, tmp_path / "mx.fmu").path
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    deps = {o.variable.name: {v.name for v in o.dependencies} for o in md.outputs}
    assert deps == {"y0": {"state.x0"}, "y1": {"state.x1", "u0"}}
    res = simulate_fmu(str(path), fmi_type="ModelExchange", solver="CVode",
                       relative_tolerance=1e-12, stop_time=2.0, output_interval=0.01,
                       start_values={"state.x0": 1.0}, output=["state.x0", "state.x1"])
    ref = solve_ivp(lambda t, z: plant.rhs(z, [0.0]), (0.0, 2.0), [1.0, 0.0], method="DOP853",
                    rtol=1e-13, atol=1e-14, dense_output=True).sol(res["time"]).T
    got = np.column_stack([res["state.x0"], res["state.x1"]])
    assert np.max(np.abs(got - ref)) <= 1e-8 * np.max(np.abs(ref))
    cs = build_fmu(plant, 100.0, [1.5, 1.5], 2, tmp_path / "mx_cs.fmu")
    assert validate_fmu(str(cs.path)) == []


# parameters of the rotor set in its ME FMU, and the model loaded with the same overrides
ROTOR_SET = {"Omega": 25.0, "W": 15000.0}


def _fmi_set(values):
    return {f"parameter.{k}": v for k, v in values.items()}


def test_me_fmu_parameters_are_settable(me_fmus):
    """The rotor's numeric parameters are FMI parameters of variability fixed with their
    units and descriptions (its option ``inflow`` stays compiled); set before initialization
    (FMU2Model, and fmpy.simulate_fmu's start_values) they give the derivatives and the
    directional derivatives of the rotor loaded with the same overrides (1e-12 of each
    matrix's largest entry), and after initialization another value is refused."""
    path, plant = me_fmus["rotor"]
    want = load_plant("rotor", ROTOR_SET)
    by = _by_name(path)
    for k, q in plant.parameters.items():
        v = by[f"parameter.{k}"]
        assert v.causality == "parameter" and v.variability == "fixed"
        assert (v.description or "").startswith(q.description)
        if isinstance(q.value, str):
            assert "compiled" in v.description
        else:
            assert v.min is None and v.max is None and (v.unit or "") == q.unit
    m = _Model(path, _fmi_set(ROTOR_SET))
    try:
        xs = [f"state.{s}" for s in plant.state_names]
        der = [f"der({s})" for s in xs]
        us, ys = list(plant.input_names), list(plant.output_names)
        assert m.fmu.getReal([m.vr["parameter.Omega"]]) == [ROTOR_SET["Omega"]]
        op = plant.trim()  # the start values: the trim at the compiled parameters
        x1 = op.x0 + 0.05 * (1.0 + np.abs(op.x0))
        u1 = op.u0 + 0.01
        for x, u in ((op.x0, op.u0), (x1, u1)):
            m.fmu.setContinuousStates((ctypes.c_double * plant.n)(*x), plant.n)
            m.fmu.setReal([m.vr[k] for k in us], u.tolist())
            dx = (ctypes.c_double * plant.n)()
            m.fmu.getDerivatives(dx, plant.n)
            ref = want.rhs(x, u)
            np.testing.assert_allclose(np.array(dx), ref, rtol=0,
                                       atol=1e-12 * np.max(np.abs(ref)))
            for got, ref in zip((m.jacobian(der, xs), m.jacobian(der, us),
                                 m.jacobian(ys, xs), m.jacobian(ys, us)),
                                [J.full() for J in want.jacobian_function(x, u)]):
                np.testing.assert_allclose(got, ref, rtol=0,
                                           atol=1e-12 * max(np.max(np.abs(ref)), 1.0))
        m.fmu.setReal([m.vr["parameter.Omega"]], [ROTOR_SET["Omega"]])  # the same value: OK
        with pytest.raises(Exception, match="status 3"):
            m.fmu.setReal([m.vr["parameter.Omega"]], [20.0])
    finally:
        m.close()
    res = simulate_fmu(str(path), stop_time=1e-3, output_interval=1e-3, fmi_type="ModelExchange",
                       start_values=_fmi_set(ROTOR_SET), output=[f"der(state.{s})"
                                                                 for s in plant.state_names])
    ref = want.rhs(op.x0, op.u0)
    got = np.array([res[f"der(state.{s})"][0] for s in plant.state_names])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


def test_me_fmu_parameter_set_by_the_loader(me_fmus):
    """``--set parameter.Omega=25 --set parameter.W=15000`` on the rotor's ME FMU (the FMU
    plant's loader, its input held at the CasADi trim's pitch) gives the trim of the rotor
    loaded with those values to 1e-12, A, B, C, D to 1e-10 and the J of AB2 at 35 Hz to 1e-9
    (relative); a map over the lag damper B_D (which leaves the trim alone, so the FMU's
    held pitch is the CasADi trim's at every point) equals the CasADi rotor's J to 1e-9."""
    from optdisc.analysis.fidelity_map import GridSpec, fidelity_map
    from optdisc.fidelity import evaluate
    from optdisc.model.fmi import FmuSelection, fmu_reference
    from optdisc.problem.augmented import make_problem

    path, plant = me_fmus["rotor"]
    want = load_plant("rotor", ROTOR_SET)
    op = want.trim()
    ref = fmu_reference(path, FmuSelection(trim_fix=((plant.input_names[0], float(op.u0[0])),)))
    fp = load_plant(ref, _fmi_set(ROTOR_SET))
    op2 = fp.trim()
    np.testing.assert_allclose(op2.x0, op.x0, rtol=0, atol=1e-12 * np.max(np.abs(op.x0)))
    lin, lin2 = want.linearize(), fp.linearize()
    for a, b in ((lin2.A, lin.A), (lin2.B, lin.B), (lin2.C, lin.C), (lin2.D, lin.D)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(b))))
    beta = np.full(plant.n, 1.5)
    J = evaluate(make_problem(want, 35.0, 2), beta).J
    J2 = evaluate(make_problem(fp, 35.0, 2), beta).J
    assert abs(J2 - J) <= 1e-9 * abs(J)
    dampers = (1000.0, 2000.0)
    res = fidelity_map(str(path), 35.0, [GridSpec("parameter.B_D", *dampers, 2)],
                       formula="ab2")
    assert set(res.status.reshape(-1)) == {"ok"}
    for i, b_d in enumerate(dampers):
        J = evaluate(make_problem(load_plant("rotor", {"B_D": b_d}), 35.0, 2), beta).J
        assert abs(res.J[i] - J) <= 1e-9 * J


def test_me_fmu_state_get_set_free(me_fmus):
    """canGetAndSetFMUstate: a state taken by fmi2GetFMUstate (FMPy) at (t1, x1, u1) with a
    parameter set is restored by fmi2SetFMUstate after time, states and inputs moved on: the
    derivatives are the rotor's at (x1, u1) with that parameter (1e-14 of the largest: the
    same compiled expressions), the states and inputs exactly; fmi2FreeFMUstate
    releases it. fmi2SetContinuousStates is refused outside continuous-time mode."""
    path, plant = me_fmus["rotor"]
    md = read_model_description(str(path))
    assert md.modelExchange.canGetAndSetFMUstate is True
    want = load_plant("rotor", ROTOR_SET)
    m = _Model(path, _fmi_set(ROTOR_SET))
    n = plant.n
    try:
        op = want.trim()
        x1, u1 = op.x0 + 0.02, op.u0 + 0.01
        m.fmu.setTime(0.5)
        m.fmu.setContinuousStates((ctypes.c_double * n)(*x1), n)
        m.fmu.setReal([m.vr[k] for k in plant.input_names], u1.tolist())
        state = m.fmu.getFMUstate()
        m.fmu.setTime(0.9)
        m.fmu.setContinuousStates((ctypes.c_double * n)(*(x1 + 0.1)), n)
        m.fmu.setReal([m.vr[k] for k in plant.input_names], (u1 - 0.05).tolist())
        dx_moved = (ctypes.c_double * n)()
        m.fmu.getDerivatives(dx_moved, n)
        m.fmu.setFMUstate(state)
        x = (ctypes.c_double * n)()
        m.fmu.getContinuousStates(x, n)
        assert list(x) == x1.tolist()
        assert m.fmu.getReal([m.vr[k] for k in plant.input_names]) == u1.tolist()
        dx = (ctypes.c_double * n)()
        m.fmu.getDerivatives(dx, n)
        ref = want.rhs_function(x1, u1).full().ravel()
        np.testing.assert_allclose(np.array(dx), ref, rtol=0, atol=1e-14 * np.max(np.abs(ref)))
        assert np.max(np.abs(np.array(dx) - np.array(dx_moved))) > 1e-6
        m.fmu.freeFMUstate(state)
        assert not state  # set to NULL
        m.fmu.enterEventMode()
        with pytest.raises(Exception, match="status 3"):
            m.fmu.setContinuousStates((ctypes.c_double * n)(*x1), n)
    finally:
        m.close()
