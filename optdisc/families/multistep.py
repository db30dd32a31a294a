"""Open s-step formulas ``x_{k+1} = x_k + dt sum_j B_j x'_{k-j}`` (s = 1..4) with per-state
coefficients: free, consistent or of a given order, diagonal or full ``B_j``.

The order conditions of explicit Adams formulas. The update is exact for ``x(t) = t^q`` (with
``x' = q t^(q-1)``, frames at ``t_{k-j} = -j dt``) when ``sum_j b_j (-j)^(q-1) = 1/q``. A formula
has order ``p`` when this holds for ``q = 1..p``: order 1 is consistency ``sum_j B_j = I``,
order 2 adds ``-sum_j j B_j = I/2``, order 3 ``sum_j j^2 B_j = I/3``, order 4
``-sum_j j^3 B_j = I/4``. The conditions are imposed per state (diagonal) or per entry of
``B_j`` (full): ``V b = c`` with the Vandermonde rows ``V[q, j] = (-j)^q`` (``q < p``) in the
step index. ``V``'s first ``p`` columns are invertible (distinct nodes ``0, -1, ...``), so
the free parameters are the coefficients of the last ``s - p`` steps,
``phi = (B_p, ..., B_{s-1})``, and ``B_0..B_{p-1}`` follow: ``b = b_0 + Z phi`` with
``b_0`` the order-``p`` Adams-Bashforth weights (zero beyond step ``p``) and ``Z`` the
null space of ``V``. At ``p = s`` nothing is free and the family is AB-s itself
(AB3: 23/12, -16/12, 5/12; AB4: 55/24, -59/24, 37/24, -9/24).

Each free parameter multiplies one row of the update, so ``Phi_bar(phi) = Phi + Pi diag(phi)
N`` keeps the one-unit-entry-per-column form of :mod:`optdisc.families.base`: ``b_0`` goes into
``Phi`` and ``Z`` into ``N``. A diagonal parameter ``B_j[i]`` acts on row ``x_hat_i`` with
``N = dt sum_j Z[j, m] x'_{k-j,i}``; a full one ``B_j[i, l]`` acts on row ``x_hat_i`` with
the derivative of state ``l``. Every constraint level is then an unconstrained problem in
``phi``, for every solver.

References
----------
E. Hairer, S. P. Norsett, G. Wanner, *Solving Ordinary Differential Equations I*, Sec. III.1
(explicit Adams methods) and III.2 (order conditions).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import casadi as ca
import numpy as np

from ..errors import ConfigError, DimensionError, ParameterValueError
from .base import (
    FamilyMatrices,
    Formula,
    FormulaFamily,
    FrameContext,
    check_beta,
    derivative_map,
    frame_function,
    frame_inputs,
    memory_shift,
)
from .one_step import ONE_STEP
from .two_step import TWO_STEP

__all__ = [
    "MultistepFamily",
    "AdamsFormula",
    "adams_weights",
    "order_conditions",
    "MULTISTEP_FAMILIES",
    "STRUCTURES",
    "MAX_STEPS",
]

#: Coefficient structures: one coefficient per state and step, or an n x n matrix per step.
STRUCTURES = ("diagonal", "full")
#: Largest number of steps.
MAX_STEPS = 4
#: Largest violation of an order condition accepted for given coefficients.
CONDITION_TOL = 1e-12


def order_conditions(steps: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """``(V, c)`` with ``V[q, j] = (-j)^q`` and ``c[q] = 1/(q + 1)`` for ``q < order``: the
    order conditions ``V b = c`` of an explicit s-step Adams formula."""
    V = np.array([[float((-j) ** q) for j in range(steps)] for q in range(order)])
    c = np.array([1.0 / (q + 1) for q in range(order)])
    return V.reshape(order, steps), c


def adams_weights(order: int) -> tuple[float, ...]:
    """The Adams-Bashforth weights of ``order`` steps (exact rational solve of the order
    conditions): ``(1,)``, ``(3/2, -1/2)``, ``(23/12, -16/12, 5/12)``, ...."""
    s = int(order)
    V = [[Fraction((-j) ** q) for j in range(s)] for q in range(s)]
    c = [Fraction(1, q + 1) for q in range(s)]
    # Gauss-Jordan elimination in exact arithmetic
    for col in range(s):
        piv = next(r for r in range(col, s) if V[r][col] != 0)
        V[col], V[piv] = V[piv], V[col]
        c[col], c[piv] = c[piv], c[col]
        for r in range(s):
            if r != col and V[r][col] != 0:
                f = V[r][col] / V[col][col]
                V[r] = [a - f * b for a, b in zip(V[r], V[col])]
                c[r] -= f * c[col]
    return tuple(float(c[r] / V[r][r]) for r in range(s))


@dataclass(frozen=True)
class AdamsFormula(Formula):
    """A classical member given by its step weights ``weights`` (the same on every state):
    its parameter vector in the family of ``steps`` steps, order ``order`` and
    ``structure``."""

    weights: tuple = ()
    order: int = 0
    structure: str = "diagonal"

    def beta_vector(self, n: int) -> np.ndarray:
        raw = np.zeros(self.steps)
        raw[: len(self.weights)] = self.weights
        free = raw[self.order:]
        if self.structure == "diagonal":
            return np.repeat(free, n)
        return np.concatenate([w * np.eye(n).ravel() for w in free]) if free.size else \
            np.zeros(0)


class MultistepFamily(FormulaFamily):
    """``x_{k+1} = x_k + dt sum_{j<s} B_j x'_{k-j}`` with the order conditions up to
    ``order`` imposed per state (module docstring); ``structure`` ``"diagonal"`` (``B_j``
    diagonal: ``s - p`` parameters per state) or ``"full"`` (``B_j`` an n x n matrix:
    ``(s - p) n^2`` parameters).

    Parameters (``beta``) are ``phi = (B_p, ..., B_{s-1})`` stacked step by step: entry
    ``m n + i`` is ``B_{p+m}[i]`` (diagonal), entry ``m n^2 + i n + l`` is ``B_{p+m}[i, l]``
    (full, row-major).
    """

    def __init__(self, steps: int, order: int, structure: str = "diagonal"):
        if not 1 <= steps <= MAX_STEPS or not 0 <= order <= steps:
            raise ConfigError(f"no {steps}-step family of order {order}")
        if structure not in STRUCTURES:
            raise ConfigError(f"structure must be one of {', '.join(STRUCTURES)}, got "
                              f"{structure!r}")
        self.steps, self.order, self.structure = int(steps), int(order), structure
        self.lags = self.steps - 1
        self.derivative_memory = max(self.lags, 1)
        self.name = family_name(steps, order, structure)
        V, c = order_conditions(steps, order)
        p = self.order
        b0 = np.zeros(steps)
        Z = np.zeros((steps, steps - p))
        Z[p:, :] = np.eye(steps - p)
        if p:
            b0[:p] = adams_weights(p)
            Z[:p, :] = -np.linalg.solve(V[:, :p], V[:, p:])
        self.b0, self.Z, self.V, self.c = b0, Z, V, c
        level = {0: "free", 1: "consistent"}.get(p, f"order {p}")
        mat = "diagonal B_j" if structure == "diagonal" else "full n x n B_j"
        self.description = (f"{steps}-step formulas x+ = x + dt sum_j B_j x'_(k-j), {level}, "
                            f"{mat}")
        terms = " + ".join("B0*xdot_k" if j == 0 else f"B{j}*xdot_{{k-{j}}}"
                           for j in range(steps))
        self.update_text = f"x_{{k+1}} = x_k + dt*({terms})" + (
            f" (order {p}: B_0..B_{p - 1} from the order conditions)" if p else "")
        members = []
        if p == steps and steps >= 3 and structure == "diagonal":
            w = adams_weights(steps)
            members.append(AdamsFormula(
                f"ab{steps}", steps, float("nan"),
                f"Adams-Bashforth {steps}: weights "
                + ", ".join(str(Fraction(v).limit_denominator(100)) for v in w),
                self.name, w, p, structure))
        self.members = tuple(members)

    # -- coefficients ---------------------------------------------------------------------
    def _per_step(self, n: int) -> int:
        return n if self.structure == "diagonal" else n * n

    def parameter_names(self, state_names) -> tuple[str, ...]:
        names = list(state_names)
        out = []
        for m in range(self.steps - self.order):
            j = self.order + m
            if self.structure == "diagonal":
                out += [f"B{j}[{s}]" for s in names]
            else:
                out += [f"B{j}[{a},{b}]" for a in names for b in names]
        return tuple(out)

    def check_parameters(self, beta, state_names) -> np.ndarray:
        n = len(self.parameter_names(state_names))
        if n == 0:
            arr = np.asarray(beta, dtype=float).ravel() if not np.isscalar(beta) else None
            if arr is None or arr.size:
                raise DimensionError(
                    f"the {self.name} family has no free coefficient (order {self.order} "
                    f"leaves AB{self.steps} only); got {beta!r}")
            return np.zeros(0)
        return check_beta(beta, n, self.parameter_names(state_names))

    def coefficients(self, beta, n: int) -> np.ndarray:
        phi = np.asarray(beta, dtype=float).reshape(self.steps - self.order,
                                                    self._per_step(n))
        if self.structure == "diagonal":
            return self.b0[:, None] + self.Z @ phi
        eye = np.eye(n).ravel()
        return (self.b0[:, None] * eye[None, :] + self.Z @ phi).reshape(self.steps, n, n)

    def parameters_from_coefficients(self, B, n: int) -> np.ndarray:
        B = np.asarray(B, dtype=float)
        shape = (self.steps, n) if self.structure == "diagonal" else (self.steps, n, n)
        if B.shape != shape:
            raise DimensionError(f"coefficients of the {self.name} family have shape "
                                 f"{shape}, got {B.shape}")
        flat = B.reshape(self.steps, -1)
        target = self.c[:, None] * (np.ones(flat.shape[1]) if self.structure == "diagonal"
                                    else np.eye(n).ravel())[None, :]
        worst = float(np.max(np.abs(self.V @ flat - target))) if self.order else 0.0
        if not worst <= CONDITION_TOL:
            raise ParameterValueError(
                f"the coefficients violate the order-{self.order} conditions of the "
                f"{self.name} family by {worst:.3g} (sum_j B_j (-j)^q = I/(q+1), q < "
                f"{self.order}); give --order 0 (free) or coefficients of that order")
        return flat[self.order:].reshape(-1)

    def nested_family(self):
        if self.steps - 1 < max(self.order, 1):
            return None
        return _lookup(self.steps - 1, self.order, self.structure)

    def diagonal_family(self):
        return _lookup(self.steps, self.order, "diagonal")

    # -- linear model ---------------------------------------------------------------------
    def matrices(self, ctx: FrameContext) -> FamilyMatrices:
        lay, dt = ctx.layout, ctx.dt
        n, size = lay.xhat.size, lay.size
        s = self.steps
        d = [derivative_map(ctx, j) for j in range(s)]  # x'_{k-j} on the augmented state
        Phi = np.zeros((size, size))
        Phi[np.ix_(lay.xhat, lay.xhat)] = np.eye(n)
        Phi[lay.xhat, :] += dt * sum(self.b0[j] * d[j] for j in range(s))
        memory_shift(ctx, Phi, s - 1)  # x_hat_{k-j+1} -> slot j, input reads likewise
        free = s - self.order
        k = self._per_step(n)
        Pi = np.zeros((size, free * k))
        N = np.zeros((free * k, size))
        for mm in range(free):
            dz = dt * sum(self.Z[j, mm] * d[j] for j in range(s))
            for i in range(n):
                if self.structure == "diagonal":
                    Pi[lay.xhat[i], mm * n + i] = 1.0
                    N[mm * n + i] = dz[i]
                else:
                    for lcol in range(n):
                        col = mm * n * n + i * n + lcol
                        Pi[lay.xhat[i], col] = 1.0
                        N[col] = dz[lcol]
        S_prev = None
        if self.lags:
            S_prev = np.zeros((n, size))
            S_prev[:, lay.xhat_prev[:n]] = np.eye(n)
        return FamilyMatrices(Phi, Pi, N, S_prev)

    # -- nonlinear frame (simulation and generated code) --------------------------------
    def frame_function(self, n: int) -> ca.Function:
        s, free = self.steps, self.steps - self.order
        inputs = x, xd, xdp, beta, dt = frame_inputs(n, n * self.derivative_memory,
                                                     free * self._per_step(n))
        lagged = [xd] + [xdp[(j - 1) * n: j * n] for j in range(1, s)]
        acc = ca.SX.zeros(n)
        for j in range(s):
            if self.structure == "diagonal":
                Bj = self.b0[j] * ca.DM.ones(n)
                for mm in range(free):
                    if self.Z[j, mm]:
                        Bj = Bj + self.Z[j, mm] * beta[mm * n:(mm + 1) * n]
                acc += Bj * lagged[j]
            else:
                Bj = self.b0[j] * ca.DM.eye(n)
                for mm in range(free):
                    if self.Z[j, mm]:  # row-major block: CasADi reshapes column-major
                        Bj = Bj + self.Z[j, mm] * ca.reshape(
                            beta[mm * n * n:(mm + 1) * n * n], n, n).T
                acc += ca.mtimes(Bj, lagged[j])
        return frame_function("multistep_frame", inputs, x + dt * acc)

    # -- design start ---------------------------------------------------------------------
    def start_candidates(self, n: int) -> list[tuple[str, np.ndarray]]:
        """The Adams-Bashforth formulas AB-q (q = max(order, 1) .. steps) embedded with zero
        weights beyond step q: each satisfies this family's order conditions."""
        out = []
        for q in range(max(self.order, 1), self.steps + 1):
            f = AdamsFormula(f"ab{q}", self.steps, float("nan"), "", self.name,
                             adams_weights(q), self.order, self.structure)
            out.append((f"ab{q}" if q == self.steps else f"ab{q} (B_j = 0 for j >= {q})",
                        f.beta_vector(n)))
        return out

    def scalar_candidates(self, n: int, grid) -> list[tuple[str, np.ndarray]]:
        """``B_0 = c I`` with the other free weights zero (for a free family; none with
        constraints, whose classical members are their start)."""
        if self.order:
            return []
        return [(f"B0 = {c:g}, B_j = 0 for j > 0",
                 np.concatenate([c * (np.ones(n) if self.structure == "diagonal"
                                      else np.eye(n).ravel()),
                                 np.zeros((self.steps - 1) * self._per_step(n))]))
                for c in grid]


def _lookup(steps: int, order: int, structure: str) -> FormulaFamily:
    if (steps, order, structure) == (1, 0, "diagonal"):
        return ONE_STEP
    if (steps, order, structure) == (2, 1, "diagonal"):
        return TWO_STEP
    name = family_name(steps, order, structure)
    return next(f for f in MULTISTEP_FAMILIES if f.name == name)


def family_name(steps: int, order: int, structure: str = "diagonal") -> str:
    """Registry name of the s-step family of ``order`` and ``structure``: ``"3-step-order1"``,
    ``"4-step-order0-full"``."""
    return f"{steps}-step-order{order}" + ("-full" if structure == "full" else "")


#: The multistep families other than the paper's two (the one-step free diagonal family is
#: :mod:`optdisc.families.one_step`, the two-step consistent one :mod:`optdisc.families.two_step`).
MULTISTEP_FAMILIES = tuple(
    MultistepFamily(s, p, st)
    for st in STRUCTURES for s in range(1, MAX_STEPS + 1) for p in range(s + 1)
    if (s, p, st) not in ((1, 0, "diagonal"), (2, 1, "diagonal"))
)
