"""CasADi plants through their own Model Exchange FMU and back: the rotor and the Aerosonde
exported by optdisc's ME exporter (with directional derivatives) and loaded as FMU plants give
the CasADi models' trim, linearization, J and design; with directional derivatives switched
off (central differences) J agrees to 1e-6 and its reported error from the linearization is
honest. Also the guard on that error, on linearizations given by hand: relative to J (scaling
the outputs does not change the verdict) and refusing a rough one.

Each FMU is built once (session fixtures). The designs are redone on the FMU plant (each takes
a fraction of a second: the design works on A, B, C, D, the FMU is called only to trim and
linearize); the full-matrix design is IPOPT's from its default start, the same call for both
plants. Without FMPy or a C compiler the FMU tests are skipped; the guard tests run anyway.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from optdisc.design import design
from optdisc.errors import NumericalAccuracyError
from optdisc.families.registry import family_for, get_formula
from optdisc.fidelity import LINEARIZATION_RTOL, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

CC = shutil.which("cc") or shutil.which("gcc")

#: model -> formula -> frame rate (Hz): AB2 where it is stable, the designed two-step family
#: (the rotor at 30 Hz) and the full one-step family (``--steps 1 --structure full``; the
#: rotor at 35 Hz, the rate docs/multistep.md rates it at)
RATES = {
    "rotor": {"ab2": 35.0, "two-step": 30.0, "full": 35.0},
    "aerosonde": {"ab2": 20.0, "two-step": 20.0, "full": 20.0},
}

# tolerances of the round trip: trim and A, B, C, D relative to their largest entry
# (at least 1), J relative, beta absolute
TRIM_TOL, LIN_TOL, J_TOL, BETA_TOL, J_DIFF_TOL = 1e-12, 1e-10, 1e-9, 1e-7, 1e-6


def _family(which: str):
    return family_for(2, 1, "diagonal") if which != "full" else family_for(1, 0, "full")


@pytest.fixture(scope="session")
def roundtrip(tmp_path_factory):
    """model -> (CasADi plant, FMU plant with directional derivatives, FMU plant by central
    differences, FMU path)."""
    pytest.importorskip("fmpy")
    if CC is None:
        pytest.skip("no system C compiler (cc/gcc) on PATH")
    from fmpy.validation import validate_fmu

    from optdisc.export.fmu_me import build_me_fmu
    from optdisc.model.fmi import FmuSelection, load_fmu_plant

    folder = tmp_path_factory.mktemp("roundtrip")
    out = {}
    for name in RATES:
        plant = load_plant(name)
        path = folder / f"{name}.fmu"
        build_me_fmu(plant, path)
        assert validate_fmu(str(path)) == []
        out[name] = (plant, load_fmu_plant(path),
                     load_fmu_plant(path, selection=FmuSelection(jacobian="differences")), path)
    return out


@pytest.fixture(scope="session")
def formulas(roundtrip):
    """model -> formula -> (CasADi problem, beta, CasADi fidelity): AB2's coefficients and the
    CasADi plant's default designs."""
    out = {}
    for name, (plant, *_rest) in roundtrip.items():
        out[name] = {}
        for which, fs in RATES[name].items():
            problem = make_problem(plant, fs, _family(which))
            if which == "ab2":
                beta = get_formula("ab2").beta_vector(problem.n)
            else:
                res = design(problem)
                assert res.converged, res.message
                beta = res.beta
            out[name][which] = (problem, beta, evaluate(problem, beta))
    return out


@pytest.mark.parametrize("name", list(RATES))
def test_trim_and_linearization_match(roundtrip, name):
    """The FMU's trim to 1e-12 and its A, B, C, D (directional derivatives) to 1e-10 of the
    CasADi model's."""
    plant, fmu, _, _ = roundtrip[name]
    ref, got = plant.trim(), fmu.trim()
    for key in ("x0", "u0", "y0"):
        a, b = getattr(ref, key), getattr(got, key)
        assert np.max(np.abs(a - b), initial=0.0) <= TRIM_TOL * max(1.0, np.max(np.abs(a))), key
    lin0, lin = plant.linearize(), fmu.linearize()
    assert lin.method == "directional derivatives" and lin.displaced is None
    for key in "ABCD":
        a, b = getattr(lin0, key), getattr(lin, key)
        scale = max(1.0, float(np.max(np.abs(a), initial=0.0)))
        assert np.max(np.abs(a - b), initial=0.0) <= LIN_TOL * scale, key


@pytest.mark.parametrize("name", list(RATES))
def test_j_and_designs_match(roundtrip, formulas, name):
    """J of AB2, of the designed two-step and of the full one-step formula to 1e-9 on the FMU
    plant (no error from the linearization reported: its Jacobians are exact), and the FMU
    plant's own default designs equal the CasADi model's to 1e-7 in beta."""
    fmu = roundtrip[name][1]
    for which, (problem, beta, fid0) in formulas[name].items():
        fmu_problem = make_problem(fmu, problem.fs, problem.family)
        fid = evaluate(fmu_problem, beta)
        assert abs(fid.J - fid0.J) <= J_TOL * fid0.J, which
        assert fid.J_linearization_error is None
        if which != "ab2":
            res = design(fmu_problem)
            assert res.converged, res.message
            np.testing.assert_allclose(res.beta, beta, rtol=0, atol=BETA_TOL, err_msg=which)


@pytest.mark.parametrize("name", list(RATES))
def test_central_differences_j_and_honest_estimate(roundtrip, formulas, name):
    """With directional derivatives off, the linearization says so, J is within 1e-6 of the
    CasADi model's, and J's reported error from the linearization is above the true
    difference and far inside the guard's limit."""
    fmu = roundtrip[name][2]
    lin = fmu.linearize()
    assert lin.method == "central differences" and lin.displaced is not None
    for which, (problem, beta, fid0) in formulas[name].items():
        fid = evaluate(make_problem(fmu, problem.fs, problem.family), beta)
        true = abs(fid.J - fid0.J)
        assert true <= J_DIFF_TOL * fid0.J, which
        assert fid.J_linearization_error is not None
        assert true <= fid.J_linearization_error < 1e-2 * LINEARIZATION_RTOL * fid.J, which


def _cli_json(*argv) -> dict:
    from optdisc.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([str(a) for a in argv]) == 0
    return json.loads(buf.getvalue())


def test_cli_reports_the_estimate_and_reads_its_design_back(roundtrip, formulas, tmp_path,
                                                            capsys):
    """``design`` and ``evaluate`` of the rotor's FMU with ``--fmu-jacobian differences``
    report the method and J's error from the linearization in --json and beside J in text;
    the written design is read back by ``evaluate --design``."""
    from optdisc.cli import main

    path = roundtrip["rotor"][3]
    fs = RATES["rotor"]["two-step"]
    doc = _cli_json("design", path, "--fmu-jacobian", "differences", "--fs", fs, "--json")
    assert doc["jacobian_method"] == "central differences"
    assert 0 < doc["J_linearization_error"] < LINEARIZATION_RTOL * doc["J"]
    saved = tmp_path / "D.json"
    saved.write_text(json.dumps(doc))
    back = _cli_json("evaluate", path, "--fmu-jacobian", "differences", "--design", saved,
                     "--json")
    assert back["J"] == pytest.approx(doc["J"], rel=1e-12)
    assert back["J_linearization_error"] == pytest.approx(doc["J_linearization_error"],
                                                          rel=1e-9)
    exact = _cli_json("evaluate", path, "--design", saved, "--json")
    assert exact["jacobian_method"] == "directional derivatives"
    assert exact["J_linearization_error"] is None
    capsys.readouterr()
    assert main(["evaluate", str(path), "--fmu-jacobian", "differences", "--design",
                 str(saved)]) == 0
    text = capsys.readouterr().out
    assert "A, B, C, D by central differences" in text
    assert [ln for ln in text.splitlines() if ln.startswith("J ")
            and "from the linearization" in ln]


# -- the guard, on linearizations given by hand -------------------------------------------

def _moved(lin, rel: float, out_scale: float = 1.0):
    """``lin`` as if by central differences whose entries each carry an error ``rel`` of the
    matrix's largest entry (alternating in sign), with outputs scaled by ``out_scale``."""
    mats = [lin.A, lin.B, out_scale * lin.C, out_scale * lin.D]
    moved = []
    for M in mats:
        signs = np.where(np.arange(M.size).reshape(M.shape) % 2 == 0, 1.0, -1.0)
        moved.append(M + rel * float(np.max(np.abs(M), initial=0.0)) * signs)
    return replace(lin, C=mats[2], D=mats[3], method="central differences",
                   error_estimate=rel * max(float(np.max(np.abs(M))) for M in mats),
                   displaced=tuple(moved))


def test_guard_is_relative_to_j():
    """Scaling the outputs by 1e4 scales J and its error from the linearization alike: the
    relative error (and so the verdict) is the same to 1e-6 of itself."""
    lin = load_plant("rotor").linearize()
    beta = get_formula("ab2").beta_vector(lin.A.shape[0])
    rel = []
    for scale in (1.0, 1e4):
        fid = evaluate(make_problem(_moved(lin, 1e-12, scale), 35.0, 2), beta)
        assert fid.J_linearization_error > 0
        rel.append(fid.J_linearization_error / fid.J)
    assert rel[1] == pytest.approx(rel[0], rel=1e-6)


@pytest.mark.parametrize("scale", [1.0, 1e4])
def test_guard_refuses_a_rough_linearization(scale):
    """Entries off by 1e-8 of their matrix's largest entry move J by more than
    LINEARIZATION_RTOL of it: a NumericalAccuracyError naming the linearization, at any output
    scale."""
    lin = load_plant("rotor").linearize()
    beta = get_formula("ab2").beta_vector(lin.A.shape[0])
    with pytest.raises(NumericalAccuracyError, match="linearization by central differences"):
        evaluate(make_problem(_moved(lin, 1e-8, scale), 35.0, 2), beta)
