"""Study runner and bundle: numbers equal a direct design, reuse, refusal of another study's
folder, failing tasks, process pool and Dask executors, the ``optdisc run`` CLI."""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import json
import re
from concurrent.futures.process import BrokenProcessPool

import pytest

from optdisc.cli import main
from optdisc.design import design
from optdisc.errors import ConfigError, ModelNotFoundError
from optdisc.families.registry import get_formula
from optdisc.fidelity import evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment
from optdisc.study.run import LARGE_STUDY, SerialExecutor, run_study, run_task, study_tasks
from optdisc.study.spec import load_study, parse_study

# The rotor at 35 Hz with the fast reduced-space solver (about 0.1 s a design) and AB2 for
# comparison; a non-default environment so that the comparison exercises passing it through.
ROTOR = """
name = "rotor-mini"
[model]
ref = "rotor"
parameters = { inflow = "frozen" }
[design]
rates = [35]
formulas = ["two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
[environment]
alpha = 0.7
input_noise = 0.5
"""

# fs = 2 Hz: no stable two-step formula for the rotor is found (spectral radius >= 2.6), so
# that design fails inside its worker; the 35 Hz design and both AB2 evaluations succeed.
FAILING = ROTOR.replace("rates = [35]", "rates = [2, 35]").replace("rotor-mini", "rotor-fail")


def _run(text, out, **kw):
    kw.setdefault("progress", "none")
    kw.setdefault("plots", False)
    return run_study(parse_study(text, source="study.toml"), out, **kw)


@pytest.mark.filterwarnings("ignore::UserWarning")  # the Lemma warning of the direct design
def test_bundle_numbers_equal_direct_design(tmp_path):
    res = _run(ROTOR, tmp_path / "b")
    assert res.ok and len(res.records) == 2
    data = json.loads((tmp_path / "b" / "results.json").read_text())
    rec = next(t for t in data["tasks"] if t["id"] == "fs35-two-step-ipopt-reduced")
    # the same settings through the API, in this process
    env = Environment(alpha=0.7, input_noise=0.5)
    problem = make_problem(load_plant("rotor", {"inflow": "frozen"}), 35.0, 2, env)
    direct = design(problem, "ipopt-reduced")
    # exact: the same deterministic computation; JSON round-trips doubles exactly (repr)
    assert rec["result"]["J"] == direct.J
    assert rec["result"]["beta"] == [float(b) for b in direct.beta]
    ab2 = next(t for t in data["tasks"] if t["id"] == "fs35-ab2")
    assert ab2["result"]["J"] == evaluate(problem, get_formula("ab2").beta_vector(4)).J
    for k in ("python", "numpy", "scipy", "casadi", "control", "optdisc"):
        assert data["software"][k]
    assert data["study"]["settings"]["environment"] == {"alpha": 0.7, "input_noise": 0.5}


def test_bundle_equals_design_cli(tmp_path, capsys):
    res = _run(ROTOR.replace("[environment]\nalpha = 0.7\ninput_noise = 0.5\n", ""),
               tmp_path / "b")
    rec = res.record("fs35-two-step-ipopt-reduced")
    rc = main(["design", "rotor", "--fs", "35", "--steps", "2", "--solver", "ipopt-reduced",
               "--set", "inflow=frozen", "--json"])
    assert rc == 0
    cli = json.loads(capsys.readouterr().out)
    assert cli["J"] == rec.result["J"]
    assert cli["beta"] == rec.result["beta"]


def test_summary_files_one_row_per_task(tmp_path):
    res = _run(ROTOR, tmp_path / "b")
    rows = list(csv.DictReader((tmp_path / "b" / "summary.csv").open()))
    assert [r["id"] for r in rows] == [r.id for r in res.records]
    assert float(rows[0]["J"]) == res.records[0].result["J"]
    md = (tmp_path / "b" / "summary.md").read_text()
    assert "fs35-two-step-ipopt-reduced" in md and "fs35-ab2" in md


def test_rerun_reuses_unless_force(tmp_path):
    first = _run(ROTOR, tmp_path / "b")
    assert first.reused == 0
    again = _run(ROTOR, tmp_path / "b")
    assert again.reused == 2
    assert [r.result for r in again.records] == [r.result for r in first.records]
    # one more rate: only its tasks run
    more = _run(ROTOR.replace("rates = [35]", "rates = [35, 40]"), tmp_path / "b")
    assert more.reused == 2 and len(more.records) == 4
    forced = _run(ROTOR, tmp_path / "b", force=True)
    assert forced.reused == 0


def test_changed_setting_is_not_reused(tmp_path):
    _run(ROTOR, tmp_path / "b")
    changed = _run(ROTOR.replace("alpha = 0.7", "alpha = 0.8"), tmp_path / "b")
    assert changed.reused == 0


def test_folder_of_another_study_refused(tmp_path):
    _run(ROTOR, tmp_path / "b")
    other = ROTOR.replace("rotor-mini", "another-study")
    with pytest.raises(ConfigError, match=r"holds results of a different study \('rotor-mini'"):
        _run(other, tmp_path / "b")
    res = _run(other, tmp_path / "b", force=True)
    assert res.ok
    assert json.loads((tmp_path / "b" / "results.json").read_text())["study"]["name"] == \
        "another-study"


def test_folder_with_foreign_results_json_refused(tmp_path):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "results.json").write_text('{"something": "else"}')
    with pytest.raises(ConfigError, match="not an optdisc study results file"):
        _run(ROTOR, tmp_path / "b")


def test_failing_task_others_written(tmp_path):
    res = _run(FAILING, tmp_path / "b")
    assert not res.ok
    assert [r.id for r in res.failed] == ["fs2-two-step-ipopt-reduced"]
    assert "NoStableStartError" in res.failed[0].error and "fs = 2 Hz" in res.failed[0].error
    data = json.loads((tmp_path / "b" / "results.json").read_text())
    assert data["failed"] == ["fs2-two-step-ipopt-reduced"]
    ok = {t["id"] for t in data["tasks"] if t["status"] == "ok"}
    assert ok == {"fs2-ab2", "fs35-two-step-ipopt-reduced", "fs35-ab2"}
    md = (tmp_path / "b" / "summary.md").read_text()
    assert "## Failed tasks" in md and "NoStableStartError" in md
    # a re-run retries the failed task only
    again = _run(FAILING, tmp_path / "b")
    assert again.reused == 3 and [r.id for r in again.failed] == ["fs2-two-step-ipopt-reduced"]


class _CrashingExecutor(cf.Executor):
    """Stands in for a pool whose worker dies: the future of one task raises."""

    def submit(self, fn, /, spec):
        fut = cf.Future()
        if spec["id"] == "fs35-ab2":
            fut.set_exception(BrokenProcessPool("worker died"))
        else:
            fut.set_result(fn(spec))
        return fut


def test_executor_failure_is_a_failed_task(tmp_path):
    res = _run(ROTOR, tmp_path / "b", executor=_CrashingExecutor())
    assert [r.id for r in res.failed] == ["fs35-ab2"]
    assert "worker failed: BrokenProcessPool: worker died" in res.failed[0].error
    assert res.record("fs35-two-step-ipopt-reduced").ok


def test_missing_model_fails_early(tmp_path):
    with pytest.raises(ModelNotFoundError, match="no_such_model"):
        _run(ROTOR.replace('ref = "rotor"', 'ref = "no_such_model"'), tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_scenario_input_checked_against_model(tmp_path):
    text = ROTOR + "[scenario]\nrates = [35]\nstep = { pitch = 0.05 }\n"
    with pytest.raises(ConfigError, match=r"scenario\.step\.pitch: the model has no input "
                                          r"'pitch'; its inputs: theta"):
        _run(text, tmp_path / "b")


def test_tasks_are_plain_data():
    tasks = study_tasks(parse_study(FAILING))
    assert len({t["key"] for t in tasks}) == len(tasks) == 4
    json.dumps(tasks)  # plain data: picklable, and what a remote worker receives
    out = run_task(tasks[-1])
    assert out["status"] == "ok" and out["result"]["fs"] == 35.0


def test_process_pool(tmp_path):
    # two spawned worker processes: the tasks pickle and rebuild the plant in the worker
    res = _run(ROTOR, tmp_path / "b", jobs=2)
    serial = _run(ROTOR, tmp_path / "c", executor=SerialExecutor())
    assert res.ok
    # Not bitwise: worker processes may run BLAS with another thread count, which changes the
    # order of floating-point reductions; J's own rounding noise is ~1e-13 relative
    # (docs/design.md, Caveats), so 1e-10 separates rounding from a wrong result.
    assert [r.id for r in res.records] == [r.id for r in serial.records]
    for a, b in zip(res.records, serial.records):
        assert a.result["J"] == pytest.approx(b.result["J"], rel=1e-10), a.id


def test_dask_executor(tmp_path):
    distributed = pytest.importorskip(
        "distributed", reason="dask[distributed] is not installed (pip install -e .[test])")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        res = _run(FAILING, tmp_path / "b", executor=client.get_executor())
    assert [r.id for r in res.failed] == ["fs2-two-step-ipopt-reduced"]
    serial = _run(ROTOR, tmp_path / "c")
    assert res.record("fs35-two-step-ipopt-reduced").result["J"] == \
        serial.record("fs35-two-step-ipopt-reduced").result["J"]


def test_progress_lines_and_callable(tmp_path):
    import io

    stream = io.StringIO()
    _run(ROTOR, tmp_path / "b", progress="lines", stream=stream)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3 and lines[0].startswith("study 'rotor-mini': 2 tasks, 0 reused from ")
    assert lines[0].endswith("journal.jsonl, 2 to compute in this process")
    assert lines[1].startswith("[1/2] ") and lines[2].startswith("[2/2] ")
    seen = []
    _run(ROTOR, tmp_path / "b", progress=lambda done, total, rec: seen.append((done, total)))
    assert seen == [(1, 2), (2, 2)]
    bar = io.StringIO()  # tqdm writes its bar to the stream
    _run(ROTOR, tmp_path / "b", progress="bar", stream=bar)
    assert "2/2" in bar.getvalue()
    with pytest.raises(ConfigError, match="progress must be"):
        _run(ROTOR, tmp_path / "b", progress="fancy")


def test_cli_run_plots_and_exit_status(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(FAILING + "[scenario]\nrates = [35]\nstep = { theta = 0.0524 }\n"
                     "duration = 0.6\n")
    rc = main(["run", str(study), "--out", str(tmp_path / "b")])
    assert rc == 1
    captured = capsys.readouterr()
    assert "optdisc: error: 1 of 4 tasks failed: fs2-two-step-ipopt-reduced" in captured.err
    for name in ("results.json", "summary.md", "summary.csv", "J_vs_fs.png", "beta_vs_fs.png",
                 "step_fs35.png"):
        assert (tmp_path / "b" / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "b" / "results.json").read_text())
    resp = data["responses"]["35"]
    assert set(resp) == {"fs35-two-step-ipopt-reduced", "fs35-ab2"}
    assert all(v["status"] == "ok" and not v["diverged"] for v in resp.values())
    # the step responses are journaled too (with their time series, for the plots)
    recs = [json.loads(x) for x in (tmp_path / "b" / "journal.jsonl").read_text().splitlines()]
    journaled = {r["of"]: r["result"] for r in recs if r["type"] == "response"}
    assert set(journaled) == set(resp) and all(len(v["t"]) > 10 for v in journaled.values())
    rc = main(["run", str(study), "--out", str(tmp_path / "b")])
    assert rc == 1 and "simulating" not in capsys.readouterr().err  # reused
    assert json.loads((tmp_path / "b" / "results.json").read_text())["responses"] == \
        data["responses"]
    rc = main(["run", str(study), "--out", str(tmp_path / "b"), "--json", "--no-plots"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 1 and out["reused"] == 3 and out["failed"][0]["id"] == "fs2-two-step-ipopt-reduced"


def test_cli_run_bad_study(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(ROTOR.replace("rates = [35]", "rates = []"))
    assert main(["run", str(study), "--out", str(tmp_path / "b")]) == 2
    assert "optdisc: error:" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "b" / "missing.toml")]) == 2


# A spring-mass model that leaves a mark each time it is built: a run that computed anything
# (or even loaded the model) leaves the file CALLS behind.
COUNTED_PLANT = """
import os

import casadi as ca

from optdisc import Plant


def make_plant(calls=""):
    with open(calls, "a") as fh:
        fh.write(f"{os.getpid()}\\n")
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], -16 * x[0] - 1.6 * x[1] + 16 * u)
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="counted")
"""


def _counted_study(tmp_path, extra=""):
    (tmp_path / "counted.py").write_text(COUNTED_PLANT)
    calls = tmp_path / "calls.txt"
    study = tmp_path / "s.toml"
    study.write_text(f"""
name = "counted"
[model]
ref = "counted.py"
parameters = {{ calls = "{calls}" }}
[design]
rates = [10, 20]
formulas = ["two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
{extra}""")
    return study, calls


def test_out_that_is_a_file_fails_before_anything_runs(tmp_path, capsys):
    study, calls = _counted_study(tmp_path)
    (tmp_path / "taken").write_text("a file")
    assert main(["run", str(study), "--out", str(tmp_path / "taken")]) == 2
    assert "optdisc: error: cannot write to --out " in capsys.readouterr().err
    assert main(["run", str(study), "--out", str(tmp_path / "taken" / "b")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "taken").read_text() == "a file"
    assert not calls.exists()  # not even the model was built


def test_bad_option_value_fails_before_anything_runs(tmp_path, capsys):
    study, calls = _counted_study(tmp_path, "[design.options.ipopt-reduced]\nmax_iter = 'abc'\n")
    assert main(["run", str(study), "--out", str(tmp_path / "b"), "--jobs", "2"]) == 2
    err = capsys.readouterr().err
    assert "design.options.ipopt-reduced.max_iter must be an integer, got 'abc' (str)" in err
    assert not calls.exists() and not (tmp_path / "b").exists()


def test_cli_dask_option_checked(tmp_path, capsys):
    study, calls = _counted_study(tmp_path)
    assert main(["run", str(study), "--dask", "local:0"]) == 2
    assert "--dask local:N needs a positive number of workers N, got 'local:0'" in \
        capsys.readouterr().err
    assert main(["run", str(study), "--dask", "local:2", "--jobs", "2"]) == 2
    assert "--jobs and --dask exclude each other" in capsys.readouterr().err
    assert not calls.exists()


def test_run_study_needs_a_study(tmp_path):
    with pytest.raises(ConfigError, match=r"study must be a Study .*load_study.*got str 's\.toml'"):
        run_study("s.toml", tmp_path / "b")


def test_large_study_needs_yes(tmp_path, capsys):
    rates = ", ".join(f"{10 + 0.001 * i:.3f}" for i in range(LARGE_STUDY + 1))
    study = tmp_path / "big.toml"
    study.write_text(f'name = "big"\n[model]\nref = "spring_mass"\n[design]\nrates = [{rates}]\n'
                     'formulas = []\ncompare = ["euler"]\n')
    assert main(["run", str(study), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"study 'big' has {LARGE_STUDY + 1} tasks, more than 10,000: {LARGE_STUDY} left to " \
        "compute" in err
    assert "of CPU time (about " in err and "on 1 worker(s); measured on 1 pilot task" in err
    assert "Pass --yes" in err and "confirm_large = true" in err
    # the pilot task is a finished task, kept for the run that follows
    lines = (tmp_path / "b" / "journal.jsonl").read_text().splitlines()
    assert [json.loads(x)["type"] for x in lines] == ["run", "task"]


def test_large_study_threshold_and_yes(tmp_path, monkeypatch):
    import optdisc.study.run as runner

    monkeypatch.setattr(runner, "LARGE_STUDY", 3)
    with pytest.raises(ConfigError, match=r"has 4 tasks, more than 3: 2 left to compute"):
        _run(ROTOR.replace("rates = [35]", "rates = [35, 40]"), tmp_path / "b")
    res = _run(ROTOR.replace("rates = [35]", "rates = [35, 40]"), tmp_path / "b", yes=True)
    assert res.ok and res.reused == 2  # one pilot of each kind (a design, an evaluation)
    text = "confirm_large = true\n" + ROTOR.replace("rates = [35]", "rates = [35, 40, 45]")
    assert _run(text, tmp_path / "b").reused == 4


def test_journal_holds_every_finished_task(tmp_path):
    res = _run(ROTOR, tmp_path / "b")
    lines = (tmp_path / "b" / "journal.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert [r["type"] for r in recs] == ["run", "task", "task"]
    for rec in recs[1:]:  # self-contained: settings and result, equal to results.json's
        assert rec["study"] == res.study.identity and rec["finished"]
        assert rec["result"] == res.record(rec["id"]).result
        assert rec["settings"] == res.record(rec["id"]).settings


def test_torn_last_journal_line_ignored_and_cut(tmp_path):
    import io

    _run(ROTOR, tmp_path / "b")
    journal = tmp_path / "b" / "journal.jsonl"
    whole = journal.read_bytes()
    last = whole.rstrip(b"\n").rsplit(b"\n", 1)[1]
    # a crash in the middle of the last task's line
    journal.write_bytes(whole[:len(whole) - len(last) - 1] + last[:len(last) // 2])
    stream = io.StringIO()
    again = _run(ROTOR, tmp_path / "b", progress="lines", stream=stream)
    assert "ignoring a torn last line" in stream.getvalue()
    assert again.reused == 1 and again.ok
    # cut off before appending: every line of the journal is whole again
    recs = [json.loads(x) for x in journal.read_text().splitlines()]
    assert [r["type"] for r in recs] == ["run", "task", "run", "task"]


def test_journal_of_another_study_refused_force_starts_afresh(tmp_path):
    _run(ROTOR, tmp_path / "b")
    (tmp_path / "b" / "results.json").unlink()  # the journal alone identifies the folder
    other = ROTOR.replace("rotor-mini", "another-study")
    with pytest.raises(ConfigError, match=r"holds results of a different study \('rotor-mini'"):
        _run(other, tmp_path / "b")
    assert _run(other, tmp_path / "b", force=True).reused == 0
    recs = [json.loads(x) for x in (tmp_path / "b" / "journal.jsonl").read_text().splitlines()]
    assert {r["name"] for r in recs if r["type"] == "run"} == {"another-study"}


def test_bundle_without_journal_reused(tmp_path):
    """A bundle written before the journal existed: its results.json tasks are reused."""
    first = _run(ROTOR, tmp_path / "b")
    (tmp_path / "b" / "journal.jsonl").unlink()
    again = _run(ROTOR, tmp_path / "b")
    assert again.reused == 2
    assert [r.result for r in again.records] == [r.result for r in first.records]


# A model whose first build in a worker process kills that process (SIGKILL, as the kernel's
# out-of-memory killer would): the marker file is removed first, so it happens once.
KILLING_PLANT = COUNTED_PLANT.replace('''    x = ca.SX.sym("x", 2)''', '''    import multiprocessing
    import signal

    if multiprocessing.current_process().name != "MainProcess" and os.path.exists(calls +
                                                                                 ".kill"):
        os.unlink(calls + ".kill")
        os.kill(os.getpid(), signal.SIGKILL)
    x = ca.SX.sym("x", 2)''')


def test_pool_worker_killed_mid_run_its_tasks_rerun(tmp_path):
    study, calls = _counted_study(tmp_path)
    (tmp_path / "counted.py").write_text(KILLING_PLANT)
    (tmp_path / "calls.txt.kill").write_text("")
    notes = io.StringIO()
    res = run_study(load_study(study), tmp_path / "b", jobs=2, progress="none", plots=False,
                    stream=notes)
    assert not (tmp_path / "calls.txt.kill").exists()  # a worker was killed
    assert "note: a worker process died (BrokenProcessPool: " in notes.getvalue()
    assert "the process pool is replaced by a new one of 2 workers and the tasks it was " \
        "running are run again (at most 2 times each)" in notes.getvalue()
    assert res.ok and len(res.records) == 4
    serial = run_study(load_study(study), tmp_path / "c", progress="none", plots=False)
    for a, b in zip(res.records, serial.records):
        assert a.result["J"] == pytest.approx(b.result["J"], rel=1e-10), a.id


# Forward Euler at 6 Hz is unstable on the spring-mass (spectral radius 1.085 a frame), so its
# step response leaves the divergence bound (1e3 times the accurate excursion) within 20 s.
DIVERGING = """
name = "diverging"
[model]
ref = "spring_mass"
[design]
rates = [6]
formulas = []
compare = ["euler"]
[scenario]
rates = [6]
step = 0.1
step_time = 0.2
duration = 20.0
"""


def test_diverged_step_response_is_recorded_and_plotted(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(DIVERGING)
    out = tmp_path / "b"
    assert main(["run", str(study), "--out", str(out), "--quiet"]) == 0
    resp = json.loads((out / "results.json").read_text())["responses"]["6"]["fs6-euler"]
    assert resp["status"] == "ok" and resp["diverged"] and resp["error_integral"] is None
    assert 0.2 < resp["diverged_at"] < 20.0
    # the journal holds strict JSON: the simulated values after the divergence are null
    recs = [json.loads(x) for x in (out / "journal.jsonl").read_text().splitlines()]
    (sim,) = [r["result"] for r in recs if r["type"] == "response"]
    gone = [row for t, row in zip(sim["t"], sim["y_hat"]) if t > resp["diverged_at"]]
    kept = [row for t, row in zip(sim["t"], sim["y_hat"]) if t < resp["diverged_at"]]
    assert gone and all(v is None for row in gone for v in row)
    assert kept and all(isinstance(v, float) for row in kept for v in row)
    md = (out / "summary.md").read_text()
    assert f"diverged at t = {resp['diverged_at']:.4g} s" in md and "`step_fs6.png`" in md
    assert (out / "step_fs6.png").stat().st_size > 0
    # a re-run reuses the task and the response, and writes the same bundle
    assert main(["run", str(study), "--out", str(out)]) == 0
    assert "simulating" not in capsys.readouterr().err
    again = json.loads((out / "results.json").read_text())["responses"]["6"]["fs6-euler"]
    assert again == resp


VECTOR_PLANT = '''
import casadi as ca

from optdisc import Plant


def make_plant(c=(16.0, 1.6, 16.0)):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    rhs = ca.vertcat(x[1], *[-c[0] * x[0] - c[1] * x[1] + c[i] * u for i in range(2, len(c))])
    return Plant(states=x, inputs=u, rhs=rhs, outputs=x[0], name="vector")
'''


@pytest.mark.parametrize("value, pattern", [
    ("[1, 2]", r"model\.parameters\.c = \[1, 2\]: model .* takes 3 values there \(its "
               r"default is \[16\.0, 1\.6, 16\.0\]\), got 2 values"),
    ("5", r"model\.parameters\.c = 5: .* takes 3 values there .* got the number 5"),
    ("[1, 2, 3, 4]", r"model\.parameters\.c = \[1, 2, 3, 4\]: .* got 4 values"),
])
def test_model_parameter_of_the_wrong_shape_named(tmp_path, capsys, value, pattern):
    (tmp_path / "vector.py").write_text(VECTOR_PLANT)
    (tmp_path / "s.toml").write_text(
        f'name = "v"\n[model]\nref = "vector.py"\nparameters = {{ c = {value} }}\n'
        '[design]\nrates = [20]\nformulas = []\ncompare = ["ab2"]\n')
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert re.search(pattern, err), err
    assert not (tmp_path / "b").exists()  # refused before anything ran


def test_model_build_failure_names_the_parameters(tmp_path, capsys):
    (tmp_path / "vector.py").write_text(VECTOR_PLANT.replace("c=(16.0, 1.6, 16.0)", "c=None"))
    (tmp_path / "s.toml").write_text(
        'name = "v"\n[model]\nref = "vector.py"\nparameters = { c = [1, 2, 3, 4] }\n'
        '[design]\nrates = [20]\nformulas = []\ncompare = ["ab2"]\n')
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "model.parameters { c = [1, 2, 3, 4] }: building model" in err
    assert "rhs has 3 rows but there are 2 states" in err


def test_overflowing_scenario_step_fails_its_response_quickly(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(DIVERGING.replace("step = 0.1", "step = 1e300")
                     .replace('compare = ["euler"]', 'compare = ["ab2"]'))
    assert main(["run", str(study), "--out", str(tmp_path / "b"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "1 of 1 step responses failed: fs6-ab2 at 6 Hz: SolverError: the accurate " \
           "integration (DOP853) is not finite at t = 0.2 s" in err
    md = (tmp_path / "b" / "summary.md").read_text()
    assert "failed: SolverError" in md and "step_fs6.png" not in md
    assert not (tmp_path / "b" / "step_fs6.png").exists()


EDITABLE = """
name = "editable"
[model]
ref = "spring_mass"
[design]
rates = [6, 20]
formulas = []
compare = ["euler", "ab2"]
"""


def _edit_journal(path, task_id, **changes):
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        rec = json.loads(line)
        if rec.get("type") == "task" and rec["id"] == task_id:
            rec["result"].update(changes)
            lines[i] = json.dumps(rec)  # NaN and Infinity as Python's json writes them
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("task_id, changes, why", [
    ("fs20-ab2", {"J": -1.0}, "J = -1.0 is negative"),
    ("fs20-ab2", {"J": float("nan")}, "J = nan is not a finite number"),
    ("fs6-euler", {"stable": True}, "stable = true contradicts spectral_radius = 1.08"),
    ("fs6-euler", {"J": 0.5}, "J = 0.5 for an unstable formula"),
    ("fs20-euler", {"beta": [1.0, None]}, "beta = [1.0, None] is not a list of finite numbers"),
    ("fs20-euler", {"e_t2": float("inf")}, "e_t2 = inf is not a finite number"),
])
def test_edited_journal_record_is_recomputed_with_a_note(tmp_path, task_id, changes, why):
    study = parse_study(EDITABLE, source="study.toml")
    out = tmp_path / "b"
    first = run_study(study, out, progress="none", plots=False)
    _edit_journal(out / "journal.jsonl", task_id, **changes)
    notes = io.StringIO()
    again = run_study(study, out, progress="none", plots=False, stream=notes)
    assert f"the kept result of task {task_id} fails the accuracy guard's checks ({why}" \
        in notes.getvalue()
    assert again.reused == 3 and not again.record(task_id).reused
    assert again.record(task_id).result["J"] == first.record(task_id).result["J"]
    data = json.loads((out / "results.json").read_text())
    (entry,) = [t for t in data["tasks"] if t["id"] == task_id]
    assert entry["result"]["J"] == first.record(task_id).result["J"]


def test_edited_results_json_without_journal_is_recomputed(tmp_path):
    study = parse_study(EDITABLE, source="study.toml")
    out = tmp_path / "b"
    first = run_study(study, out, progress="none", plots=False)
    (out / "journal.jsonl").unlink()
    data = json.loads((out / "results.json").read_text())
    next(t for t in data["tasks"] if t["id"] == "fs20-ab2")["result"]["J"] = -1.0
    (out / "results.json").write_text(json.dumps(data))
    notes = io.StringIO()
    again = run_study(study, out, progress="none", plots=False, stream=notes)
    assert "task fs20-ab2 fails the accuracy guard's checks (J = -1.0 is negative" \
        in notes.getvalue()
    assert again.record("fs20-ab2").result["J"] == first.record("fs20-ab2").result["J"]


SUBSET = """
name = "subset"
[model]
ref = "spring_mass"
[design]
rates = [6, 10, 20]
formulas = []
compare = ["euler", "ab2"]
[scenario]
rates = [6, 20]
step = 0.1
step_time = 0.2
duration = 2.0
"""


def test_run_rates_subset_then_whole_study_reuses_it(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(SUBSET)
    out = tmp_path / "b"
    assert main(["run", str(study), "--out", str(out), "--rates", "20", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in got["results"]] == ["fs20-euler", "fs20-ab2"]
    data = json.loads((out / "results.json").read_text())
    assert data["study"]["settings"]["design"]["rates"] == [20]
    assert list(data["responses"]) == ["20"] and (out / "step_fs20.png").exists()
    assert not (out / "step_fs6.png").exists()
    assert main(["run", str(study), "--out", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["tasks"] == 6 and got["reused"] == 2
    assert sorted(json.loads((out / "results.json").read_text())["responses"]) == ["20", "6"]


def test_run_rates_must_be_study_rates(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(SUBSET)
    assert main(["run", str(study), "--out", str(tmp_path / "b"), "--rates", "20,25,30"]) == 2
    assert "--rates: 25, 30 Hz are not among the design.rates of study 'subset' (6, 10, 20 Hz)" \
        in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_with_rates_keeps_the_order_identity_and_map_rates():
    s = load_study("rotor_envelope")
    sub = s.with_rates([35, 30])
    assert sub.design.rates == (30, 35) and sub.identity == s.identity
    assert sub.envelope.map_rates == (30,)
    assert s.with_rates([20]).envelope.map_rates == ()
    r = load_study("rotor").with_rates([25, 60])
    assert r.scenario.rates == (25,) and r.design.rates == (25, 60)


def test_journal_writes_strict_json_whatever_the_values(tmp_path):
    """A non-finite value (a diverged trajectory, an overflowed number) is written as null,
    so appending never fails on a value (it raised ValueError before)."""
    import numpy as np

    from optdisc.study.journal import Journal, read_journal

    with Journal(tmp_path / "journal.jsonl") as j:
        j.append({"type": "response", "y_hat": np.array([[0.1, np.nan], [np.inf, -np.inf]])})
    line = (tmp_path / "journal.jsonl").read_text()
    assert "NaN" not in line and "Infinity" not in line
    (rec,) = read_journal(tmp_path / "journal.jsonl").records
    assert rec["y_hat"] == [[0.1, None], [None, None]]
