"""``optdisc run STUDY``: every design and evaluation of a study, into a result bundle."""

from __future__ import annotations

import shlex
import signal
import sys
from pathlib import Path

from ..bundled import known_studies, study_path
from ..errors import ConfigError, OptdiscError
from ..study.bundle import stamp
from ..study.envelope_study import ENVELOPE_KINDS
from ..study.run import StudyInterrupted, check_dask, check_out_dir, run_study
from ..study.spec import load_study
from . import emit_json
from .options import parse_float_list

__all__ = ["register", "EXIT_TASK_FAILED", "EXIT_INTERRUPTED", "EXIT_TERMINATED"]

#: Result fields of each task in ``--json`` (design and evaluate tasks, envelope tasks).
_SHOWN_KEYS = (("J", "spectral_radius", "beta"),
               ("label", "stable_points", "n_points", "sum", "max", "beta"))

#: Exit status when at least one task or step response of the study failed (the bundle is
#: written anyway).
EXIT_TASK_FAILED = 1
#: Exit status after Ctrl-C (128 + SIGINT); the finished tasks are kept in the journal.
EXIT_INTERRUPTED = 130
#: Exit status after SIGTERM (128 + SIGTERM); as after Ctrl-C, the finished tasks are kept.
EXIT_TERMINATED = 143


def register(sub) -> None:
    p = sub.add_parser(
        "run", help="run a design study (TOML file) and write a result bundle",
        description="Run every design and evaluation of a study file in parallel and write "
        "results.json, summary.md, summary.csv and PNG plots into the output folder. Every "
        "finished task is kept in the folder's journal at once: running the same command "
        "again after a crash, kill -9, Ctrl-C, SIGTERM or a full disk reuses them and computes "
        "only the rest. The folder is locked while a run uses it.",
    )
    p.add_argument("study", metavar="STUDY", nargs="?",
                   help="a study file (see docs/studies.md) or the name of a bundled study")
    p.add_argument("--list", action="store_true",
                   help="list the bundled studies and exit")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="bundle folder (default: results/<study name>)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="parallel worker processes (default 1: in this process)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run the tasks on a Dask cluster: a scheduler address "
                   "(tcp://host:8786, see docs/studies.md) or local:N for a local cluster of "
                   "N worker processes (needs pip install 'optdisc[dask]')")
    p.add_argument("--yes", action="store_true",
                   help="run a study of more than 10,000 tasks (otherwise refused with the "
                   "count and an estimated time)")
    p.add_argument("--rates", default=None, metavar="HZ[,HZ...]",
                   help="run the study at these of its design rates only (comma-separated, "
                   "Hz): their designs and evaluations, and the step responses and heatmaps "
                   "at those rates; a later run of the whole study into the same folder "
                   "reuses them")
    p.add_argument("--force", action="store_true",
                   help="recompute every task; overwrite a folder holding another study")
    p.add_argument("--no-plots", action="store_true",
                   help="skip the PNG plots and the step-response simulations")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (bundle path, tasks, failures)")
    p.set_defaults(func=run)


def _list_studies() -> int:
    for name in known_studies():
        study = load_study(name)
        print(f"{name:<14} {study.description or study.name}  ({study_path(name)})")
    return 0


def run(args) -> int:
    if args.list:
        return _list_studies()
    if args.study is None:
        raise OptdiscError("give a study file or the name of a bundled study (optdisc run --list)")
    if args.dask is not None and args.jobs is not None:
        raise ConfigError("--jobs and --dask exclude each other (the Dask cluster's workers "
                          "run the tasks)")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be a positive integer, got {args.jobs}")
    check_dask(args.dask)
    study = load_study(args.study)
    if args.rates is not None:
        study = study.with_rates(parse_float_list(args.rates, "--rates"))
    out = Path(args.out) if args.out else Path("results") / study.name
    check_out_dir(out)
    command = shlex.join(["optdisc", "run", str(args.study), "--out", str(out)])
    try:
        result = run_study(study, out, jobs=args.jobs or 1, force=args.force,
                           progress="none" if args.quiet or args.json else "auto",
                           plots=not args.no_plots, dask=args.dask, yes=args.yes,
                           command=command)
    except StudyInterrupted as exc:
        print(f"optdisc: interrupted: {exc.done} of {exc.total} tasks finished and are kept in "
              f"{exc.journal}; run the same command again to resume (they are reused)",
              file=sys.stderr, flush=True)
        return EXIT_TERMINATED if exc.signal == signal.SIGTERM else EXIT_INTERRUPTED
    failed = result.failed
    if args.json:
        emit_json(stamp("run", {
            "study": study.name, "out": str(out), "wall_s": result.wall_s,
            "tasks": len(result.records), "reused": result.reused,
            "failed": [{"id": r.id, "error": r.error} for r in failed],
            "failed_responses": [{"fs": fs, "of": of, "error": error}
                                 for fs, of, error in result.failed_responses],
            "files": [str(f) for f in result.files],
            "results": [{"id": r.id, "status": r.status, **(
                {k: r.result.get(k) for k in _SHOWN_KEYS[r.kind in ENVELOPE_KINDS]
                 if k in r.result} if r.ok else {"error": r.error})} for r in result.records],
        }))
    else:
        print(f"study {study.name!r}: {len(result.records)} tasks ({result.reused} reused) in "
              f"{result.wall_s:.1f} s; bundle in {out}/")
        ok = [r for r in result.records if r.ok]
        for r in ok:
            if r.kind in ENVELOPE_KINDS:
                f = r.result
                print(f"  {r.id:<44} stable at {f['stable_points']}/{f['n_points']} points"
                      + (f", sum J = {f['sum']:.6e}, max J = {f['max']:.6e}"
                         if f["sum"] is not None else ""))
                continue
            J = r.result.get("J")
            print(f"  {r.id:<32} J = {J:.6e}" if J is not None
                  else f"  {r.id:<32} unstable (rho {r.result['spectral_radius']:.4f})")
        for r in failed:
            print(f"  {r.id:<32} FAILED: {r.error}")
        for fs, of, error in result.failed_responses:
            print(f"  step response of {of} at {fs:g} Hz FAILED: {error}")
    if failed:
        print(f"optdisc: error: {len(failed)} of {len(result.records)} tasks failed: "
              + ", ".join(r.id for r in failed) + f" (listed in {out / 'summary.md'})",
              file=sys.stderr)
    bad = result.failed_responses
    if bad:
        total = sum(len(by) for by in result.responses.values())
        print(f"optdisc: error: {len(bad)} of {total} step responses failed: "
              + "; ".join(f"{of} at {fs:g} Hz: {error}" for fs, of, error in bad)
              + f" (listed in {out / 'summary.md'})", file=sys.stderr)
    return EXIT_TASK_FAILED if failed or bad else 0
