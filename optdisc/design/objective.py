"""The objective a design solver minimizes: J of one design problem, or a weighted sum of J
over several (the operating points of an envelope).

Every solver of :data:`optdisc.design.registry.SOLVERS` that minimizes a smooth objective
reads it through :class:`Objective`: the value and gradient (adjoint), the Eq. (65) matrix
(the paper's algorithm), the exact Hessian (Newton, IPOPT), the simulator spectral radius
that the design margin bounds (per problem, as IPOPT's constraints), the spectral radii and
J alone from which :func:`optdisc.design.start.resolve_start` finds the start, and the
finishing step. :class:`PointObjective` is J of one
:class:`~optdisc.problem.augmented.DesignProblem`,
computed by exactly the functions the solvers called before there was an interface;
:class:`SumObjective` is ``sum_i w_i J_i`` over problems sharing one coefficient layout, its
derivatives the weighted sums of the points' (the Eq. 65 matrix of a sum is the sum of the
points' matrices, so the paper's iteration runs on it unchanged).

A coefficient vector is admissible for a sum only where it is stable at every problem (also
those of weight zero: the formula runs at every operating point) and each J passes the
accuracy guard of :mod:`optdisc.fidelity`. Each problem keeps its own design margin
(:func:`~optdisc.design.checks.design_margin`): IPOPT's margin constraint is one per problem;
the solvers' tests of an iterate beyond or near the margin take the largest of them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError, DimensionError, NumericalAccuracyError, UnstableDesignError
from ..fidelity import (
    AdjointState,
    adjoint_state,
    block_radii,
    cost,
    eq65_matrix,
    evaluate,
    hessian_at,
    simulator_spectral_radius,
    value_and_gradient,
)
from ..problem.augmented import DesignProblem
from .checks import design_margin, finish, lemma_conditions, margin_note
from .result import IterationRecord, Outcome, Phase

__all__ = ["Objective", "PointObjective", "SameLayout", "SumObjective", "SumState", "SumResult",
           "as_objective"]


@runtime_checkable
class Objective(Protocol):
    """What a design solver minimizes over the coefficients ``beta``.

    ``state(beta)`` holds the Lyapunov solutions at ``beta`` (raising
    :class:`~optdisc.errors.UnstableDesignError` where a problem is unstable and
    :class:`~optdisc.errors.NumericalAccuracyError` where J fails the guard); the derivatives
    are computed from it, so a solver evaluating J, gradient and Hessian at one point solves
    once. A state has ``beta``, ``spectral_radius`` and ``simulator_spectral_radius`` (the
    largest over the problems).
    """

    problems: tuple
    fs: float
    steps: int

    @property
    def n_params(self) -> int: ...

    @property
    def parameter_names(self) -> tuple[str, ...]: ...

    @property
    def state_names(self) -> tuple[str, ...]: ...

    def check_beta(self, beta) -> np.ndarray: ...

    def state(self, beta): ...

    def value_and_gradient(self, state) -> tuple[float, np.ndarray]: ...

    def eq65_matrix(self, state) -> np.ndarray: ...

    def hessian(self, state) -> np.ndarray: ...

    def rounding_magnitude(self, state) -> float: ...

    def cost(self, beta) -> float: ...

    def radii(self, beta) -> tuple[float, float]: ...

    def simulator_radius(self, beta) -> float: ...

    def margin(self, margin=None) -> float: ...

    def margins(self, margin=None) -> np.ndarray: ...

    def finish(self, beta, **kwargs): ...


@dataclass(frozen=True, eq=False)
class PointObjective:
    """J of one design problem (see the module docstring)."""

    problem: DesignProblem

    @property
    def problems(self) -> tuple:
        return (self.problem,)

    @property
    def fs(self) -> float:
        return self.problem.fs

    @property
    def steps(self) -> int:
        return self.problem.steps

    @property
    def n_params(self) -> int:
        return self.problem.n_params

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.problem.parameter_names

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(self.problem.state_names)

    def check_beta(self, beta) -> np.ndarray:
        return self.problem.check_beta(beta)

    def state(self, beta) -> AdjointState:
        """P and L at ``beta`` (:func:`~optdisc.fidelity.adjoint_state`)."""
        return adjoint_state(self.problem, beta)

    def value_and_gradient(self, state) -> tuple[float, np.ndarray]:
        return value_and_gradient(self.problem, state)

    def eq65_matrix(self, state) -> np.ndarray:
        """The Eq. (65) matrix (:func:`~optdisc.fidelity.eq65_matrix`)."""
        H = eq65_matrix(self.problem, state)
        if not np.all(np.isfinite(H)):
            raise NumericalAccuracyError(
                f"the Eq. (65) matrix at beta = {state.beta.tolist()} is not finite")
        return H

    def hessian(self, state) -> np.ndarray:
        """J's exact Hessian (:func:`~optdisc.fidelity.hessian_at`)."""
        return hessian_at(self.problem, state)

    def rounding_magnitude(self, state) -> float:
        """``sum |P_ij M_ij|`` (paper coordinates): the size of the terms of ``tr(P M)``,
        whose rounding bounds how far J can be resolved."""
        P = self.problem.error_coordinates.to_paper_covariance(state.P)
        return float(np.sum(np.abs(P * self.problem.M)))

    def cost(self, beta) -> float:
        """J alone (:func:`~optdisc.fidelity.cost`; ``inf`` where unstable)."""
        return cost(self.problem, beta)

    def radii(self, beta) -> tuple[float, float]:
        """The spectral radius of ``Phi_bar(beta)`` and of its simulator block."""
        return block_radii(self.problem, self.problem.phibar_error(self.check_beta(beta)))

    def simulator_radius(self, beta) -> float:
        """The simulator spectral radius at ``beta`` (the design margin's measure)."""
        return simulator_spectral_radius(self.problem, self.problem.phibar(beta))

    def margin(self, margin=None) -> float:
        """The design margin (:func:`~optdisc.design.checks.design_margin`)."""
        return design_margin(self.problem, margin)

    def margins(self, margin=None) -> np.ndarray:
        """The design margin as a one-entry array (one per problem)."""
        return np.array([self.margin(margin)])

    def finish(self, beta, **kwargs):
        """The :class:`~optdisc.design.result.DesignResult` at ``beta``
        (:func:`~optdisc.design.checks.finish`)."""
        return finish(self.problem, beta, **kwargs)


@dataclass(frozen=True, eq=False)
class SumState:
    """The adjoint states of a :class:`SumObjective`'s problems at one ``beta``."""

    beta: np.ndarray
    states: tuple
    spectral_radius: float
    simulator_spectral_radius: float


@dataclass(frozen=True)
class SumResult(Outcome):
    """A solver's answer on a :class:`SumObjective`: the weighted sum ``J`` at ``beta``, its
    gradient's infinity norm and the largest radii over the problems, with the solver's
    counts, history and outcome (the fields of :class:`~optdisc.design.result.DesignResult`
    that the solvers read and set). ``points`` holds the
    :class:`~optdisc.fidelity.Fidelity` of each problem (:func:`~optdisc.fidelity.evaluate`).
    """

    beta: np.ndarray
    J: float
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
    points: tuple = ()
    history: tuple[IterationRecord, ...] = field(default=())


class SameLayout:
    """The coefficient layout that a collection of design problems shares, read from its
    first one: a :class:`SumObjective`'s, and an envelope's
    (:class:`optdisc.envelope.EnvelopeProblem`). The class has a ``problems`` attribute whose
    members have one family, frame rate and coefficient layout."""

    problems: tuple

    @property
    def steps(self) -> int:
        return self.problems[0].steps

    @property
    def n_params(self) -> int:
        return self.problems[0].n_params

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.problems[0].parameter_names

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(self.problems[0].state_names)

    def check_beta(self, beta) -> np.ndarray:
        return self.problems[0].check_beta(beta)


class SumObjective(SameLayout):
    """``sum_i w_i J_i(beta)`` over ``problems`` (see the module docstring).

    Parameters
    ----------
    problems : sequence of DesignProblem
        One coefficient layout, one frame rate and family.
    weights : sequence of float
        One non-negative weight per problem, at least one positive.
    labels : sequence of str, optional
        A name per problem for messages (e.g. ``"W=12000"``).
    """

    def __init__(self, problems: Sequence[DesignProblem], weights, labels=None):
        self.problems = tuple(problems)
        if not self.problems or not all(isinstance(p, DesignProblem) for p in self.problems):
            raise ConfigError("a sum objective needs one or more DesignProblems")
        first = self.problems[0]
        for p in self.problems[1:]:
            if (p.parameter_names != first.parameter_names or p.fs != first.fs
                    or p.family is not first.family):
                raise DimensionError("the problems of a sum objective must share the frame "
                                     "rate, the formula family and the coefficients")
        self.weights = np.asarray([float(w) for w in weights])
        if self.weights.shape != (len(self.problems),) or not (
                np.all(np.isfinite(self.weights)) and np.all(self.weights >= 0)
                and np.any(self.weights > 0)):
            raise ConfigError(f"a sum objective needs one finite weight >= 0 per problem, "
                              f"not all zero; got {self.weights.tolist()}")
        self.labels = (tuple(str(s) for s in labels) if labels is not None else
                       tuple(f"point {i + 1}" for i in range(len(self.problems))))
        self.fs = first.fs

    def state(self, beta) -> SumState:
        """Every problem's adjoint state at ``beta``.

        Raises
        ------
        UnstableDesignError, NumericalAccuracyError
            At the first problem where ``beta`` is unstable or J fails the guard (named).
        """
        b = self.check_beta(beta)
        states = []
        for label, p in zip(self.labels, self.problems):
            try:
                states.append(adjoint_state(p, b))
            except (UnstableDesignError, NumericalAccuracyError) as exc:
                raise type(exc)(f"operating point {label}: {exc}") from exc
        return SumState(b, tuple(states), max(s.spectral_radius for s in states),
                        max(s.simulator_spectral_radius for s in states))

    def point_values(self, state: SumState) -> tuple[np.ndarray, np.ndarray]:
        """``w_i J_i`` and their gradients (rows) at ``state``."""
        vg = [value_and_gradient(p, s) for p, s in zip(self.problems, state.states)]
        return (self.weights * np.array([J for J, _ in vg]),
                self.weights[:, None] * np.array([g for _, g in vg]))

    def point_hessians(self, state: SumState) -> np.ndarray:
        """The exact Hessians of ``w_i J_i`` at ``state``."""
        return np.array([w * hessian_at(p, s) for w, p, s in
                         zip(self.weights, self.problems, state.states)])

    def value_and_gradient(self, state: SumState) -> tuple[float, np.ndarray]:
        J, G = self.point_values(state)
        return float(np.sum(J)), G.sum(axis=0)

    def eq65_matrix(self, state: SumState) -> np.ndarray:
        """The sum of the points' Eq. (65) matrices, weighted."""
        H = sum(w * eq65_matrix(p, s) for w, p, s in
                zip(self.weights, self.problems, state.states))
        if not np.all(np.isfinite(H)):
            raise NumericalAccuracyError(
                f"the Eq. (65) matrix at beta = {state.beta.tolist()} is not finite")
        return H

    def hessian(self, state: SumState) -> np.ndarray:
        """The weighted sum of the points' exact Hessians."""
        return self.point_hessians(state).sum(axis=0)

    def rounding_magnitude(self, state: SumState) -> float:
        """``sum_i w_i sum |P_i M_i|``: the size of the terms of the weighted ``tr(P M)``."""
        return float(sum(w * np.sum(np.abs(
            p.error_coordinates.to_paper_covariance(s.P) * p.M))
            for w, p, s in zip(self.weights, self.problems, state.states)))

    def cost(self, beta) -> float:
        """The weighted sum of J; ``inf`` where ``beta`` is unstable at any problem (also
        one of weight zero)."""
        b = self.check_beta(beta)
        J = np.array([cost(p, b) for p in self.problems])
        if not np.all(np.isfinite(J)):
            return float("inf")
        return float(np.sum(self.weights * J))

    def radii(self, beta) -> tuple[float, float]:
        """The largest spectral radius of ``Phi_bar(beta)`` and of its simulator block over
        the problems."""
        b = self.check_beta(beta)
        r = [block_radii(p, p.phibar_error(b)) for p in self.problems]
        return max(x[0] for x in r), max(x[1] for x in r)

    def simulator_radius(self, beta) -> float:
        b = self.check_beta(beta)
        return max(simulator_spectral_radius(p, p.phibar(b)) for p in self.problems)

    def margin(self, margin=None) -> float:
        """The largest of the problems' design margins (``margin`` itself when given): the
        solvers' tests of an iterate beyond or near the margin use it (kept at every
        problem, it keeps each problem's own)."""
        return float(np.max(self.margins(margin)))

    def margins(self, margin=None) -> np.ndarray:
        """Each problem's design margin (``margin`` itself when given): IPOPT's constraints,
        one per problem, and the answer's test (:meth:`finish`)."""
        return np.array([design_margin(p, margin) for p in self.problems])

    def finish(self, beta, *, solver: str, beta0, iterations: int, evaluations: int,
               lyapunov_solves: int, wall_s: float, converged: bool, stop_reason: str,
               stop_detail: str, start: str = "", phases=(), on_bounds=(), bounds=(),
               notes=(), history=(), margin: float | None = None, state=None) -> SumResult:
        """The :class:`SumResult` at ``beta``, each problem re-evaluated by
        :func:`~optdisc.fidelity.evaluate` (as :func:`~optdisc.design.checks.finish` judges
        a point design): not converged where unstable at a problem or beyond the design
        margin at one. The outcome arguments are those of
        :func:`~optdisc.design.checks.finish`; its ``message`` is their rendering
        (:func:`~optdisc.design.result.render_message`)."""
        phases = tuple(phases) or (Phase(solver, int(iterations), str(stop_detail)),)
        notes = [n for n in notes if n]
        margins = self.margins(margin)
        b, b0 = self.check_beta(beta), self.check_beta(beta0)
        points = []
        for label, p in zip(self.labels, self.problems):
            try:
                points.append(evaluate(p, b))
            except NumericalAccuracyError as exc:
                raise NumericalAccuracyError(f"operating point {label}: {exc}") from exc
        stable = all(f.stable for f in points)
        rho = max(float(f.spectral_radius) for f in points)
        rho_sim = max(float(f.simulator_spectral_radius) for f in points)
        if stable:
            J = float(np.sum(self.weights * np.array([f.J for f in points])))
            at = state if state is not None and np.array_equal(state.beta, b) else None
            g = self.value_and_gradient(at if at is not None else self.state(b))[1]
            gnorm = float(np.max(np.abs(g))) if g.size else 0.0
            lemma = [lemma_conditions(p, b) for p in self.problems]
            ctrb, obsv = all(c for c, _ in lemma), all(o for _, o in lemma)
            radii = np.array([float(f.simulator_spectral_radius) for f in points])
            beyond = np.flatnonzero(radii > 1.0 - 0.5 * margins)
            if beyond.size:
                i = int(beyond[0])
                converged, stop_reason = False, "beyond-margin"
                notes.append(f"the answer lies beyond the design margin at {self.labels[i]} "
                             f"(simulator spectral radius {radii[i]:.12g} > 1 - "
                             f"{margins[i]:g})")
            else:
                i = int(np.argmax(radii + margins))  # the closest to its limit
                if margin_note(radii[i], margins[i]):
                    notes.append(margin_note(radii[i], margins[i]).removeprefix("; "))
        else:
            J, gnorm, ctrb, obsv, converged = math.inf, math.nan, False, False, False
            stop_reason = "unstable"
            bad = [lb for lb, f in zip(self.labels, points) if not f.stable]
            notes.append(f"the answer is UNSTABLE at {'; '.join(bad)}")
        hist = tuple(h if isinstance(h, IterationRecord) else IterationRecord(*h)
                     for h in history)
        return SumResult(b, J, stable, rho, rho_sim, solver, int(iterations),
                         int(evaluations), int(lyapunov_solves), float(wall_s),
                         bool(converged), gnorm, ctrb, obsv, float(self.fs),
                         int(self.steps), b0, tuple(points), hist, start=str(start),
                         phases=tuple(phases), stop_reason=str(stop_reason),
                         stop_detail=str(stop_detail), on_bounds=tuple(on_bounds),
                         bounds=tuple(bounds), notes=tuple(notes))


def as_objective(problem) -> Objective:
    """``problem`` as an :class:`Objective`: a :class:`~optdisc.problem.augmented.DesignProblem` as
    its
    :class:`PointObjective`, an objective as itself.

    Raises
    ------
    ConfigError
        ``problem`` is neither.
    """
    if isinstance(problem, DesignProblem):
        return PointObjective(problem)
    if isinstance(problem, (PointObjective, SumObjective)) or isinstance(problem, Objective):
        return problem
    from ..problem.augmented import check_problem

    check_problem(problem)  # the refusal naming how to build a problem
    raise ConfigError(f"not a design objective: {type(problem).__name__}")
