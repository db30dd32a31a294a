"""The fidelity measure J (Eqs. 35-46) of a formula with coefficients beta, its gradient
(adjoint, Eq. 62-63) and the matrix of Eq. (65).

Weight of tr{M'} (reading 3 of docs/paper.md). From Eq. (4), ``J = (1 - a) e_ss^2 + a e_t^2`` with
``e_ss^2 = [tr(P_ss M) + tr M'] / dt`` (Eq. 37) and ``e_t^2 = tr(P_t M)`` (Eq. 44). The
Lyapunov equation is linear in its constant term, so ``P = (1 - a)/dt P_ss + a P_t`` solves
Eq. (46) and ``J = tr(P M) + (1 - a)/dt tr M'``. Eq. (45) prints ``a/dt``; that contradicts
Eqs. (4) and (37) and is a misprint. (With the paper's alpha = 1 and no noise the term is 0.)

Gradient (reading 5 of docs/paper.md). With ``Phi_bar = Phi + Pi B N``, ``dPhi_bar/dbeta_i =
Pi e_i e_i^T N``; differentiating the Lagrangian (59) with ``L`` from Eq. (62) gives
``dJ/dbeta_i = 2 [Pi^T L Phi_bar P N^T]_ii = 2 [Pi^T L Phi P N^T + (Pi^T L Pi) B (N P N^T)]_ii``:
the ``⊗`` of the printed Eq. (63) is the coefficient matrix B. Holding P and L fixed, the
second derivative is ``2 (Pi^T L Pi)_ij (N P N^T)_ij``; Eq. (65) drops the factor 2 that
matches the factor 2 of Eq. (63). We keep it, so a full step ``epsilon = 1`` in Eq. (66) is the
Newton step of the Lagrangian with P and L frozen.

Accuracy guard. Every J this module returns has passed :func:`check_accuracy`: each Lyapunov
solution has a residual below ``RESIDUAL_RTOL`` relative to its data, is finite and symmetric
positive semidefinite to rounding, and ``J``, ``e_ss^2`` and ``e_t^2`` are finite and
non-negative to rounding. :func:`evaluate` also estimates the error of J: ``J = tr(P M)``
equals its dual ``tr(L Q)`` in exact arithmetic (``L`` the adjoint of Eq. 62, from an
independent solve), so their gap plus the rounding of both traces (each summed with one
rounding, ``math.fsum``) and of P's entries is the estimate, and it must
stay below ``ACCURACY_RTOL * J``. (The first-order effect ``tr(R L)`` of the residual ``R`` is
not used: evaluated in floating point, ``R`` is dominated by its own rounding and overstates
the error a hundredfold on stiff plants.) The estimate is checked against 50-digit
computations in the tests.
A failure raises :class:`~optdisc.errors.NumericalAccuracyError` naming the residual and the
mode of ``Phi_bar`` closest to the unit circle. The design path (:func:`adjoint_state`, which
has P and L) applies the same estimate to every iterate, so that the solvers cut their steps
back where J cannot be computed to ``ACCURACY_RTOL`` instead of ending on an answer that
:func:`evaluate` refuses (:func:`cost`, J alone, checks the residual only).

J's error from the linearization. That estimate is J's error given ``A, B, C, D``. Where the
plant's Jacobians are central differences (an FMU without directional derivatives,
:meth:`optdisc.model.fmi.FmuPlant.linearize`) they carry their own error, estimated entry by
entry; :func:`evaluate` then also computes J with the derivatives by each state and input
(a column of ``[[A, B], [C, D]]``) moved by their estimates towards the lower-order
difference (:attr:`DesignProblem.displaced
<optdisc.problem.augmented.DesignProblem.displaced>`, one more problem and Lyapunov solve per
state and input), reports the sum of the changes' magnitudes as
:attr:`Fidelity.J_linearization_error` and refuses a J whose estimate exceeds
:data:`LINEARIZATION_RTOL` of J. Both the changes and J scale alike with the plant's
outputs, so the verdict does not depend on their units. It is an estimate, not a bound (the
errors within a column may partly cancel in J); the tests check it against the J of exact
Jacobians.

Two solvers. :func:`evaluate`, whose J is the one reported, sums the Lyapunov equations of
all of ``Phi_bar`` at once (:class:`~optdisc.numerics.lyapunov.DiscreteLyapunov`). On large problems
(augmented size from :data:`BLOCK_SOLVE_MIN_SIZE`), and on small ones whose block equations
are all solved directly (at most :data:`~optdisc.numerics.lyapunov.KRONECKER_MAX_UNKNOWNS` unknowns
each), the design iterations (:func:`cost`, :func:`adjoint_state`, :func:`cost_and_gradient`
and the exact Hessian) solve them block by block
(:class:`~optdisc.numerics.lyapunov.TriangularLyapunov`): the beta-independent exact block once per
problem, then a Sylvester and a simulator-sized equation (J and gradient 2.7 times faster on
the 50-state benchmark plant, a whole design iteration with its exact Hessian 7.6 times
faster at augmented size 101). The block solve forms the simulator block from
large terms that cancel when an exact mode is nearly marginal (an input pole of -1e-5 rad/s
at 35 Hz: 1 - rho = 2.9e-7): there its J differs from the whole-matrix sum by 3e-10
relative, against 4e-11 between that sum's primal and dual values. That is far inside what
an optimizer needs, and every design's reported J comes from :func:`evaluate`.

Spectral radii. ``Phi_bar`` is block upper triangular: the simulator block (the rows and
columns of ``x_hat`` and its history) above the exactly discretized prefilter, plant, input
model and input history. Its eigenvalues are those of the two diagonal blocks, so
``spectral_radius`` (all of ``Phi_bar``, which decides stability) is the larger of
``simulator_spectral_radius`` (the formula applied to the linearized plant: the simulator's own
margin) and the radius of the exact block (``exp(lambda dt)`` of the slowest continuous mode).
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from ..errors import (
    DimensionError,
    NumericalAccuracyError,
    NumericalOverflowError,
    UnstableDesignError,
)
from ..numerics.lyapunov import (
    KRONECKER_MAX_UNKNOWNS,
    STABILITY_MARGIN,
    DiscreteLyapunov,
    TriangularLyapunov,
    _block_index,
    is_stable,
    solve_dlyap,
    spectral_radius,
)
from ..numerics.threads import sized_by
from ..problem.augmented import DesignProblem, check_problem

__all__ = [
    "exact_hessian",
    "Fidelity",
    "FIDELITY_KEYS",
    "Sensitivity",
    "AdjointState",
    "adjoint_state",
    "evaluate",
    "cost",
    "cost_and_gradient",
    "value_and_gradient",
    "newton_matrix",
    "eq65_matrix",
    "hessian_at",
    "block_radii",
    "spectral_radius",
    "solve_dlyap",
    "STABILITY_MARGIN",
    "is_stable",
    "simulator_spectral_radius",
    "simulator_radius_derivatives",
    "check_accuracy",
    "RESIDUAL_RTOL",
    "ACCURACY_RTOL",
    "LINEARIZATION_RTOL",
    "BLOCK_SOLVE_MIN_SIZE",
]

#: Largest residual ``|F X F^T - X + Q|_max`` of a Lyapunov solution, relative to its data
#: ``|F|_max^2 |X|_max + |Q|_max``. The doubling sum leaves about ``N eps`` (1e-15 on the
#: rotor); 1e-11 leaves a margin for large, slowly decaying problems while flagging a solve
#: that has lost digits.
RESIDUAL_RTOL = 1e-11

#: Relative accuracy that a reported J must have (first-order error bound, see above).
ACCURACY_RTOL = 1e-9

#: Relative accuracy that a reported J must have against the plant's own equations where its
#: Jacobians are central differences (an FMU without directional derivatives): J's estimated
#: error from the linearization (:attr:`Fidelity.J_linearization_error`) above this fraction
#: of J means the equations are too rough (tables, internal solvers, noise) for J to be
#: trusted. Smooth equations stay far below it (estimates of 7e-10 and 5e-10 of J on the
#: rotor's and the Aerosonde's FMUs).
LINEARIZATION_RTOL = 1e-6

_EPS = np.finfo(float).eps

def simulator_spectral_radius(problem: DesignProblem, F: np.ndarray) -> float:
    """Spectral radius of the simulator block of ``Phi_bar`` (``x_hat`` and its history).

    Raises
    ------
    DimensionError
        ``F`` is not an N x N matrix, N the problem's augmented size.
    """
    if getattr(F, "shape", None) != (problem.size, problem.size):
        check_problem(problem)
        raise DimensionError(
            f"F must be Phi_bar of the problem: a {problem.size} x {problem.size} matrix (the "
            f"augmented state), got {type(F).__name__} of shape {getattr(F, 'shape', None)}")
    idx = problem.layout.simulator
    return spectral_radius(F[_block_index(idx, idx)])  # a view where idx is a range


@sized_by
def simulator_radius_derivatives(problem: DesignProblem,
                                 beta) -> tuple[float, np.ndarray, np.ndarray]:
    """The simulator spectral radius at ``beta``, its gradient and its Hessian over the
    coefficients.

    Perturbation of the dominant eigenvalue ``lam`` of the simulator block ``S`` (right and
    left eigenvectors ``v``, ``u`` with ``u^H v = 1``): ``dS/dbeta_i = e_r nu_i^T`` (row ``r``
    of coefficient ``i``, ``nu_i^T`` its row of N on the simulator columns), so with
    ``x_i = conj(u_r)`` and ``y_i = nu_i^T v``, ``dlam/dbeta_i = x_i y_i`` and
    ``d2lam/dbeta_i dbeta_j = x_i y_j T_ij + x_j y_i T_ji`` with ``T_ij = nu_i^T Q e_rj`` and
    ``Q`` the reduced resolvent of ``lam`` (``(lam I - S) Q = I - v u^H``, ``u^H Q = 0``: the
    second-order perturbation of a simple eigenvalue). ``Q`` comes from the bordered system
    ``[[lam I - S, v], [u^H, 0]]``, which stays well conditioned when other eigenvalues are
    multiple (the spurious roots at 0 of the classical members). With ``rho = |lam|``:
    ``drho = Re(conj(lam) dlam) / rho``, ``d2rho = [Re(conj(dlam_i) dlam_j + conj(lam)
    d2lam_ij) - drho_i drho_j] / rho``. Where the dominant eigenvalue is multiple, or two of
    different modulus tie, the radius is not differentiable: the derivatives are then those
    of one of them (the Hessian 0 where the bordered system is singular).
    """
    b = check_problem(problem).check_beta(beta)
    idx = problem.layout.simulator
    F = problem.phibar(b)
    S = F[np.ix_(idx, idx)]
    if not S.size:
        return 0.0, np.zeros(b.size), np.zeros((b.size, b.size))
    w, vl, vr = scipy.linalg.eig(S, left=True, right=True)
    k = int(np.argmax(np.abs(w)))
    lam, u, v = w[k], vl[:, k], vr[:, k]
    rho = float(abs(lam))
    d = np.vdot(u, v)
    if rho == 0.0 or d == 0.0:
        return rho, np.zeros(b.size), np.zeros((b.size, b.size))
    u = u / np.conj(d)  # u^H v = 1
    where = np.full(problem.size, -1)
    where[idx] = np.arange(idx.size)
    r = where[problem.coefficient_rows]
    Nsim = problem.N[:, idx]
    x, y = np.conj(u[r]), Nsim @ v
    dlam = x * y
    grad = np.real(np.conj(lam) * dlam) / rho
    ns = idx.size
    border = np.zeros((ns + 1, ns + 1), dtype=complex)
    border[:ns, :ns] = lam * np.eye(ns) - S
    border[:ns, ns] = v
    border[ns, :ns] = np.conj(u)
    rhs = np.zeros((ns + 1, r.size), dtype=complex)
    rhs[r, np.arange(r.size)] = 1.0
    rhs[:ns] -= np.outer(v, np.conj(u[r]))
    try:
        Z = np.linalg.solve(border, rhs)[:ns]
    except np.linalg.LinAlgError:
        return rho, grad, np.zeros((b.size, b.size))
    T = Nsim @ Z  # T[i, j] = nu_i^T Q e_rj
    half = x[:, None] * y[None, :] * T
    d2lam = half + half.T
    hess = (np.real(np.conj(dlam)[:, None] * dlam[None, :] + np.conj(lam) * d2lam)
            - grad[:, None] * grad[None, :]) / rho
    if not np.all(np.isfinite(hess)):
        hess = np.zeros((b.size, b.size))
    return rho, grad, 0.5 * (hess + hess.T)


def block_radii(problem: DesignProblem, F: np.ndarray) -> tuple[float, float]:
    """The spectral radius of ``F = Phi_bar`` (error coordinates) and of its simulator block,
    from the blocks (the exact block's radius is the problem's, computed once): the design
    path's stability test."""
    rho_sim = simulator_spectral_radius(problem, F)
    return max(rho_sim, problem.exact_part.radius), rho_sim


def _overflow_culprit(problem: DesignProblem, b: np.ndarray, F: np.ndarray) -> str:
    """The largest entry of ``Phi_bar`` (error coordinates) and what sets it (a coefficient
    or the frame's transition), with the largest entries of the data Z and M."""
    ec = problem.error_coordinates
    r, c = np.unravel_index(int(np.argmax(np.abs(F))), F.shape)
    own = np.flatnonzero(problem.coefficient_rows == r)
    parts = np.abs(b[own] * ec.N[own, c]) if own.size else np.zeros(0)
    if parts.size and parts.max() > abs(ec.Phi[r, c]):
        i = int(own[np.argmax(parts)])
        source = (f"set by the coefficient beta[{i}] ({problem.parameter_names[i]!r}) = "
                  f"{b[i]:.3g}")
    else:
        source = "the frame's transition Phi, from the model"
    return (f"the largest entry of Phi_bar is Phi_bar[{r}, {c}] = {F[r, c]:.3g}, {source}; "
            f"|Z|_max = {np.max(np.abs(ec.Z)):.3g}, |M|_max = {np.max(np.abs(ec.M)):.3g}")


@contextlib.contextmanager
def _naming_overflow(problem: DesignProblem, b: np.ndarray, F: np.ndarray):
    """A :class:`NumericalOverflowError` of the Lyapunov solves inside, re-raised with its
    culprit (:func:`_overflow_culprit`)."""
    try:
        yield
    except NumericalOverflowError as exc:
        raise NumericalOverflowError(f"{exc}: {_overflow_culprit(problem, b, F)}") from None


def _worst_mode(F: np.ndarray) -> str:
    ev = np.linalg.eigvals(F) if F.size else np.zeros(0)
    if not ev.size or not np.all(np.isfinite(ev)):
        return "Phi_bar has no finite eigenvalues"
    lam = ev[np.argmax(np.abs(ev))]
    return (f"the mode of Phi_bar closest to the unit circle is {complex(lam):.9g} "
            f"(|z| = {abs(lam):.12g})")


def lyapunov_residual(F: np.ndarray, X: np.ndarray, Q: np.ndarray) -> float:
    """``|F X F^T - X + Q|_max / (|F|_max^2 |X|_max + |Q|_max)`` (0 for an all-zero problem)."""
    return _residual(F, X, Q, float(np.max(np.abs(X))))


def _residual(F: np.ndarray, X: np.ndarray, Q: np.ndarray, xtop: float) -> float:
    """:func:`lyapunov_residual` with ``|X|_max`` given."""
    R = F @ X @ F.T
    R -= X
    R += Q
    scale = float(np.max(np.abs(F))) ** 2 * xtop + float(np.max(np.abs(Q)))
    return float(np.max(np.abs(R))) / scale if scale > 0 else 0.0


def check_accuracy(F: np.ndarray, X: np.ndarray, Q: np.ndarray, what: str) -> None:
    """Raise :class:`NumericalAccuracyError` unless ``X`` solves ``F X F^T - X + Q = 0`` to
    ``RESIDUAL_RTOL`` and is finite, symmetric and positive semidefinite to rounding."""
    top = float(np.max(np.abs(X))) if X.size else 0.0  # NaN or inf if any entry is
    if not math.isfinite(top):
        raise NumericalAccuracyError(
            f"the Lyapunov solution {what} is not finite; {_worst_mode(F)}"
        )
    res = _residual(F, X, Q, top)
    if not res <= RESIDUAL_RTOL:
        raise NumericalAccuracyError(
            f"the Lyapunov solution {what} has a residual {res:.3g} relative to its data (limit "
            f"{RESIDUAL_RTOL:g}); {_worst_mode(F)}"
        )
    if top > 0:
        asym = 0.0 if np.array_equal(X, X.T) else float(np.max(np.abs(X - X.T))) / top
        if asym > 1e-12 or not _psd(0.5 * (X + X.T), top):
            low = float(np.min(np.linalg.eigvalsh(0.5 * (X + X.T)))) / top
            raise NumericalAccuracyError(
                f"the covariance {what} is not symmetric positive semidefinite (asymmetry "
                f"{asym:.3g}, smallest eigenvalue {low:.3g} relative to its largest entry); "
                f"{_worst_mode(F)}"
            )


def _psd(X: np.ndarray, top: float) -> bool:
    """Smallest eigenvalue of symmetric ``X`` at least ``-1e3 N eps top`` (``top`` its largest
    entry's magnitude): the PSD test of :func:`check_accuracy`.

    A Cholesky factorization of ``X + (tau / 2) I``, ``tau = 1e3 N eps top``, answers most
    cases in a fraction of an eigenvalue decomposition's time: when it succeeds, the smallest
    eigenvalue exceeds ``-tau / 2`` minus the factorization's backward error (at most about
    ``N eps |X|_2 <= N^2 eps top``, below ``tau / 2`` for ``N <= 500``). Otherwise, and above
    that size, the eigenvalues decide.
    """
    n = X.shape[0]
    tau = 1e3 * n * _EPS * top
    if n <= 500:
        shifted = np.array(X, dtype=float, order="F")
        shifted.flat[::n + 1] += 0.5 * tau
        _, info = scipy.linalg.lapack.dpotrf(shifted, lower=1, clean=0, overwrite_a=1)
        if info == 0:
            return True
    return bool(np.min(np.linalg.eigvalsh(X)) >= -tau)


def _nonnegative(value: float, scale: float, what: str, F: np.ndarray) -> float:
    """``value`` (a trace of PSD products, ideally >= 0) clipped at 0 within its rounding,
    else :class:`NumericalAccuracyError`."""
    tol = 1e3 * _EPS * scale
    if not np.isfinite(value) or value < -tol:
        raise NumericalAccuracyError(
            f"{what} = {value:.6g} is {'not finite' if not np.isfinite(value) else 'negative'} "
            f"(rounding level {tol:.3g}); {_worst_mode(F)}"
        )
    return max(float(value), 0.0)


def _trace_product(P: np.ndarray, M: np.ndarray) -> tuple[float, float]:
    """``tr(P M)`` for symmetric P, M, and the sum of the magnitudes of its terms."""
    prod = P * M
    return float(np.sum(prod)), float(np.sum(np.abs(prod)))


def _exact_trace(P: np.ndarray, M: np.ndarray) -> tuple[float, float]:
    """``tr(P M)`` for symmetric P, M summed with one rounding (``math.fsum`` of the
    products), and the sum of the magnitudes of its terms. Its error, given P and M, is at
    most ``eps/2`` of that magnitude (the products) plus ``eps/2`` of the value (the sum),
    where a floating-point sum of ``N^2`` terms may lose ``N^2 eps`` of the magnitude: J is a
    small difference of large terms on large plants (3e4 times smaller than their magnitude
    at the 50-state benchmark plant's box design)."""
    prod = (P * M).ravel()
    return math.fsum(prod), float(np.sum(np.abs(prod)))


#: The keys of the fidelity record, the same in every result (a point design, each point of
#: an envelope design, each knot and midpoint of a schedule, ``optdisc evaluate``, a study
#: task, a row of ``optdisc compare``): :meth:`Fidelity.record` gives them.
FIDELITY_KEYS = ("J", "e_ss2", "e_t2", "spectral_radius", "simulator_spectral_radius",
                 "J_error_bound", "stable")


@dataclass(frozen=True)
class Fidelity:
    """The fidelity of one discretization: the record every result carries (its
    :data:`FIDELITY_KEYS`), with the coefficients, steps, frame rate and state names it was
    evaluated for.

    ``J``, ``e_ss2`` and ``e_t2`` are ``None`` exactly when ``stable`` is false (the measure is
    then infinite: the simulation error grows without bound); a stable discretization always
    carries a J that passed the accuracy guard (otherwise :func:`evaluate` raises).
    ``J_error_bound`` is the estimate of J's absolute error (see the module docstring).
    ``J_linearization_error`` is the estimate of J's absolute error from the plant's
    linearization where its Jacobians are central differences (``None`` where they are
    exact, or J is infinite): the sum over the plant's states and inputs of J's change when
    the derivatives by that variable move by their error estimates
    (:attr:`optdisc.Linearization.displaced`). It is not a record key
    (:data:`FIDELITY_KEYS` are the same for every plant); the commands report it beside the
    Jacobian method.
    """

    J: float | None
    e_ss2: float | None
    e_t2: float | None
    stable: bool
    spectral_radius: float
    simulator_spectral_radius: float
    J_error_bound: float | None
    beta: np.ndarray
    steps: int
    fs: float
    state_names: tuple[str, ...]
    J_linearization_error: float | None = None

    def record(self) -> dict:
        """The fidelity record: J, e_ss2, e_t2, both spectral radii, J's error bound and
        stability under :data:`FIDELITY_KEYS` (J and its parts ``None`` when unstable)."""
        return {k: getattr(self, k) for k in FIDELITY_KEYS}

    def as_dict(self) -> dict:
        return {
            **self.record(),
            "fs": self.fs,
            "steps": self.steps,
            "beta": [float(b) for b in self.beta],
            "state_names": list(self.state_names),
        }


@sized_by
def evaluate(problem: DesignProblem, beta) -> Fidelity:
    """J, e_ss^2 and e_t^2 for ``beta``, each checked by the accuracy guard.

    Raises
    ------
    NumericalAccuracyError
        When a value fails the guard (see the module docstring).
    """
    b = check_problem(problem).check_beta(beta)
    F = problem.phibar_error(b)
    rho = spectral_radius(F)
    rho_sim = simulator_spectral_radius(problem, F)
    stable = is_stable(rho)
    if not stable:
        return Fidelity(None, None, None, False, rho, rho_sim, None, b, problem.steps,
                        problem.fs, problem.state_names)
    with _naming_overflow(problem, b, F):
        fid = _evaluate_stable(problem, b, F, rho, rho_sim)
    return _with_linearization_error(problem, fid)


def _with_linearization_error(problem: DesignProblem, fid: Fidelity) -> Fidelity:
    """``fid`` with J's error from the linearization (:attr:`Fidelity.J_linearization_error`)
    where the problem's Jacobians are central differences, past :data:`LINEARIZATION_RTOL`.

    The estimate is the sum over the plant's states and inputs of J's change when the
    derivatives by that variable (a column of ``[[A, B], [C, D]]``) move by their error
    estimates: one sum of magnitudes per variable, so that changes of opposite sign from
    different variables do not cancel (moving every entry at once can underestimate J's
    error several times; per variable it stays above the true error on the rotor, the
    Aerosonde and a noisy FMU in the tests).

    Raises
    ------
    NumericalAccuracyError
        The estimate exceeds ``LINEARIZATION_RTOL * J`` (or the formula is unstable at a
        displaced linearization).
    """
    moved = problem.displaced
    if not moved:
        return fid
    changes = [cost(p, fid.beta) - fid.J for p in moved]
    err = math.fsum(abs(c) for c in changes)
    if not err <= LINEARIZATION_RTOL * fid.J:
        lin = problem.linearization
        where = lin.origin or f"model {problem.model!r}"
        raise NumericalAccuracyError(
            f"J = {fid.J:.6g} of {where} is accurate only to {err:.3g} (relative "
            f"{err / fid.J if fid.J else np.inf:.3g}, limit {LINEARIZATION_RTOL:g}) from its "
            f"linearization by {lin.method}: J's changes with the derivatives by each state "
            f"and input moved by their error estimates (largest {lin.error_estimate:.2e}) sum "
            "to that; use exact Jacobians (an FMU's directional derivatives) or smooth the "
            "equations")
    return replace(fid, J_linearization_error=float(err))


def _evaluate_stable(problem: DesignProblem, b: np.ndarray, F: np.ndarray, rho: float,
                     rho_sim: float) -> Fidelity:
    """:func:`evaluate` where ``Phi_bar`` (``F``, error coordinates) is stable."""
    ec = problem.error_coordinates
    alpha, dt, M = problem.env.alpha, problem.dt, ec.M
    lyap = DiscreteLyapunov(F)  # the whole of Phi_bar at once: see "Two solvers" above
    L = lyap.solve(M, transpose=True)
    check_accuracy(F.T, L, M, "L (Eq. 62)")
    e_ss2 = e_t2 = 0.0
    bound = 0.0
    for weight, Q, what in (((1.0 - alpha) / dt, ec.Theta, "P_ss (Eq. 35)"),
                            (alpha, ec.X0, "P_t (Eq. 42)")):
        if not (np.any(Q) or (what.startswith("P_ss") and problem.trace_Mprime)):
            continue
        P = lyap.solve(Q)
        check_accuracy(F, P, Q, what)
        tr, mag = _exact_trace(P, M)
        dual, dual_mag = _exact_trace(L, Q)
        # error of tr(P M): the gap to its dual value tr(L Q) (equal in exact arithmetic, from
        # an independent solve), plus the rounding of both traces and of P's entries
        err = abs(tr - dual) + 2.0 * _EPS * (mag + dual_mag)
        if what.startswith("P_ss"):
            e_ss2 = _nonnegative((tr + problem.trace_Mprime) / dt, mag / dt, "e_ss^2", F)
            bound += weight * err
        else:
            e_t2 = _nonnegative(tr, mag, "e_t^2", F)
            bound += weight * err
    J = (1.0 - alpha) * e_ss2 + alpha * e_t2
    if bound > ACCURACY_RTOL * J:
        raise NumericalAccuracyError(
            f"J = {J:.6g} is accurate only to {bound:.3g} (relative "
            f"{bound / J if J else np.inf:.3g}, limit {ACCURACY_RTOL:g}); {_worst_mode(F)}"
        )
    return Fidelity(J, e_ss2, e_t2, True, rho, rho_sim, bound, b, problem.steps, problem.fs,
                    problem.state_names)


@sized_by
def cost(problem: DesignProblem, beta) -> float:
    """``J(beta) = tr(P M) + const`` from one Lyapunov solve; ``inf`` when unstable.

    Raises
    ------
    NumericalAccuracyError
        When the Lyapunov solution or J fails the guard.
    """
    ec = check_problem(problem).error_coordinates
    b = problem.check_beta(beta)
    F = problem.phibar_error(b)
    if not is_stable(block_radii(problem, F)[0]):
        return float("inf")
    with _naming_overflow(problem, b, F):
        P = _solve_P(problem, _solver(problem, F))
    check_accuracy(F, P, ec.Z, "P (Eq. 46)")
    tr, mag = _trace_product(P, ec.M)
    return _nonnegative(tr, mag, "tr(P M)", F) + problem.const


@dataclass(frozen=True)
class Sensitivity:
    """J with its gradient and the matrix of Eq. (65) at one beta.

    ``P`` (Eq. 46) and ``L`` (Eq. 62) are in the paper's coordinates (``phibar``); J and the
    derivatives are computed in error coordinates (see
    :class:`optdisc.problem.augmented.ErrorCoordinates`).
    """

    J: float
    gradient: np.ndarray
    hessian: np.ndarray
    P: np.ndarray
    L: np.ndarray
    spectral_radius: float


@dataclass(frozen=True, eq=False)
class AdjointState:
    """P (Eq. 46) and L (Eq. 62) in error coordinates at one beta, each past the accuracy
    guard, with ``Phi_bar`` there and its Lyapunov solver (whose powers ``Phi_bar^(2^j)``
    further right-hand sides reuse: the exact Hessian's)."""

    beta: np.ndarray
    F: np.ndarray
    P: np.ndarray
    L: np.ndarray
    spectral_radius: float
    simulator_spectral_radius: float
    lyapunov: DiscreteLyapunov | TriangularLyapunov


@sized_by
def adjoint_state(problem: DesignProblem, beta) -> AdjointState:
    """P and L at ``beta`` from one Lyapunov solver of ``Phi_bar`` (error coordinates; block by
    block where :func:`_solver` splits, the bottom block of P, which does not depend on beta,
    then from the problem).

    Raises
    ------
    UnstableDesignError
        When ``Phi_bar(beta)`` is not stable.
    NumericalAccuracyError
        When P or L fails the guard.
    """
    b = check_problem(problem).check_beta(beta)
    ec = problem.error_coordinates
    F = problem.phibar_error(b)
    rho, rho_sim = block_radii(problem, F)
    if not is_stable(rho):
        raise UnstableDesignError(
            f"beta = {b.tolist()} gives an unstable discretization (spectral radius {rho:.6g})"
        )
    lyap = _solver(problem, F)
    with _naming_overflow(problem, b, F):
        P = _solve_P(problem, lyap)
        check_accuracy(F, P, ec.Z, "P (Eq. 46)")
        L = lyap.solve(ec.M, transpose=True)
    check_accuracy(F.T, L, ec.M, "L (Eq. 62)")
    _check_duality(problem, F, P, L)
    return AdjointState(b, F, P, L, rho, rho_sim, lyap)


def _check_duality(problem: DesignProblem, F: np.ndarray, P: np.ndarray,
                   L: np.ndarray) -> None:
    """Raise :class:`NumericalAccuracyError` when J at an iterate cannot be a design's answer:
    its error estimate exceeds ``ACCURACY_RTOL`` of J (the estimate of :func:`evaluate`: the
    gap between ``tr(P M)`` and its dual ``tr(L Z)``, from independent solves, plus both
    traces' rounding), from the design path's solves; where that fails, from the design
    path's ``P`` against the dual of :func:`evaluate`'s whole-matrix sum (one solve: near the
    stability boundary the block solve's ``L`` is the less accurate of the two, by about ten
    times on the rotor's free two-step family at 25 Hz, while its ``P``, the J the design
    uses, stays within the limit), and where that fails too, from :func:`evaluate`'s
    whole-matrix sums of both (the block solves' gap can be ten times larger, 1e-8 against
    1e-9 on that family).

    The solvers treat the error as an evaluation error and cut their step back, so a design
    stays where J can be computed, instead of walking on to an answer that :func:`evaluate`
    refuses at the end. (On strongly non-normal ``Phi_bar``, e.g. a four-step full
    coefficient matrix with entries of 1e4 and transients ``|Phi_bar^k|`` of 4e8, the
    residuals stay at rounding level while J loses digits, 1e-6 relative against a
    long-double sum: no double-precision solve tried, doubling, Kronecker or Schur, keeps
    them.)"""
    ec = problem.error_coordinates
    J, err = _duality_error(problem, P, L)
    if not err > ACCURACY_RTOL * J:
        return
    lyap = DiscreteLyapunov(F)
    dual = lyap.solve(ec.M, transpose=True)
    J, err = _duality_error(problem, P, dual)
    if not err > ACCURACY_RTOL * J:
        return  # the design path's J itself agrees with the whole-matrix dual
    J, err = _duality_error(problem, lyap.solve(ec.Z), dual)
    if err > ACCURACY_RTOL * J:
        raise NumericalAccuracyError(
            f"J = {J:.6g} is accurate only to {err:.3g} (relative "
            f"{err / J if J else np.inf:.3g}, limit {ACCURACY_RTOL:g}); {_worst_mode(F)}")


def _duality_error(problem: DesignProblem, P: np.ndarray,
                   L: np.ndarray) -> tuple[float, float]:
    """J and its error estimate from ``P`` and ``L`` (see :func:`_check_duality`)."""
    ec = problem.error_coordinates
    tr, mag = _exact_trace(P, ec.M)
    dual, dual_mag = _exact_trace(L, ec.Z)
    return tr + problem.const, abs(tr - dual) + 2.0 * _EPS * (mag + dual_mag)


#: Smallest augmented size at which the design path solves block by block even where the
#: blocks are too large to be solved directly. Measured with ``python
#: benchmarks/bench_envelope.py --sizes`` (random plants, one BLAS thread as at every size
#: below optdisc.numerics.threads.BLAS_THREADS_MIN_SIZE): one design
#: iteration (adjoint state, J and gradient, exact Hessian) block by block takes 0.94x the
#: whole-matrix sum's time at size 29, 0.68x at 41, 0.54x at 53 and 0.13x at 101 (the
#: Hessian's stacks by the Schur forms); J and gradient alone 1.19x, 1.02x, 0.79x and 0.53x:
#: from about 40 the block solve pays for both. (Where every block equation is solved
#: directly, the rotor's, the design path splits at any size.)
BLOCK_SOLVE_MIN_SIZE = 40


def _solver(problem: DesignProblem, F: np.ndarray):
    """The Lyapunov solver of ``Phi_bar`` (error coordinates) for the design path: block by
    block (the beta-independent block's solver shared through the problem) from
    :data:`BLOCK_SOLVE_MIN_SIZE` on, or when every block equation is small enough to be
    solved directly (:data:`~optdisc.numerics.lyapunov.KRONECKER_MAX_UNKNOWNS`); else the
    whole-matrix sum."""
    ex = problem.exact_part
    m, e = ex.top.size, ex.bottom.size
    if F.shape[0] < BLOCK_SOLVE_MIN_SIZE and max(m, e) ** 2 > KRONECKER_MAX_UNKNOWNS:
        return DiscreteLyapunov(F)
    return TriangularLyapunov(F, ex.top, ex.bottom, ex.lyapunov)


def _solve_P(problem: DesignProblem, lyap) -> np.ndarray:
    """P of Eq. (46) for ``Z``, with the problem's beta-independent bottom block when the
    solver splits."""
    if isinstance(lyap, TriangularLyapunov):
        return lyap.solve(problem.error_coordinates.Z, bottom=problem.exact_part.P_bottom)
    return lyap.solve(problem.error_coordinates.Z)


@sized_by
def cost_and_gradient(problem: DesignProblem, beta, *, with_hessian: bool = True,
                      state: AdjointState | None = None) -> Sensitivity:
    """J, dJ/dbeta (adjoint, two Lyapunov solves) and the Eq. (65) matrix.

    ``state`` (from :func:`adjoint_state` at the same ``beta``) saves the two solves.

    Raises
    ------
    UnstableDesignError
        When ``Phi_bar(beta)`` is not stable.
    """
    st = state if state is not None else adjoint_state(problem, beta)
    J, grad = value_and_gradient(problem, st)
    H = np.zeros((st.beta.size, st.beta.size))
    if with_hessian:
        H = eq65_matrix(problem, st)
        if not np.all(np.isfinite(H)):
            raise NumericalAccuracyError(
                f"the Eq. (65) matrix at beta = {st.beta.tolist()} is not finite")
    ec = problem.error_coordinates
    return Sensitivity(J, grad, H, ec.to_paper_covariance(st.P), ec.to_paper_adjoint(st.L),
                       st.spectral_radius)


@sized_by
def value_and_gradient(problem: DesignProblem, state: AdjointState) -> tuple[float, np.ndarray]:
    """J and dJ/dbeta (the adjoint formula of the module docstring) from ``state``, without
    the paper-coordinate matrices of :func:`cost_and_gradient` (the design iterations' call).

    Raises
    ------
    NumericalAccuracyError
        When J is negative beyond rounding or the gradient is not finite.
    """
    F, P, L = state.F, state.P, state.L
    ec = problem.error_coordinates
    # the same formulas hold in error coordinates (T^-1 Pi = Pi);
    # dJ/dbeta_i = 2 [Pi^T L Phi_bar P N^T]_ii ; Pi^T selects the row each coefficient acts
    # on (several coefficients may share a row), Pi^T L Pi = L[rows, rows]
    LFP = L[problem.coefficient_rows, :] @ (F @ P)
    grad = 2.0 * np.einsum("ij,ij->i", LFP, ec.N)
    tr, mag = _trace_product(P, ec.M)
    J = _nonnegative(tr, mag, "tr(P M)", F) + problem.const
    if not np.isfinite(grad.sum()):
        raise NumericalAccuracyError(
            f"the gradient of J at beta = {state.beta.tolist()} is not finite")
    return J, grad


@sized_by
def eq65_matrix(problem: DesignProblem, state: AdjointState) -> np.ndarray:
    """The matrix of Eq. (65) from ``state``'s P and L (error coordinates, with the factor 2):
    ``2 [Pi^T L Pi]_ij [N P N^T]_ij``."""
    rows = problem.coefficient_rows
    N = problem.error_coordinates.N
    return 2.0 * state.L[np.ix_(rows, rows)] * (N @ state.P @ N.T)


def newton_matrix(problem: DesignProblem, beta) -> np.ndarray:
    """The matrix of Eq. (65) (with the factor 2, see the module docstring)."""
    return cost_and_gradient(problem, beta).hessian


def hessian_at(problem: DesignProblem, state: AdjointState) -> np.ndarray:
    """J's exact Hessian d2J/dbeta2 from the adjoint state at its beta alone (n Lyapunov
    solves; no J or gradient); the formula is derived at
    :func:`exact_hessian`."""
    F, P, L, Pi, N = state.F, state.P, state.L, problem.Pi, problem.error_coordinates.N
    W = F @ P @ N.T  # column j: w_j = F P nu_j
    Z = F.T @ L @ Pi  # column i: z_i = F^T L pi_i
    lyap = state.lyapunov
    if isinstance(lyap, TriangularLyapunov) and lyap.stack_by_schur(Pi.shape[1]):
        A = _schur_term(lyap, Pi, W, N.T, Z)
    else:
        Qp = np.einsum("ij,kj->jik", Pi, W)  # Qp[j] = pi_j w_j^T
        Ps = lyap.solve_many(Qp + np.swapaxes(Qp, 1, 2))
        A = 2.0 * np.einsum("jik,ki->ij", N @ Ps, Z)  # A[i, j] = 2 nu_i^T P_j z_i
    H = eq65_matrix(problem, state) + A + A.T
    if not np.all(np.isfinite(H)):
        raise NumericalAccuracyError(
            f"the Hessian of J at beta = {state.beta.tolist()} is not finite")
    return 0.5 * (H + H.T)


def exact_hessian(problem: DesignProblem, beta, *,
                  state: AdjointState | None = None) -> tuple[np.ndarray, object]:
    """The exact Hessian d2J/dbeta2 (n + 2 Lyapunov solves; n with ``state``, the
    :func:`adjoint_state` at ``beta``) and the
    :class:`Sensitivity` at ``beta``.

    With ``E_j = dPhi_bar/dbeta_j = pi_j nu_j^T`` (``pi_j`` column j of Pi, ``nu_j^T`` row j of
    N) and ``g_i = 2 nu_i^T P F^T L pi_i``::

        d g_i / d beta_j = H65_ij + 2 nu_i^T P_j z_i + 2 w_i^T L_j pi_i

    where H65 is the Eq. (65) matrix (P and L frozen), ``w_i = F P nu_i``, ``z_i = F^T L pi_i``,
    ``P_j = F P_j F^T + E_j P F^T + F P E_j^T`` and ``L_j = F^T L_j F + E_j^T L F + F^T L E_j``
    (the derivatives of Eqs. 46 and 62). The last term is the transpose of the middle one:
    with ``R_i = pi_i w_i^T + w_i pi_i^T`` and ``S_j = nu_j z_j^T + z_j nu_j^T`` the right-hand
    sides of ``P_i`` and ``L_j``, ``2 w_i^T L_j pi_i = <L_j, R_i> = <S_j, P_i> = 2 nu_j^T P_i
    z_j``, the Lyapunov operator and its transpose being adjoint. So ``H = H65 + A + A^T`` with
    ``A_ij = 2 nu_i^T P_j z_i`` takes the n solves ``P_j`` only (one batch). Computed in error
    coordinates (the formulas are the same there, see
    :class:`optdisc.problem.augmented.ErrorCoordinates`) with ``state``'s Lyapunov solver; where
    that
    solves the stack by the Schur forms of the simulator and exact blocks
    (:meth:`~optdisc.numerics.lyapunov.TriangularLyapunov.stack_by_schur`), the whole computation
    stays
    in their coordinates (:func:`_schur_term`). Checked against central
    differences of the adjoint gradient in the tests (:func:`hessian_at` computes it from an
    adjoint state alone).
    """
    st = state if state is not None else adjoint_state(problem, beta)
    return hessian_at(problem, st), cost_and_gradient(problem, beta, state=st)


def _schur_term(lyap: TriangularLyapunov, Pi: np.ndarray, W: np.ndarray, Nu: np.ndarray,
                Z: np.ndarray) -> np.ndarray:
    """``A_ij = 2 nu_i^T P_j z_i`` of :func:`exact_hessian` in the Schur coordinates of the
    simulator block ``S = U_a T_a U_a^T`` and the exact block ``E = U_b T_b U_b^T`` (columns
    of ``Pi``, ``W``, ``Nu``, ``Z``: ``pi_j``, ``w_j``, ``nu_j``, ``z_j``).

    ``pi_j`` has simulator rows only (its coefficient's row), so ``P_j``'s bottom block is
    zero. With ``~`` the transformed top (``U_a^T v_t``) and bottom (``U_b^T v_b``) parts of
    a vector, its other blocks ``Z_tt,j = U_a^T P_j,tt U_a`` and ``Z_tb,j = U_a^T P_j,tb U_b``
    solve the equations of :meth:`~optdisc.numerics.lyapunov.TriangularLyapunov.solve_many_schur`
    with ``R~_tt,j = pi~_t,j w~_t,j^T + w~_t,j pi~_t,j^T`` and ``R~_tb,j = pi~_t,j
    w~_b,j^T``, and ``nu_i^T P_j z_i = nu~_t,i^T Z_tt,j z~_t,i + nu~_t,i^T Z_tb,j z~_b,i +
    nu~_b,i^T Z_tb,j^T z~_t,i``. The vectors are transformed once; no ``P_j`` is formed.
    """
    top, bottom = lyap.top, lyap.bottom
    sa, sb = lyap.schur_forms()
    Ua, Ub = sa.U.T, sb.U.T
    pt, wt, wb = Ua @ Pi[top], Ua @ W[top], Ub @ W[bottom]
    nt, nb, zt, zb = Ua @ Nu[top], Ub @ Nu[bottom], Ua @ Z[top], Ub @ Z[bottom]
    # the stacks as [column, right-hand side, row] (solve_many_schur's own order, no copy)
    Rtt = wt[:, :, None] * pt.T[None, :, :]
    Rtt += pt[:, :, None] * wt.T[None, :, :]
    Rtb = wb[:, :, None] * pt.T[None, :, :]
    Ztt, Ztb = lyap.solve_many_schur(Rtt.transpose(1, 2, 0), Rtb.transpose(1, 2, 0))
    Ztt, Ztb = Ztt.transpose(2, 0, 1), Ztb.transpose(2, 0, 1)  # [column, j, row] again
    p, n, q = Ztt.shape[0], Ztt.shape[1], Ztb.shape[0]
    # sum over rows first (one product each), then over columns
    Ytt = (Ztt.reshape(p * n, p) @ nt).reshape(p, n, n)  # [l, j, i] = (nu~_t,i^T Z_tt,j)_l
    Ytb = (Ztb.reshape(q * n, p) @ np.hstack([nt, zt])).reshape(q, n, 2 * n)
    At = np.einsum("lji,li->ji", Ytt, zt)  # A^T: [j, i]
    Bt = np.einsum("bjc,bc->jc", Ytb, np.hstack([zb, nb]))
    return 2.0 * (At + Bt[:, :n] + Bt[:, n:]).T
