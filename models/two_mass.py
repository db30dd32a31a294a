"""Two-mass elastic drive: motor and load inertias on a compliant shaft, two torque inputs."""

from __future__ import annotations

import casadi as ca

from optdisc import Model, Parameter, PlantEquations, TrimSpec

__all__ = ["PARAMETERS", "define", "make_plant"]

# Equations: the standard two-inertia model of an elastic drive (e.g. Schroeder, "Elektrische
# Antriebe - Regelung von Antriebssystemen", Springer; Szabat and Orlowska-Kowalska, IEEE Trans.
# Ind. Electron. 54(3), 2007), with the closed current (torque) loop of the inverter replaced by
# a first-order lag, as is usual in drive design, viscous friction to ground on both masses
# (which makes the linearization asymptotically stable) and a smooth Coulomb friction on the
# load:
#     tau_i T_m'   = T_cmd - T_m
#     J_m omega_m' = T_m - T_s - b_m omega_m
#     twist'       = omega_m - omega_l
#     J_l omega_l' = T_s - b_l omega_l - F_c tanh(omega_l / omega_c) - T_L
#     T_s          = k_s twist + d_s (omega_m - omega_l)
# Values: illustrative numbers of the order of a laboratory test bench with a ~1 kW motor,
# chosen by us (not from a specific publication).
PARAMETERS = (
    Parameter("J_m", 0.005, "kg*m^2", "motor inertia"),
    Parameter("J_l", 0.01, "kg*m^2", "load inertia"),
    Parameter("k_s", 50.0, "N*m/rad", "shaft torsional stiffness"),
    Parameter("d_s", 0.01, "N*m*s/rad", "shaft internal damping"),
    Parameter("b_m", 0.002, "N*m*s/rad", "motor viscous friction to ground"),
    Parameter("b_l", 0.004, "N*m*s/rad", "load viscous friction to ground"),
    Parameter("F_c", 0.2, "N*m", "load Coulomb friction torque"),
    Parameter("omega_c", 1.0, "rad/s", "speed scale of the smoothed (tanh) Coulomb friction"),
    Parameter("tau_i", 0.001, "s", "time constant of the closed torque (current) loop"),
    Parameter("omega_trim", 100.0, "rad/s", "load speed at the trim"),
    Parameter("T_L_trim", 1.0, "N*m", "load (brake) torque at the trim"),
)


def define(p) -> PlantEquations:
    """Two-mass drive; trim: load speed and load torque fixed, torque command free."""
    x = ca.SX.sym("x", 4)  # T_m [N*m], omega_m [rad/s], twist [rad], omega_l [rad/s]
    u = ca.SX.sym("u", 2)  # T_cmd [N*m], T_L [N*m]
    T_m, omega_m, twist, omega_l = x[0], x[1], x[2], x[3]
    T_cmd, T_L = u[0], u[1]
    T_s = p["k_s"] * twist + p["d_s"] * (omega_m - omega_l)  # shaft torque [N*m]
    friction_l = p["b_l"] * omega_l + p["F_c"] * ca.tanh(omega_l / p["omega_c"])  # [N*m]
    rhs = ca.vertcat(
        (T_cmd - T_m) / p["tau_i"],  # N*m/s
        (T_m - T_s - p["b_m"] * omega_m) / p["J_m"],  # rad/s^2
        omega_m - omega_l,  # rad/s
        (T_s - friction_l - T_L) / p["J_l"],  # rad/s^2
    )
    return PlantEquations(
        states=x,
        inputs=u,
        rhs=rhs,
        outputs=ca.vertcat(omega_m, omega_l),
        state_names=("T_m", "omega_m", "twist", "omega_l"),
        input_names=("T_cmd", "T_L"),
        output_names=("omega_m", "omega_l"),
        trim=TrimSpec(
            fixed={"omega_l": p["omega_trim"], "T_L": p["T_L_trim"]},
            guess={"omega_m": p["omega_trim"], "T_m": p["T_L_trim"], "T_cmd": p["T_L_trim"]},
        ),
    )


make_plant = Model(
    "two_mass", PARAMETERS, define,
    description=(
        "Two-mass elastic drive (motor and load inertia, compliant shaft, viscous friction to "
        "ground, smooth Coulomb friction on the load, torque loop as a first-order lag); SI "
        "units; inputs torque command T_cmd and load/brake torque T_L [N*m]; outputs motor and "
        "load speed [rad/s]; illustrative values. Trim at omega_l = omega_trim, T_L = T_L_trim."
    ),
)
