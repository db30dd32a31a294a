"""``optdisc design`` and ``optdisc compare``: JSON, tables, exit statuses, bad input."""

import json

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.design import DEFAULT_SOLVER
from optdisc.fidelity import cost
from optdisc.model.loading import load_plant
from optdisc.paper.reproduce import PAPER_BETA, PAPER_ORDER_GUESS
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

KEYS = {"beta", "state_names", "J", "e_ss2", "e_t2", "stable", "spectral_radius", "solver",
        "iterations", "wall_s", "converged"}


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_design_json_rotor_30hz(capsys):
    code, out, err = run(capsys, "design", "rotor", "--fs", "30", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert KEYS <= set(d)
    assert d["solver"] == DEFAULT_SOLVER and d["stable"] and d["converged"]  # the default
    assert d["state_names"] == ["beta", "beta_dot", "zeta", "zeta_dot"]
    # lower than J of the paper's published 30 Hz vector (its entries in our state order)
    problem = make_problem(load_plant("rotor"), 30.0, 2)
    paper = np.asarray(PAPER_BETA[30.0])[[PAPER_ORDER_GUESS.index(s) for s in d["state_names"]]]
    assert d["J"] < cost(problem, paper)
    # the Lemma's conditions fail on the two-step rotor; for IPOPT they are fields, not warnings
    assert d["controllable"] is False and d["observable"] is False
    assert "Lemma" not in err


def test_design_table_and_progress(capsys):
    code, out, err = run(capsys, "design", "rotor", "--fs", "35", "--solver", "ipopt")
    assert code == 0
    assert "J      =" in out and "converged" in out and "beta_dot" in out
    assert "[ipopt]" in err  # progress lines go to stderr


@pytest.mark.parametrize("solver", ["paper", "ipopt", "ipopt-reduced"])
def test_design_iteration_limit_exit_status(capsys, solver):
    # every solver: the iteration limit gives a printed, unconverged result and exit 3
    argv = ("design", "rotor", "--fs", "35", "--solver", solver, "--max-iter", "2", "--json")
    code, out, _ = run(capsys, *argv)
    assert code == 3
    d = json.loads(out)
    assert d["converged"] is False and d["stable"] and d["solver"] == solver
    code, out, _ = run(capsys, *argv, "--allow-unconverged")
    assert code == 0


def test_design_unstable_beta0_and_auto_start(capsys):
    argv = ("design", "rotor", "--fs", "30", "--beta0", "1.5,1.5,1.5,1.5", "--json")
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert "optdisc: error:" in err and "spectral radius 1.024" in err
    assert "Traceback" not in err
    code, out, _ = run(capsys, *argv, "--auto-start")
    assert code == 0 and json.loads(out)["stable"]


def test_design_no_stable_beta_at_low_rate(capsys):
    # two-step: none found below ~16 Hz (18 Hz needs the Nelder-Mead search). The one-step
    # family has stable members down to 1 Hz (beta -> 0 slows the simulator down).
    code, _, err = run(capsys, "design", "rotor", "--fs", "3")
    assert code == 2
    assert "no stable 2-step formula found at fs = 3 Hz" in err


@pytest.mark.parametrize("argv,needle", [
    (("--fs", "-5"), "fs must be positive"),
    (("--fs", "nan"), "fs must be positive and finite"),
    (("--fs", "30", "--beta0", "1,2"), "beta has 2 entries"),
    (("--fs", "30", "--beta0", "1,x,1,1"), "'x' is not a number"),
    (("--fs", "30", "--set", "nosuch=1"), "nosuch"),
    (("--fs", "30", "--max-iter", "0"), "--max-iter must be >= 1"),
    (("--fs", "30", "--prefilter-order", "-1"), "prefilter"),
    (("--fs", "30", "--bounds", "3,0"), "--bounds needs LO,HI with LO < HI"),
    (("--fs", "30", "--bounds", "0"), "--bounds needs LO,HI"),
    (("--fs", "30", "--bounds", "0,inf"), "not finite"),
    (("--fs", "30", "--bounds", "0,3", "--solver", "paper"), "--bounds needs --solver "
     "ipopt-reduced"),
    (("--fs", "30", "--bounds", "0,3", "--envelope", "W=12000,16000"), "single-point"),
])
def test_design_bad_input(capsys, argv, needle):
    code, _, err = run(capsys, "design", "rotor", *argv)
    assert code == 2
    assert needle in err and "Traceback" not in err


@pytest.mark.parametrize("argv,needle", [
    (("--seed", "-5", "--starts", "2", "--steps", "3"), "--seed must be non-negative, "
     "got -5"),
    (("--starts", "-1"), "--starts must be in [0, 10000], got -1"),
    (("--starts", "1000000000000"), "--starts must be in [0, 10000], got 1000000000000"),
    (("--max-iter", "-3"), "--max-iter must be >= 1, got -3"),
    (("--margin", "0.9"), "margin must lie in"),
    (("--margin", "nan"), "got nan"),
    (("--schedule", "W=1,2", "--starts", "3"), "--starts: single-point designs only"),
    (("--schedule", "W=1,2", "--margin", "0.1"), "--margin: single-point designs only"),
    (("--schedule", "W=1,2", "--seed", "4"), "--seed: single-point designs only"),
])
def test_design_numeric_options_checked_before_the_model(capsys, argv, needle):
    # the model does not exist: an option error first shows the options are checked before
    # the model is loaded or anything computed
    code, _, err = run(capsys, "design", "no_such_model_here", "--fs", "30", *argv)
    assert code == 2, err
    assert needle in err and "Traceback" not in err and "no_such_model" not in err


def test_design_bounds_box(capsys):
    """--bounds: the free two-step family at 20 Hz diverges unbounded (an error naming the
    way out) and converges in the box, every coefficient inside it."""
    argv = ("design", "rotor", "--fs", "20", "--steps", "2", "--order", "0", "--json")
    code, _, err = run(capsys, *argv, "--starts", "0")
    assert code == 2 and "coefficients diverge" in err and "Traceback" not in err
    code, out, err = run(capsys, *argv, "--starts", "0", "--bounds=-3,3")
    assert code == 0, err
    d = json.loads(out)
    assert d["converged"] and d["stable"]
    assert all(-3.0 <= b <= 3.0 for b in d["beta"])


def test_design_unknown_model(capsys):
    code, _, err = run(capsys, "design", "no_such_model", "--fs", "30")
    assert code == 2 and "no_such_model" in err


def test_design_unstable_plant(capsys, tmp_path):
    f = tmp_path / "unstable.py"
    f.write_text(
        "import casadi as ca\n"
        "from optdisc import Plant\n"
        "def make_plant():\n"
        "    x = ca.SX.sym('x'); u = ca.SX.sym('u')\n"
        "    return Plant(states=x, inputs=u, rhs=x + u, outputs=x, name='unstable')\n")
    code, _, err = run(capsys, "design", str(f), "--fs", "30")
    assert code == 2 and "optdisc: error:" in err and "Traceback" not in err


def test_compare_json_and_table(capsys):
    code, out, err = run(capsys, "compare", "rotor", "--fs", "30,35", "--solvers",
                         "ipopt,ipopt-reduced", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert len(d["rows"]) == 4
    for r in d["rows"]:
        assert r["status"] == "converged" and r["stable"]
        assert r["rel_dJ"] <= 1e-6
        assert set(r) >= {"J", "beta", "iterations", "wall_s", "d_beta", "rel_dJ", "solver"}
    code, out, _ = run(capsys, "compare", "rotor", "--fs", "35", "--solvers", "ipopt-reduced")
    assert code == 0 and "| 35 | 2 | ipopt-reduced | converged |" in out


def test_compare_reports_failing_solver_and_unknown_solver(capsys):
    code, out, err = run(capsys, "compare", "rotor", "--fs", "35", "--solvers",
                         "paper,ipopt-reduced", "--max-iter", "1", "--json")
    d = json.loads(out)
    assert code == 3  # nobody failed outright, but not converged
    assert {r["status"] for r in d["rows"]} == {"not converged"}
    code, _, err = run(capsys, "compare", "rotor", "--fs", "35", "--solvers", "newtn")
    assert code == 2 and "unknown solver 'newtn'" in err


def _warnings(err):
    return [ln for ln in err.splitlines() if ln.startswith("optdisc: warning:")]


def test_lemma_warning_only_for_the_papers_algorithm(capsys):
    """The flagship design prints no Lemma warning with the default solver (the conditions are
    fields of the JSON result); the paper's algorithm, whose direction rests on the Eq. (65)
    matrix, prints it exactly once."""
    code, out, err = run(capsys, "design", "rotor", "--fs", "30")
    assert code == 0 and "Lemma" not in err and "Lemma" not in out
    code, out, err = run(capsys, "design", "rotor", "--fs", "30", "--solver", "paper")
    assert code == 0
    (w,) = _warnings(err)
    assert "paper design at fs = 30 Hz: the Lemma's condition fails" in w
    assert "Lemma: {Phi_bar, Z} NOT controllable" in out
    code, out, err = run(capsys, "design", "rotor", "--fs", "30", "--solver", "paper", "--json")
    assert code == 0 and len(_warnings(err)) == 1
    d = json.loads(out)
    assert d["controllable"] is False and d["observable"] is False


def test_compare_prints_each_distinct_lemma_warning_once(capsys):
    code, out, err = run(capsys, "compare", "rotor", "--fs", "25,30,35", "--json")
    assert code == 0, err
    (w,) = _warnings(err)
    assert w.startswith("optdisc: warning: paper design at fs = 25, 30, 35 Hz: the Lemma's "
                        "condition fails ({Phi_bar, Z} is not controllable; {M, Phi_bar} is "
                        "not observable)")
    rows = json.loads(out)["rows"]
    assert len(rows) == 12  # 3 rates, 4 solvers
    assert all(r["controllable"] is False and r["observable"] is False for r in rows)
    # without the paper's algorithm: no warning at all
    code, out, err = run(capsys, "compare", "rotor", "--fs", "30,35", "--solvers",
                         "ipopt,ipopt-reduced")
    assert code == 0 and not _warnings(err)
