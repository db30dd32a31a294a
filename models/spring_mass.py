"""Linear spring-mass-damper: the README's minimal model (omega_n = 4 rad/s, damping ratio 0.2)."""

import casadi as ca

from optdisc import Plant, resolve_parameters

__all__ = ["PARAMETERS", "make_plant"]
PARAMETERS = ()


def make_plant(**overrides) -> Plant:
    resolve_parameters(PARAMETERS, overrides)  # no parameters: rejects any override by name
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * u)
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="spring_mass",
                 description="x'' = -16 x - 1.6 x' + 16 u (dimensionless; unit DC gain)")
