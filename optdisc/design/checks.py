"""The Lemma's conditions at a design and the common finishing step of every solver."""

from __future__ import annotations

import warnings

import numpy as np

from ..fidelity import STABILITY_MARGIN, AdjointState, cost_and_gradient, evaluate
from ..problem.augmented import DesignProblem
from .options import Real
from .result import DesignResult, IterationRecord, Phase

__all__ = [
    "warn_lemma",
    "LemmaWarning",
    "pbh_margins",
    "is_controllable",
    "is_observable",
    "lemma_conditions",
    "finish",
    "check_margin",
    "design_margin",
    "margin_note",
    "SLOWDOWN",
    "MARGIN_FLOOR",
    "MARGIN",
    "PBH_RTOL",
]

#: Relative tolerance of the PBH rank tests. For each eigenvalue ``lam`` of ``Phi_bar`` we take
#: the smallest singular value of ``[Phi_bar - lam I, Z^(1/2)]`` divided by its largest one. A
#: backward-stable SVD of an N-by-(N+r) matrix is exact only to about ``N * eps`` relative, so
#: a ratio below ``10 * N * eps`` (about 4e-14 for the rotor's N = 17) cannot be told from
#: zero and the rank is declared deficient. Measured on the rotor: the structurally
#: uncontrollable/unobservable modes give ratios of 1e-22, every other mode 1e-12 or more (the
#: single input-model noise source reaches the plant through a long, weak chain).
PBH_RTOL = 10.0 * np.finfo(float).eps


#: The default design margin lets no simulator mode decay more than this many times slower
#: than the plant's slowest mode: a design keeps its simulator spectral radius at or below
#: ``1 - margin`` with ``margin = (1 - exp(-sigma dt)) / SLOWDOWN`` (``sigma`` the slowest
#: decay rate of the linearized plant, ``-max Re lambda``), and never below
#: ``MARGIN_FLOOR``. On some families J's infimum lies on the stability boundary: the free
#: two-step family on the rotor at 25 Hz drives B0 + B1 of the flap rate to 0, which leaves
#: that state an undamped mode (``z = 1``) the input does not excite, so J keeps falling
#: towards it. Such a formula holds for ever any offset a nonlinearity or a restart puts into
#: that state; near it J's error grows like ``eps / (1 - rho)`` (at ``1 - 1e-9`` the
#: dual-trace estimate is 1.6e-7 J, failing the 1e-9 guard) and its derivatives like powers
#: of ``1 / (1 - rho)``, so IPOPT's steps fail (``Error_In_Step_Computation`` at a margin of
#: 1e-6 on that case; it converges at 1e-4 and above). On the rotor (sigma = 0.69 rad/s) the
#: default is 2.7e-4 at 25 Hz: a mode time constant of at most 144 s.
SLOWDOWN = 100.0

#: The smallest design margin (ten times the stability margin of :func:`optdisc.is_stable`).
MARGIN_FLOOR = 10.0 * STABILITY_MARGIN

#: The values the ``margin`` option of a solver takes.
MARGIN = Real(MARGIN_FLOOR, 0.5)

#: A margin constraint counts as active when the answer's simulator radius exceeds
#: ``1 - _ACTIVE_FACTOR * margin`` (IPOPT's barrier leaves an active constraint a few per
#: cent of the margin inside).
_ACTIVE_FACTOR = 1.5


def check_margin(margin) -> float | None:
    """A design margin given by the caller: ``None`` (the default of :func:`design_margin`)
    or a number in ``[MARGIN_FLOOR, 0.5]`` (:data:`MARGIN`: the simulator spectral radius is
    kept at or below ``1 - margin``)."""
    return None if margin is None else MARGIN.check(margin, "margin")


def design_margin(problem: DesignProblem, margin=None) -> float:
    """The design margin of ``problem``: ``margin`` when given (checked), else
    ``max((1 - exp(-sigma dt)) / SLOWDOWN, MARGIN_FLOOR)`` (see :data:`SLOWDOWN`)."""
    given = check_margin(margin)
    if given is not None:
        return given
    A = problem.plant.A
    sigma = -float(np.max(np.linalg.eigvals(A).real)) if A.size else 1.0 / problem.dt
    return max(-float(np.expm1(-sigma * problem.dt)) / SLOWDOWN, MARGIN_FLOOR)


def margin_note(rho_sim: float, margin: float) -> str:
    """The note on an answer on the margin constraint (empty when it is inactive)."""
    if rho_sim < 1.0 - _ACTIVE_FACTOR * margin:
        return ""
    return (f"on the simulator margin (spectral radius {rho_sim:.12g}, limit 1 - {margin:g}):"
            " J falls towards the stability boundary, the answer is the best formula whose "
            "modes all decay by the margin per frame")


class LemmaWarning(UserWarning):
    """A condition of the paper's Lemma (which makes the Eq. 65 matrix positive definite)
    fails at a design.

    Attributes
    ----------
    solver : str
    fs : float
        Frame rate of the design, Hz.
    failed : tuple of str
        The failing conditions, e.g. ``("{Phi_bar, Z} is not controllable",)``.
    """

    def __init__(self, solver: str, fs: float, failed):
        self.solver, self.fs, self.failed = str(solver), float(fs), tuple(failed)
        super().__init__(self.describe((self.fs,)))

    def __reduce__(self):  # picklable (e.g. from a worker process) despite the signature
        return type(self), (self.solver, self.fs, self.failed)

    def describe(self, rates) -> str:
        """The warning's text for the frame rates ``rates`` (Hz)."""
        at = ", ".join(f"{f:g}" for f in rates)
        return (f"{self.solver} design at fs = {at} Hz: the Lemma's condition fails ("
                + "; ".join(self.failed)
                + "), so the Eq. (65) matrix is not guaranteed positive definite")


def _sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """A factor ``R`` with ``R R^T = Q`` for symmetric PSD ``Q`` (tiny eigenvalues dropped)."""
    Q = 0.5 * (Q + Q.T)
    w, V = np.linalg.eigh(Q)
    top = max(float(np.max(np.abs(w))) if w.size else 0.0, 0.0)
    keep = w > PBH_RTOL * Q.shape[0] * top
    return V[:, keep] * np.sqrt(w[keep])


#: Largest size of ``F`` whose PBH tests take one batched SVD call; above it one call per
#: eigenvalue (a batch of many large complex matrices costs more than the calls it saves).
_PBH_BATCH_MAX_N = 64


def _smallest_largest(F: np.ndarray, R: np.ndarray, lam: np.ndarray):
    """Largest and smallest singular values of ``[F - lam_i I, R]`` for every ``lam_i``: one
    batched SVD up to size :data:`_PBH_BATCH_MAX_N`, else one call per eigenvalue; in real
    arithmetic when ``F``, ``R`` and ``lam`` are real."""
    n = F.shape[0]
    dtype = float if np.isrealobj(lam) else complex
    if n <= _PBH_BATCH_MAX_N:
        stack = np.empty((lam.size, n, n + R.shape[1]), dtype=dtype)
        stack[:, :, :n] = F[None, :, :] - lam[:, None, None] * np.eye(n)
        stack[:, :, n:] = R[None, :, :]
        s = np.linalg.svd(stack, compute_uv=False)
        return s[:, 0], s[:, -1]
    top, low = np.empty(lam.size), np.empty(lam.size)
    for i, lm in enumerate(lam):
        s = np.linalg.svd(np.hstack([F - lm * np.eye(n), R]), compute_uv=False)
        top[i], low[i] = s[0], s[-1]
    return top, low


def pbh_margins(F: np.ndarray, Q: np.ndarray,
                eigenvalues: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """PBH margins of the pair ``{F, Q^(1/2)}``: for every eigenvalue ``lam`` of ``F`` the ratio
    of the smallest to the largest singular value of ``[F - lam I, Q^(1/2)]``
    (``eigenvalues``: F's, when the caller has them, e.g. those of ``F^T`` for the dual test).

    For real ``F`` the real eigenvalues take real SVDs, and of a complex conjugate pair only
    the member with positive imaginary part takes one: ``[F - conj(lam) I, R]`` is the
    conjugate of ``[F - lam I, R]``, with the same singular values.

    Returns
    -------
    margins, eigenvalues : numpy.ndarray
    """
    R = _sqrt_psd(Q)
    lam = np.linalg.eigvals(F) if eigenvalues is None else np.asarray(eigenvalues)
    if not lam.size:
        return np.empty(0), lam
    top, low = np.empty(lam.size), np.empty(lam.size)
    if np.isrealobj(F):
        real = lam.imag == 0
        upper = lam.imag > 0
        for sel, values in ((real, lam.real), (upper, lam)):
            if np.any(sel):
                top[sel], low[sel] = _smallest_largest(F, R, values[sel])
        lower = np.flatnonzero(lam.imag < 0)
        partner = {complex(v): i for i, v in zip(np.flatnonzero(upper), lam[upper])}
        alone = []
        for i in lower:
            j = partner.get(complex(np.conj(lam[i])))
            if j is None:
                alone.append(i)  # no exact conjugate (not from a real eigensolver)
            else:
                top[i], low[i] = top[j], low[j]
        if alone:
            top[alone], low[alone] = _smallest_largest(F, R, lam[alone])
    else:
        top, low = _smallest_largest(F, R, lam)
    out = np.where(top > 0, low / np.where(top > 0, top, 1.0), 0.0)
    return out, lam


def _controllable(margins: np.ndarray, n: int) -> bool:
    return bool(np.all(margins > PBH_RTOL * n))


def is_controllable(F: np.ndarray, Q: np.ndarray) -> bool:
    """``{F, Q}`` controllable (PBH rank test, relative tolerance ``PBH_RTOL * N``)."""
    margins, _ = pbh_margins(F, Q)
    return _controllable(margins, F.shape[0])


def is_observable(Q: np.ndarray, F: np.ndarray) -> bool:
    """``{Q, F}`` observable: ``{F^T, Q}`` controllable."""
    return is_controllable(F.T, Q)


def _all_controllable(F: np.ndarray, Q: np.ndarray, lam: np.ndarray) -> bool:
    """:func:`is_controllable` with ``F``'s eigenvalues ``lam`` given, stopping at the first
    eigenvalue that fails: above :data:`_PBH_BATCH_MAX_N` each eigenvalue takes its own SVD
    (the same call as :func:`pbh_margins`, so the same margins), smallest ``|lam|`` first
    (the formulas' structural modes at 0, which fail for the two-step families); at or below
    it, :func:`pbh_margins`' batch."""
    n = F.shape[0]
    if n <= _PBH_BATCH_MAX_N or not np.isrealobj(F):
        return _controllable(pbh_margins(F, Q, eigenvalues=lam)[0], n)
    R = _sqrt_psd(Q)
    seen = {complex(v) for v in lam[lam.imag > 0]}
    tests = [v for v in lam if v.imag > 0 or v.imag == 0
             or complex(np.conj(v)) not in seen]  # one of each conjugate pair
    for v in sorted(tests, key=abs):
        value = np.asarray([v.real]) if v.imag == 0 else np.asarray([v])
        top, low = _smallest_largest(F, R, value)
        margin = low[0] / top[0] if top[0] > 0 else 0.0
        if not margin > PBH_RTOL * n:
            return False
    return True


def lemma_conditions(problem: DesignProblem, beta) -> tuple[bool, bool]:
    """The Lemma's conditions at ``beta``: ``({Phi_bar, Z} controllable, {M, Phi_bar}
    observable)`` (one eigenvalue decomposition serves both tests: ``Phi_bar^T`` has the
    eigenvalues of ``Phi_bar``; each test stops at its first failing eigenvalue,
    :func:`_all_controllable`)."""
    F = problem.phibar(beta)
    lam = np.linalg.eigvals(F)
    return _all_controllable(F, problem.Z, lam), _all_controllable(F.T, problem.M, lam)


def warn_lemma(result: DesignResult) -> None:
    """Issue a :class:`LemmaWarning` when a condition of the Lemma fails at a stable design
    ``result`` (for the solvers that check the Lemma,
    :attr:`optdisc.design.registry.SolverSpec.lemma_checks`; for the others the result's
    ``controllable`` and ``observable`` fields carry the conditions)."""
    if not result.stable or (result.controllable and result.observable):
        return
    failed = []
    if not result.controllable:
        failed.append("{Phi_bar, Z} is not controllable")
    if not result.observable:
        failed.append("{M, Phi_bar} is not observable")
    warnings.warn(LemmaWarning(result.solver, result.fs, failed), stacklevel=3)


def finish(
    problem: DesignProblem,
    beta,
    *,
    solver: str,
    beta0,
    iterations: int,
    evaluations: int,
    lyapunov_solves: int,
    wall_s: float,
    converged: bool,
    stop_reason: str,
    stop_detail: str,
    start: str = "",
    phases=(),
    notes=(),
    on_bounds=(),
    bounds=(),
    history=(),
    margin: float | None = None,
    state: AdjointState | None = None,
) -> DesignResult:
    """Assemble the :class:`DesignResult` of any solver at its answer ``beta``.

    J, e_ss2 and e_t2 are recomputed by :func:`optdisc.fidelity.evaluate` (so every solver is
    judged by the same code), the gradient norm by the adjoint, and the Lemma's conditions by
    PBH rank tests (:func:`warn_lemma` warns of a failing one for the solvers that check the
    Lemma; the result's fields carry them for all). An unstable ``beta`` is
    returned with ``stable=False``, ``J = inf``, ``converged=False`` and the stop reason
    ``"unstable"``; the solvers raise before that happens, this is only a last line of
    defence. An answer whose simulator spectral radius exceeds ``1 - margin / 2`` (``margin``
    default :func:`design_margin`) is not converged, with the stop reason
    ``"beyond-margin"``: it lies beyond the design margin (a solver that does not impose it
    ran into the boundary). ``state``, the solver's :class:`~optdisc.fidelity.AdjointState` at
    ``beta`` when it has one, saves the gradient's two Lyapunov solves (it is ignored at any
    other beta).

    ``stop_reason`` is a key of :data:`~optdisc.design.result.STOP_REASONS`, ``stop_detail``
    the solver's account of it; ``phases`` (default: one phase of ``solver``) are the
    :class:`~optdisc.design.result.Phase` records of the solvers that ran, the last one's
    reason ``stop_detail``; ``on_bounds`` the indices of the coefficients on a bound of the box
    ``bounds``.
    """
    margin = design_margin(problem, margin)
    b = problem.check_beta(beta)
    b0 = problem.check_beta(beta0)
    fid = evaluate(problem, b)
    notes = [str(n) for n in notes]
    if fid.stable:
        at = state if state is not None and np.array_equal(state.beta, b) else None
        sens = cost_and_gradient(problem, b, with_hessian=False, state=at)
        gnorm = float(np.max(np.abs(sens.gradient))) if sens.gradient.size else 0.0
        ctrb, obsv = lemma_conditions(problem, b)
        J, e_ss2, e_t2 = float(fid.J), float(fid.e_ss2), float(fid.e_t2)
    else:
        gnorm, ctrb, obsv = float("nan"), False, False
        J = e_ss2 = e_t2 = float("inf")
        converged, stop_reason = False, "unstable"
        notes.append(f"the answer is UNSTABLE (spectral radius {fid.spectral_radius:.6g} >= "
                     f"1 - {STABILITY_MARGIN:g})")
    if fid.stable:
        if fid.simulator_spectral_radius > 1.0 - 0.5 * margin:
            converged, stop_reason = False, "beyond-margin"
            notes.append(f"the answer lies beyond the design margin (simulator spectral "
                         f"radius {fid.simulator_spectral_radius:.12g} > 1 - {margin:g}): J "
                         "falls towards the stability boundary")
        elif margin_note(fid.simulator_spectral_radius, margin):
            notes.append(margin_note(fid.simulator_spectral_radius, margin))
    hist = tuple(h if isinstance(h, IterationRecord) else IterationRecord(*h) for h in history)
    names = tuple(problem.parameter_names)
    phases = tuple(phases) or (Phase(solver, int(iterations), str(stop_detail)),)
    fam = problem.family
    return DesignResult(
        beta=b, state_names=tuple(problem.state_names), J=J, e_ss2=e_ss2, e_t2=e_t2,
        stable=bool(fid.stable), spectral_radius=float(fid.spectral_radius),
        simulator_spectral_radius=float(fid.simulator_spectral_radius), solver=solver,
        iterations=int(iterations), evaluations=int(evaluations),
        lyapunov_solves=int(lyapunov_solves), wall_s=float(wall_s), converged=bool(converged),
        gradient_norm=gnorm, controllable=ctrb, observable=obsv,
        fs=float(problem.fs), steps=int(problem.steps), beta0=b0, history=hist,
        parameter_names=names, J_error_bound=fid.J_error_bound,
        family=str(fam.name), order=int(fam.order), structure=str(fam.structure),
        coefficients=np.asarray(fam.coefficients(b, problem.n), dtype=float),
        start=str(start), phases=phases, on_bounds=tuple(names[i] for i in on_bounds),
        bounds=tuple(float(v) for v in bounds), stop_reason=str(stop_reason),
        stop_detail=str(stop_detail), notes=tuple(notes),
        J_linearization_error=fid.J_linearization_error,
    )
