"""Fidelity maps: values against single evaluations, per-point failures, bad input, the CLI."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from _maps import synthetic_map

import optdisc.analysis.fidelity_map as fm
from optdisc import ConfigError, UnknownParameterError, load_plant
from optdisc.analysis.fidelity_map import MAX_POINTS, GridSpec, fidelity_map
from optdisc.cli import main
from optdisc.cli.map import parse_grid
from optdisc.errors import NumericalAccuracyError
from optdisc.families.registry import get_formula
from optdisc.fidelity import evaluate
from optdisc.model.parametric import PointLinearizer
from optdisc.problem.augmented import make_problem


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


# -- grid parsing ---------------------------------------------------------------------------
def test_module_example():
    import doctest

    assert doctest.testmod(fm, raise_on_error=False).failed == 0


def test_parse_grid():
    g = parse_grid("W=12000:22000:11")
    assert (g.name, g.lo, g.hi, g.n) == ("W", 12000.0, 22000.0, 11)
    assert np.array_equal(g.values, np.linspace(12000, 22000, 11))
    assert parse_grid(" Va = 20:20:1 ").values.tolist() == [20.0]


@pytest.mark.parametrize("text, needle", [
    ("W=1:2", "expects NAME=LO:HI:N"),
    ("W1:2:3", "expects NAME=LO:HI:N"),
    ("=1:2:3", "expects NAME=LO:HI:N"),
    ("W=1:2:3:4", "expects NAME=LO:HI:N"),
    ("W=a:2:3", "LO 'a' is not a number"),
    ("W=1:nan:3", "HI 'nan' is not finite"),
    ("W=-inf:2:3", "LO '-inf' is not finite"),
    ("W=1:2:2.5", "N '2.5' is not a whole number"),
    ("W=1:2:0", "N = 0 must be a whole number >= 1"),
    ("W=1:2:-3", "N = -3 must be a whole number >= 1"),
    (f"W=1:2:{MAX_POINTS + 1}", "exceeds the limit of 100,000 points"),
    ("W=2:1:3", "need LO < HI"),
    ("W=1:2:1", "one point needs LO = HI"),
])
def test_parse_grid_refuses(text, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(".", r"\.")):
        parse_grid(text)


def test_product_over_the_limit_is_refused_before_any_point():
    grids = [GridSpec("W", 12000.0, 22000.0, 400), GridSpec("Omega", 25.0, 29.0, 400)]
    with pytest.raises(ConfigError, match="160,000 points, more than the limit of 100,000"):
        fidelity_map("rotor", 35.0, grids, formula="ab2")


def test_unknown_grid_parameter_suggests_the_closest():
    with pytest.raises(UnknownParameterError, match="no parameter 'Omgea' to grid over; did "
                       "you mean 'Omega'"):
        fidelity_map("rotor", 35.0, [GridSpec("Omgea", 25.0, 28.0, 3)], formula="ab2")
    with pytest.raises(UnknownParameterError, match="did you mean 'Va'"):
        fidelity_map("aerosonde", 10.0, [GridSpec("va", 20.0, 30.0, 3)], formula="ab2")


def test_option_and_doubly_given_parameters_are_refused():
    with pytest.raises(ConfigError, match="'inflow' of model 'rotor' is an option"):
        fidelity_map("rotor", 35.0, [GridSpec("inflow", 0.0, 1.0, 2)], formula="ab2")
    with pytest.raises(ConfigError, match="'W' is both a grid axis and set to"):
        fidelity_map("rotor", 35.0, [GridSpec("W", 12000.0, 22000.0, 2)], formula="ab2",
                     overrides={"W": 15000.0})
    with pytest.raises(ConfigError, match="repeat a parameter"):
        fidelity_map("rotor", 35.0, [GridSpec("W", 1.0, 2.0, 2)] * 2, formula="ab2")
    with pytest.raises(ConfigError, match="is not a sequence of numbers"):
        fidelity_map("rotor", 35.0, [GridSpec("W", 12000.0, 22000.0, 2)], beta="fast")
    with pytest.raises(ConfigError, match="needs 4 finite coefficients"):
        fidelity_map("rotor", 35.0, [GridSpec("W", 12000.0, 22000.0, 2)], beta=[1.5, 1.5])


# -- values ---------------------------------------------------------------------------------
def test_map_equals_single_evaluations():
    # The map linearizes the parametric rotor, the reference builds make_plant at each point:
    # the same expressions with constants folded differently. Their Jacobians agree to 1e-17
    # relative and J to 4e-14 over the 1000 points of the benchmark grid; 1e-12 (J, relative)
    # and 1e-13 (spectral radii) leave a margin for the points near the stability boundary.
    grids = [GridSpec("W", 12000.0, 22000.0, 3), GridSpec("Omega", 25.65, 28.35, 3)]
    assert PointLinearizer("rotor", ("W", "Omega")).parametric
    fmap = fidelity_map("rotor", 30.0, grids, formula="ab2")
    assert fmap.shape == (3, 3)
    beta = get_formula("ab2").beta_vector(4)
    seen = set()
    for i, W in enumerate(grids[0].values):
        for j, Om in enumerate(grids[1].values):
            st = fmap.status[i, j]
            seen.add(st)
            if st == "trim_failed":
                continue
            fid = evaluate(make_problem(load_plant("rotor", {"W": W, "Omega": Om}), 30.0, 2),
                           beta)
            assert fmap.spectral_radius[i, j] == pytest.approx(fid.spectral_radius, abs=1e-13)
            assert fmap.simulator_spectral_radius[i, j] == pytest.approx(
                fid.simulator_spectral_radius, abs=1e-13)
            if fid.stable:
                assert st == "ok" and fmap.J[i, j] == pytest.approx(fid.J, rel=1e-12)
            else:
                assert st == "unstable" and np.isnan(fmap.J[i, j])
    # AB2 at 30 Hz loses stability as the rotor speeds up: both kinds occur on this grid
    assert {"ok", "unstable"} <= seen
    assert fmap.axes[0].unit == "lb" and fmap.axes[1].label == "Omega [rad/s]"


def test_trim_failure_and_unstable_plant_are_recorded_per_point():
    # Aerosonde below its envelope: at 12 m/s the level trim is a deep stall with an unstable
    # linearization; at 14 m/s Newton finds no trim; from 16 m/s the plant is stable
    fmap = fidelity_map("aerosonde", 10.0, [GridSpec("Va", 12.0, 20.0, 5)], formula="ab2")
    assert list(fmap.status[:2]) == ["plant_unstable", "trim_failed"]
    assert all(s in ("ok", "unstable") for s in fmap.status[2:])
    assert "unstable" in fmap.reasons[0] and "trim did not converge" in fmap.reasons[1]
    assert np.all(np.isnan(fmap.J[:2])) and np.all(np.isnan(fmap.spectral_radius[:2]))
    assert fmap.counts()["plant_unstable"] == 1 and fmap.counts()["trim_failed"] == 1


def test_inaccurate_point_is_reported_without_a_number(monkeypatch):
    # a handler test: no natural point fails the accuracy guard (the rotor with AB2 at a
    # spectral radius of 1 - 1e-8 still has J to 1e-14), so evaluate is made to raise at one W
    real = fm.evaluate

    calls = []

    def guarded(problem, beta):
        calls.append(problem)
        if len(calls) == 2:
            raise NumericalAccuracyError("J = 1 is accurate only to 1 (test)")
        return real(problem, beta)

    monkeypatch.setattr(fm, "evaluate", guarded)
    fmap = fidelity_map("rotor", 35.0, [GridSpec("W", 12000.0, 22000.0, 3)], formula="ab2")
    assert list(fmap.status) == ["ok", "inaccurate", "ok"]
    assert np.isnan(fmap.J[1]) and np.isfinite(fmap.spectral_radius[1])
    pt = fmap.points()[1]
    assert pt["J"] is None and "accurate only to" in pt["reason"]


# -- CLI ------------------------------------------------------------------------------------
def test_cli_map_writes_csv_json_png(tmp_path, capsys):
    out = tmp_path / "m"
    code, text, err = cli(capsys, "map", "aerosonde", "--fs", 5, "--grid", "Va=20:35:4",
                          "--grid", "h=0:3000:3", "--formula", "ab2", "--out", out)
    assert code == 0, err
    assert "12 points" in text and "wrote" in text
    data = json.loads((out / "map.json").read_text())
    assert [a["unit"] for a in data["axes"]] == ["m/s", "m"]
    assert len(data["points"]) == 12 and sum(data["counts"].values()) == 12
    assert data["counts"]["unstable"] > 0 and data["counts"]["ok"] > 0  # AB2 at 5 Hz
    for pt in data["points"]:
        assert (pt["J"] is None) == (pt["status"] != "ok")
    with open(out / "map.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:3] == ["Va [m/s]", "h [m]", "status"] and len(rows) == 12
    for row, pt in zip(rows, data["points"]):
        assert row["status"] == pt["status"]
        assert (row["J"] == "") == (pt["J"] is None)
        if pt["J"] is not None:
            assert float(row["J"]) == pt["J"]
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_map_records_failed_points_and_still_writes(tmp_path, capsys):
    out = tmp_path / "m"
    code, text, err = cli(capsys, "map", "aerosonde", "--fs", 10, "--grid", "Va=12:20:5",
                          "--beta", "1.5,1.5,1.5,1.5", "--out", out, "--json")
    assert code == 0, err
    data = json.loads(text)
    assert [p["status"] for p in data["points"]][:2] == ["plant_unstable", "trim_failed"]
    assert (out / "map.png").exists() and (out / "map.csv").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--grid", "W=1:2"], "--grid expects NAME=LO:HI:N"),
    (["--grid", "Wt=12000:22000:3"], "no parameter 'Wt' to grid over; did you mean 'W'"),
    (["--grid", "W=12000:22000:0"], "N = 0 must be a whole number >= 1"),
    (["--grid", "W=12000:inf:3"], "HI 'inf' is not finite"),
    (["--grid", "W=1:2:3", "--grid", "Omega=1:2:3", "--grid", "R=1:2:3"], "one or two --grid"),
    ([], "give at least one --grid"),
    (["--grid", "W=12000:22000:3", "--design", "r.json#x"], "exactly one of --formula, "
     "--beta and --design (got --formula, --design)"),
])
def test_cli_bad_input(tmp_path, capsys, argv, needle):
    code, _, err = cli(capsys, "map", "rotor", "--fs", 35, "--formula", "ab2", "--out",
                       tmp_path / "m", *argv)
    assert code == 2
    assert err.startswith("optdisc: error:") and needle in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()


MARKER_MODEL = '''
import pathlib
from optdisc.models.pendulum import make_plant as _make, PARAMETERS

def make_plant(**kw):
    pathlib.Path(__file__).with_name("factory-called").write_text("x")
    return _make(**kw)
'''


def _sys_unwritable():
    """``/sys``: os.access says root may write there, but sysfs refuses to create entries."""
    probe = Path("/sys/optdisc-map-probe")
    if not Path("/sys").is_dir():
        return False
    try:
        probe.mkdir()
    except OSError:
        return True
    probe.rmdir()
    return False


def test_out_checked_before_any_work(tmp_path, capsys):
    model = tmp_path / "marker.py"
    model.write_text(MARKER_MODEL, encoding="utf-8")
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("x")
    grid = "m=1:2:3"
    for out, reason in ((a_file, "it is a file, not a folder"),
                        (a_file / "sub", "is a file, not a folder")):
        code, _, err = cli(capsys, "map", model, "--fs", 30, "--grid", grid, "--formula",
                           "ab2", "--out", out)
        assert code == 2 and f"cannot write to --out {str(out)!r}" in err and reason in err
        assert not (tmp_path / "factory-called").exists()  # the model was never built
    if _sys_unwritable():
        code, _, err = cli(capsys, "map", model, "--fs", 30, "--grid", grid, "--formula",
                           "ab2", "--out", "/sys/optdisc-map")
        assert code == 2 and "cannot write to --out" in err
        assert not (tmp_path / "factory-called").exists()


def test_cli_map_from_a_design_marks_it(tmp_path, capsys):
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    study = parse_study('name = "mini"\n[model]\nref = "rotor"\n[design]\nrates = [30]\n'
                        'formulas = ["two-step"]\nsolvers = ["ipopt-reduced"]\n')
    res = run_study(study, tmp_path / "b", progress="none", plots=False)
    rec = res.record("fs30-two-step-ipopt-reduced")
    ref = f"{tmp_path / 'b' / 'results.json'}#{rec.id}"
    code, text, err = cli(capsys, "map", "rotor", "--grid", "W=12000:22000:3", "--design",
                          ref, "--out", tmp_path / "m", "--json")
    assert code == 0, err
    data = json.loads(text)
    assert data["fs"] == 30.0 and data["beta"] == rec.result["beta"]
    assert data["design_points"] == [{"W": 16400.0}]
    mid = data["points"][1]
    assert mid["parameters"] == {"W": 17000.0}
    at_design = [p for p in data["points"] if p["status"] == "ok"]
    assert at_design, data["counts"]
    # the design's own point: J as the design reported it
    code, text, err = cli(capsys, "map", "rotor", "--grid", "W=16400:16400:1", "--design",
                          ref, "--out", tmp_path / "m1", "--json")
    assert json.loads(text)["points"][0]["J"] == pytest.approx(rec.result["J"], rel=1e-9)
    code, _, err = cli(capsys, "map", "rotor", "--fs", 35, "--grid", "W=1:2:2", "--design",
                       ref, "--out", tmp_path / "m2")
    assert code == 2 and "--fs 35 contradicts the design" in err
    code, _, err = cli(capsys, "map", "rotor", "--alpha", 0.5, "--grid", "W=1:2:2",
                       "--design", ref, "--out", tmp_path / "m2")
    assert code == 2 and "environment options contradict the design" in err


def test_cli_map_grids_over_a_parameter_the_design_set(tmp_path, capsys):
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    study = parse_study('name = "heavy"\n[model]\nref = "rotor"\nparameters = { W = 20000.0 }\n'
                        '[design]\nrates = [35]\nformulas = ["two-step"]\n'
                        'solvers = ["ipopt-reduced"]\n')
    res = run_study(study, tmp_path / "b", progress="none", plots=False)
    rec = res.record("fs35-two-step-ipopt-reduced")
    ref = f"{tmp_path / 'b' / 'results.json'}#{rec.id}"
    code, text, err = cli(capsys, "map", "rotor", "--grid", "W=12000:20000:3", "--design",
                          ref, "--out", tmp_path / "m", "--json")
    assert code == 0, err
    data = json.loads(text)
    assert data["design_points"] == [{"W": 20000.0}]  # the design's weight, marked
    assert data["points"][-1]["J"] == pytest.approx(rec.result["J"], rel=1e-9)
    # --set of the gridded parameter is still refused
    code, _, err = cli(capsys, "map", "rotor", "--grid", "W=12000:20000:3", "--design", ref,
                       "--set", "W=15000", "--out", tmp_path / "m2")
    assert code == 2 and "'W' is both a grid axis and set to" in err


@pytest.mark.parametrize("shape", [(12, 9), (80, 80), (40, 1)])
def test_plot_fidelity_map_writes_a_png(tmp_path, shape):
    # small grids hatch cell by cell, large ones (> 2000 unstable cells) as regions; a
    # single-valued second axis is drawn as a line plot
    from optdisc.analysis.plotting import plot_fidelity_map

    path = plot_fidelity_map(synthetic_map(*shape), tmp_path / "map.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_environment_error_is_raised_once_not_per_point(tmp_path, capsys):
    code, _, err = cli(capsys, "map", "rotor", "--fs", 30, "--grid", "W=12000:22000:3",
                       "--formula", "ab2", "--prefilter-cutoff-hz", "1e12", "--out",
                       tmp_path / "m")
    assert code == 2 and "the prefilter has a mode" in err
    assert not (tmp_path / "m").exists()
