"""``optdisc compare MODEL --fs HZ[,HZ...]``: every solver on the same design problems."""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..design import SOLVERS, design
from ..design.checks import LemmaWarning
from ..errors import ConfigError, OptdiscError
from ..formulas import check_steps
from . import add_model_arguments, emit_json
from .design import EXIT_UNCONVERGED, add_solver_arguments, print_lemma_warnings, solver_options
from .options import add_environment_arguments, parse_float_list, problem_from_args

__all__ = ["register", "ComparisonRow", "compare_problem", "markdown_table", "rows_as_dicts"]


@dataclass(frozen=True)
class ComparisonRow:
    """One solver on one problem; ``d_beta`` and ``rel_dJ`` are against the best (lowest J)
    stable answer on the same problem; ``controllable`` and ``observable`` are the Lemma's
    conditions at the answer (``None`` for a solver that failed)."""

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

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def compare_problem(problem, solvers, beta0=None, **options) -> list[ComparisonRow]:
    """Run each solver on ``problem``; a failing solver gives a row with status ``error``.

    ``wall_s`` is the wall time of the whole :func:`optdisc.design.design` call (start search
    and final checks included).
    """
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
                                  res.spectral_radius, res.simulator_spectral_radius))
    return rows


def rows_as_dicts(rows) -> list[dict]:
    return [r.as_dict() for r in rows]


def markdown_table(rows, state_names) -> str:
    """The comparison as a Markdown table."""
    head = ("| fs (Hz) | steps | solver | status | J | beta (" + ", ".join(state_names)
            + ") | rho | rho simulator | iterations | Lyapunov solves | wall (ms) | "
            "max abs d_beta | rel dJ |")
    lines = [head, "|" + "---|" * 13]
    for r in rows:
        beta = ", ".join(f"{b:.6f}" for b in r.beta) if r.beta else "-"
        lines.append(
            f"| {r.fs:g} | {r.steps} | {r.solver} | {r.status} | {r.J:.10g} | {beta} | "
            f"{r.spectral_radius:.6f} | {r.simulator_spectral_radius:.6f} | {r.iterations} | "
            f"{r.lyapunov_solves} | {r.wall_s * 1e3:.1f} | {r.d_beta:.2e} | "
            f"{r.rel_dJ:.2e} |")
    return "\n".join(lines)


def _solvers(text) -> list[str]:
    names = [s.strip() for s in str(text).split(",") if s.strip()]
    for s in names:
        if s not in SOLVERS:
            raise ConfigError(f"--solvers: unknown solver {s!r}; known: {', '.join(SOLVERS)}")
    if not names:
        raise ConfigError("--solvers: no solver given")
    return names


def register(sub) -> None:
    p = sub.add_parser("compare", help="every solver on the same design problems")
    add_model_arguments(p)
    p.add_argument("--fs", required=True, metavar="HZ[,HZ...]", help="frame rate(s) in Hz")
    p.add_argument("--solvers", default=",".join(SOLVERS),
                   help=f"comma-separated solvers (default: {','.join(SOLVERS)})")
    add_solver_arguments(p)
    add_environment_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run, formula=None)


def run(args) -> int:
    check_steps(args.steps)
    rates = parse_float_list(args.fs, "--fs")
    solvers = _solvers(args.solvers)
    opts = solver_options(args)
    rows = []
    model = names = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LemmaWarning)
        for fs in rates:
            problem, plant = problem_from_args(args, fs=fs)
            model, names = plant.name, problem.state_names
            beta0 = None if args.beta0 is None else problem.check_beta(
                parse_float_list(args.beta0, "--beta0"))
            if not args.json:
                print(f"fs = {problem.fs:g} Hz: {', '.join(solvers)} ...", file=sys.stderr,
                      flush=True)
            rows.extend(compare_problem(problem, solvers, beta0=beta0, **opts))
    print_lemma_warnings(caught)
    bad = [r for r in rows if r.status != "converged"]
    status = 0
    if any(r.status in ("error", "unstable") for r in bad):
        status = 2
    elif bad and not args.allow_unconverged:
        status = EXIT_UNCONVERGED
    if args.json:
        emit_json({"model": model, "state_names": list(names), "steps": args.steps,
                   "rows": rows_as_dicts(rows)})
        return status
    print(f"model {model}, {args.steps}-step formula; d_beta and dJ against the lowest J at "
          f"each rate")
    print(markdown_table(rows, names))
    for r in bad:
        print(f"optdisc: {r.solver} at fs = {r.fs:g} Hz: {r.status}: {r.message}",
              file=sys.stderr)
    return status
