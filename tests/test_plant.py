"""The generic Plant machinery: SX and MX, exact Jacobians, trim, and malformed plants."""

import casadi as ca
import numpy as np
import pytest
from optdisc.models import rotor

from optdisc import (
    DimensionError,
    ModelError,
    ParameterValueError,
    Plant,
    TrimError,
    TrimSpec,
    resolve_parameters,
)


def _pendulum(sym):
    """A pendulum (g/l = 9, damping 0.4) built with SX or MX symbols, trimmed at 0.7 rad."""
    x = sym.sym("x", 2)
    u = sym.sym("u")
    rhs = ca.vertcat(x[1], -9.0 * ca.sin(x[0]) - 0.4 * x[1] + u)
    return Plant(states=x, inputs=u, rhs=rhs, outputs=ca.vertcat(x[0], x[0] * u),
                 name=f"pendulum-{sym.__name__}", state_names=("phi", "phi_dot"),
                 input_names=("tau",), output_names=("phi", "power"),
                 trim=TrimSpec(fixed={"phi": 0.7}, guess={"tau": 1.0}))


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_trim_and_linearization_sx_mx(sym, check_jacobians, rng):
    plant = _pendulum(sym)
    op = plant.trim()
    assert op.residual < 1e-10
    assert op.x0[0] == 0.7
    assert abs(op.x0[1]) < 1e-12
    # closed form: tau0 = 9 sin(0.7)
    assert abs(op.u0[0] - 9.0 * np.sin(0.7)) < 1e-10
    lin = plant.linearize(op)
    np.testing.assert_allclose(lin.A, [[0, 1], [-9.0 * np.cos(0.7), -0.4]], atol=1e-12)
    np.testing.assert_allclose(lin.D, [[0.0], [0.7]], atol=1e-12)
    assert lin.is_stable
    check_jacobians(plant, op.x0, op.u0)
    for _ in range(5):  # and away from the trim
        check_jacobians(plant, rng.normal(size=2), rng.normal(size=1))


def test_sx_and_mx_agree():
    a, b = _pendulum(ca.SX), _pendulum(ca.MX)
    la, lb = a.linearize(), b.linearize()
    for name in "ABCD":
        np.testing.assert_allclose(getattr(la, name), getattr(lb, name), rtol=1e-14, atol=1e-14)


def test_rotor_in_mx_matches_sx():
    """The rotor's equations() builds an MX plant too; trim and A, B agree with the SX one."""
    params = resolve_parameters(rotor.PARAMETERS, {"inflow": "coupled"})
    x = ca.MX.sym("x", 4)
    u = ca.MX.sym("theta")
    rhs, thrust = rotor.equations(x, u, params)
    mx = Plant(states=x, inputs=u, rhs=rhs, outputs=ca.vertcat(x[0], x[2]), name="rotor-mx",
               input_names=("theta",), trim=TrimSpec(guess={"theta": 0.15},
                                                    equations={"thrust": thrust}))
    sx = rotor.make_plant(inflow="coupled")
    op_mx, op_sx = mx.trim(), sx.trim()
    np.testing.assert_allclose(op_mx.x0, op_sx.x0, atol=1e-12)
    np.testing.assert_allclose(op_mx.u0, op_sx.u0, atol=1e-12)
    l_mx, l_sx = mx.linearize(op_mx), sx.linearize(op_sx)
    np.testing.assert_allclose(l_mx.A, l_sx.A, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(l_mx.B, l_sx.B, rtol=1e-12, atol=1e-9)


def test_to_statespace_keeps_names():
    ss = _pendulum(ca.SX).linearize().to_statespace()
    assert ss.nstates == 2 and ss.ninputs == 1 and ss.noutputs == 2
    assert list(ss.state_labels) == ["phi", "phi_dot"]


# -- malformed plants ---------------------------------------------------------------------------
def _xu():
    return ca.SX.sym("x", 2), ca.SX.sym("u")


def test_undeclared_symbol_rejected():
    x, u = _xu()
    k = ca.SX.sym("k")
    with pytest.raises(ModelError, match=r"neither states nor inputs \(undeclared: k\)"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -k * x[0] + u), outputs=x[0])


def test_undeclared_symbol_in_outputs_rejected():
    x, u = _xu()
    k = ca.SX.sym("k")
    with pytest.raises(ModelError, match="output"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u), outputs=k * x[0])


def test_rhs_rows_must_match_states():
    x, u = _xu()
    with pytest.raises(DimensionError, match="rhs has 3 rows but there are 2 states"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u, x[0]), outputs=x[0])


def test_matrix_rhs_rejected():
    x, u = _xu()
    with pytest.raises(DimensionError, match="column vector"):
        Plant(states=x, inputs=u, rhs=ca.repmat(x, 1, 2) + u, outputs=x[0])


def test_name_count_must_match():
    x, u = _xu()
    with pytest.raises(DimensionError, match="1 state names"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u), outputs=x[0],
              state_names=("only",))


def test_states_must_be_pure_symbols():
    x, u = _xu()
    with pytest.raises(ModelError, match="pure symbols"):
        Plant(states=2 * x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u), outputs=x[0])


def test_sx_mx_mix_rejected():
    x = ca.SX.sym("x", 2)
    u = ca.MX.sym("u")
    with pytest.raises(ModelError, match="both be SX or both be MX"):
        Plant(states=x, inputs=u, rhs=x, outputs=x[0])


def test_inputs_must_matter():
    x, u = _xu()
    with pytest.raises(ModelError, match="inputs"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0]), outputs=x[0])


def test_trim_spec_names_checked():
    x, u = _xu()
    with pytest.raises(ModelError, match="'nope'"):
        Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u), outputs=x[0],
              trim=TrimSpec(fixed={"nope": 1.0}))


def test_trim_without_equilibrium_fails_cleanly():
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    plant = Plant(states=x, inputs=u, rhs=-x**2 - 1, outputs=x + u, name="noeq")
    with pytest.raises(TrimError, match="did not converge") as exc:
        plant.trim()
    assert "noeq" in str(exc.value)
    # from a non-degenerate guess Newton wanders without converging: same error class
    with pytest.raises(TrimError, match="did not converge"):
        plant.trim(TrimSpec(fixed={"u0": 0.0}, guess={"x0": 0.3}))


def test_trim_not_square_fails():
    plant = _pendulum(ca.SX)
    with pytest.raises(TrimError, match="2 equations .* 1 free variables"):
        plant.trim(TrimSpec(fixed={"phi": 0.1, "phi_dot": 0.0}))


def test_rhs_rejects_non_finite_and_wrong_size():
    plant = _pendulum(ca.SX)
    with pytest.raises(ParameterValueError, match="not finite"):
        plant.rhs([np.nan, 0.0], [0.0])
    with pytest.raises(DimensionError, match="3 entries, expected 2"):
        plant.rhs([0.0, 0.0, 0.0], [0.0])


def test_signal_info_units_and_checks():
    from optdisc import SignalInfo

    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    kw = dict(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] - x[1] + u), outputs=x[0],
              state_names=("p", "v"), input_names=("f",), output_names=("p",))
    plant = Plant(**kw, signals={"p": SignalInfo("m", "position", -1.0, 1.0),
                                 "f": SignalInfo("N")})
    assert plant.units == {"p": "m", "f": "N"} and plant.signals["p"].max == 1.0
    assert Plant(**kw).signals == {} and Plant(**kw).units == {}
    with pytest.raises(ModelError, match="'q', which is not a state, input or output"):
        Plant(**kw, signals={"q": SignalInfo("m")})
    with pytest.raises(ModelError, match="signal 'v' has bounds min = 2.0, max = 1.0"):
        Plant(**kw, signals={"v": SignalInfo(min=2.0, max=1.0)})
    with pytest.raises(ModelError, match="must be a SignalInfo"):
        Plant(**kw, signals={"v": "m/s"})
