"""One model definition: the point plant and the parametric plant of maps and envelopes from one
``define(p)``, checked against building the plant at each point (the rotor, the Aerosonde, a
model file with failing points, envelopes) and for models written as plain factories."""

import doctest

import casadi as ca
import numpy as np
import pytest

import optdisc.model.parametric as parametric
from optdisc import (
    Model,
    ModelError,
    Parameter,
    ParameterValueError,
    ParametricPlant,
    PlantEquations,
    PointLinearizer,
    TrimError,
    UnknownParameterError,
    UnstablePlantError,
    load_plant,
)
from optdisc.analysis.fidelity_map import GridSpec, fidelity_map
from optdisc.envelope import make_envelope
from optdisc.families.registry import get_formula
from optdisc.fidelity import evaluate
from optdisc.model.loading import load_factory
from optdisc.problem.augmented import make_problem

# Tolerances. The parametric plant and the factory's plant are the same define(p), with the
# varied parameters' constants folded by Python in one and kept symbolic by CasADi in the
# other, so their operating points and Jacobians agree to a few rounding errors: 1e-12 for
# the linearizations. J's own accuracy guard is 1e-9; the two J agree to 4e-14 over the
# 1000 points of the rotor benchmark grid, so 1e-12 (J, relative) and 1e-13 (spectral radii,
# absolute) still leave a margin for points near the stability boundary.
LIN_RTOL = 1e-12
J_RTOL = 1e-12
RHO_ATOL = 1e-13

PENDULUM = '''
"""Torque-driven damped pendulum defined once (a test model)."""
import casadi as ca
from optdisc import Model, Parameter, ParameterValueError, PlantEquations, TrimSpec

PARAMETERS = (Parameter("tau0", 0.5, "N*m", "trim torque"),
              Parameter("c", 0.4, "1/s", "damping rate"),
              Parameter("l", 1.0, "m", "length"),
              Parameter("mass", 1.0, "kg", "bob mass"))
G = 9.81


def check(params):
    for name in ("l", "mass"):
        if params[name].value <= 0:
            raise ParameterValueError(f"pendulum {name} = {params[name].value:g} must be positive")


def define(p):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("tau")
    rhs = ca.vertcat(x[1], -G / p["l"] * ca.sin(x[0]) - p["c"] * x[1]
                     + u / (p["mass"] * p["l"] ** 2))
    # the trim torque is fixed, the guess is the small-angle answer: both depend on parameters
    trim = TrimSpec(fixed={"tau": p["tau0"]},
                    guess={"theta": p["tau0"] / (p["mass"] * G * p["l"])})
    return PlantEquations(x, u, rhs, x[0], state_names=("theta", "omega"),
                          input_names=("tau",), output_names=("theta",), trim=trim)


make_plant = Model("pendulum_p", PARAMETERS, define, check=check)
'''

# The same pendulum written as a plain factory (with a parametric attribute, which is not
# read: only a Model has a parametric plant).
PENDULUM_PLAIN = '''
import casadi as ca
from optdisc import Parameter, Plant, TrimSpec, resolve_parameters

PARAMETERS = (Parameter("tau0", 0.5, "N*m", "trim torque"),
              Parameter("c", 0.4, "1/s", "damping rate"))


def make_plant(**overrides):
    params = resolve_parameters(PARAMETERS, overrides)
    p = {k: q.value for k, q in params.items()}
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("tau")
    rhs = ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - p["c"] * x[1] + u)
    return Plant(x, u, rhs, x[0], name="pendulum_plain", state_names=("theta", "omega"),
                 input_names=("tau",), output_names=("theta",), parameters=params,
                 trim=TrimSpec(fixed={"tau": p["tau0"]}))


make_plant.parametric = lambda names, **overrides: 1 / 0
'''


def _model_file(tmp_path, name="pendulum_p", text=PENDULUM):
    """A model file ``name.py`` holding ``text``."""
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


def test_plain_factory_is_built_per_point(tmp_path):
    model = _model_file(tmp_path, "pendulum_plain", PENDULUM_PLAIN)
    assert not PointLinearizer(model, ("tau0",)).parametric
    assert parametric.load_parametric_equations(model) is None  # its parameters are numbers
    fmap = fidelity_map(model, 20.0, [GridSpec("tau0", 0.0, 15.0, 5)], formula="ab2")
    beta = get_formula("ab2").beta_vector(2)
    for i, tau0 in enumerate(fmap.axes[0].values):  # the per-point path itself: identical
        status, fid = _reference(model, {"tau0": tau0}, 20.0, beta)
        assert fmap.status[i] == status
        if status == "ok":
            assert fmap.J[i] == fid.J
    assert list(fmap.status).count("trim_failed") == 2  # tau0 > m g l: no equilibrium


@pytest.mark.parametrize("model", ["rotor", "aerosonde", "pendulum", "two_mass"])
def test_every_bundled_model_with_parameters_has_one_definition(model):
    factory = load_factory(model)[0]
    assert isinstance(factory, Model)
    numeric = [q.name for q in factory.parameters if q.choices is None]
    plant = load_plant(model)
    assert set(plant.parameters) == {q.name for q in factory.parameters}
    # every numeric parameter at once symbolic: the same trim and Jacobians as the point plant
    lin = PointLinearizer(model, numeric)
    assert lin.parametric
    fast = lin.linearize({k: plant.parameters[k].value for k in numeric})
    ref = plant.linearize()
    for a, b in ((fast.x0, ref.x0), (fast.u0, ref.u0), (fast.A, ref.A), (fast.B, ref.B),
                 (fast.C, ref.C), (fast.D, ref.D)):
        assert np.max(np.abs(a - b)) <= LIN_RTOL * max(np.max(np.abs(b)), 1.0)


def test_a_definition_that_is_not_symbolic_is_refused_naming_the_model(tmp_path):
    text = PENDULUM.replace('-G / p["l"] * ca.sin(x[0])',
                            '-G / math.fabs(p["l"]) * ca.sin(x[0])')
    model = _model_file(tmp_path, "pendulum_math", "import math\n" + text)
    same = _model_file(tmp_path)  # the point plant still works, and is the same model
    assert np.array_equal(load_plant(model, {"l": 2.0}).linearize().A,
                          load_plant(same, {"l": 2.0}).linearize().A)
    with pytest.raises(ModelError, match=r"model 'pendulum_p' .*pendulum_math\.py.*l as "
                                         r"CasADi SX symbols gives NaN.*ca\.sin"):
        fidelity_map(model, 20.0, [GridSpec("l", 1.0, 2.0, 2)], formula="ab2")
    # a parameter it does not pass to math is still varied symbolically
    assert PointLinearizer(model, ("c",)).parametric
    # a Python if on a parameter symbol
    text = PENDULUM.replace('fixed={"tau": p["tau0"]}',
                            'fixed={"tau": p["tau0"] if p["tau0"] > 0 else 0.0}')
    model = _model_file(tmp_path, "pendulum_if", text)
    assert load_plant(model, {"tau0": 1.0}).trim_spec.fixed == {"tau": 1.0}
    with pytest.raises(ModelError, match=r"model 'pendulum_p' .*pendulum_if\.py.*define\(p\) "
                                         r"failed with tau0 as CasADi SX symbols.*Python if"):
        make_envelope(model, {"tau0": [0.5, 1.0]}, 20.0)


def test_a_model_without_parameters_refuses_maps_and_envelopes_naming_it(tmp_path):
    model = _model_file(tmp_path, "lag", '''
import casadi as ca
from optdisc import Plant

def make_plant():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    return Plant(x, u, -2.0 * x + u, x, name="lag")
''')
    assert load_plant(model).linearize().A.tolist() == [[-2.0]]  # still a valid model
    with pytest.raises(UnknownParameterError, match="model 'lag' has no parameter 'a'.*none"):
        fidelity_map(model, 20.0, [GridSpec("a", 1.0, 2.0, 2)], formula="ab2")
    with pytest.raises(UnknownParameterError, match="model 'lag' has no numeric parameter 'a'"):
        make_envelope(model, {"a": [1.0, 2.0]}, 20.0)


def test_model_declaration_errors():
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    ok = (Parameter("a", 1.0),)
    with pytest.raises(ModelError, match="non-empty name"):
        Model("", ok, lambda p: None)
    with pytest.raises(ModelError, match="optdisc.Parameter declarations, got tuple"):
        Model("m", (("a", 1.0),), lambda p: None)
    with pytest.raises(ModelError, match="declared twice: a"):
        Model("m", ok + ok, lambda p: None)
    with pytest.raises(ModelError, match="define must be a function"):
        Model("m", ok, None)
    with pytest.raises(ModelError, match="returned tuple, not optdisc.PlantEquations"):
        Model("m", ok, lambda p: (x, u))()
    with pytest.raises(ModelError, match="trim of its equations must be a TrimSpec"):
        Model("m", ok, lambda p: PlantEquations(x, u, -x + u, x, trim={"fixed": {}}))()
    def bad_check(params):
        raise KeyError("b")

    with pytest.raises(ModelError, match=r"model 'm' \(.*test_parametric\.py\): check\(params\) "
                                         "failed: KeyError"):
        Model("m", ok, lambda p: PlantEquations(x, u, -x + u, x), check=bad_check)()
    with pytest.raises(ParameterValueError, match="option .* not a number to vary"):
        load_factory("rotor")[0].parametric(("inflow",))
    with pytest.raises(UnknownParameterError, match="model 'rotor' has no parameter 'Omgea'"):
        load_factory("rotor")[0].parametric(("Omgea",))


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


@pytest.mark.parametrize("model", ["rotor", "aerosonde"])
def test_parametric_equations_equal_the_plant_at_its_values(model):
    """``Model.parametric_equations``: every numeric parameter a symbol (options not), and
    f, h evaluated at the plant's values equal the plant's at its trim and off it (1e-13 of
    the largest entry: constants rounded by CasADi instead of Python)."""
    factory, _ = load_factory(model)
    eq = factory.parametric_equations()
    plant = factory()
    numeric = [k for k, q in plant.parameters.items() if not isinstance(q.value, str)]
    assert eq.names == tuple(numeric) and eq.parameters.numel() == len(numeric)
    fn = ca.Function("eq", [eq.states, eq.inputs, eq.parameters], [eq.rhs, eq.outputs])
    p = [plant.parameters[k].value for k in numeric]
    op = plant.trim()
    for x, u in ((op.x0, op.u0), (op.x0 + 0.03, op.u0 + 0.01)):
        f, h = (np.asarray(v).ravel() for v in fn(x, u, p))
        for got, want in ((f, plant.rhs(x, u)), (h, plant.output(x, u))):
            np.testing.assert_allclose(got, want, rtol=0,
                                       atol=1e-13 * max(1.0, np.max(np.abs(want))))
    with pytest.raises(UnknownParameterError):
        factory.parametric_equations(("nope",))
