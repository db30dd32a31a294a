"""Every design solver on the same design problem, side by side: J, beta, iterations, cost
and the distance to the best answer."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..design import SOLVERS, design
from ..design.result import Phase
from ..errors import ConfigError, OptdiscError
from ..problem.augmented import check_problem

__all__ = ["ComparisonRow", "compare_problem", "comparison_table", "rows_as_dicts"]


@dataclass(frozen=True)
class ComparisonRow:
    """One solver on one problem; ``d_beta`` and ``rel_dJ`` are against the best (lowest J)
    stable answer on the same problem; ``controllable`` and ``observable`` are the Lemma's
    conditions at the answer (``None`` for a solver that failed); the two spectral radii are
    of all of ``Phi_bar`` and of its simulator block."""

    fs: float
    steps: int
    solver: str
    status: str
    J: float
    beta: tuple[float, ...]
    iterations: int
    lyapunov_solves: int
    wall_s: float
    converged: bool
    stable: bool
    d_beta: float
    rel_dJ: float
    message: str
    controllable: bool | None = None
    observable: bool | None = None
    spectral_radius: float = float("nan")
    simulator_spectral_radius: float = float("nan")
    e_ss2: float = float("nan")
    e_t2: float = float("nan")
    J_error_bound: float | None = None
    coefficients: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    start: str = ""
    phases: tuple[Phase, ...] = ()
    on_bounds: tuple[str, ...] = ()
    stop_reason: str = ""

    def as_dict(self) -> dict:
        """The row as plain data: the fidelity record under
        :data:`~optdisc.fidelity.FIDELITY_KEYS` (J and its parts ``None`` where the answer is
        unstable or the solver failed), the step weights ``coefficients`` and the solver's
        structured outcome."""
        ok = self.stable and self.status != "error"
        out = {k: getattr(self, k) for k in self.__dataclass_fields__
               if k not in ("phases", "coefficients")}
        out.update({k: (getattr(self, k) if ok else None) for k in ("J", "e_ss2", "e_t2",
                                                                     "J_error_bound")})
        out["coefficients"] = np.asarray(self.coefficients, dtype=float).tolist()
        out["phases"] = [p.as_dict() for p in self.phases]
        return out


def compare_problem(problem, solvers, beta0=None, **options) -> list[ComparisonRow]:
    """Run each solver on ``problem``; a failing solver gives a row with status ``error``.

    ``solvers`` is a list of names of :data:`optdisc.design.SOLVERS` (a single name is not a
    list: it is refused, as are unknown names, before any solver runs).

    ``wall_s`` is the wall time of the whole :func:`optdisc.design.design` call (start search
    and final checks included).
    """
    check_problem(problem)
    if isinstance(solvers, str) or not all(isinstance(s, str) for s in solvers):
        raise ConfigError(
            f"solvers must be a list of solver names (e.g. [{solvers!r}] or "
            f"{list(SOLVERS)}), got {type(solvers).__name__} {solvers!r}")
    unknown = [s for s in solvers if s not in SOLVERS]
    if unknown or not solvers:
        raise ConfigError(f"solvers: unknown solver(s) {', '.join(map(repr, unknown))}; known "
                          f"solvers: {', '.join(SOLVERS)}" if unknown else
                          "solvers: the list is empty; name at least one solver")
    raw = []
    for name in solvers:
        t0 = time.perf_counter()
        try:
            res = design(problem, name, beta0=beta0, **options)
        except OptdiscError as exc:
            raw.append((name, None, time.perf_counter() - t0, str(exc)))
        else:
            raw.append((name, res, time.perf_counter() - t0, res.message))
    ok = [r for _, r, _, _ in raw if r is not None and r.stable]
    best = min(ok, key=lambda r: r.J) if ok else None
    rows = []
    for name, res, wall, msg in raw:
        if res is None:
            rows.append(ComparisonRow(problem.fs, problem.steps, name, "error", float("nan"), (),
                                      0, 0, wall, False, False, float("nan"), float("nan"), msg))
            continue
        status = "converged" if res.converged else "not converged"
        if not res.stable:
            status = "unstable"
        d_beta = float(np.max(np.abs(res.beta - best.beta))) if best is not None else np.nan
        rel = abs(res.J - best.J) / abs(best.J) if best is not None else np.nan
        rows.append(ComparisonRow(problem.fs, problem.steps, name, status, float(res.J),
                                  tuple(float(b) for b in res.beta), res.iterations,
                                  res.lyapunov_solves, wall, res.converged, res.stable,
                                  d_beta, float(rel), msg, res.controllable, res.observable,
                                  res.spectral_radius, res.simulator_spectral_radius,
                                  float(res.e_ss2), float(res.e_t2), res.J_error_bound,
                                  np.asarray(res.coefficients), res.start, res.phases,
                                  res.on_bounds, res.stop_reason))
    return rows


def rows_as_dicts(rows) -> list[dict]:
    """The rows as JSON-ready dicts."""
    return [r.as_dict() for r in rows]


def comparison_table(rows, state_names, *, timings=True) -> str:
    """The comparison as a Markdown table; ``timings=False`` leaves out the wall-time column
    (for committed documents: times belong in benchmark output)."""
    head = ("| fs (Hz) | steps | solver | status | J | beta (" + ", ".join(state_names)
            + ") | rho | rho simulator | iterations | Lyapunov solves | "
            + ("wall (ms) | " if timings else "") + "max abs d_beta | rel dJ |")
    lines = [head, "|" + "---|" * (13 if timings else 12)]
    for r in rows:
        beta = ", ".join(f"{b:.6f}" for b in r.beta) if r.beta else "-"
        wall = f"{r.wall_s * 1e3:.1f} | " if timings else ""
        lines.append(
            f"| {r.fs:g} | {r.steps} | {r.solver} | {r.status} | {r.J:.10g} | {beta} | "
            f"{r.spectral_radius:.6f} | {r.simulator_spectral_radius:.6f} | {r.iterations} | "
            f"{r.lyapunov_solves} | {wall}{r.d_beta:.2e} | {r.rel_dJ:.2e} |")
    return "\n".join(lines)
