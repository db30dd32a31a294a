"""Parametric plants: one trim rootfinder and Jacobian Function for many points, checked against
building the plant at each point (the rotor, a model file with failing points, envelopes)."""

import doctest
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import optdisc.parametric as parametric
from optdisc import (
    ModelError,
    ModelMismatchError,
    ParameterValueError,
    ParametricPlant,
    PointLinearizer,
    TrimError,
    UnstablePlantError,
    load_plant,
)
from optdisc.envelope import make_envelope
from optdisc.fidelity import evaluate
from optdisc.fidelity_map import GridSpec, fidelity_map
from optdisc.formulas import get_formula
from optdisc.problem import make_problem

# Tolerances. The parametric plant and the factory's plant are the same expressions with the
# constants folded differently, so their operating points and Jacobians agree to a few
# rounding errors (5e-18 relative measured on the rotor, 0 on the pendulum below): 1e-12 for
# the linearizations. J's own accuracy guard is 1e-9; the two J agree to 4e-14 over the
# 1000 points of the rotor benchmark grid, so 1e-12 (J, relative) and 1e-13 (spectral radii,
# absolute) still leave a margin for points near the stability boundary.
LIN_RTOL = 1e-12
J_RTOL = 1e-12
RHO_ATOL = 1e-13

PENDULUM = '''
"""Torque-driven damped pendulum with a parametric plant (a test model)."""
import casadi as ca
from optdisc import (Parameter, ParameterValueError, ParametricPlant, Plant, TrimSpec,
                     resolve_parameters)

PARAMETERS = (Parameter("tau0", 0.5, "N*m", "trim torque"),
              Parameter("c", 0.4, "1/s", "damping rate"),
              Parameter("l", 1.0, "m", "length"),
              Parameter("mass", 1.0, "kg", "bob mass"))
G = 9.81


def _resolve(overrides):
    params = resolve_parameters(PARAMETERS, overrides)
    for name in ("l", "mass"):
        if params[name].value <= 0:
            raise ParameterValueError(f"pendulum {name} = {params[name].value:g} must be positive")
    return params


def _parts(p):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("tau")
    rhs = ca.vertcat(x[1], -G / p["l"] * ca.sin(x[0]) - p["c"] * x[1]
                     + u / (p["mass"] * p["l"] ** 2))
    # the trim torque is fixed, the guess is the small-angle answer: both depend on parameters
    trim = TrimSpec(fixed={"tau": p["tau0"]},
                    guess={"theta": p["tau0"] / (p["mass"] * G * p["l"])})
    return x, u, rhs, trim


def make_plant(**overrides):
    params = _resolve(overrides)
    p = {k: q.value for k, q in params.items()}
    x, u, rhs, trim = _parts(p)
    return Plant(x, u, rhs, x[0], name="pendulum_p", state_names=("theta", "omega"),
                 input_names=("tau",), output_names=("theta",), parameters=params, trim=trim)


def make_parametric_plant(names, **overrides):
    p = {k: q.value for k, q in _resolve(overrides).items()}
    symbols = {k: ca.SX.sym(k) for k in names}
    p.update(symbols)
    p["c"] = DAMPING
    x, u, rhs, trim = _parts(p)
    fixed = dict(overrides)
    return ParametricPlant(x, u, rhs, x[0], symbols,
                           check=lambda values: _resolve({**fixed, **values}),
                           name="pendulum_p", state_names=("theta", "omega"),
                           input_names=("tau",), output_names=("theta",), trim=trim)


make_plant.parametric = make_parametric_plant
'''


def _model_file(tmp_path, name="pendulum_p", damping='p["c"]', parametric_too=True):
    """The pendulum as a model file; ``damping`` is the parametric plant's damping rate."""
    text = PENDULUM.replace("DAMPING", damping, 1)
    if not parametric_too:
        text = text.replace("make_plant.parametric = make_parametric_plant", "")
    path = tmp_path / f"{name}.py"
    path.write_text(text)
    return str(path)


def _reference(model, params, fs, beta):
    """The per-point path: the plant built at ``params``, its own trim, make_problem, evaluate;
    the status the map would give, and the fidelity where there is one."""
    try:
        problem = make_problem(load_plant(model, params), fs, 2)
    except TrimError:
        return "trim_failed", None
    except UnstablePlantError:
        return "plant_unstable", None
    except (ParameterValueError, ModelError):
        return "model_error", None
    fid = evaluate(problem, beta)
    return ("ok" if fid.stable else "unstable"), fid


def _check_map_pointwise(fmap, model, fs, fixed=None):
    beta = fmap.beta
    for idx in np.ndindex(*fmap.shape):
        params = {ax.name: float(ax.values[i]) for ax, i in zip(fmap.axes, idx)}
        status, fid = _reference(model, {**(fixed or {}), **params}, fs, beta)
        assert fmap.status[idx] == status, (params, fmap.reasons[idx])
        if fid is None:
            assert np.isnan(fmap.J[idx]) and np.isnan(fmap.spectral_radius[idx])
            continue
        assert fmap.spectral_radius[idx] == pytest.approx(fid.spectral_radius, abs=RHO_ATOL)
        assert fmap.simulator_spectral_radius[idx] == pytest.approx(
            fid.simulator_spectral_radius, abs=RHO_ATOL)
        if fid.stable:
            assert fmap.J[idx] == pytest.approx(fid.J, rel=J_RTOL)
        else:
            assert np.isnan(fmap.J[idx])
    return fmap.counts()


def test_module_example():
    assert doctest.testmod(parametric, raise_on_error=False).failed == 0


@pytest.mark.parametrize("inflow", ["coupled", "frozen"])
def test_rotor_parametric_trim_and_jacobians_equal_make_plant_on_a_grid(inflow):
    lin = PointLinearizer("rotor", ("W", "Omega"), {"inflow": inflow})
    assert lin.parametric
    for W in np.linspace(12000.0, 22000.0, 6):
        for Om in np.linspace(25.65, 28.35, 4):
            fast = lin.linearize({"W": W, "Omega": Om})
            ref = load_plant("rotor", {"W": W, "Omega": Om, "inflow": inflow}).linearize()
            for a, b in ((fast.x0, ref.x0), (fast.u0, ref.u0), (fast.A, ref.A),
                         (fast.B, ref.B), (fast.C, ref.C), (fast.D, ref.D)):
                assert np.max(np.abs(a - b)) <= LIN_RTOL * np.max(np.abs(b))
            assert fast.model == "rotor" and fast.state_names == ref.state_names


def test_aerosonde_map_below_and_in_its_envelope_equals_pointwise():
    # 12 m/s: deep stall with an unstable linearization; 14 m/s: no level trim; then stable
    grids = [GridSpec("Va", 12.0, 32.0, 6), GridSpec("h", 0.0, 3000.0, 3)]
    assert PointLinearizer("aerosonde", ("Va", "h")).parametric
    fmap = fidelity_map("aerosonde", 5.0, grids, formula="ab2")
    counts = _check_map_pointwise(fmap, "aerosonde", 5.0)
    assert counts["plant_unstable"] and counts["trim_failed"] and counts["ok"]
    assert counts["unstable"]


def test_rotor_map_on_the_benchmark_axes_equals_pointwise():
    # a coarse version of the benchmark's 40 x 25 grid: both statuses occur
    grids = [GridSpec("W", 12000.0, 22000.0, 4), GridSpec("Omega", 25.65, 28.35, 5)]
    fmap = fidelity_map("rotor", 30.0, grids, formula="ab2")
    counts = _check_map_pointwise(fmap, "rotor", 30.0)
    assert counts["ok"] and counts["unstable"]


def test_model_file_map_with_failing_points_equals_pointwise(tmp_path):
    model = _model_file(tmp_path)
    assert PointLinearizer(model, ("tau0", "c")).parametric
    # tau0 above m g l = 9.81 N*m has no equilibrium (trim_failed); c = 0 is marginally
    # stable and c < 0 unstable (plant_unstable)
    fmap = fidelity_map(model, 20.0, [GridSpec("tau0", 0.0, 15.0, 9),
                                      GridSpec("c", -0.2, 0.8, 6)], formula="ab2")
    counts = _check_map_pointwise(fmap, model, 20.0)
    assert counts["trim_failed"] == 3 * 6 and counts["plant_unstable"] == 6 * 2
    assert counts["ok"] > 0
    assert "trim did not converge" in fmap.reasons[-1, -1]


def test_model_file_values_the_model_refuses_are_model_errors(tmp_path):
    model = _model_file(tmp_path)
    fmap = fidelity_map(model, 20.0, [GridSpec("l", -1.0, 2.0, 4)], formula="ab2",
                        overrides={"tau0": "2.0"})  # a --set string, parsed as for load_plant
    counts = _check_map_pointwise(fmap, model, 20.0, {"tau0": 2.0})
    assert list(fmap.status[:2]) == ["model_error", "model_error"] and counts["ok"] == 2
    assert "must be positive" in fmap.reasons[0]


def test_model_file_without_parametric_plant_is_built_per_point(tmp_path):
    model = _model_file(tmp_path, "pendulum_plain", parametric_too=False)
    assert not PointLinearizer(model, ("tau0",)).parametric
    fmap = fidelity_map(model, 20.0, [GridSpec("tau0", 0.0, 15.0, 5)], formula="ab2")
    beta = get_formula("ab2").beta_vector(2)
    for i, tau0 in enumerate(fmap.axes[0].values):  # the per-point path itself: identical
        status, fid = _reference(model, {"tau0": tau0}, 20.0, beta)
        assert fmap.status[i] == status
        if status == "ok":
            assert fmap.J[i] == fid.J


def test_parametric_plant_that_is_another_model_is_refused(tmp_path):
    model = _model_file(tmp_path, "pendulum_wrong", damping='p["c"] * (1 + 1e-6)')
    with pytest.raises(ModelMismatchError, match="disagree at tau0=0, c=-0.2.*Jacobian"):
        fidelity_map(model, 20.0, [GridSpec("tau0", 0.0, 1.0, 2), GridSpec("c", -0.2, 0.8, 2)],
                     formula="ab2")
    with pytest.raises(ModelMismatchError):
        make_envelope(model, {"tau0": [0.5, 1.0]}, 20.0)
    # a parametric plant whose trim fails where the factory's does not is refused as well
    model = _model_file(tmp_path, "pendulum_fails", damping='p["c"]')
    text = Path(model).read_text().replace(
        'p["c"] = p["c"]', 'p["c"] = p["c"]\n    p["tau0"] = 20.0 * p["tau0"]')
    Path(model).write_text(text)
    with pytest.raises(ModelMismatchError, match="fails at tau0=1.*where its factory"):
        fidelity_map(model, 20.0, [GridSpec("tau0", 1.0, 2.0, 2)], formula="ab2")


def test_envelope_problems_equal_pointwise(tmp_path):
    beta = np.full(4, 1.25)  # stable on the rotor at 30 Hz over this envelope
    ep = make_envelope("rotor", {"W": [12000.0, 22000.0], "Omega": [25.65, 27.0]}, 30.0)
    for p, prob in zip(ep.points, ep.problems):
        ref = make_problem(load_plant("rotor", p), 30.0, 2)
        assert prob.model == ref.model == "rotor"
        assert np.max(np.abs(prob.Phi - ref.Phi)) <= LIN_RTOL * np.max(np.abs(ref.Phi))
        assert evaluate(prob, beta).J == pytest.approx(evaluate(ref, beta).J, rel=J_RTOL)
    # a point that leaves out one of the envelope's parameters is built by itself (the
    # parametric plant holds both symbolic), the others by the parametric plant
    mixed = make_envelope("rotor", [{"W": 12000.0}, {"W": 14000.0, "Omega": 26.0}], 30.0)
    ref = make_problem(load_plant("rotor", {"W": 12000.0}), 30.0, 2)
    assert evaluate(mixed.problems[0], beta).J == evaluate(ref, beta).J
    ref = make_problem(load_plant("rotor", {"W": 14000.0, "Omega": 26.0}), 30.0, 2)
    assert evaluate(mixed.problems[1], beta).J == pytest.approx(evaluate(ref, beta).J,
                                                                rel=J_RTOL)
    # a trim failure at a point is named, as before
    model = _model_file(tmp_path)
    with pytest.raises(TrimError, match="operating point tau0=12"):
        make_envelope(model, {"tau0": [1.0, 12.0]}, 20.0)


def test_parametric_plant_checks_its_symbols():
    x, u, a = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("a")
    with pytest.raises(ModelError, match="pure scalar SX symbol"):
        ParametricPlant(x, u, -a * x + u, x, {"a": 2 * a})
    with pytest.raises(ModelError, match="neither states, inputs nor parameters"):
        ParametricPlant(x, u, -a * x + u, x, {})
    plant = ParametricPlant(x, u, -a * x + u, x, {"a": a}, name="lag")
    lin = plant.linearize({"a": 3.0})
    assert lin.A.tolist() == [[-3.0]] and lin.x0.tolist() == [0.0]
    with pytest.raises(ParameterValueError, match="no value for a"):
        plant.linearize({})
    with pytest.raises(ParameterValueError, match="not finite"):
        plant.linearize({"a": float("nan")})
