"""Overflow of the float range is a named error (NumericalOverflowError) that names the
overflowed quantity and its culprit, never "Lyapunov solve diverged"."""

import warnings

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.errors import NumericalOverflowError, UnstableDesignError
from optdisc.fidelity import adjoint_state, cost, evaluate
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import solve_dlyap
from optdisc.problem.augmented import make_problem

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


def test_huge_coefficient_is_an_unstable_formula():
    """beta[0] = 1e300 makes the simulator unstable, with a spectral radius of about
    sqrt(1e300) (it scales as sqrt(beta[0]): 1e150 gives 9.3e74). It is evaluated as unstable
    (J infinite), never as a small radius (LAPACK's own scaling of such a matrix returned
    4e-11) or an overflow of a stable formula."""
    problem = make_problem(load_plant("rotor").linearize(), 30.0, 2)
    beta = [1e300, 1.0, 1.0, 1.0]
    r = evaluate(problem, beta)
    assert not r.stable and r.J is None
    assert r.spectral_radius == pytest.approx(
        evaluate(problem, [1e150, 1.0, 1.0, 1.0]).spectral_radius * 1e75, rel=1e-6)
    assert cost(problem, beta) == float("inf")
    with pytest.raises(UnstableDesignError, match=r"beta = \[1e\+300, .*spectral radius 9.3"):
        adjoint_state(problem, beta)


def test_lyapunov_overflow_of_a_stable_matrix():
    # spectral radius 0.5, X ~ 1e120 * (1e100)^2: beyond the float range
    F = np.array([[0.5, 1e100], [0.0, 0.5]])
    with pytest.raises(NumericalOverflowError,
                       match=r"matrix is stable \(computed spectral radius 0.5\): it overflowed"):
        solve_dlyap(F, 1e120 * np.eye(2))


def test_cli_evaluate_huge_beta(capsys):
    code = main(["evaluate", "rotor", "--fs", "30", "--beta", "1e300,1,1,1"])
    out = capsys.readouterr().out
    assert code == 0
    assert "spectral radius of Phi_bar: 9.30917e+149 (UNSTABLE)" in out
    assert "J is infinite" in out
