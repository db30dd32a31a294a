"""``optdisc compare MODEL --fs HZ[,HZ...]``: every solver on the same design problems."""

from __future__ import annotations

import sys
import warnings

from ..analysis.comparison import compare_problem, comparison_table, rows_as_dicts
from ..design import SOLVERS
from ..design.checks import LemmaWarning
from ..errors import ConfigError
from ..families.registry import check_steps
from ..study.bundle import document, plant_parameters
from . import add_model_arguments, emit_json
from .design import EXIT_UNCONVERGED, add_solver_arguments, print_lemma_warnings, solver_options
from .options import add_environment_arguments, parse_float_list, problem_from_args

__all__ = ["register"]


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
            parameters = plant_parameters(plant)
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
        emit_json(document("comparison", {"state_names": list(names),
                                          "rows": rows_as_dicts(rows)},
                           model=model, parameters=parameters, environment=problem.env,
                           family=problem.family))
        return status
    print(f"model {model}, {args.steps}-step formula; d_beta and dJ against the lowest J at "
          f"each rate")
    print(comparison_table(rows, names))
    for r in bad:
        print(f"optdisc: {r.solver} at fs = {r.fs:g} Hz: {r.status}: {r.message}",
              file=sys.stderr)
    return status
