"""Optimal design of the coefficients beta (Section III) by several solvers."""

from __future__ import annotations

import importlib

from ..errors import ConfigError
from .result import DesignResult, IterationRecord

__all__ = ["SOLVERS", "design", "get_solver", "DesignResult", "IterationRecord"]

#: Explicit registry: solver name -> "module:function". Each function has the signature
#: ``solve(problem, beta0=None, **options) -> DesignResult``.
SOLVERS = {
    "paper": "optdisc.design.paper_algorithm:solve",
    "ipopt": "optdisc.design.ipopt_full:solve",
    "ipopt-reduced": "optdisc.design.ipopt_reduced:solve",
}


def get_solver(name: str):
    """The ``solve`` function of a registered solver."""
    if name not in SOLVERS:
        raise ConfigError(f"unknown solver {name!r}; known solvers: {', '.join(SOLVERS)}")
    module, _, func = SOLVERS[name].partition(":")
    return getattr(importlib.import_module(module), func)


def design(problem, solver: str = "ipopt-reduced", beta0=None, **options) -> DesignResult:
    """Minimize J over beta for ``problem`` with ``solver`` (see :data:`SOLVERS`).

    The default ``"ipopt-reduced"`` is the CLI's default too (``optdisc design``); pass
    ``solver="paper"`` for the paper's algorithm.
    """
    return get_solver(solver)(problem, beta0=beta0, **options)
