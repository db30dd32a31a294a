"""The Aerosonde model: Jacobians, trim, the ISA density, an independent trim, the envelope."""

import math

import numpy as np
import pytest
import scipy.optimize
from optdisc.models import aerosonde

from optdisc import ParameterValueError, TrimError, load_plant

VA_GRID = np.linspace(*aerosonde.ENVELOPE["Va"], 7)
H_GRID = np.linspace(*aerosonde.ENVELOPE["h"], 4)


def test_jacobians_match_central_differences(check_jacobians, rng):
    plant = aerosonde.make_plant(Va=22.0, h=1500.0)
    op = plant.trim()
    check_jacobians(plant, op.x0, op.u0)
    for _ in range(3):  # away from the trim (q, theta, w, throttle perturbed)
        x = op.x0 + np.array([1.0, 1.0, 0.2, 0.1]) * rng.normal(size=4)
        u = op.u0 + np.array([0.05, 0.1]) * rng.normal(size=2)
        check_jacobians(plant, x, u)


@pytest.mark.parametrize("va,h", [(20.0, 0.0), (35.0, 3000.0), (25.0, 1000.0)])
def test_trim_is_level_flight_at_the_requested_speed(va, h):
    plant = aerosonde.make_plant(Va=va, h=h)
    op = plant.trim()
    assert op.residual < 1e-10
    assert np.max(np.abs(plant.rhs(op.x0, op.u0))) < 1e-10
    u, w, q, theta = op.x0
    assert math.hypot(u, w) == pytest.approx(va, rel=1e-12)
    assert q == pytest.approx(0.0, abs=1e-12)
    assert theta == pytest.approx(math.atan2(w, u), abs=1e-12)  # gamma = 0
    assert op.y0[1] == pytest.approx(0.0, abs=1e-12)  # the gamma output
    assert 0.0 < op.u0[1] < 1.0  # a throttle the motor can give


@pytest.mark.parametrize("h,rho", [(0.0, 1.2250), (1000.0, 1.1117), (2000.0, 1.0066),
                                   (3000.0, 0.9093)])
def test_isa_density_matches_the_standard_table(h, rho):
    # Standard-atmosphere table values (4 digits, by geometric altitude); the model's h is
    # geopotential, 1.4 m lower at 3000 m, which moves rho by 1.4e-4: tolerance 5e-5 + that
    assert aerosonde.air_density(h) == pytest.approx(rho, abs=2e-4)


def _independent_trim(va, h):
    """Level trim from the wind-axis balance, written again in numpy and solved by scipy:
    thrust cos(alpha) = drag, lift + thrust sin(alpha) = weight, C_m = 0."""
    p = {q.name: q.value for q in aerosonde.PARAMETERS}
    rho = 1.225 * (1 - 0.0065 * h / 288.15) ** (9.80665 / (0.0065 * 287.053) - 1)
    qS = 0.5 * rho * va**2 * p["S"]
    AR = p["b"] ** 2 / p["S"]

    def residual(z):
        alpha, de, dt = z
        em = math.exp(-p["M_blend"] * (alpha - p["alpha0"]))
        ep = math.exp(p["M_blend"] * (alpha + p["alpha0"]))
        sig = (1 + em + ep) / ((1 + em) * (1 + ep))
        cl_lin = p["C_L_0"] + p["C_L_alpha"] * alpha
        cl = (1 - sig) * cl_lin + sig * 2 * np.sign(alpha) * math.sin(alpha) ** 2 * math.cos(alpha)
        lift = qS * (cl + p["C_L_delta_e"] * de)
        drag = qS * (p["C_D_p"] + cl_lin**2 / (math.pi * p["e"] * AR))
        thrust = 0.5 * rho * p["S_prop"] * p["C_prop"] * ((p["k_motor"] * dt) ** 2 - va**2)
        cm = p["C_m_0"] + p["C_m_alpha"] * alpha + p["C_m_delta_e"] * de
        weight = p["mass"] * p["g"]
        return [(thrust * math.cos(alpha) - drag) / weight,
                (lift + thrust * math.sin(alpha) - weight) / weight, cm]

    z, info, ier, msg = scipy.optimize.fsolve(residual, [0.05, -0.1, 0.4], full_output=True,
                                              xtol=1e-13)
    assert ier == 1, msg
    return z, lift_drag_thrust(p, rho, va, z)


def lift_drag_thrust(p, rho, va, z):
    alpha, de, dt = z
    qS = 0.5 * rho * va**2 * p["S"]
    return {"lift": qS * (p["C_L_0"] + p["C_L_alpha"] * alpha + p["C_L_delta_e"] * de),
            "thrust": 0.5 * rho * p["S_prop"] * ((p["k_motor"] * dt) ** 2 - va**2)}


@pytest.mark.parametrize("va,h", [(25.0, 0.0), (20.0, 3000.0), (35.0, 1500.0)])
def test_trim_agrees_with_an_independent_wind_axis_trim(va, h):
    op = aerosonde.make_plant(Va=va, h=h).trim()
    (alpha, de, dt), forces = _independent_trim(va, h)
    assert math.atan2(op.x0[1], op.x0[0]) == pytest.approx(alpha, abs=1e-9)
    assert op.u0[0] == pytest.approx(de, abs=1e-9)
    assert op.u0[1] == pytest.approx(dt, abs=1e-9)
    # physical sense: the wing carries nearly all of the weight, thrust is positive
    weight = 13.5 * 9.80665
    assert 0.9 * weight < forces["lift"] <= weight
    assert forces["thrust"] > 0


def test_envelope_grid_is_stable_and_its_modes_change_strongly():
    sp, ph = [], []
    for va in VA_GRID:
        for h in H_GRID:
            lin = aerosonde.make_plant(Va=va, h=h).linearize()
            ev = lin.eigenvalues
            assert np.all(ev.real < -0.05), (va, h, ev)  # stable with a margin
            upper = sorted((s for s in ev if s.imag > 0), key=abs, reverse=True)
            assert len(upper) == 2, (va, h, ev)  # short period and phugoid, both oscillatory
            sp.append(upper[0])
            ph.append(upper[1])
    sp_w = np.abs(sp)
    ph_z = -np.real(ph) / np.abs(ph)
    assert sp_w.max() / sp_w.min() > 1.8  # the short period doubles across the envelope
    assert ph_z.max() / ph_z.min() > 4.0  # the phugoid damping changes about fivefold


def test_bad_parameters():
    with pytest.raises(ParameterValueError, match="h = 12000"):
        aerosonde.make_plant(h=12000.0)
    with pytest.raises(ParameterValueError, match="Va = -5"):
        aerosonde.make_plant(Va=-5.0)
    with pytest.raises(TrimError):  # below the envelope Newton finds no level trim
        aerosonde.make_plant(Va=14.0).trim()


def test_deep_stall_trim_is_unstable():
    # at 12 m/s the only level trim Newton finds is a deep-stall one (alpha ~ 73 deg) on the
    # flat-plate branch of the blended lift, with an unstable oscillatory mode
    plant = aerosonde.make_plant(Va=12.0)
    op = plant.trim()
    assert math.degrees(math.atan2(op.x0[1], op.x0[0])) > 60.0
    assert not plant.linearize(op).is_stable


def test_loads_by_name_with_units():
    plant = load_plant("aerosonde", {"Va": "30"})
    assert plant.state_names == ("u", "w", "q", "theta")
    assert plant.units["delta_e"] == "rad" and plant.units["gamma"] == "rad"
    assert plant.signals["delta_t"].max == 1.0


def test_model_contract():
    from optdisc import UnknownParameterError, known_models

    assert "aerosonde" in known_models()
    assert isinstance(aerosonde.PARAMETERS, tuple)
    summary = aerosonde.__doc__.strip().splitlines()[0]
    assert summary.endswith(".") and len(summary) <= 100
    plant = aerosonde.make_plant()
    assert set(plant.parameters) == {p.name for p in aerosonde.PARAMETERS}
    with pytest.raises(UnknownParameterError, match="did you mean 'Va'"):
        aerosonde.make_plant(Vaa=20.0)


def test_module_example():
    import doctest

    assert doctest.testmod(aerosonde, raise_on_error=False).failed == 0
