"""Optimal design of the coefficients beta (Section III) by several solvers."""

from __future__ import annotations

import numpy as np

from ..errors import NothingToOptimiseError
from ..numerics.threads import blas_threads
from ..problem.augmented import check_problem
from .checks import warn_lemma
from .registry import (
    DEFAULT_SOLVER,
    PAPER_SOLVER,
    SOLVERS,
    SolverSpec,
    get_solver,
    parse_options,
)
from .result import DesignResult, IterationRecord

__all__ = ["SOLVERS", "DEFAULT_SOLVER", "PAPER_SOLVER", "SolverSpec", "design", "get_solver",
           "parse_options", "DesignResult", "IterationRecord"]


def design(problem, solver: str = DEFAULT_SOLVER, beta0=None, **options) -> DesignResult:
    """Minimize J over beta for ``problem`` with ``solver`` (see :data:`SOLVERS`).

    The default, :data:`DEFAULT_SOLVER` (``"ipopt-reduced"``, IPOPT in the reduced space), is
    the default of ``optdisc design`` and of studies too; ``solver="newton"`` is the fast
    alternative (Newton's method, handing hard cases to ipopt-reduced), ``solver="paper"`` the
    paper's algorithm. ``options`` are the fields of the solver's options class
    (:attr:`SolverSpec.options`), checked by :func:`parse_options` before anything runs.

    Raises
    ------
    ConfigError
        ``problem`` is not a :class:`optdisc.problem.augmented.DesignProblem` or ``solver`` is
        unknown.
    SolverOptionError
        An option the solver does not know, or a value of the wrong type or out of range
        (e.g. ``max_iter`` not an integer >= 1).
    NothingToOptimiseError
        When J is identically zero: no excitation (``Z = 0``, e.g. ``alpha = 0`` with no noise)
        or no error weight (``M = 0``).
    """
    check_problem(problem)
    spec = get_solver(solver)
    opts = parse_options(solver, options)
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
    with blas_threads(problem.size):  # the whole design: see optdisc.numerics.threads
        result = spec.solve(problem, beta0, opts)
    if spec.lemma_checks:
        warn_lemma(result)
    return result
