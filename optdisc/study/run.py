"""Run a design study: its independent designs and evaluations as tasks on any Executor.

Every design (frame rate x formula family x solver) and every evaluation of a classical formula
(frame rate x formula) is one task. A task is the call ``run_task(spec)`` of a top-level function
on a plain-data ``spec`` (model reference, overrides, fs, steps, solver, options, environment
keyword arguments); the worker rebuilds the plant and the design problem itself, so the tasks
pickle and run on any :class:`concurrent.futures.Executor`: a process pool (the default with
``jobs > 1``), the in-process :class:`SerialExecutor` (``jobs == 1``), a Dask cluster
(``dask="tcp://scheduler:8786"`` or ``dask="local:N"``), or any executor passed in.

A task never raises: an error inside it (a model factory that fails, a rate with no stable
start, ...) comes back as a failed record carrying the error, and the other tasks go on.

Nothing finished is lost: the submitting process appends every finished task to the folder's
journal (:mod:`optdisc.study.journal`) at once, and a re-run reuses the journal's tasks whose
settings key is unchanged (unless ``force``). The folder is locked for the run
(:mod:`optdisc.study.folderlock`); pool workers die with the submitting process (kill -9 included);
Ctrl-C stops the run in a moment, keeping what finished. At most a few tasks per worker are
submitted at a time, so a study of any size runs in bounded memory.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import math
import os
import shlex
import sys
import time
import traceback
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..design.registry import COST_RANK
from ..errors import (
    BundleError,
    ConfigError,
    ModelNotFoundError,
    OptdiscError,
    UnknownParameterError,
    message_line,
)
from ..outputs import check_output_dir
from ..serialize import dumps
from .spec import FORMULA_FAMILIES, Study

__all__ = [
    "LARGE_STUDY",
    "POOL_RETRIES",
    "TaskRecord",
    "StudyResult",
    "StudyInterrupted",
    "SerialExecutor",
    "check_dask",
    "check_out_dir",
    "study_tasks",
    "task_key",
    "check_reused",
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
        ``"design"`` (an optimized formula), ``"evaluate"`` (a classical formula), or in an
        envelope study one of :data:`optdisc.study.envelope_study.ENVELOPE_KINDS`.
    settings : dict
        The plain-data task spec.
    status : str
        ``"ok"`` or ``"failed"``.
    result : dict or None
        ``DesignResult.as_dict()``, or ``Fidelity.as_dict()`` with the family and its
        ``coefficients`` (``FormulaFamily.describe``), when ok.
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
        Step responses by frame rate (see :mod:`optdisc.study.bundle`), empty without a scenario.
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
    def failed_responses(self) -> tuple[tuple[float, str, str], ...]:
        """``(fs, task id, error)`` of each step response whose simulation failed."""
        return tuple((fs, of, v.get("error", "")) for fs, by in self.responses.items()
                     for of, v in by.items() if v.get("status") != "ok")

    @property
    def ok(self) -> bool:
        """Every task and every step response finished."""
        return not self.failed and not self.failed_responses

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.records)

    def record(self, task_id: str) -> TaskRecord:
        for r in self.records:
            if r.id == task_id:
                return r
        raise KeyError(f"no task {task_id!r} in study {self.study.name!r}")


#: A study of more tasks than this is refused, with the count and an estimated time, unless
#: confirmed (``yes=True``, ``optdisc run --yes`` or ``confirm_large = true`` in the study).
LARGE_STUDY = 10_000


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM stopped :func:`run_study`; the finished tasks are kept in
    the journal.

    Attributes
    ----------
    done, total : int
        Tasks finished (journaled, or reused) and tasks of the study.
    journal : pathlib.Path
    signal : int
        The signal that stopped the run (``signal.SIGINT`` or ``signal.SIGTERM``).
    """

    def __init__(self, done: int, total: int, journal, signal: int = 2):
        super().__init__(f"interrupted: {done} of {total} tasks finished, kept in {journal}")
        self.done, self.total, self.journal = done, total, Path(journal)
        self.signal = int(signal)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread by the handler :func:`_on_sigterm` installs."""


#: ``signal.SIGTERM`` (15 on every platform Python runs on).
_SIGTERM = 15


class _on_sigterm:
    """While a study runs in the main thread, SIGTERM stops it as Ctrl-C does (the running
    tasks stopped, the finished ones kept); the previous handler is restored afterwards. A
    handler someone else installed is left alone. A SIGTERM that reaches the end of the block
    becomes ``interrupted()`` (a :class:`StudyInterrupted`)."""

    def __init__(self, interrupted):
        self.interrupted = interrupted

    def __enter__(self):
        import signal
        import threading

        self.previous = None
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            def handler(signum, frame):
                raise _Terminated()

            self.previous = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, kind, exc, tb):
        if self.previous is not None:
            import signal

            signal.signal(signal.SIGTERM, self.previous)
        if isinstance(exc, _Terminated):
            raise self.interrupted() from None
        return False


class SerialExecutor(cf.Executor):
    """Runs each task at submission, in this process (``jobs == 1``; no pickling)."""

    def submit(self, fn, /, *args, **kwargs):
        fut = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the future like a pool does
            fut.set_exception(exc)
        return fut


#: Submission rank of a task without a solver (evaluations of classical formulas): after every
#: design (whose rank is its solver's :attr:`~optdisc.design.registry.SolverSpec.cost_rank`,
#: the most expensive first).
_LAST = max(COST_RANK.values(), default=0) + 1


def _fs_label(fs: float) -> str:
    return f"fs{fs:g}"


def task_key(spec: dict) -> str:
    """Hash of a task's settings (everything but its id) and of the optdisc version."""
    from .._version import __version__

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
    if study.envelope is not None:
        from .envelope_study import envelope_tasks

        tasks = envelope_tasks(study, base)
        for t in tasks:
            t["key"] = task_key(t)
        return tasks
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
            from ..families.registry import get_formula

            tasks.append({
                **base, "id": f"{_fs_label(fs)}-{name}", "kind": "evaluate", "fs": fs,
                "steps": get_formula(name).steps, "family": get_formula(name).family,
                "formula": name,
            })
    for t in tasks:
        t["key"] = task_key(t)
    return tasks


def _problem(spec: dict):
    from ..model.loading import load_plant
    from ..problem.augmented import make_problem
    from ..problem.environment import Environment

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
            if spec["kind"].startswith("envelope-"):
                from .envelope_study import run_envelope_task

                result = run_envelope_task(spec)
            elif spec["kind"] == "design":
                problem = _problem(spec)
                from ..design import design

                res = design(problem, spec["solver"], **spec["options"])
                result = res.as_dict()
            else:
                from ..families.registry import get_formula
                from ..fidelity import evaluate

                problem = _problem(spec)
                beta = get_formula(spec["formula"]).beta_vector(problem.n)
                fid = evaluate(problem, beta)
                result = {**fid.as_dict(),
                          **problem.family.describe(beta, problem.state_names),
                          "parameter_names": list(problem.parameter_names)}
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
    return f"{type(exc).__name__}: {message_line(exc)}"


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


def _worker_init(parent_pid: int) -> None:
    """Initializer of every pool worker: exit with the parent, leave Ctrl-C to the parent.

    On Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` makes the kernel kill the worker the moment
    its parent dies (kill -9 included); a watchdog thread polling the parent PID does the
    same, within a second, where prctl is missing.
    """
    import signal
    import threading

    # the parent stops the pool on Ctrl-C or SIGTERM (sent to the whole process group too)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True,
                     name="optdisc-parent-watchdog").start()


#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1


def _watch_parent(parent_pid: int, period: float = 1.0) -> None:
    while True:
        time.sleep(period)
        if os.getppid() != parent_pid:
            os._exit(1)


@dataclass
class _Engine:
    """Where the tasks run: an executor, how many tasks to keep submitted, how to stop."""

    executor: cf.Executor
    window: Callable[[], int]
    close: Callable[[], None]
    abort: Callable[[], None]
    renew: Callable[..., cf.Executor] | None = None


def _serial_engine() -> _Engine:
    return _Engine(SerialExecutor(), lambda: 1, lambda: None, lambda: None)


def _pool_engine(jobs: int, stream) -> _Engine:
    import multiprocessing as mp

    def make():
        # spawn: workers start clean (no fork of a process holding threads or CasADi state)
        return cf.ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"),
                                      initializer=_worker_init, initargs=(os.getpid(),))

    engine = _Engine(make(), lambda: 2 * jobs, lambda: None, lambda: None)

    def close():
        engine.executor.shutdown(wait=True)

    def abort():  # Ctrl-C or a journal that cannot be written: stop the running tasks too
        ex = engine.executor
        procs = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                p.kill()
            except (OSError, ValueError, AttributeError):
                pass
        for p in procs:
            try:
                p.join(timeout=2.0)
            except (OSError, ValueError, AttributeError, AssertionError):
                pass

    def renew(why: str = ""):  # a worker died (killed, out of memory): start another pool
        abort()
        engine.executor = make()
        print(f"note: a worker process died{f' ({why})' if why else ''}; the process pool is "
              f"replaced by a new one of {jobs} workers and the tasks it was running are run "
              f"again (at most {POOL_RETRIES} times each)", file=stream, flush=True)
        return engine.executor

    engine.close, engine.abort, engine.renew = close, abort, renew
    return engine


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError("--dask needs Dask's distributed scheduler: pip install "
                          "'optdisc[dask]' (or dask[distributed])") from None
    return distributed


def check_dask(spec) -> str | int | None:
    """Validate a ``dask`` argument of :func:`run_study`: ``None``, ``"local:N"`` (returns N)
    or a scheduler address such as ``"tcp://host:8786"`` (returned as given).

    Raises
    ------
    ConfigError
        Not a string, ``local:`` without a positive worker count, or distributed is not
        installed.
    """
    if spec is None:
        return None
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"dask must be a scheduler address or 'local:N', got {spec!r}")
    _import_distributed()
    if spec.startswith("local:"):
        n = spec[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ConfigError(f"--dask local:N needs a positive number of workers N, got "
                              f"{spec!r}")
        return int(n)
    return spec.strip()


def _worker_optdisc() -> str:
    """Run on each Dask worker before the tasks: the optdisc version it imports."""
    from .._version import __version__

    return __version__


def _guard_dask_worker(parent_pid: int) -> None:
    """Make a worker of a ``local:N`` Dask cluster exit with the submitting process (see
    :func:`_worker_init`); its direct parent may be a nanny, so the watchdog polls
    ``parent_pid`` itself."""
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL),
                                                    0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover
            pass
    threading.Thread(target=_watch_ancestor, args=(parent_pid,), daemon=True,
                     name="optdisc-parent-watchdog").start()


def _orphan_guard(distributed, parent_pid: int):
    """A Dask worker plugin running :func:`_guard_dask_worker` on every worker."""

    class OrphanGuard(distributed.WorkerPlugin):
        name = "optdisc-orphan-guard"

        def setup(self, worker):
            _guard_dask_worker(parent_pid)

    return OrphanGuard()


def _watch_ancestor(pid: int, period: float = 1.0) -> None:
    """Exit when process ``pid`` is gone (a worker's direct parent may be a nanny)."""
    while True:
        time.sleep(period)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # alive, another user's: cannot happen for our parent
            pass


def _dask_engine(spec, stream) -> _Engine:
    distributed = _import_distributed()
    cluster = None
    if isinstance(spec, int):
        import logging

        cluster = distributed.LocalCluster(n_workers=spec, threads_per_worker=1,
                                           processes=True, dashboard_address=None,
                                           silence_logs=logging.ERROR)
        client = distributed.Client(cluster)
        guard = _orphan_guard(distributed, os.getpid())
        if hasattr(client, "register_plugin"):
            client.register_plugin(guard)
        else:  # pragma: no cover - distributed < 2023.9
            client.register_worker_plugin(guard)
        what = f"a local Dask cluster of {spec} worker processes"
    else:
        try:
            client = distributed.Client(spec, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--dask {spec}: cannot connect to a Dask scheduler there "
                              f"({_describe(exc)}); start one with `dask scheduler` and workers "
                              "with `dask worker ADDRESS` (docs/studies.md)") from None
        what = f"the Dask scheduler at {spec}"

    def close():
        client.close()
        if cluster is not None:
            cluster.close()

    try:
        versions = client.run(_worker_optdisc)
    except Exception as exc:  # noqa: BLE001 - any failure to run optdisc on a worker
        close()
        raise ConfigError(f"the Dask workers of {what} cannot run optdisc: {_describe(exc)}; "
                          "install optdisc where the workers run") from None
    from .._version import __version__

    wrong = {w: v for w, v in versions.items() if v != __version__}
    if wrong:
        close()
        raise ConfigError(f"Dask workers run another optdisc version than this one "
                          f"({__version__}): {wrong}; install the same version on every worker")
    print(f"{what}: {len(versions)} workers", file=stream, flush=True)
    cache = {"t": 0.0, "n": 1}

    def window():  # keep every worker thread busy, and no more queued (bounded memory)
        now = time.monotonic()
        if now - cache["t"] > 5.0:
            try:
                cache["n"] = max(1, sum(client.nthreads().values()))
            except Exception:  # noqa: BLE001 - a scheduler hiccup: keep the last count
                pass
            cache["t"] = now
        return 2 * cache["n"] + 2

    def abort():
        try:
            client.cancel(list(client.futures.values()), force=True)
        except Exception:  # noqa: BLE001 - stopping anyway
            pass
        close()

    return _Engine(client.get_executor(pure=False), window, close, abort)


#: Times a task whose worker process died is run again on a fresh pool (Dask has its own
#: ``distributed.scheduler.allowed-failures``): a pool breaks as a whole, so the tasks of the
#: other workers are lost with the one that died, and are retried.
POOL_RETRIES = 2


def _execute(engine: _Engine, fn, tasks):
    """Yield ``(task, result)`` as tasks finish (in order, one at a time, on a
    :class:`SerialExecutor`), with at most ``engine.window()`` tasks submitted at a time.

    An exception of the executor itself (an unpicklable task, a crashed worker) becomes a
    failed result. When a worker of the process pool dies (killed, out of memory, a crash in
    native code) the pool is replaced and the tasks it was running are submitted again, up to
    :data:`POOL_RETRIES` times each.
    """

    def outcome(fut):
        try:
            return fut.result()
        except Exception as exc:  # noqa: BLE001 - reported per task, the study goes on
            return {"status": "failed", "error": f"worker failed: {_describe(exc)}",
                    "wall_s": 0.0}

    if isinstance(engine.executor, SerialExecutor):
        for t in tasks:
            yield t, outcome(engine.executor.submit(fn, t))
        return
    queue = list(tasks)
    queue.reverse()
    pending: dict = {}
    lost: dict[int, int] = {}  # id(task) -> times its worker died under it
    while queue or pending:
        refused = None
        while queue and len(pending) < engine.window():
            try:
                fut = engine.executor.submit(fn, queue[-1])
            except cf.BrokenExecutor as exc:
                if pending:
                    break  # the running tasks report the broken pool first
                if engine.renew is not None and refused is None:
                    refused = exc
                    engine.renew(_describe(exc))
                    continue
                refused = exc
                break
            pending[fut] = queue.pop()
        if not pending:  # an executor that refuses the task even after a renewal
            yield queue.pop(), {"status": "failed", "wall_s": 0.0,
                                "error": f"worker failed: {_describe(refused)}"}
            continue
        done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        for fut in done:
            t = pending.pop(fut)
            if engine.renew is not None and not fut.cancelled() \
                    and isinstance(fut.exception(), cf.BrokenExecutor) \
                    and lost.get(id(t), 0) < POOL_RETRIES:
                lost[id(t)] = lost.get(id(t), 0) + 1
                queue.append(t)  # next, on the pool that replaces the broken one
                continue
            yield t, outcome(fut)


def _check_jobs(jobs) -> int:
    if jobs is None:
        return os.cpu_count() or 1
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f"jobs must be a positive integer, got {jobs!r}")
    return jobs


def check_out_dir(out_dir) -> Path:
    """Check that ``out_dir`` can be a bundle folder (nothing is created here): see
    :func:`optdisc.outputs.check_output_dir`.

    Raises
    ------
    ConfigError
        ``out_dir`` is a file, lies under one, or cannot be written.
    """
    return check_output_dir(out_dir, "--out")


def _make_folder(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BundleError(f"cannot create the output folder {str(out)!r}: {exc}") from None


def _now() -> str:
    import datetime as _dt

    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _task_entry(study: Study, rec: TaskRecord) -> dict:
    """The journal record of a finished task (self-contained: settings, result, study)."""
    return {"type": "task", "study": study.identity, **rec.as_dict(), "finished": _now()}


def _from_entry(entry: dict, task: dict) -> TaskRecord:
    return TaskRecord(task["id"], task["key"], task["kind"], _settings(task), "ok",
                      entry.get("result"), None, entry.get("wall_s", 0.0), True)


#: Result fields that are J or one of its parts (finite and >= 0, or None where undefined).
_COST_FIELDS = ("J", "e_ss2", "e_t2", "J_error_bound", "sum", "max")
#: Result fields that are spectral radii (finite and >= 0, or None).
_RADIUS_FIELDS = ("spectral_radius", "simulator_spectral_radius", "max_spectral_radius",
                  "max_simulator_spectral_radius")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_values(d: dict, where: str) -> str | None:
    """The cheap checks of the accuracy guard on one result table and the tables inside it."""
    from ..numerics.lyapunov import is_stable

    for key in _COST_FIELDS + _RADIUS_FIELDS:
        if key not in d or d[key] is None:
            continue
        v = d[key]
        if not _number(v) or not math.isfinite(v):
            return f"{where}{key} = {v!r} is not a finite number"
        if v < 0:
            return f"{where}{key} = {v!r} is negative"
    if "stable" in d and "spectral_radius" in d:
        rho, stable = d["spectral_radius"], d["stable"]
        if not isinstance(stable, bool) or not _number(rho):
            return f"{where}stable = {stable!r} with spectral_radius = {rho!r}"
        if stable != is_stable(rho):
            return (f"{where}stable = {str(stable).lower()} contradicts spectral_radius = "
                    f"{rho!r}")
        if "J" in d and stable and d["J"] is None:
            return f"{where}J is missing for a stable formula"
        if "J" in d and not stable and d["J"] is not None:
            return f"{where}J = {d['J']!r} for an unstable formula (its J is infinite)"
    for key, v in d.items():
        inner = [v] if isinstance(v, dict) else \
            [x for x in v if isinstance(x, dict)] if isinstance(v, list) else []
        for i, x in enumerate(inner):
            why = _check_values(x, f"{where}{key}{'' if isinstance(v, dict) else f'[{i}]'}.")
            if why:
                return why
    return None


def check_reused(kind: str, result) -> str | None:
    """Why a kept task result (read back from the journal or an earlier ``results.json``)
    cannot be reused, or ``None``: the accuracy guard's cheap checks, run again on what was
    read. Every J and part of J (``e_ss2``, ``e_t2``, envelope sums and maxima) is finite
    and non-negative, every spectral radius finite and non-negative, ``stable`` agrees with
    the spectral radius (:func:`optdisc.numerics.lyapunov.is_stable`), J is given exactly when the
    formula is stable, and a design's or evaluation's ``beta`` is a list of finite
    numbers."""
    if not isinstance(result, dict):
        return "no result table"
    if kind in ("design", "evaluate"):
        for key in ("J", "stable", "spectral_radius", "beta"):
            if key not in result:
                return f"{key} is missing"
        beta = result["beta"]
        if not isinstance(beta, list) or not beta or \
                not all(_number(b) and math.isfinite(b) for b in beta):
            return f"beta = {beta!r} is not a list of finite numbers"
    return _check_values(result, "")


def _response_key(spec: dict) -> str:
    return task_key({"response": spec})


def _journal_state(journal, study: Study, out: Path, force: bool, stream) -> tuple[dict, dict]:
    """Check the folder belongs to ``study`` and return the reusable ``(tasks, responses)`` by
    settings key: the journal's, or a journal-less bundle's ``results.json`` tasks."""
    from . import bundle

    contents = journal.contents
    if contents.torn:
        print(f"note: {journal.path}: ignoring a torn last line (a write cut off by a crash)",
              file=stream, flush=True)
    if contents.bad_lines:
        print(f"note: {journal.path}: skipping unreadable line(s) {list(contents.bad_lines)}",
              file=stream, flush=True)
    mine = [r for r in contents.records if r.get("study") == study.identity]
    other = [r for r in contents.records if r.get("study") != study.identity]
    if force:
        if contents.records:
            journal.reset()
        return {}, {}
    if other:
        run = next((r for r in reversed(other) if r.get("type") == "run"), {})
        raise ConfigError(
            f"output folder {str(out)!r} holds results of a different study "
            f"({run.get('name')!r}, model {run.get('model')!r}) in its journal; this is study "
            f"{study.name!r} (model {study.settings()['model']!r}). Choose another --out or "
            "pass --force to overwrite")
    if not mine:  # a fresh folder, or a bundle written before the journal existed
        return bundle.read_previous(out, study, force=False), {}
    tasks = {r["key"]: r for r in mine if r.get("type") == "task" and r.get("status") == "ok"
             and "key" in r}
    responses = {r["key"]: r["result"] for r in mine if r.get("type") == "response"
                 and isinstance(r.get("result"), dict) and r["result"].get("status") == "ok"}
    return tasks, responses


def _group(task: dict) -> str:
    return task.get("solver") or task["kind"]


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _large_study_check(study, tasks, todo, journal, records, workers, stream) -> None:
    """More than :data:`LARGE_STUDY` tasks: measure one task of each kind not timed yet (kept
    in the journal), then refuse with the count and the estimated time."""
    walls: dict[str, list[float]] = {}
    for r in journal.contents.records:
        if r.get("type") == "task" and r.get("study") == study.identity:
            walls.setdefault(_group(r.get("settings") or {"kind": r.get("kind")}),
                             []).append(float(r.get("wall_s", 0.0)))
    pilots = 0
    for t in list(todo):
        g = _group(t)
        if g in walls:
            continue
        res = run_task(t)
        rec = TaskRecord(t["id"], t["key"], t["kind"], _settings(t), res["status"],
                         res.get("result"), res.get("error"), res.get("wall_s", 0.0),
                         traceback=res.get("traceback"))
        journal.append(_task_entry(study, rec))
        records[t["id"]] = rec
        todo.remove(t)
        walls[g] = [rec.wall_s]
        pilots += 1
    mean = {g: sum(v) / len(v) for g, v in walls.items()}
    cpu = sum(mean[_group(t)] for t in todo)
    where = (f"about {_duration(cpu / workers)} on {workers} worker(s)" if workers
             else "divided among the Dask workers")
    measured = (f"measured on {pilots} pilot task(s), kept in the journal" if pilots
                else "measured on the tasks already in the journal")
    raise ConfigError(
        f"study {study.name!r} has {len(tasks)} tasks, more than {LARGE_STUDY:,}: "
        f"{len(todo)} left to compute, {_duration(cpu)} of CPU time ({where}; {measured}). "
        "Pass --yes (run_study(..., yes=True)) or set confirm_large = true in the study file "
        "to run it")


def run_study(
    study: Study,
    out_dir,
    executor: cf.Executor | None = None,
    jobs: int | None = 1,
    force: bool = False,
    progress: str | Callable = "auto",
    stream=None,
    plots: bool = True,
    dask: str | None = None,
    yes: bool = False,
    command: str | None = None,
) -> StudyResult:
    """Run every task of ``study``, journal each as it finishes, and write the result bundle.

    Before the first task the options, the model and the folder are checked, and the folder
    is locked (:class:`optdisc.study.folderlock.FolderLock`). Every finished task is appended to the
    folder's journal (:mod:`optdisc.study.journal`) at once; a re-run after a crash, kill -9, Ctrl-C
    or a full disk reuses the journal's tasks (keyed by their settings) and computes the rest.
    The bundle (:mod:`optdisc.study.bundle`) is derived from the journal at the end and replaces the
    previous one atomically.

    Parameters
    ----------
    study : Study
        From :func:`optdisc.study.spec.load_study`.
    out_dir : path
        The bundle folder (created). A folder holding results of a different study is refused
        unless ``force``; finished tasks of the same study are reused unless ``force``.
    executor : concurrent.futures.Executor, optional
        Where the tasks run, e.g. ``distributed.Client(...).get_executor()``. Not shut down
        here. Default: a process pool of ``jobs`` workers (in-process when ``jobs == 1``).
    jobs : int, optional
        Workers of the default executor (``None``: one per CPU).
    force : bool
        Recompute everything (the journal is emptied) and overwrite a folder of another study.
    progress : "auto", "bar", "lines", "none" or callable
        ``"auto"``: a tqdm bar on a terminal, plain lines otherwise; a callable receives
        ``(done, total, TaskRecord)``.
    stream : file, optional
        Where progress and notes go (default ``sys.stderr``).
    plots : bool
        Write the PNG plots (and compute the step responses of the scenario).
    dask : str, optional
        Run the tasks on a Dask cluster: a scheduler address (``"tcp://host:8786"``) or
        ``"local:N"`` for a ``LocalCluster`` of N worker processes started here. Excludes
        ``executor``. The journal is written here, so a lost worker only costs its task,
        which the scheduler runs again elsewhere.
    yes : bool
        Run a study of more than :data:`LARGE_STUDY` tasks (else refused with the count and
        an estimated time, unless the study sets ``confirm_large``).
    command : str, optional
        What runs the study, recorded in the folder's lock (shown to a second run).

    Returns
    -------
    StudyResult
        ``result.ok`` is False when a task failed; the bundle is written in any case.

    Raises
    ------
    StudyInterrupted
        Ctrl-C, or SIGTERM while the study runs in the main thread (``signal`` tells which):
        the running tasks are stopped, the finished ones stay in the journal.
    FolderLockedError
        Another run holds the folder.
    BundleError
        The folder or a file in it cannot be written (the previous bundle is unchanged).
    ConfigError
        An invalid argument, a folder of another study, or a large study without ``yes``.
    """
    from . import bundle
    from .folderlock import FolderLock, check_unlocked
    from .journal import JOURNAL_NAME, Journal

    t0 = time.perf_counter()
    if not isinstance(study, Study):
        raise ConfigError(
            f"study must be a Study (read a study file with optdisc.study.spec.load_study(path)), "
            f"got {type(study).__name__} {study!r:.60}"
        )
    stream = stream if stream is not None else sys.stderr
    if not (callable(progress) or progress in ("auto", "bar", "lines", "none")):
        raise ConfigError(f"progress must be 'auto', 'bar', 'lines', 'none' or a callable, "
                          f"got {progress!r}")
    njobs = _check_jobs(jobs)
    dask_spec = check_dask(dask)
    if dask_spec is not None and executor is not None:
        raise ConfigError("give either executor or dask, not both")
    out = check_out_dir(out_dir)
    check_unlocked(out)  # refuse at once, before loading the model
    plant = _check_model(study)
    tasks = study_tasks(study)
    ids = [t["id"] for t in tasks]
    if len(set(ids)) != len(ids):  # pragma: no cover - ids are built from unique settings
        raise ConfigError(f"duplicate task ids in study {study.name!r}")
    _make_folder(out)
    command = command or shlex.join(sys.argv)
    records: dict[str, TaskRecord] = {}
    # SIGTERM outside the tasks (reading the journal, writing the bundle) stops the run too
    stopped = _on_sigterm(lambda: StudyInterrupted(
        _kept(out / JOURNAL_NAME, study, tasks, records), len(tasks), out / JOURNAL_NAME,
        _SIGTERM))
    with stopped, FolderLock(out, command=command) as lock, \
            Journal(out / JOURNAL_NAME) as journal:
        if lock.note:
            print(f"note: {out}: {lock.note}", file=stream, flush=True)
        bundle.remove_leftovers(out)
        previous, old_responses = _journal_state(journal, study, out, force, stream)
        todo = []
        for t in tasks:
            old = previous.get(t["key"])
            why = check_reused(t["kind"], old.get("result")) \
                if old is not None and old.get("status") == "ok" else "not finished"
            if why is None:
                records[t["id"]] = _from_entry(old, t)
            else:
                if old is not None and old.get("status") == "ok":
                    print(f"note: {out}: the kept result of task {t['id']} fails the accuracy "
                          f"guard's checks ({why}); computing it again", file=stream,
                          flush=True)
                todo.append(t)
        try:
            journal.append({"type": "run", "study": study.identity, "name": study.name,
                            "model": study.settings()["model"], **lock.holder})
        except BundleError as exc:
            raise BundleError(f"{exc}. Nothing was computed (the {len(records)} tasks finished "
                              "before are in the journal): make room (or make the folder "
                              "writable) and run the same command again") from None
        if len(tasks) > LARGE_STUDY and todo and not (yes or study.confirm_large):
            workers = None if dask_spec is not None else (
                getattr(executor, "_max_workers", None) if executor is not None else njobs)
            _large_study_check(study, tasks, todo, journal, records, workers, stream)
        # the slowest kind first (the paper's algorithm takes thousands of cheap iterations),
        # so that a pool is not left waiting on one long task at the end
        todo.sort(key=lambda t: COST_RANK.get(t.get("solver"), _LAST))
        if not callable(progress) and progress != "none":
            where = ("on the given executor" if executor is not None else
                     f"with --dask {dask}" if dask_spec is not None else
                     "in this process" if njobs == 1 else f"on {njobs} worker processes")
            print(f"study {study.name!r}: {len(tasks)} tasks, {len(records)} reused from "
                  f"{journal.path}, {len(todo)} to compute {where}", file=stream, flush=True)
        bar = _Progress(progress, len(tasks), stream)
        engines: list[_Engine] = []

        def engine() -> _Engine:  # started when there is work (not for a fully reused run)
            if not engines:
                if executor is not None:
                    engines.append(_Engine(executor, lambda: 4 * (getattr(
                        executor, "_max_workers", None) or 64), lambda: None, lambda: None))
                elif dask_spec is not None:
                    engines.append(_dask_engine(dask_spec, stream))
                elif njobs == 1:
                    engines.append(_serial_engine())
                else:
                    engines.append(_pool_engine(njobs, stream))
            return engines[0]

        for rec in records.values():
            bar.update(rec)
        responses = {}
        try:
            for t, res in _execute(engine(), run_task, todo) if todo else ():
                rec = TaskRecord(t["id"], t["key"], t["kind"], _settings(t), res["status"],
                                 res.get("result"), res.get("error"), res.get("wall_s", 0.0),
                                 traceback=res.get("traceback"))
                journal.append(_task_entry(study, rec))
                records[t["id"]] = rec
                bar.update(rec)
            bar.close()
            ordered = tuple(records[i] for i in ids)
            rtasks = response_tasks(study, ordered, plant) if plots else []
            done = {}
            rtodo = []
            for rt in rtasks:
                k = _response_key(rt)
                if k in old_responses:
                    done[(rt["fs"], rt["of"])] = old_responses[k]
                else:
                    rtodo.append(rt)
            if rtodo and bar.mode in ("lines", "bar"):
                print(f"simulating {len(rtodo)} step responses at "
                      f"{', '.join(f'{f:g}' for f in study.scenario.rates)} Hz", file=stream,
                      flush=True)
            for rt, res in _execute(engine(), run_response_task, rtodo) if rtodo else ():
                journal.append({"type": "response", "study": study.identity,
                                "key": _response_key(rt), "fs": rt["fs"], "of": rt["of"],
                                "result": res, "finished": _now()})
                done[(rt["fs"], rt["of"])] = res
            for rt in rtasks:  # in task order (legends, summary)
                responses.setdefault(rt["fs"], {})[rt["of"]] = done[(rt["fs"], rt["of"])]
        except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM: stop the tasks, keep the journal
            import signal

            bar.close()
            for e in engines:
                e.abort()
            engines.clear()
            raise StudyInterrupted(_kept(journal.path, study, tasks, records), len(tasks),
                                   journal.path, _SIGTERM if isinstance(exc, _Terminated)
                                   else signal.SIGINT) from None
        except BundleError as exc:  # the journal cannot be written: nothing more is kept
            bar.close()
            for e in engines:
                e.abort()
            engines.clear()
            raise BundleError(f"{exc}. The run stopped; the {len(records)} tasks finished "
                              "before are in the journal: make room (or make the folder "
                              "writable) and run the same command again to resume") from None
        except BaseException:
            bar.close()
            for e in engines:
                e.abort()
            engines.clear()
            raise
        finally:
            bar.close()
            for e in engines:
                e.close()
        try:
            files = bundle.write_bundle(study, out, ordered, responses=responses, plots=plots,
                                        wall_s=time.perf_counter() - t0)
        except BundleError as exc:
            raise BundleError(f"{exc}; all {len(tasks)} tasks are in the journal "
                              f"{journal.path}: make room (or make the folder writable) and run "
                              "the same command again to write the bundle") from None
    return StudyResult(study, out, ordered, responses, time.perf_counter() - t0, tuple(files))


def _kept(path, study: Study, tasks, records) -> int:
    """Tasks of ``tasks`` finished and kept: reused, or in the journal at ``path``. Read from
    the file, since a signal may interrupt the bookkeeping of a task whose line is written."""
    from .journal import read_journal

    keys = {t["key"]: t["id"] for t in tasks}
    try:
        lines = read_journal(path).records
    except BundleError:
        lines = ()
    kept = {keys[r["key"]] for r in lines if r.get("type") == "task" and
            r.get("study") == study.identity and r.get("key") in keys}
    return len(kept | set(records))


def _check_model(study: Study):
    """Load the plant once up front: a missing model or a bad scenario input fails early."""
    from ..model.loading import load_plant

    params = dict(study.model.parameters)
    _check_parameter_shapes(study)
    try:
        plant = load_plant(study.model.ref, params)
    except (ModelNotFoundError, UnknownParameterError):
        raise
    except OptdiscError as exc:
        if not params:
            raise
        raise ConfigError(f"{study.source or 'study'}: model.parameters "
                          f"{_inline(params)}: building model {study.model.ref!r} with them "
                          f"failed: {exc}") from None
    step_amplitudes(study, plant.input_names)
    if study.envelope is not None:
        from .envelope_study import check_envelope_model

        check_envelope_model(study, plant)
    return plant


def _inline(params: dict) -> str:
    return "{ " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in params.items()) + " }"


def _check_parameter_shapes(study: Study) -> None:
    """A parameter the model's factory declares with a list default must be given as a list
    of the same length (a number for a number): refused naming ``model.parameters.KEY``."""
    import inspect

    from ..model.loading import load_factory

    params = dict(study.model.parameters)
    if not params:
        return
    factory, _ = load_factory(study.model.ref)
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # pragma: no cover - a builtin or C factory
        return
    for key, value in params.items():
        default = sig.parameters[key].default if key in sig.parameters else inspect.Parameter.empty
        if not isinstance(default, (list, tuple)) or isinstance(value, str):
            continue
        n = len(value) if isinstance(value, list) else None
        if n != len(default):
            got = f"{n} values" if n is not None else f"the number {value!r}"
            raise ConfigError(
                f"{study.source or 'study'}: model.parameters.{key} = {json.dumps(value)}: "
                f"model {study.model.ref!r} takes {len(default)} values there (its default is "
                f"{json.dumps(list(default))}), got {got}")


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
                "family": rec.settings.get("family") or rec.settings["steps"],
                "beta": list(rec.result["beta"]), "model": study.model.ref,
                "parameters": dict(study.model.parameters),
                "environment": dict(study.environment), "step": amps,
                "step_time": study.scenario.step_time, "duration": study.scenario.duration,
            })
    return out


def run_response_task(spec: dict) -> dict:
    """Simulate one step response (nonlinear plant, :func:`optdisc.analysis.simulate.simulate`);
    like
    :func:`run_task` it rebuilds the plant in the worker and returns failures as data."""
    try:
        import numpy as np

        from ..analysis.simulate import InputSignal, simulate
        from ..model.loading import load_plant
        from ..problem.environment import Environment

        plant = load_plant(spec["model"], spec["parameters"])
        sig = InputSignal("step", np.asarray(spec["step"], dtype=float), spec["step_time"])
        sim = simulate(plant, spec["fs"], spec["beta"], spec.get("family") or spec["steps"],
                       Environment(**spec["environment"]), sig, spec["duration"])
        # after a divergence the simulated values are NaN: JSON null (optdisc.serialize)
        return _plain_json({
            "status": "ok", "label": spec["label"], "t": sim.t, "y": sim.y, "y_hat": sim.y_hat,
            "output_names": list(sim.output_names), "units": dict(plant.units),
            "input_names": list(sim.input_names), "step": list(spec["step"]),
            "step_time": spec["step_time"],
            "diverged": bool(sim.diverged), "diverged_at": sim.diverged_at,
            "error_integral": None if sim.diverged else float(sim.error_integral),
            "error_integral_until_stop": float(sim.error_integral_partial)})
    except Exception as exc:  # noqa: BLE001
        return {"status": "failed", "label": spec["label"], "error": _describe(exc)}


def _settings(spec: dict) -> dict:
    return {k: v for k, v in spec.items() if k not in ("id", "key")}
