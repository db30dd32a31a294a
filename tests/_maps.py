"""A synthetic fidelity map (no model, no solves) for the plotting tests."""

import numpy as np


def synthetic_map(n1, n2):
    from optdisc.analysis.fidelity_map import FidelityMap, GridAxis
    from optdisc.problem.environment import Environment

    x, y = np.linspace(0.0, 1.0, n1), np.linspace(0.0, 1.0, n2)
    X, Y = np.meshgrid(x, y, indexing="ij")
    rs = 0.9 + 0.2 * X + 0.05 * np.sin(6.0 * Y)
    status = np.where(rs < 1.0, "ok", "unstable").astype(object)
    status[(X < 0.1) & (Y < 0.1)] = "trim_failed"
    J = np.where(status == "ok", np.exp(5.0 * X), np.nan)
    rs = np.where(status == "trim_failed", np.nan, rs)
    return FidelityMap("synthetic", 30.0, 2, "ab2", np.ones(2), ("a", "b"),
                       (GridAxis("p", x, "m"), GridAxis("q", y, "s")), J, rs.copy(), rs, J,
                       status, np.full(status.shape, "", dtype=object), Environment(),
                       ("rad", "rad"), marks=({"p": 0.2, "q": 0.5},))
