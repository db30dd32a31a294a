"""Linear models from files (A, B, C, D as JSON or .npz): the rotor's linearization written to
both gives the rotor's J and design; bad files name the file and the key; commands that need
the nonlinear plant refuse them."""

from __future__ import annotations

import json

import numpy as np
import pytest

import optdisc
from optdisc import load_plant
from optdisc.cli import main
from optdisc.design import design
from optdisc.errors import LinearModelFileError, PlantKindError
from optdisc.model.linear_file import LinearFilePlant

FS = 30.0


@pytest.fixture(scope="module")
def rotor():
    plant = load_plant("rotor")
    return plant, plant.linearize()


def write_files(lin, folder):
    body = {"A": lin.A.tolist(), "B": lin.B.tolist(), "C": lin.C.tolist(), "D": lin.D.tolist(),
            "state_names": list(lin.state_names), "input_names": list(lin.input_names),
            "output_names": list(lin.output_names), "x0": lin.x0.tolist(),
            "u0": lin.u0.tolist(), "state_units": ["rad", "rad/s", "rad", "rad/s"],
            "name": "rotor-linear"}
    (folder / "ss.json").write_text(json.dumps(body))
    np.savez(folder / "ss.npz", A=lin.A, B=lin.B, C=lin.C, D=lin.D,
             state_names=np.array(lin.state_names), input_names=np.array(lin.input_names))
    return folder / "ss.json", folder / "ss.npz"


def test_rotor_linearization_from_json_and_npz(rotor, tmp_path):
    """J of a designed formula to 1e-12 and the same design as the rotor's."""
    plant, lin = rotor
    ref = design(optdisc.make_problem(plant, FS, 2), "ipopt")
    for path in write_files(lin, tmp_path):
        p = load_plant(str(path))
        assert isinstance(p, LinearFilePlant)
        l2 = p.linearize()
        assert l2.method == "exact"
        np.testing.assert_array_equal(l2.A, lin.A)
        assert p.state_names == lin.state_names and p.input_names == lin.input_names
        problem = optdisc.make_problem(p, FS, 2)
        J = optdisc.evaluate(problem, ref.beta).J
        assert abs(J - ref.J) <= 1e-12 * ref.J
        d = design(problem, "ipopt")
        np.testing.assert_allclose(d.beta, ref.beta, rtol=0, atol=1e-9)
    p = load_plant(str(tmp_path / "ss.json"))
    assert p.name == "rotor-linear" and p.units["beta"] == "rad"
    np.testing.assert_array_equal(p.trim().x0, lin.x0)


def test_trim_document_reads_as_a_linear_file(capsys, tmp_path, rotor):
    assert main(["trim", "rotor", "--json"]) == 0
    (tmp_path / "trim.json").write_text(capsys.readouterr().out)
    p = load_plant(str(tmp_path / "trim.json"))
    np.testing.assert_array_equal(p.linearize().B, rotor[1].B)


def bad_file(tmp_path, rotor, **change):
    lin = rotor[1]
    body = {"A": lin.A.tolist(), "B": lin.B.tolist(), "C": lin.C.tolist(), "D": lin.D.tolist()}
    body.update(change)
    body = {k: v for k, v in body.items() if v is not None}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(body))
    return str(path)


@pytest.mark.parametrize("change, needles", [
    ({"B": None}, ["lacks the key(s) B"]),
    ({"C": [[1.0, 0.0, 0.0]]}, ["C has shape (1, 3), expected 1 x 4"]),
    ({"D": [[0.0, 0.0]]}, ["D has shape (1, 2), expected 2 x 1"]),
    ({"A": [[float("nan")] * 4] * 4}, ["A[0, 0] = nan is not finite"]),
    ({"state_names": ["a", "b"]}, ["state_names has 2 entries", "expected 4"]),
    ({"x0": [0.0]}, ["x0 has 1 entries, expected 4"]),
    ({"Bmat": 1}, ["unknown key(s) Bmat"]),
    ({"input_names": [1]}, ["input_names must be a list of strings"]),
])
def test_bad_files_name_the_file_and_the_key(tmp_path, rotor, change, needles):
    with pytest.raises(LinearModelFileError) as info:
        load_plant(bad_file(tmp_path, rotor, **change))
    assert "bad.json" in str(info.value)
    for n in needles:
        assert n.replace(", ", ",") in str(info.value).replace(", ", ","), str(info.value)


def test_unreadable_files(tmp_path):
    (tmp_path / "x.json").write_text("{not json")
    (tmp_path / "x.npz").write_bytes(b"garbage")
    for name in ("x.json", "x.npz"):
        with pytest.raises(LinearModelFileError, match=name):
            load_plant(str(tmp_path / name))


def test_needs_the_nonlinear_plant(rotor, tmp_path, capsys):
    path, _ = write_files(rotor[1], tmp_path)
    with pytest.raises(PlantKindError, match="linear model file"):
        optdisc.simulate(load_plant(str(path)), FS, [1.5] * 4, 2)
    with pytest.raises(LinearModelFileError, match="no parameters"):
        load_plant(str(path), {"Omega": 25})
    for argv in (("simulate", path, "--fs", FS, "--formula", "AB2"),
                 ("codegen", path, "--fs", FS, "--formula", "AB2", "--out", tmp_path / "c"),
                 ("fmu", path, "--fs", FS, "--formula", "AB2", "--out", tmp_path / "x.fmu")):
        code = main([str(a) for a in argv])
        err = capsys.readouterr().err
        assert code == 2 and "needs the nonlinear plant" in err and "ss.json" in err, err
    assert not (tmp_path / "x.fmu").exists()
    assert main(["evaluate", str(path), "--fs", "200", "--formula", "AB2"]) == 0
    assert "rotor-linear" in capsys.readouterr().out
    assert main(["compare", str(path), "--fs", str(FS), "--solvers", "ipopt,newton"]) == 0
    assert "rotor-linear" in capsys.readouterr().out
