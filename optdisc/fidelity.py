"""The fidelity measure J (Eqs. 35-46) of a formula with coefficients beta, its gradient
(adjoint, Eq. 62-63) and the matrix of Eq. (65).

Weight of tr{M'} (NOTES item 3). From Eq. (4), ``J = (1 - a) e_ss^2 + a e_t^2`` with
``e_ss^2 = [tr(P_ss M) + tr M'] / dt`` (Eq. 37) and ``e_t^2 = tr(P_t M)`` (Eq. 44). The
Lyapunov equation is linear in its constant term, so ``P = (1 - a)/dt P_ss + a P_t`` solves
Eq. (46) and ``J = tr(P M) + (1 - a)/dt tr M'``. Eq. (45) prints ``a/dt``; that contradicts
Eqs. (4) and (37) and is a misprint. (With the paper's alpha = 1 and no noise the term is 0.)

Gradient (NOTES item 5). With ``Phi_bar = Phi + Pi B N``, ``dPhi_bar/dbeta_i =
Pi e_i e_i^T N``; differentiating the Lagrangian (59) with ``L`` from Eq. (62) gives
``dJ/dbeta_i = 2 [Pi^T L Phi_bar P N^T]_ii = 2 [Pi^T L Phi P N^T + (Pi^T L Pi) B (N P N^T)]_ii``:
the ``⊗`` of the printed Eq. (63) is the coefficient matrix B. Holding P and L fixed, the
second derivative is ``2 (Pi^T L Pi)_ij (N P N^T)_ij``; Eq. (65) drops the factor 2 that
matches the factor 2 of Eq. (63). We keep it, so a full step ``epsilon = 1`` in Eq. (66) is the
Newton step of the Lagrangian with P and L frozen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lyapunov import STABILITY_MARGIN, is_stable, solve_dlyap, spectral_radius
from .problem import DesignProblem

__all__ = [
    "Fidelity",
    "Sensitivity",
    "evaluate",
    "cost",
    "cost_and_gradient",
    "newton_matrix",
    "spectral_radius",
    "solve_dlyap",
    "STABILITY_MARGIN",
    "is_stable",
]


@dataclass(frozen=True)
class Fidelity:
    """The fidelity of one discretization.

    ``J``, ``e_ss2`` and ``e_t2`` are ``None`` when the discretization is unstable (the
    measure is then infinite: the simulation error grows without bound).
    """

    J: float | None
    e_ss2: float | None
    e_t2: float | None
    stable: bool
    spectral_radius: float
    beta: np.ndarray
    steps: int
    fs: float
    state_names: tuple[str, ...]

    def as_dict(self) -> dict:
        return {
            "J": self.J,
            "e_ss2": self.e_ss2,
            "e_t2": self.e_t2,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "fs": self.fs,
            "steps": self.steps,
            "beta": [float(b) for b in self.beta],
            "state_names": list(self.state_names),
        }


def evaluate(problem: DesignProblem, beta) -> Fidelity:
    """J, e_ss^2 and e_t^2 for ``beta`` (two Lyapunov solves when both parts are present)."""
    b = problem.check_beta(beta)
    F = problem.phibar(b)
    rho = spectral_radius(F)
    stable = is_stable(rho)
    if not stable:
        return Fidelity(None, None, None, False, rho, b, problem.steps, problem.fs,
                        problem.state_names)
    alpha, dt, M = problem.env.alpha, problem.dt, problem.M
    e_ss2 = 0.0
    if np.any(problem.Theta) or problem.trace_Mprime:
        P_ss = solve_dlyap(F, problem.Theta)
        e_ss2 = (float(np.sum(P_ss * M)) + problem.trace_Mprime) / dt
    e_t2 = 0.0
    if np.any(problem.X0):
        P_t = solve_dlyap(F, problem.X0)
        e_t2 = float(np.sum(P_t * M))
    J = (1.0 - alpha) * e_ss2 + alpha * e_t2
    return Fidelity(J, e_ss2, e_t2, True, rho, b, problem.steps, problem.fs,
                    problem.state_names)


def cost(problem: DesignProblem, beta) -> float:
    """``J(beta) = tr(P M) + const`` from one Lyapunov solve; ``inf`` when unstable."""
    F = problem.phibar(beta)
    if not is_stable(spectral_radius(F)):
        return float("inf")
    P = solve_dlyap(F, problem.Z)
    return float(np.sum(P * problem.M)) + problem.const


@dataclass(frozen=True)
class Sensitivity:
    """J with its gradient and the matrix of Eq. (65) at one beta (``P``, ``L`` kept)."""

    J: float
    gradient: np.ndarray
    hessian: np.ndarray
    P: np.ndarray
    L: np.ndarray
    spectral_radius: float


def cost_and_gradient(problem: DesignProblem, beta, *, with_hessian: bool = True) -> Sensitivity:
    """J, dJ/dbeta (adjoint, two Lyapunov solves) and the Eq. (65) matrix.

    Raises
    ------
    UnstableDesignError
        When ``Phi_bar(beta)`` is not stable.
    """
    from .errors import UnstableDesignError

    b = problem.check_beta(beta)
    F = problem.phibar(b)
    rho = spectral_radius(F)
    if not is_stable(rho):
        raise UnstableDesignError(
            f"beta = {b.tolist()} gives an unstable discretization (spectral radius {rho:.6g})"
        )
    P = solve_dlyap(F, problem.Z)
    L = solve_dlyap(F.T, problem.M)
    xh = problem.layout.xhat
    N = problem.N
    # dJ/dbeta_i = 2 [Pi^T L Phi_bar P N^T]_ii ; Pi^T selects the x_hat rows
    LFP = L[xh, :] @ (F @ P)
    grad = 2.0 * np.einsum("ij,ij->i", LFP, N)
    if with_hessian:
        H = 2.0 * L[np.ix_(xh, xh)] * (N @ P @ N.T)
    else:
        H = np.zeros((b.size, b.size))
    J = float(np.sum(P * problem.M)) + problem.const
    return Sensitivity(J, grad, H, P, L, rho)


def newton_matrix(problem: DesignProblem, beta) -> np.ndarray:
    """The matrix of Eq. (65) (with the factor 2, see the module docstring)."""
    return cost_and_gradient(problem, beta).hessian
