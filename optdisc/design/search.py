"""A design that searches beyond one start: classical members, the optimum of the next
smaller nested family, the diagonal optimum inside a full structure, neighbouring rates'
optima and seeded random starts; it reports how many distinct minima it saw (converged runs)
and how many runs did not converge.

Families with several coefficients per state have several local minima, far apart in J. The
search runs the solver from, in this order:

1. every stable classical member of the family
   (:meth:`~optdisc.families.base.FormulaFamily.start_candidates`) and, for a free full-structure
   family, the ZOH equivalent (:func:`~optdisc.design.start.exact_candidates`);
2. the optimum of the nested family with one step fewer at the same order and structure
   (:meth:`~optdisc.families.base.FormulaFamily.nested_family`, found by this search recursively),
   embedded with ``B_{s-1} = 0``, so a larger nested family never returns a worse J;
3. for a full structure, the optimum of the diagonal family of the same steps and order,
   embedded as diagonal matrices;
4. ``previous``: coefficients of the same family from neighbouring frame rates
   (continuation);
5. ``starts`` seeded random starts around the best answer so far (Gaussian, ``spread``
   relative to ``1 + |beta|``; unstable draws are skipped and count against the budget).

The budget is stated in solver runs: at most ``len(members) + 2 + len(previous) + starts``
at this level, plus the nested searches (with ``starts // 2`` random starts each).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import OptdiscError
from ..fidelity import is_stable, spectral_radius
from ..problem.augmented import DesignProblem, make_problem
from .result import DesignResult
from .start import exact_candidates, labelled_start

__all__ = ["SearchResult", "search", "embed", "MINIMA_RTOL", "MAX_STARTS", "check_search_options"]

#: Two answers are the same minimum when their J agree to this relative tolerance (the
#: solvers' agreement is 1e-6).
MINIMA_RTOL = 1e-6


@dataclass(frozen=True)
class SearchResult:
    """The best design of a search and what the search saw.

    ``best`` is the stable answer of lowest J (converged or not: its own ``converged`` says
    which), ``minima`` the distinct J values of the converged answers (ascending), ``runs``
    the solver runs made at this level, ``failed`` the runs that raised (an accuracy or
    stability error), ``unconverged`` the stable answers not converged (stopped by the
    iteration limit, or beyond the design margin: their J is no minimum), ``sources`` the
    start of each run, in order.
    """

    best: DesignResult
    minima: tuple[float, ...]
    runs: int
    failed: int
    sources: tuple[str, ...]
    unconverged: int = 0

    @property
    def distinct_minima(self) -> int:
        return len(self.minima)


def embed(source_family, beta, target_family, n: int) -> np.ndarray:
    """The parameters of ``target_family`` for the formula ``beta`` of ``source_family``:
    zero weights for the steps the source has not got, diagonal weights as diagonal
    matrices. Raises when the formula is not a member of the target."""
    B = np.asarray(source_family.coefficients(beta, n), dtype=float)
    if target_family.structure == "full" and B.ndim == 2:
        B = np.array([np.diag(r) for r in B])
    pad = target_family.steps - B.shape[0]
    if pad > 0:
        B = np.concatenate([B, np.zeros((pad, *B.shape[1:]))])
    return target_family.parameters_from_coefficients(B, n)


def _problem_for(problem: DesignProblem, family) -> DesignProblem:
    pl = problem.plant
    return make_problem((pl.A, pl.B, pl.C, pl.D), problem.fs, family, problem.env)


#: Most random starts a search takes: each is a whole design, so more is a typing error
#: (``--starts 1e12`` would run for years), not a wish.
MAX_STARTS = 10_000


def check_search_options(starts, seed, spread=0.05) -> None:
    """Refuse search options that cannot be meant, naming the value (one rule for the API and
    the CLI): ``starts`` an integer in [0, :data:`MAX_STARTS`], ``seed`` a non-negative
    integer (numpy's generators take no negative seeds), ``spread`` finite and positive."""
    from ..errors import ParameterValueError

    for name, value, top in (("starts", starts, MAX_STARTS), ("seed", seed, None)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ParameterValueError(f"{name} must be an integer, got {value!r}")
        if value < 0 or (top is not None and value > top):
            rng = f"in [0, {top}]" if top is not None else "non-negative"
            raise ParameterValueError(f"{name} must be {rng}, got {value}")
    if (isinstance(spread, bool) or not isinstance(spread, (int, float, np.floating))
            or not np.isfinite(spread) or spread <= 0):
        raise ParameterValueError(f"spread must be a finite positive number, got {spread!r}")


def search(problem: DesignProblem, solver: str | None = None, *, starts: int = 4,
           seed: int = 0, previous=(), spread: float = 0.05, nested: bool = True,
           **options) -> SearchResult:
    """Design ``problem`` from several starts (module docstring) and return the best.

    Parameters
    ----------
    problem : DesignProblem
    solver : str, optional
        A registered solver (:data:`optdisc.design.SOLVERS`); default
        :data:`optdisc.design.DEFAULT_SOLVER`.
    starts : int
        Seeded random starts after the deterministic ones.
    seed : int
        Seed of the random starts.
    previous : sequence of array_like
        Coefficients of this family from neighbouring rates.
    spread : float
        Relative size of the random perturbations.
    nested : bool
        Also start from the nested and diagonal families' optima.
    **options
        Passed to the solver.

    Raises
    ------
    OptdiscError
        When no start gives a design (the last error is raised).
    """
    from . import DEFAULT_SOLVER, design

    check_search_options(starts, seed, spread)
    solver = DEFAULT_SOLVER if solver is None else solver
    fam, n = problem.family, problem.n
    cands: list[tuple[str, np.ndarray]] = []

    def add(label, b):
        b = np.asarray(b, dtype=float)
        if b.size == problem.n_params and is_stable(spectral_radius(problem.phibar(b))):
            cands.append((label, b))

    for name, b in fam.start_candidates(n):
        add(f"classical member {name}", b)
    for name, b in exact_candidates(problem):
        add(name, b)
    if nested:
        for label, other in (("nested", fam.nested_family()),
                             ("diagonal", fam.diagonal_family())):
            if other is None or other is fam or not _has_free(other, n):
                continue
            try:
                sub = search(_problem_for(problem, other), solver, starts=starts // 2,
                             seed=seed + 1, spread=spread, nested=True, **options)
                add(f"{label} family {other.name} optimum", embed(other, sub.best.beta, fam, n))
            except OptdiscError:
                pass
    for j, b in enumerate(previous):
        add(f"neighbouring rate {j}", b)
    results, sources, failed = [], [], 0
    last_error = None

    def run(label, b):
        nonlocal failed, last_error
        sources.append(label)
        try:
            start = None if b is None else labelled_start(problem, b, label)
            results.append(design(problem, solver, beta0=start, **options))
        except OptdiscError as exc:
            failed += 1
            last_error = exc

    if not cands:  # no classical member stable: the automatic stable start
        run("automatic stable start", None)
    for label, b in cands:
        run(label, b)
    rng = np.random.default_rng(seed)
    for k in range(int(starts)):
        if not results:
            break
        center = min(results, key=lambda r: r.J).beta
        b = center + spread * (1.0 + np.abs(center)) * rng.normal(size=center.size)
        if is_stable(spectral_radius(problem.phibar(b))):
            run(f"random start {k} (seed {seed})", b)
    good = [r for r in results if r.stable and np.isfinite(r.J)]
    if not good:
        if last_error is not None:
            raise last_error
        from ..errors import NoStableStartError
        raise NoStableStartError(f"no stable start for the {fam.name} family at fs = "
                                 f"{problem.fs:g} Hz")
    good.sort(key=lambda r: r.J)
    minima: list[float] = []
    for r in good:
        if r.converged and (not minima
                            or abs(r.J - minima[-1]) > MINIMA_RTOL * max(abs(r.J), 1e-300)):
            minima.append(float(r.J))
    return SearchResult(good[0], tuple(minima), len(sources), failed, tuple(sources),
                        sum(not r.converged for r in good))


def _has_free(family, n: int) -> bool:
    return len(family.parameter_names([f"x{i}" for i in range(n)])) > 0
