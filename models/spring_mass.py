"""Linear spring-mass-damper: the README's minimal model (omega_n = 4 rad/s, damping ratio 0.2)."""

import casadi as ca

from optdisc import Model, PlantEquations

__all__ = ["PARAMETERS", "define", "make_plant"]
PARAMETERS = ()


def define(p) -> PlantEquations:
    """x'' = -16 x - 1.6 x' + 16 u; no parameters (``p`` is empty)."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * u)
    return PlantEquations(states=x, inputs=u, rhs=rhs, outputs=x[0])


make_plant = Model("spring_mass", PARAMETERS, define,
                   description="x'' = -16 x - 1.6 x' + 16 u (dimensionless; unit DC gain)")
