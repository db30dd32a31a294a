"""The result of a design, common to every solver: the answer, its fidelity and the solver's
structured outcome (the start that won, the phases and their hand-overs, the coefficients on
a bound, why it stopped), of which :attr:`DesignResult.message` is a rendering."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..fidelity import Fidelity

__all__ = ["DesignResult", "IterationRecord", "Phase", "STOP_REASONS", "render_message",
           "Outcome"]

#: The values of :attr:`DesignResult.stop_reason` and what each means.
STOP_REASONS = {
    "converged": "the solver's convergence test passed",
    "rounding-level": "J is at its rounding level: no step can decrease it (converged)",
    "stalled": "a refinement no longer moves the coefficients (converged)",
    "iteration-limit": "the iteration limit stopped the solver (not converged)",
    "no-decrease": "no step along the search direction decreases J (not converged)",
    "beyond-margin": "the answer lies beyond the design margin (not converged)",
    "unstable": "the answer is unstable (not converged)",
}


@dataclass(frozen=True)
class IterationRecord:
    """One iteration of a solver: J, gradient norm, step size and beta."""

    iteration: int
    J: float
    gradient_norm: float
    epsilon: float
    beta: tuple[float, ...]


@dataclass(frozen=True)
class Phase:
    """One phase of a design: the solver (or solver stage) that ran, its iterations and why
    it ended (for every phase but the last, the reason it handed the design to the next; for
    the last, the detail of the result's stop reason)."""

    solver: str
    iterations: int
    reason: str

    def as_dict(self) -> dict:
        return {"solver": self.solver, "iterations": int(self.iterations),
                "reason": self.reason}


def render_message(phases, stop_detail: str, start: str, on_bounds, bounds, converged: bool,
                   notes) -> str:
    """The one-line account of a design from its structured outcome: the hand-overs, the
    last phase's stop detail, the start, the coefficients on a bound and the notes."""
    parts = []
    for here, nxt in zip(phases[:-1], phases[1:]):
        parts.append(f"{here.solver} handed over to {nxt.solver} after {here.iterations} "
                     f"iteration(s): {here.reason}")
    parts.append(stop_detail)
    if start:
        parts.append(f"start: {start}")
    if on_bounds:
        lo, hi = bounds
        where = f"{len(on_bounds)} coefficient(s) on the bounds ({lo:g}, {hi:g})"
        parts.append(where + (": a box-constrained optimum, the gradient there is not zero"
                              if converged else ""))
    parts.extend(notes)
    return "; ".join(p for p in parts if p)


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """The structured outcome every design record carries (:class:`DesignResult`, the
    weighted sum's and the envelope's answers): the start that won, the phases and their
    hand-overs, the coefficients on a bound of the box, why the design stopped and the notes,
    of which :attr:`message` is a rendering. (The record also has ``solver``,
    ``iterations`` and ``converged``.)"""

    start: str = ""
    phases: tuple[Phase, ...] = ()
    on_bounds: tuple = ()
    bounds: tuple[float, ...] = ()
    stop_reason: str = "converged"
    stop_detail: str = ""
    notes: tuple[str, ...] = ()

    @property
    def message(self) -> str:
        """The outcome in one line, rendered from :attr:`phases`, :attr:`stop_detail`,
        :attr:`start`, :attr:`on_bounds` and :attr:`notes`."""
        return render_message(self.phases or (Phase(self.solver, self.iterations,
                                                    self.stop_detail),),
                              self.stop_detail, self.start, self.on_bounds, self.bounds,
                              self.converged, self.notes)

    def outcome(self) -> dict:
        """The structured outcome as plain data: ``start``, ``phases``, ``on_bounds``,
        ``stop_reason``, ``stop_detail``, ``notes`` and the rendered ``message``."""
        return {"start": self.start, "phases": [p.as_dict() for p in self.phases],
                "on_bounds": list(self.on_bounds), "stop_reason": self.stop_reason,
                "stop_detail": self.stop_detail, "notes": list(self.notes),
                "message": self.message}


@dataclass(frozen=True)
class DesignResult(Outcome):
    """An optimized formula.

    Attributes
    ----------
    beta : numpy.ndarray
        The family's free coefficients (layout ``parameter_names``).
    state_names : tuple of str
    J, e_ss2, e_t2 : float
        Fidelity at ``beta`` (recomputed by :func:`optdisc.fidelity.evaluate`, whatever the
        solver; ``inf`` when unstable).
    stable : bool
    spectral_radius : float
        Of all of ``Phi_bar`` (decides stability).
    simulator_spectral_radius : float
        Of the simulator block of ``Phi_bar``: the formula's own margin on the linearized plant.
    solver : str
        The registered solver's name (:data:`optdisc.design.SOLVERS`).
    iterations : int
    evaluations : int
        Cost evaluations (``lyapunov_solves`` counts discrete Lyapunov solves where the solver
        does them; the full-space NLP does none inside its iterations).
    lyapunov_solves : int
    wall_s : float
    converged : bool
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
        A name per coefficient (:attr:`optdisc.problem.augmented.DesignProblem.parameter_names`).
    J_error_bound : float or None
        The estimate of J's absolute error (``None`` when unstable).
    J_linearization_error : float or None
        The estimate of J's absolute error from the plant's linearization where its Jacobians
        are central differences (:attr:`optdisc.fidelity.Fidelity.J_linearization_error`;
        ``None`` where they are exact or J is infinite).
    family, order, structure : str, int, str
        The formula family's registered name, its order conditions and its structure.
    coefficients : numpy.ndarray
        The step weights at ``beta``: shape ``(steps, n)`` (diagonal) or ``(steps, n, n)``
        (full), in state order (:meth:`optdisc.families.base.FormulaFamily.coefficients`).
    start : str
        The start the design began from (e.g. ``"given beta0"``, ``"scalar member ab2"``).
    phases : tuple of Phase
        The solvers that ran, in order, each with its iterations and why it ended.
    on_bounds : tuple of str
        The coefficients (names of ``parameter_names``) that end on a bound of the box.
    bounds : tuple of float
        The box ``(lo, hi)`` of a bounded design (empty without one).
    stop_reason : str
        Why the design stopped: a key of :data:`STOP_REASONS`.
    stop_detail : str
        The solver's own account of its stop (its test and the values that passed it, or
        IPOPT's return status).
    notes : tuple of str
        Remarks on the answer (the design margin, shifted Hessians, J's curvature at an
        unconverged iterate).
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
    gradient_norm: float
    controllable: bool
    observable: bool
    fs: float
    steps: int
    beta0: np.ndarray
    history: tuple[IterationRecord, ...] = field(default=())
    parameter_names: tuple[str, ...] = ()
    J_error_bound: float | None = None
    family: str = ""
    order: int = 0
    structure: str = "diagonal"
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    J_linearization_error: float | None = None

    @property
    def fidelity(self) -> Fidelity:
        """The :class:`~optdisc.fidelity.Fidelity` record of the answer (J and its parts
        ``None`` when unstable, as :func:`~optdisc.fidelity.evaluate` gives them)."""
        def part(v):
            return float(v) if self.stable else None

        return Fidelity(part(self.J), part(self.e_ss2), part(self.e_t2), bool(self.stable),
                        float(self.spectral_radius), float(self.simulator_spectral_radius),
                        self.J_error_bound if self.stable else None, np.asarray(self.beta),
                        int(self.steps), float(self.fs), tuple(self.state_names),
                        self.J_linearization_error if self.stable else None)

    @property
    def beta_by_state(self) -> dict[str, float]:
        """The coefficients by name: the state names for the paper's families (one
        coefficient per state), the family's parameter names (e.g. ``B1[zeta]``) for the
        others."""
        names = self.parameter_names or self.state_names
        return {k: float(v) for k, v in zip(names, self.beta)}

    def as_dict(self, *, history: bool = False) -> dict:
        """The result as plain data: the family (``family``, ``steps``, ``order``,
        ``structure``), ``coefficients`` (``steps`` lists of n numbers, or n x n nested
        lists), ``beta`` and its names, the fidelity record (the keys of
        :data:`~optdisc.fidelity.FIDELITY_KEYS`), the solver's counts and its structured
        outcome (:meth:`outcome`)."""
        out = {
            "family": self.family, "steps": int(self.steps), "order": int(self.order),
            "structure": self.structure,
            "coefficients": np.asarray(self.coefficients, dtype=float).tolist(),
            "beta": [float(b) for b in self.beta],
            "parameter_names": list(self.parameter_names or self.state_names),
            "state_names": list(self.state_names),
            "beta_by_state": self.beta_by_state,
            **self.fidelity.record(),
            "fs": self.fs,
            "solver": self.solver,
            "iterations": self.iterations,
            "evaluations": self.evaluations,
            "lyapunov_solves": self.lyapunov_solves,
            "wall_s": self.wall_s,
            "converged": self.converged,
            **self.outcome(),
            "gradient_norm": self.gradient_norm,
            "controllable": self.controllable,
            "observable": self.observable,
            "beta0": [float(b) for b in self.beta0],
        }
        if history:
            out["history"] = [
                {"iteration": h.iteration, "J": h.J, "gradient_norm": h.gradient_norm,
                 "epsilon": h.epsilon, "beta": list(h.beta)}
                for h in self.history
            ]
        return out

