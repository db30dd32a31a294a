"""Overflow of the float range is a named error (NumericalOverflowError) that names the
overflowed quantity and its culprit, never "Lyapunov solve diverged"."""

import warnings

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.errors import NumericalOverflowError
from optdisc.fidelity import adjoint_state, cost, evaluate
from optdisc.loading import load_plant
from optdisc.lyapunov import solve_dlyap
from optdisc.problem import make_problem

A = np.array([[0.0, 1.0], [-16.0, -1.6]])


def big_gain_plant(g):
    """The spring-mass plant with output gain ``g`` (J scales as g^2)."""
    return (A, np.array([[0.0], [16.0]]), np.array([[g, 0.0]]))


def test_huge_plant_gains_name_the_matrix_and_the_entries():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way
        with pytest.raises(NumericalOverflowError) as info:
            make_problem(big_gain_plant(1e200), 30.0, 2)
    msg = str(info.value)
    assert "overflows the float range" in msg and "has non-finite entries" in msg
    assert "M (the output error weight over a frame" in msg and "C[0, 0] = 1e+200" in msg


def test_large_gains_below_the_overflow_still_evaluate():
    # output gain 1e100: J scales exactly as g^2 = 1e200 and stays finite
    J1 = evaluate(make_problem(big_gain_plant(1.0), 30.0, 2), [1.5, 1.5]).J
    J = evaluate(make_problem(big_gain_plant(1e100), 30.0, 2), [1.5, 1.5]).J
    assert J == pytest.approx(J1 * 1e200, rel=1e-12)


@pytest.mark.parametrize("func", [evaluate, cost, adjoint_state])
def test_huge_coefficient_names_the_coefficient(func):
    problem = make_problem(load_plant("rotor").linearize(), 30.0, 2)
    with pytest.raises(NumericalOverflowError) as info:
        func(problem, [1e300, 1.0, 1.0, 1.0])
    msg = str(info.value)
    assert "it overflowed the float range" in msg and "diverged" not in msg
    assert "beta[0] ('beta') = 1e+300" in msg


def test_lyapunov_overflow_of_a_stable_matrix():
    # spectral radius 0.5, X ~ 1e120 * (1e100)^2: beyond the float range
    F = np.array([[0.5, 1e100], [0.0, 0.5]])
    with pytest.raises(NumericalOverflowError,
                       match=r"matrix is stable \(computed spectral radius 0.5\): it overflowed"):
        solve_dlyap(F, 1e120 * np.eye(2))


def test_cli_evaluate_huge_beta(capsys):
    code = main(["evaluate", "rotor", "--fs", "30", "--beta", "1e300,1,1,1"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("optdisc: error: ") and "Traceback" not in err
    assert "it overflowed the float range" in err and "beta[0] ('beta') = 1e+300" in err
