"""The bundled models: trim residuals, exact Jacobians, closed-form trims, rotor modes."""

import math

import numpy as np
import pytest
from optdisc.models import pendulum, rotor, spring_mass, two_mass

from optdisc import Model, ParameterValueError, UnknownParameterError, known_models, load_plant

MODELS = ["rotor", "pendulum", "two_mass", "spring_mass"]


def test_bundled_models_are_known():
    assert set(MODELS) <= set(known_models())


@pytest.mark.parametrize("name", MODELS)
def test_trim_residual_and_stability(name):
    plant = load_plant(name)
    op = plant.trim()
    assert op.residual < 1e-10
    # the residual reported is the one of the plant's own rhs
    assert np.max(np.abs(plant.rhs(op.x0, op.u0))) < 1e-10
    lin = plant.linearize(op)
    assert lin.is_stable, lin.eigenvalues


@pytest.mark.parametrize("name", MODELS)
def test_jacobians_match_central_differences(name, check_jacobians, rng):
    plant = load_plant(name)
    op = plant.trim()
    check_jacobians(plant, op.x0, op.u0)
    for _ in range(3):  # away from the trim too (small seeded perturbations)
        x = op.x0 + 0.05 * rng.normal(size=plant.n) * np.maximum(1.0, np.abs(op.x0))
        u = op.u0 + 0.05 * rng.normal(size=plant.m) * np.maximum(1.0, np.abs(op.u0))
        check_jacobians(plant, x, u)


@pytest.mark.parametrize("module", [rotor, pendulum, two_mass, spring_mass])
def test_model_contract(module):
    assert isinstance(module.PARAMETERS, tuple)
    assert "make_plant" in module.__all__ and "PARAMETERS" in module.__all__
    summary = module.__doc__.strip().splitlines()[0]
    assert summary.endswith(".") and len(summary) <= 100  # one-line summary first
    # one definition: the factory is a Model of the module's parameters and define()
    assert isinstance(module.make_plant, Model)
    assert module.make_plant.parameters == module.PARAMETERS
    assert "define" in module.__all__
    plant = module.make_plant()
    assert plant.description
    assert set(plant.parameters) == {p.name for p in module.PARAMETERS}
    with pytest.raises(UnknownParameterError, match="no_such_parameter"):
        module.make_plant(no_such_parameter=1.0)


# -- rotor --------------------------------------------------------------------------------------
@pytest.mark.parametrize("inflow", ["frozen", "coupled"])
def test_rotor_trim_equals_closed_forms(inflow):
    cf = rotor.closed_form_trim()
    op = rotor.make_plant(inflow=inflow).trim()
    assert op.residual < 1e-10
    assert abs(op.u0[0] - cf["theta0"]) < 1e-10
    np.testing.assert_allclose(op.x0, [cf["beta0"], 0.0, cf["zeta0"], 0.0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(op.y0, [cf["beta0"], cf["zeta0"]], rtol=0, atol=1e-10)


def test_rotor_closed_forms_satisfy_eq71():
    cf = rotor.closed_form_trim()
    a, sigma = 5.73, 0.0821
    # C_T0 = W / (rho pi R^4 Omega^2) and both halves of Eq. (71)
    assert abs(cf["C_T0"] - 16400.0 / (0.00238 * math.pi * 26.83**4 * 27.0**2)) < 1e-15
    assert abs(cf["lam0"] + math.sqrt(cf["C_T0"] / 2)) < 1e-15
    assert abs(a * sigma * (cf["theta0"] / 3 + cf["lam0"] / 2) / 2 - cf["C_T0"]) < 1e-15
    # the paper's check numbers
    assert cf["C_T0"] == pytest.approx(0.0058, abs=5e-5)
    assert cf["lam0"] == pytest.approx(-0.0539, abs=5e-5)
    assert cf["theta0"] == pytest.approx(0.155, abs=5e-4)


def test_rotor_trim_follows_overrides(rng):
    """Random (seeded) parameter sets: the generic trim reproduces the closed forms."""
    for _ in range(4):
        over = {
            "W": 16400.0 * rng.uniform(0.7, 1.2),
            "Omega": 27.0 * rng.uniform(0.9, 1.1),
            "e": 1.25 * rng.uniform(0.6, 1.5),
            "gamma": 8.194 * rng.uniform(0.8, 1.2),
            "inflow": str(rng.choice(["frozen", "coupled"])),
        }
        cf = rotor.closed_form_trim(**over)
        op = rotor.make_plant(**over).trim()
        assert op.residual < 1e-10
        assert abs(op.u0[0] - cf["theta0"]) < 1e-10
        assert abs(op.x0[0] - cf["beta0"]) < 1e-10
        assert abs(op.x0[2] - cf["zeta0"]) < 1e-10


def test_rotor_lock_number_note():
    """Table 1's gamma = 8.194 is the default; rho a c R^4 / I_B with table values is ~8.11."""
    p = {q.name: q.value for q in rotor.PARAMETERS}
    assert p["gamma"] == 8.194
    assert p["rho"] * p["a"] * p["c"] * p["R"] ** 4 / p["I_B"] == pytest.approx(8.11, abs=0.005)
    assert p["b"] * p["c"] / (math.pi * p["R"]) == pytest.approx(p["sigma"], abs=5e-5)


def _modes(lin):
    """Split the rotor eigenvalues into (flap pair, lag pair) by their eigenvectors."""
    ev, V = np.linalg.eig(lin.A)
    flap, lag = [], []
    for k in range(4):
        v = V[:, k]
        (flap if abs(v[0]) > abs(v[2]) else lag).append(ev[k])
    return np.array(flap), np.array(lag)


@pytest.mark.parametrize("inflow", ["frozen", "coupled"])
def test_rotor_modes(inflow):
    plant = rotor.make_plant(inflow=inflow)
    lin = plant.linearize()
    assert lin.is_stable
    flap, lag = _modes(lin)
    assert flap.size == 2 and lag.size == 2
    assert np.all(np.abs(flap.imag) > 0) and np.all(np.abs(lag.imag) > 0)  # oscillatory pairs
    Omega, ebar, gamma = 27.0, 1.25 / 26.83, 8.194
    # flap ~ Omega sqrt(1 + 3 ebar/2), damped by the aerodynamics: Re ~ -gamma Omega / 16
    assert np.abs(flap) == pytest.approx(Omega * math.sqrt(1 + 1.5 * ebar), rel=0.02)
    assert flap.real == pytest.approx(-gamma * Omega / 16, rel=0.02)
    # lag ~ Omega sqrt(3 ebar/2): much slower, lightly damped
    assert np.abs(lag) == pytest.approx(Omega * math.sqrt(1.5 * ebar), rel=0.02)
    assert np.max(np.abs(lag)) < 0.5 * np.min(np.abs(flap))
    assert np.all(-lag.real / np.abs(lag) < 0.2)


def test_rotor_inflow_options_same_trim_same_A_different_B():
    fr = rotor.make_plant(inflow="frozen")
    co = rotor.make_plant(inflow="coupled")
    lf, lc = fr.linearize(), co.linearize()
    np.testing.assert_allclose(lf.x0, lc.x0, atol=1e-12)
    np.testing.assert_allclose(lf.u0, lc.u0, atol=1e-12)
    np.testing.assert_allclose(lf.A, lc.A, rtol=1e-12, atol=1e-9)
    assert np.max(np.abs(lf.B - lc.B)) > 1.0
    # B from the implicit derivative of Eq. (71): 2 lam dlam = a sigma (1/3 + dlam/2)/4
    cf = rotor.closed_form_trim()
    lam, theta, beta = cf["lam0"], cf["theta0"], cf["beta0"]
    s = 5.73 * 0.0821
    dlam = (s / 12) / (2 * lam - s / 8)
    g8 = 8.194 * 27.0**2 / 8
    assert lf.B[1, 0] == pytest.approx(g8, rel=1e-12)
    assert lc.B[1, 0] == pytest.approx(g8 * (1 + 4 * dlam / 3), rel=1e-10)
    assert lf.B[3, 0] == pytest.approx(g8 * 4 * lam / 3, rel=1e-12)
    assert lc.B[3, 0] == pytest.approx(
        g8 * (4 * (lam + theta * dlam) / 3 + 4 * lam * dlam), rel=1e-10
    )
    assert beta > 0  # coning up at hover


def test_rotor_bad_option_and_values():
    with pytest.raises(ParameterValueError, match="'dynamic' is not one of frozen, coupled"):
        rotor.make_plant(inflow="dynamic")
    with pytest.raises(ParameterValueError, match="Omega"):
        rotor.make_plant(Omega="fast")
    with pytest.raises(ParameterValueError, match="not finite"):
        rotor.make_plant(Omega=float("inf"))
    with pytest.raises(UnknownParameterError, match="did you mean 'Omega'"):
        rotor.make_plant(omega=27.0)


# -- the other models ---------------------------------------------------------------------------
def test_pendulum_trim_closed_form():
    for deg in (30.0, -50.0, 80.0):
        plant = pendulum.make_plant(phi_trim=deg, m=2.0, l=0.5)
        op = plant.trim()
        phi0 = math.radians(deg)
        assert op.x0[0] == pytest.approx(phi0, abs=1e-15)
        assert abs(op.x0[1]) < 1e-12
        assert op.u0[0] == pytest.approx(2.0 * 9.81 * 0.5 * math.sin(phi0), rel=1e-12)
        lin = plant.linearize(op)
        assert lin.A[1, 0] == pytest.approx(-9.81 / 0.5 * math.cos(phi0), rel=1e-12)
        assert lin.is_stable


def test_pendulum_default_is_nonzero_angle():
    op = pendulum.make_plant().trim()
    assert op.x0[0] == pytest.approx(math.pi / 6, abs=1e-15)
    assert op.free == ("phi_dot", "tau")


def test_two_mass_trim_closed_form():
    p = {q.name: q.value for q in two_mass.PARAMETERS}
    plant = two_mass.make_plant()
    assert (plant.n, plant.m, plant.p) == (4, 2, 2)
    op = plant.trim()
    w = p["omega_trim"]
    T_s = p["b_l"] * w + p["F_c"] * math.tanh(w / p["omega_c"]) + p["T_L_trim"]
    expect_x = [T_s + p["b_m"] * w, w, T_s / p["k_s"], w]
    np.testing.assert_allclose(op.x0, expect_x, rtol=1e-12)
    np.testing.assert_allclose(op.u0, [T_s + p["b_m"] * w, p["T_L_trim"]], rtol=1e-12)
    lin = plant.linearize(op)
    assert lin.B.shape == (4, 2) and np.all(np.abs(lin.B).sum(axis=0) > 0)  # both inputs act
    # shaft resonance near sqrt(k_s (1/J_m + 1/J_l)), torque lag at -1/tau_i
    ev = lin.eigenvalues
    res = np.max(np.abs(ev.imag))
    assert res == pytest.approx(math.sqrt(p["k_s"] * (1 / p["J_m"] + 1 / p["J_l"])), rel=0.01)
    assert np.min(ev.real) == pytest.approx(-1 / p["tau_i"], rel=1e-6)


def test_spring_mass_is_the_readme_example():
    lin = spring_mass.make_plant().linearize()
    np.testing.assert_array_equal(lin.A, [[0, 1], [-16, -1.6]])
    np.testing.assert_array_equal(lin.B, [[0], [16]])
    np.testing.assert_array_equal(lin.C, [[1, 0]])
    np.testing.assert_allclose(np.abs(lin.eigenvalues), [4, 4], rtol=1e-12)
