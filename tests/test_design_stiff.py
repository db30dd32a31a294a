"""Designs on plants with a fast lag next to slow dynamics, and a problem with nothing to
optimise."""

import casadi as ca
import numpy as np
import pytest

from optdisc.cli import main
from optdisc.design import design
from optdisc.errors import NothingToOptimiseError
from optdisc.fidelity import ACCURACY_RTOL, evaluate
from optdisc.model.plant import Plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment

LAG_MODEL = '''
import casadi as ca
from optdisc.model.plant import Plant
PARAMETERS = {}
def make_plant():
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return Plant(x, u, ca.vertcat(-1e4 * x[0] + 1e4 * u[0], -x[1] + x[0]), x[1], name="lag")
'''


def lag_plant(p=1e4):
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return Plant(x, u, ca.vertcat(-p * x[0] + p * u[0], -x[1] + x[0]), x[1], name="lag")


@pytest.fixture(scope="module")
def lag_problem():
    return make_problem(lag_plant(), 100.0, 1)


@pytest.fixture(scope="module")
def lag_designs(lag_problem):
    return {s: design(lag_problem, s) for s in ("paper", "ipopt", "ipopt-reduced")}


@pytest.mark.parametrize("solver", ["paper", "ipopt", "ipopt-reduced"])
def test_stiff_lag_design_converges_with_guarded_J(lag_problem, lag_designs, solver):
    """p dt = 100: the fast state's coefficient must stay below 2 / (p dt) = 0.02."""
    res = lag_designs[solver]
    assert res.converged and res.stable
    fid = evaluate(lag_problem, res.beta)  # raises if the guard fails
    assert fid.J == pytest.approx(res.J, rel=1e-12)
    assert fid.J_error_bound <= ACCURACY_RTOL * fid.J
    assert 0 < res.beta[0] < 0.02
    assert res.simulator_spectral_radius < 1.0


def test_stiff_lag_solvers_agree(lag_designs):
    Js = [r.J for r in lag_designs.values()]
    assert max(Js) - min(Js) <= 1e-8 * min(Js)


def test_stiff_lag_cli(tmp_path, capsys):
    model = tmp_path / "lag.py"
    model.write_text(LAG_MODEL)
    assert main(["design", str(model), "--fs", "100", "--steps", "1", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"converged": true' in out and '"simulator_spectral_radius"' in out


def test_nothing_to_optimise(capsys):
    problem = make_problem(lag_plant(10.0), 100.0, 1, Environment(alpha=0.0))
    with pytest.raises(NothingToOptimiseError, match="nothing to optimise: J is identically"):
        design(problem, "ipopt-reduced")
    assert main(["design", "rotor", "--fs", "30", "--alpha", "0"]) == 2
    assert "nothing to optimise" in capsys.readouterr().err


def test_simulator_radius_is_the_formula_margin():
    """AB2 at 35 Hz on the rotor: the whole Phi_bar's radius is the input model's
    exp(-0.01/35); the simulator block's is AB2's own margin on the rotor's modes, computed
    here from the two-step companion matrix of the linearized plant."""
    from optdisc.model.loading import load_plant

    plant = load_plant("rotor")
    lin = plant.linearize()
    fid = evaluate(make_problem(plant, 35.0, 2), np.full(4, 1.5))
    assert fid.spectral_radius == pytest.approx(np.exp(-0.01 / 35.0), rel=1e-12)
    h = 1.0 / 35.0
    n = lin.A.shape[0]
    comp = np.block([[np.eye(n) + 1.5 * h * lin.A, -0.5 * h * lin.A],
                     [np.eye(n), np.zeros((n, n))]])
    ref = np.max(np.abs(np.linalg.eigvals(comp)))
    assert fid.simulator_spectral_radius == pytest.approx(ref, rel=1e-12)
    assert fid.simulator_spectral_radius < fid.spectral_radius


@pytest.mark.parametrize("args, culprit", [
    (["--prefilter-cutoff-hz", "1e9"], "the prefilter has a mode"),
    (["--input-pole=-1e9"], "the input model has a mode"),
])
def test_modes_beyond_the_accurate_range(capsys, args, culprit):
    """|lambda| dt = 1.8e8 and 2.9e7 at 35 Hz: a range error naming the block and value, not a
    J of unknown accuracy (at 1.8e8 the error against a 50-digit reference is 3e-9)."""
    assert main(["evaluate", "rotor", "--fs", "35", "--formula", "ab2", *args]) == 2
    err = capsys.readouterr().err
    assert culprit in err and "|lambda| dt = " in err and "Traceback" not in err


def test_cutoff_1000_fs_is_accurate():
    """The top of the stated range (cutoff 1000 fs, |lambda| dt = 6.3e3) passes the guard."""
    from optdisc.model.loading import load_plant

    problem = make_problem(load_plant("rotor"), 35.0, 2, Environment(prefilter_cutoff_hz=35e3))
    fid = evaluate(problem, np.full(4, 1.5))
    assert fid.J_error_bound <= ACCURACY_RTOL * fid.J
