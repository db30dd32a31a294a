"""Optimal design of the coefficients beta (Section III) by several solvers."""

from __future__ import annotations

import importlib
import numbers

import numpy as np

from ..errors import ConfigError, NothingToOptimiseError, ParameterValueError
from ..problem import check_problem
from ..threads import blas_threads
from .checks import check_option_values
from .result import DesignResult, IterationRecord

__all__ = ["SOLVERS", "DEFAULT_SOLVER", "design", "get_solver", "DesignResult",
           "IterationRecord"]

#: Explicit registry: solver name -> "module:function". Each function has the signature
#: ``solve(problem, beta0=None, **options) -> DesignResult``.
SOLVERS = {
    "paper": "optdisc.design.paper_algorithm:solve",
    "ipopt": "optdisc.design.ipopt_full:solve",
    "ipopt-reduced": "optdisc.design.ipopt_reduced:solve",
    "newton": "optdisc.design.newton:solve",
}


#: The solver of :func:`design` and ``optdisc design`` when none is named: Newton's method with
#: the exact Hessian, handing over to reduced-space IPOPT where it cannot go on (the same
#: answers, without IPOPT's per-iteration cost where Newton's method suffices; see
#: :mod:`optdisc.design.newton`).
DEFAULT_SOLVER = "newton"


def get_solver(name: str):
    """The ``solve`` function of a registered solver."""
    if name not in SOLVERS:
        raise ConfigError(f"unknown solver {name!r}; known solvers: {', '.join(SOLVERS)}")
    module, _, func = SOLVERS[name].partition(":")
    return getattr(importlib.import_module(module), func)


def design(problem, solver: str = DEFAULT_SOLVER, beta0=None, **options) -> DesignResult:
    """Minimize J over beta for ``problem`` with ``solver`` (see :data:`SOLVERS`).

    The default, :data:`DEFAULT_SOLVER` (``"newton"``), is the CLI's default too (``optdisc
    design``); pass ``solver="ipopt-reduced"`` for IPOPT throughout, ``solver="paper"`` for
    the paper's algorithm.

    Raises
    ------
    ConfigError
        ``problem`` is not a :class:`optdisc.problem.DesignProblem` or ``solver`` is unknown.
    ParameterValueError
        ``max_iter`` is not a non-negative integer.
    NothingToOptimiseError
        When J is identically zero: no excitation (``Z = 0``, e.g. ``alpha = 0`` with no noise)
        or no error weight (``M = 0``).
    """
    check_problem(problem)
    solve = get_solver(solver)
    check_option_values(options)
    max_iter = options.get("max_iter")
    if max_iter is not None and (isinstance(max_iter, bool) or not isinstance(
            max_iter, numbers.Integral) or max_iter < 0):
        raise ParameterValueError(
            f"max_iter must be a non-negative integer (iterations), got {max_iter!r}")
    if problem.n_params == 0:
        raise NothingToOptimiseError(
            f"nothing to optimise: the {problem.family.name} family has no free coefficient "
            f"(order {problem.family.order} of {problem.steps} steps leaves "
            f"AB{problem.steps} only); evaluate it instead")
    if not np.any(problem.Z) and not problem.const:
        raise NothingToOptimiseError(
            f"nothing to optimise: J is identically zero at fs = {problem.fs:g} Hz because "
            f"nothing excites the error (alpha = {problem.env.alpha:g} weights the transient "
            "part, and the input, prefilter and discretization noises are all zero); raise "
            "alpha or give a noise intensity"
        )
    if not np.any(problem.M):
        raise NothingToOptimiseError(
            "nothing to optimise: the error weight M is zero (the plant has no output)"
        )
    with blas_threads(problem.size):  # the whole design: see optdisc.threads
        return solve(problem, beta0=beta0, **options)
