"""Longitudinal flight dynamics of the Aerosonde small UAV (Beard & McLain), trimmed level.

Source: R. W. Beard and T. W. McLain, *Small Unmanned Aircraft: Theory and Practice*,
Princeton University Press, 2012: Chapter 3 (equations of motion), Chapter 4 (forces and
moments), Chapter 5 (trim) and Appendix E (Aerosonde parameters). SI units: m, s, kg, N, rad.

Equations (Chapter 3 with the lateral states v = p = r = 0 and phi = psi = 0, no wind, so the
airspeed is the body velocity)::

    u'     = -q w + f_x / m
    w'     =  q u + f_z / m
    q'     =  M / J_y
    theta' =  q

    V_a = sqrt(u^2 + w^2),  alpha = atan2(w, u),  qbar = rho V_a^2 / 2
    F_lift = qbar S [C_L(alpha) + C_L_q c q / (2 V_a) + C_L_delta_e delta_e]
    F_drag = qbar S [C_D(alpha) + C_D_q c q / (2 V_a) + C_D_delta_e delta_e]
    f_x = -m g sin(theta) - F_drag cos(alpha) + F_lift sin(alpha)
          + rho S_prop C_prop [(k_motor delta_t)^2 - V_a^2] / 2     (propeller thrust)
    f_z =  m g cos(theta) - F_drag sin(alpha) - F_lift cos(alpha)
    M   = qbar S c [C_m_0 + C_m_alpha alpha + C_m_q c q / (2 V_a) + C_m_delta_e delta_e]

Lift and drag coefficients: the book's nonlinear models of Chapter 4: the blended lift

    C_L(alpha) = (1 - sigma) (C_L_0 + C_L_alpha alpha) + sigma 2 sign(alpha) sin^2(alpha) cos(alpha)
    sigma(alpha) = [1 + e^(-M (alpha - alpha0)) + e^(M (alpha + alpha0))]
                   / ([1 + e^(-M (alpha - alpha0))] [1 + e^(M (alpha + alpha0))])

and the parabolic drag C_D(alpha) = C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR), AR = b^2 /
S. The derivative of sign(alpha) is taken as 0, exact away from alpha = 0 (and the flat-plate
term has zero slope there). The blended lift is used rather than the linear C_L_0 + C_L_alpha
alpha because it is the book's model for simulation: it stays physical past stall (flat-plate
lift), so a simulator that leaves the trim far behind still runs the aircraft of the book.
Inside the documented envelope the trim angle of attack is at most 0.27 rad (Va = 20 m/s, h =
3000 m), against alpha0 = 0.4712 rad, so sigma is below 5e-5 and the trims and linearizations
are those of the linear lift model to that relative order.

Air density: the International Standard Atmosphere troposphere at geopotential altitude ``h``,
T = T0 - L h, rho = rho0 (T / T0)^(g / (L R) - 1), with T0 = 288.15 K, L = 0.0065 K/m,
rho0 = 1.225 kg/m^3, R = 287.053 J/(kg K) and g = 9.80665 m/s^2 (valid for 0 <= h <= 11000 m).
Appendix E's own rho = 1.2682 kg/m^3 is not used; it is what ISA gives at about -360 m.

Parameter values: Appendix E, Table E.2 of the 2012 printing (the 13.5 kg Aerosonde; other
versions of the table, such as the on-line supplement's 11.0 kg aircraft, are not used), as we
reproduce them from the book without a copy at hand:

=====================  ==========  ===========================================
m                      13.5 kg
J_y                    1.135 kg m^2
S, b, c                0.55 m^2, 2.8956 m, 0.18994 m
S_prop, C_prop         0.2027 m^2, 1.0
k_motor                80 m/s
e (Oswald)             0.9
C_L_0, C_L_alpha       0.28, 3.45 /rad
C_L_q, C_L_delta_e     0, -0.36 /rad
C_D_p                  0.0437
C_D_q, C_D_delta_e     0, 0
C_m_0, C_m_alpha       -0.02338, -0.38 /rad
C_m_q, C_m_delta_e     -3.6, -0.5 /rad
M, alpha0              50, 0.4712 rad
=====================  ==========  ===========================================

Where we are unsure: the mass (13.5 kg in the printed Table E.2 as we recall it; the
supplement's code uses 11.0 kg), C_D_p = 0.0437 and C_m_0 = -0.02338 (digits as we recall
them; C_D_0 = 0.03 and C_D_alpha = 0.30 of the linear drag model are not used), and C_D_delta_e
= 0 (the table may print a small non-zero value). Every value is a parameter and can be
overridden. Gravity is 9.80665 m/s^2 (the book's code uses 9.8).

Trim (Chapter 5, straight wings-level flight, flight-path angle gamma = 0): the states and both
inputs are free; the equations are x' = 0, V_a = ``Va`` and gamma = theta - alpha = 0. Over
the envelope below the trim throttle lies inside [0, 1] (a test checks it); outside it the
trim may ask for more than full throttle, which the model does not refuse.

Outputs: pitch angle theta and flight-path angle gamma = theta - alpha (both rad, so J weighs
them alike). Altitude and north position are not states: they are pure integrators of the
velocity, which would make the linearization marginally stable.

Envelope: ``Va`` 20-35 m/s at ``h`` 0-3000 m (:data:`ENVELOPE`). Every trim in it is
asymptotically stable, with a damped short period and phugoid (the scan of
``scripts/aerosonde_envelope.py`` and the tests). The short-period frequency doubles from the
slow, high corner to the fast, low one and the phugoid damping ratio changes about fivefold
(docs/models.md). The linearization is stable down to 18 m/s as well, but there the trim
angle of attack reaches 20 deg (C_L = 1.5) at 3000 m, beyond the maximum lift of a real small
UAV, which the book's lift model (no stall below alpha0 = 27 deg) does not capture; the
envelope stops at 20 m/s (trim alpha at most 15.5 deg, C_L = 1.21).

Examples
--------
>>> from optdisc import load_plant
>>> plant = load_plant("aerosonde", {"Va": 30.0, "h": 1000.0})
>>> plant.state_names, plant.linearize().is_stable
(('u', 'w', 'q', 'theta'), True)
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

__all__ = ["PARAMETERS", "SIGNALS", "ENVELOPE", "make_plant", "define", "air_density", "forces"]

PARAMETERS = (
    Parameter("Va", 25.0, "m/s", "trim airspeed"),
    Parameter("h", 0.0, "m", "trim altitude (ISA air density)"),
    Parameter("mass", 13.5, "kg", "aircraft mass (Table E.2)"),
    Parameter("Jy", 1.135, "kg*m^2", "pitch moment of inertia"),
    Parameter("S", 0.55, "m^2", "wing area"),
    Parameter("b", 2.8956, "m", "wing span"),
    Parameter("c", 0.18994, "m", "mean aerodynamic chord"),
    Parameter("S_prop", 0.2027, "m^2", "propeller disc area"),
    Parameter("C_prop", 1.0, "", "propeller thrust coefficient"),
    Parameter("k_motor", 80.0, "m/s", "motor constant: prop-wash speed at full throttle"),
    Parameter("e", 0.9, "", "Oswald efficiency factor"),
    Parameter("C_L_0", 0.28, "", "lift coefficient at zero angle of attack"),
    Parameter("C_L_alpha", 3.45, "1/rad", "lift curve slope"),
    Parameter("C_L_q", 0.0, "1/rad", "lift due to pitch rate"),
    Parameter("C_L_delta_e", -0.36, "1/rad", "lift due to elevator"),
    Parameter("C_D_p", 0.0437, "", "parasitic drag coefficient"),
    Parameter("C_D_q", 0.0, "1/rad", "drag due to pitch rate"),
    Parameter("C_D_delta_e", 0.0, "1/rad", "drag due to elevator"),
    Parameter("C_m_0", -0.02338, "", "pitching moment coefficient at zero angle of attack"),
    Parameter("C_m_alpha", -0.38, "1/rad", "pitch stiffness"),
    Parameter("C_m_q", -3.6, "1/rad", "pitch damping"),
    Parameter("C_m_delta_e", -0.5, "1/rad", "elevator control power"),
    Parameter("M_blend", 50.0, "1/rad", "transition rate of the blended lift (book's M)"),
    Parameter("alpha0", 0.4712, "rad", "stall angle of the blended lift"),
    Parameter("g", 9.80665, "m/s^2", "gravitational acceleration"),
)

#: Parameters that may be zero or negative (aerodynamic derivatives); every other numeric
#: parameter must be positive, and ``h`` lies in the ISA troposphere.
SIGNED = ("h", "C_L_0", "C_L_alpha", "C_L_q", "C_L_delta_e", "C_D_q", "C_D_delta_e", "C_m_0",
          "C_m_alpha", "C_m_q", "C_m_delta_e")

#: The documented envelope over which every trim is asymptotically stable (tests scan it).
ENVELOPE = {"Va": (20.0, 35.0), "h": (0.0, 3000.0)}

#: Units, descriptions and bounds of the signals.
SIGNALS = {
    "u": SignalInfo("m/s", "body-axis forward velocity"),
    "w": SignalInfo("m/s", "body-axis downward velocity"),
    "q": SignalInfo("rad/s", "pitch rate"),
    "theta": SignalInfo("rad", "pitch angle", -math.pi / 2, math.pi / 2),
    "delta_e": SignalInfo("rad", "elevator deflection (trailing edge down positive)"),
    "delta_t": SignalInfo("", "throttle", 0.0, 1.0),
    "gamma": SignalInfo("rad", "flight-path angle theta - alpha"),
}

_T0, _LAPSE, _RHO0, _R_AIR = 288.15, 0.0065, 1.225, 287.053  # K, K/m, kg/m^3, J/(kg K)
_H_MAX = 11000.0  # m, top of the troposphere


def air_density(h: float, g: float = 9.80665) -> float:
    """ISA troposphere air density [kg/m^3] at altitude ``h`` [m], 0 <= h <= 11000."""
    h = float(h)
    if not 0.0 <= h <= _H_MAX:
        raise ParameterValueError(
            f"aerosonde parameter h = {h:g} m is outside the ISA troposphere 0..{_H_MAX:g} m")
    return _density_expr(h, g)


def _density_expr(h, g):
    """The ISA troposphere density of :func:`air_density` for numbers or CasADi symbols
    ``h`` and ``g``, without the range check (the model's check makes it on the numbers)."""
    T = _T0 - _LAPSE * h  # K
    return _RHO0 * (T / _T0) ** (g / (_LAPSE * _R_AIR) - 1.0)


def _check(params) -> None:
    """Refuse a non-positive magnitude and an altitude outside the troposphere (``params``:
    the resolved Parameters)."""
    for name, q in params.items():
        if name not in SIGNED and q.value <= 0:
            unit = f" {q.unit}" if q.unit else ""
            raise ParameterValueError(
                f"aerosonde parameter {name} = {q.value:g}{unit} must be positive: "
                f"{q.description}")
    air_density(params["h"].value, params["g"].value)


def forces(x, u, p: dict):
    """``(f_x, f_z, M, Va, alpha)``: body forces [N], pitching moment [N*m], airspeed [m/s]
    and angle of attack [rad] for CasADi symbols ``x = (u, w, q, theta)`` and
    ``u = (delta_e, delta_t)``, with the parameter values ``p`` and ``p["rho"]``."""
    uu, ww, q, theta = x[0], x[1], x[2], x[3]
    delta_e, delta_t = u[0], u[1]
    rho, S, c = p["rho"], p["S"], p["c"]
    Va = ca.sqrt(uu**2 + ww**2)  # m/s
    alpha = ca.atan2(ww, uu)  # rad
    qbar = 0.5 * rho * Va**2  # Pa
    M, a0 = p["M_blend"], p["alpha0"]
    em, ep = ca.exp(-M * (alpha - a0)), ca.exp(M * (alpha + a0))
    sigma = (1.0 + em + ep) / ((1.0 + em) * (1.0 + ep))  # -
    CL_lin = p["C_L_0"] + p["C_L_alpha"] * alpha  # -
    CL = (1.0 - sigma) * CL_lin + sigma * 2.0 * ca.sign(alpha) * ca.sin(alpha) ** 2 * ca.cos(alpha)
    AR = p["b"] ** 2 / S  # -
    CD = p["C_D_p"] + CL_lin**2 / (math.pi * p["e"] * AR)  # -
    qc = c * q / (2.0 * Va)  # rad (non-dimensional pitch rate)
    lift = qbar * S * (CL + p["C_L_q"] * qc + p["C_L_delta_e"] * delta_e)  # N
    drag = qbar * S * (CD + p["C_D_q"] * qc + p["C_D_delta_e"] * delta_e)  # N
    thrust = 0.5 * rho * p["S_prop"] * p["C_prop"] * ((p["k_motor"] * delta_t) ** 2 - Va**2)  # N
    mg = p["mass"] * p["g"]  # N
    f_x = -mg * ca.sin(theta) - drag * ca.cos(alpha) + lift * ca.sin(alpha) + thrust
    f_z = mg * ca.cos(theta) - drag * ca.sin(alpha) - lift * ca.cos(alpha)
    moment = qbar * S * c * (p["C_m_0"] + p["C_m_alpha"] * alpha + p["C_m_q"] * qc
                             + p["C_m_delta_e"] * delta_e)  # N*m
    return f_x, f_z, moment, Va, alpha


def _ratio_or_zero(num, den):
    """``num / den``, or 0 where ``den`` is 0 (numbers or CasADi symbols alike)."""
    return ca.if_else(den != 0, num / ca.if_else(den != 0, den, 1.0), 0.0)


def define(p) -> PlantEquations:
    """The Aerosonde's longitudinal equations, trimmed level at airspeed ``Va`` and altitude
    ``h``, for the parameters ``p`` (numbers, or CasADi symbols for those a map or an envelope
    varies)."""
    p = {**p, "rho": _density_expr(p["h"], p["g"])}
    x = ca.SX.sym("x", 4)  # u [m/s], w [m/s], q [rad/s], theta [rad]
    u = ca.SX.sym("u", 2)  # delta_e [rad], delta_t [-]
    f_x, f_z, moment, Va, alpha = forces(x, u, p)
    rhs = ca.vertcat(
        -x[2] * x[1] + f_x / p["mass"],  # m/s^2
        x[2] * x[0] + f_z / p["mass"],  # m/s^2
        moment / p["Jy"],  # rad/s^2
        x[2],  # rad/s
    )
    # level-flight guess: lift = weight with the linear lift, elevator from C_m = 0
    qS = 0.5 * p["rho"] * p["Va"] ** 2 * p["S"]
    a_guess = _ratio_or_zero(p["mass"] * p["g"] / qS - p["C_L_0"], p["C_L_alpha"])
    a_guess = ca.fmin(ca.fmax(a_guess, -0.2), 0.3)
    de_guess = _ratio_or_zero(-(p["C_m_0"] + p["C_m_alpha"] * a_guess), p["C_m_delta_e"])
    trim = TrimSpec(
        guess={"u": p["Va"] * ca.cos(a_guess), "w": p["Va"] * ca.sin(a_guess),
               "theta": a_guess, "delta_e": de_guess, "delta_t": 0.4},
        equations={"airspeed": Va - p["Va"], "flight_path": x[3] - alpha},
    )
    return PlantEquations(x, u, rhs, ca.vertcat(x[3], x[3] - alpha),
                          state_names=("u", "w", "q", "theta"),
                          input_names=("delta_e", "delta_t"), output_names=("theta", "gamma"),
                          trim=trim)


def _description(values) -> str:
    rho = air_density(values["h"], values["g"])
    return (
        "Aerosonde UAV longitudinal dynamics (Beard & McLain, Small Unmanned Aircraft, 2012, "
        "Ch. 3-5, App. E; blended lift, parabolic drag, ISA air density), SI units. States "
        "u, w [m/s], q [rad/s], theta [rad]; inputs elevator delta_e [rad], throttle "
        f"delta_t [0..1]; outputs theta, gamma [rad]. Trim: level flight at Va = "
        f"{values['Va']:g} m/s, h = {values['h']:g} m (rho = {rho:.5g} kg/m^3)."
    )


#: The Aerosonde's longitudinal plant, trimmed level at airspeed ``Va`` and altitude ``h``.
make_plant = Model("aerosonde", PARAMETERS, define, check=_check, description=_description,
                   signals=SIGNALS)
