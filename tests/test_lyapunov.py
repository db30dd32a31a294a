"""The one discrete Lyapunov solver (optdisc.lyapunov): the shared-F solver of the exact
Hessian is the same doubling sum as the one of J, and stays accurate near rho = 1."""

import numpy as np
import pytest
import scipy.linalg as sla

from optdisc.errors import SolverError
from optdisc.loading import load_plant
from optdisc.lyapunov import DiscreteLyapunov, is_stable, solve_dlyap, spectral_radius
from optdisc.problem import make_problem


def _rel_residual(F, X, Q):
    return np.linalg.norm(F @ X @ F.T - X + Q) / np.linalg.norm(X)


@pytest.fixture(scope="module")
def near_one():
    """Two-mass drive at 1200 Hz, two-step AB2: rho = 0.99999, where the bilinear transform
    of scipy's solver loses digits (the case the doubling sum is used for)."""
    pr = make_problem(load_plant("two_mass"), 1200.0, 2)
    F = pr.phibar(np.full(pr.n, 1.5))
    rho = spectral_radius(F)
    assert 0.9999 < rho < 1.0 and is_stable(rho)
    return pr, F


def test_shared_solver_is_the_doubling_sum_of_J(near_one):
    pr, F = near_one
    lyap = DiscreteLyapunov(F)
    # the same operations as solve_dlyap, so the same bits, for any order of right-hand sides
    for Q in (pr.Z, pr.M, pr.Theta + pr.X0):
        assert np.array_equal(lyap.solve(Q), solve_dlyap(F, Q))
    assert np.array_equal(lyap.solve(pr.M, transpose=True), solve_dlyap(F.T, pr.M))


@pytest.mark.parametrize("transpose", [False, True])
def test_indefinite_right_hand_sides_near_rho_one(near_one, transpose):
    """The exact Hessian's right-hand sides are rank-2 and indefinite: the residual stays at
    round-off (relative 1e-13 allows a few hundred eps of a sum of ~20 products), and is no
    worse than that of scipy's bilinear-transform solver on the same equation."""
    _, F = near_one
    FF = F.T if transpose else F
    rng = np.random.default_rng(7)
    lyap = DiscreteLyapunov(F)
    for _ in range(3):
        a, b = rng.standard_normal((2, F.shape[0]))
        Q = np.outer(a, b) + np.outer(b, a)
        X = lyap.solve(Q, transpose=transpose)
        res = _rel_residual(FF, X, Q)
        assert res < 1e-13
        Xs = sla.solve_discrete_lyapunov(FF, Q)
        assert res <= _rel_residual(FF, Xs, Q)


def test_unstable_F_raises():
    """The sum of an unstable F overflows: a named error, not an infinite covariance."""
    with np.errstate(over="ignore", invalid="ignore"), \
            pytest.raises(SolverError, match="discrete Lyapunov solve"):
        DiscreteLyapunov(np.array([[1.01]])).solve(np.eye(1))


@pytest.mark.parametrize("transpose", [False, True])
def test_batched_solves_are_the_single_solves(near_one, transpose):
    """solve_many (the exact Hessian's 2n right-hand sides at once) does each right-hand
    side's own iteration: the same bits as one solve at a time."""
    _, F = near_one
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((2, 5, F.shape[0]))
    Qs = np.einsum("ki,kj->kij", a, b)
    Qs = Qs + np.swapaxes(Qs, 1, 2)
    lyap = DiscreteLyapunov(F)
    many = lyap.solve_many(Qs, transpose=transpose)
    assert np.array_equal(many, np.array([lyap.solve(Q, transpose=transpose) for Q in Qs]))
