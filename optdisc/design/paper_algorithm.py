"""The iterative design algorithm of the paper's Section III (steps 1-5, Eqs. 62-67).

1. Start from a stable beta_0 (:func:`optdisc.design.start.resolve_start`).
2. Solve the two Lyapunov equations for P (Eq. 46) and L (Eq. 62) at beta_k.
3. Form the gradient g (Eq. 63, adjoint) and the matrix H of Eq. (65) (with the factor 2, see
   :mod:`optdisc.fidelity`: H is the Hessian of the Lagrangian with P and L frozen).
4. Step ``beta_{k+1} = beta_k - eps H^{-1} g`` (Eq. 66) with ``eps = 1, 1/2, 1/4, ...``
   until J decreases and ``Phi_bar(beta_{k+1})`` is stable (Eq. 67), with its simulator
   spectral radius at most ``1 - margin`` (the design margin of
   :func:`optdisc.design.checks.design_margin`; the paper asks for stability only).
5. Stop when the relative decrease of J is below ``rtol`` or ``||g||_inf <= gtol J_ref``
   (converged; J_ref is J at the start, see :mod:`optdisc.design.scale`), at ``max_iter``
   (not converged) or when eps underflows ``eps_min``.

Safeguard (not in the paper): the Lemma makes H positive definite only when {Phi_bar, Z} is
controllable and {M, Phi_bar} observable. If the Cholesky factorization of H fails, we use
``H + mu I`` with ``mu = 2 |lambda_min(H)| + 1e-10 ||H||`` (a Levenberg-Marquardt shift, still a
descent direction); each such iteration is counted and named in the result's notes.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla

from ..problem.augmented import DesignProblem
from .checks import MARGIN, margin_note
from .objective import Objective, as_objective
from .options import Callback, Count, Flag, Real, option
from .result import DesignResult, IterationRecord
from .scale import reference_J
from .start import resolve_start

__all__ = ["solve", "PaperOptions"]


@dataclasses.dataclass(frozen=True)
class PaperOptions:
    """Options of the paper's algorithm (:func:`solve`).

    ``noise``: J = tr(P M) is a small difference of large terms (P and L carry the slow
    input-model mode, which the error does not see), and its rounding noise is about 1e-10
    relative on the rotor; when eps underflows while the predicted decrease ``g^T H^{-1} g`` is
    below ``noise * |J|`` the iteration has reached J's rounding level and counts as converged.
    The floor is also at least ``100 eps sum|P_ij M_ij|`` (the rounding of the sum ``tr(P M)``
    itself), which matters when J is tiny against P's entries. ``max_iter`` 10000: the
    algorithm converges linearly (H of Eq. 65 is not the Hessian of J) and needs thousands of
    iterations on the rotor at low frame rates. ``rtol`` 1e-13 and ``gtol`` 1e-10 are far
    tighter than the 1e-6 agreement in J the solvers are required to reach, so that the answer
    is limited by the optimum, not by the stopping rule.
    """

    max_iter: int = option(10000, "iteration limit", Count(), cli="--max-iter")
    rtol: float = option(1e-13, "converged when the relative decrease of J is at most this",
                         Real(0.0))
    gtol: float = option(1e-10, "converged when the gradient's largest entry is at most gtol "
                         "J_ref (J_ref: J at the start)", Real(0.0))
    eps_min: float = option(2.0 ** -40, "smallest step length of the halving line search",
                            Real(0.0, strict=True))
    noise: float = option(1e-9, "relative rounding level of J: a step-size underflow below it "
                          "counts as converged", Real(0.0))
    auto_start: bool = option(False, "search a stable start when beta0 is unstable (False: an "
                              "unstable beta0 raises)", Flag(), cli="--auto-start")
    progress: Callable | None = option(None, "called with each IterationRecord", Callback())
    margin: float | None = option(None, "design margin: the simulator spectral radius stays at "
                                  "or below 1 - margin (default: design_margin)",
                                  MARGIN, cli="--margin")


def _direction(H: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, bool]:
    """``H^{-1} g`` and whether the safeguard shift was needed."""
    try:
        c = sla.cho_factor(H)
        return sla.cho_solve(c, g), False
    except (np.linalg.LinAlgError, ValueError):
        w = np.linalg.eigvalsh(0.5 * (H + H.T))
        mu = 2.0 * abs(float(w.min())) + 1e-10 * float(np.max(np.abs(w)) or 1.0)
        return np.linalg.solve(H + mu * np.eye(H.shape[0]), g), True


def solve(problem: DesignProblem | Objective, beta0, options: PaperOptions) -> DesignResult:
    """Minimize J over beta by the paper's algorithm.

    Parameters
    ----------
    problem : DesignProblem or Objective
        J of one problem, or a weighted sum of J (:mod:`optdisc.design.objective`: the
        gradient and the Eq. 65 matrix of a sum are the sums of the points')
    beta0 : array_like or None
        Stable starting point; ``None``: the automatic stable start.
    options : PaperOptions
        Checked options (:func:`optdisc.design.registry.parse_options`).

    Raises
    ------
    UnstableDesignError, NoStableStartError
        No stable start (see :func:`optdisc.design.start.resolve_start`).
    """
    max_iter = options.max_iter
    rtol, gtol, eps_min = float(options.rtol), float(options.gtol), float(options.eps_min)
    progress = options.progress
    problem = as_objective(problem)
    margin = problem.margin(options.margin)
    per_state = 2 * len(problem.problems)  # Lyapunov solves of one state

    t0 = time.perf_counter()
    start = resolve_start(problem, beta0, auto_start=options.auto_start)
    beta = start.beta.copy()
    gscale = gtol * reference_J(start.J)  # the gradient test, relative to J's scale
    lyap = start.lyapunov_solves
    evals = 0
    history = []
    shifted = 0
    converged = False
    reason, detail, notes = "iteration-limit", f"iteration limit ({max_iter}) reached", []
    it = 0
    state = problem.state(beta)
    J, g = problem.value_and_gradient(state)
    hessian = problem.eq65_matrix(state)
    lyap += per_state
    evals += 1
    eps = float("nan")
    while True:
        gnorm = float(np.max(np.abs(g))) if g.size else 0.0
        rec = IterationRecord(it, J, gnorm, eps, tuple(float(v) for v in beta))
        history.append(rec)
        if progress is not None:
            progress(rec)
        if gnorm <= gscale:
            converged, reason = True, "converged"
            detail = f"gradient norm {gnorm:.3g} <= gtol J_ref"
            break
        if it >= max_iter:
            break
        d, was_shifted = _direction(hessian, g)
        shifted += was_shifted
        eps = 1.0
        while True:
            trial = beta - eps * d
            if problem.simulator_radius(trial) > 1.0 - margin:
                Jt = float("inf")  # beyond the design margin: rejected like instability
            else:
                Jt = problem.cost(trial)  # inf when Phi_bar(trial) is unstable (Eq. 67)
                lyap += np.isfinite(Jt) * len(problem.problems)
            evals += 1
            if Jt < J:
                break
            eps *= 0.5
            if eps < eps_min:
                break
        if eps < eps_min:
            predicted = float(g @ d)
            floor = max(float(options.noise) * abs(J),
                        100.0 * np.finfo(float).eps * problem.rounding_magnitude(state))
            if predicted <= floor:
                converged, reason = True, "rounding-level"
                detail = (f"J at its rounding level: step size underflow with predicted "
                          f"decrease {predicted:.3g} <= rounding floor {floor:.3g}, "
                          f"gradient norm {gnorm:.3g}")
                break
            converged, reason = False, "no-decrease"
            detail = (f"step size underflow (eps < {eps_min:g}) at iteration {it}: J cannot be "
                      f"decreased along the Eq. (66) direction; gradient norm {gnorm:.3g}")
            rho_sim = problem.simulator_radius(beta)
            if margin_note(rho_sim, margin):
                notes.append("the step leaves the design margin: this algorithm has no "
                             "constraint step; the ipopt-reduced solver imposes the margin")
            break
        it += 1
        beta = trial
        state = problem.state(beta)
        Jn, g = problem.value_and_gradient(state)
        hessian = problem.eq65_matrix(state)
        lyap += per_state
        evals += 1
        if abs(J - Jn) <= rtol * abs(J):
            gn = float(np.max(np.abs(g))) if g.size else 0.0
            history.append(IterationRecord(it, Jn, gn, eps, tuple(float(v) for v in beta)))
            if progress is not None:
                progress(history[-1])
            rel = abs(J - Jn) / abs(J)
            converged, reason = True, "converged"
            detail = f"relative change in J {rel:.3g} <= rtol"
            break
        J = Jn
    if shifted:
        notes.append(f"H not positive definite in {shifted} iteration(s): shifted H + mu I "
                     "used")
    wall = time.perf_counter() - t0
    return problem.finish(beta, solver="paper", beta0=start.beta, iterations=it,
                  evaluations=evals, lyapunov_solves=lyap, wall_s=wall, converged=converged,
                  stop_reason=reason, stop_detail=detail, start=start.source, notes=notes,
                  history=tuple(history), margin=margin)
