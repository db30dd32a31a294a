"""Reduced-space Newton design: J's exact Hessian and a halving line search, where the Newton
path stays in J's convex region and inside the design margin; reduced-space IPOPT
(:mod:`~optdisc.design.ipopt_reduced`) takes over where it does not.

Method. From the automatic stable start (or ``beta0``), each iteration solves ``H d = -g``
by the Cholesky factor of the exact Hessian ``H`` (:func:`~optdisc.fidelity.hessian_at`, n
Lyapunov solves per problem of the objective, :mod:`~optdisc.design.objective`) and tries
``beta + a d`` for ``a = 1, 1/2, 1/4, ...`` (at most :data:`MAX_HALVINGS` halvings). A trial
is accepted when it is stable, its J passes the accuracy guard and J does not exceed
``J + ARMIJO a g^T d + J_NOISE J`` (the Armijo condition, with J's relative rounding noise as
slack). A step whose predicted decrease
``-g^T d`` lies below that noise is taken whole: J cannot tell its effect, the gradient can
(as ipopt-reduced's first phase takes tiny steps whole). The design has converged when
``|g|_inf <= tol J_ref`` (J_ref: J at the start, see :mod:`~optdisc.design.scale`), the
``tol`` of ipopt-reduced (:data:`~optdisc.design.ipopt_reduced.
IPOPT_DEFAULTS`): in a convex basin both solvers stop at the same point. The answer is
judged by :func:`~optdisc.design.checks.finish`, as every solver's is.

Hand-over. Newton's method alone is safe where ``H`` is positive definite and the margin
inactive. The design goes to ipopt-reduced, from the same start and with the same options, at
the first of: a Hessian with no Cholesky factor (not positive definite: IPOPT's inertia
correction handles that); no acceptable step after :data:`MAX_HALVINGS` halvings; a trial
point beyond the design margin or an iterate near it
(:func:`~optdisc.design.ipopt_reduced.near_margin`: ipopt-reduced's constrained phase belongs
there); :data:`MAX_NEWTON_ITER` iterations without convergence (when the caller set no
``max_iter``). It goes there at once, before any start is computed (ipopt-reduced finds it
from ``beta0`` as given), where the options make it ipopt-reduced's: a box (``bounds``),
IPOPT options (``ipopt``) or IPOPT's L-BFGS (``hessian="limited-memory"``, or ``"auto"``
above :data:`~optdisc.design.ipopt_reduced.EXACT_HESSIAN_MAX_N` coefficients, where each
exact Hessian would cost as many solves), so that every call of ipopt-reduced works with this
solver. Its result is returned under this solver's name, with a first phase (``newton``,
its iterations and the reason) in ``phases`` and the iterations, evaluations and Lyapunov
solves of both; ``fallback=False`` raises :class:`~optdisc.errors.SolverError` naming the
reason instead.

Why: where it applies, these are the Newton steps IPOPT's first phase takes (it takes full
steps there), without IPOPT's KKT solve per iteration and the callback crossings of CasADi,
so both reach the same J by the same steps. ``benchmarks/bench_envelope.py`` times the two.

Options: those of ipopt-reduced (:func:`~optdisc.design.ipopt_reduced.solve`) and
``fallback`` (default True). Newton's method itself uses ``max_iter``, ``auto_start``,
``margin`` (see :func:`~optdisc.design.checks.design_margin`) and ``progress`` (a callable
receiving an :class:`IterationRecord` per iteration; after a hand-over, ipopt-reduced's,
numbered from 0 again, while the result's history numbers them on).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import scipy.linalg.lapack

from ..errors import NumericalAccuracyError, SolverError, UnstableDesignError
from ..problem.augmented import DesignProblem
from . import ipopt_reduced
from .checks import MARGIN
from .objective import Objective, as_objective
from .options import Callback, Choice, Count, Flag, IpoptTable, Pair, option
from .result import DesignResult, IterationRecord, Phase
from .scale import reference_J
from .start import resolve_start

__all__ = ["solve", "NewtonOptions", "ARMIJO", "J_NOISE", "MAX_HALVINGS", "MAX_NEWTON_ITER",
           "STATIONARY_RTOL"]

#: Sufficient decrease of the Armijo condition (the fraction of the predicted decrease).
ARMIJO = 1e-4
#: J's relative rounding noise (about 1e-13, see :mod:`~optdisc.design.ipopt_reduced`): a trial
#: whose J exceeds the Armijo bound by less than this fraction of J is accepted.
J_NOISE = 1e-13
#: Step halvings before the line search gives up (a step of 2^-30 is no Newton step).
MAX_HALVINGS = 30
#: Where no step along the Newton direction lowers J and the Newton model (H positive
#: definite) predicts a decrease ``g^T H^-1 g`` of at most this fraction of J, the design has
#: converged to J's accuracy (the gradient is at its own rounding level): ipopt-reduced's
#: certificate of a stalled run (:data:`~optdisc.design.ipopt_reduced.STATIONARY_RTOL`).
STATIONARY_RTOL = ipopt_reduced.STATIONARY_RTOL
#: Newton iterations before the design is handed over when the caller set no ``max_iter``
#: (quadratic convergence needs a handful; the rotor's take 4 to 15 with IPOPT).
MAX_NEWTON_ITER = 50

#: Options that only ipopt-reduced acts on: given, they hand the design over at once.
_IPOPT_ONLY = ("ipopt", "hessian", "bounds")


@dataclasses.dataclass(frozen=True)
class NewtonOptions:
    """Options of the Newton design (:func:`solve`); ``ipopt``, ``hessian`` and ``bounds`` are
    ipopt-reduced's (given, they hand the design over at once)."""

    auto_start: bool = option(False, "search a stable start when beta0 is unstable (False: an "
                              "unstable beta0 raises)", Flag(), cli="--auto-start")
    progress: Callable | None = option(None, "called with an IterationRecord per iteration",
                                       Callback())
    max_iter: int | None = option(None, "Newton iterations, and ipopt-reduced's limit after a "
                                  "hand-over (default: a hand-over after MAX_NEWTON_ITER)",
                                  Count(), cli="--max-iter")
    margin: float | None = option(None, "design margin: the simulator spectral radius stays at "
                                  "or below 1 - margin (default: design_margin)",
                                  MARGIN, cli="--margin")
    fallback: bool = option(True, "hand over to ipopt-reduced where Newton's method cannot go "
                            "on (False: raise SolverError)", Flag())
    ipopt: dict | None = option(None, "IPOPT's own options, for ipopt-reduced", IpoptTable())
    hessian: str = option("auto", "as for ipopt-reduced; limited-memory hands over at once",
                          Choice(ipopt_reduced.HESSIANS))
    bounds: tuple | None = option(None, "a box (lo, hi) on every coefficient, for "
                                  "ipopt-reduced", Pair(), cli="--bounds")


_potrf, _potrs = scipy.linalg.lapack.dpotrf, scipy.linalg.lapack.dpotrs


class _HandOver(Exception):
    """Newton's method cannot go on from here (the reason is the exception's text)."""


def _gradient_norm(g: np.ndarray) -> float:
    return float(np.max(np.abs(g))) if g.size else 0.0


def solve(problem: DesignProblem | Objective, beta0, options: NewtonOptions) -> DesignResult:
    """Minimize J over beta by Newton's method with the exact Hessian, handing over to
    reduced-space IPOPT where that method does not apply (see the module docstring).

    Parameters
    ----------
    problem : DesignProblem or Objective
        J of one problem, or a weighted sum of J (:mod:`optdisc.design.objective`)
    beta0 : array_like or None
        Stable starting point; ``None``: the automatic stable start.
    options : NewtonOptions
        Checked options (:func:`optdisc.design.registry.parse_options`).

    Raises
    ------
    SolverError
        With ``fallback=False``, where Newton's method cannot go on (the message says why);
        after a hand-over, as :func:`optdisc.design.ipopt_reduced.solve`.
    UnstableDesignError, NoStableStartError
        No stable start.
    """
    max_iter = options.max_iter
    fallback = options.fallback
    problem = as_objective(problem)
    n = problem.n_params
    per_state = len(problem.problems)
    t0 = time.perf_counter()
    why = _ipopt_reduceds(options, n)
    if why:  # before any start: ipopt-reduced finds its own, from beta0 as given
        if not fallback:
            raise _cannot_go_on(problem, why)
        return _hand_over(problem, beta0, options, why, 0, None, (), t0)
    progress = options.progress
    start = resolve_start(problem, beta0, auto_start=options.auto_start)
    margin = problem.margin(options.margin)
    # the gradient test of ipopt-reduced: |dJ/dbeta|_inf <= tol J_ref (optdisc.design.scale)
    ref = reference_J(start.J)
    tol = float(ipopt_reduced.IPOPT_DEFAULTS["tol"]) * ref
    limit = MAX_NEWTON_ITER if max_iter is None else int(max_iter)
    history: list[IterationRecord] = []
    counts = {"evaluations": 0, "solves": 0}

    def evaluate_at(beta):
        st = problem.state(beta)
        counts["evaluations"] += 1
        counts["solves"] += 2 * per_state
        return st, *problem.value_and_gradient(st)

    def record(k, J, gn, beta):
        rec = IterationRecord(k, float(J), gn, float("nan"), tuple(beta.tolist()))
        history.append(rec)
        if progress is not None:
            progress(rec)

    beta = np.array(start.beta, dtype=float)
    k = 0
    halvings = 0
    stationary = None  # the Newton model's relative decrease where J stopped falling
    near = ipopt_reduced.near_margin(margin)
    try:
        st, J, g = evaluate_at(beta)
        gn = _gradient_norm(g)
        record(0, J, gn, beta)
        if st.simulator_spectral_radius > near:
            raise _HandOver(f"the start lies within twice the design margin of it (simulator "
                            f"spectral radius {st.simulator_spectral_radius:.9g})")
        while gn > tol:
            if k >= limit:
                if max_iter is None:
                    raise _HandOver(f"no convergence in {limit} Newton iterations")
                break
            try:
                H = problem.hessian(st)
            except (UnstableDesignError, NumericalAccuracyError) as exc:
                raise _HandOver(f"the exact Hessian failed at iteration {k} ({exc})") from None
            counts["solves"] += n * per_state
            factor, info = _potrf(H, lower=False)
            if info != 0:  # a non-positive pivot: H is not positive definite
                raise _HandOver(f"J's Hessian is not positive definite at iteration {k} "
                                f"(smallest eigenvalue {np.linalg.eigvalsh(H)[0]:.3g})")
            d = -_potrs(factor, g, lower=False)[0]
            slope = float(g @ d)
            a = 1.0
            for _ in range(MAX_HALVINGS + 1):
                trial = beta + a * d
                try:
                    st1, J1, g1 = evaluate_at(trial)
                except (UnstableDesignError, NumericalAccuracyError):
                    st1 = None
                if st1 is not None:
                    if st1.simulator_spectral_radius > 1.0 - margin:
                        raise _HandOver(f"a trial point at iteration {k} lies beyond the "
                                        f"design margin (simulator spectral radius "
                                        f"{st1.simulator_spectral_radius:.9g})")
                    if J1 <= J + ARMIJO * a * slope + J_NOISE * J or -slope <= J_NOISE * J:
                        break
                a *= 0.5
                halvings += 1
            else:
                if -slope <= STATIONARY_RTOL * J:
                    stationary = -slope / J
                    break
                raise _HandOver(f"no acceptable step at iteration {k} after {MAX_HALVINGS} "
                                f"halvings")
            beta, st, J, g = trial, st1, J1, g1
            gn = _gradient_norm(g)
            k += 1
            record(k, J, gn, beta)
            if st.simulator_spectral_radius > near:
                raise _HandOver(f"iterate {k} lies within twice the design margin of it "
                                f"(simulator spectral radius "
                                f"{st.simulator_spectral_radius:.9g})")
    except _HandOver as exc:
        if not fallback:
            raise _cannot_go_on(problem, exc) from None
        # ipopt-reduced starts from the same point, under its own name (its solves counted)
        given = dataclasses.replace(start, lyapunov_solves=0)
        return _hand_over(problem, given, options, f"{exc}", k, (start, counts), history, t0)
    converged = gn <= tol or stationary is not None
    if stationary is not None:
        reason = "rounding-level"
        detail = (f"Newton (exact Hessian) converged to J's accuracy: no step along the "
                  f"Newton direction lowers J at iteration {k}, whose model predicts a "
                  f"decrease of {stationary:.1e} J <= {STATIONARY_RTOL:g} J (|grad J| "
                  f"{gn:.1e}, J_ref {ref:.3g}, at its rounding level)")
    elif converged:
        reason = "converged"
        detail = (f"Newton (exact Hessian) converged: |grad J| {gn:.1e} <= "
                  f"{tol / ref:g} J_ref (J_ref {ref:.3g}, J at the start) after {k} "
                  f"iterations ({halvings} step halvings)")
    else:
        reason = "iteration-limit"
        detail = (f"Newton (exact Hessian): iteration limit ({limit}) reached, |grad J| "
                  f"{gn:.1e} > {tol / ref:g} J_ref (J_ref {ref:.3g}, J at the start)")
    return problem.finish(beta, solver="newton", beta0=start.beta, iterations=k,
                  evaluations=counts["evaluations"],
                  lyapunov_solves=counts["solves"] + start.lyapunov_solves,
                  wall_s=time.perf_counter() - t0, converged=converged, stop_reason=reason,
                  stop_detail=detail, start=start.source, history=tuple(history),
                  margin=margin, state=st)


def _ipopt_reduceds(options, n: int) -> str:
    """Why ``options`` make the design ipopt-reduced's from the outset (empty if they do not):
    a box, IPOPT options, or IPOPT's L-BFGS (asked for, or ``hessian="auto"`` above
    :data:`~optdisc.design.ipopt_reduced.EXACT_HESSIAN_MAX_N` coefficients)."""
    given = [key for key in ("ipopt", "bounds") if getattr(options, key) not in (None, {})]
    if ipopt_reduced.resolve_hessian(options.hessian, n) == "limited-memory":
        if options.hessian == "limited-memory":
            given.append("hessian")
        else:
            return (f"{n} coefficients, more than the exact Hessian's "
                    f"{ipopt_reduced.EXACT_HESSIAN_MAX_N} (hessian='exact' keeps Newton's "
                    f"method)")
    return f"option(s) {', '.join(given)} are ipopt-reduced's" if given else ""


def _cannot_go_on(problem, why) -> SolverError:
    return SolverError(f"Newton's method at fs = {problem.fs:g} Hz cannot go on: {why}; "
                       "ipopt-reduced (or fallback=True) handles this case")


def _hand_over(problem, beta0, options, why: str, k: int, newton, history, t0) -> DesignResult:
    """ipopt-reduced from ``beta0``, its result under this solver's name with both solvers'
    counts and iterations (Newton's first, IPOPT's renumbered after them) and a first phase
    of ``k`` Newton iterations handing over for ``why``. ``newton``: the start and the counts
    of the ``k`` Newton iterations before, or ``None`` when none ran (then ipopt-reduced
    resolves the start itself, ``auto_start`` included, and its start is the design's)."""
    passed = {key: getattr(options, key) for key in ("max_iter", "auto_start", "progress",
                                                     "margin") + _IPOPT_ONLY}
    res = ipopt_reduced.solve(problem, beta0, ipopt_reduced.IpoptReducedOptions(**passed))
    evaluations = solves = 0
    source = res.start
    if newton is not None:
        start, counts = newton
        evaluations, solves = counts["evaluations"], counts["solves"] + start.lyapunov_solves
        source = start.source
    offset = len(history)
    later = tuple(dataclasses.replace(rec, iteration=offset + rec.iteration)
                  for rec in res.history)
    return dataclasses.replace(
        res, solver="newton", iterations=k + res.iterations,
        evaluations=evaluations + res.evaluations, lyapunov_solves=solves + res.lyapunov_solves,
        wall_s=time.perf_counter() - t0, history=tuple(history) + later, start=source,
        phases=(Phase("newton", k, why),) + res.phases)
