"""Envelope studies (``[envelope]`` in a study file): their keys checked with clear errors,
the bundled ones, and every number of a small study's bundle recomputed independently."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import pytest

import optdisc
from optdisc.analysis.fidelity_map import GridSpec, fidelity_map
from optdisc.cli import main
from optdisc.envelope import Schedule
from optdisc.errors import ConfigError
from optdisc.study.run import run_study, study_tasks
from optdisc.study.spec import load_study, parse_study

BASE = """
name = "env"
[model]
ref = "rotor"
[design]
rates = [30]
formulas = ["two-step"]
solvers = ["ipopt-reduced"]
compare = ["ab2"]
"""

SMALL = BASE + """
[envelope]
grid = { W = [12000, 22000], Omega = [25.65, 28.35] }
schedule = { Omega = [25.65, 28.35] }
[envelope.map]
grid = { W = [12000, 22000, 2], Omega = [25.65, 28.35, 3] }
"""


@pytest.mark.parametrize("edit,pattern", [
    (("grid = {", "grids = {"), r"\[envelope\]: unknown key 'grids' \(did you mean 'grid'\?\)"),
    (("[envelope.map]\ngrid", "[envelope.map]\ngird"),
     r"\[envelope.map\]: unknown key 'gird' \(did you mean 'grid'\?\)"),
    (("grid = { W = [12000, 22000], Omega = [25.65, 28.35] }", "grid = {}"),
     r"envelope.grid is empty"),
    (("W = [12000, 22000], Omega", "W = [], Omega"), r"envelope.grid.W is empty"),
    (("W = [12000, 22000], Omega", "W = [12000, 'x'], Omega"),
     r"envelope.grid.W\[1\] must be a number, got 'x'"),
    (("W = [12000, 22000], Omega", "W = [12000, 12000], Omega"), r"more than once"),
    (("grid = { W = [12000, 22000], Omega = [25.65, 28.35] }\n", ""),
     r"envelope.grid: missing"),
    (("schedule = { Omega = [25.65, 28.35] }", "schedule = { Omega = [28.35, 25.65] }"),
     r"envelope.schedule.Omega: knots must be increasing"),
    (("schedule = { Omega = [25.65, 28.35] }", "schedule = { Omega = [25.65] }"),
     r"at least two knots"),
    (("schedule = { Omega = [25.65, 28.35] }", "schedule = { Omega = [1, 2], W = [1, 2] }"),
     r"schedules one parameter"),
    (("W = [12000, 22000, 2]", "W = [22000, 12000, 2]"), r"need LO < HI"),
    (("W = [12000, 22000, 2]", "W = [12000, 22000]"), r"must be \[LO, HI, N\]"),
    (("W = [12000, 22000, 2]", "W = [12000, 22000, 2.5]"), r"\(N\) must be a whole number"),
    (("Omega = [25.65, 28.35, 3] }", "Omega = [25.65, 28.35, 3] }\nrates = [35]"),
     r"envelope.map.rates: 35 Hz is not one of design.rates \(30\)"),
    (("schedule =", "objectives = ['maxx']\nschedule ="),
     r"unknown name 'maxx' \(did you mean 'max'\?\)"),
    (('solvers = ["ipopt-reduced"]', 'solvers = ["paper"]'),
     r"the 'max' envelope design needs solver 'ipopt-reduced'; design.solvers lists 'paper'"),
    (('solvers = ["ipopt-reduced"]', 'solvers = ["ipopt"]'), r"design.solvers lists 'ipopt'"),
    (('ref = "rotor"', 'ref = "rotor"\nparameters = { W = 16000 }'),
     r"parameter 'W' is also set in model.parameters"),
    (('formulas = ["two-step"]', 'formulas = ["2-step-order0"]'),
     r"the maps evaluate the family registered for 2 steps, not '2-step-order0'"),
    (("[envelope]", "[scenario]\nrates = [30]\nstep = 0.05\n[envelope]"),
     r"an envelope study has no scenario"),
])
def test_bad_envelope_keys_named(edit, pattern):
    old, new = edit
    assert old in SMALL
    with pytest.raises(ConfigError, match=pattern):
        parse_study(SMALL.replace(old, new, 1), source="s.toml")


def test_unknown_parameter_refused_before_computing(tmp_path, capsys):
    """A grid, schedule or map parameter the model does not have: exit 2 with the closest
    name, no traceback, and nothing written (the model is checked before the folder)."""
    for old, new, key in [("W = [12000, 22000], Omega", "Wt = [12000, 22000], Omega",
                           "envelope.grid"),
                          ("schedule = { Omega", "schedule = { Omgea", "envelope.schedule"),
                          ("W = [12000, 22000, 2]", "Ww = [12000, 22000, 2]",
                           "envelope.map.grid")]:
        study = tmp_path / "s.toml"
        study.write_text(SMALL.replace(old, new, 1))
        out = tmp_path / "out"
        assert main(["run", str(study), "--out", str(out)]) == 2, key
        err = capsys.readouterr().err
        assert f"{key}: model 'rotor' has no numeric parameter" in err, err
        assert "did you mean" in err and "Traceback" not in err
        assert not out.exists()


def test_bundled_envelope_studies_parse():
    rotor = load_study("rotor_envelope")
    assert rotor.envelope.grid == {"W": (12000, 14500, 17000, 19500, 22000),
                                   "Omega": (25.65, 26.325, 27, 27.675, 28.35)}
    assert rotor.envelope.points == 25
    assert min(rotor.envelope.grid["Omega"]) == pytest.approx(0.95 * 27.0)
    assert max(rotor.envelope.grid["Omega"]) == pytest.approx(1.05 * 27.0)
    aero = load_study("aerosonde_envelope")
    assert aero.envelope.points == 15 and aero.envelope.schedule == {"Va": (20, 27.5, 35)}
    ids = [t["id"] for t in study_tasks(aero)]
    assert ids[:5] == ["fs5-ab2", "fs5-two-step-ipopt-reduced-single",
                       "fs5-two-step-ipopt-reduced-sum", "fs5-two-step-ipopt-reduced-max",
                       "fs5-two-step-ipopt-reduced-schedule-Va"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("envstudy")
    (d / "s.toml").write_text(SMALL)
    res = run_study(load_study(d / "s.toml"), d / "out", progress="none")
    assert res.ok, [r.error for r in res.failed]
    return res


def test_small_study_numbers_are_pointwise_J(small):
    """Every point's J is :func:`optdisc.evaluate` of that task's coefficients at that point
    (the schedule's at the point's Omega); the map's points are those of
    :func:`fidelity_map` called directly; each envelope design wins its own objective."""
    recs = {r.result["label"]: r for r in small.records}
    assert set(recs) == {"ab2", "single-point", "envelope-sum", "envelope-max",
                         "schedule-Omega"}
    sched = Schedule.from_dict(recs["schedule-Omega"].result["schedule"])
    for label, r in recs.items():
        for p in r.result["points"]:
            prob = optdisc.make_problem(optdisc.load_plant("rotor", p["parameters"]), 30.0, 2)
            beta = (sched.beta_at(p["parameters"]["Omega"]) if label == "schedule-Omega"
                    else r.result["beta"])
            f = optdisc.evaluate(prob, beta)
            # the study's points come from the parametric rotor (optdisc.model.parametric), this
            # one from make_plant: the same expressions with constants folded differently,
            # equal to rounding
            assert p["stable"] == f.stable, label
            assert (p["J"] is None) if not f.stable else p["J"] == pytest.approx(f.J, rel=1e-12)
            assert p["simulator_spectral_radius"] == pytest.approx(
                f.simulator_spectral_radius, rel=1e-13)
    # AB2 at 30 Hz is unstable at the high rotor speed; every design is stable at all points
    assert recs["ab2"].result["stable_points"] == 2 and recs["ab2"].result["sum"] is None
    assert all(recs[k].result["stable_points"] == 4 for k in recs if k != "ab2")
    single = recs["single-point"].result
    assert recs["envelope-sum"].result["sum"] <= single["sum"]
    assert recs["envelope-max"].result["max"] <= single["max"]
    # the maps: a fixed-coefficient map is fidelity_map's; the schedule's column at each
    # Omega is fidelity_map of the coefficients at that Omega
    grids = [GridSpec("W", 12000.0, 22000.0, 2), GridSpec("Omega", 25.65, 28.35, 3)]
    m = recs["envelope-sum"].result["map"]
    direct = fidelity_map("rotor", 30.0, grids, beta=recs["envelope-sum"].result["beta"])
    assert [p["J"] for p in m["points"]] == [p["J"] for p in direct.points()]
    ms = recs["schedule-Omega"].result["map"]
    for p in ms["points"]:
        prob = optdisc.make_problem(optdisc.load_plant("rotor", p["parameters"]), 30.0, 2)
        f = optdisc.evaluate(prob, sched.beta_at(p["parameters"]["Omega"]))
        assert p["J"] == pytest.approx(f.J, rel=1e-12) and p["status"] == "ok"
    assert [m["Omega"] for m in ms["design_points"]] == [25.65, 28.35]
    assert recs["ab2"].result["map"]["counts"]["unstable"] > 0


def test_small_study_bundle_files(small):
    out = small.out_dir
    names = {p.name for p in small.files}
    assert {"results.json", "summary.md", "summary.csv", "map_fs30_ab2.png",
            "map_fs30_schedule-Omega.png", "map_fs30_envelope-sum.png"} <= names
    for p in small.files:
        assert p.exists() and p.stat().st_size > 0
    md = (out / "summary.md").read_text()
    assert "| ab2 | 2/4 | inf | inf |" in md
    assert "W=12000: Omega=28.35; W=22000: Omega=28.35" in md
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 5 * 4
    data = json.loads((out / "results.json").read_text())
    assert data["study"]["settings"]["envelope"]["schedule"] == {"Omega": [25.65, 28.35]}
    assert {float(r["J"]) for r in rows if r["formula"] == "envelope-sum"} == {
        p["J"] for p in small.record("fs30-two-step-ipopt-reduced-sum").result["points"]}


def test_bundle_designs_feed_codegen(small, tmp_path, capsys):
    """A schedule task of the bundle is a ``--design`` of ``optdisc codegen`` (emitted as a
    schedule) and refused by ``optdisc fmu``; an envelope design is a plain design."""
    res = f"{small.out_dir / 'results.json'}#"
    assert main(["codegen", "rotor", "--design", res + "fs30-two-step-ipopt-reduced-schedule-"
                 "Omega", "--out", str(tmp_path / "s"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["schedule"]["knots"] == [25.65, 28.35] and out["sigma0"] == 27.0
    assert "ROTOR_FRAME_SCHEDULE_KNOTS 2" in (tmp_path / "s" / "rotor_frame.h").read_text()
    assert main(["codegen", "rotor", "--design", res + "fs30-two-step-ipopt-reduced-sum",
                 "--out", str(tmp_path / "e"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["beta"] == small.record("fs30-two-step-ipopt-reduced-sum").result["beta"]
    assert main(["fmu", "rotor", "--design", res + "fs30-two-step-ipopt-reduced-schedule-"
                 "Omega", "--out", str(tmp_path / "x.fmu")]) == 2
    assert "only `optdisc codegen`, `optdisc evaluate` and `optdisc simulate` take schedules" \
        in capsys.readouterr().err


def test_rotor_envelope_study_at_one_rate(tmp_path):
    """The bundled rotor study (25 points) at 30 Hz without maps: AB2 loses stability from
    the nominal rotor speed up, every design is stable at all 25 points, and each envelope design
    wins its own objective over the hover design."""
    study = load_study("rotor_envelope")
    study = replace(study, design=replace(study.design, rates=(30,)),
                    envelope=replace(study.envelope, objectives=("sum",), map_rates=()))
    res = run_study(study, tmp_path / "b", progress="none", plots=False)
    assert res.ok
    rows = {r.result["label"]: r.result for r in res.records}
    assert set(rows) == {"ab2", "single-point", "envelope-sum", "schedule-Omega"}
    assert 0 < rows["ab2"]["stable_points"] < 25
    assert all(rows[k]["stable_points"] == 25 for k in rows if k != "ab2")
    # AB2 is unstable at and above the nominal 27 rad/s (as on the hover model at 30 Hz)
    assert {p["Omega"] for p in rows["ab2"]["unstable_at"]} == {27.0, 27.675, 28.35}
    assert rows["envelope-sum"]["sum"] <= rows["single-point"]["sum"]
    assert Path(res.out_dir / "summary.md").read_text().count("## fs = 30 Hz") == 1


def test_envelope_spec_checked_in_code_too():
    from optdisc.study.spec import EnvelopeSpec

    assert EnvelopeSpec({"W": (12000, 22000)}).points == 2
    for kw, pattern in [({"grid": {}}, "non-empty table"),
                        ({"grid": {"W": ()}}, "envelope.grid.W is empty"),
                        ({"grid": {"W": (1,)}, "schedule": {"W": (2, 1)}}, "increasing"),
                        ({"grid": {"W": (1,)}, "objectives": ("mean",)}, "unknown name"),
                        ({"grid": {"W": (1,)}, "map_grid": {"W": (1, 2, 0)}}, "N = 0"),
                        ({"grid": {"W": (1,)}, "map_rates": (30.0,)}, "without")]:
        with pytest.raises(ConfigError, match=pattern):
            EnvelopeSpec(**kw)
