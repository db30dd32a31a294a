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
from optdisc.errors import NumericalAccuracyError
from optdisc.families.registry import family_for
from optdisc.fidelity import ACCURACY_RTOL, adjoint_state, cost, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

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


#: An iterate of the rotor's four-step design with full coefficient matrices at 30 Hz, where
#: ``optdisc design rotor --fs 30 --steps 4 --structure full`` ended (after minutes) and its
#: answer was refused: Phi_bar has entries of 7e4 and transients |Phi_bar^k| of 4e8 before
#: its radius 0.99967 takes over, so J loses digits that no double-precision solve keeps.
NONNORMAL_BETA = [
    -0.5929248028548856, -0.19547061853228576, 0.312943137011531, -0.4249418529254026,
    0.019229597528021843, -0.796696932894359, -0.05289983104238113, 0.10947454417550238,
    -0.27816478057495486, -0.057101144820789256, 0.14078964646119185, -0.1614635525279273,
    0.10602509867764404, 0.18575655461918314, -0.10951451236106718, -0.7380680608924924,
    -0.9653673849921449, 0.040013782072660965, -0.04496518089140268, -0.14586473218961157,
    0.03412095702804509, -0.31494953113246127, -0.08196275713931794, 0.3555147831174868,
    -0.33521159200707357, 0.011941792109285636, -0.13322510870404086, -0.045606584248892766,
    0.24610761571904388, -0.17499501457006336, -0.23290686622814813, -1.4979147612498493,
    -1.0515466047878785, 0.07583011736338585, -0.06806649606891581, 0.15825293967055173,
    -0.03951621583493431, 0.3174462386853413, -0.16875176851721768, 0.32953668116759616,
    -0.24588972284777566, 0.030735063972957055, -0.36716936821037327, 0.05518713300359151,
    0.3044510645755347, 0.17560438225609837, -0.33517065054219997, 1.1612583136843087
]


def test_an_iterate_whose_J_is_inaccurate_is_refused_on_the_design_path():
    """The residuals are at rounding level, but J in double precision is off by 1e-6
    relative (against the long-double sum): the design path refuses the iterate as evaluate
    refuses it (the solvers then cut their step back), instead of computing on to an answer
    refused at the end."""
    problem = make_problem(load_plant("rotor"), 30.0, family_for(4, None, "full"))
    assert problem.env.alpha == 1.0 and not np.any(problem.error_coordinates.Theta)
    beta = np.array(NONNORMAL_BETA)
    ref = float(_long_double_J(problem, beta))
    J = cost(problem, beta)  # the residual-checked J alone
    assert abs(J - ref) > 10 * ACCURACY_RTOL * ref
    for compute in (adjoint_state, evaluate):
        with pytest.raises(NumericalAccuracyError, match=r"is accurate only to .*, limit 1e-09\); "
                                                         r"the mode of Phi_bar closest"):
            compute(problem, beta)
