"""The result of a design, common to every solver."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["DesignResult", "IterationRecord"]


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of a solver: J, gradient norm, step size and beta."""

    iteration: int
    J: float
    gradient_norm: float
    epsilon: float
    beta: tuple[float, ...]


@dataclass(frozen=True)
class DesignResult:
    """An optimized formula.

    Attributes
    ----------
    beta : numpy.ndarray
        Coefficients in the model's state order.
    state_names : tuple of str
    J, e_ss2, e_t2 : float
        Fidelity at ``beta`` (recomputed by :func:`optdisc.fidelity.evaluate`, whatever the
        solver).
    stable : bool
    spectral_radius : float
        Of all of ``Phi_bar`` (decides stability).
    simulator_spectral_radius : float
        Of the simulator block of ``Phi_bar``: the formula's own margin on the linearized plant.
    solver : str
        ``"paper"``, ``"ipopt"`` or ``"ipopt-reduced"``.
    iterations : int
    evaluations : int
        Cost evaluations (``lyapunov_solves`` counts discrete Lyapunov solves where the solver
        does them; the full-space NLP does none inside its iterations).
    lyapunov_solves : int
    wall_s : float
    converged : bool
    message : str
    gradient_norm : float
        Infinity norm of dJ/dbeta at the answer (adjoint).
    controllable, observable : bool
        The Lemma's conditions ({Phi_bar, Z} controllable, {M, Phi_bar} observable) at the
        answer.
    fs : float
    steps : int
    beta0 : numpy.ndarray
        The starting point.
    history : tuple of IterationRecord
    parameter_names : tuple of str
        A name per coefficient (:attr:`optdisc.problem.DesignProblem.parameter_names`).
    """

    beta: np.ndarray
    state_names: tuple[str, ...]
    J: float
    e_ss2: float
    e_t2: float
    stable: bool
    spectral_radius: float
    simulator_spectral_radius: float
    solver: str
    iterations: int
    evaluations: int
    lyapunov_solves: int
    wall_s: float
    converged: bool
    message: str
    gradient_norm: float
    controllable: bool
    observable: bool
    fs: float
    steps: int
    beta0: np.ndarray
    history: tuple[IterationRecord, ...] = field(default=())
    parameter_names: tuple[str, ...] = ()

    @property
    def beta_by_state(self) -> dict[str, float]:
        """The coefficients by name: the state names for the paper's families (one
        coefficient per state), the family's parameter names (e.g. ``B1[zeta]``) for the
        others."""
        names = self.parameter_names or self.state_names
        return {k: float(v) for k, v in zip(names, self.beta)}

    def as_dict(self, *, history: bool = False) -> dict:
        out = {
            "beta": [float(b) for b in self.beta],
            "state_names": list(self.state_names),
            "beta_by_state": self.beta_by_state,
            "J": self.J,
            "e_ss2": self.e_ss2,
            "e_t2": self.e_t2,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "simulator_spectral_radius": self.simulator_spectral_radius,
            "solver": self.solver,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "lyapunov_solves": self.lyapunov_solves,
            "wall_s": self.wall_s,
            "converged": self.converged,
            "message": self.message,
            "gradient_norm": self.gradient_norm,
            "controllable": self.controllable,
            "observable": self.observable,
            "fs": self.fs,
            "steps": self.steps,
            "beta0": [float(b) for b in self.beta0],
        }
        if history:
            out["history"] = [
                {"iteration": h.iteration, "J": h.J, "gradient_norm": h.gradient_norm,
                 "epsilon": h.epsilon, "beta": list(h.beta)}
                for h in self.history
            ]
        return out
