"""optdisc.analysis.simulate: agreement with the fidelity measure on a linear plant, a second
integrator, divergence detection and bad input."""

import json
import math
import warnings

import numpy as np
import pytest

from optdisc.analysis.simulate import MAX_FRAMES, parse_input, simulate
from optdisc.cli import main
from optdisc.errors import ConfigError, DimensionError, SolverError
from optdisc.fidelity import evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment


@pytest.fixture(scope="module")
def spring():
    return load_plant("spring_mass", {})


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


# X0 "input" puts unit variance on the input-model state only, and the scalar input x_u is
# then +-1 with probability 1/2 each direction: the error is linear in it, so E{int e^2} is the
# squared-error integral of the one run from x_u(0) = 1, i.e. u(t) = exp(p t), plant,
# prefilter and simulator at rest. Input pole -1 rad/s: a 40 s horizon leaves exp(-80) of the
# input and the slowest error mode (plant decay 0.8 1/s, discretization rho < 1) far below the
# tolerance. Tolerance 1e-6 relative: measured 2e-8 with a prefilter (the accurate integral of
# the prefilter state at rtol 1e-10 amplified by the simulator's sensitivity to u_f) and 1e-10
# without one.
@pytest.mark.parametrize(
    "steps, beta, hold, order",
    [(2, 1.5, "zoh", 2), (1, 1.0, "foh", 2), (2, 1.3, "extrapolate", 0), (2, 1.5, "zoh", 0)],
)
def test_linear_squared_error_integral_equals_e_t2(spring, steps, beta, hold, order):
    env = Environment(input_pole=-1.0, hold=hold, prefilter_order=order)
    fs = 20.0
    e_t2 = evaluate(make_problem(spring, fs, steps, env), np.full(2, beta)).e_t2
    res = simulate(spring, fs, beta, steps, env, "exp:1@0:-1", 40.0)
    assert not res.diverged
    assert res.error_integral == pytest.approx(e_t2, rel=1e-6)


def test_accurate_trajectory_agrees_with_second_integrator(rotor):
    # DOP853 (explicit, order 8) against Radau (implicit, order 5, exact Jacobian), both at
    # rtol 1e-10 / atol 1e-12: the states (|x| <= 1.1) agree to 1e-8 absolute (measured 2e-10).
    a = simulate(rotor, 35.0, 1.5, 2, None, "step:3deg@0.05", 1.0)
    b = simulate(rotor, 35.0, 1.5, 2, None, "step:3deg@0.05", 1.0, method="Radau")
    assert np.max(np.abs(a.x - b.x)) < 1e-8
    assert np.max(np.abs(a.y - b.y)) < 1e-8


def test_step_is_exact_before_t0_and_reaches_the_new_trim(rotor):
    res = simulate(rotor, 35.0, 1.5, 2, None, "step:3deg@0.05", 1.0)
    before = res.t < 0.05
    # before the step the plant sits at trim (to the integrator's absolute tolerance)
    assert np.max(np.abs(res.x[before] - res.x0)) < 1e-10
    assert res.input.amplitude[0] == pytest.approx(3.0 * math.pi / 180.0, rel=1e-15)
    # the simulation starts at trim too, with the derivative history at trim
    assert np.allclose(res.x_hat_frames[0], res.x0, atol=0, rtol=0)


def test_diverging_run_is_detected_without_overflow(rotor, tmp_path):
    # AB2 at 30 Hz: linearized spectral radius 1.024 (error x2 per second); the nonlinear run
    # blows up within the reproduction's 10 s horizon
    T = 10.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow RuntimeWarning would fail the test
        res = simulate(rotor, 30.0, 1.5, 2, None, "step:3deg@0.05", T)
        low = simulate(rotor, 8.0, 1.5, 2, None, "step:3deg@0.05", T)
    for r in (res, low):
        assert r.diverged and 0.0 < r.diverged_at < T
        assert r.error_integral == math.inf
        assert math.isfinite(r.error_integral_partial)
        after = r.t_frames >= r.diverged_at
        assert np.all(np.isnan(r.x_hat_frames[after]))
        assert np.all(np.isfinite(r.x_hat_frames[~after]))
        assert r.as_dict()["error_integral"] is None
    assert low.diverged_at < res.diverged_at
    from optdisc.analysis.plotting import plot_time_history

    png = plot_time_history(res, tmp_path / "div.png")
    assert png.stat().st_size > 10_000


def test_stable_rotor_run_does_not_diverge(rotor):
    res = simulate(rotor, 35.0, 1.5, 2, None, "step:3deg@0.05", 3.0)
    assert not res.diverged and res.diverged_at is None
    assert 0 < res.error_integral < 1e-3


def test_parse_input_forms():
    s = parse_input("step:0.05236@0.05", 1)
    assert s.kind == "step" and s.amplitude.tolist() == [0.05236] and s.t0 == 0.05
    d = parse_input("step:3deg@0.05", 1)
    assert d.amplitude[0] == pytest.approx(math.radians(3.0), rel=1e-15)
    e = parse_input("exp:1,2@0:-2", 2)
    assert e.kind == "exp" and e.amplitude.tolist() == [1.0, 2.0] and e.pole == -2.0


@pytest.mark.parametrize("spec", ["step", "step:abc@0.1", "ramp:1@0", "step:1@x", "exp:1@0",
                                  "step:1@0.1:3", "step:nan@0.1"])
def test_bad_input_spec(spec):
    with pytest.raises(ConfigError, match="input spec"):
        parse_input(spec, 1)


def test_wrong_number_of_amplitudes():
    with pytest.raises(DimensionError, match="2 amplitudes"):
        parse_input("step:1,2@0", 1)


@pytest.mark.parametrize("t0", ["-0.1", "1.0", "5"])
def test_step_time_outside_horizon(spring, t0):
    with pytest.raises(ConfigError, match=f"t0 = {float(t0):g} s, outside the horizon"):
        simulate(spring, 20.0, 1.5, 2, None, f"step:1@{t0}", 1.0)


def test_too_many_frames_refused(spring):
    with pytest.raises(ConfigError, match=rf"1000000 frames, more than the limit of {MAX_FRAMES}"):
        simulate(spring, 1000.0, 1.5, 2, None, "step:1@0", 1000.0)


def test_cli_simulate_json(capsys, tmp_path):
    png = tmp_path / "sim.png"
    rc = main(["simulate", "rotor", "--fs", "35", "--formula", "ab2", "--input",
               "step:3deg@0.05", "--t-end", "0.5", "--plot", str(png), "--degrees", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["diverged"] is False and out["frames"] == 18
    assert out["error_integral"] > 0 and png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--input", "step:x@0.05"], "amplitude 'x' is not a number"),
        (["--input", "bogus"], "does not parse"),
        (["--input", "step:0.05@2", "--t-end", "1"], "outside the horizon"),
        (["--t-end", "1e5"], "3500000 frames, more than the limit"),
        (["--plot", "/proc/optdisc-no/such.png"], "cannot write to"),
    ],
)
def test_cli_simulate_bad_input(capsys, args, message):
    rc = main(["simulate", "rotor", "--fs", "35", "--formula", "ab2", *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("optdisc: error:") and message in err
    assert "Traceback" not in err


def _stiff_plant():
    """The spring-mass driven through an actuator lag with a -1e6 rad/s mode (linear)."""
    import casadi as ca

    from optdisc import Plant

    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * x[2], -1e6 * (x[2] - u))
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="stiff")


def test_stiff_plant_integrated_implicitly_and_accurately():
    """An explicit method would need ~1e6 steps a second; "auto" chooses Radau, whose
    trajectory matches the closed form (matrix exponential of the linear plant) to 1e-8 of
    the response's size (rtol 1e-10 of the integration, accumulated over ~100 steps)."""
    import scipy.linalg

    plant = _stiff_plant()
    res = simulate(plant, 30.0, [1.0, 1.0, 1.0], 2, Environment(prefilter_order=0),
                   "step:0.1@0.05", 1.0)
    assert res.integrator == "Radau"
    A = np.asarray(plant.linearize().A)
    t = res.t[res.t >= 0.05]
    exact = np.array([(np.eye(3) - scipy.linalg.expm(A * (tk - 0.05))) @ [0.1, 0, 0.1]
                      for tk in t])[:, 0]  # the step response from rest: x_ss = (0.1, 0, 0.1)
    y = res.y[res.t >= 0.05, 0]
    assert np.max(np.abs(y - exact)) < 1e-8 * np.max(np.abs(exact))


def test_non_stiff_plant_keeps_dop853(spring):
    res = simulate(spring, 20.0, 1.0, 2, None, "step:0.1@0.2", 1.0)
    assert res.integrator == "DOP853"


def test_overflowing_input_is_a_named_error(rotor):
    with pytest.raises(SolverError, match=r"not finite at t = 0\.05 s.*step:1e\+300@0\.05"):
        simulate(rotor, 30.0, 1.0, 2, None, "step:1e300@0.05", 1.0)


def test_evaluation_budget_ends_the_integration(spring, monkeypatch):
    import importlib

    sim_mod = importlib.import_module("optdisc.analysis.simulate")  # the module, not the function
    monkeypatch.setattr(sim_mod, "MAX_EVALUATIONS", 200)  # the run needs about 3,000
    monkeypatch.setattr(sim_mod, "EVALUATIONS_PER_FRAME", 2)  # 120 frames: 240
    with pytest.raises(SolverError, match=r"more than 240 evaluations .* reached only t = "):
        simulate(spring, 20.0, 1.0, 2, None, "step:0.1@0.2", 6.0)
    monkeypatch.setattr(sim_mod, "EVALUATIONS_PER_FRAME", 100)  # 12,000: enough
    assert simulate(spring, 20.0, 1.0, 2, None, "step:0.1@0.2", 6.0).frames == 120


def test_cli_simulate_overflowing_input(capsys):
    assert main(["simulate", "rotor", "--fs", "30", "--formula", "ab2", "--input",
                 "step:1e300@0.05"]) == 2
    err = capsys.readouterr().err
    assert "not finite at t = 0.05 s" in err and "Traceback" not in err
