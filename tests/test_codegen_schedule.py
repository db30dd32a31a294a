"""Generated C with scheduled coefficients: the table and its interpolation in C, checked
against Python stepping with :meth:`optdisc.envelope.Schedule.beta_at`."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from optdisc.codegen import generate_scheduled_c
from optdisc.envelope import design_schedule
from optdisc.errors import UnstableDesignError
from optdisc.formulas import step_function
from optdisc.loading import load_plant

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


@needs_cc
def test_scheduled_c_frame_matches_python(tmp_path, schedule):
    plant = load_plant("rotor")
    gen = generate_scheduled_c(plant, schedule, tmp_path / "gen")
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
    # the coefficients did move with sigma, and sit at the knots' designs at the ends
    betas = py_rows[:, plant.n + plant.p:]
    np.testing.assert_array_equal(betas[0], schedule.betas[0])
    np.testing.assert_array_equal(betas[-1], schedule.betas[-1])
    assert np.ptp(betas, axis=0).max() > 1e-3
    # a scheduled frame differs from the fixed one (the schedule is really in the loop)
    assert np.ptp(py_rows[:, :plant.n], axis=0).max() > 1e-6
    header = gen.header.read_text()
    assert f"{pre}_frame_step_scheduled" in header and f"{P}_FRAME_SCHEDULE_KNOTS 3" in header


def test_unstable_schedule_refused(tmp_path, schedule):
    from dataclasses import replace

    bad = replace(schedule, midpoints=(replace(schedule.midpoints[0], stable=False,
                                               spectral_radius=1.2),))
    with pytest.raises(UnstableDesignError, match="W = 14200"):
        generate_scheduled_c(load_plant("rotor"), bad, tmp_path)
