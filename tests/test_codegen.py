"""Generated C frame: compiles warning-free, matches the Python stepping, refuses unstable
designs, and the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.errors import UnstableDesignError
from optdisc.export.codegen import c_identifier, generate_c
from optdisc.families.registry import get_formula, step_function
from optdisc.model.loading import load_plant

CC = shutil.which("cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")

FRAMES = 1000
STEP_FRAME = 50  # the input steps at this frame

DRIVER = r"""
#include <stdio.h>
#include "{pre}_frame.h"
/* Runs FRAMES frames from the trim point; from frame STEP the input is u0 + delta.
 * Prints x_k (after each frame) and y_k, one frame per line, with 17 significant digits. */
int main(void) {{
    static const double delta[{P}_FRAME_NU] = {delta};
    {pre}_frame_state s;
    double u[{P}_FRAME_NU], y[{P}_FRAME_NY];
    int k, i;
    if ({pre}_frame_init(&s)) return 1;
    for (k = 0; k < {frames}; ++k) {{
        for (i = 0; i < {P}_FRAME_NU; ++i)
            u[i] = {pre}_frame_u0[i] + (k >= {step} ? delta[i] : 0.0);
        if ({pre}_frame_step(&s, u, y)) return 2;
        for (i = 0; i < {P}_FRAME_NX; ++i) printf("%.17g ", s.x[i]);
        for (i = 0; i < {P}_FRAME_NY; ++i) printf("%.17g ", y[i]);
        printf("\n");
    }}
    return 0;
}}
"""


def python_frames(plant, fs, beta, steps, delta):
    """The reference: plant.rhs_function + optdisc.families.registry.step_function, frame by
    frame."""
    op = plant.trim()
    step = step_function(steps, plant.n)
    x = op.x0.copy()
    xdot_prev = plant.rhs(op.x0, op.u0)
    rows = []
    for k in range(FRAMES):
        u = op.u0 + (delta if k >= STEP_FRAME else 0.0)
        y = plant.output(x, u)
        xdot = plant.rhs_function(x, u).full().ravel()
        x = step(x, xdot, xdot_prev, beta, 1.0 / fs).full().ravel()
        xdot_prev = xdot
        rows.append(np.concatenate([x, y]))
    return np.array(rows)


def compile_and_run(tmp_path, gen, delta):
    P = gen.prefix.upper()
    driver = DRIVER.format(pre=gen.prefix, P=P, frames=FRAMES, step=STEP_FRAME,
                           delta="{" + ", ".join(repr(float(d)) for d in delta) + "}")
    (tmp_path / "driver.c").write_text(driver)
    # the generated source alone must compile without any warning under -Wall
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-c", str(gen.source), "-o",
                          str(tmp_path / "frame.o")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "", f"compiler warnings:\n{res.stderr}"
    exe = tmp_path / "driver"
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-I", str(gen.source.parent),
                          str(tmp_path / "driver.c"), str(tmp_path / "frame.o"), "-lm", "-o",
                          str(exe)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    return np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])


# (model, fs, formula name or per-state beta, steps, input step), each stable: the rotor with
# AB2 at 35 Hz (rho 0.9997) and the paper's 3-degree pitch step; the two-input two-mass drive
# (a 1000 rad/s pole: AB2 needs kHz rates) at 3 kHz; the nonlinear pendulum with unequal
# per-state coefficients; the spring-mass with the one-step Euler formula.
CASES = [
    ("rotor", 35.0, "ab2", 2, [np.deg2rad(3.0)]),
    ("two_mass", 3000.0, "ab2", 2, [0.5, 0.2]),
    ("pendulum", 100.0, [1.4, 1.2], 2, [0.05]),
    ("spring_mass", 100.0, "euler", 1, [0.1]),
]


@needs_cc
@pytest.mark.parametrize("model,fs,formula,steps,delta", CASES, ids=[c[0] for c in CASES])
def test_c_frame_matches_python(tmp_path, model, fs, formula, steps, delta):
    plant = load_plant(model)
    beta = (get_formula(formula).beta_vector(plant.n) if isinstance(formula, str)
            else np.asarray(formula, dtype=float))
    gen = generate_c(plant, fs, beta, steps, tmp_path / "gen", formula=str(formula))
    c_rows = compile_and_run(tmp_path, gen, np.asarray(delta))
    py_rows = python_frames(plant, fs, beta, steps, np.asarray(delta))
    assert c_rows.shape == py_rows.shape == (FRAMES, plant.n + plant.p)
    # Relative to each column's largest magnitude. Both sides do the same double arithmetic
    # (CasADi's virtual machine against CasADi's C); on this machine they agree to the bit, but
    # a compiler may reorder or fuse (FMA) operations, so the bound is rounding-level: 1e-12
    # after 1000 frames of a stable recursion. A wrong coefficient, history or input timing
    # shows at >= 1e-7 here (perturbing beta by 1e-6 relative moves the result by 2e-7..5e-6).
    scale = np.max(np.abs(py_rows), axis=0)
    scale[scale == 0] = 1.0
    err = np.max(np.abs(c_rows - py_rows), axis=0) / scale
    assert np.all(err <= 1e-12), err
    # and the step did something (the comparison is not of constants)
    assert np.ptp(py_rows[:, :plant.n], axis=0).max() > 1e-6


def test_unstable_design_refused_naming_spectral_radius(tmp_path):
    plant = load_plant("rotor")
    with pytest.raises(UnstableDesignError, match=r"spectral radius 1\.02"):
        generate_c(plant, 30.0, get_formula("ab2").beta_vector(4), 2, tmp_path)
    assert not list(tmp_path.iterdir())  # nothing written


def test_cli_codegen_refuses_unstable(tmp_path, capsys):
    rc = main(["codegen", "rotor", "--fs", "30", "--formula", "ab2", "--out", str(tmp_path)])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("optdisc: error:") and "spectral radius 1.02" in err


@needs_cc
def test_cli_codegen_json_and_compiles(tmp_path, capsys):
    rc = main(["codegen", "rotor", "--fs", "35", "--formula", "ab2", "--out", str(tmp_path),
               "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["beta"] == [1.5] * 4 and out["steps"] == 2 and out["fs"] == 35.0
    assert out["spectral_radius"] < 1
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-c", out["source"], "-o",
                          str(tmp_path / "x.o")], capture_output=True, text=True)
    assert res.returncode == 0 and res.stderr == "", res.stderr
    header = (tmp_path / "rotor_frame.h").read_text()
    for text in ("beta_dot", "theta", "fs = 35 Hz", "rotor_frame_init", "rotor_frame_step"):
        assert text in header


def test_c_identifier():
    assert c_identifier("two-mass") == "two_mass"
    assert c_identifier("3dof") == "m_3dof"


def test_cli_codegen_from_study_design(tmp_path, capsys):
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    study = parse_study('name = "mini"\n[model]\nref = "rotor"\n[design]\nrates = [35]\n'
                        'formulas = ["two-step"]\nsolvers = ["ipopt-reduced"]\n')
    res = run_study(study, tmp_path / "b", progress="none", plots=False)
    rec = res.record("fs35-two-step-ipopt-reduced")
    ref = f"{tmp_path / 'b' / 'results.json'}#{rec.id}"
    rc = main(["codegen", "rotor", "--design", ref, "--out", str(tmp_path / "c"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["beta"] == rec.result["beta"] and out["fs"] == 35.0 and out["steps"] == 2
    assert rec.id in (tmp_path / "c" / "rotor_frame.h").read_text()
    # a contradicting --fs, and an id that is not in the bundle, are refused by name
    assert main(["codegen", "rotor", "--design", ref, "--fs", "30", "--out",
                 str(tmp_path / "d")]) == 2
    assert "--fs 30 contradicts the design" in capsys.readouterr().err
    assert main(["codegen", "pendulum", "--design", ref, "--out", str(tmp_path / "d")]) == 2
    assert "was made for model 'rotor', not 'pendulum'" in capsys.readouterr().err
    assert main(["codegen", "rotor", "--design", ref + "x", "--out", str(tmp_path / "d")]) == 2
    assert "no task 'fs35-two-step-ipopt-reducedx'; ok tasks: fs35-two-step-ipopt-reduced" in \
        capsys.readouterr().err
