"""Full-space IPOPT design: beta, P and a Lyapunov stability certificate as NLP variables.

The NLP (CasADi SX, exact Hessian of the Lagrangian, IPOPT)::

    minimize    s (tr(P M) + const)                               over beta, P, R
    subject to  Phi_bar P Phi_bar^T - P + Z = 0                   (Eq. 46, upper triangle)
                F R R^T F^T - R R^T + c I = 0                     (certificate, lower triangle)
                diag(R) >= sqrt(c) / 2
                |beta - beta_k|_inf <= radius                     (globalization, see below)

with ``Phi_bar = Phi + Pi diag(beta) N``, P symmetric (its upper triangle, N(N+1)/2 unknowns),
R lower triangular, ``F`` the simulator block of ``Phi_bar`` (below) and ``s = 1/J(beta_k)``.

The trap. For an unstable ``Phi_bar`` Eq. (46) still has a solution (unless two eigenvalues
satisfy ``lam_i lam_j = 1``); it is indefinite and ``tr(P M)`` is unbounded below there.
Without the certificate IPOPT walks there: rotor, one-step, 30 Hz, from beta = 0.5 (J = 2.94)
a single solve ends at beta_zeta ~ 1.6e6, spectral radius 1.5e6, objective -1.2e11
(``tests/test_design_ipopt_full.py``).

The certificate is exact. Let ``S = R R^T`` (positive semidefinite for *any* R).

* Sound: a feasible point has ``S = F S F^T + c I >= c I > 0``, and for every eigenpair
  ``F^T v = lam v``: ``(|lam|^2 - 1) v^* S v = -c |v|^2 < 0`` with ``v^* S v > 0``, hence
  ``|lam| < 1``. Every feasible F is stable; the positivity of S comes from the equation
  itself, the bound on diag(R) is not needed for soundness. With a residual E (IPOPT stops at
  ``|E|_inf <= constr_viol_tol``) the argument holds while ``|E|_2 < c``.
* Complete: for a stable F the unique solution is ``S = c sum_k F^k F^kT >= c I``; every
  Cholesky pivot of S is a Schur complement of a matrix ``>= c I``, hence ``>= c``, so
  ``R = chol(S)`` has ``diag(R) >= sqrt(c)``: the bound ``sqrt(c)/2`` excludes no stable
  design. It only fixes the column signs of R (``R diag(+-1)`` gives the same S) and keeps
  infeasible iterates away from ``R_ii = 0``, where the parametrization degenerates.
* As F approaches instability S grows without bound: IPOPT cannot converge onto the edge of
  the stable set with finite variables. J is finite inside, so the optimum is interior and the
  certificate is inactive there: it changes the path, not the answer.

Which F. ``Phi_bar`` is block upper triangular: the rows of the continuous states (prefilter,
plant, input model) and of the history block neither depend on beta nor read the simulator
states ``x_hat_k, x_hat_{k-1}``. So the spectrum of ``Phi_bar`` is that of the simulator block
``F = Phi_bar[sim, sim]`` (n or 2n states) plus that of the beta-independent rest, which is
checked once. By default (``certificate="block"``) the certificate covers the simulator block
only: 36 entries of R for the rotor two-step instead of 153. It is used only when the zero
coupling is verified on the matrices; otherwise, or with ``certificate="full"``, it covers all
of ``Phi_bar`` (its N(N+1)/2 form). The full form is badly conditioned for the rotor:
``S_1`` of the whole ``Phi_bar`` at AB2, 35 Hz has condition number 3e10 (slow input-model
pole, non-normal coupling), that of the simulator block 2.6e3; IPOPT fails with the full form
there (with and without the box).

Why not P itself. ``P = sum_k Phi_bar^k Z Phi_bar^kT >= 0`` because Z >= 0, but Z is singular
(the paper's ``Z = X0`` has rank one). A PSD P with ``Phi_bar P Phi_bar^T - P = -Z`` proves
stability only of the modes Z excites (the controllable part of ``{Phi_bar, Z}``), and
near-uncontrollable modes would make it arbitrarily ill conditioned. A separate S with a
full-rank right-hand side is exact for every mode.

Scaling. ``c = 1/lambda_max(S_1)`` at each start (``S_1``: solution for ``c = 1``), so S
starts with largest eigenvalue 1. P is scaled as ``P = D P_s D``, ``D = sqrt(diag P(beta_k))``
(floored), and each row of Eq. (46) by ``1/(d_i d_j)``: entries of order one (P of the rotor
reaches 2e3). The objective is scaled by ``s = 1/J(beta_k)`` (J of the rotor: 0.007-1.3).

Start and multipliers. Every IPOPT solve starts exactly feasible (P, L and S_1 by Lyapunov
solves at ``beta_k``) with the exact multipliers (from the adjoint L; see
:meth:`FullSpaceNLP.start`) and ``warm_start_init_point``. IPOPT's own least-squares estimate
failed: with zero multipliers the Hessian of the Lagrangian is zero in P (the objective is
linear in P), the first step was 1e4 long and IPOPT never recovered.

Globalization. Even so, a Newton step in the full space trusts the linearization of P(beta),
which is poor far from the answer and near instability: single solves (500 iterations) from
the default starts failed (``Maximum_Iterations_Exceeded``, ``Restoration_Failed``) at every
rotor case tried (one-step 20, 30 Hz; two-step 18, 20, 25, 30, 35 Hz) except one-step 50 Hz.
Each solve is therefore confined to a box ``|beta - beta_k|_inf <= radius`` (initial
:data:`TRUST_RADIUS`): a failed solve is repeated on a box four times smaller; an answer on the
edge of the box becomes the next start with a box twice as large; an interior answer is
accepted when the exact adjoint gradient there (fresh Lyapunov solves) is below
``GRAD_RTOL * J``, else it is refined by one more solve from the exact start at it. Every
rotor case of the solver sweep (12 rates, both formulas; ``tests/test_design_ipopt.py``) then
converges in 2-8 solves.
``trust_radius=None`` makes one solve without a box. The box, not the certificate, is what
makes IPOPT converge from far away (without the certificate but with the box the rotor cases
also converge); the certificate is what makes an unstable answer impossible.

Tolerances. ``tol = 1e-10`` on the scaled NLP and the gradient test give J agreeing with the
Lyapunov-based solvers to about 1e-12 relative on the rotor (J is stationary: an error d in
beta changes J by O(d^2)). ``constr_viol_tol = 1e-8`` on the scaled Eq. (46) rows: the
residual floor of the Lyapunov solves in these units is ~1e-10.

Cost. Building the SX expressions, their Hessian and the IPOPT instance costs several times
a design of the rotor, so solvers are cached per problem and repeated designs of the same
problem pay it once. The constraint Jacobian in P is dense (N(N+1)/2 rows with O(N^2) entries
each, the Kronecker structure of the Lyapunov operator), so one IPOPT iteration costs O(N^6)
against O(N^3) for a Lyapunov solve: the reduced-space solver is the one for large plants
(timings by plant size in docs/design.md, from ``python benchmarks/bench_design.py``).
"""

from __future__ import annotations

import dataclasses
import time
import weakref
from collections.abc import Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..errors import ParameterValueError, SolverError, UnstableDesignError, message_line
from ..fidelity import is_stable, solve_dlyap, spectral_radius
from ..problem.augmented import DesignProblem
from .checks import finish
from .options import Callback, Choice, Count, Flag, IpoptTable, Real, option
from .result import DesignResult, IterationRecord
from .start import resolve_start

__all__ = [
    "solve",
    "IpoptFullOptions",
    "certificate_index",
    "TRUST_RADIUS",
    "FullSpaceNLP",
    "DEFAULT_IPOPT_OPTIONS",
    "SUCCESS_STATUSES",
]

#: IPOPT options used unless the caller overrides them (``ipopt={...}``; see the module
#: docstring, "Tolerances"). ``max_iter`` is per box solve: a solve that needs more is
#: retried on a smaller box unless the caller set the limit.
DEFAULT_IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-10,
    "constr_viol_tol": 1e-8,
    "warm_start_init_point": "yes",
    "max_iter": 50,
    "mu_strategy": "adaptive",
}

#: IPOPT return statuses accepted from one solve (anything else: a smaller box, or
#: :class:`SolverError`). The answer itself is judged by the exact gradient (GRAD_RTOL).
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: IPOPT statuses that are not retried on a smaller box (the caller's budget ran out).
_FINAL_STATUSES = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded",
                   "Maximum_WallTime_Exceeded", "User_Requested_Stop")

_CERTIFICATES = ("block", "full", "off")
#: The certificate option's values (``True``: ``"block"``, ``False``: ``"off"``).
_CERTIFICATE = Choice(_CERTIFICATES, booleans=True)

#: Initial half-width of the box ``|beta - beta_k|_inf <= radius`` of each IPOPT solve (see
#: the module docstring, "Globalization"); quartered after a failed solve, doubled when the
#: answer lies on its edge.
TRUST_RADIUS = 0.25


@dataclasses.dataclass(frozen=True)
class IpoptFullOptions:
    """Options of the full-space IPOPT design (:func:`solve`)."""

    certificate: str = option("block", "stability certificate: on the simulator block, on all "
                              "of Phi_bar, or off (which exposes the unbounded-below trap)",
                              _CERTIFICATE)
    certificate_scale: float | None = option(None, "the certificate's c (default: "
                                             "1/lambda_max(S_1) at each start)",
                                             Real(0.0, strict=True))
    scale_p: bool = option(True, "scale P's NLP variables by their value at the start", Flag())
    trust_radius: float | None = option(TRUST_RADIUS, "initial half-width of the box on beta "
                                        "(None: one IPOPT solve without a box)",
                                        Real(0.0, strict=True), nullable=True)
    max_outer: int = option(50, "box solves at most", Count())
    max_iter: int | None = option(None, "IPOPT's iteration limit per box solve, final (default: "
                                  "50 per solve, which only shrinks the box)", Count(),
                                  cli="--max-iter")
    ipopt: dict | None = option(None, "IPOPT's own options, merged over "
                                "DEFAULT_IPOPT_OPTIONS", IpoptTable())
    auto_start: bool = option(False, "search a stable start when beta0 is unstable (False: an "
                              "unstable beta0 raises)", Flag(), cli="--auto-start")
    progress: Callable | None = option(None, "called with an IterationRecord per box solve",
                                       Callback())
#: Below this half-width a failed IPOPT solve is reported instead of retried.
MIN_TRUST_RADIUS = 1e-3
#: The box counts as inactive when every |beta_i - center_i| < radius (1 - BOX_ACTIVE_RTOL).
BOX_ACTIVE_RTOL = 1e-6

#: An interior answer is accepted when the exact adjoint gradient at it (from fresh Lyapunov
#: solves, not IPOPT's own measure) satisfies |dJ/dbeta|_inf <= GRAD_RTOL * J; otherwise IPOPT
#: is restarted there. IPOPT's dual infeasibility on the full space is a residual of the
#: stationarity in P as well as in beta, and the reduced gradient amplifies the former by up
#: to 1/(1 - rho^2) (rho ~ 0.9997 from the slow input model). Measured on a random 16-state
#: plant: IPOPT reported Solve_Succeeded at |grad| = 2e-5 with J = 1.32e-3; with this rule
#: the answer has J = 1.18e-3 and |grad| = 1e-11.
GRAD_RTOL = 1e-8

#: A refinement solve (from an interior answer whose gradient failed GRAD_RTOL) that moves
#: beta by at most STALL_RTOL (1 + |beta|_inf) ends the design as converged: IPOPT cannot
#: resolve the stationarity any better on the (ill-conditioned) full space. Measured: a random
#: 2-state one-step plant at 50 Hz with J = 6.2e-5 stays at |grad| ~ 1.7e-12 (3e-8 J; the
#: reduced solver reaches 4e-13) at every refinement, beta moving by 1e-12; J agrees with the
#: reduced solver to 1e-13 relative.
STALL_RTOL = 1e-9

#: P is scaled as ``P = D P_s D`` with ``D_i = sqrt(max(P0_ii, floor * max_j P0_jj))`` so that
#: the unknowns ``P_s`` are correlation-like numbers of order one at the start.
P_SCALE_FLOOR = 1e-8


def _dm(A: np.ndarray) -> ca.DM:
    """A CasADi DM with structural zeros where ``A`` is exactly zero."""
    return ca.DM(sp.csc_matrix(np.asarray(A, dtype=float)))


def _upper_nz(A: np.ndarray) -> np.ndarray:
    """Column-major nonzeros of the upper triangle (CasADi ``Sparsity.upper`` order)."""
    n = A.shape[0]
    return np.concatenate([A[: j + 1, j] for j in range(n)]) if n else np.zeros(0)


def _lower_nz(A: np.ndarray) -> np.ndarray:
    """Column-major nonzeros of the lower triangle (CasADi ``Sparsity.lower`` order)."""
    n = A.shape[0]
    return np.concatenate([A[j:, j] for j in range(n)]) if n else np.zeros(0)


def _simulator_block(problem: DesignProblem) -> np.ndarray | None:
    """Indices of the simulator states when ``Phi_bar`` is block triangular with a
    beta-independent stable rest, else ``None``."""
    lay = problem.layout
    sim = np.concatenate([lay.xhat, lay.xhat_prev]).astype(int)
    rest = np.setdiff1d(np.arange(problem.size), sim)
    if rest.size == 0:
        return sim
    # beta enters only the x_hat rows (Pi); the rest must not read the simulator states
    if np.any(problem.Pi[rest, :]) or np.any(problem.Phi[np.ix_(rest, sim)]):
        return None
    if not is_stable(spectral_radius(problem.Phi[np.ix_(rest, rest)])):
        return None
    return sim


class FullSpaceNLP:
    """The full-space NLP of one problem (see the module docstring), built once.

    Decision vector ``x = [beta, p, r]``: ``p`` the upper triangle of the scaled
    ``P_s = P / (d d^T)``, ``r`` the lower triangle of R. Parameters ``[c, s, d]`` (the
    certificate's scale, the objective's scale and the P scaling) are set at each start
    without rebuilding; the objective is ``s (tr(P M) + const)``.

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` CasADi SX expressions.
    n_beta, n_p, n_r : int
        Sizes of the blocks of ``x``.
    certificate : str
        ``"block"``, ``"full"`` or ``"off"``.
    cert_index : numpy.ndarray
        The states the certificate covers.
    """

    def __init__(self, problem: DesignProblem, certificate="block", *, weak: bool = False):
        cert = _CERTIFICATE.check(certificate, "certificate")
        n, Nn = problem.n_params, problem.size
        # the solver cache keys on the problem weakly; a strong reference here would keep
        # every cached problem (and its solver) alive for ever
        self._problem = weakref.ref(problem) if weak else (lambda: problem)
        beta = ca.SX.sym("beta", n)
        self.n_beta, self.n_p = n, Nn * (Nn + 1) // 2
        p = ca.SX.sym("p", self.n_p)
        c = ca.SX.sym("c")
        scale = ca.SX.sym("s")  # objective scale 1/J(start)
        d = ca.SX.sym("d", Nn)
        dd = ca.mtimes(d, d.T)
        P = ca.triu2symm(ca.SX(ca.Sparsity.upper(Nn), p)) * dd
        # Phi_bar = Phi + Pi diag(beta) N, structural zeros kept
        F = _dm(problem.Phi) + ca.mtimes(_dm(problem.Pi), ca.mtimes(ca.diag(beta), _dm(problem.N)))
        G = ca.densify((ca.mtimes(ca.mtimes(F, P), F.T) - P + _dm(problem.Z)) / dd)
        xs, gs = [beta, p], [G[ca.Sparsity.upper(Nn).find()]]
        f = scale * (ca.sum1(ca.sum2(P * _dm(problem.M))) + problem.const)
        if cert == "off":
            self.cert_index = np.zeros(0, dtype=int)
        else:
            self.cert_index = certificate_index(problem, cert)
            if cert == "block" and self.cert_index.size == Nn:
                cert = "full"
        self.certificate = cert
        ns = self.cert_index.size
        self.n_r = ns * (ns + 1) // 2
        if self.n_r:
            r = ca.SX.sym("r", self.n_r)
            R = ca.SX(ca.Sparsity.lower(ns), r)
            S = ca.mtimes(R, R.T)
            Fs = F[self.cert_index.tolist(), self.cert_index.tolist()]
            H = ca.densify(ca.mtimes(ca.mtimes(Fs, S), Fs.T) - S + c * ca.DM.eye(ns))
            xs.append(r)
            gs.append(H[ca.Sparsity.lower(ns).find()])
        self.nlp = {"x": ca.vertcat(*xs), "p": ca.vertcat(c, scale, d), "f": f,
                    "g": ca.vertcat(*gs)}
        self._rdiag = np.cumsum([0] + [ns - j for j in range(ns - 1)]) if ns else np.zeros(0, int)

    @property
    def problem(self) -> DesignProblem:
        return self._problem()

    @property
    def n_x(self) -> int:
        return self.n_beta + self.n_p + self.n_r

    def start(self, beta, *, certificate_scale=None, scale_p=True) -> dict:
        """Feasible start at a stable ``beta``: ``x0``, exact multipliers ``lam_g0``, the
        parameters ``p``, ``J``, ``c``, the adjoint ``gradient`` dJ/dbeta and the number of
        Lyapunov solves (3, or 2 without certificate).

        ``P = P(beta)``, ``L`` the adjoint (``Phi_bar^T L Phi_bar - L + M = 0``), and
        ``R = chol(c S_1)``. With ``sum_(i<=j) lam_ij G_ij = tr(Lam G)`` for
        ``Lam_ii = lam_ii``, ``Lam_ij = lam_ij / 2``, stationarity of ``tr(P M) + tr(Lam G)``
        in P is the adjoint equation, so ``Lam = L`` (times ``d d^T`` for the scaled rows).
        The certificate's multipliers vanish: stationarity in R reads
        ``(F^T Lam_S F - Lam_S) R = 0`` and R is nonsingular. The objective is scaled by
        ``s = 1/J``, so are the multipliers.
        """
        pr = self.problem
        F = pr.phibar(beta)
        P = solve_dlyap(F, pr.Z)
        L = solve_dlyap(F.T, pr.M)
        dP = np.diag(P)
        top = float(np.max(dP)) if dP.size else 0.0
        if scale_p and top > 0:
            d = np.sqrt(np.maximum(dP, P_SCALE_FLOOR * top))
        else:
            d = np.ones(pr.size)
        dd = np.outer(d, d)
        Ls = L * dd
        lam = 2.0 * Ls - np.diag(np.diag(Ls))
        x0 = [np.asarray(beta, dtype=float), _upper_nz(P / dd)]
        lam_g = [_upper_nz(lam)]
        c, solves = 1.0, 2
        if self.n_r:
            idx = self.cert_index
            S1 = solve_dlyap(F[np.ix_(idx, idx)], np.eye(idx.size))
            solves += 1
            c = (1.0 / float(np.max(np.linalg.eigvalsh(S1))) if certificate_scale is None
                 else float(certificate_scale))
            x0.append(_lower_nz(np.linalg.cholesky(c * S1)))
            lam_g.append(np.zeros(self.n_r))
        J = float(np.sum(P * pr.M)) + pr.const
        # adjoint gradient dJ/dbeta_i = 2 [Pi^T L Phi_bar P N^T]_ii (optdisc.fidelity)
        grad = 2.0 * np.einsum("ij,ij->i", L[pr.coefficient_rows, :] @ (F @ P), pr.N)
        s = 1.0 / J if J > 0 else 1.0
        return {"x0": np.concatenate(x0), "lam_g0": s * np.concatenate(lam_g),
                "p": np.concatenate([[c, s], d]), "J": J, "c": c, "gradient": grad,
                "lyapunov_solves": solves}

    def bounds(self, c: float, center=None, radius=None):
        """``(lbx, ubx, lbg, ubg)``: ``|beta - center|_inf <= radius`` (no box when ``radius``
        is None), P free, ``diag(R) >= sqrt(c)/2``, all constraints equalities."""
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        if radius is not None:
            lbx[: self.n_beta] = np.asarray(center) - radius
            ubx[: self.n_beta] = np.asarray(center) + radius
        if self.n_r:
            lbx[self.n_beta + self.n_p + self._rdiag] = 0.5 * np.sqrt(c)
        ng = self.n_p + self.n_r
        return lbx, ubx, np.zeros(ng), np.zeros(ng)

    def split(self, x, p) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """``(beta, P, R)`` from a decision vector and the parameters it was solved with."""
        x = np.asarray(x, dtype=float).reshape(-1)
        d = np.asarray(p, dtype=float).reshape(-1)[2:]
        Nn = self.problem.size
        flat = np.zeros(Nn * Nn)
        flat[ca.Sparsity.upper(Nn).find()] = x[self.n_beta: self.n_beta + self.n_p]
        P = flat.reshape(Nn, Nn, order="F")
        P = (P + np.triu(P, 1).T) * np.outer(d, d)
        R = None
        if self.n_r:
            ns = self.cert_index.size
            flat = np.zeros(ns * ns)
            flat[ca.Sparsity.lower(ns).find()] = x[self.n_beta + self.n_p:]
            R = flat.reshape(ns, ns, order="F")
        return x[: self.n_beta].copy(), P, R


def certificate_index(problem: DesignProblem, certificate: str) -> np.ndarray:
    """The states the certificate covers: the simulator block for ``"block"`` when the
    block-triangular structure is verified, else all of them."""
    idx = _simulator_block(problem) if certificate == "block" else None
    return np.arange(problem.size) if idx is None else idx


#: Solvers already built, per problem: building the SX expressions, their exact Hessian and
#: the IPOPT instance costs more than a solve (see the module docstring).
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _solver_for(problem: DesignProblem, certificate: str, ipopt: dict):
    key = (certificate, repr(sorted(ipopt.items())))
    per_problem = _CACHE.setdefault(problem, {})
    if key not in per_problem:
        nlp = FullSpaceNLP(problem, certificate, weak=True)
        try:
            solver = ca.nlpsol("optdisc_ipopt_full", "ipopt", nlp.nlp,
                               {"ipopt": ipopt, "print_time": False, "error_on_fail": False})
        except RuntimeError as exc:  # an unknown IPOPT option or a value of the wrong type
            reason = message_line(exc)
            raise ParameterValueError(
                f"IPOPT rejected the options {ipopt}: {reason}") from None
        per_problem[key] = (nlp, solver)
    return per_problem[key]


def solve(problem: DesignProblem, beta0, options: IpoptFullOptions) -> DesignResult:
    """Minimize J over beta by IPOPT on the full-space NLP (module docstring).

    Parameters
    ----------
    problem : DesignProblem
    beta0 : array_like or None
        Stable starting coefficients; ``None``: the automatic stable start
        (:func:`optdisc.design.start.resolve_start`).
    options : IpoptFullOptions
        Checked options (:func:`optdisc.design.registry.parse_options`).

    Returns
    -------
    DesignResult
        ``iterations`` sums IPOPT's iterations over the box solves, ``evaluations`` its
        objective evaluations, ``lyapunov_solves`` those of the start search and of the exact
        start of every box solve (3 each: P, L, S_1; none inside IPOPT). ``history`` has one
        record per accepted box solve: J and the exact gradient norm at its answer, and
        ``epsilon`` = the half-width of the box it was solved in.

    Raises
    ------
    UnstableDesignError
        ``beta0`` is unstable (and ``auto_start`` is false), or (never seen with the
        certificate) IPOPT's answer is.
    NoStableStartError
        The automatic stable start fails.
    SolverError
        IPOPT fails (its return status is named): a CPU or wall-time limit at once, any other
        failure after the box has shrunk below :data:`MIN_TRUST_RADIUS`; the box is still
        active after ``max_outer`` solves; or the caller's iteration limit stopped IPOPT at an
        unstable iterate. The caller's iteration limit (``max_iter``, or ``max_iter`` in
        ``ipopt``) reached at a stable iterate is not an error: that iterate is returned with
        ``converged=False``, the stop reason ``"iteration-limit"`` and the status
        ``Maximum_Iterations_Exceeded`` in ``stop_detail``.
        The default limit (50 per solve) only shrinks the box.
    ParameterValueError
        IPOPT refuses its options.
    """
    certificate = options.certificate
    certificate_scale = options.certificate_scale
    scale_p = options.scale_p
    radius = options.trust_radius
    max_outer = options.max_outer
    user = dict(options.ipopt or {})
    if options.max_iter is not None:
        user["max_iter"] = options.max_iter
    # an iteration limit the caller chose is final; the default one only shrinks the box
    final = _FINAL_STATUSES if "max_iter" in user else _FINAL_STATUSES[1:]
    ipopt = {**DEFAULT_IPOPT_OPTIONS, **user}
    progress = options.progress

    t0 = time.perf_counter()
    start = resolve_start(problem, beta0, auto_start=options.auto_start)
    nlp, solver = _solver_for(problem, certificate, ipopt)
    beta = start.beta.copy()
    st = nlp.start(beta, certificate_scale=certificate_scale, scale_p=scale_p)
    lyap, iterations, evaluations = start.lyapunov_solves + st["lyapunov_solves"], 0, 0
    history, status, converged, outer = [], "not started", False, 0
    refining, reason, notes = False, "converged", []
    while True:
        if outer >= max_outer:
            raise SolverError(
                f"IPOPT (full space) at fs = {problem.fs:g} Hz: no converged answer after "
                f"{max_outer} solves (last status {status}; the box on beta was still active "
                "or the adjoint gradient still above tolerance)")
        outer += 1
        lbx, ubx, lbg, ubg = nlp.bounds(st["c"], beta, radius)
        sol = solver(x0=st["x0"], lam_g0=st["lam_g0"], p=st["p"], lbx=lbx, ubx=ubx,
                     lbg=lbg, ubg=ubg)
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations += int(stats.get("iter_count", 0))
        evaluations += int(stats.get("n_call_nlp_f", 0))
        if status not in SUCCESS_STATUSES:
            if status == "Maximum_Iterations_Exceeded" and "max_iter" in user:
                # the caller's iteration limit, not a failure of the method: return IPOPT's
                # last iterate marked not converged (as ipopt-reduced and the paper's
                # algorithm do), provided it is stable
                last, _, _ = nlp.split(sol["x"], st["p"])
                rho = spectral_radius(problem.phibar(last))
                if not is_stable(rho):
                    raise SolverError(
                        f"IPOPT (full space) at fs = {problem.fs:g} Hz: return status {status} "
                        f"(iteration limit {ipopt['max_iter']} per solve) at an unstable "
                        f"iterate beta = {last.tolist()} (spectral radius {rho:.6g})")
                return finish(
                    problem, last, solver="ipopt", beta0=start.beta, iterations=iterations,
                    evaluations=evaluations, lyapunov_solves=lyap,
                    wall_s=time.perf_counter() - t0, converged=False,
                    stop_reason="iteration-limit",
                    stop_detail=(f"IPOPT status {status}: iteration limit ({ipopt['max_iter']} "
                                 f"per solve) reached in solve {outer} (certificate "
                                 f"{nlp.certificate}); last iterate returned"),
                    start=start.source, history=tuple(history))
            if radius is None or radius <= MIN_TRUST_RADIUS or status in final:
                box = "" if radius is None else f", box half-width on beta {radius:g}"
                raise SolverError(
                    f"IPOPT (full space) failed at fs = {problem.fs:g} Hz: return status "
                    f"{status} after {iterations} iterations ({outer} solve(s){box})")
            radius *= 0.25  # the linearization reached too far: retry on a smaller box
            continue
        new, _, _ = nlp.split(sol["x"], st["p"])
        rho = spectral_radius(problem.phibar(new))
        if not is_stable(rho):
            raise UnstableDesignError(
                f"IPOPT (full space, certificate {nlp.certificate}) returned an unstable "
                f"design beta = {new.tolist()} (spectral radius {rho:.6g}) with status "
                f"{status}")
        inside = radius is None or bool(
            np.all(np.abs(new - beta) < radius * (1.0 - BOX_ACTIVE_RTOL)))
        stalled = inside and refining and bool(
            np.max(np.abs(new - beta)) <= STALL_RTOL * (1.0 + np.max(np.abs(beta))))
        beta = new
        st = nlp.start(beta, certificate_scale=certificate_scale, scale_p=scale_p)
        lyap += st["lyapunov_solves"]
        gnorm = float(np.max(np.abs(st["gradient"]))) if st["gradient"].size else 0.0
        rec = IterationRecord(outer, st["J"], gnorm, float("inf") if radius is None else radius,
                              tuple(float(b) for b in beta))
        history.append(rec)
        if progress is not None:
            progress(rec)
        if inside and gnorm <= GRAD_RTOL * abs(st["J"]):
            converged = True  # interior, exact gradient small; IPOPT's status is in stop_detail
            break
        if stalled:  # a refinement solve no longer moves beta: nothing more to gain
            converged, reason = True, "stalled"
            notes.append(f"refinement stalled with |dJ/dbeta| = {gnorm:.2g} > {GRAD_RTOL:g} J "
                         "(accuracy limit of the full-space solve)")
            break
        refining = inside
        if not inside:
            radius *= 2.0  # the box was active: the answer lies further, allow a longer step
        # else: interior answer whose exact (adjoint) gradient is not yet small: solve again
        # from the exactly feasible start with exact multipliers (refinement)
    wall = time.perf_counter() - t0
    res = finish(
        problem, beta, solver="ipopt", beta0=start.beta, iterations=iterations,
        evaluations=evaluations, lyapunov_solves=lyap, wall_s=wall, converged=converged,
        stop_reason=reason, stop_detail=(f"IPOPT {status} ({iterations} iterations in "
                                         f"{outer} solve(s), certificate {nlp.certificate})"),
        start=start.source, notes=notes, history=tuple(history))
    return res
