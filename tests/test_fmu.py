"""FMI 2.0 Co-Simulation FMUs checked by an independent FMI implementation (FMPy): schema and
model-structure validation, frame-by-frame agreement with optdisc's Python stepping, FMPy's own
build of the source FMU, error statuses, instances, FMU state, and the CLI's bad input."""

from __future__ import annotations

import ctypes
import json
import shutil
import zipfile

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")

from _fmu_checks import build_with_fmpy, family_frames  # noqa: E402
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (  # noqa: E402
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Discard,
    fmi2Error,
    fmi2LastSuccessfulTime,
    fmi2Terminated,
)
from fmpy.validation import validate_fmu  # noqa: E402

from optdisc.cli import main  # noqa: E402
from optdisc.errors import ConfigError, UnstableDesignError  # noqa: E402
from optdisc.export.fmu import build_fmu  # noqa: E402
from optdisc.families.registry import get_formula, step_function  # noqa: E402
from optdisc.model.loading import load_plant  # noqa: E402

CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")
needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None or CC is None,
                                 reason="FMPy's build step needs cmake and a C compiler")

FRAMES = 300
STEP_FRAME = 20  # the input steps half way between frames STEP_FRAME - 1 and STEP_FRAME

# (id, model, fs, formula or per-state beta, steps, input step): every case is stable. The rotor
# with AB2 at 35 Hz and a 3-degree pitch step; the pendulum with unequal coefficients; the
# two-input two-mass drive with AB2 at 3 kHz. The rotor's optimized 30 Hz design comes from a
# study run in the fixture below.
CASES = [
    ("rotor-ab2-35", "rotor", 35.0, "ab2", 2, [np.deg2rad(3.0)]),
    ("pendulum", "pendulum", 100.0, [1.4, 1.2], 2, [0.05]),
    ("two_mass", "two_mass", 3000.0, "ab2", 2, [0.5, 0.2]),
]


@pytest.fixture(scope="module")
def design30(tmp_path_factory):
    """A two-step design of the rotor at 30 Hz by a study (IPOPT, reduced space)."""
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    out = tmp_path_factory.mktemp("study")
    study = parse_study('name = "fmu30"\n[model]\nref = "rotor"\n[design]\nrates = [30]\n'
                        'formulas = ["two-step"]\nsolvers = ["ipopt-reduced"]\n')
    res = run_study(study, out / "b", progress="none", plots=False)
    rec = res.record("fs30-two-step-ipopt-reduced")
    return f"{out / 'b' / 'results.json'}#{rec.id}", rec


@pytest.fixture(scope="module")
def fmus(tmp_path_factory, design30):
    """id -> (fmu path, plant, fs, beta, steps, delta); all built with the system compiler."""
    if CC is None:
        pytest.skip("no C compiler")
    d = tmp_path_factory.mktemp("fmus")
    out = {}
    for cid, model, fs, formula, steps, delta in CASES:
        plant = load_plant(model)
        beta = (get_formula(formula).beta_vector(plant.n) if isinstance(formula, str)
                else np.asarray(formula, dtype=float))
        path = d / f"{cid}.fmu"
        build_fmu(plant, fs, beta, steps, path, formula=str(formula))
        out[cid] = (path, plant, fs, beta, steps, np.asarray(delta))
    ref, rec = design30
    path = d / "rotor-opt-30.fmu"
    assert main(["fmu", "rotor", "--design", ref, "--out", str(path)]) == 0
    out["rotor-opt-30"] = (path, load_plant("rotor"), 30.0, np.asarray(rec.result["beta"]), 2,
                           np.array([np.deg2rad(3.0)]))
    return out


ALL = [c[0] for c in CASES] + ["rotor-opt-30"]


def python_frames(plant, fs, beta, steps, U):
    """optdisc's stepping (plant.rhs_function and formulas.step_function) on the sampled
    inputs ``U[k]``: rows ``x_k`` for k = 0..len(U)."""
    op = plant.trim()
    step = step_function(steps, plant.n)
    x = op.x0.copy()
    xdot_prev = plant.rhs(op.x0, op.u0)
    X = [x]
    for u in U:
        xdot = plant.rhs_function(x, u).full().ravel()
        x = step(x, xdot, xdot_prev, beta, 1.0 / fs).full().ravel()
        xdot_prev = xdot
        X.append(x)
    return np.array(X)


def step_input(plant, fs, delta):
    """FMPy input signal: u0, stepping to u0 + delta half way between two frames (so every
    sampled value is exactly u0 or u0 + delta), and the sampled values u_k, k < FRAMES."""
    op = plant.trim()
    dt = 1.0 / fs
    ts, te = (STEP_FRAME - 0.5) * dt, (FRAMES + 1) * dt
    dtype = [("time", float)] + [(nm, float) for nm in plant.input_names]
    rows = [(0.0, *op.u0), (ts, *op.u0), (ts, *(op.u0 + delta)), (te, *(op.u0 + delta))]
    U = np.array([op.u0 + (delta if k >= STEP_FRAME else 0.0) for k in range(FRAMES)])
    return np.array(rows, dtype=dtype), U


def run_fmpy(path, plant, fs, delta):
    sig, U = step_input(plant, fs, delta)
    md = read_model_description(str(path))
    states = [v.name for v in md.modelVariables if v.name.startswith("state.")]
    res = simulate_fmu(str(path), stop_time=FRAMES / fs, output_interval=1.0 / fs, input=sig,
                       output=list(plant.output_names) + list(plant.input_names) + states)
    return res, states, U


def compare(res, states, plant, fs, beta, steps, U):
    """FMPy's record at t_k holds x_k, y = h(x_k, u_{k-1}) and u_{k-1} (the input set before
    the step that ended at t_k)."""
    assert res.shape == (FRAMES + 1,)
    np.testing.assert_allclose(res["time"], np.arange(FRAMES + 1) / fs, rtol=0, atol=1e-12)
    U_rec = np.column_stack([res[nm] for nm in plant.input_names])
    # FMPy interpolates the signal linearly, which leaves a rounding error (2.8e-17 here) in
    # some of the constant values: it is the step input, and the reference steps on exactly
    # the values FMPy fed to the FMU
    np.testing.assert_allclose(U_rec[1:], U, rtol=1e-15, atol=0)
    X_py = python_frames(plant, fs, beta, steps, U_rec[1:])
    X_fmu = np.column_stack([res[s] for s in states])
    Y_fmu = np.column_stack([res[nm] for nm in plant.output_names])
    Y_py = np.array([plant.output(X_py[k], U_rec[k]) for k in range(FRAMES + 1)])
    # Relative to each column's largest magnitude, frame by frame. Both sides do the same
    # double arithmetic (CasADi's virtual machine against CasADi's generated C); a compiler may
    # reorder or fuse operations, so the bound is rounding-level. A wrong coefficient, history
    # or input timing shows at >= 1e-7 (see tests/test_codegen.py).
    for got, want in ((X_fmu, X_py), (Y_fmu, Y_py)):
        scale = np.max(np.abs(want), axis=0)
        scale[scale == 0] = 1.0
        err = np.max(np.abs(got - want), axis=0) / scale
        assert np.all(err <= 1e-12), err
    assert np.ptp(X_py, axis=0).max() > 1e-6  # the step did something
    return X_fmu


@needs_cc
@pytest.mark.parametrize("cid", ALL)
def test_validate_fmu_clean(fmus, cid):
    path = fmus[cid][0]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    plant, fs = fmus[cid][1], fmus[cid][2]
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert float(md.defaultExperiment.stepSize) == 1.0 / fs
    by = {v.name: v for v in md.modelVariables}
    for nm, u0 in zip(plant.input_names, plant.trim().u0):
        assert by[nm].causality == "input" and float(by[nm].start) == u0
    for nm in plant.output_names:
        assert by[nm].causality == "output"
    for k in plant.parameters:
        assert by[f"parameter.{k}"].causality == "parameter"
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
    assert {"modelDescription.xml", "sources/fmi2Functions.h",
            f"binaries/linux64/{plant.name}.so"} <= names


@needs_cc
def test_description_units_bounds_and_provenance(fmus, design30):
    path = fmus["rotor-opt-30"][0]
    md = read_model_description(str(path))
    by = {v.name: v for v in md.modelVariables}
    assert by["theta"].unit == "rad" and by["state.beta_dot"].unit == "rad/s"
    assert float(by["state.beta"].max) == pytest.approx(np.pi / 2)
    assert "flap angle" in by["beta"].description
    rec = design30[1]
    assert f"J = {rec.result['J']:.9g}" in md.description
    assert "simulator spectral radius 0.97" in md.description and "optdisc" in md.description
    for i, nm in enumerate(rec.result["state_names"]):
        assert float(by[f"formula.beta.{nm}"].start) == rec.result["beta"][i]
    # the GUID is derived from the content: the same design gives the same GUID and bytes
    again = path.with_name("again.fmu")
    assert main(["fmu", "rotor", "--design", design30[0], "--out", str(again)]) == 0
    assert read_model_description(str(again)).guid == md.guid
    assert again.read_bytes() == path.read_bytes()


@needs_cc
@pytest.mark.parametrize("cid", ALL)
def test_simulate_fmu_matches_python_stepping(fmus, cid):
    path, plant, fs, beta, steps, delta = fmus[cid]
    res, states, U = run_fmpy(path, plant, fs, delta)
    compare(res, states, plant, fs, beta, steps, U)


@needs_cmake
def test_source_fmu_built_by_fmpy(fmus, tmp_path):
    """FMPy's own build step (CMake) compiles sources/ of a source FMU: same outputs."""
    path, plant, fs, beta, steps, delta = fmus["rotor-opt-30"]
    src_fmu = tmp_path / "src.fmu"
    assert main(["fmu", "rotor", "--fs", "30", "--beta",
                 ",".join(repr(float(b)) for b in beta), "--out", str(src_fmu),
                 "--source-only"]) == 0
    unz = build_with_fmpy(src_fmu, tmp_path)
    assert (unz / "binaries" / "linux64" / "rotor.so").is_file()
    assert validate_fmu(str(unz)) == []
    res, states, U = run_fmpy(unz, plant, fs, delta)
    X_fmpy_build = compare(res, states, plant, fs, beta, steps, U)
    res_ours, _, _ = run_fmpy(path, plant, fs, delta)
    X_ours = np.column_stack([res_ours[s] for s in states])
    scale = np.max(np.abs(X_ours), axis=0)
    assert np.all(np.max(np.abs(X_fmpy_build - X_ours), axis=0) <= 1e-12 * scale)


class Slave:
    """One FMU2Slave instance with a logger that keeps the messages."""

    def __init__(self, unzipdir, md, name):
        self.messages = []

        def logger(env, instance, status, category, message):
            self.messages.append((status, message.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        libc = ctypes.CDLL(None)
        libc.calloc.restype = ctypes.c_void_p
        libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
        libc.free.argtypes = [ctypes.c_void_p]
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(lambda n, s: libc.calloc(n, s))
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda p: libc.free(p))
        self._keep = (logger, cb)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipdir),
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=name)
        self.fmu.instantiate(callbacks=cb)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}

    def start(self):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get(self, *names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def set(self, **values):
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def status_of(self, call, *args, **kwargs):
        try:
            call(*args, **kwargs)
        except FMICallException as exc:
            return exc.status
        return 0


@pytest.fixture
def rotor_dir(fmus, tmp_path):
    path = fmus["rotor-ab2-35"][0]
    with zipfile.ZipFile(path) as zf:
        zf.extractall(tmp_path / "rotor")
    return tmp_path / "rotor", read_model_description(str(path))


STATES = ("state.beta", "state.beta_dot", "state.zeta", "state.zeta_dot")


@needs_cc
def test_wrong_step_size_is_fmi2_error(rotor_dir):
    d, md = rotor_dir
    s = Slave(d, md, "a")
    s.start()
    dt = 1.0 / 35.0
    x0 = s.get(*STATES)
    for bad in (0.5 * dt, 1.5 * dt, 0.0, -dt, 1e-3):
        assert s.status_of(s.fmu.doStep, 0.0, bad) == fmi2Error
        assert "not a whole number of frames" in s.messages[-1][1]
        assert s.messages[-1][0] == fmi2Error
    assert np.array_equal(s.get(*STATES), x0)  # refused steps change nothing
    assert s.status_of(s.fmu.doStep, 0.5 * dt, dt) == fmi2Error  # not the FMU's time
    assert "is not the FMU's time" in s.messages[-1][1]
    # a master's rounding drift of the communication point is tolerated (the FMU counts frames)
    u = Slave(d, md, "drift")
    u.start()
    u.fmu.doStep(0.0, dt)
    u.fmu.doStep(dt + 1e-9, dt)
    u.fmu.freeInstance()
    # one step of 2 frames equals two steps of one frame (in a second instance)
    s.set(theta=0.2)
    s.fmu.doStep(0.0, 2 * dt)
    t = Slave(d, md, "b")
    t.start()
    t.set(theta=0.2)
    t.fmu.doStep(0.0, dt)
    t.fmu.doStep(dt, dt)
    assert np.array_equal(s.get(*STATES), t.get(*STATES))
    s.fmu.terminate()
    t.fmu.terminate()
    s.fmu.freeInstance()
    t.fmu.freeInstance()


@needs_cc
def test_nan_input_is_fmi2_error_and_bound_is_fmi2_discard(rotor_dir):
    d, md = rotor_dir
    dt = 1.0 / 35.0
    s = Slave(d, md, "a")
    s.start()
    s.fmu.doStep(0.0, dt)
    x1 = s.get(*STATES)
    s.set(theta=float("nan"))
    assert s.status_of(s.fmu.doStep, dt, dt) == fmi2Error
    assert "input theta = nan is not finite" in s.messages[-1][1]
    assert np.array_equal(s.get(*STATES), x1)
    s.set(theta=0.16)  # a finite input: stepping continues
    s.fmu.doStep(dt, dt)
    # a huge pitch drives the flap angle beyond its declared bound of pi/2: fmi2Discard at
    # that frame, the state stays at the last frame inside the bound, fmi2Terminated is true
    s.set(theta=30.0)
    assert s.status_of(s.fmu.doStep, 2 * dt, 100 * dt) == fmi2Discard
    msg = s.messages[-1]
    assert msg[0] == fmi2Discard and "state state.beta" in msg[1] and "outside" in msg[1]
    assert s.fmu.getBooleanStatus(fmi2Terminated) is True
    t_last = s.fmu.getRealStatus(fmi2LastSuccessfulTime)
    assert 2 * dt < t_last < 102 * dt
    assert abs(s.get("state.beta")[0]) <= np.pi / 2
    assert s.status_of(s.fmu.doStep, t_last, dt) == fmi2Error  # stopped until reset
    # fmi2Reset: back to the start values; the same run gives the same states
    s.fmu.reset()
    s.start()
    s.fmu.doStep(0.0, dt)
    assert np.array_equal(s.get(*STATES), x1)
    s.fmu.freeInstance()
    # FMPy's own master loop stops at the last good frame on the discard
    sig = np.array([(0.0, 30.0), (1.0, 30.0)], dtype=[("time", float), ("theta", float)])
    res = simulate_fmu(str(d), stop_time=1.0, output_interval=dt, input=sig,
                       output=["beta", "theta"])
    assert res["time"][-1] < 1.0 - dt and np.all(np.abs(res["beta"]) <= np.pi / 2)


@needs_cc
def test_non_finite_state_is_fmi2_discard(fmus, tmp_path):
    """The pendulum declares no bounds: a torque of 1e308 overflows the rate to inf."""
    path = fmus["pendulum"][0]
    with zipfile.ZipFile(path) as zf:
        zf.extractall(tmp_path / "p")
    s = Slave(tmp_path / "p", read_model_description(str(path)), "p")
    s.start()
    s.set(tau=1e308)
    assert s.status_of(s.fmu.doStep, 0.0, 1000 * 0.01) == fmi2Discard
    assert "= inf, not finite; frame discarded" in s.messages[-1][1]
    assert np.all(np.isfinite(s.get("state.phi", "state.phi_dot", "phi")))
    s.fmu.freeInstance()


@needs_cc
def test_instances_do_not_share_state_and_fmu_state_roundtrip(rotor_dir):
    d, md = rotor_dir
    dt = 1.0 / 35.0
    plant = load_plant("rotor")
    op = plant.trim()
    a, b = Slave(d, md, "a"), Slave(d, md, "b")
    a.start()
    b.start()
    U = np.full((40, 1), op.u0[0] + 0.05)
    for k in range(40):  # interleaved: a gets a pitch step, b stays at the trim
        a.set(theta=U[k, 0])
        a.fmu.doStep(k * dt, dt)
        b.fmu.doStep(k * dt, dt)
    X = python_frames(plant, 35.0, np.full(4, 1.5), 2, U)
    np.testing.assert_allclose(a.get(*STATES), X[-1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.get(*STATES), op.x0, rtol=1e-12, atol=1e-14)
    # get/set FMU state: rewind a, replay, same values; serialize and deserialize too
    saved = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(saved)
    ahead = []
    for k in range(40, 50):
        a.fmu.doStep(k * dt, dt)
        ahead.append(a.get(*STATES))
    a.fmu.setFMUstate(saved)
    for k in range(40, 50):
        a.fmu.doStep(k * dt, dt)
        assert np.array_equal(a.get(*STATES), ahead[k - 40])
    restored = a.fmu.deSerializeFMUstate(blob)
    a.fmu.setFMUstate(restored)
    a.fmu.doStep(40 * dt, dt)
    assert np.array_equal(a.get(*STATES), ahead[0])
    a.fmu.freeFMUstate(saved)
    a.fmu.freeFMUstate(restored)
    # compiled parameters accept only their value
    assert b.status_of(b.set, **{"parameter.Omega": 26.0}) == fmi2Error
    assert "parameter.Omega is compiled into this FMU (27)" in b.messages[-1][1]
    b.set(**{"parameter.Omega": 27.0, "formula.beta.zeta": 1.5})  # the compiled values: fine
    assert b.status_of(b.set, **{"formula.beta.zeta": 1.25}) == fmi2Error
    vr_inflow = b.vr["parameter.inflow"]
    assert b.fmu.getString([vr_inflow]) == [b"coupled"]
    b.fmu.setString([vr_inflow], ["coupled"])  # the compiled value: fine
    assert b.status_of(b.fmu.setString, [vr_inflow], ["frozen"]) == fmi2Error
    assert b.fmu.getInteger([b.vr["formula.steps"]]) == [2]
    assert b.get("formula.fs")[0] == 35.0
    a.fmu.freeInstance()
    b.fmu.freeInstance()
    for i in range(5):  # repeated instantiation: each new instance starts at the trim
        c = Slave(d, md, f"c{i}")
        c.start()
        np.testing.assert_array_equal(c.get(*STATES), md_start(md))
        c.fmu.doStep(0.0, dt)
        c.fmu.freeInstance()


def md_start(md):
    by = {v.name: v for v in md.modelVariables}
    return np.array([float(by[n].start) for n in STATES])


@needs_cc
def test_state_start_values_settable_before_initialization(rotor_dir):
    d, md = rotor_dir
    s = Slave(d, md, "a")
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.set(**{"state.beta": 0.1})
    s.fmu.exitInitializationMode()
    assert s.get("state.beta")[0] == 0.1 and s.get("beta")[0] == 0.1
    assert s.status_of(s.set, **{"state.beta": 0.2}) == fmi2Error  # not after initialization
    s.fmu.freeInstance()
    s = Slave(d, md, "b")
    s.fmu.enterInitializationMode()
    s.set(**{"state.beta": 2.0})  # outside [-pi/2, pi/2]
    assert s.status_of(s.fmu.exitInitializationMode) == fmi2Error
    assert "state.beta = 2 is outside its bounds" in s.messages[-1][1]
    s.fmu.freeInstance()


def test_unstable_design_refused_naming_simulator_spectral_radius(tmp_path, capsys):
    with pytest.raises(UnstableDesignError, match=r"simulator spectral radius 1\.02"):
        build_fmu(load_plant("rotor"), 30.0, [1.5] * 4, 2, tmp_path / "x.fmu")
    rc = main(["fmu", "rotor", "--fs", "30", "--formula", "ab2", "--out",
               str(tmp_path / "x.fmu")])
    assert rc == 2
    assert "simulator spectral radius 1.02" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_output_path_checked_before_computing(tmp_path, capsys, monkeypatch):
    import optdisc.cli.options as cli_options

    def boom(*a, **k):  # the model must not even be loaded
        raise AssertionError("loaded the model before checking the output path")

    monkeypatch.setattr(cli_options, "load_plant", boom)
    (tmp_path / "file").write_text("x")
    for out, text in ((tmp_path / "missing" / "a.fmu", "does not exist"),
                      (tmp_path / "file" / "a.fmu", "does not exist"),
                      (tmp_path / "a.zip", "must be a file name ending in .fmu"),
                      ("/proc/optdisc-test.fmu", "cannot write")):
        assert main(["fmu", "rotor", "--fs", "35", "--formula", "ab2", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("optdisc: error:") and text in err, err


def test_design_for_other_model_or_parameters_refused(design30, tmp_path, capsys):
    ref = design30[0]
    assert main(["fmu", "pendulum", "--design", ref, "--out", str(tmp_path / "a.fmu")]) == 2
    assert "was made for model 'rotor', not 'pendulum'" in capsys.readouterr().err
    assert main(["fmu", "rotor", "--design", ref, "--set", "Omega=26.5", "--out",
                 str(tmp_path / "a.fmu")]) == 2
    assert "made with Omega = 27.0, not --set Omega=26.5" in capsys.readouterr().err
    assert main(["fmu", "rotor", "--design", ref, "--fs", "35", "--out",
                 str(tmp_path / "a.fmu")]) == 2
    assert "--fs 35 contradicts the design" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_invalid_names_sanitized_and_collisions_refused(tmp_path):
    model = tmp_path / "odd.py"
    model.write_text(
        "import casadi as ca\nfrom optdisc import Plant\n"
        "def make_plant(**kw):\n"
        "    x = ca.SX.sym('x', 2); u = ca.SX.sym('u')\n"
        "    return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -4*x[0] - x[1] + u),\n"
        "                 outputs=x[0], name='odd model', state_names=('angle [rad]', '2dot'),\n"
        "                 input_names=('torque-in',), output_names=(kw.get('y', 'y out'),))\n")
    plant = load_plant(str(model))
    res = build_fmu(plant, 50.0, [1.5, 1.5], 2, tmp_path / "odd.fmu", compiler=False)
    assert res.renamed == {"angle [rad]": "angle__rad_", "2dot": "_2dot",
                           "torque-in": "torque_in", "y out": "y_out"}
    assert validate_fmu(str(tmp_path / "odd.fmu")) == []
    by = {v.name: v for v in read_model_description(str(tmp_path / "odd.fmu")).modelVariables}
    assert "'angle [rad]'" in by["state.angle__rad_"].description
    assert res.model_identifier == "odd_model" and res.binary is None
    assert "source FMU only" in res.binary_note

    from optdisc.model.loading import load_factory
    clash = load_factory(str(model))[0](y="torque_in")
    with pytest.raises(ConfigError, match=r"output 'torque_in' and the input 'torque-in' both"):
        build_fmu(clash, 50.0, [1.5, 1.5], 2, tmp_path / "clash.fmu", compiler=False)


@needs_cc
def test_cli_fmu_json(tmp_path, capsys):
    out = tmp_path / "p.fmu"
    rc = main(["fmu", "pendulum", "--fs", "100", "--beta", "1.4,1.2", "--set",
               "phi_trim=20", "--out", str(out), "--json"])
    assert rc == 0
    j = json.loads(capsys.readouterr().out)
    assert j["beta"] == [1.4, 1.2] and j["steps"] == 2 and j["fs"] == 100.0
    assert j["binary"] == "binaries/linux64/pendulum.so"
    assert j["simulator_spectral_radius"] < 1 and j["J"] > 0
    md = read_model_description(str(out))
    assert md.guid == j["guid"]
    by = {v.name: v for v in md.modelVariables}
    assert float(by["parameter.phi_trim"].start) == 20.0
    assert float(by["state.phi"].start) == pytest.approx(np.deg2rad(20.0), rel=1e-12)


def test_without_fmpy_the_command_says_what_to_install(tmp_path):
    """A real process in which FMPy cannot be imported."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['fmpy'] = None; from optdisc.cli import main; "
            f"sys.exit(main(['fmu', 'rotor', '--fs', '35', '--formula', 'ab2', '--out', "
            f"{str(tmp_path / 'a.fmu')!r}]))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert "pip install optdisc[fmu]" in res.stderr and "Traceback" not in res.stderr
    assert not list(tmp_path.iterdir())


HUGE_STEP_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from fmpy import read_model_description
from test_fmu import Slave
from fmpy.fmi2 import fmi2Error
md = read_model_description({fmu!r})
s = Slave({unzipped!r}, md, "huge")
s.start()
status = s.status_of(s.fmu.doStep, 0.0, 1e12 / {fs!r})
print(status == fmi2Error)
print(s.messages[-1][1])
for h in (1e300, -1e300, {max_frames} / {fs!r}):
    print(s.status_of(s.fmu.doStep, 0.0, h), s.messages[-1][1] if s.messages else "")
"""


@needs_cc
def test_huge_step_refused_at_once(tmp_path):
    """fmi2DoStep(0, 1e12/fs) returns fmi2Error naming the frame limit instead of running 1e12
    frames (bounded by a 60 s subprocess timeout, not timed); a step of exactly the limit
    runs."""
    import subprocess
    import sys
    from pathlib import Path

    from optdisc.export.fmu import MAX_FRAMES_PER_STEP

    plant = load_plant("spring_mass")
    path = tmp_path / "sm.fmu"
    build_fmu(plant, 50.0, get_formula("ab2").beta_vector(plant.n), 2, path)
    with zipfile.ZipFile(path) as zf:
        zf.extractall(tmp_path / "sm")
    script = HUGE_STEP_SCRIPT.format(tests=str(Path(__file__).parent), fmu=str(path),
                                     unzipped=str(tmp_path / "sm"), fs=50.0,
                                     max_frames=MAX_FRAMES_PER_STEP)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).parent.parent)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "True"
    assert f"is 1e+12 frames of 0.02 s (fs = 50 Hz); one step runs at most " \
           f"{MAX_FRAMES_PER_STEP} frames" in lines[1]
    assert lines[2].startswith(f"{fmi2Error} ") and "at most" in lines[2]  # 1e300
    assert lines[3].startswith(f"{fmi2Error} ") and "not a whole number" in lines[3]  # -1e300
    assert lines[4].startswith("0")  # exactly the limit: runs (fmi2OK)


def _perturbed_member(plant, fs, fam, member):
    """A classical member of ``fam`` with every coefficient moved by seeded noise of 0.005
    (so the matrices are full, not diagonal), checked stable."""
    from optdisc.fidelity import evaluate
    from optdisc.problem.augmented import make_problem

    beta = dict(fam.start_candidates(plant.n))[member]
    beta = beta + 0.005 * np.random.default_rng(0).standard_normal(beta.size)
    assert evaluate(make_problem(plant, fs, fam), beta).stable
    return beta


@needs_cc
@pytest.mark.parametrize("steps, member", [(2, "ab2"), (3, "ab2 (B_j = 0 for j >= 2)")])
def test_full_matrix_family_fmu_matches_python_stepping(tmp_path, steps, member):
    """Families with a coefficient matrix per step export as FMUs too: every coefficient a
    fixed parameter (formula.beta.B1_...), validated by FMPy, and FMPy's run equal to
    optdisc's own stepping of the family's frame function (with its derivative memory)."""
    from optdisc.families.registry import family_for

    plant, fs = load_plant("rotor"), 35.0
    fam = family_for(steps, 1, "full")
    beta = _perturbed_member(plant, fs, fam, member)
    path = tmp_path / "full.fmu"
    build_fmu(plant, fs, beta, fam, path, formula=f"perturbed {member}")
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    coefs = [v for v in md.modelVariables if v.name.startswith("formula.beta.")]
    assert len(coefs) == beta.size == (steps - 1) * plant.n ** 2
    assert [float(v.start) for v in coefs] == [float(b) for b in beta]
    assert all(v.causality == "parameter" and v.variability == "fixed" for v in coefs)
    res, states, U_set = run_fmpy(path, plant, fs, np.array([np.deg2rad(3.0)]))
    U = np.column_stack([res[nm] for nm in plant.input_names])[1:]
    X = family_frames(plant, fs, fam, beta, U)
    X_fmu = np.column_stack([res[s] for s in states])
    scale = np.max(np.abs(X), axis=0)
    assert np.all(np.max(np.abs(X_fmu - X), axis=0) <= 1e-12 * scale)
    assert np.ptp(X, axis=0).max() > 1e-6  # the step did something
