"""Studies under faults, with real processes: kill -9 and Ctrl-C of a running ``optdisc run``,
a second run into a locked folder, a full disk while the bundle is rewritten, a Dask cluster
of separate scheduler and worker processes that loses a worker mid-run.

The study is small and deliberately slow: its model factory sleeps ``DELAY`` seconds, and
every task rebuilds the plant, so a run lasts long enough to be killed between tasks. The
numbers it produces are real designs of a spring-mass plant.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import optdisc
from optdisc.cli import build_parser, main

#: Seconds each task sleeps while its plant is built (see the module docstring).
DELAY = 0.4

SLOW_PLANT = """
import time

import casadi as ca

from optdisc import Plant


def make_plant(delay=0.0):
    time.sleep(float(delay))
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * u)
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="slow_spring_mass")
"""

STUDY = f"""
name = "slow"
[model]
ref = "slow_plant.py"
parameters = {{ delay = {DELAY} }}
[design]
rates = [6, 10, 15, 20]
formulas = ["one-step", "two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
"""
N_TASKS = 12

#: Generous limits for a busy machine; the assertions that matter do not depend on them.
STARTUP_S = 120.0


def _env() -> dict:
    root = str(Path(optdisc.__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _optdisc(*args) -> list[str]:
    return [sys.executable, "-m", "optdisc", *args]


def _start(args, cwd) -> subprocess.Popen:
    return subprocess.Popen(_optdisc(*args), cwd=cwd, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _run(args, cwd, timeout=STARTUP_S) -> subprocess.CompletedProcess:
    return subprocess.run(_optdisc(*args), cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)


def _task_lines(folder: Path) -> int:
    try:
        with open(folder / "journal.jsonl", "rb") as fh:
            return sum(1 for line in fh if line.startswith(b'{"type":"task"'))
    except FileNotFoundError:
        return 0


def _wait_for(cond, proc, what: str, timeout=STARTUP_S, period=0.02):
    t0 = time.monotonic()
    while not cond():
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the run ended (status {proc.returncode}) before {what}:\n{err}")
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(period)


def _children(pid: int) -> list[int]:
    """Every descendant of ``pid``, from /proc (Linux)."""
    kids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            kids.append(int(d))
    return kids + [g for k in kids for g in _children(k)]


def _alive(pid: int) -> bool:
    """Running (a zombie waiting to be reaped has exited)."""
    try:
        os.kill(pid, 0)
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (ProcessLookupError, FileNotFoundError):
        return False


def _outlived(pids, grace=10.0) -> list[int]:
    """The processes of ``pids`` still running after up to ``grace`` seconds."""
    t0 = time.monotonic()
    while any(_alive(p) for p in pids) and time.monotonic() - t0 < grace:
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _results(folder: Path) -> dict:
    """Every task's result in ``results.json``, without the wall times (measured, not
    computed)."""
    data = json.loads((folder / "results.json").read_text())
    return {t["id"]: (t["status"], {k: v for k, v in (t["result"] or {}).items()
                                    if k != "wall_s"}) for t in data["tasks"]}


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="finds worker processes through /proc (Linux)")


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    (d / "slow_plant.py").write_text(SLOW_PLANT)
    (d / "s.toml").write_text(STUDY)
    return d


@pytest.fixture(scope="module")
def reference(study_dir):
    """An uninterrupted run with two worker processes."""
    r = _run(["run", "s.toml", "--out", "ref", "--jobs", "2", "--no-plots"], study_dir)
    assert r.returncode == 0, r.stderr
    res = _results(study_dir / "ref")
    assert len(res) == N_TASKS and all(s == "ok" for s, _ in res.values())
    return res


@needs_proc
def test_ctrl_c_then_kill9_then_resume_equals_uninterrupted_run(study_dir, reference,
                                                                monkeypatch, capsys):
    """One folder, three runs of the same command: Ctrl-C, kill -9, then to the end."""
    out = study_dir / "k"
    args = ["run", "s.toml", "--out", "k", "--jobs", "2", "--no-plots"]
    build_parser()  # import every command here now, so that the second run below is quick

    # 1. SIGINT: exit 130 within 5 s, the finished tasks kept, no worker left
    proc = _start(args, study_dir)
    try:
        _wait_for(lambda: _task_lines(out) >= 2, proc, "two finished tasks")
        workers = _children(proc.pid)
        assert len(workers) >= 2  # two spawn workers (and multiprocessing's resource tracker)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130
    assert elapsed < 5.0, f"took {elapsed:.1f} s to stop"
    kept = _task_lines(out)
    assert f"optdisc: interrupted: {kept} of {N_TASKS} tasks finished" in err
    assert "run the same command again to resume" in err and "Traceback" not in err
    assert not _outlived(workers)
    assert not (out / "results.json").exists()  # no partial bundle

    # 2. the same command reuses them; while it runs, a second run into the folder is refused
    # at once naming it; then kill -9 (its PID only): its workers die with it
    proc = _start(args, study_dir)
    try:
        _wait_for(lambda: _task_lines(out) >= kept + 1, proc, "another finished task")
        monkeypatch.chdir(study_dir)
        capsys.readouterr()
        assert main(args) == 2
        assert proc.poll() is None
        msg = capsys.readouterr().err
        assert f"is in use by another run: PID {proc.pid} on host {socket.gethostname()}" in msg
        assert "optdisc run s.toml --out k" in msg
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
    assert f"{N_TASKS} tasks, {kept} reused from " in err
    killed, kept = proc.pid, _task_lines(out)
    assert kept < N_TASKS, "killed too late to show a resume"
    assert not _outlived(workers), "worker processes outlived the killed run"

    # 3. to the end: the journal's tasks reused, the bundle equal to an uninterrupted run's
    again = _run(args, study_dir)
    assert again.returncode == 0, again.stderr
    assert f"taking over the lock of PID {killed}" in again.stderr
    assert f"{N_TASKS} tasks ({kept} reused)" in again.stdout
    # every number equal to the uninterrupted run's (JSON keeps each double exactly)
    assert _results(out) == reference


@needs_proc
def test_sigterm_stops_like_ctrl_c_and_the_run_resumes(study_dir, reference):
    """SIGTERM (what a job scheduler, systemd or `kill` send) to a run of the default, one
    process: exit 143, the message of Ctrl-C, the finished tasks kept in the journal; the
    same command then reuses them and ends with the uninterrupted run's numbers. (The pool's
    stop on an interruption is the Ctrl-C test's.)"""
    out = study_dir / "term"
    args = ["run", "s.toml", "--out", out.name, "--no-plots"]
    proc = _start(args, study_dir)
    try:
        _wait_for(lambda: _task_lines(out) >= 2, proc, "two finished tasks")
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 143, err
    kept = _task_lines(out)
    assert 2 <= kept < N_TASKS, "terminated too late to show a resume"
    assert f"optdisc: interrupted: {kept} of {N_TASKS} tasks finished and are kept in " in err
    assert "run the same command again to resume" in err and "Traceback" not in err
    assert not _outlived(workers)
    assert not (out / "results.json").exists()
    again = _run(args, study_dir)
    assert again.returncode == 0, again.stderr
    assert f"{N_TASKS} tasks ({kept} reused)" in again.stdout
    assert "taking over the lock" not in again.stderr  # the lock was released on SIGTERM
    assert _results(out) == reference


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_dask_cluster_of_separate_processes_loses_a_worker(study_dir, reference):
    pytest.importorskip("distributed", reason="needs dask[distributed] (pip install -e .[test])")
    address = f"tcp://127.0.0.1:{_port()}"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port",
                               address.rsplit(":", 1)[1], "--no-dashboard"], env=_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    procs += [subprocess.Popen([*dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                "--no-dashboard", "--name", f"w{i}"], env=_env(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
              for i in range(2)]
    out = study_dir / "d"
    try:
        import distributed

        with distributed.Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=STARTUP_S)
        run = _start(["run", "s.toml", "--out", "d", "--dask", address, "--no-plots"],
                     study_dir)
        try:
            _wait_for(lambda: _task_lines(out) >= 2, run, "two finished tasks")
            procs[1].kill()  # one worker dies with tasks assigned to it
            stdout, stderr = run.communicate(timeout=STARTUP_S)
        finally:
            if run.poll() is None:
                run.kill()
                run.communicate()
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert run.returncode == 0, stderr
    assert f"the Dask scheduler at {address}: " in stderr
    assert f"{N_TASKS} tasks (0 reused)" in stdout
    assert _results(out) == reference


@needs_proc
def test_dask_local_cluster_killed_then_resumed_locally(study_dir, reference):
    """``--dask local:2`` killed with -9: its Dask workers die with it; the same study then
    resumes on a local process pool and gives the uninterrupted run's numbers."""
    pytest.importorskip("distributed", reason="needs dask[distributed] (pip install -e .[test])")
    out = study_dir / "l"
    proc = _start(["run", "s.toml", "--out", "l", "--dask", "local:2", "--no-plots"], study_dir)
    try:
        _wait_for(lambda: _task_lines(out) >= 2, proc, "two finished tasks")
        workers = _children(proc.pid)
        assert len(workers) >= 2
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
    assert "a local Dask cluster of 2 worker processes: 2 workers" in err
    kept = _task_lines(out)
    assert kept < N_TASKS, "killed too late to show a resume"
    assert not _outlived(workers), "Dask workers outlived the killed run"
    again = _run(["run", "s.toml", "--out", "l", "--jobs", "2", "--no-plots"], study_dir)
    assert again.returncode == 0, again.stderr
    assert f"{N_TASKS} tasks ({kept} reused)" in again.stdout
    assert _results(out) == reference


def _mount_tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a small tmpfs to fill up ({exc})")
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill up (needs root): {r.stderr.strip()}")


FAST = """
name = "fill"
[model]
ref = "spring_mass"
[design]
rates = [10, 20]
formulas = ["two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
"""


def test_full_disk_during_rerun_keeps_previous_bundle(tmp_path, capsys):
    """A real full file system (a 512 KiB tmpfs, filled up) while a re-run writes its
    bundle: the previous bundle stays whole, the run exits non-zero naming the cause, and
    once there is room the same command writes the new bundle from the journal."""
    mnt = tmp_path / "small"
    _mount_tmpfs(mnt, "512k")
    try:
        study = tmp_path / "f.toml"
        study.write_text(FAST)
        args = ["run", str(study), "--out", str(mnt / "b")]
        assert main(args) == 0
        before = {p.name: p.read_bytes() for p in (mnt / "b").iterdir()}
        assert {"results.json", "summary.md", "summary.csv", "J_vs_fs.png",
                "beta_vs_fs.png"} <= set(before)
        # fill the disk but for 16 KiB: room for the journal's new lines, not for the bundle
        st = os.statvfs(mnt)
        with open(mnt / "filler", "wb") as fh:
            fh.write(b"\0" * (st.f_bavail * st.f_frsize - 16 * 1024))
        study.write_text(FAST.replace("rates = [10, 20]", "rates = [10, 20, 30]"))
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "optdisc: error: cannot write the bundle in" in err
        assert "No space left on device" in err and "run the same command again" in err
        after = {p.name: p.read_bytes() for p in (mnt / "b").iterdir()}
        del after["journal.jsonl"], before["journal.jsonl"]
        assert after == before  # the previous bundle, byte for byte, and no leftovers
        data = json.loads(after["results.json"])
        assert [t["id"] for t in data["tasks"]] == ["fs10-two-step-ipopt-reduced", "fs10-ab2",
                                                     "fs20-two-step-ipopt-reduced", "fs20-ab2"]
        (mnt / "filler").unlink()
        assert main(args) == 0
        assert "6 tasks (6 reused)" in capsys.readouterr().out  # journaled by the failed run
        assert len(json.loads((mnt / "b" / "results.json").read_text())["tasks"]) == 6
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


def test_full_disk_before_the_first_task(tmp_path, capsys):
    """No room for the lock's record: refused before computing, the bundle untouched."""
    mnt = tmp_path / "small"
    _mount_tmpfs(mnt, "256k")
    try:
        study = tmp_path / "f.toml"
        study.write_text(FAST)
        args = ["run", str(study), "--out", str(mnt / "b"), "--no-plots"]
        assert main(args) == 0
        before = (mnt / "b" / "results.json").read_bytes()
        st = os.statvfs(mnt)
        with open(mnt / "filler", "wb") as fh:
            fh.write(b"\0" * (st.f_bavail * st.f_frsize))
        study.write_text(FAST.replace("[10, 20]", "[10, 20, 30]"))
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "cannot write the lock file" in err and "No space left on device" in err
        assert (mnt / "b" / "results.json").read_bytes() == before
        assert _task_lines(mnt / "b") == 4
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


def test_full_disk_while_journaling_stops_the_run_journal_whole(tmp_path, capsys):
    """The disk fills up while the journal grows: the run stops with a clear message, the
    journal holds only whole records (a partly written one is cut off again), the previous
    bundle is untouched, and with room again the same command completes from the journal."""
    mnt = tmp_path / "small"
    _mount_tmpfs(mnt, "256k")
    try:
        study = tmp_path / "f.toml"
        study.write_text(FAST)
        args = ["run", str(study), "--out", str(mnt / "b"), "--no-plots"]
        assert main(args) == 0
        before = (mnt / "b" / "results.json").read_bytes()
        # two pages left: one for the lock's record, one for the journal, which is less than
        # the ten new tasks' records need (about 8 KiB)
        st = os.statvfs(mnt)
        with open(mnt / "filler", "wb") as fh:
            fh.write(b"\0" * (st.f_bavail * st.f_frsize - 2 * st.f_frsize))
        study.write_text(FAST.replace("[10, 20]", "[10, 20, 30, 40, 50, 60, 70]"))
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err
        assert "cannot write to the journal" in err and "No space left on device" in err
        assert "The run stopped; the " in err and "run the same command again" in err
        lines = (mnt / "b" / "journal.jsonl").read_bytes().split(b"\n")
        assert lines[-1] == b""
        recs = [json.loads(x) for x in lines[:-1]]  # every line whole
        done = sum(r["type"] == "task" for r in recs)
        assert 4 < done < 14
        assert f"The run stopped; the {done} tasks finished before are in the journal" in err
        assert (mnt / "b" / "results.json").read_bytes() == before
        (mnt / "filler").unlink()
        assert main(args) == 0
        assert f"14 tasks ({done} reused)" in capsys.readouterr().out
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30)


SLOW_ENVELOPE_PLANT = """
import time

import casadi as ca

from optdisc import Parameter, Plant, resolve_parameters

PARAMETERS = (Parameter("k", 16.0, "N/m", "stiffness"),
              Parameter("delay", 0.0, "s", "sleep while the plant is built"))


def make_plant(**overrides):
    p = resolve_parameters(PARAMETERS, overrides)
    time.sleep(p["delay"].value)
    k = p["k"].value
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -k * x[0] - 1.6 * x[1] + k * u)
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="slow_spring_envelope",
                 parameters=p)
"""

ENVELOPE_STUDY = """
name = "slow-envelope"
[model]
ref = "slow_envelope_plant.py"
parameters = {{ delay = {delay} }}
[design]
rates = [6, 10, 15]
formulas = ["two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
[envelope]
grid = {{ k = [12, 20] }}
objectives = ["sum"]
single_point = false
schedule = {{ k = [12, 20] }}
"""
N_ENVELOPE_TASKS = 9


@needs_proc
def test_envelope_study_kill9_lock_and_resume(tmp_path, monkeypatch, capsys):
    """An envelope study under the runner's faults, with real processes: a second run into
    its folder is refused while it runs, kill -9 leaves no worker behind, the same command
    resumes from the journal, and the bundle's numbers equal those of an uninterrupted run
    (made in this process without the sleep, which changes no number)."""
    (tmp_path / "slow_envelope_plant.py").write_text(SLOW_ENVELOPE_PLANT)
    (tmp_path / "e.toml").write_text(ENVELOPE_STUDY.format(delay=0.15))
    (tmp_path / "fast.toml").write_text(ENVELOPE_STUDY.format(delay=0.0))
    monkeypatch.chdir(tmp_path)
    assert main(["run", "fast.toml", "--out", "ref", "--no-plots", "--quiet"]) == 0
    reference = _results(tmp_path / "ref")
    assert len(reference) == N_ENVELOPE_TASKS
    assert all(s == "ok" for s, _ in reference.values())
    assert reference["fs6-two-step-ipopt-reduced-schedule-k"][1]["stable_points"] == 2

    out = tmp_path / "k"
    args = ["run", "e.toml", "--out", "k", "--jobs", "2", "--no-plots"]
    proc = _start(args, tmp_path)
    try:
        _wait_for(lambda: _task_lines(out) >= 2, proc, "two finished tasks")
        capsys.readouterr()
        assert main(args) == 2  # the second run: refused at once, naming the first
        assert proc.poll() is None
        msg = capsys.readouterr().err
        assert f"is in use by another run: PID {proc.pid}" in msg and "Traceback" not in msg
        workers = _children(proc.pid)
        assert len(workers) >= 2
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    killed, kept = proc.pid, _task_lines(out)
    assert 2 <= kept < N_ENVELOPE_TASKS, "killed too late to show a resume"
    assert not _outlived(workers), "worker processes outlived the killed run"
    assert not (out / "results.json").exists()

    again = _run(args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert f"taking over the lock of PID {killed}" in again.stderr
    assert f"{N_ENVELOPE_TASKS} tasks ({kept} reused)" in again.stdout
    assert _results(out) == reference  # every number, to the last bit
    third = _run(args, tmp_path)  # nothing left to compute
    assert third.returncode == 0 and f"({N_ENVELOPE_TASKS} reused)" in third.stdout
