"""Run a design study: its independent designs and evaluations as tasks on any Executor.

Every design (frame rate x formula family x solver) and every evaluation of a classical formula
(frame rate x formula) is one task. A task is the call ``run_task(spec)`` of a top-level function
on a plain-data ``spec`` (model reference, overrides, fs, steps, solver, options, environment
keyword arguments); the worker rebuilds the plant and the design problem itself, so the tasks
pickle and run on any :class:`concurrent.futures.Executor`: a process pool (the default with
``jobs > 1``), the in-process :class:`SerialExecutor` (``jobs == 1``), or a Dask cluster's
``distributed.Client(...).get_executor()``.

A task never raises: an error inside it (a model factory that fails, a rate with no stable
start, ...) comes back as a failed record carrying the error, and the other tasks go on. Tasks
whose settings key is already in the results folder are reused unless ``force``.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
import sys
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError
from .serialize import dumps
from .study import FORMULA_FAMILIES, Study

__all__ = [
    "TaskRecord",
    "StudyResult",
    "SerialExecutor",
    "study_tasks",
    "task_key",
    "run_task",
    "run_response_task",
    "response_tasks",
    "step_amplitudes",
    "run_study",
]


@dataclass(frozen=True)
class TaskRecord:
    """One finished task of a study.

    Attributes
    ----------
    id : str
        Readable identifier, e.g. ``"fs35-two-step-paper"`` or ``"fs35-ab2"``.
    key : str
        Hash of the settings (reuse across runs is keyed by it).
    kind : str
        ``"design"`` (an optimized formula) or ``"evaluate"`` (a classical formula).
    settings : dict
        The plain-data task spec.
    status : str
        ``"ok"`` or ``"failed"``.
    result : dict or None
        ``DesignResult.as_dict()`` or ``Fidelity.as_dict()`` (plus ``beta``), when ok.
    error : str or None
        ``"ErrorType: message"`` when failed.
    wall_s : float
        Wall time of the task in its worker.
    reused : bool
        Taken from an earlier run's ``results.json``.
    traceback : str or None
        The worker's (shortened) traceback of a failure, for debugging.
    """

    id: str
    key: str
    kind: str
    settings: dict
    status: str
    result: dict | None = None
    error: str | None = None
    wall_s: float = 0.0
    reused: bool = False
    traceback: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def as_dict(self) -> dict:
        out = {"id": self.id, "key": self.key, "kind": self.kind, "settings": self.settings,
               "status": self.status, "result": self.result, "error": self.error,
               "wall_s": self.wall_s}
        if self.traceback:
            out["traceback"] = self.traceback
        return out


@dataclass(frozen=True)
class StudyResult:
    """The outcome of :func:`run_study`.

    Attributes
    ----------
    study : Study
    out_dir : pathlib.Path
    records : tuple of TaskRecord
        In the study's order (rates, then families and solvers, then classical formulas).
    responses : dict
        Step responses by frame rate (see :mod:`optdisc.bundle`), empty without a scenario.
    wall_s : float
    files : tuple of pathlib.Path
        The files of the bundle.
    """

    study: Study
    out_dir: Path
    records: tuple[TaskRecord, ...]
    responses: dict = field(default_factory=dict)
    wall_s: float = 0.0
    files: tuple[Path, ...] = ()

    @property
    def failed(self) -> tuple[TaskRecord, ...]:
        return tuple(r for r in self.records if not r.ok)

    @property
    def ok(self) -> bool:
        return not self.failed

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.records)

    def record(self, task_id: str) -> TaskRecord:
        for r in self.records:
            if r.id == task_id:
                return r
        raise KeyError(f"no task {task_id!r} in study {self.study.name!r}")


class SerialExecutor(cf.Executor):
    """Runs each task at submission, in this process (``jobs == 1``; no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
        fut = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the future like a pool does
            fut.set_exception(exc)
        return fut


#: Submission order of the tasks (typical cost, most expensive first).
_COST_RANK = {"paper": 0, "ipopt": 1, "ipopt-reduced": 2}


def _fs_label(fs: float) -> str:
    return f"fs{fs:g}"


def task_key(spec: dict) -> str:
    """Hash of a task's settings (everything but its id) and of the optdisc version."""
    from ._version import __version__

    data = {k: v for k, v in spec.items() if k != "id"}
    data["optdisc"] = __version__
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def study_tasks(study: Study) -> list[dict]:
    """The plain-data specs of every task of ``study``, in report order."""
    base = {
        "model": study.model.ref,
        "parameters": dict(study.model.parameters),
        "environment": dict(study.environment),
    }
    tasks = []
    for fs in study.design.rates:
        for family in study.design.formulas:
            for solver in study.design.solvers:
                tasks.append({
                    **base, "id": f"{_fs_label(fs)}-{family}-{solver}", "kind": "design",
                    "fs": fs, "steps": FORMULA_FAMILIES[family], "family": family,
                    "solver": solver, "options": dict(study.design.options.get(solver, {})),
                })
        for name in study.design.compare:
            from .formulas import get_formula

            tasks.append({
                **base, "id": f"{_fs_label(fs)}-{name}", "kind": "evaluate", "fs": fs,
                "steps": get_formula(name).steps, "formula": name,
            })
    for t in tasks:
        t["key"] = task_key(t)
    return tasks


def _problem(spec: dict):
    from .environment import Environment
    from .loading import load_plant
    from .problem import make_problem

    plant = load_plant(spec["model"], spec["parameters"])
    family = spec.get("family") or spec["steps"]  # a design names its family
    return make_problem(plant, spec["fs"], family, Environment(**spec["environment"]))


def run_task(spec: dict) -> dict:
    """Run one task (a design or an evaluation) from its plain-data ``spec``.

    A top-level function so that it pickles for process pools and Dask workers. It rebuilds the
    plant and the problem in the worker and never raises: failures are returned as
    ``{"status": "failed", "error": ...}``.
    """
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            problem = _problem(spec)
            if spec["kind"] == "design":
                from .design import design

                res = design(problem, spec["solver"], **spec["options"])
                result = res.as_dict()
            else:
                from .fidelity import evaluate
                from .formulas import get_formula

                fid = evaluate(problem, get_formula(spec["formula"]).beta_vector(problem.n))
                result = fid.as_dict()
            out = {"status": "ok", "result": _plain_json(result)}
        except Exception as exc:  # noqa: BLE001 - reported per task, the study goes on
            out = {"status": "failed", "error": _describe(exc),
                   "traceback": traceback.format_exc(limit=6)}
    if out["status"] == "ok":  # e.g. the Lemma's conditions failing at the answer
        out["result"]["warnings"] = sorted({f"{w.category.__name__}: {w.message}"
                                            for w in caught})
    out["wall_s"] = time.perf_counter() - t0
    return out


def _describe(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[-1] if msg else repr(exc)}"


def _plain_json(obj):
    """Round-trip through JSON so results are plain (and equal to what the bundle reads)."""
    return json.loads(dumps(obj))


class _Progress:
    """tqdm on a terminal, one plain line per task otherwise, or a user callable."""

    def __init__(self, mode, total: int, stream):
        self.mode, self.total, self.done, self.stream = mode, total, 0, stream
        self.bar = None
        if mode == "auto":
            self.mode = "bar" if getattr(stream, "isatty", lambda: False)() else "lines"
        if self.mode == "bar":
            try:
                from tqdm import tqdm
            except ImportError:
                self.mode = "lines"
            else:
                self.bar = tqdm(total=total, unit="task", file=stream, dynamic_ncols=True)

    def update(self, rec: TaskRecord):
        self.done += 1
        if callable(self.mode):
            self.mode(self.done, self.total, rec)
        elif self.bar is not None:
            self.bar.set_postfix_str(rec.id + ("" if rec.ok else " FAILED"), refresh=False)
            self.bar.update(1)
        elif self.mode == "lines":
            what = "reused" if rec.reused else f"{rec.wall_s:.2f} s"
            tail = "ok" if rec.ok else f"FAILED: {rec.error}"
            print(f"[{self.done}/{self.total}] {rec.id}: {tail} ({what})", file=self.stream,
                  flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _make_executor(jobs: int):
    if jobs == 1:
        return SerialExecutor()
    import multiprocessing as mp

    # spawn: workers start clean (no fork of a process holding threads or CasADi state)
    return cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"))


def _execute(ex, fn, tasks):
    """Yield ``(task, result)`` as tasks finish (in order, one at a time, on a
    :class:`SerialExecutor`); an exception of the executor itself (a crashed worker, an
    unpicklable task) becomes a failed result."""

    def outcome(fut):
        try:
            return fut.result()
        except Exception as exc:  # noqa: BLE001 - reported per task, the study goes on
            return {"status": "failed", "error": f"worker failed: {_describe(exc)}",
                    "wall_s": 0.0}

    if isinstance(ex, SerialExecutor):
        for t in tasks:
            yield t, outcome(ex.submit(fn, t))
        return
    futures = {ex.submit(fn, t): t for t in tasks}
    for fut in cf.as_completed(futures):
        yield futures[fut], outcome(fut)


def _check_jobs(jobs) -> int:
    if jobs is None:
        return os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs must be a positive integer, got {jobs!r}")
    return jobs


def run_study(
    study: Study,
    out_dir,
    executor: cf.Executor | None = None,
    jobs: int | None = 1,
    force: bool = False,
    progress: str | Callable = "auto",
    stream=None,
    plots: bool = True,
) -> StudyResult:
    """Run every task of ``study`` and write the result bundle into ``out_dir``.

    Parameters
    ----------
    study : Study
        From :func:`optdisc.study.load_study`.
    out_dir : path
        The bundle folder (created). A folder holding results of a different study is refused
        unless ``force``; results of the same study are reused task by task (by settings key)
        unless ``force``.
    executor : concurrent.futures.Executor, optional
        Where the tasks run, e.g. ``distributed.Client(...).get_executor()``. Not shut down
        here. Default: a process pool of ``jobs`` workers (in-process when ``jobs == 1``).
    jobs : int, optional
        Workers of the default executor (``None``: one per CPU).
    force : bool
        Recompute everything and overwrite a folder of another study.
    progress : "auto", "bar", "lines", "none" or callable
        ``"auto"``: a tqdm bar on a terminal, plain lines otherwise; a callable receives
        ``(done, total, TaskRecord)``.
    stream : file, optional
        Where progress goes (default ``sys.stderr``).
    plots : bool
        Write the PNG plots (and compute the step responses of the scenario).

    Returns
    -------
    StudyResult
        ``result.ok`` is False when a task failed; the bundle is written in any case.
    """
    from . import bundle

    t0 = time.perf_counter()
    if not isinstance(study, Study):
        raise ConfigError(
            f"study must be a Study (read a study file with optdisc.study.load_study(path)), "
            f"got {type(study).__name__} {study!r:.60}"
        )
    stream = stream if stream is not None else sys.stderr
    if not (callable(progress) or progress in ("auto", "bar", "lines", "none")):
        raise ConfigError(f"progress must be 'auto', 'bar', 'lines', 'none' or a callable, "
                          f"got {progress!r}")
    out = Path(out_dir)
    plant = _check_model(study)
    previous = bundle.read_previous(out, study, force=force)
    tasks = study_tasks(study)
    ids = [t["id"] for t in tasks]
    if len(set(ids)) != len(ids):  # pragma: no cover - ids are built from unique settings
        raise ConfigError(f"duplicate task ids in study {study.name!r}")

    records: dict[str, TaskRecord] = {}
    todo = []
    for t in tasks:
        old = previous.get(t["key"])
        if old is not None and old.get("status") == "ok" and not force:
            records[t["id"]] = TaskRecord(t["id"], t["key"], t["kind"], _settings(t), "ok",
                                          old.get("result"), None, old.get("wall_s", 0.0), True)
        else:
            todo.append(t)

    # the slowest kind first (the paper's algorithm takes thousands of cheap iterations), so
    # that a pool is not left waiting on one long task at the end
    todo.sort(key=lambda t: _COST_RANK.get(t.get("solver"), len(_COST_RANK)))
    bar = _Progress(progress, len(tasks), stream)
    for rec in records.values():
        bar.update(rec)
    own = executor is None
    njobs = _check_jobs(jobs)
    pool = []  # the default executor, started when there is work (not for a fully reused run)

    def get_executor():
        if not own:
            return executor
        if not pool:
            pool.append(_make_executor(njobs))
        return pool[0]

    try:
        if todo:
            for t, res in _execute(get_executor(), run_task, todo):
                rec = TaskRecord(t["id"], t["key"], t["kind"], _settings(t), res["status"],
                                 res.get("result"), res.get("error"), res.get("wall_s", 0.0),
                                 traceback=res.get("traceback"))
                records[t["id"]] = rec
                bar.update(rec)
        bar.close()
        ordered = tuple(records[i] for i in ids)
        responses = {}
        rtasks = response_tasks(study, ordered, plant) if plots else []
        if rtasks and bar.mode == "lines":
            print(f"simulating {len(rtasks)} step responses at "
                  f"{', '.join(f'{f:g}' for f in study.scenario.rates)} Hz", file=stream,
                  flush=True)
        done = {}
        for t, res in _execute(get_executor(), run_response_task, rtasks) if rtasks else ():
            done[(t["fs"], t["of"])] = res
        for t in rtasks:  # in task order (legends, summary)
            responses.setdefault(t["fs"], {})[t["of"]] = done[(t["fs"], t["of"])]
    except BaseException:  # Ctrl-C: do not wait for the queued tasks
        for ex in pool:
            ex.shutdown(wait=False, cancel_futures=True)
        pool.clear()
        raise
    finally:
        bar.close()
        for ex in pool:
            ex.shutdown(wait=True)
    files = bundle.write_bundle(study, out, ordered, responses=responses, plots=plots,
                                wall_s=time.perf_counter() - t0)
    return StudyResult(study, out, ordered, responses, time.perf_counter() - t0, tuple(files))


def _check_model(study: Study):
    """Load the plant once up front: a missing model or a bad scenario input fails early."""
    from .loading import load_plant

    plant = load_plant(study.model.ref, dict(study.model.parameters))
    step_amplitudes(study, plant.input_names)
    return plant


def step_amplitudes(study: Study, input_names) -> list[float]:
    """The scenario's input step per input (``"*"`` applies to every input; others 0)."""
    step = dict(study.scenario.step)
    every = step.pop("*", 0.0)
    for name in step:
        if name not in input_names:
            raise ConfigError(
                f"{study.source or 'study'}: scenario.step.{name}: the model has no input "
                f"{name!r}; its inputs: {', '.join(input_names)}"
            )
    return [float(step.get(name, every)) for name in input_names]


def response_tasks(study: Study, records, plant) -> list[dict]:
    """Step-response simulations at the scenario's rates: the best (lowest J) optimized formula
    of each family (the solvers usually agree) and every classical formula."""
    amps = step_amplitudes(study, plant.input_names)
    out = []
    for fs in study.scenario.rates:
        chosen = []
        for family in study.design.formulas:
            designs = [r for r in records if r.ok and r.kind == "design" and
                       r.settings["fs"] == fs and r.settings["family"] == family and
                       r.result.get("J") is not None]
            if designs:
                best = min(designs, key=lambda r: r.result["J"])
                chosen.append((best, f"optimized {family} ({best.settings['solver']})"))
        chosen += [(r, r.settings["formula"]) for r in records
                   if r.ok and r.kind == "evaluate" and r.settings["fs"] == fs]
        for rec, label in chosen:
            out.append({
                "of": rec.id, "label": label, "fs": fs, "steps": rec.settings["steps"],
                "beta": list(rec.result["beta"]), "model": study.model.ref,
                "parameters": dict(study.model.parameters),
                "environment": dict(study.environment), "step": amps,
                "step_time": study.scenario.step_time, "duration": study.scenario.duration,
            })
    return out


def run_response_task(spec: dict) -> dict:
    """Simulate one step response (nonlinear plant, :func:`optdisc.simulate.simulate`); like
    :func:`run_task` it rebuilds the plant in the worker and returns failures as data."""
    try:
        import numpy as np

        from .environment import Environment
        from .loading import load_plant
        from .simulate import InputSignal, simulate

        plant = load_plant(spec["model"], spec["parameters"])
        sig = InputSignal("step", np.asarray(spec["step"], dtype=float), spec["step_time"])
        sim = simulate(plant, spec["fs"], spec["beta"], spec["steps"],
                       Environment(**spec["environment"]), sig, spec["duration"])
        return {"status": "ok", "label": spec["label"], "t": sim.t.tolist(), "y": sim.y.tolist(),
                "y_hat": sim.y_hat.tolist(), "output_names": list(sim.output_names),
                "diverged": bool(sim.diverged), "diverged_at": sim.diverged_at,
                "error_integral": None if sim.diverged else float(sim.error_integral)}
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "label": spec["label"], "error": _describe(exc)}


def _settings(spec: dict) -> dict:
    return {k: v for k, v in spec.items() if k not in ("id", "key")}
