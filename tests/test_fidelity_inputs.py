"""Bad input to the fidelity measure is refused early with a message naming the culprit, and
`optdisc evaluate` answers (stable or not) and fails cleanly (exit 2, no traceback)."""

import json
import re
import subprocess
import sys
import textwrap

import control
import numpy as np
import pytest

from optdisc.cli import main
from optdisc.errors import (
    ConfigError,
    DimensionError,
    NumericalAccuracyError,
    OptdiscError,
    ParameterValueError,
    UnstablePlantError,
)
from optdisc.fidelity import cost, cost_and_gradient, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import LTI, Environment


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor")


@pytest.fixture(scope="module")
def rotor_problem(rotor):
    return make_problem(rotor, 35.0, 2)


def _ss(A, B, C, D=None):
    A = np.atleast_2d(A)
    B = np.atleast_2d(B)
    C = np.atleast_2d(C)
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.atleast_2d(D)
    return control.ss(A, B, C, D)


# -- the plant -----------------------------------------------------------------------------

@pytest.mark.parametrize("A,kind", [
    ([[0.0]], "marginally stable"),  # an integrator
    ([[0.0, 1.0], [-4.0, 0.0]], "marginally stable"),  # undamped oscillator
    ([[-1.0, 0.0], [0.0, 0.0]], "marginally stable"),  # one integrator among stable modes
    ([[0.5]], "unstable"),
    ([[0.0, 1.0], [4.0, -1.0]], "unstable"),
])
def test_unstable_or_marginal_plant(A, kind):
    n = len(A)
    sys_ = _ss(A, np.ones((n, 1)), np.eye(1, n))
    with pytest.raises(UnstablePlantError) as exc:
        make_problem(sys_, 10.0)
    msg = str(exc.value)
    assert f"is {kind}" in msg
    assert "asymptotically stable" in msg
    assert "slightly stable" in msg  # the paper's remedy for marginal modes


def test_numerically_marginal_modes(rotor):
    """A mode that a frame shrinks by less than the stability margin (1e-9) would make a
    stable discretization read as unstable (J None); it is refused up front, naming the block.
    -1e-7 rad/s at 35 Hz is still resolved, but its J cannot be had to 1e-9: the frame factor
    exp(-1e-7 / 35) = 1 - 2.9e-9 is stored to eps, so 1 - rho, and with it the input's variance
    over the frames, carries a relative rounding error of eps / 2.9e-9 = 8e-8. The accuracy
    guard says so instead of returning that J; -1e-5 rad/s (1 - rho = 2.9e-7) passes it."""
    fine = make_problem(rotor, 35.0, 2, Environment(input_pole=-1e-5))
    assert evaluate(fine, np.full(4, 1.5)).stable
    slow = make_problem(rotor, 35.0, 2, Environment(input_pole=-1e-7))
    with pytest.raises(NumericalAccuracyError, match=r"J = [0-9.e+-]+ is accurate only to .*"
                       r"closest to the unit circle is 0.99999999"):
        evaluate(slow, np.full(4, 1.5))
    with pytest.raises(UnstablePlantError, match=r"the input model has a mode \(eigenvalue "
                       r"-1e-08\) that decays by less than the stability margin 1e-09 per frame "
                       r"at fs = 35 Hz.*move its real part below -3.5e-08 rad/s"):
        make_problem(rotor, 35.0, 2, Environment(input_pole=-1e-8))
    with pytest.raises(UnstablePlantError, match="the plant has a mode"):
        make_problem(_ss([[-1e-12]], [[1.0]], [[1.0]]), 10.0)


def test_plant_with_nan():
    with pytest.raises(ParameterValueError, match="plant: A is not finite"):
        make_problem(_ss([[np.nan]], [[1.0]], [[1.0]]), 10.0)


# -- fs ------------------------------------------------------------------------------------

@pytest.mark.parametrize("fs", [0, 0.0, -35.0, float("nan"), float("inf"), -float("inf")])
def test_bad_fs(rotor, fs):
    with pytest.raises(ParameterValueError, match=r"fs must be positive and finite \(Hz\), got"):
        make_problem(rotor, fs)


@pytest.mark.parametrize("fs", ["fast", None, [35.0]])
def test_non_numeric_fs(rotor, fs):
    with pytest.raises(ParameterValueError, match="fs must be a number"):
        make_problem(rotor, fs)


# -- beta ----------------------------------------------------------------------------------

@pytest.mark.parametrize("fn", [evaluate, cost, cost_and_gradient])
@pytest.mark.parametrize("beta", [[1.5, 1.5], [1.5] * 5, []])
def test_beta_wrong_length(rotor_problem, fn, beta):
    with pytest.raises(DimensionError, match=rf"beta has {len(beta)} entries, expected one per "
                       r"state: 4 \(beta, beta_dot, zeta, zeta_dot\)"):
        fn(rotor_problem, beta)


@pytest.mark.parametrize("fn", [evaluate, cost, cost_and_gradient])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_beta_not_finite(rotor_problem, fn, bad):
    with pytest.raises(ParameterValueError, match="beta is not finite"):
        fn(rotor_problem, [1.5, bad, 1.5, 1.5])


def test_scalar_beta_broadcasts(rotor_problem):
    assert evaluate(rotor_problem, 1.5).J == evaluate(rotor_problem, [1.5] * 4).J


# -- environment ---------------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [-0.1, 1.0000001, 2, float("nan"), float("inf")])
def test_alpha_out_of_range(alpha):
    with pytest.raises(ParameterValueError, match=r"alpha must be (a number )?in \[0, 1\]"):
        Environment(alpha=alpha)


@pytest.mark.parametrize("alpha", [0, 0.0, 0.5, 1, 1.0])
def test_alpha_in_range(alpha):
    assert Environment(alpha=alpha).alpha == alpha


@pytest.mark.parametrize("name", ["input_noise", "prefilter_noise", "discretization_noise"])
@pytest.mark.parametrize("value", [-1.0, [0.1, -0.1], -1e-300])
def test_negative_noise(name, value):
    with pytest.raises(ParameterValueError, match=f"{name} must be non-negative"):
        Environment(**{name: value})


@pytest.mark.parametrize("name", ["input_noise", "prefilter_noise", "discretization_noise"])
def test_noise_matrix_not_psd(name):
    with pytest.raises(ParameterValueError, match=f"{name} must be positive semidefinite"):
        Environment(**{name: np.array([[1.0, 2.0], [2.0, 1.0]])})


def test_noise_of_wrong_size(rotor):
    with pytest.raises(DimensionError, match="input_noise has 2 entries, expected 1"):
        make_problem(rotor, 35.0, 2, Environment(input_noise=[1.0, 2.0]))


def test_x0_not_symmetric():
    X0 = np.eye(17)
    X0[0, 1] = 0.5
    with pytest.raises(ParameterValueError, match="initial_covariance must be a symmetric"):
        Environment(initial_covariance=X0)


def test_x0_not_psd():
    X0 = np.eye(17)
    X0[3, 3] = -1e-3
    with pytest.raises(ParameterValueError,
                       match="initial_covariance must be positive semidefinite"):
        Environment(initial_covariance=X0)


def test_x0_wrong_shape(rotor):
    with pytest.raises(DimensionError, match=r"initial_covariance has shape \(5, 5\); the "
                       r"augmented state of this problem has dimension 17 \(layout: "):
        make_problem(rotor, 35.0, 2, Environment(initial_covariance=np.eye(5)))
    with pytest.raises(DimensionError, match="initial_covariance must be a square matrix"):
        Environment(initial_covariance=np.ones(17))
    with pytest.raises(ParameterValueError,
                       match=r"initial_covariance is not finite: an array of shape \(17, 17\)"):
        Environment(initial_covariance=np.full((17, 17), np.nan))
    with pytest.raises(ConfigError, match="initial_covariance must be 'input', 'sphere' or"):
        Environment(initial_covariance="uniform")


def test_x0_psd_matrix_accepted(rotor):
    """A user's PSD X0 is used as given (here: the default, written out)."""
    default = make_problem(rotor, 35.0, 2)
    mine = make_problem(rotor, 35.0, 2, Environment(initial_covariance=default.X0.copy()))
    b = np.full(4, 1.5)
    assert evaluate(mine, b).J == evaluate(default, b).J


_UNSTABLE = LTI(np.array([[1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]]))
_MARGINAL = LTI(np.array([[0.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[0.0]]))


@pytest.mark.parametrize("sys_", [_UNSTABLE, _MARGINAL])
def test_unstable_prefilter(rotor, sys_):
    with pytest.raises(UnstablePlantError, match="the prefilter is not asymptotically stable"):
        make_problem(rotor, 35.0, 2, Environment(prefilter=sys_))


@pytest.mark.parametrize("sys_", [_UNSTABLE, _MARGINAL])
def test_unstable_input_model(rotor, sys_):
    with pytest.raises(UnstablePlantError, match="the input model is not asymptotically stable"):
        make_problem(rotor, 35.0, 2, Environment(input_model=sys_))


@pytest.mark.parametrize("pole", [0.0, 0.1, float("nan")])
def test_input_pole_not_negative(pole):
    with pytest.raises(UnstablePlantError, match="input_pole must be negative"):
        Environment(input_pole=pole)


def test_prefilter_of_wrong_dimension(rotor):
    two = _ss(-np.eye(2), np.eye(2), np.eye(2))
    with pytest.raises(DimensionError,
                       match="prefilter has 2 inputs and 2 outputs; the plant has 1 inputs"):
        make_problem(rotor, 35.0, 2, Environment(prefilter=two))
    two_mass = load_plant("two_mass")  # 2 inputs, a 1-channel prefilter
    one = _ss(-np.eye(1), np.eye(1), np.eye(1))
    with pytest.raises(DimensionError, match="prefilter has 1 inputs and 1 outputs; the plant "
                       "has 2 inputs"):
        make_problem(two_mass, 1500.0, 2, Environment(prefilter=one))


def test_input_model_of_wrong_dimension_or_with_feedthrough(rotor):
    with pytest.raises(DimensionError, match="input model has 2 outputs; the plant has 1 inputs"):
        make_problem(rotor, 35.0, 2, Environment(input_model=_ss(-np.eye(2), np.eye(2),
                                                                 np.eye(2))))
    with pytest.raises(ConfigError, match="input model: D must be zero"):
        make_problem(rotor, 35.0, 2,
                     Environment(input_model=_ss([[-1.0]], [[1.0]], [[1.0]], [[0.5]])))


@pytest.mark.parametrize("kwargs,match", [
    (dict(prefilter_order=-1), "prefilter_order must be an integer"),
    (dict(prefilter_order=2.5), "prefilter_order must be an integer"),
    (dict(prefilter_cutoff_hz=0.0), "prefilter_cutoff_hz must be positive and finite"),
    (dict(prefilter_cutoff_hz=float("nan")), "prefilter_cutoff_hz must be positive and finite"),
    (dict(prefilter_cutoff_hz="fs"), "prefilter_cutoff_hz must be positive and finite"),
    (dict(input_pole="slow"), "input_pole must be a number"),
    (dict(input_noise="lots"), "input_noise must be a number or an array of numbers"),
    (dict(hold="cubic"), "unknown hold 'cubic'; known holds: zoh, foh, extrapolate"),
])
def test_other_bad_settings(kwargs, match):
    with pytest.raises(OptdiscError, match=match):
        Environment(**kwargs)


def test_extrapolating_hold_needs_two_steps(rotor):
    with pytest.raises(ConfigError, match="hold 'extrapolate' needs x_hat_{k-1}"):
        make_problem(rotor, 35.0, 1, Environment(hold="extrapolate"))


def test_bad_steps(rotor):
    with pytest.raises(ConfigError, match="steps must be 1 or 2 or 3 or 4, got 5"):
        make_problem(rotor, 35.0, 5)


# -- CLI -----------------------------------------------------------------------------------

def _run(*args):
    return subprocess.run([sys.executable, "-m", "optdisc", "evaluate", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_rotor_ab2_35hz_json():
    r = _run("rotor", "--fs", "35", "--formula", "ab2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["stable"] is True
    assert isinstance(out["J"], float) and out["J"] > 0
    assert 0.999 < out["spectral_radius"] < 1.0
    assert out["fs"] == 35.0 and out["steps"] == 2 and out["beta"] == [1.5] * 4
    assert out["state_names"] == ["beta", "beta_dot", "zeta", "zeta_dot"]
    # the same number as the library
    problem = make_problem(load_plant("rotor"), 35.0, 2)
    assert out["J"] == pytest.approx(evaluate(problem, np.full(4, 1.5)).J, rel=1e-12)
    assert out["e_t2"] == pytest.approx(out["J"], rel=1e-12) and out["e_ss2"] == 0.0


def test_cli_rotor_ab2_30hz_is_an_answer():
    r = _run("rotor", "--fs", "30", "--formula", "ab2", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["stable"] is False
    assert out["J"] is None and out["e_ss2"] is None and out["e_t2"] is None
    assert out["spectral_radius"] > 1.0


def test_cli_text_output():
    r = _run("rotor", "--fs", "35", "--beta", "1.5,1.4,1.3,1.2", "--alpha", "0.5",
             "--input-noise", "0.1", "--hold", "foh")
    assert r.returncode == 0, r.stderr
    assert "stable" in r.stdout and "J     =" in r.stdout and "beta[zeta_dot] = 1.2" in r.stdout


def test_cli_environment_options_reach_the_problem(capsys):
    """Every environment option of `optdisc evaluate` lands in the problem: the CLI's numbers
    equal the library's for the same Environment, and differ from the defaults'."""
    args = ["evaluate", "rotor", "--fs", "40", "--beta", "1.3,1.6,1.2,1.45", "--steps", "2",
            "--prefilter-order", "3", "--prefilter-cutoff-hz", "20", "--input-pole", "-2",
            "--input-noise", "0.3", "--prefilter-noise", "1e-4", "--discretization-noise",
            "1e-6", "--alpha", "0.3", "--hold", "extrapolate", "--initial-covariance", "sphere",
            "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    env = Environment(alpha=0.3, prefilter_order=3, prefilter_cutoff_hz=20.0, input_pole=-2.0,
                      input_noise=0.3, prefilter_noise=1e-4, discretization_noise=1e-6,
                      hold="extrapolate", initial_covariance="sphere")
    b = np.array([1.3, 1.6, 1.2, 1.45])
    fid = evaluate(make_problem(load_plant("rotor"), 40.0, 2, env), b)
    for key in ("J", "e_ss2", "e_t2", "spectral_radius"):
        assert out[key] == pytest.approx(getattr(fid, key), rel=1e-12), key
    assert out["environment"]["alpha"] == 0.3 and out["environment"]["hold"] == "extrapolate"
    assert out["beta"] == b.tolist()
    assert out["augmented_size"] == 4 + 4 + 3 + 3 + 4 + 1
    default = evaluate(make_problem(load_plant("rotor"), 40.0, 2), b)
    assert abs(out["J"] - default.J) > 1e-3 * default.J


@pytest.mark.parametrize("args,match", [
    (["--fs", "0", "--formula", "ab2"], "fs must be positive and finite"),
    (["--fs", "nan", "--formula", "ab2"], "fs must be positive and finite"),
    (["--fs", "inf", "--formula", "ab2"], "fs must be positive and finite"),
    (["--fs", "35", "--beta", "1.5,1.5"], "beta has 2 entries, expected one per state: 4"),
    (["--fs", "35", "--beta", "1.5,nan,1,1"], "--beta: 'nan' is not finite"),
    (["--fs", "35", "--beta", "1.5,x,1,1"], "--beta: 'x' is not a number"),
    (["--fs", "35", "--formula", "ab2", "--alpha", "1.5"], r"alpha must be in \[0, 1\]"),
    (["--fs", "35", "--formula", "ab2", "--input-noise", "-1"],
     "input_noise must be non-negative"),
    (["--fs", "35", "--formula", "ab2", "--prefilter-noise", "-1"],
     "prefilter_noise must be non-negative"),
    (["--fs", "35", "--formula", "ab2", "--discretization-noise", "-1"],
     "discretization_noise must be non-negative"),
    (["--fs", "35", "--formula", "ab2", "--input-pole", "0.01"], "input_pole must be negative"),
    (["--fs", "35", "--formula", "ab2", "--prefilter-cutoff-hz", "-5"],
     "prefilter_cutoff_hz must be positive and finite"),
    (["--fs", "35", "--formula", "euler", "--hold", "extrapolate"], "needs x_hat_{k-1}"),
    (["--fs", "35", "--formula", "ab2", "--steps", "1"], "--steps 1 contradicts it"),
    (["--fs", "35", "--formula", "rk4"], "unknown formula 'rk4'; known formulas: euler, ab1, ab2"),
])
def test_cli_bad_input_exit_2(args, match, capsys):
    """In-process (a subprocess per case would cost ~2 s of imports each): main() returns 2
    and prints one error line; an uncaught exception would fail the test instead."""
    assert main(["evaluate", "rotor", *args, "--json"]) == 2
    out, err = capsys.readouterr()
    assert err.startswith("optdisc: error: ") and err.count("\n") == 1, err
    assert match in err or re.search(match, err), err
    assert out == ""


@pytest.mark.parametrize("args", [["--fs", "0", "--formula", "ab2"],
                                  ["--fs", "35", "--beta", "1.5,1.5"],
                                  ["--fs", "35", "--formula", "ab2", "--alpha", "-1"]])
def test_cli_bad_input_subprocess(args):
    r = _run("rotor", *args, "--json")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("optdisc: error: ")
    assert r.stdout == ""


_INTEGRATOR = textwrap.dedent('''
    """A lag into an integrator: x0' = x1, x1' = -x1 + u (marginally stable)."""
    import casadi as ca
    from optdisc import Plant, TrimSpec

    def make_plant(pin="yes"):
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u")
        trim = TrimSpec(fixed={"x0": 0.0}) if pin == "yes" else None
        return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[1] + u), outputs=x[0],
                     name="integrator", trim=trim)
''')


def test_cli_marginal_plant(tmp_path):
    model = tmp_path / "integrator.py"
    model.write_text(_INTEGRATOR)
    r = _run(str(model), "--fs", "10", "--formula", "euler")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert "marginally stable" in r.stderr and "slightly stable" in r.stderr


def test_cli_marginal_plant_without_trim_pin(tmp_path, capsys):
    """Without a fixed state its trim is singular; that is reported, not a CasADi traceback."""
    model = tmp_path / "integrator.py"
    model.write_text(_INTEGRATOR)
    assert main(["evaluate", str(model), "--set", "pin=no", "--fs", "10",
                 "--formula", "euler"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("optdisc: error: model 'integrator': the trim equations are "
                          "structurally singular")
