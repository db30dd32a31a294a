"""A design that searches beyond one start: classical members, the optima of the smaller
families nested in this one (one step fewer, diagonal inside a full structure), neighbouring
rates' optima and seeded random starts; it reports how many distinct
minima it saw (converged runs), how many runs did not converge and how many starts it stopped
because they could not win.

Families with several coefficients per state have several local minima, far apart in J. The
search starts the solver from:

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

Starts 1-4 are screened by J before any optimisation: they run in ascending order of J at
the start (each distinct beta once), so the first run starts where J is lowest. Once a run
has given a converged stable answer (the incumbent), every further start is a probe first
(:class:`StartRunner`): the solver runs :data:`PROBE_ITER` iterations from it. A probe that
converges within them is a run like any other. A probe whose J is then within
:data:`SAME_BASIN_RTOL` above the incumbent's, and not below it, is on its way to the
incumbent's minimum and cannot beat it by more than that: it is stopped (counted in
``pruned``). Every other probe (below the incumbent, or still far above it: perhaps on its way
to another minimum) is run to its end from the same start (the probe is the beginning of that
run). On the rotor the probes stopped are runs that end at the incumbent's minimum; the free
families' runs on the design margin cost hundreds of iterations each to get there. The
nested searches of one search are made once each (the nested family's diagonal family and
the diagonal family's nested family are one).

Where the best answer lies on the design margin (the free families' minima on the rotor), the
reduced-space IPOPT ends its run there at a certified KKT point with Newton steps on the
active margin (:func:`~optdisc.design.ipopt_reduced.margin_newton`), so its runs from
different starts agree on J to its rounding. An answer on the margin that did not end so
(another solver's) gets the same steps from the search, at most :data:`POLISH_ITER`, each
kept only where it lowers J within the margin (:func:`polish_on_margin`).

The budget is stated in solver runs: at most ``len(members) + 2 + len(previous) + starts``
at this level, plus the nested searches (with ``starts // 2`` random starts each).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import OptdiscError
from ..fidelity import is_stable, spectral_radius
from ..problem.augmented import DesignProblem, make_problem
from .checks import design_margin, finish, margin_note
from .ipopt_reduced import (
    MARGIN_NEWTON,
    MARGIN_NEWTON_ITER,
    RADIUS_ATOL,
    margin_newton,
    near_margin,
)
from .result import DesignResult, Phase
from .start import StartPoint, exact_candidates, labelled_start

__all__ = ["SearchResult", "search", "embed", "MINIMA_RTOL", "MAX_STARTS", "check_search_options",
           "StartRunner", "PROBE_ITER", "SAME_BASIN_RTOL", "screened", "polish_on_margin",
           "POLISH_ITER", "RADIUS_ATOL"]

#: Two answers are the same minimum when their J agree to this relative tolerance (the
#: solvers' agreement is 1e-6).
MINIMA_RTOL = 1e-6

#: Iterations of a probe (:class:`StartRunner`): every start after the first answer runs
#: this many before it is run to its end or stopped. On the rotor's free two-step family at
#: 25 Hz the runs that end at the incumbent's minimum take 120 to 230 iterations, and are
#: within 1e-4 of its J after 30.
PROBE_ITER = 30

#: A probe whose J lies between the incumbent's and this much (relative) above it is on its
#: way to the incumbent's minimum: it is stopped, so a stopped start can hide a minimum at
#: most this much below the incumbent's J. The rotor's probes that end at the incumbent's
#: minimum are within 2e-5 of its J after :data:`PROBE_ITER` iterations.
SAME_BASIN_RTOL = 1e-4

#: Most Newton steps of :func:`polish_on_margin` (the margin Newton's, one setting).
POLISH_ITER = MARGIN_NEWTON_ITER


@dataclass(frozen=True)
class SearchResult:
    """The best design of a search and what the search saw.

    ``best`` is the stable answer of lowest J (converged or not: its own ``converged`` says
    which), ``minima`` the distinct J values of the converged answers (ascending), ``runs``
    the solver runs made at this level (probes included), ``failed`` the runs that raised (an
    accuracy or stability error), ``unconverged`` the stable answers not converged (stopped by
    the iteration limit, or beyond the design margin: their J is no minimum), ``pruned`` the
    probes stopped on their way to the incumbent's minimum (module docstring), ``sources`` the
    start of each run, in order.
    """

    best: DesignResult
    minima: tuple[float, ...]
    runs: int
    failed: int
    sources: tuple[str, ...]
    unconverged: int = 0
    pruned: int = 0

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


class StartRunner:
    """Runs a design from one start after another and keeps the answers, probing every start
    once an incumbent (a converged stable answer) is known (module docstring).

    Parameters
    ----------
    problem : DesignProblem
    solver : str
        A registered solver.
    probe_iter : int
        Iterations of a probe (:data:`PROBE_ITER`; 0 runs every start to its end).
    **options
        Passed to the solver (a ``max_iter`` below ``probe_iter`` makes every run a whole
        one).

    Attributes
    ----------
    results : list of DesignResult
        The answers of the whole runs and of the probes that converged, in order.
    sources : list of str
        The start of each run, in order.
    failed, pruned : int
        Runs that raised; probes stopped on their way to the incumbent's minimum.
    last_error : OptdiscError or None
        The error of the last run that raised.
    """

    def __init__(self, problem: DesignProblem, solver: str, *, probe_iter: int = PROBE_ITER,
                 **options):
        self.problem, self.solver, self.options = problem, solver, options
        limit = options.get("max_iter")
        self.probe_iter = probe_iter if limit is None or limit > probe_iter else 0
        self.results: list[DesignResult] = []
        self.sources: list[str] = []
        self.failed = self.pruned = 0
        self.last_error = None

    @property
    def incumbent(self) -> DesignResult | None:
        """The converged stable answer of lowest J so far (``None`` before the first): the J a
        probe must beat (an answer stopped by the iteration limit is no minimum to beat)."""
        good = [r for r in self.results if r.converged and r.stable and np.isfinite(r.J)]
        return min(good, key=lambda r: r.J) if good else None

    @property
    def best(self) -> DesignResult | None:
        """The stable answer of lowest J so far, converged or not (``None`` before the
        first): the centre of the random starts."""
        good = [r for r in self.results if r.stable and np.isfinite(r.J)]
        return min(good, key=lambda r: r.J) if good else None

    def _design(self, start, **extra):
        from . import design

        return design(self.problem, self.solver, beta0=start, **{**self.options, **extra})

    def run(self, label: str, start) -> None:
        """Design from ``start`` (a :class:`~optdisc.design.start.StartPoint`, a beta, or
        ``None`` for the automatic stable start), probing it first when an incumbent is
        known."""
        self.sources.append(label)
        try:
            if start is not None and not isinstance(start, StartPoint):
                start = labelled_start(self.problem, start, label)
            best = self.incumbent
            if best is not None and self.probe_iter:
                probe = self._design(start, max_iter=self.probe_iter)
                if probe.converged:
                    self.results.append(probe)
                    return
                if probe.stable and (best.J * (1.0 - MINIMA_RTOL) <= probe.J
                                     <= best.J * (1.0 + SAME_BASIN_RTOL)):
                    self.pruned += 1  # on its way to the incumbent's minimum
                    return
            self.results.append(self._design(start))
        except OptdiscError as exc:
            self.failed += 1
            self.last_error = exc


def screened(problem: DesignProblem, candidates) -> list[StartPoint]:
    """The stable ``(label, beta)`` candidates as starts in ascending order of J at them (the
    order of ``candidates`` among equal J), each distinct beta once."""
    points: list[StartPoint] = []
    for label, b in candidates:
        b = np.asarray(b, dtype=float)
        if b.size != problem.n_params or any(np.array_equal(b, q.beta) for q in points):
            continue
        if not is_stable(spectral_radius(problem.phibar(b))):
            continue
        try:
            points.append(labelled_start(problem, b, label))
        except OptdiscError:
            continue
    return sorted(points, key=lambda q: q.J)


def polish_on_margin(problem: DesignProblem, result: DesignResult,
                     margin: float | None = None) -> DesignResult:
    """``result`` moved by Newton steps on the active design margin
    (:func:`~optdisc.design.ipopt_reduced.margin_newton`: the equality-constrained Newton model
    with J's and the radius's exact Hessians, each step kept only when it stays within the
    margin and lowers J); ``result`` itself where the margin is not active, where no step
    lowers J, or where the solver already ended with those steps (the reduced-space IPOPT's
    margin phase does).

    The margin is active when the simulator spectral radius is within twice the margin of
    ``1 - margin`` (:func:`~optdisc.design.ipopt_reduced.near_margin`) and the radius's
    multiplier is positive (J would fall beyond the margin). Only a converged answer with no
    box is polished (on a bound the gradient need not vanish).
    """
    if not (result.converged and result.stable and not result.bounds):
        return result
    if result.phases and result.phases[-1].solver == MARGIN_NEWTON:
        return result
    margin = design_margin(problem, margin)
    if result.simulator_spectral_radius <= near_margin(margin):
        return result
    t0 = time.perf_counter()
    polish = margin_newton(problem, result.beta, 1.0 - margin)
    steps = polish.steps
    if not steps:
        return result
    detail = (f"{steps} Newton step(s) on the active design margin lowered J from "
              f"{result.J:.12g} to {polish.J:.12g}")
    names = list(result.parameter_names)
    return finish(problem, polish.beta, solver=result.solver, beta0=result.beta0,
                  iterations=result.iterations + steps,
                  evaluations=result.evaluations + steps,
                  lyapunov_solves=result.lyapunov_solves + polish.solves,
                  wall_s=result.wall_s + time.perf_counter() - t0, converged=True,
                  stop_reason=result.stop_reason, stop_detail=detail, start=result.start,
                  phases=(*result.phases, Phase(MARGIN_NEWTON, steps, detail)),
                  notes=[t for t in result.notes
                         if t != margin_note(result.simulator_spectral_radius, margin)],
                  on_bounds=[names.index(b) for b in result.on_bounds],
                  bounds=result.bounds, history=result.history, margin=margin,
                  state=polish.state)


def search(problem: DesignProblem, solver: str | None = None, *, starts: int = 4,
           seed: int = 0, previous=(), spread: float = 0.05, nested: bool = True,
           probe_iter: int = PROBE_ITER, **options) -> SearchResult:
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
    probe_iter : int
        Iterations of a probe (:data:`PROBE_ITER`); 0 runs every start to its end.
    **options
        Passed to the solver.

    Raises
    ------
    OptdiscError
        When no start gives a design (the last error is raised).
    """
    return _search(problem, solver, starts=starts, seed=seed, previous=previous, spread=spread,
                   nested=nested, probe_iter=probe_iter, memo={}, **options)


def _search(problem, solver, *, starts, seed, previous, spread, nested, probe_iter, memo,
            **options):
    from . import DEFAULT_SOLVER

    check_search_options(starts, seed, spread)
    solver = DEFAULT_SOLVER if solver is None else solver
    fam, n = problem.family, problem.n
    cands: list[tuple[str, np.ndarray]] = []
    for name, b in fam.start_candidates(n):
        cands.append((f"classical member {name}", b))
    cands += exact_candidates(problem)
    if nested:
        for label, other in (("nested", fam.nested_family()),
                             ("diagonal", fam.diagonal_family())):
            if other is None or other is fam or not _has_free(other, n):
                continue
            if other.name not in memo:
                try:
                    memo[other.name] = _search(
                        _problem_for(problem, other), solver, starts=starts // 2,
                        seed=seed + 1, previous=(), spread=spread, nested=True,
                        probe_iter=probe_iter, memo=memo, **options).best.beta
                except OptdiscError:
                    memo[other.name] = None
            if memo[other.name] is not None:
                cands.append((f"{label} family {other.name} optimum",
                              embed(other, memo[other.name], fam, n)))
    for j, b in enumerate(previous):
        cands.append((f"neighbouring rate {j}", b))
    runner = StartRunner(problem, solver, probe_iter=probe_iter, **options)
    points = screened(problem, cands)
    if not points:  # no classical member stable: the automatic stable start
        runner.run("automatic stable start", None)
    for point in points:
        runner.run(point.source, point)
    rng = np.random.default_rng(seed)
    for k in range(int(starts)):
        best = runner.best
        if best is None:
            break
        center = best.beta
        b = center + spread * (1.0 + np.abs(center)) * rng.normal(size=center.size)
        if is_stable(spectral_radius(problem.phibar(b))):
            runner.run(f"random start {k} (seed {seed})", b)
    good = [r for r in runner.results if r.stable and np.isfinite(r.J)]
    if not good:
        if runner.last_error is not None:
            raise runner.last_error
        from ..errors import NoStableStartError
        raise NoStableStartError(f"no stable start for the {fam.name} family at fs = "
                                 f"{problem.fs:g} Hz")
    good.sort(key=lambda r: r.J)
    minima: list[float] = []
    for r in good:
        if r.converged and (not minima
                            or abs(r.J - minima[-1]) > MINIMA_RTOL * max(abs(r.J), 1e-300)):
            minima.append(float(r.J))
    best = polish_on_margin(problem, good[0], options.get("margin"))
    if best is not good[0] and minima and minima[0] == good[0].J:
        minima[0] = float(best.J)  # the same minimum, to J's accuracy
    return SearchResult(best, tuple(minima), len(runner.sources), runner.failed,
                        tuple(runner.sources), sum(not r.converged for r in good),
                        runner.pruned)


def _has_free(family, n: int) -> bool:
    return len(family.parameter_names([f"x{i}" for i in range(n)])) > 0
