"""Bad input: every case gets an OptdiscError naming the culprit; the CLI exits 2 with
``optdisc: error: ...`` on stderr, without a traceback, before any work."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from models import rotor
from optdisc import ConfigError, ModelError, ParameterValueError, load_plant
from optdisc.cli import main
from optdisc.design import SOLVERS, design
from optdisc.fidelity import cost, cost_and_gradient, evaluate
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment
from optdisc.study.bundle import read_results
from optdisc.study.run import run_study
from optdisc.study.spec import parse_study

ROOT = Path(__file__).resolve().parent.parent


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_clean_error(code, err, *needles):
    assert code == 2, err
    assert err.startswith("optdisc: error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)


def subprocess_cli(*argv, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "optdisc", *map(str, argv)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300)


# -- model factories that raise -----------------------------------------------------------------

FACTORIES = textwrap.dedent("""
    import sys
    import casadi as ca
    from optdisc import Plant

    def value_error():
        raise ValueError("k must be below 3")

    def zero_division(k=1.0):
        return k / 0

    def positional(k):
        return None

    def exits():
        sys.exit(4)

    def casadi_shape():
        x = ca.SX.sym("x", 2); u = ca.SX.sym("u", 3)
        return Plant(states=x, inputs=u, rhs=x + u, outputs=x[0])
""")

RAISING = [
    ("value_error", "ValueError: k must be below 3"),
    ("zero_division", "ZeroDivisionError: float division by zero"),
    ("positional", "TypeError: positional() missing 1 required positional argument: 'k'"),
    ("exits", "SystemExit (sys.exit(4) called)"),
    ("casadi_shape", "RuntimeError: "),
]


@pytest.fixture
def factories(tmp_path):
    path = tmp_path / "factories.py"
    path.write_text(FACTORIES, encoding="utf-8")
    return path


@pytest.mark.parametrize("name, original", RAISING)
def test_factory_that_raises_is_a_model_error(factories, name, original):
    with pytest.raises(ModelError) as info:
        load_plant(f"{factories}:{name}")
    msg = str(info.value)
    assert str(factories) in msg and original in msg


@pytest.mark.parametrize("name, original", RAISING)
def test_cli_factory_that_raises(factories, capsys, name, original):
    code, _, err = cli(capsys, "trim", f"{factories}:{name}")
    assert_clean_error(code, err, str(factories), original)


def test_model_file_that_exits_at_import(tmp_path, capsys):
    path = tmp_path / "exits_on_import.py"
    path.write_text("import sys\nsys.exit('no licence server')\n", encoding="utf-8")
    code, _, err = cli(capsys, "trim", path)
    assert_clean_error(code, err, str(path), "failed to import", "SystemExit")


def test_factory_errors_in_a_real_process(factories):
    for name, original in (("zero_division", "ZeroDivisionError"), ("exits", "SystemExit")):
        r = subprocess_cli("trim", f"{factories}:{name}")
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert original in r.stderr and str(factories) in r.stderr


@pytest.mark.parametrize("setting, needle", [
    ("Omega=0", "rotor parameter Omega = 0 rad/s must be positive"),
    ("R=0", "rotor parameter R = 0 ft must be positive"),
    ("W=-100", "rotor parameter W = -100 lb must be positive"),
    ("B_D=-1", "rotor parameter B_D = -1 slug*ft^2/s must be non-negative"),
    ("e=0", "rotor parameter e = 0 ft must be positive"),
])
def test_cli_rotor_parameter_out_of_range(capsys, setting, needle):
    code, _, err = cli(capsys, "trim", "rotor", "--set", setting)
    assert_clean_error(code, err, needle)


def test_rotor_parameter_range_in_the_python_api():
    for kwargs in ({"Omega": 0.0}, {"R": 0.0}, {"W": -100.0}):
        with pytest.raises(ParameterValueError, match=f"rotor parameter {next(iter(kwargs))}"):
            rotor.make_plant(**kwargs)
        with pytest.raises(ParameterValueError):
            rotor.closed_form_trim(**kwargs)
    # zero lag damper and zero profile drag are physical (and accepted)
    assert rotor.make_plant(B_D=0.0, xi=0.0).linearize().A.shape == (4, 4)


def test_rotor_parameter_range_in_a_real_process():
    r = subprocess_cli("trim", "rotor", "--set", "Omega=0")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "Omega" in r.stderr


# -- a plant whose linearization is not finite ---------------------------------------------------

NAN_PLANTS = textwrap.dedent('''
    import casadi as ca
    from optdisc import Plant, TrimSpec

    def nan_a():
        """A[x1, x1]: d/dx1 of x1 sqrt(x1) is 0/0 at the trim x1 = 0 (the trim's own Newton
        system, in x0 and u, is finite)."""
        x = ca.SX.sym("x", 2); u = ca.SX.sym("u")
        rhs = ca.vertcat(-x[0] + u, -x[1] - u + x[1] * ca.sqrt(x[1]))
        return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="nan_a",
                     state_names=["x0", "x1"], input_names=["u"],
                     trim=TrimSpec(fixed={"x1": 0.0}))

    def nan_b():
        """B[x, u]: d/du of u sqrt(u) is 0/0 at the trim input u = 0; A = -1 is finite."""
        x = ca.SX.sym("x"); u = ca.SX.sym("u")
        return Plant(states=x, inputs=u, rhs=-x + u * ca.sqrt(u), outputs=x, name="nan_b",
                     state_names=["x"], input_names=["u"])
''')


@pytest.fixture
def nan_plants(tmp_path):
    path = tmp_path / "nan_plants.py"
    path.write_text(NAN_PLANTS, encoding="utf-8")
    return path


@pytest.mark.parametrize("factory, entry", [("nan_a", "A[x1, x1] = nan"),
                                            ("nan_b", "B[x, u] = nan")])
def test_nan_linearization_is_an_error(nan_plants, capsys, factory, entry):
    plant = load_plant(f"{nan_plants}:{factory}")
    op = plant.trim()  # the operating point itself is fine
    assert np.all(np.isfinite(op.x0)) and op.residual <= 1e-10
    with pytest.raises(ModelError, match=r"linearization is not finite .*" + entry.replace(
            "[", r"\[").replace("]", r"\]")):
        plant.linearize(op)
    code, out, err = cli(capsys, "trim", f"{nan_plants}:{factory}")
    assert_clean_error(code, err, entry)
    assert "asymptotically stable" not in out
    code, _, err = cli(capsys, "evaluate", f"{nan_plants}:{factory}", "--fs", 30,
                       "--formula", "ab2")
    assert_clean_error(code, err, entry)


# -- output paths, checked before any work ------------------------------------------------------

MARKER_MODEL = textwrap.dedent("""
    from pathlib import Path
    import casadi as ca
    from optdisc import Plant

    def make_plant():
        Path(__file__).with_name("factory-called").write_text("")
        x = ca.SX.sym("x", 2); u = ca.SX.sym("u")
        return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * u),
                     outputs=x[0], name="marker")
""")


@pytest.fixture
def marker(tmp_path):
    """A model file that leaves ``factory-called`` next to itself when it is built."""
    model = tmp_path / "marker.py"
    model.write_text(MARKER_MODEL, encoding="utf-8")
    return model


def _sys_unwritable():
    """``/sys``: os.access says root may write there, but sysfs refuses to create entries."""
    probe = Path("/sys/optdisc-probe")
    if not Path("/sys").is_dir():
        return None
    try:
        probe.mkdir()
    except OSError:
        return Path("/sys")
    probe.rmdir()
    return None


def _bad_dirs(tmp_path):
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("x")
    cases = [(a_file, "it is a file, not a folder"),
             (a_file / "sub", f"{str(a_file)!r} is a file, not a folder")]
    ro = _sys_unwritable()
    if ro is not None:
        cases.append((ro / "optdisc-out", "cannot create files in '/sys'"))
    return cases


def _commands_writing(out, model, tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(f'name = "s"\n[model]\nref = "{model}"\n[design]\nrates = [30]\n'
                     'formulas = ["two-step"]\nsolvers = ["ipopt-reduced"]\n')
    return {
        "codegen": ["codegen", model, "--fs", 30, "--formula", "ab2", "--out", out],
        "run": ["run", study, "--out", out, "--quiet"],
        "reproduce": ["reproduce", "--out", out, "--quiet"],
    }


@pytest.mark.parametrize("command", ["codegen", "run", "reproduce"])
def test_out_folder_checked_before_any_work(tmp_path, marker, capsys, command):
    for out, reason in _bad_dirs(tmp_path):
        argv = _commands_writing(out, marker, tmp_path)[command]
        code, _, err = cli(capsys, *argv)
        assert_clean_error(code, err, f"cannot write to --out {str(out)!r}", reason)
        assert not (tmp_path / "factory-called").exists()  # the model was never built


@pytest.mark.parametrize("plot, needle", [
    ("x.xyz", "extension '.xyz' is not a known format; give one of"),
    ("noext", "no extension"),
    ("a_file.txt/x.png", "is a file, not a folder"),
    ("", "not a file name"),
])
def test_simulate_plot_path_checked_before_any_work(tmp_path, marker, capsys, plot, needle):
    (tmp_path / "a_file.txt").write_text("x")
    code, _, err = cli(capsys, "simulate", marker, "--fs", 30, "--formula", "ab2",
                       "--plot", tmp_path / plot if plot else "")
    assert_clean_error(code, err, "--plot", needle)
    assert not (tmp_path / "factory-called").exists()


def test_simulate_plot_into_an_existing_folder_or_unwritable_place(tmp_path, marker, capsys):
    code, _, err = cli(capsys, "simulate", marker, "--fs", 30, "--formula", "ab2",
                       "--plot", tmp_path)
    assert_clean_error(code, err, "it is a folder, not a file")
    ro = _sys_unwritable()
    if ro is not None:
        code, _, err = cli(capsys, "simulate", marker, "--fs", 30, "--formula", "ab2",
                           "--plot", ro / "x.png")
        assert_clean_error(code, err, "cannot create files in '/sys'")
    assert not (tmp_path / "factory-called").exists()


def test_good_output_paths_still_work(tmp_path, marker, capsys):
    plot = tmp_path / "new" / "deeper" / "run.png"
    code, _, err = cli(capsys, "simulate", marker, "--fs", 30, "--formula", "ab2",
                       "--plot", plot)
    assert code == 0, err
    assert plot.stat().st_size > 10_000
    assert not list(tmp_path.glob("**/.optdisc-write-test*"))  # the trial entries are gone


def test_out_checks_in_a_real_process(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = subprocess_cli("codegen", "rotor", "--fs", 35, "--formula", "ab2", "--out",
                       blocker / "c")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "is a file, not a folder" in r.stderr


# -- negative numbers in e-notation --------------------------------------------------------------

@pytest.mark.parametrize("value", ["-1e-3", "-1E-3", "-.001", "-1.0e-3", "-0.1e-2"])
def test_negative_e_notation_is_a_number(capsys, value):
    code, out, err = cli(capsys, "evaluate", "rotor", "--fs", 35, "--formula", "ab2",
                         "--input-pole", value, "--json")
    assert code == 0, err
    J = json.loads(out)["J"]
    code, out, _ = cli(capsys, "evaluate", "rotor", "--fs", 35, "--formula", "ab2",
                       f"--input-pole={value}", "--json")
    assert code == 0 and json.loads(out)["J"] == J  # the same as the unambiguous form
    # and it reached the problem: another pole gives another J
    code, out, _ = cli(capsys, "evaluate", "rotor", "--fs", 35, "--formula", "ab2", "--json")
    assert json.loads(out)["J"] != J


def test_negative_e_notation_in_number_lists(capsys):
    code, out, err = cli(capsys, "evaluate", "rotor", "--fs", 35, "--beta",
                         "-1e-3,1.5,1.5,1.5", "--json")
    assert code == 0, err
    assert json.loads(out)["beta"][0] == -1e-3
    # design's --beta0 too: an unstable start is reported as such, not as an option error
    code, _, err = cli(capsys, "design", "rotor", "--fs", 35, "--beta0", "-2e0,1.5,1.5,1.5")
    assert_clean_error(code, err, "beta0")


def test_a_word_after_an_option_is_still_an_option_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "rotor", "--fs", "35", "--formula", "ab2", "--input-pole", "-x"])
    assert info.value.code == 2
    assert "--input-pole: expected one argument" in capsys.readouterr().err


# -- a malformed --design entry ------------------------------------------------------------------

@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    study = parse_study('name = "mini"\n[model]\nref = "rotor"\n[design]\nrates = [35]\n'
                        'formulas = ["two-step"]\nsolvers = ["ipopt-reduced"]\n')
    run_study(study, out, progress="none", plots=False)
    return out / "results.json"


@pytest.mark.parametrize("drop, field", [
    (("result",), "'result' is missing"),
    (("settings",), "'settings' is missing"),
    (("result", "beta"), "'result.beta' is missing"),
    (("settings", "fs"), "'settings.fs' is missing"),
])
def test_malformed_design_entry(bundle, tmp_path, capsys, drop, field):
    data = read_results(bundle)
    entry = next(e for e in data["tasks"] if e["status"] == "ok")
    target = entry
    for key in drop[:-1]:
        target = target[key]
    del target[drop[-1]]
    bad = tmp_path / "results.json"
    bad.write_text(json.dumps(data))
    code, _, err = cli(capsys, "codegen", "rotor", "--design", f"{bad}#{entry['id']}",
                       "--out", tmp_path / "c")
    assert_clean_error(code, err, "malformed design entry", field, entry["id"])
    assert not (tmp_path / "c").exists()


def test_design_entry_of_the_wrong_type(bundle, tmp_path, capsys):
    data = read_results(bundle)
    entry = next(e for e in data["tasks"] if e["status"] == "ok")
    entry["result"]["beta"] = "1.5, 1.5"
    bad = tmp_path / "results.json"
    bad.write_text(json.dumps(data))
    code, _, err = cli(capsys, "codegen", "rotor", "--design", f"{bad}#{entry['id']}",
                       "--out", tmp_path / "c")
    assert_clean_error(code, err, "malformed design entry", "'result.beta' is not a list")


# -- the Python API -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def problem():
    return make_problem(load_plant("rotor"), 35.0, 2)


@pytest.mark.parametrize("beta, needle", [
    ([1.5 + 0.1j] * 4, "not complex numbers"),
    (1.5 + 0j, "not complex numbers"),
    ([True, True, True, True], "not booleans"),
    ([1.5, 1.5, True, 1.5], "not booleans"),
    (True, "not booleans"),
    (np.ones(4, dtype=bool), "not booleans"),
])
def test_complex_or_boolean_beta(problem, beta, needle):
    for fn in (evaluate, cost, cost_and_gradient, lambda p, b: p.phibar(b)):
        with pytest.raises(ParameterValueError, match=f"beta must be real numbers, {needle}"):
            fn(problem, beta)
    with pytest.raises(ParameterValueError, match="beta must be real numbers"):
        design(problem, "paper", beta0=beta)


@pytest.mark.parametrize("env", ["zoh", {"alpha": 0.5}, 0.5, Environment])
def test_env_of_the_wrong_type(env):
    with pytest.raises(ConfigError, match=r"^env must be an optdisc.Environment"):
        make_problem(load_plant("rotor"), 35.0, 2, env)


@pytest.mark.parametrize("thing", ["rotor", None, rotor.make_plant(), {"fs": 30}])
def test_a_design_problem_that_is_not_one(thing):
    with pytest.raises(ConfigError, match=r"^problem must be an optdisc DesignProblem"):
        design(thing)
    for fn in (evaluate, cost, cost_and_gradient):
        with pytest.raises(ConfigError, match=r"^problem must be an optdisc DesignProblem"):
            fn(thing, [1.5] * 4)


@pytest.mark.parametrize("solver", list(SOLVERS))
@pytest.mark.parametrize("max_iter", [-5, 0, 2.5, "10", True])
def test_bad_max_iter(problem, solver, max_iter):
    with pytest.raises(ParameterValueError, match=r"max_iter must be (an integer|>= 1), got"):
        design(problem, solver, max_iter=max_iter)


@pytest.mark.parametrize("overrides", [["Omega"], "Omega=25", ("Omega", 25.0), 25.0])
def test_load_plant_overrides_not_a_mapping(overrides):
    with pytest.raises(ConfigError, match=r"^load_plant: overrides must be a mapping"):
        load_plant("rotor", overrides)


def test_run_study_given_a_path(tmp_path):
    for study in (str(ROOT / "studies" / "rotor.toml"), ROOT / "studies" / "rotor.toml"):
        with pytest.raises(ConfigError, match=r"^study must be a Study .*load_study"):
            run_study(study, tmp_path / "out")
    assert not (tmp_path / "out").exists()

