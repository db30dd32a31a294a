"""Flap-lag dynamics of a rigid articulated helicopter blade in hover (paper Eqs. 69-73, Table 1).

Source: Section IV and Table 1 of "Optimal Open Multistep Discretization Formulas for Real-Time
Simulation" (generic rotor patterned on the UH-60; the equations are adapted there from its
Ref. 12 with a viscous lag damper added). Units are the paper's: lb, ft, slug, s, rad.

Reading of the damaged transcription of Eqs. (69)-(70) (reading 7 of docs/paper.md), decided
by derivation::

    flap:  beta'' = -Omega^2 (1 + 3 ebar/2) beta - 2 beta zeta' Omega
                    + gamma Omega^2/8 [theta + 4 lam/3 - beta'/Omega
                                       + (2 theta + 4 lam/3) zeta'/Omega]
    lag:   zeta'' = -(3 ebar/2) Omega^2 zeta + 2 beta beta' Omega
                    + gamma Omega^2/8 [-(theta + 8 lam/3) beta'/Omega
                                       - (2 xi/a - 4 lam theta/3) zeta'/Omega
                                       - xi/a + 4 lam theta/3 + 2 lam^2]
                    - B_D zeta' / I_B

with ebar = e/R. Reasons:

* Eqs. (72)-(73) must be the equilibria of (69)-(70). The printed lag stiffness
  "3 ebar Omega^2 zeta'/2" would give no lag equilibrium at all (zeta would not appear), so it
  acts on zeta; then (73), zeta0 = gamma [...] / (12 ebar), is reproduced only if the steady
  drag/induced-power terms "-xi/a + 4 lam theta/3 + 2 lam^2" sit *inside* the gamma Omega^2/8
  bracket (8 * 3/2 = 12).
* "- B_D zeta'/I_B" is *outside* the bracket: B_D/I_B has units 1/s, so B_D zeta'/I_B is already
  an angular acceleration, whereas everything in the bracket is dimensionless.
* The Coriolis terms +2 beta zeta' Omega (flap left-hand side) and -2 beta beta' Omega (lag
  left-hand side) are kept as printed: linearized they couple beta' and zeta' skew-symmetrically
  (gyroscopic, no work done).
* Eq. (73) prints "-zeta/a"; it is "-xi/a" (xi: blade profile drag coefficient), as in (70).
  Alternative readings (lag stiffness on zeta', B_D inside the bracket) were rejected because
  they contradict (73) or the units.

Inflow, Eq. (71): lam = -sqrt(C_T/2), C_T = T/(rho pi R^4 Omega^2) = a sigma (theta/3 + lam/2)/2.
Trim: thrust = weight, C_T0 = W/(rho pi R^4 Omega^2), lam0 = -sqrt(C_T0/2) and theta0 from
C_T0 = a sigma (theta0/3 + lam0/2)/2. The paper leaves open (reading 10 of docs/paper.md)
whether lam is held at lam0 when the rotor is linearized; the option ``inflow`` selects:

* ``"coupled"`` (default): lam = lam(theta) from (71), the negative root of
  lam^2 = a sigma (theta/3 + lam/2)/4, i.e.
  lam(theta) = a sigma/16 - sqrt((a sigma/16)^2 + a sigma theta/12). Quasi-steady inflow: the
  thrust responds to pitch through Eq. (71). Of the readings compared by ``optdisc reproduce``
  (its readings table) this one gives optimized coefficients closest to the published ones.
* ``"frozen"``: lam = lam0, a constant computed from the parameters.

Both give the same trim; they differ only in the input matrix B (lam depends on theta alone, not
on the states, so A at the trim is the same).

The parameters are physical magnitudes: every one must be positive except the lag damper
``B_D`` and the profile drag ``xi``, which may be zero; ``make_plant`` refuses others with a
:class:`optdisc.ParameterValueError` naming the parameter (a zero rotor speed or radius leaves
the thrust coefficient undefined, a negative weight has no hover trim).

Lock number: Table 1 gives gamma = 8.194 and defines it as rho a c R^4 / I_B, but with the table's
rho, a, c, R and I_B that formula gives about 8.11. The table's 8.194 is the default and gamma
is an independent parameter (so are sigma = b c/(pi R) = 0.0821, consistent with the table, and
therefore ``b`` and ``c`` only document the rotor; they do not enter the equations).
"""

from __future__ import annotations

import math

import casadi as ca

from optdisc import (
    Model,
    Parameter,
    ParameterValueError,
    PlantEquations,
    SignalInfo,
    TrimSpec,
)

__all__ = ["PARAMETERS", "SIGNALS", "make_plant", "define", "closed_form_trim", "equations",
           "inflow_ratio"]

PARAMETERS = (
    Parameter("W", 16400.0, "lb", "vehicle weight (thrust at trim)"),
    Parameter("R", 26.83, "ft", "main rotor radius"),
    Parameter("c", 1.73, "ft", "blade chord (documents sigma, gamma; not in the equations)"),
    Parameter("Omega", 27.0, "rad/s", "rotor angular rate"),
    Parameter("I_B", 1507.4, "slug*ft^2", "blade flapping moment of inertia"),
    Parameter("B_D", 1500.0, "slug*ft^2/s", "viscous lag damper coefficient"),
    Parameter("b", 4.0, "", "number of blades (documents sigma; not in the equations)"),
    Parameter("a", 5.73, "1/rad", "blade lift curve slope"),
    Parameter("gamma", 8.194, "", "Lock number rho a c R^4/I_B (table value; formula gives 8.11)"),
    Parameter("sigma", 0.0821, "", "rotor solidity b c/(pi R)"),
    Parameter("xi", 0.00936, "", "blade profile drag coefficient"),
    Parameter("e", 1.25, "ft", "flap (and lag) hinge offset; ebar = e/R"),
    Parameter("rho", 0.00238, "slug/ft^3", "sea-level air density"),
    Parameter("inflow", "coupled", "", "induced inflow lam: coupled to theta (Eq. 71) or frozen "
              "at lam0", choices=("frozen", "coupled")),
)
#: Parameters that may be zero (every other numeric parameter must be positive).
NON_NEGATIVE = ("B_D", "xi")

#: Units and descriptions of the signals; the blade angles are bounded by +-90 degrees, beyond
#: which the small-angle blade model has no meaning.
SIGNALS = {
    "beta": SignalInfo("rad", "flap angle of the blade", -math.pi / 2, math.pi / 2),
    "beta_dot": SignalInfo("rad/s", "flap rate"),
    "zeta": SignalInfo("rad", "lag angle of the blade", -math.pi / 2, math.pi / 2),
    "zeta_dot": SignalInfo("rad/s", "lag rate"),
    "theta": SignalInfo("rad", "blade pitch (collective)"),
}


def _values(params) -> dict:
    """Parameter values by name from Parameters, numbers or CasADi symbols."""
    return {k: q.value if isinstance(q, Parameter) else q for k, q in params.items()}


def _check(params) -> None:
    """Refuse a magnitude of the wrong sign (``params``: the resolved Parameters)."""
    for name, q in params.items():
        if q.choices is not None:
            continue
        if q.value < 0 or (q.value == 0 and name not in NON_NEGATIVE):
            need = "non-negative" if name in NON_NEGATIVE else "positive"
            unit = f" {q.unit}" if q.unit else ""
            raise ParameterValueError(
                f"rotor parameter {name} = {q.value:g}{unit} must be {need}: {q.description}"
            )


def closed_form_trim(**overrides) -> dict:
    """Hover trim from the closed forms, Eqs. (71)-(73), with thrust equal to weight.

    Returns a dict with ``C_T0``, ``lam0``, ``theta0`` (rad), ``beta0`` (rad, Eq. 72) and
    ``zeta0`` (rad, Eq. 73 with ``-xi/a``).
    """
    p = _values(make_plant.resolve(overrides))
    ebar = p["e"] / p["R"]
    C_T0 = p["W"] / (p["rho"] * math.pi * p["R"] ** 4 * p["Omega"] ** 2)  # -
    lam0 = -math.sqrt(C_T0 / 2.0)  # -
    theta0 = 3.0 * (2.0 * C_T0 / (p["a"] * p["sigma"]) - lam0 / 2.0)  # rad
    beta0 = p["gamma"] / (8.0 * (1.0 + 1.5 * ebar)) * (theta0 + 4.0 * lam0 / 3.0)  # rad
    zeta0 = (
        p["gamma"]
        * (-p["xi"] / p["a"] + 4.0 * lam0 * theta0 / 3.0 + 2.0 * lam0**2)
        / (12.0 * ebar)
    )  # rad
    return {"C_T0": C_T0, "lam0": lam0, "theta0": theta0, "beta0": beta0, "zeta0": zeta0}


def inflow_ratio(theta, params):
    """Induced inflow ratio lam as used in the rhs: lam0 (frozen) or lam(theta) (coupled)."""
    p = _values(params)
    if p["inflow"] == "frozen":  # Eq. (71) at the trim: lam0 = -sqrt(C_T0/2)
        C_T0 = p["W"] / (p["rho"] * math.pi * p["R"] ** 4 * p["Omega"] ** 2)
        return -ca.sqrt(C_T0 / 2.0)
    s = p["a"] * p["sigma"]  # -
    return s / 16.0 - ca.sqrt((s / 16.0) ** 2 + s * theta / 12.0)


def equations(x, u, params):
    """``(rhs, thrust)``: Eqs. (69)-(70) as a first-order system and the trim residual
    C_T(theta, lam) - C_T0, for symbols ``x = (beta, beta_dot, zeta, zeta_dot)`` and
    ``u = (theta,)`` of any CasADi type (SX or MX); ``params`` maps each name to a
    Parameter, a number or (numeric parameters) a CasADi SX symbol."""
    p = _values(params)
    beta, beta_dot, zeta, zeta_dot = x[0], x[1], x[2], x[3]  # rad, rad/s, rad, rad/s
    theta = u[0]  # rad
    Om = p["Omega"]  # rad/s
    ebar = p["e"] / p["R"]  # -
    g8 = p["gamma"] * Om**2 / 8.0  # rad/s^2
    lam = inflow_ratio(theta, params)  # -
    xi_a = p["xi"] / p["a"]  # -
    beta_ddot = (
        -(Om**2) * (1.0 + 1.5 * ebar) * beta
        - 2.0 * beta * zeta_dot * Om
        + g8 * (theta + 4.0 * lam / 3.0 - beta_dot / Om
                + (2.0 * theta + 4.0 * lam / 3.0) * zeta_dot / Om)
    )  # rad/s^2
    zeta_ddot = (
        -1.5 * ebar * Om**2 * zeta
        + 2.0 * beta * beta_dot * Om
        + g8 * (-(theta + 8.0 * lam / 3.0) * beta_dot / Om
                - (2.0 * xi_a - 4.0 * lam * theta / 3.0) * zeta_dot / Om
                - xi_a + 4.0 * lam * theta / 3.0 + 2.0 * lam**2)
        - p["B_D"] * zeta_dot / p["I_B"]
    )  # rad/s^2
    rhs = ca.vertcat(beta_dot, beta_ddot, zeta_dot, zeta_ddot)
    C_T0 = p["W"] / (p["rho"] * math.pi * p["R"] ** 4 * Om**2)  # -
    thrust = p["a"] * p["sigma"] * (theta / 3.0 + lam / 2.0) / 2.0 - C_T0  # -
    return rhs, thrust


def define(p) -> PlantEquations:
    """The rotor's equations for the parameters ``p``: the Table 1 values (numbers, or CasADi
    symbols for those a map or an envelope varies) and ``inflow``."""
    x = ca.SX.sym("x", 4)  # beta [rad], beta_dot [rad/s], zeta [rad], zeta_dot [rad/s]
    u = ca.SX.sym("theta")  # blade pitch [rad]
    rhs, thrust = equations(x, u, p)
    return PlantEquations(
        states=x,
        inputs=u,
        rhs=rhs,
        outputs=ca.vertcat(x[0], x[2]),
        state_names=("beta", "beta_dot", "zeta", "zeta_dot"),
        input_names=("theta",),
        output_names=("beta", "zeta"),
        trim=TrimSpec(
            guess={"theta": 0.15, "beta": 0.05, "zeta": -0.1},
            equations={"thrust": thrust},
        ),
    )


def _description(values) -> str:
    return ("Rigid articulated blade, flap and lag in hover, Eqs. (69)-(71) of the paper with the "
            "Table 1 parameters (UH-60-like; lb, ft, slug, s, rad). States beta, zeta [rad] and "
            f"rates [rad/s]; input blade pitch theta [rad]; inflow {values['inflow']}. "
            "Trim: thrust = weight.")


#: The rotor plant; every Table 1 parameter and ``inflow`` can be overridden.
make_plant = Model("rotor", PARAMETERS, define, check=_check, description=_description,
                   signals=SIGNALS)
