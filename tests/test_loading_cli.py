"""Naming a model three ways, and ``optdisc trim`` (in-process and as a subprocess)."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from optdisc.models import rotor

from optdisc import ModelError, ModelNotFoundError, Plant, UnknownParameterError, load_plant
from optdisc.cli import main

GOOD = """
import casadi as ca
from optdisc import Plant

def make_plant(k=16.0):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u")
    return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -k * x[0] - 1.6 * x[1] + 16 * u),
                 outputs=x[0], name="user_spring")

def other():
    return make_plant(k=25.0)
"""

BAD_FILES = {
    "no_factory": ("def build():\n    return None\n", "no factory function 'make_plant'"),
    "undeclared": (
        """
        import casadi as ca
        from optdisc import Plant
        def make_plant():
            x = ca.SX.sym("x", 2); u = ca.SX.sym("u"); k = ca.SX.sym("k")
            return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -k * x[0] + u), outputs=x[0])
        """,
        "neither states nor inputs (undeclared: k)",
    ),
    "rows": (
        """
        import casadi as ca
        from optdisc import Plant
        def make_plant():
            x = ca.SX.sym("x", 2); u = ca.SX.sym("u")
            return Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -x[0] + u, u), outputs=x[0])
        """,
        "rhs has 3 rows but there are 2 states",
    ),
    "casadi_shape": (
        """
        import casadi as ca
        from optdisc import Plant
        def make_plant():
            x = ca.SX.sym("x", 2); u = ca.SX.sym("u", 3)
            return Plant(states=x, inputs=u, rhs=x + u, outputs=x[0])
        """,
        "Dimension mismatch",
    ),
    "no_equilibrium": (
        """
        import casadi as ca
        from optdisc import Plant
        def make_plant():
            x = ca.SX.sym("x"); u = ca.SX.sym("u")
            return Plant(states=x, inputs=u, rhs=-x**2 - 1, outputs=x + u, name="noeq")
        """,
        "trim did not converge",
    ),
    "not_a_plant": ("def make_plant():\n    return 42\n", "returned int, not an optdisc.Plant"),
    "import_error": ("import no_such_module_xyz\n", "failed to import"),
}


def _write(tmp_path, name, text):
    path = tmp_path / f"{name}.py"
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


# -- three ways of naming a model ---------------------------------------------------------------
def test_by_name():
    plant = load_plant("rotor", {"inflow": "coupled"})
    assert isinstance(plant, Plant) and plant.name == "rotor"
    assert plant.parameters["inflow"].value == "coupled"


def test_by_path(tmp_path):
    path = _write(tmp_path, "my_spring", GOOD)
    plant = load_plant(str(path))
    assert plant.name == "user_spring"
    assert plant.linearize().A[1, 0] == -16.0
    # path with an explicit factory, and a CLI-style string override parsed by the loader
    assert load_plant(f"{path}:other").linearize().A[1, 0] == -25.0
    assert load_plant(str(path), {"k": "9"}).linearize().A[1, 0] == -9.0
    with pytest.raises(UnknownParameterError, match="has no parameter 'j'"):
        load_plant(str(path), {"j": 1})


def test_by_module_factory():
    plant = load_plant("optdisc.models.pendulum:make_plant", {"phi_trim": "45"})
    assert plant.name == "pendulum"
    assert plant.trim().x0[0] == pytest.approx(np.pi / 4, abs=1e-15)
    assert load_plant("optdisc.models.two_mass").m == 2  # ":make_plant" may be omitted


def test_module_factory_from_current_directory_first(tmp_path, monkeypatch):
    """``module:factory`` looks in the current directory before ``sys.path`` (as ``python -m``
    does; the console script's ``sys.path`` does not hold the current directory)."""
    here, elsewhere = tmp_path / "here", tmp_path / "elsewhere"
    here.mkdir()
    elsewhere.mkdir()
    (here / "cwd_first_plant.py").write_text(GOOD)
    (elsewhere / "cwd_first_plant.py").write_text(GOOD.replace("k=16.0", "k=4.0"))
    monkeypatch.syspath_prepend(str(elsewhere))
    monkeypatch.chdir(here)
    monkeypatch.delitem(sys.modules, "cwd_first_plant", raising=False)
    assert load_plant("cwd_first_plant:make_plant").linearize().A[1, 0] == -16.0
    monkeypatch.delitem(sys.modules, "cwd_first_plant")
    monkeypatch.chdir(tmp_path)  # not in the current directory: found on sys.path
    assert load_plant("cwd_first_plant:make_plant").linearize().A[1, 0] == -4.0
    monkeypatch.delitem(sys.modules, "cwd_first_plant")


def test_unknown_name_lists_known_models():
    with pytest.raises(ModelNotFoundError) as exc:
        load_plant("rotr")
    for name in ("pendulum", "rotor", "spring_mass", "two_mass"):
        assert name in str(exc.value)


def test_missing_file_and_module():
    with pytest.raises(ModelNotFoundError, match="does not exist"):
        load_plant("/nonexistent/plant.py")
    with pytest.raises(ModelNotFoundError, match="cannot import model module"):
        load_plant("no_such_pkg.module:make_plant")
    with pytest.raises(ModelError, match="no factory function 'nope'"):
        load_plant("optdisc.models.rotor:nope")


# -- the CLI ------------------------------------------------------------------------------------
KEYS = {"model", "state_names", "input_names", "output_names", "parameters", "x0", "u0",
        "A", "B", "C", "D", "eigenvalues"}


def _check_report(rep):
    assert KEYS <= set(rep)
    assert rep["model"] == "rotor"
    assert rep["state_names"] == ["beta", "beta_dot", "zeta", "zeta_dot"]
    assert rep["input_names"] == ["theta"]
    assert rep["output_names"] == ["beta", "zeta"]
    assert rep["parameters"]["gamma"] == 8.194
    assert rep["parameter_info"]["Omega"]["unit"] == "rad/s"
    cf = rotor.closed_form_trim()
    assert rep["u0"][0] == pytest.approx(cf["theta0"], abs=1e-10)
    assert np.array(rep["A"]).shape == (4, 4) and np.array(rep["B"]).shape == (4, 1)
    assert np.array(rep["C"]).shape == (2, 4) and np.array(rep["D"]).shape == (2, 1)
    lin = rotor.make_plant().linearize()
    np.testing.assert_allclose(rep["A"], lin.A, rtol=1e-14)
    ev = np.array([complex(re, im) for re, im in rep["eigenvalues"]])
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(lin.eigenvalues), rtol=1e-12)


def test_cli_json_in_process(capsys):
    assert main(["trim", "rotor", "--json"]) == 0
    out = capsys.readouterr().out
    _check_report(json.loads(out))  # exactly one JSON object


def test_cli_json_subprocess(tmp_path):
    res = subprocess.run([sys.executable, "-m", "optdisc", "trim", "rotor", "--json"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr
    _check_report(json.loads(res.stdout))


def test_cli_set_changes_model(capsys):
    assert main(["trim", "rotor", "--json", "--set", "inflow=coupled", "--set", "Omega=25"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["parameters"]["Omega"] == 25.0
    assert rep["u0"][0] == pytest.approx(rotor.closed_form_trim(Omega=25.0)["theta0"], abs=1e-10)


def test_cli_text_output(capsys):
    assert main(["trim", "pendulum"]) == 0
    out = capsys.readouterr().out
    assert "eigenvalues of A" in out and "asymptotically stable" in out


def _bad_cases(tmp_path):
    cases = [
        (["trim", "rotr"], ["unknown model 'rotr'", "Known models:", "rotor", "pendulum"]),
        (["trim", "rotor", "--set", "Omgea=27"], ["unknown parameter 'Omgea'", "'Omega'"]),
        (["trim", "rotor", "--set", "Omega=fast"], ["parameter Omega", "'fast' is not a number"]),
        (["trim", "rotor", "--set", "Omega=nan"], ["parameter Omega", "not finite"]),
        (["trim", "rotor", "--set", "W=inf"], ["parameter W", "not finite"]),
        (["trim", "rotor", "--set", "W=-inf"], ["parameter W", "not finite"]),
        (["trim", "rotor", "--set", "inflow=dynamic"],
         ["parameter inflow", "'dynamic' is not one of frozen, coupled"]),
        (["trim", "rotor", "--set", "Omega"], ["--set expects NAME=VALUE"]),
        (["trim", "spring_mass", "--set", "k=1"], ["unknown parameter 'k'"]),
    ]
    for name, (text, msg) in BAD_FILES.items():
        cases.append((["trim", str(_write(tmp_path, name, text))], [msg]))
    return cases


def test_cli_bad_input_in_process(tmp_path, capsys):
    for argv, messages in _bad_cases(tmp_path):
        rc = main(argv)
        cap = capsys.readouterr()
        assert rc != 0, argv
        assert cap.out == "", argv
        assert cap.err.startswith("optdisc: error: "), (argv, cap.err)
        assert len(cap.err.strip().splitlines()) == 1, (argv, cap.err)
        for m in messages:
            assert m in cap.err, (argv, m, cap.err)


@pytest.mark.slow
def test_cli_bad_input_subprocess(tmp_path):
    for argv, messages in _bad_cases(tmp_path):
        res = subprocess.run([sys.executable, "-m", "optdisc", *argv], capture_output=True,
                             text=True, cwd=tmp_path, timeout=120)
        assert res.returncode != 0, argv
        assert "Traceback" not in res.stderr, (argv, res.stderr)
        assert "optdisc: error: " in res.stderr, (argv, res.stderr)
        for m in messages:
            assert m in res.stderr, (argv, m, res.stderr)
