"""Reduced-space IPOPT design: beta the only decision variables, J and its adjoint gradient
from Lyapunov solves inside a CasADi callback.

Hessian (option ``hessian``): ``"exact"`` computes d2J/dbeta2 from n extra Lyapunov
solves per evaluation (:func:`optdisc.fidelity.exact_hessian`); ``"limited-memory"`` is IPOPT's
L-BFGS on the
exact gradient. The default ``"auto"`` takes the exact Hessian for n <= ``EXACT_HESSIAN_MAX_N``
states and L-BFGS above (each exact Hessian costs n Lyapunov solves of size about 3 n).
Why: for the rotor (n = 4) the exact Newton iteration converges in
5-23 iterations everywhere, while L-BFGS reaches the same J (to 1e-12) but then cannot meet
``tol`` at some rates (3000 iterations at 18, 20 and 45 Hz two-step: J's rounding noise, about
1e-13 relative, stalls its line search; at 18 Hz the gradient stays at 5e-7 along a flat
direction while J is already right to 2e-14), so with L-BFGS an "acceptable" exit is allowed:
gradient below 1e-6 and relative change in J below 1e-12 for 10 iterations. The exact Hessian
costs about n gradients, yet it needs so many fewer iterations that it is the faster choice on
the random plants of ``benchmarks/bench_design.py`` up to n = 50 (above n = 20 with the box of
option ``bounds``, where the unbounded designs do not converge with either Hessian), and at
n = 100 the exact Hessian (solved on the Schur forms of the blocks) costs about 5.5 Lyapunov
solves of the augmented size, against about 1 for J and its gradient
(``python benchmarks/bench_scaling.py``); hence ``EXACT_HESSIAN_MAX_N = 200``. The timings,
and the commands that measure them, are in docs/design.md.
The Eq. (65) matrix is not the Hessian of J (it freezes P and L) and is not used here.

Bounds (option ``bounds``, default ``None``). On plants with many states and few outputs
the unbounded problem can be ill-posed: on the 32-state plant of benchmarks/bench_design.py
400 exact-Hessian iterations took beta to [-7.4, 29.7] with J still falling (1.43e-3, gradient
6.5e-2), no minimizer in sight. ``bounds=(0, 3)`` puts every coefficient in a box: Euler and
AB2 sit at 1 and 1.5, and a weight outside (0, 3) extrapolates the derivative further than any
integration formula would. The box is not the default because it changes real answers: the
rotor one-step design at 18 Hz has a coefficient outside it (J 1.027 in the box against 0.532
without). The result names the coefficients that end on a bound (``on_bounds``: there the
gradient is not zero, the answer is the box-constrained optimum, not comparable with the other
solvers').

Coefficient range (without ``bounds``). The one- and two-step families give a range of
coefficients (:meth:`~optdisc.families.base.FormulaFamily.coefficient_range`: those whose
formula stays stable on every unmodelled decaying mode with ``|lambda| dt`` up to
:data:`~optdisc.families.base.FAST_MODE_STEP` = 1/3, (0, 6) and (-2, 3.5)). On plants with
many states and few outputs J has no minimizer inside it: J falls towards the stability
boundary along directions it barely sees, and the unconstrained iteration runs to
coefficients of tens on the margin (on the 50-state benchmark plant, which ``python
benchmarks/bench_envelope.py --large`` designs with the box at the divergence limit). The
default design imposes the range where J alone leaves it: an iterate of the
first phase (or of the margin phase) outside the range ends that phase, and the margin phase
runs with the range as IPOPT bounds (unrelaxed) from the start; the answer is then the
minimizer of J over the range and the margin (a KKT point, ``on_bounds`` naming the
coefficients on the range, ``bounds`` the range). Where the first phase converges inside the
range (every design of the paper's plants) the range is never imposed and the answer is J's
minimizer as without it. The range widens to hold a given start.

Design margin (:func:`~optdisc.design.checks.design_margin`): the answer's simulator
spectral radius must not exceed ``1 - margin``. The design runs in two phases. The first has
no constraint; a beta beyond the margin is refused like an unstable one. Its answer stands
when it converges cleanly: no trial point refused for lying beyond the margin (unstable ones
are cut back, as always), no iterate within the margin of the margin (``1 - 2 margin``),
within :data:`FIRST_PHASE_MAX_ITER` iterations (a first phase wandering among unstable trial
points, as the free two-step family's does at 25 Hz, ends there); the first of these events
stops it (IPOPT's iteration callback). It takes Newton steps below
:data:`FIRST_PHASE_TINY_STEP` whole (J's rounding would decide their line search). Otherwise
a second phase, from the same start, imposes the radius as a constraint with its exact
gradient and Hessian (:func:`~optdisc.fidelity.simulator_radius_derivatives`); each phase
has the iteration limit, and the result counts the iterations of both (its history holds
both phases' iterates, the second phase's starting again from the start). Where the margin
is inactive, the usual case, the constraint's barrier would only cost iterations (33 against
23 on the rotor four-step free family at 60 Hz); where it is active, the first phase's
iterations are the price.

The margin phase ends where a KKT point on the active margin is certified. At every iterate
within twice the margin of it (:func:`near_margin`) the equality-constrained Newton model of
J on the margin is formed (:func:`margin_model`: the radius's least-squares multiplier, the
Lagrangian's Hessian reduced to the null space of the radius's gradient; J's Hessian is the
one IPOPT's next iteration uses). Where the multiplier is positive (J would fall beyond the
margin), the reduced Hessian is positive definite and the model predicts a decrease of at
most :data:`STATIONARY_RTOL` of J, IPOPT is stopped and at most :data:`MARGIN_NEWTON_ITER`
Newton steps on the margin (:func:`margin_newton`) finish the answer, each kept only where it
ends within the margin and lowers J as :func:`~optdisc.fidelity.evaluate` computes it (phase
``margin Newton``). Without the certificate IPOPT's barrier reaches such a point and its line
search then decides on J's rounding, tens of trial points per iteration, until its
"acceptable" exit has seen J unchanged for ``acceptable_iter`` iterations, or until the
iteration limit: on the rotor's free two-step family at 25 Hz that tail was more than half of
a run's evaluations, and the free three- and four-step families' runs that reached the sweep's
iteration limit on the margin were such tails. The certificate applies to one problem's J with
the exact Hessian and no box; the envelope's summed designs and designs in a box or the
coefficient range keep IPOPT's own exit.

Built once per shape: the first phase's nlpsol and its callbacks depend only on the number
of coefficients, the Hessian and the IPOPT options, so they are kept (:class:`_FirstPhase`,
a few per process) and bound to one design at a time; later designs of that shape (a sweep
over rates, the points of an envelope) skip building them. A design that finds them in use by
another thread builds its own (one nlpsol must not run in two threads at once).
:func:`clear_cache` drops them.

Unstable beta: where ``Phi_bar(beta)`` is unstable the callback returns J = inf (and a NaN
gradient); CasADi reports a failed evaluation to IPOPT, and IPOPT's line search cuts the step
back (verified in the tests: from the default start at 25 Hz two-step two trial points are
unstable and the answer is stable and optimal). The answer is checked for stability, and
IPOPT's return status must be a success (``stats()["success"]``), or a line-search abort
(:data:`LINE_SEARCH_ABORTS`) at an iterate within IPOPT's acceptable tolerances (its
dual infeasibility, barrier parameter and constraint violation: :func:`_acceptable_abort`;
on a margin J's derivatives grow like powers of ``1 / (1 - rho)`` and the line search can
abort there before IPOPT's own acceptable exit counts its iterations); otherwise
:class:`~optdisc.errors.SolverError` names the status and the last iterate's errors. The
iteration limit
(``Maximum_Iterations_Exceeded``) is not an error: the last iterate is returned with
``converged=False``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable

import casadi as ca
import numpy as np

from ..errors import (
    NumericalAccuracyError,
    ParameterValueError,
    SolverError,
    UnstableDesignError,
)
from ..problem.augmented import DesignProblem
from .callbacks import (
    BufferCallback,
    ObjectiveGradient,
    ObjectiveHessian,
    RadiusValues,
    VectorCallback,
)
from .checks import MARGIN
from .objective import Objective, as_objective
from .options import Callback, Choice, Count, Flag, IpoptTable, Pair, option
from .result import DesignResult, IterationRecord, Phase
from .scale import reference_J
from .start import resolve_start

__all__ = ["solve", "IpoptReducedOptions", "HESSIANS", "check_bounds", "clear_cache",
           "IPOPT_DEFAULTS",
           "LBFGS_DEFAULTS", "EXACT_HESSIAN_MAX_N", "SECOND_PHASE_MU", "DIVERGING_BETA",
           "FIRST_PHASE_TINY_STEP", "barrier_start", "near_margin", "resolve_hessian",
           "newton_decrement", "STALL_ITER", "STALL_RTOL", "STATIONARY_RTOL",
           "coefficient_range", "IPOPT_BOUND_PUSH", "LINE_SEARCH_ABORTS",
           "MARGIN_NEWTON", "MarginModel", "MarginNewton", "margin_model", "margin_newton",
           "MARGIN_NEWTON_ITER", "RADIUS_ATOL"]

#: A run whose best J has fallen by no more than :data:`STALL_RTOL` (relative) over
#: :data:`STALL_ITER` iterations, off the margin, has stalled: IPOPT is stopped (its iteration
#: callback) and the best iterate is judged by :func:`newton_decrement`. (Where the adjoint
#: gradient's rounding exceeds the gradient test, as for a plant sampled far faster than its
#: dynamics, no gradient test can pass and IPOPT would cycle between iterates of equal J
#: until its iteration limit.) On the margin J is flat along it: there the margin phase's
#: certificate of a KKT point (module docstring), or IPOPT's "acceptable" exit (below), ends
#: the run. An iteration after trial points were cut back
#: (unstable, or J failing the accuracy guard) starts the count afresh: there the line search
#: meets the stability boundary, which is no stall of J (the free two-step family summed over
#: the rotor's three weights at 25 Hz crosses such a stretch on its way to the margin).
STALL_ITER = 50
STALL_RTOL = 1e-10
#: A stalled design has converged to J's accuracy where J's exact Hessian is positive definite
#: and the Newton model predicts a decrease ``g^T H^-1 g`` of at most this fraction of J: the
#: minimum of J then lies within that fraction of the answer's J.
STATIONARY_RTOL = 1e-8


def newton_decrement(problem: DesignProblem | Objective, state) -> float | None:
    """``g^T H^-1 g / J`` at ``state`` (H: J's exact Hessian; ``state`` the objective's, e.g.
    an :class:`~optdisc.fidelity.AdjointState`), or ``None`` where H is not
    positive definite or cannot be computed: twice the decrease, relative to J, that the
    Newton model predicts from there. Invariant to the scale of J and to the units of
    beta."""
    problem = as_objective(problem)
    try:
        H = problem.hessian(state)
        J, gradient = problem.value_and_gradient(state)
        J = float(J)
        factor = np.linalg.cholesky(H)
    except (UnstableDesignError, NumericalAccuracyError, np.linalg.LinAlgError):
        return None
    if not J > 0.0:
        return None
    y = np.linalg.solve(factor, np.asarray(gradient, dtype=float))
    return float(y @ y) / J


#: Iteration limit of the unconstrained first phase of :func:`solve` (the paper's families on
#: the rotor converge in 5-23 iterations).
FIRST_PHASE_MAX_ITER = 100

#: IPOPT's ``tiny_step_tol`` in the first phase (unless the caller sets it): a Newton step
#: smaller than this in every component (relative to ``1 + |beta_i|``) is taken whole,
#: without a line search. Next to the minimum J changes along such a step by less than its
#: own rounding (about 1e-14 relative), so the line search decides on noise: it can cut such
#: a step back for many iterations, dozens of trial points each, until IPOPT's watchdog takes
#: it whole. The second phase keeps IPOPT's
#: default: with the margin constraint active, steps of this size are still the barrier's,
#: and taken whole they end the free families' designs with "search direction too small".
FIRST_PHASE_TINY_STEP = 1e-7

#: IPOPT's initial barrier parameter in the second phase, relative to J at the start
#: (``mu_init = SECOND_PHASE_MU * J(beta0) / J_ref``, the objective IPOPT sees being
#: ``J / J_ref``, see :mod:`optdisc.design.scale`; unless the caller sets ``mu_init``). IPOPT's
#: default 0.1 weighs the margin's barrier above J itself, and the
#: phase then follows the barrier's path for hundreds to thousands of iterations among
#: unstable trial points, or to an iteration or time limit, on the free multistep families
#: (``python benchmarks/bench_free.py`` measures both starts). Relative to J, like the
#: envelope's epigraph start, so that the barrier's weight does not depend on J's scale; the
#: envelope's summed designs start their margins' barrier the same way.
SECOND_PHASE_MU = 1e-4

#: IPOPT's ``diverging_iterates_tol`` for the coefficients: a coefficient beyond this
#: magnitude weighs a derivative a thousand frames long, which no integration formula does
#: (the Adams-Bashforth formulas up to four steps stay below 2.5, the largest unbounded
#: design of docs/design.md below 48). Where J keeps falling as coefficients grow without
#: bound (the free two-step family on the rotor at 18-22 Hz, along its margin) the run has
#: no minimizer to reach: IPOPT stops there and :func:`solve` raises
#: :class:`~optdisc.errors.SolverError` saying so, instead of running into its iteration or
#: time limit (its last iterate, a formula of such weights, is not a design).
DIVERGING_BETA = 1e3


def near_margin(margin: float) -> float:
    """The simulator spectral radius beyond which an iterate counts as near the margin
    ``1 - margin``: within the margin of it, ``1 - 2 margin``. There the margin may be
    active, so the unconstrained Newton iterations (this module's first phase, the newton
    solver) stop and the constrained phase takes over."""
    return 1.0 - 2.0 * margin


def barrier_start(J: float) -> float:
    """IPOPT's ``mu_init`` for a constrained design starting where the objective is ``J``:
    :data:`SECOND_PHASE_MU` ``* J``, at least IPOPT's own floor ``mu_min`` (1e-11), so that a
    vanishing J still gives IPOPT a positive barrier."""
    return max(SECOND_PHASE_MU * float(J), 1e-11)


#: The name of the phase of Newton steps on the active design margin (:func:`margin_newton`)
#: in a result's phases.
MARGIN_NEWTON = "margin Newton"

#: Most Newton steps on the active design margin (:func:`margin_newton`) after the margin
#: phase's certificate, or in a search's polish of another solver's answer: from a certified
#: point it takes one or two before J's rounding decides.
MARGIN_NEWTON_ITER = 5

#: How far beyond ``1 - margin`` an answer of the margin Newton steps may lie: the rounding of
#: a radius computed from an eigenvalue (a step lands on the margin to a few ulps; IPOPT's own
#: violation tolerance, ``constr_viol_tol`` 1e-10, would be worth 1e-9 of J).
RADIUS_ATOL = 1e-14


@dataclasses.dataclass(frozen=True)
class MarginModel:
    """The equality-constrained Newton model of J on the design margin at one beta.

    ``multiplier`` is the least-squares multiplier ``lam = -g^T c / c^T c`` of the radius
    constraint (``g`` J's gradient, ``c`` the simulator radius's), ``step`` the minimizer of
    ``g^T d + d^T W d / 2`` subject to ``rho + c^T d = 1 - margin`` (``W = H + lam H_rho``, J's
    and the radius's exact Hessians), and ``decrease`` the decrease of J this model predicts
    along it, relative to J (its magnitude: on the margin the step's first part, onto it, is
    of the order of the barrier's offset)."""

    J: float
    radius: float
    multiplier: float
    step: np.ndarray
    decrease: float


def margin_model(J: float, gradient, hessian, radius: float, radius_gradient,
                 radius_hessian, top: float) -> MarginModel | None:
    """The :class:`MarginModel` at one beta from J's and the simulator radius's derivatives
    there; ``None`` where the margin ``top = 1 - margin`` is not active (the multiplier is not
    positive: J would rise beyond the margin) or the reduced Hessian ``Z^T W Z`` on the null
    space ``Z`` of ``c`` is not positive definite (no minimizer model). The step is invariant
    to the units of beta and to the scale of J."""
    g = np.asarray(gradient, dtype=float)
    c = np.asarray(radius_gradient, dtype=float)
    cc = float(c @ c)
    if not (cc > 0.0 and J > 0.0):
        return None
    lam = -float(g @ c) / cc
    if not lam > 0.0:
        return None
    W = np.asarray(hessian, dtype=float) + lam * np.asarray(radius_hessian, dtype=float)
    Q, _ = np.linalg.qr(np.column_stack([c, np.eye(g.size)]))
    Z = Q[:, 1:g.size]
    dn = (top - radius) * c / cc
    try:
        R = np.linalg.cholesky(Z.T @ W @ Z)
    except np.linalg.LinAlgError:
        return None
    dz = np.linalg.solve(R.T, np.linalg.solve(R, -Z.T @ (g + W @ dn)))
    d = dn + Z @ dz
    if not np.all(np.isfinite(d)):
        return None
    decrease = abs(float(g @ d + 0.5 * d @ W @ d)) / J
    return MarginModel(float(J), float(radius), lam, d, decrease)


@dataclasses.dataclass(frozen=True)
class MarginNewton:
    """What :func:`margin_newton` did: the last kept ``beta``, its ``J`` and the ``J_start``
    it started from (both by :func:`~optdisc.fidelity.evaluate`), the adjoint ``state`` at
    ``beta`` (``None`` where none could be computed), the ``steps`` kept, the
    :class:`MarginModel` at ``beta`` (``None`` where the margin is not active there) and the
    Lyapunov ``solves`` made."""

    beta: np.ndarray
    J: float
    J_start: float
    state: object
    steps: int
    model: MarginModel | None
    solves: int


def margin_newton(problem: DesignProblem | Objective, beta, top: float, *, state=None,
                  steps: int = MARGIN_NEWTON_ITER) -> MarginNewton:
    """Newton steps on the active design margin ``top = 1 - margin`` from ``beta``
    (:func:`margin_model`), each kept only when it ends within the margin (to
    :data:`RADIUS_ATOL`) and lowers J, or starts beyond the margin (IPOPT's iterates may
    violate the constraint by its tolerance ``constr_viol_tol``: the step moves them onto it);
    J as :func:`~optdisc.fidelity.evaluate` computes it (the
    J a result reports: the design path's block solves can differ from it by about 1e-9 of J
    on the margin, more than a step there changes J); one problem's J (its simulator radius
    is the constraint).

    ``state`` (the objective's at ``beta``) saves the first two solves."""
    from ..fidelity import evaluate, simulator_radius_derivatives

    def judged(b):
        fid = evaluate(point, b)
        return float(fid.J) if fid.stable else float("inf")

    problem = as_objective(problem)
    point = problem.problems[0]
    beta = np.asarray(beta, dtype=float)
    st = state if state is not None and np.array_equal(state.beta, beta) else None
    solves, taken, model = 0, 0, None
    try:
        if st is None:
            st = problem.state(beta)
            solves += 2
        J, g = problem.value_and_gradient(st)
        reported = judged(beta)
    except (UnstableDesignError, NumericalAccuracyError):
        return MarginNewton(beta, float("inf"), float("inf"), None, 0, None, solves)
    J, first = float(J), reported
    solves += 2
    for k in range(steps + 1):
        try:
            H = problem.hessian(st)
            rho, c, Hc = simulator_radius_derivatives(point, beta)
        except (UnstableDesignError, NumericalAccuracyError):
            model = None
            break
        solves += beta.size
        model = margin_model(J, g, H, rho, c, Hc, top)
        if model is None or k == steps:
            break
        trial = beta + model.step
        outside = not model.radius <= top + RADIUS_ATOL  # a step onto the margin is kept
        try:
            st_t = problem.state(trial)
            J_t, g_t = problem.value_and_gradient(st_t)
            if not st_t.simulator_spectral_radius <= top + RADIUS_ATOL:
                break
            reported_t = judged(trial)
        except (UnstableDesignError, NumericalAccuracyError):
            break
        solves += 4
        if not (reported_t < reported or outside):
            break
        beta, J, g, st, taken, reported = trial, float(J_t), g_t, st_t, taken + 1, reported_t
    return MarginNewton(beta, reported, first, st, taken, model, solves)


#: Largest number of plant states for which ``hessian="auto"`` uses the exact Hessian.
EXACT_HESSIAN_MAX_N = 200


def resolve_hessian(hessian, n: int) -> str:
    """The Hessian a design of ``n`` coefficients uses for the ``hessian`` option (``None`` or
    ``"auto"``: ``"exact"`` up to :data:`EXACT_HESSIAN_MAX_N`, else ``"limited-memory"``).

    Raises
    ------
    ParameterValueError
        ``hessian`` is not ``None``, ``"auto"``, ``"exact"`` or ``"limited-memory"``.
    """
    hessian = Choice(HESSIANS).check(hessian or "auto", "hessian")
    if hessian == "auto":
        return "exact" if n <= EXACT_HESSIAN_MAX_N else "limited-memory"
    return hessian


#: Smallest over largest eigenvalue of J's Hessian below which an unconverged design's note
#: calls the Hessian ill-conditioned rather than positive definite (:func:`_curvature_note`):
#: there a Newton step's relative error, about cond(H) times the machine epsilon, passes 1e-8.
ILL_CONDITIONED = 1e-8

#: IPOPT options used unless the caller overrides them (``ipopt={...}``). IPOPT minimizes
#: ``J / J_ref`` (J_ref: J at the start; see
#: :mod:`optdisc.design.scale`), so every tolerance below is relative to J's scale. ``tol``
#: 1e-10 on the NLP error (the gradient's infinity norm over J_ref when no constraint is
#: active; the adjoint gradient is accurate to ~1e-13 of J, J's rounding noise would defeat
#: 1e-12). Near the
#: optimum J - J* ~ |g|^2 / lambda_min(H), far below the required 1e-6 relative agreement in J.
#: The "acceptable" exit (NLP error below 1e-5 while the relative change in J stays below
#: 1e-12 for 15 consecutive iterations: J at its rounding level) ends the flat valleys where
#: the line search can no longer see a decrease: the free two-step rotor family at 25 Hz,
#: whose answer sits on the margin constraint, stalls at a dual infeasibility of 2e-7 with
#: 4e-12 steps and J constant to ten digits.
#: ``nlp_scaling_method = none``: ``J / J_ref`` starts at 1, and gradient-based scaling
#: would change what ``tol`` means between problems. The constraint tolerances keep the margin
#: constraint (the simulator spectral radius, see :func:`solve`) to 1e-10, far inside the
#: margin, also at an "acceptable" exit.
IPOPT_DEFAULTS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-10,
    "acceptable_iter": 15,
    "acceptable_tol": 1e-5,
    "acceptable_obj_change_tol": 1e-12,
    "max_iter": 3000,
    "hessian_approximation": "exact",
    "nlp_scaling_method": "none",
    "constr_viol_tol": 1e-10,
    "acceptable_constr_viol_tol": 1e-10,
    "diverging_iterates_tol": DIVERGING_BETA,
}

#: Added to :data:`IPOPT_DEFAULTS` with ``hessian="limited-memory"`` (see the module docstring).
LBFGS_DEFAULTS = {
    "hessian_approximation": "limited-memory",
    "limited_memory_max_history": 20,
    "acceptable_tol": 1e-6,
    "acceptable_obj_change_tol": 1e-12,
    "acceptable_iter": 10,
}

#: The values of the ``hessian`` option.
HESSIANS = ("auto", "exact", "limited-memory")


@dataclasses.dataclass(frozen=True)
class IpoptReducedOptions:
    """Options of the reduced-space IPOPT design (:func:`solve`)."""

    auto_start: bool = option(False, "search a stable start when beta0 is unstable (False: an "
                              "unstable beta0 raises)", Flag(), cli="--auto-start")
    progress: Callable | None = option(None, "called with an IterationRecord per IPOPT "
                                       "iteration", Callback())
    ipopt: dict | None = option(None, "IPOPT's own options, merged over IPOPT_DEFAULTS",
                                IpoptTable())
    max_iter: int | None = option(None, "IPOPT's iteration limit (default: IPOPT_DEFAULTS' "
                                  "3000)", Count(), cli="--max-iter")
    hessian: str = option("auto", "J's exact Hessian, IPOPT's L-BFGS, or auto: exact up to "
                          "EXACT_HESSIAN_MAX_N coefficients", Choice(HESSIANS))
    bounds: tuple | None = option(None, "a box (lo, hi) on every coefficient (default: none; "
                                  "the family's coefficient range where J leaves it)", Pair(),
                                  cli="--bounds")
    margin: float | None = option(None, "design margin: the simulator spectral radius stays at "
                                  "or below 1 - margin (default: design_margin)",
                                  MARGIN, cli="--margin")


def check_bounds(bounds, beta0) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bound vectors on beta from the ``bounds`` option.

    ``None`` (the default): unbounded, the same problem as the other solvers. ``(lo, hi)``: the
    same box for every coefficient, e.g. ``(0, 3)`` (Euler and AB2 sit at 1 and 1.5; a weight
    outside is an extrapolation no integration formula would use). The start must lie in the
    box (an unstable projected start would stall IPOPT at its first point).
    """
    b0 = np.asarray(beta0, dtype=float)
    if bounds is None:
        return np.full(b0.size, -np.inf), np.full(b0.size, np.inf)
    try:
        lo, hi = (float(v) for v in bounds)
    except (TypeError, ValueError):
        raise ParameterValueError(
            f"bounds must be None or a pair (lo, hi), got {bounds!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ParameterValueError(f"bounds must be finite with lo < hi, got ({lo:g}, {hi:g})")
    outside = (b0 < lo) | (b0 > hi)
    if np.any(outside):
        raise ParameterValueError(
            f"the start beta0 = {b0.tolist()} lies outside the bounds ({lo:g}, {hi:g}) "
            f"(coefficient(s) {np.flatnonzero(outside).tolist()}); give a start inside the box")
    return np.full(b0.size, lo), np.full(b0.size, hi)


#: A coefficient within this fraction of the box width from a bound counts as on it.
ON_BOUND_RTOL = 1e-4


def _at_bounds(beta, lo, hi) -> tuple[int, ...]:
    """The indices of the coefficients that end on a bound (none without bounds).

    On a bound means within :data:`ON_BOUND_RTOL` of the box width: IPOPT's barrier leaves an
    active coefficient about mu / |g_i| inside, far closer than any free coefficient lies.
    """
    if not np.all(np.isfinite(lo)):  # no bounds
        return ()
    tol = ON_BOUND_RTOL * (hi - lo)
    return tuple(int(i) for i in np.flatnonzero((beta - lo <= tol) | (hi - beta <= tol)))


def _curvature_note(problem: Objective, beta: np.ndarray, state, margin: float) -> str:
    """What J's exact Hessian at an unconverged last iterate ``beta`` says about the missing
    iterations, as a note: positive definite (J locally convex: more iterations
    should finish), indefinite (not near a minimizer) or ill-conditioned (a narrow curved
    valley, along which the steps stay short). Empty where it does not apply: more
    than :data:`EXACT_HESSIAN_MAX_N` coefficients, an iterate within twice the margin of
    the margin (there the margin's multiplier enters the Lagrangian's curvature), or a
    Hessian that cannot be computed there. (:func:`solve` also omits it where coefficients
    lie on the box.) ``state``: the oracle's last adjoint state, used
    when it is at ``beta``."""
    if problem.n_params == 0 or problem.n_params > EXACT_HESSIAN_MAX_N:
        return ""
    try:
        st = (state if state is not None and np.array_equal(state.beta, beta)
              else problem.state(beta))
        if st.simulator_spectral_radius > near_margin(margin):
            return ""
        w = np.linalg.eigvalsh(problem.hessian(st))
    except (UnstableDesignError, NumericalAccuracyError):
        return ""
    span = f"eigenvalues {w[0]:.3g} to {w[-1]:.3g}"
    negative = int(np.sum(w < 0.0))
    if negative:
        return (f"J's Hessian at the last iterate is indefinite ({negative} of {w.size} "
                f"eigenvalues negative; {span}): it is not near a minimizer")
    if w[0] <= ILL_CONDITIONED * w[-1]:
        return (f"J's Hessian at the last iterate is ill-conditioned ({span}): J lies in a "
                f"narrow valley, along which the steps stay short")
    return (f"J's Hessian at the last iterate is positive definite ({span}): J is locally "
            f"convex there, so more iterations should finish the design")


class _Oracle:
    """Memoized J and gradient at the last beta (IPOPT asks for f and grad f separately);
    the exact Hessian at the same beta reuses its P, L and Lyapunov powers.

    With ``limit`` set (the first phase of :func:`solve`), a beta whose simulator spectral
    radius exceeds it is refused like an unstable one, and ``beyond`` counts the refused
    betas that were stable (inside the stability boundary but beyond the margin); ``near``
    is the radius from which an iterate counts as approaching the margin."""

    def __init__(self, problem: Objective):
        self.problem = problem
        self.per_state = len(problem.problems)  # Lyapunov solves: two per problem and state
        self.limit = None
        self.near = None
        self.range = None
        self.beyond = 0
        self.approached = False
        self.left_range = False
        self.key = None
        self.value = None
        self.state = None
        self.evaluations = 0
        self.lyapunov_solves = 0
        self.failures = 0
        self.hkey = None
        self.hvalue = None
        self.scale = 1.0  # 1 / J_ref: IPOPT sees J / J_ref (see optdisc.design.scale)

    def __call__(self, beta: np.ndarray):
        key = beta.tobytes()
        if key != self.key:
            self.evaluations += 1
            try:
                st = self.problem.state(beta)
                if self.limit is not None and st.simulator_spectral_radius > self.limit:
                    self.beyond += 1
                    st = None
                else:
                    value = self.problem.value_and_gradient(st)
            except (UnstableDesignError, NumericalAccuracyError):
                # Non-finite values make IPOPT treat the trial point as an evaluation error
                # and cut its step back (no exception: CasADi would print a traceback).
                self.failures += 1
                st = None
            if st is None:
                self.key, self.state = key, None
                self.value = (float("inf"), np.full(beta.size, np.nan))
                return self.value
            self.lyapunov_solves += 2 * self.per_state
            self.key, self.value, self.state = key, value, st
        return self.value

    def unclean(self) -> bool:
        """A trial point was refused beyond the margin (stable, but beyond it), or the last
        evaluated beta lies within the margin of it (``near``): the first phase of
        :func:`solve` stops. So does an iterate outside the coefficient range ``range``
        (:meth:`outside`, set by the iteration callback). (Unstable trial points are cut back
        as in the second phase.)"""
        if self.state is not None and self.state.simulator_spectral_radius > self.near:
            self.approached = True
        return self.beyond > 0 or self.approached or self.left_range

    def outside(self, beta: np.ndarray) -> bool:
        """``beta`` lies outside the coefficient range (never where none is set)."""
        if self.range is None:
            return False
        lo, hi = self.range
        return bool(np.any(beta < lo) or np.any(beta > hi))

    def hessian(self, beta: np.ndarray) -> np.ndarray:
        key = beta.tobytes()
        if key != self.hkey:
            self(beta)  # P and L at beta (None where unstable or inaccurate)
            H = np.full((beta.size, beta.size), np.nan)
            if self.state is not None:
                try:
                    H = self.problem.hessian(self.state)
                except (UnstableDesignError, NumericalAccuracyError):
                    pass
                else:
                    self.lyapunov_solves += beta.size * self.per_state
            self.hkey, self.hvalue = key, H
        return self.hvalue


class _ScalarValues:
    """The oracle's J, gradient and exact Hessian, times the oracle's ``scale``
    (``1 / J_ref``), as the 1-vector values of :class:`~optdisc.design.callbacks.VectorCallback`
    (``oracle`` is set for each solve when the callbacks belong to a cached
    :class:`_FirstPhase`)."""

    m = 1

    def __init__(self, oracle, n):
        self.oracle, self.n = oracle, n

    def f(self, b):
        return np.array([self.oracle(b)[0] * self.oracle.scale])

    def jac(self, b):
        return (np.asarray(self.oracle(b)[1]) * self.oracle.scale)[None, :]

    def hess(self, b):
        return (self.oracle.hessian(b) * self.oracle.scale)[None, :, :]


class _Iter(BufferCallback):
    """IPOPT iteration callback: records J and beta per iteration in ``history`` (and hands
    each record to ``progress``)."""

    def __init__(self, n, oracle, history, progress):
        ca.Callback.__init__(self)
        self.n, self.oracle, self.history, self.progress = n, oracle, history, progress
        self.reset()
        self.construct("iter", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name in ("f",):
            return ca.Sparsity.dense(1, 1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n, 1)
        return ca.Sparsity(0, 0)

    def reset(self, margin_check=None) -> None:
        """Start the stall test (:data:`STALL_ITER`) afresh (a new solve or phase), with
        ``margin_check`` (the margin phase's certificate, :func:`solve`: called with each
        iterate, it returns the :class:`MarginModel` that certifies it or ``None``)."""
        self.best, self.best_at, self.stalled = float("inf"), len(self.history or ()), False
        self.failures_seen = self.oracle.failures if self.oracle is not None else 0
        self.margin_check, self.certified = margin_check, None

    def _off_the_margin(self) -> bool:
        """The last iterate lies farther than twice the margin from it: a stall there is J's
        accuracy (on the margin J is flat along it, and IPOPT's own "acceptable" exit ends
        the run)."""
        st, near = self.oracle.state, self.oracle.near
        return st is not None and near is not None and st.simulator_spectral_radius <= near

    def eval_buffer(self, arg, res):
        b = np.frombuffer(arg[0], dtype=np.float64).copy()
        J, g = self.oracle(b)  # J itself (IPOPT's f is J / J_ref)
        J = float(J)
        gn = float(np.max(np.abs(g)))
        rec = IterationRecord(len(self.history), J, gn, float("nan"),
                              tuple(float(v) for v in b))
        self.history.append(rec)
        if self.progress is not None:
            self.progress(rec)
        if self.oracle.outside(b):
            self.oracle.left_range = True  # the phase hands over (Oracle.unclean)
        failed = self.oracle.failures != self.failures_seen
        self.failures_seen = self.oracle.failures
        if J < self.best * (1.0 - STALL_RTOL):
            self.best, self.best_at = J, rec.iteration
        elif failed:
            # trial points cut back since the last iteration: IPOPT's line search meets the
            # stability boundary, a stall of the path, not J at its rounding level
            self.best_at = rec.iteration
        elif rec.iteration - self.best_at >= STALL_ITER and self._off_the_margin():
            self.stalled = True
        if self.margin_check is not None and np.isfinite(J):
            model = self.margin_check(b)
            if model is not None:
                self.certified = (b, model)  # a KKT point on the margin: solve() polishes it
        # the first phase of solve() stops at its first trial point refused beyond the
        # margin, or at an iterate within the margin of the margin; every phase when J stalls
        # (and the margin phase without the coefficient range where an iterate leaves it)
        stop = (self.stalled or self.certified is not None
                or (self.oracle.limit is not None and self.oracle.unclean())
                or (self.oracle.limit is None and self.oracle.left_range))
        if res[0] is not None:
            np.frombuffer(res[0], dtype=np.float64)[0] = float(stop)
        return 0


class _FirstPhase:
    """The first phase's nlpsol with its callbacks, built once per problem shape (number of
    coefficients, Hessian, IPOPT options) and bound to one design's oracle at a time
    (:meth:`bind`); a design that finds it in use (another thread, or a design started
    from a callback) builds its own."""

    def __init__(self, n: int, hessian: str, ipopt_opts: dict):
        self.values = _ScalarValues(None, n)
        self.fcb = VectorCallback("J", self.values)
        self.itcb = _Iter(n, None, None, None)
        self.x = ca.MX.sym("beta", n)
        self.nlp_opts = {"ipopt": ipopt_opts, "print_time": False,
                         "iteration_callback": self.itcb, "error_on_fail": False,
                         "show_eval_warnings": False}
        cap = min(int(ipopt_opts["max_iter"]), FIRST_PHASE_MAX_ITER)
        # the callbacks are kept alive with the solver (CasADi holds no Python reference)
        self.grad = ObjectiveGradient(self.values)
        self.hess = ObjectiveHessian(self.values) if hessian == "exact" else None
        first = {"tiny_step_tol": FIRST_PHASE_TINY_STEP, **ipopt_opts, "max_iter": cap}
        opts = {**self.nlp_opts, "ipopt": first, "grad_f": self.grad}
        if self.hess is not None:
            opts["hess_lag"] = self.hess
        self.cap = cap
        self.solver = ca.nlpsol("ipopt_reduced", "ipopt", {"x": self.x, "f": self.fcb(self.x)},
                                opts)
        self.lock = threading.Lock()

    def bind(self, oracle, history, progress) -> None:
        """Route the callbacks to one design (``None`` releases it)."""
        self.values.oracle = self.itcb.oracle = oracle
        self.itcb.history, self.itcb.progress = history, progress
        self.itcb.reset()


#: Built first phases by problem shape (at most :data:`_CACHE_SIZE`, the oldest dropped).
_FIRST_PHASES: dict[tuple, _FirstPhase] = {}
_CACHE_SIZE = 8
_CACHE_LOCK = threading.Lock()


def clear_cache() -> None:
    """Drop the built first-phase solvers: the next design of every shape builds its own (as
    the first design of a shape in a process does)."""
    with _CACHE_LOCK:
        _FIRST_PHASES.clear()


@contextlib.contextmanager
def _first_phase(n: int, hessian: str, ipopt_opts: dict, oracle, history, progress):
    """A :class:`_FirstPhase` for this shape bound to ``oracle``: the cached one when free,
    else a new one (cached when the shape has none)."""
    key = (n, hessian, FIRST_PHASE_MAX_ITER, FIRST_PHASE_TINY_STEP,
           tuple(sorted((k, repr(v)) for k, v in ipopt_opts.items())))
    with _CACHE_LOCK:
        phase = _FIRST_PHASES.get(key)
    if phase is None or not phase.lock.acquire(blocking=False):
        phase = _FirstPhase(n, hessian, ipopt_opts)
        phase.lock.acquire()
        with _CACHE_LOCK:
            if key not in _FIRST_PHASES:
                while len(_FIRST_PHASES) >= _CACHE_SIZE:
                    _FIRST_PHASES.pop(next(iter(_FIRST_PHASES)))
                _FIRST_PHASES[key] = phase
    try:
        phase.bind(oracle, history, progress)
        yield phase
    finally:
        phase.bind(None, None, None)
        phase.lock.release()


def _phases(first, iterations: int, detail: str) -> tuple:
    """The phases of a design: the unconstrained first phase where it handed over (``first``)
    and the phase that ended it, with the rest of the ``iterations``."""
    done = sum(p.iterations for p in first)
    name = "ipopt-reduced (margin constraint)" if first else "ipopt-reduced"
    return (*first, Phase(name, iterations - done, detail))


def _box(options) -> tuple[float, ...]:
    bounds = options.bounds
    return () if bounds is None else tuple(float(v) for v in bounds)


#: IPOPT's default ``bound_push``: how far it moves a start that lies on a bound into the box
#: (relative to ``max(1, |bound|)``).
IPOPT_BOUND_PUSH = 1e-2


def coefficient_range(problem: Objective, beta0, bound_push: float = IPOPT_BOUND_PUSH
                      ) -> tuple[np.ndarray, np.ndarray] | None:
    """The default design's coefficient range: the family's
    (:meth:`~optdisc.families.base.FormulaFamily.coefficient_range`, the coefficients whose
    formula stays stable on unmodelled modes up to ``FAST_MODE_STEP / dt``), widened per
    coefficient to hold the start ``beta0`` strictly inside; ``None`` where the family has
    none.

    A start on or next to a bound would be moved into the box by IPOPT (its ``bound_push``,
    ``1e-2 max(1, |bound|)`` by default), and at a low frame rate that move can leave the
    stable region before the first iteration; so a coefficient whose start lies within twice
    that distance of the range, or outside it, gets a bound twice that distance beyond its
    start."""
    family = getattr(problem.problems[0], "family", None)
    r = family.coefficient_range() if family is not None else None
    if r is None:
        return None
    b0 = np.asarray(beta0, dtype=float)
    room = 2.0 * bound_push * np.maximum(1.0, np.abs(b0))
    return np.minimum(float(r[0]), b0 - room), np.maximum(float(r[1]), b0 + room)


def solve(problem: DesignProblem | Objective, beta0,
          options: IpoptReducedOptions) -> DesignResult:
    """Minimize J over beta with IPOPT in the reduced space.

    Parameters
    ----------
    problem : DesignProblem or Objective
        J of one problem, or a weighted sum of J (:mod:`optdisc.design.objective`; its
        margin constraint is one per problem)
    beta0 : array_like or None
        Stable starting point; ``None``: the automatic stable start.
    options : IpoptReducedOptions
        Checked options (:func:`optdisc.design.registry.parse_options`); ``bounds``: see
        :func:`check_bounds`; ``margin``: see the module docstring for the two phases.

    Raises
    ------
    SolverError
        IPOPT did not report success (its return status is in the message) or the answer is
        unstable.
    UnstableDesignError, NoStableStartError
        No stable start.
    """
    problem = as_objective(problem)
    user = dict(options.ipopt or {})
    if options.max_iter is not None:
        user["max_iter"] = options.max_iter
    hessian = resolve_hessian(options.hessian, problem.n_params)
    extra = LBFGS_DEFAULTS if hessian == "limited-memory" else {}
    ipopt_opts = {**IPOPT_DEFAULTS, **extra, **user}
    progress = options.progress

    t0 = time.perf_counter()
    start = resolve_start(problem, beta0, auto_start=options.auto_start)
    n = problem.n_params
    lo, hi = check_bounds(options.bounds, start.beta)
    if options.bounds is not None:
        # IPOPT relaxes bounds by 1e-8 by default: its answer then lies up to 3e-8 outside
        # the box, and projecting it back moves the interior gradient by H * 3e-8; with no
        # relaxation the iterates stay in the box
        ipopt_opts = {"bound_relax_factor": 0.0, **ipopt_opts}
    margin = problem.margin(options.margin)
    oracle = _Oracle(problem)
    oracle.scale = 1.0 / reference_J(start.J)
    history: list[IterationRecord] = []
    # First phase: no margin constraint (its barrier costs iterations where it is inactive,
    # the usual case); a beta beyond the margin is refused, and the phase stops at its first
    # trial point refused beyond the margin, near it, or after FIRST_PHASE_MAX_ITER iterations.
    oracle.limit, oracle.near = 1.0 - margin, near_margin(margin)
    # The coefficient range (without a caller's box): an iterate outside it ends the first
    # phase as one near the margin does, and the second phase imposes it with the margin.
    push = float(ipopt_opts.get("bound_push", IPOPT_BOUND_PUSH))
    rng = coefficient_range(problem, start.beta, push) if options.bounds is None else None
    oracle.range = rng
    box = _box(options)
    with _first_phase(n, hessian, ipopt_opts, oracle, history, progress) as phase:
        sol = phase.solver(x0=ca.DM(start.beta), lbx=ca.DM(lo), ubx=ca.DM(hi))
        stats = phase.solver.stats()
        phases = []
        certified = None
        stalled = phase.itcb.stalled and not oracle.unclean()
        clean = stats.get("success", False) and not oracle.unclean()
        at_limit = (stats.get("return_status") == "Maximum_Iterations_Exceeded"
                    and phase.cap == int(ipopt_opts["max_iter"]) and not oracle.unclean())
        if not (clean or at_limit or stalled):
            # Second phase, from the same start: the margin as a constraint on the simulator
            # radius, with its exact gradient and Hessian. (Started where the first phase
            # stopped instead, next to the margin with a fresh barrier, it lost the free
            # two-step family's designs at 25 and 30 Hz within the sweep's 300 iterations.)
            first = int(stats.get("iter_count", 0))
            why = (f"{oracle.beyond} trial point(s) beyond the design margin refused"
                   if oracle.beyond else "an iterate came within twice the design margin of "
                   "it" if oracle.approached else
                   "an iterate left the coefficient range" if oracle.left_range else
                   f"IPOPT status {stats.get('return_status', 'unknown')}")
            oracle.limit = oracle.key = oracle.hkey = None  # refused betas are evaluated now
            # The coefficient range is imposed with the margin where the first phase left it;
            # else the margin phase runs without it and, should one of its iterates leave the
            # range, runs again from the start with it.
            ranged = rng is not None and oracle.left_range
            name = "ipopt-reduced"  # the phase that hands over
            while True:
                imposed = "the margin constraint"
                second_opts = {"mu_init": barrier_start(start.J * oracle.scale), **ipopt_opts}
                if ranged:
                    lo, hi = rng
                    box = tuple(float(v) for v in
                                problem.problems[0].family.coefficient_range())
                    imposed += f" and the coefficient range ({box[0]:g}, {box[1]:g})"
                    second_opts = {"bound_relax_factor": 0.0, **second_opts}
                phases.append(Phase(name, first, f"{why}; {imposed} imposed from the start"))
                oracle.key = oracle.hkey = None
                oracle.range = None if ranged else rng  # watched, not imposed
                oracle.left_range = False
                radii = RadiusValues(problem.problems, n)
                gcb = VectorCallback("rho_sim", radii)
                x = phase.x
                second = {**phase.nlp_opts, "ipopt": second_opts}
                solver = ca.nlpsol("ipopt_reduced_margin", "ipopt",
                                   {"x": x, "f": phase.fcb(x), "g": gcb(x)}, second)
                tops = 1.0 - problem.margins(options.margin)  # each problem's own margin
                certify = None
                if (not ranged and options.bounds is None and hessian == "exact"
                        and len(problem.problems) == 1):
                    certify = _margin_certificate(oracle, radii, float(tops[0]), margin)
                phase.itcb.reset(certify)
                sol = solver(x0=ca.DM(start.beta), lbx=ca.DM(lo), ubx=ca.DM(hi),
                             lbg=ca.DM(np.full(tops.size, -np.inf)), ubg=ca.DM(tops))
                stalled = phase.itcb.stalled  # on the margin: no Newton certificate (below)
                certified = phase.itcb.certified
                stats = dict(solver.stats())
                done = sum(ph.iterations for ph in phases)
                stats["iter_count"] = done + int(stats.get("iter_count", 0))
                if ranged or not oracle.left_range:
                    break
                first = int(stats["iter_count"]) - done
                why = "an iterate left the coefficient range"
                name = "ipopt-reduced (margin constraint)"
                ranged = True
            oracle.range = None
    status = stats.get("return_status", "unknown")
    beta = np.asarray(sol["x"], dtype=float).ravel()
    wall = time.perf_counter() - t0
    iterations = int(stats.get("iter_count", len(history)))
    if certified is not None:
        return _on_margin(problem, start, history, oracle, margin, certified, iterations,
                          phases, t0)
    if stalled:
        return _stalled(problem, start, history, oracle, margin, lo, hi, iterations, phases,
                        box, t0)
    acceptable = _acceptable_abort(stats, ipopt_opts)
    if not stats.get("success", False) and not acceptable:
        if status == "Diverging_Iterates":
            raise SolverError(
                f"IPOPT (reduced space) at fs = {problem.fs:g} Hz: the coefficients diverge "
                f"(|beta| beyond {DIVERGING_BETA:g} after {iterations} iterations"
                f"{' with the margin constraint' if phases else ''}): J falls as they grow, "
                f"so this run found no minimizer; bound "
                f"the coefficients (e.g. bounds=(-3, 3)), impose order conditions (order >= 1) "
                f"or start elsewhere (beta0)")
        if status == "Maximum_Iterations_Exceeded":
            # Not a failure of the method: the caller's iteration budget ran out. Report the
            # last iterate as not converged, like the paper's algorithm does (with J's
            # curvature there, unless the box holds coefficients: then J's Hessian alone
            # does not tell a minimizer).
            on_box = _at_bounds(beta, lo, hi)
            curvature = "" if on_box else _curvature_note(problem, beta, oracle.state, margin)
            detail = (f"IPOPT status {status}: iteration limit ({ipopt_opts['max_iter']}) "
                      "reached")
            res = problem.finish(beta, solver="ipopt-reduced", beta0=start.beta,
                         iterations=iterations, evaluations=oracle.evaluations,
                         lyapunov_solves=oracle.lyapunov_solves + start.lyapunov_solves,
                         wall_s=wall, converged=False, stop_reason="iteration-limit",
                         stop_detail=detail, start=start.source,
                         phases=_phases(phases, iterations, detail), on_bounds=on_box,
                         bounds=box, notes=[curvature] if curvature else (),
                         history=tuple(history), margin=margin, state=oracle.state)
            if not res.stable:
                raise SolverError(f"IPOPT (reduced space) stopped at an unstable beta "
                                  f"{beta.tolist()} (status {status})")
            return res
        raise SolverError(
            f"IPOPT (reduced space) failed at fs = {problem.fs:g} Hz: return status {status} "
            f"after {iterations} iterations ({oracle.failures} evaluations at unstable beta)"
            f"{_last_errors(stats)}")
    detail = f"IPOPT status {status}; {oracle.failures} trial point(s) unstable (cut back)"
    if acceptable:
        detail = f"IPOPT status {status} {acceptable}; {oracle.failures} trial point(s) " \
                 "unstable (cut back)"
    res = problem.finish(beta, solver="ipopt-reduced", beta0=start.beta, iterations=iterations,
                 evaluations=oracle.evaluations,
                 lyapunov_solves=oracle.lyapunov_solves + start.lyapunov_solves, wall_s=wall,
                 converged=True, stop_reason="converged", stop_detail=detail,
                 start=start.source, phases=_phases(phases, iterations, detail),
                 on_bounds=_at_bounds(beta, lo, hi), bounds=box,
                 history=tuple(history), margin=margin, state=oracle.state)
    if not res.stable:
        raise SolverError(f"IPOPT (reduced space) returned an unstable beta {beta.tolist()} "
                          f"(spectral radius {res.spectral_radius:.6g}, status {status})")
    return res


#: IPOPT return statuses after which the last iterate is judged by IPOPT's acceptable
#: tolerances (:func:`_acceptable_abort`): its line search found no acceptable step.
LINE_SEARCH_ABORTS = ("Error_In_Step_Computation",)


def _last_errors(stats) -> str:
    """The last iterate's dual infeasibility, constraint violation and barrier parameter as
    IPOPT reported them (empty where it reported none), for a message."""
    its = stats.get("iterations") or {}
    try:
        du, pr, mu = (float(its[k][-1]) for k in ("inf_du", "inf_pr", "mu"))
    except (KeyError, IndexError, TypeError):
        return ""
    return (f"; at the last iterate dual infeasibility {du:.2e}, constraint violation "
            f"{pr:.2e}, barrier parameter {mu:.1e} (scaled: J / J_ref)")


def _acceptable_abort(stats, ipopt_opts) -> str:
    """Where IPOPT's line search aborted (:data:`LINE_SEARCH_ABORTS`) at an iterate that meets
    its acceptable tolerances, the account of it for the result's detail; else empty.

    The iterate meets them when its dual infeasibility and barrier parameter (the
    complementarity IPOPT holds it to) are at most ``acceptable_tol`` and its constraint
    violation at most ``acceptable_constr_viol_tol``: the tolerances of IPOPT's own
    "acceptable" exit (:data:`IPOPT_DEFAULTS`), which also asks that they hold for
    ``acceptable_iter`` iterations. On a margin where J's derivatives grow like powers of
    ``1 / (1 - rho)`` the line search can abort before that count (the rotor's two-step
    order-0 family at 35 Hz: dual infeasibility 6e-7 and J constant to 1e-9 at the abort);
    its iterate is then the answer, a KKT point to the acceptable tolerance."""
    if stats.get("return_status") not in LINE_SEARCH_ABORTS:
        return ""
    its = stats.get("iterations") or {}
    try:
        du, pr, mu = (float(its[k][-1]) for k in ("inf_du", "inf_pr", "mu"))
    except (KeyError, IndexError, TypeError):
        return ""
    tol = float(ipopt_opts.get("acceptable_tol", IPOPT_DEFAULTS["acceptable_tol"]))
    viol = float(ipopt_opts.get("acceptable_constr_viol_tol",
                                IPOPT_DEFAULTS["acceptable_constr_viol_tol"]))
    if not (max(du, mu) <= tol and pr <= viol):
        return ""
    return (f"(its line search aborted) at an iterate within its acceptable tolerances: "
            f"dual infeasibility {du:.1e} and barrier parameter {mu:.1e} <= acceptable_tol "
            f"{tol:g}, constraint violation {pr:.1e} <= {viol:g} (scaled: J / J_ref)")


def _margin_certificate(oracle, radii, top: float, margin: float):
    """The margin phase's certificate of an iterate (:class:`_Iter`): the
    :class:`MarginModel` there when the iterate lies within twice the margin of it
    (:func:`near_margin`), the margin is active (positive multiplier), the reduced Hessian is
    positive definite and the model predicts a decrease of at most :data:`STATIONARY_RTOL` of
    J (a KKT point of J on the margin, to J's accuracy); else ``None``. J's Hessian there is
    the oracle's (IPOPT's next iteration reuses it), the radius's derivatives those of the
    constraint's callback ``radii``."""
    near = near_margin(margin)

    def check(beta):
        st = oracle.state
        if st is None or not np.array_equal(st.beta, beta) or (
                st.simulator_spectral_radius <= near):
            return None
        J, g = oracle(beta)
        H = oracle.hessian(beta)
        if not np.all(np.isfinite(H)):
            return None
        Hc, c, rho = radii.hess(beta)[0], radii.jac(beta)[0], radii.f(beta)[0]
        model = margin_model(float(J), g, H, float(rho), c, Hc, top)
        return model if model is not None and model.decrease <= STATIONARY_RTOL else None

    return check


def _on_margin(problem, start, history, oracle, margin, certified, iterations, phases, t0):
    """The result of a margin phase stopped by its certificate (:func:`_margin_certificate`):
    the certified iterate moved by :func:`margin_newton` (at most :data:`MARGIN_NEWTON_ITER`
    steps, each kept only where it lowers J within the margin), converged: a KKT point of J
    on the active margin."""
    beta, model = certified
    top = 1.0 - margin
    st = oracle.state if oracle.state is not None and np.array_equal(
        oracle.state.beta, beta) else None
    polish = margin_newton(problem, beta, top, state=st)
    b, st, taken = polish.beta, polish.state, polish.steps
    what = (f"IPOPT stopped on the active design margin at a KKT point: multiplier "
            f"{model.multiplier:.3g} > 0, reduced Hessian positive definite, Newton model "
            f"decrease {model.decrease:.1e} J <= {STATIONARY_RTOL:g} J")
    if taken:
        detail = (f"{taken} Newton step(s) on the active design margin took J from "
                  f"{polish.J_start:.12g} to {polish.J:.12g}")
        if polish.model is not None:
            detail += f" (a model decrease of {polish.model.decrease:.1e} J is left)"
    else:
        detail = "no Newton step on the margin lowers J further (its rounding decides)"
    detail += f"; {oracle.failures} trial point(s) unstable (cut back) in IPOPT's phases"
    solves = polish.solves
    inside = st is not None and st.simulator_spectral_radius <= top + RADIUS_ATOL
    if not inside:
        detail += (f"; the answer stays beyond the margin by more than {RADIUS_ATOL:g} "
                   "(no step moved it onto the margin)")
    stages = (*phases, Phase("ipopt-reduced (margin constraint)",
                             iterations - sum(p.iterations for p in phases), what),
              Phase(MARGIN_NEWTON, taken, detail))
    res = problem.finish(b, solver="ipopt-reduced", beta0=start.beta,
                         iterations=iterations + taken, evaluations=oracle.evaluations + taken,
                         lyapunov_solves=oracle.lyapunov_solves + start.lyapunov_solves
                         + solves, wall_s=time.perf_counter() - t0, converged=inside,
                         stop_reason="converged" if inside else "beyond-margin",
                         stop_detail=detail, start=start.source,
                         phases=stages, history=tuple(history), margin=margin, state=st)
    if not res.stable:
        raise SolverError(f"IPOPT (reduced space) stopped at an unstable beta {b.tolist()}")
    return res


def _stalled(problem, start, history, oracle, margin, lo, hi, iterations, phases, box, t0):
    """The result of a run stopped by the stall test: its best iterate, converged to J's
    accuracy (stop reason ``"rounding-level"``) where :func:`newton_decrement` certifies it
    (positive definite Hessian, no coefficient on the box, away from the margin), else not
    converged (``"no-decrease"``), with the reason."""
    best = min((r for r in history if np.isfinite(r.J)), key=lambda r: r.J)
    beta = np.asarray(best.beta, dtype=float)
    st = problem.state(beta)
    on_box = _at_bounds(beta, lo, hi)
    near = st.simulator_spectral_radius > near_margin(margin)
    dec = None if on_box or near else newton_decrement(problem, st)
    converged = dec is not None and dec <= STATIONARY_RTOL
    what = (f"IPOPT stopped: J fell by less than {STALL_RTOL:g} (relative) in {STALL_ITER} "
            f"iterations; the answer is the best iterate ({best.iteration})")
    if converged:
        detail = (f"{what}, converged to J's accuracy: there J's Hessian is positive definite "
                  f"and the Newton model predicts a decrease of {dec:.1e} J <= "
                  f"{STATIONARY_RTOL:g} J (|grad J| {best.gradient_norm:.1e}, at its rounding "
                  f"level)")
    else:
        why = ("coefficients on the box" if on_box else "near the margin" if near
               else "J's Hessian is not positive definite" if dec is None
               else f"the Newton model predicts a decrease of {dec:.1e} J > "
                    f"{STATIONARY_RTOL:g} J")
        detail = f"{what}, not a certified minimum ({why})"
    res = problem.finish(beta, solver="ipopt-reduced", beta0=start.beta,
                 iterations=iterations, evaluations=oracle.evaluations,
                 lyapunov_solves=oracle.lyapunov_solves + start.lyapunov_solves
                 + problem.n_params * len(problem.problems),
                 wall_s=time.perf_counter() - t0, converged=converged,
                 stop_reason="rounding-level" if converged else "no-decrease",
                 stop_detail=detail, start=start.source,
                 phases=_phases(phases, iterations, detail), on_bounds=on_box,
                 bounds=box, history=tuple(history), margin=margin, state=st)
    if not res.stable:
        raise SolverError(f"IPOPT (reduced space) stalled at an unstable beta {beta.tolist()}")
    return res
