"""One result contract: the JSON every command writes is read back by every command that
reads a design (``--design FILE``, ``--coefficients``).

The documents of ``optdisc design`` (rotor two-step at 30 Hz, the full one-step family),
``design --envelope``, ``design --schedule``, ``compare`` and a study task are fed back into
``evaluate`` (and ``simulate`` and ``codegen``), which must reproduce the recorded J to 1e-12
relative: the same coefficients, model parameters, frame rate, environment and family. Every
document carries ``schema_version``, ``kind``, the model, its parameters and the family, and
the fidelity record under the same keys wherever a result has one."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.design import DEFAULT_SOLVER
from optdisc.fidelity import FIDELITY_KEYS
from optdisc.study.bundle import SCHEMA_VERSION

#: Relative agreement of J read back against J recorded (the same computation on the same
#: numbers; the coefficients pass through JSON's shortest round-tripping repr).
J_RTOL = 1e-12

#: The knots of the envelope and schedule cases (two points keep them fast).
KNOTS = "12000,22000"


def _cli(*argv) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    assert code == 0, (argv, err.getvalue())
    return code, out.getvalue()


def _json(*argv) -> dict:
    return json.loads(_cli(*argv, "--json")[1])


def _save(folder, name, doc) -> str:
    path = folder / name
    path.write_text(json.dumps(doc))
    return str(path)


@pytest.fixture(scope="module")
def docs(tmp_path_factory):
    """The documents of each command, saved as files."""
    folder = tmp_path_factory.mktemp("roundtrip")
    out = {}
    out["design"] = _json("design", "rotor", "--fs", "30")
    out["full"] = _json("design", "rotor", "--fs", "30", "--steps", "1", "--structure", "full",
                        "--starts", "0")
    out["envelope"] = _json("design", "rotor", "--fs", "30", "--envelope", f"W={KNOTS}")
    out["schedule"] = _json("design", "rotor", "--fs", "30", "--schedule", f"W={KNOTS}")
    out["compare"] = _json("compare", "rotor", "--fs", "30", "--solvers", "newton,ipopt-reduced")
    files = {k: _save(folder, f"{k}.json", v) for k, v in out.items()}
    return out, files, folder


@pytest.mark.parametrize("kind", ["design", "full", "envelope", "schedule", "compare"])
def test_every_document_names_its_schema_model_and_family(docs, kind):
    doc = docs[0][kind]
    assert doc["schema_version"] == SCHEMA_VERSION
    assert doc["model"] == "rotor" and isinstance(doc["parameters"], dict)
    assert {"family", "steps", "order", "structure", "environment"} <= set(doc)
    records = {"design": lambda: [doc], "full": lambda: [doc],
               "envelope": lambda: doc["points"],
               "schedule": lambda: doc["knot_points"] + doc["midpoints"],
               "compare": lambda: doc["rows"]}[kind]()
    for rec in records:
        assert set(FIDELITY_KEYS) <= set(rec), (kind, sorted(rec))


@pytest.mark.parametrize("kind, shape", [("design", (2, 4)), ("full", (1, 4, 4)),
                                         ("envelope", (2, 4)), ("schedule", (2, 2, 4))])
def test_coefficients_are_step_weights_in_state_order(docs, kind, shape):
    """``coefficients``: S step-weight lists of n entries (diagonal) or S n x n matrices
    (full); a schedule has one such entry per knot."""
    doc = docs[0][kind]
    B = np.asarray(doc["coefficients"])
    assert B.shape == shape
    if doc["structure"] == "diagonal" and doc["order"] == 1:  # consistent: sum_j B_j = 1
        np.testing.assert_allclose(B.sum(axis=-2), 1.0, rtol=0, atol=1e-15)


def test_structured_outcome_fields(docs):
    d = docs[0]["design"]
    assert d["stop_reason"] == "converged" and d["converged"]
    assert d["start"] and d["phases"][-1]["solver"] == d["solver"]
    assert sum(p["iterations"] for p in d["phases"]) == d["iterations"]
    assert d["on_bounds"] == []
    assert d["message"].startswith(d["phases"][0]["reason"])


@pytest.mark.parametrize("kind", ["design", "full"])
def test_point_design_through_evaluate(docs, kind):
    doc, files, _ = docs
    got = _json("evaluate", "rotor", "--design", files[kind])
    assert got["J"] == pytest.approx(doc[kind]["J"], rel=J_RTOL)
    assert got["coefficients"] == doc[kind]["coefficients"]
    assert got["family"] == doc[kind]["family"] and got["kind"] == "evaluation"
    # the evaluation's own document is a design document too
    again = _json("evaluate", "rotor", "--design",
                  _save(docs[2], f"eval-{kind}.json", got))
    assert again["J"] == got["J"]


def test_point_coefficients_through_an_envelope_evaluation(docs):
    """A point design's coefficients given as ``--coefficients "B0;B1"`` to an envelope
    evaluation: at the design's own point (W = 16400, the model's) the same J."""
    d = docs[0]["design"]
    text = ";".join(",".join(repr(v) for v in row) for row in d["coefficients"])
    got = _json("evaluate", "rotor", "--fs", "30", "--envelope", "W=12000,16400",
                "--coefficients", text)
    assert got["points"][1]["parameters"] == {"W": 16400.0}
    assert got["points"][1]["J"] == pytest.approx(d["J"], rel=J_RTOL)
    assert got["coefficients"] == d["coefficients"]


def test_point_design_through_simulate_and_codegen(docs, tmp_path):
    doc, files, _ = docs
    d = doc["design"]
    sim = _json("simulate", "rotor", "--design", files["design"], "--t-end", "0.2")
    ref = _json("simulate", "rotor", "--fs", "30", "--beta",
                ",".join(repr(b) for b in d["beta"]), "--t-end", "0.2")
    assert sim["error_integral"] == ref["error_integral"]
    gen = _json("codegen", "rotor", "--design", files["design"], "--out", tmp_path / "c")
    assert gen["beta"] == d["beta"] and gen["coefficients"] == d["coefficients"]
    assert gen["fs"] == 30.0 and gen["family"] == d["family"]


def test_envelope_design_through_evaluate(docs):
    doc, files, _ = docs
    env = doc["envelope"]
    got = _json("evaluate", "rotor", "--envelope", f"W={KNOTS}", "--design", files["envelope"])
    for a, b in zip(got["points"], env["points"]):
        assert a["parameters"] == b["parameters"]
        assert a["J"] == pytest.approx(b["J"], rel=J_RTOL)
    assert got["coefficients"] == env["coefficients"]
    # without --envelope: the design's own grid
    own = _json("evaluate", "rotor", "--design", files["envelope"])
    assert own["kind"] == "envelope-evaluation" and own["points"] == got["points"]


def test_schedule_through_evaluate_and_codegen(docs, tmp_path):
    """Each knot's J at its knot: the schedule's coefficients at the model's value of its
    variable (``--set``) or at each point's own (``--envelope``)."""
    doc, files, _ = docs
    sched = doc["schedule"]
    for knot, rec in zip(sched["knots"], sched["knot_points"]):
        got = _json("evaluate", "rotor", "--design", files["schedule"], "--set", f"W={knot}")
        assert got["J"] == pytest.approx(rec["J"], rel=J_RTOL)
    grid = _json("evaluate", "rotor", "--envelope", f"W={KNOTS}", "--design", files["schedule"])
    for a, b in zip(grid["points"], sched["knot_points"]):
        assert a["J"] == pytest.approx(b["J"], rel=J_RTOL)
    gen = _json("codegen", "rotor", "--design", files["schedule"], "--out", tmp_path / "s")
    assert gen["schedule"]["coefficients"] == sched["coefficients"]


def test_comparison_rows_through_evaluate(docs):
    doc, files, _ = docs
    for row in doc["compare"]["rows"]:
        got = _json("evaluate", "rotor", "--design", f"{files['compare']}#{row['solver']}")
        assert got["J"] == pytest.approx(row["J"], rel=J_RTOL)
        assert got["coefficients"] == row["coefficients"]
    code = main(["evaluate", "rotor", "--design", files["compare"]])
    assert code == 2  # two rows: the file alone does not say which


def test_study_task_through_evaluate(docs, tmp_path):
    """A design task of a study bundle, as ``RESULTS.json#ID`` and saved on its own."""
    from optdisc.study.run import run_study
    from optdisc.study.spec import parse_study

    study = parse_study('name = "mini"\n[model]\nref = "rotor"\n[design]\nrates = [30]\n'
                        f'formulas = ["two-step"]\nsolvers = ["{DEFAULT_SOLVER}"]\n')
    run_study(study, tmp_path / "b", progress="none", plots=False)
    data = json.loads((tmp_path / "b" / "results.json").read_text())
    assert data["schema_version"] == SCHEMA_VERSION
    task = next(t for t in data["tasks"] if t["kind"] == "design")
    res = task["result"]
    assert set(FIDELITY_KEYS) <= set(res) and np.asarray(res["coefficients"]).shape == (2, 4)
    assert res["coefficients"] == docs[0]["design"]["coefficients"]  # the same design
    for ref in (f"{tmp_path / 'b' / 'results.json'}#{task['id']}",
                _save(tmp_path, "task.json", task)):
        got = _json("evaluate", "rotor", "--design", ref)
        assert got["J"] == pytest.approx(res["J"], rel=J_RTOL)


def test_fmu_provenance_names_the_step_weights(docs, tmp_path):
    """The FMU's design annotation carries the family and the step weights in the
    ``--coefficients`` grammar: fed back, they give the design's J."""
    import xml.etree.ElementTree as ET
    import zipfile

    doc, files, _ = docs
    d = doc["design"]
    fmu = tmp_path / "r.fmu"
    out = _json("fmu", "rotor", "--design", files["design"], "--out", fmu, "--source-only")
    assert out["coefficients"] == d["coefficients"] and out["schema_version"] == SCHEMA_VERSION
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    (design,) = root.iter("Design")
    assert (design.get("family"), design.get("order")) == (d["family"], str(d["order"]))
    got = _json("evaluate", "rotor", "--fs", design.get("fs"), "--coefficients",
                design.get("coefficients"), "--order", design.get("order"))
    assert got["J"] == pytest.approx(d["J"], rel=J_RTOL)
