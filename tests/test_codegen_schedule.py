"""Generated C with scheduled coefficients: the table and its interpolation in C, checked
against Python stepping with :meth:`optdisc.envelope.Schedule.beta_at`."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from optdisc.envelope import design_schedule
from optdisc.errors import UnstableDesignError
from optdisc.export.codegen import generate_scheduled_c
from optdisc.families.registry import step_function
from optdisc.model.loading import load_plant

CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")

FRAMES = 600
STEP_FRAME = 50

DRIVER = r"""
#include <stdio.h>
#include "{pre}_frame.h"
/* Frame k: sigma_k = S0 + DS k (sweeps below, across and above the knots), input u0 + delta
 * from frame STEP. Prints x_k+1, y_k and the interpolated beta, 17 significant digits. */
int main(void) {{
    static const double delta[{P}_FRAME_NU] = {delta};
    {pre}_frame_state s;
    double u[{P}_FRAME_NU], y[{P}_FRAME_NY], beta[{P}_FRAME_NBETA], sigma;
    int k, i;
    if ({pre}_frame_init(&s)) return 1;
    for (k = 0; k < {frames}; ++k) {{
        sigma = {s0!r} + {ds!r} * k;
        for (i = 0; i < {P}_FRAME_NU; ++i)
            u[i] = {pre}_frame_u0[i] + (k >= {step} ? delta[i] : 0.0);
        if ({pre}_frame_step_scheduled(&s, sigma, u, y)) return 2;
        {pre}_frame_schedule_beta(sigma, beta);
        for (i = 0; i < {P}_FRAME_NX; ++i) printf("%.17g ", s.x[i]);
        for (i = 0; i < {P}_FRAME_NY; ++i) printf("%.17g ", y[i]);
        for (i = 0; i < {P}_FRAME_NBETA; ++i) printf("%.17g ", beta[i]);
        printf("\n");
    }}
    return 0;
}}
"""

S0, DS = 10000.0, 24.0  # sigma from 10,000 to 24,376 lb: clamped, both segments, clamped


@pytest.fixture(scope="module")
def schedule():
    return design_schedule("rotor", "W", [12000.0, 16400.0, 22000.0], 30.0)


def _c_against_python(tmp_path, gen, plant, schedule):
    """Compile ``gen`` with the sweep driver and compare it frame by frame with Python
    stepping (``Schedule.beta_at``); returns the Python rows ``[x_k+1, y_k, beta]``."""
    pre, P = gen.prefix, gen.prefix.upper()
    delta = [np.deg2rad(3.0)]
    (tmp_path / "driver.c").write_text(DRIVER.format(
        pre=pre, P=P, frames=FRAMES, step=STEP_FRAME, s0=S0, ds=DS,
        delta="{" + ", ".join(repr(float(d)) for d in delta) + "}"))
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-c", str(gen.source),
                          "-o", str(tmp_path / "frame.o")], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr.strip() == "", res.stderr
    exe = tmp_path / "driver"
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-I", str(gen.source.parent),
                          str(tmp_path / "driver.c"), str(tmp_path / "frame.o"), "-lm", "-o",
                          str(exe)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout
    c_rows = np.array([[float(v) for v in ln.split()] for ln in out.splitlines()])

    op = plant.trim()
    step = step_function(2, plant.n)
    x, xdot_prev = op.x0.copy(), plant.rhs(op.x0, op.u0)
    rows = []
    for k in range(FRAMES):
        sigma = S0 + DS * k
        beta = schedule.beta_at(sigma)
        u = op.u0 + (np.asarray(delta) if k >= STEP_FRAME else 0.0)
        y = plant.output(x, u)
        xdot = plant.rhs_function(x, u).full().ravel()
        x = step(x, xdot, xdot_prev, beta, 1.0 / 30.0).full().ravel()
        xdot_prev = xdot
        rows.append(np.concatenate([x, y, beta]))
    py_rows = np.array(rows)
    assert c_rows.shape == py_rows.shape
    # relative to each column's largest magnitude; rounding-level bound as in test_codegen
    # (the same double operations on both sides, up to compiler contraction)
    scale = np.max(np.abs(py_rows), axis=0)
    err = np.max(np.abs(c_rows - py_rows), axis=0) / scale
    assert np.all(err <= 1e-12), err
    # below the first knot and above the last (sigma from 10,000 to 24,376 lb) the C table
    # holds the end knots' designs exactly: the documented out-of-range behaviour
    c_betas = c_rows[:, plant.n + plant.p:]
    sig = S0 + DS * np.arange(FRAMES)
    below, above = sig <= schedule.knots[0], sig >= schedule.knots[-1]
    assert below.sum() > 10 and above.sum() > 10
    np.testing.assert_array_equal(c_betas[below], np.tile(schedule.betas[0], (below.sum(), 1)))
    np.testing.assert_array_equal(c_betas[above], np.tile(schedule.betas[-1], (above.sum(), 1)))
    return py_rows


@needs_cc
def test_scheduled_c_frame_matches_python(tmp_path, schedule):
    plant = load_plant("rotor")
    gen = generate_scheduled_c(plant, schedule, tmp_path / "gen")
    pre, P = gen.prefix, gen.prefix.upper()
    py_rows = _c_against_python(tmp_path, gen, plant, schedule)
    # the coefficients did move with sigma, and sit at the knots' designs at the ends
    betas = py_rows[:, plant.n + plant.p:]
    np.testing.assert_array_equal(betas[0], schedule.betas[0])
    np.testing.assert_array_equal(betas[-1], schedule.betas[-1])
    assert np.ptp(betas, axis=0).max() > 1e-3
    # a scheduled frame differs from the fixed one (the schedule is really in the loop)
    assert np.ptp(py_rows[:, :plant.n], axis=0).max() > 1e-6
    header = gen.header.read_text()
    assert f"{pre}_frame_step_scheduled" in header and f"{P}_FRAME_SCHEDULE_KNOTS 3" in header


def test_schedule_round_trips_through_the_serializer(schedule):
    """``Schedule.as_dict`` -> ``serialize.dumps`` -> ``json.loads`` -> ``from_dict`` gives
    the same schedule to the last bit (an unstable midpoint's J is null and comes back
    None)."""
    import json
    from dataclasses import replace

    from optdisc.envelope import Schedule
    from optdisc.serialize import dumps

    back = Schedule.from_dict(json.loads(dumps(schedule.as_dict())))
    for name in ("knots", "betas", "knot_J"):
        np.testing.assert_array_equal(getattr(back, name), getattr(schedule, name))
    assert (back.variable, back.parameter_names, back.fs, back.steps, back.family) == (
        schedule.variable, schedule.parameter_names, schedule.fs, schedule.steps, "two-step")
    assert [c.as_dict() for c in back.midpoints] == [c.as_dict() for c in schedule.midpoints]
    unstable = replace(schedule, midpoints=(replace(schedule.midpoints[0], J=None,
                                                    stable=False),))
    again = Schedule.from_dict(json.loads(dumps(unstable.as_dict())))
    assert again.midpoints[0].J is None and not again.stable


@needs_cc
def test_cli_codegen_schedule_compiles_and_matches_python(tmp_path, capsys):
    """``optdisc codegen rotor --schedule`` designs the schedule and writes the C; the saved
    ``optdisc design --schedule --json`` given as ``--design`` writes the same files."""
    import json

    from optdisc.cli import main
    from optdisc.envelope import Schedule

    argv = ["--fs", "30", "--out"]
    assert main(["codegen", "rotor", "--schedule", "W=12000,16400,22000", *argv,
                 str(tmp_path / "a"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    sched = Schedule.from_dict(out["schedule"])
    assert out["sigma0"] == 16400.0 and out["beta"] == sched.beta_at(16400.0).tolist()
    plant = load_plant("rotor")
    from optdisc.export.codegen import GeneratedCode

    gen = GeneratedCode(**{**{k: out[k] for k in GeneratedCode.__dataclass_fields__},
                           "source": tmp_path / "a" / "rotor_frame.c",
                           "header": tmp_path / "a" / "rotor_frame.h"})
    _c_against_python(tmp_path, gen, plant, sched)

    assert main(["design", "rotor", "--schedule", "W=12000,16400,22000", "--fs", "30",
                 "--json"]) == 0
    saved = tmp_path / "schedule.json"
    saved.write_text(capsys.readouterr().out)
    assert main(["codegen", "rotor", "--design", str(saved), "--out", str(tmp_path / "b")]) == 0
    text = capsys.readouterr().out
    assert "held at the end knots outside them" in text
    for name in ("rotor_frame.c", "rotor_frame.h"):
        assert (tmp_path / "a" / name).read_text() == (tmp_path / "b" / name).read_text()


def test_cli_codegen_schedule_outside_the_model_value(tmp_path, capsys):
    """The model's own W = 16400 lb lies below knots 17000, 22000: ``frame_step`` keeps the
    first knot's design (the table is held outside its range), and the text says so."""
    import json

    from optdisc.cli import main

    assert main(["codegen", "rotor", "--fs", "30", "--schedule", "W=17000,22000", "--out",
                 str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["beta"] == out["schedule"]["betas"][0]
    assert main(["codegen", "rotor", "--fs", "30", "--schedule", "W=17000,22000", "--out",
                 str(tmp_path)]) == 0
    assert "W = 16400 (outside the knots: the end knot's)" in capsys.readouterr().out


def test_cli_codegen_schedule_bad_input(tmp_path, capsys):
    """Refused with exit 2, a message naming the value and no traceback, before anything is
    designed or written."""
    import json

    from optdisc.cli import main

    not_schedule = tmp_path / "beta.json"
    not_schedule.write_text(json.dumps({"beta": [1.5, 1.5, 1.5, 1.5]}))
    decreasing = tmp_path / "bad.json"
    decreasing.write_text(json.dumps({"model": "rotor", "variable": "W", "knots": [2.0, 1.0],
                                      "betas": [[1.5] * 4, [1.5] * 4], "fs": 30.0, "steps": 2,
                                      "parameter_names": ["a", "b", "c", "d"]}))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"model": "pendulum", "variable": "W", "knots": [1.0, 2.0],
                                 "betas": [[1.5] * 4, [1.5] * 4], "fs": 30.0, "steps": 2,
                                 "parameter_names": ["a", "b", "c", "d"]}))
    out = tmp_path / "c"
    for argv, msg in [
        (["--fs", "30", "--schedule", "Wt=12000,22000"], "did you mean 'W'"),
        (["--fs", "30", "--schedule", "W=22000,12000"], "strictly increasing"),
        (["--fs", "30", "--schedule", "W=12000,12000"], "strictly increasing"),
        (["--fs", "30", "--schedule", "W=12000"], "at least two knots"),
        (["--fs", "30", "--schedule", "W=12000,inf"], "not finite"),
        (["--schedule", "W=12000,22000"], "--fs is required"),
        (["--fs", "30", "--schedule", "W=12000,22000", "--set", "W=1"], "both"),
        (["--design", str(not_schedule)], "neither RESULTS.json#ID"),
        (["--design", str(decreasing)], "increasing"),
        (["--design", str(other)], "made for model 'pendulum'"),
        (["--design", str(tmp_path / "missing.json")], "does not exist"),
        (["--fs", "30", "--formula", "ab2", "--solver", "paper"], "--schedule"),
    ]:
        assert main(["codegen", "rotor", *argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)
        assert not out.exists(), argv


def test_unstable_schedule_refused(tmp_path, schedule):
    from dataclasses import replace

    bad = replace(schedule, midpoints=(replace(schedule.midpoints[0], stable=False,
                                               spectral_radius=1.2),))
    with pytest.raises(UnstableDesignError, match="W = 14200"):
        generate_scheduled_c(load_plant("rotor"), bad, tmp_path)
