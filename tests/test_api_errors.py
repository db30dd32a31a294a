"""Bad calls of the Python API: each raises an OptdiscError subclass whose message names the
offending argument or value (and nothing is computed first)."""

import casadi as ca
import numpy as np
import pytest

import optdisc
from optdisc import OptdiscError, Plant, load_plant, make_problem
from optdisc.analysis.comparison import compare_problem
from optdisc.analysis.simulate import parse_input
from optdisc.design import design
from optdisc.design.search import search
from optdisc.envelope import design_schedule
from optdisc.fidelity import simulator_spectral_radius
from optdisc.numerics.lyapunov import solve_dlyap, spectral_radius
from optdisc.serialize import jsonable
from optdisc.study.spec import parse_study

X = ca.SX.sym("x", 2)
U = ca.SX.sym("u")
RHS = ca.vertcat(X[1], -16 * X[0] - 1.6 * X[1] + 16 * U)


@pytest.fixture(scope="module")
def plant():
    return load_plant("spring_mass")


@pytest.fixture(scope="module")
def problem(plant):
    return make_problem(plant, 30.0, 2)


CASES = {
    "Plant rhs str": (lambda pl, pr, tmp: Plant(states=X, inputs=U, rhs="x+u", outputs=X[0]),
                      ("rhs must be a CasADi", "'x+u'")),
    "Plant name None": (lambda pl, pr, tmp: Plant(states=X, inputs=U, rhs=RHS, outputs=X[0],
                                                  name=None), ("name must be", "None")),
    "make_problem fs str": (lambda pl, pr, tmp: make_problem(pl, "30"), ("fs must be", "'30'")),
    "make_problem fs bool": (lambda pl, pr, tmp: make_problem(pl, True), ("fs must be",
                                                                           "True")),
    "design ipopt option": (lambda pl, pr, tmp: design(pr, "ipopt-reduced",
                                                       ipopt={"nonexistent_opt": 1}),
                            ("ipopt.nonexistent_opt = 1", "IPOPT has no option")),
    "design ipopt value": (lambda pl, pr, tmp: design(pr, "ipopt-reduced", ipopt={"tol": -1}),
                           ("ipopt.tol = -1", "not a valid setting")),
    "design ipopt type": (lambda pl, pr, tmp: design(pr, "ipopt-reduced",
                                                     ipopt={"tol": "abc"}),
                          ("ipopt.tol = 'abc'", "IPOPT's option 'tol' takes a number")),
    "design rtol": (lambda pl, pr, tmp: design(pr, solver="paper", rtol=-1),
                    ("rtol must be", "-1")),
    "search seed": (lambda pl, pr, tmp: search(pr, seed=-5), ("seed must be", "-5")),
    "search starts": (lambda pl, pr, tmp: search(pr, starts=10**12),
                      ("starts must be in [0, 10000]", "1000000000000")),
    "search spread": (lambda pl, pr, tmp: search(pr, spread=float("nan")),
                      ("spread must be", "nan")),
    "solve_dlyap shapes": (lambda pl, pr, tmp: solve_dlyap(0.5 * np.eye(2), np.eye(3)),
                           ("shape (2, 2)", "Q has shape (3, 3)")),
    "solve_dlyap nan": (lambda pl, pr, tmp: solve_dlyap(0.5 * np.eye(2),
                                                        np.array([[1, np.nan], [0, 1]])),
                        ("Q has non-finite entries", "Q[0, 1] = nan")),
    "spectral_radius str": (lambda pl, pr, tmp: spectral_radius("abc"),
                            ("square numeric matrix", "'abc'")),
    "spectral_radius non-square": (lambda pl, pr, tmp: spectral_radius(np.ones((2, 3))),
                                   ("square matrix", "(2, 3)")),
    "spectral_radius nan": (lambda pl, pr, tmp: spectral_radius(np.array([[np.nan]])),
                            ("non-finite", "F[0, 0] = nan")),
    "generate_c out_dir file": (lambda pl, pr, tmp: optdisc.generate_c(
        pl, 30.0, [1.5, 1.5], 2, out_dir=tmp / "file"), ("out_dir", "not a folder")),
    "parse_study None": (lambda pl, pr, tmp: parse_study(None), ("parse_study", "NoneType")),
    "simulator_spectral_radius shape": (lambda pl, pr, tmp: simulator_spectral_radius(
        pr, np.eye(3)), ("11 x 11", "(3, 3)")),
    "trim dict of names": (lambda pl, pr, tmp: pl.trim({"x0": 1.0}),
                           ("unknown key(s) 'x0'", "'fixed'")),
    "trim unknown name": (lambda pl, pr, tmp: pl.trim({"fixed": {"nosuch": 1.0}}),
                          ("'nosuch'", "neither a state nor an input")),
    "trim value type": (lambda pl, pr, tmp: pl.trim({"fixed": {"u0": "abc"}}),
                        ("fixed['u0']", "'abc'")),
    "trim not a spec": (lambda pl, pr, tmp: pl.trim(["u0"]), ("TrimSpec", "list")),
    "parse_input channels": (lambda pl, pr, tmp: parse_input("step:1@0", 0),
                             ("channels", "got 0")),
    "compare_problem str": (lambda pl, pr, tmp: compare_problem(pr, "newton"),
                            ("list of solver names", "'newton'")),
    "compare_problem unknown": (lambda pl, pr, tmp: compare_problem(pr, ["newton", "nope"]),
                                ("unknown solver(s) 'nope'",)),
    "jsonable object": (lambda pl, pr, tmp: jsonable({"a": [object()]}),
                        ("jsonable", "object")),
    "design_schedule unsorted": (lambda pl, pr, tmp: design_schedule(
        "rotor", "W", [17000.0, 12000.0], 30.0), ("strictly increasing", "12000 follows 17000")),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_api_call_raises_optdisc_error_naming_it(name, plant, problem, tmp_path):
    call, needles = CASES[name]
    (tmp_path / "file").write_text("x")
    with pytest.raises(OptdiscError) as info:
        call(plant, problem, tmp_path)
    msg = str(info.value)
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_errors_exported_at_top_level():
    from optdisc.errors import BundleError, FolderLockedError

    assert optdisc.BundleError is BundleError and optdisc.FolderLockedError is FolderLockedError
    assert issubclass(optdisc.FolderLockedError, optdisc.OptdiscError)
    assert {"BundleError", "FolderLockedError", "NumericalOverflowError"} <= set(optdisc.__all__)


def test_valid_calls_still_work(plant, problem):
    # the checks refuse only bad values: the same calls with good ones succeed
    assert plant.trim({"fixed": {"u0": 0.0}}).x0.shape == (2,)
    assert jsonable({"p": np.float64(1.5), "z": np.complex64(1 + 2j)}) == {"p": 1.5,
                                                                          "z": [1.0, 2.0]}
    res = design(problem, "ipopt-reduced", ipopt={"tol": 1e-10})
    assert res.converged and res.stable
