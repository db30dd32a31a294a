"""Damped pendulum driven by a torque at its pivot, trimmed at a non-zero angle."""

from __future__ import annotations

import math

import casadi as ca

from optdisc import Model, Parameter, PlantEquations, TrimSpec

__all__ = ["PARAMETERS", "define", "make_plant"]

# Equation: the pendulum with viscous friction and an applied torque of Khalil, "Nonlinear
# Systems", 3rd ed. (2002), Sec. 1.2.1, written for a point mass on a massless rod:
#     m l^2 phi'' = -m g l sin(phi) - k l^2 phi' + tau
# Values: textbook-style illustrative numbers (1 kg, 1 m, standard gravity), chosen by us.
PARAMETERS = (
    Parameter("m", 1.0, "kg", "bob mass"),
    Parameter("l", 1.0, "m", "rod length"),
    Parameter("g", 9.81, "m/s^2", "gravitational acceleration"),
    Parameter("k", 0.5, "kg/s", "viscous friction coefficient (force per bob speed)"),
    Parameter("phi_trim", 30.0, "deg", "angle from the downward vertical at the trim"),
)


def define(p) -> PlantEquations:
    """Pendulum; trim: angle fixed at ``phi_trim``, rate and torque free (the rate comes out 0)."""
    x = ca.SX.sym("x", 2)  # phi [rad], phi_dot [rad/s]
    tau = ca.SX.sym("tau")  # pivot torque [N*m]
    ml2 = p["m"] * p["l"] ** 2  # kg*m^2
    phi_ddot = (
        -p["m"] * p["g"] * p["l"] * ca.sin(x[0]) - p["k"] * p["l"] ** 2 * x[1] + tau
    ) / ml2  # rad/s^2
    return PlantEquations(
        states=x,
        inputs=tau,
        rhs=ca.vertcat(x[1], phi_ddot),
        outputs=x[0],
        state_names=("phi", "phi_dot"),
        input_names=("tau",),
        output_names=("phi",),
        trim=TrimSpec(
            # phi_dot = 0 follows from dphi/dt = 0; degrees to radians as math.radians does
            fixed={"phi": p["phi_trim"] * (math.pi / 180.0)},
            guess={"tau": p["m"] * p["g"] * p["l"] * 0.5},
        ),
    )


make_plant = Model(
    "pendulum", PARAMETERS, define,
    description=(
        "Damped pendulum m l^2 phi'' = -m g l sin(phi) - k l^2 phi' + tau (Khalil, Nonlinear "
        "Systems, 3rd ed., Sec. 1.2.1); SI units, angle phi [rad] from the downward vertical, "
        "torque tau [N*m]; illustrative values. Trim at phi = phi_trim with tau free."
    ),
)
