"""J far smaller than the terms of its trace: the error estimate of ``evaluate`` against an
extended-precision solve of the same data.

On the 50-state plant of ``benchmarks/bench_design.py`` at 50 Hz (augmented size 155) J is
7e3 (AB2) to 3e4 (the box design) times smaller than the sum of the magnitudes of the terms
of ``tr(P M)``. The reference sums the same doubling series and the same trace in numpy's
long double (64-bit mantissa on x86-64, eps 1.1e-19) from the same double-precision Phi_bar,
M and X0, so it measures the error of the solve and the trace, the part of J's error that the
estimate covers (the module docstring of ``optdisc.fidelity``). The estimate must bound it,
and stay inside the 1e-9 guard.
"""

from __future__ import annotations

import numpy as np
import pytest

from optdisc.design import design
from optdisc.fidelity import ACCURACY_RTOL, evaluate
from optdisc.problem import make_problem

pytestmark = pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18,
                                reason="long double is not extended precision here")


def _long_double_J(problem, beta):
    """alpha * tr(P_t M) with P_t = sum_k F^k X0 F^kT (the default environment: alpha = 1, no
    noise), doubling and trace in long double."""
    ec = problem.error_coordinates
    F = problem.phibar_error(beta).astype(np.longdouble)
    X = ec.X0.astype(np.longdouble)
    for _ in range(64):
        X_next = X + F @ X @ F.T
        F = F @ F
        if np.array_equal(X_next, X):
            break
        X = X_next
    return np.sum(X * ec.M.astype(np.longdouble))


@pytest.fixture(scope="module")
def problem(benchmark_plant):
    pr = make_problem(benchmark_plant, 50.0, 2)
    assert pr.env.alpha == 1.0 and not np.any(pr.error_coordinates.Theta)
    return pr


def _check(problem, beta):
    fid = evaluate(problem, beta)
    ref = _long_double_J(problem, beta)
    err = float(abs(np.longdouble(fid.J) - ref))
    assert err <= fid.J_error_bound, (err, fid.J_error_bound)
    assert fid.J_error_bound <= ACCURACY_RTOL * fid.J
    return err / fid.J


def test_estimate_bounds_the_solve_error_at_ab2(problem):
    assert _check(problem, np.full(50, 1.5)) < 1e-12


def test_box_design_passes_the_guard(problem):
    """The box design's answer: J 3e4 times smaller than its terms. A trace rounding term of
    N eps times their magnitude (1.07e-9 J) refused it; summed with one rounding, its error
    estimate is 1.5e-11 J, and the long-double J agrees to 2e-13."""
    r = design(problem, "ipopt-reduced", bounds=(0.0, 3.0))
    assert r.converged and r.stable
    assert _check(problem, r.beta) < 1e-11
