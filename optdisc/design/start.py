"""A stable starting beta for a design (Step 1 of the paper's algorithm).

Search, in this order (the first stable point wins):

1. The classical members of the problem's formula family
   (:meth:`~optdisc.families.base.FormulaFamily.start_candidates`: AB2, Euler, the AB2/Euler
   midpoint for two steps; Euler for one step) and, for a free full-structure family, the
   exact (ZOH) discretization of the linearized plant (:func:`exact_candidates`); among the
   stable ones the one with the lowest J.
2. The family's scalar members (:meth:`~optdisc.families.base.FormulaFamily.scalar_candidates`:
   ``beta = c`` on every state) over ``c`` in ``SCALAR_GRID``; the stable one with the lowest
   J.
3. Nelder-Mead on the spectral radius of ``Phi_bar(beta)`` from each classical member; it
   stops as soon as a stable point is met (the spectral radius is not smooth, but Nelder-Mead
   needs no derivatives).

The search takes any :class:`~optdisc.design.objective.Objective`: for a weighted sum over
several problems (an envelope) a candidate must be stable at every problem and is scored by
the weighted sum of J; where no classical or scalar member is, each problem's own start is a
candidate too (before the Nelder-Mead search on the largest spectral radius over them).

If none is stable, :class:`~optdisc.errors.NoStableStartError` names the frame rate and the
smallest spectral radius seen. (That is a failed search, not a proof that no stable beta
exists; at very low frame rates for the rotor none does.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import NoStableStartError, NumericalAccuracyError, UnstableDesignError
from ..fidelity import is_stable
from ..problem.augmented import DesignProblem
from .objective import Objective, as_objective

__all__ = ["StartPoint", "stable_start", "resolve_start", "labelled_start", "exact_candidates",
           "SCALAR_GRID"]

#: Scalar members tried in step 2 of the search.
SCALAR_GRID = tuple(np.round(np.arange(0.05, 2.501, 0.05), 10))


@dataclass(frozen=True)
class StartPoint:
    """A stable starting point and how it was found."""

    beta: np.ndarray
    J: float
    spectral_radius: float
    source: str
    lyapunov_solves: int


class _Found(Exception):
    def __init__(self, beta):
        self.beta = beta


def exact_candidates(problem: DesignProblem) -> list[tuple[str, np.ndarray]]:
    """The ZOH equivalent as a member of a free full-structure family.

    With ``B_0 = phi_1(A dt) = (e^{A dt} - I) (A dt)^-1`` (from the block exponential of
    ``[[A, I], [0, 0]] dt``) and ``B_j = 0`` for ``j >= 1`` the formula
    ``x_hat_{k+1} = x_hat_k + dt B_0 (A x_hat_k + B u_k)`` is ``e^{A dt} x_hat_k + Gamma u_k``,
    the exact discretization of the linearized plant for the sampled input: stable at every
    frame rate, so a start where no classical member is (the free full family contains it;
    no other family does).
    """
    fam = problem.family
    if fam.structure != "full" or fam.order != 0:
        return []
    A = problem.plant.A
    n, dt = A.shape[0], problem.dt
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = A * dt
    block[:n, n:] = np.eye(n)
    B = np.zeros((fam.steps, n, n))
    B[0] = sla.expm(block)[:n, n:]  # int_0^1 e^{A dt s} ds = phi_1(A dt)
    return [("ZOH equivalent (B0 = phi1(A dt), B_j = 0 for j >= 1)",
             fam.parameters_from_coefficients(B, n))]


def _rho(objective: Objective, b) -> float:
    """The spectral radius of ``Phi_bar(b)`` from its blocks
    (:func:`~optdisc.fidelity.block_radii`; the largest over an objective's problems)."""
    return objective.radii(b)[0]


def _cost(objective: Objective, b) -> float:
    """The objective at ``b``; ``inf`` where a J fails the accuracy guard at a problem of a
    sum (a candidate there is no start)."""
    if len(objective.problems) == 1:
        return objective.cost(b)
    try:
        return objective.cost(b)
    except NumericalAccuracyError:
        return float("inf")


def stable_start(problem: DesignProblem | Objective, *, max_nm_evals: int = 4000) -> StartPoint:
    """Find a stable beta for ``problem`` (see the module docstring for the search).

    Raises
    ------
    NoStableStartError
        When no stable point is found.
    """
    objective = as_objective(problem)
    family = objective.problems[0].family
    n = objective.problems[0].n  # the candidates are built for n states
    solves = 0
    best_rho = np.inf
    classical = [(f"classical member {name}", b) for name, b in family.start_candidates(n)]
    for p in objective.problems:
        classical += exact_candidates(p)
    candidates = []
    several = len(objective.problems) > 1

    def consider(items):
        nonlocal best_rho, solves
        for name, b in items:
            r = _rho(objective, b)
            best_rho = min(best_rho, r)
            if is_stable(r):
                J = _cost(objective, b)
                solves += len(objective.problems)
                if np.isfinite(J) or not several:
                    candidates.append((J, b, r, name))

    consider(classical)
    if not candidates:
        consider(family.scalar_candidates(n, SCALAR_GRID))
    if not candidates and several:
        own = []
        for label, p in zip(objective.labels, objective.problems):
            try:
                own.append((f"the start of {label}", stable_start(p).beta))
            except NoStableStartError as exc:
                raise NoStableStartError(f"no stable coefficient set found at operating "
                                         f"point {label} ({exc})") from exc
        consider(own)
        classical = own + classical
    if candidates:
        J, b, r, src = min(candidates, key=lambda t: t[0])
        return StartPoint(b, float(J), float(r), src, solves)

    def obj(x):
        nonlocal best_rho
        r = _rho(objective, x)
        best_rho = min(best_rho, r)
        if is_stable(r) and (not several or np.isfinite(_cost(objective, x))):
            raise _Found(np.array(x, dtype=float))
        return r

    for name, b0 in classical:
        try:
            import scipy.optimize as sopt  # here, not at the top: 0.16 s of start-up
            sopt.minimize(obj, b0, method="Nelder-Mead",
                          options={"maxfev": max_nm_evals, "xatol": 1e-10, "fatol": 1e-14,
                                   "initial_simplex": None})
        except _Found as found:
            b = found.beta
            return StartPoint(b, objective.cost(b), _rho(objective, b),
                              f"Nelder-Mead on the spectral radius from {name}",
                              solves + len(objective.problems))
    where = f" common to all {len(objective.problems)} operating points" if several else ""
    raise NoStableStartError(
        f"no stable {objective.steps}-step formula{where} found at fs = {objective.fs:g} Hz: "
        f"classical "
        f"members, scalar members beta in [{SCALAR_GRID[0]:g}, {SCALAR_GRID[-1]:g}] and a "
        f"Nelder-Mead search on the spectral radius all failed; the smallest spectral radius "
        f"found is {best_rho:.8g} (a stable design needs < 1). Try a higher frame rate."
    )


def labelled_start(problem: DesignProblem | Objective, beta, source: str) -> StartPoint:
    """``beta`` as a start described by ``source`` (e.g. a search's "random start 2"), to pass
    as a solver's ``beta0``.

    Raises
    ------
    UnstableDesignError
        ``beta`` is unstable.
    """
    objective = as_objective(problem)
    b = objective.check_beta(beta)
    r = _rho(objective, b)
    if not is_stable(r):
        raise UnstableDesignError(
            f"the start {source} beta = {b.tolist()} is unstable at fs = {objective.fs:g} Hz "
            f"(spectral radius {r:.6g} >= 1)")
    return StartPoint(b, objective.cost(b), r, source, len(objective.problems))


def resolve_start(problem: DesignProblem | Objective, beta0=None, *,
                  auto_start: bool = False) -> StartPoint:
    """The starting point of a design: ``beta0`` if given and stable, else the automatic
    stable start (when ``beta0`` is None, or when ``auto_start`` is true).

    ``beta0`` may be a :class:`StartPoint` found before (a solver handing a design over to
    another, a search naming its starts): it is taken as it is, with its own ``source``, so
    the result says where the start came from rather than "given beta0"; its
    ``lyapunov_solves`` are the ones still to count.

    Raises
    ------
    UnstableDesignError
        ``beta0`` is unstable and ``auto_start`` is false (the message gives its spectral
        radius).
    NoStableStartError
        The automatic search fails.
    """
    objective = as_objective(problem)
    if beta0 is None:
        return stable_start(objective)
    if isinstance(beta0, StartPoint):
        return StartPoint(objective.check_beta(beta0.beta), beta0.J, beta0.spectral_radius,
                          beta0.source, beta0.lyapunov_solves)
    b = objective.check_beta(beta0)
    r = _rho(objective, b)
    if is_stable(r):
        return StartPoint(b, objective.cost(b), r, "given beta0", len(objective.problems))
    if auto_start:
        return stable_start(objective)
    where = ""
    if len(objective.problems) > 1:
        bad = next(label for label, p in zip(objective.labels, objective.problems)
                   if not is_stable(_rho(as_objective(p), b)))
        where = f" at operating point {bad}"
    raise UnstableDesignError(
        f"starting beta0 = {b.tolist()} is unstable{where} at fs = {objective.fs:g} Hz "
        f"(spectral radius {r:.6g} >= 1); give a stable beta0, or none (or ask for the "
        f"automatic stable start) to search for one"
    )
