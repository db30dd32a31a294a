"""Large plants: the default design is well posed (the families' coefficient range), and the
design path's J and Lemma tests agree with their references.

Tolerances. The coefficient range is imposed with IPOPT's bounds unrelaxed, so a coefficient
lies in it exactly; the KKT test of a box-constrained answer allows a gradient of ``1e-6 J``
(IPOPT stops at ``1e-10 J_ref`` on the scaled NLP error; the barrier leaves an active bound's
multiplier, not the gradient, near zero); the same ``1e-6 J`` bounds the KKT residual of an
answer on the margin (its multiplier fitted by least squares). J of the block solve against
the whole-matrix sum: ``1e-12`` relative (both solve the same equations; they differ by
rounding).
"""

from __future__ import annotations

import numpy as np
import pytest

from optdisc.design import design
from optdisc.design.checks import (
    _controllable,
    design_margin,
    lemma_conditions,
    pbh_margins,
)
from optdisc.design.ipopt_reduced import IPOPT_DEFAULTS, ON_BOUND_RTOL, _acceptable_abort
from optdisc.families.base import FAST_MODE_STEP
from optdisc.families.registry import get_family
from optdisc.fidelity import (
    adjoint_state,
    cost,
    evaluate,
    simulator_radius_derivatives,
    value_and_gradient,
)
from optdisc.model.loading import load_plant
from optdisc.numerics.lyapunov import TriangularLyapunov
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

KKT_RTOL = 1e-6


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})
J_RTOL = 1e-12


def _roots(steps: int, beta: float, c: float) -> np.ndarray:
    """The formula's roots on ``x' = lambda x``, ``lambda dt = -c``."""
    if steps == 1:
        return np.array([1.0 - beta * c])
    return np.roots([1.0, -(1.0 - beta * c), c * (1.0 - beta)])


@pytest.mark.parametrize("steps", [1, 2])
def test_coefficient_range_is_the_fast_mode_stability_interval(steps):
    """Inside the range the scalar formula is stable on every decaying mode up to
    ``FAST_MODE_STEP``; just outside it is not at ``FAST_MODE_STEP``."""
    lo, hi = get_family(steps).coefficient_range()
    for beta in np.linspace(lo, hi, 41)[1:-1]:
        for c in np.linspace(1e-3, FAST_MODE_STEP, 50):
            assert np.max(np.abs(_roots(steps, beta, c))) < 1.0, (beta, c)
    for beta in (lo - 1e-6, hi + 1e-6):
        assert np.max(np.abs(_roots(steps, beta, FAST_MODE_STEP))) > 1.0, beta
    # the classical members lie inside
    for member in get_family(steps).members:
        assert lo < member.beta < hi


def _assert_kkt_on_the_range(problem, r):
    """``r`` converged, every coefficient in the range, a KKT point of J on it (the
    coefficients within the barrier's distance of a bound are ``r.on_bounds``), the simulator
    radius inside the margin."""
    lo, hi = problem.family.coefficient_range()
    assert r.converged and r.stable, r.message
    assert np.all(r.beta >= lo) and np.all(r.beta <= hi)
    assert r.bounds == (lo, hi) and r.on_bounds  # the range is active: J alone runs away
    assert r.simulator_spectral_radius <= 1.0 - design_margin(problem)
    _, g = value_and_gradient(problem, adjoint_state(problem, r.beta))
    tol = KKT_RTOL * r.J
    near = ON_BOUND_RTOL * (hi - lo)  # as the result's on_bounds (the barrier's distance)
    at_lo, at_hi = r.beta - lo <= near, hi - r.beta <= near
    free = ~(at_lo | at_hi)
    assert r.on_bounds == tuple(np.array(r.parameter_names)[~free])
    assert np.all(np.abs(g[free]) <= tol), np.max(np.abs(g[free]))
    assert np.all(g[at_lo] >= -tol) and np.all(g[at_hi] <= tol)


@pytest.mark.parametrize("n", [25, 50])
def test_large_plant_default_design_is_well_posed(n, benchmark_plants):
    """The default design of the benchmark's random plants (50 Hz, two-step), whose first
    phase leaves the range: the margin phase with the range, a KKT point on it."""
    problem = make_problem(benchmark_plants(n), 50.0, 2)
    r = design(problem)
    _assert_kkt_on_the_range(problem, r)
    assert "an iterate left the coefficient range" in r.phases[0].reason


def test_margin_phase_that_leaves_the_range_runs_again_with_it(benchmark_plants):
    """A first phase handed over for the margin's sake: its margin phase runs without the
    range, an iterate leaves it, and the margin phase runs again with it (a 6-state random
    plant, one-step, 5 Hz)."""
    problem = make_problem(benchmark_plants(6, seed=3), 5.0, 1)
    r = design(problem)
    _assert_kkt_on_the_range(problem, r)
    assert [p.solver for p in r.phases] == ["ipopt-reduced"] + [
        "ipopt-reduced (margin constraint)"] * 2
    assert "coefficient range" not in r.phases[0].reason
    assert r.phases[1].reason.startswith("an iterate left the coefficient range")
    assert r.iterations == sum(p.iterations for p in r.phases)


@pytest.mark.parametrize("steps,fs", [(1, 30.0), (2, 30.0), (2, 20.0)])
def test_range_not_imposed_where_j_has_a_minimizer_inside(rotor, steps, fs):
    """The rotor's designs converge in the first phase, inside the range: no range imposed,
    the same answer as J's unconstrained minimizer."""
    problem = make_problem(rotor, fs, steps)
    r = design(problem)
    lo, hi = problem.family.coefficient_range()
    assert r.converged and [p.solver for p in r.phases] == ["ipopt-reduced"], r.message
    assert r.bounds == () and r.on_bounds == ()
    assert np.all(r.beta > lo) and np.all(r.beta < hi)


def test_block_j_equals_whole_matrix_j(benchmark_plants):
    """J of the design path (block by block, the exact block's equation solved once per
    problem) equals J of the whole-matrix sum that every result reports."""
    problem = make_problem(benchmark_plants(25), 50.0, 2)
    beta = np.linspace(1.0, 1.6, problem.n_params)
    st = adjoint_state(problem, beta)
    assert isinstance(st.lyapunov, TriangularLyapunov)
    ref = evaluate(problem, beta).J
    assert abs(cost(problem, beta) - ref) <= J_RTOL * ref
    assert abs(value_and_gradient(problem, st)[0] - ref) <= J_RTOL * ref


@pytest.mark.parametrize("steps,n", [(1, 32), (2, 25)])
def test_lemma_conditions_equal_the_margins_test(benchmark_plants, steps, n):
    """The Lemma's tests that stop at the first failing eigenvalue (sizes above the batched
    SVD's) give the conditions of every eigenvalue's margin."""
    p = make_problem(benchmark_plants(n), 50.0, steps)
    beta = np.full(p.n_params, 1.2)
    F = p.phibar(beta)
    assert F.shape[0] > 64  # the per-eigenvalue path
    full = (_controllable(pbh_margins(F, p.Z)[0], F.shape[0]),
            _controllable(pbh_margins(F.T, p.M)[0], F.shape[0]))
    assert lemma_conditions(p, beta) == full


def test_margin_design_from_the_default_start_is_a_kkt_point(rotor):
    """The rotor's two-step order-0 family at 35 Hz from the default start ends on the
    margin (the margin phase's certified stop and its Newton steps there): the answer is a
    KKT point of J on the margin (gradient of J plus a non-negative multiplier times the
    radius gradient below ``KKT_RTOL J``)."""
    problem = make_problem(rotor, 35.0, "2-step-order0")
    r = design(problem)
    assert r.converged and r.stable, r.message
    top = 1.0 - design_margin(problem)
    rho, drho, _ = simulator_radius_derivatives(problem, r.beta)
    assert rho <= top
    _, g = value_and_gradient(problem, adjoint_state(problem, r.beta))
    lam = -float(g @ drho) / float(drho @ drho)
    assert lam >= 0.0
    assert np.max(np.abs(g + lam * drho)) <= KKT_RTOL * r.J


def _stats(status, du, pr, mu):
    return {"return_status": status,
            "iterations": {"inf_du": [1.0, du], "inf_pr": [0.0, pr], "mu": [0.1, mu]}}


def test_acceptable_abort_judges_the_last_iterate():
    """Only a line-search abort whose last iterate meets IPOPT's acceptable tolerances is
    accepted (each tolerance failing alone refuses it; other statuses are never judged)."""
    opts = IPOPT_DEFAULTS
    tol = opts["acceptable_tol"]
    assert _acceptable_abort(_stats("Error_In_Step_Computation", 0.5 * tol, 0.0, 1e-9), opts)
    for du, pr, mu in ((2 * tol, 0.0, 1e-9), (0.5 * tol, 1e-6, 1e-9), (0.5 * tol, 0.0, 2 * tol)):
        assert not _acceptable_abort(_stats("Error_In_Step_Computation", du, pr, mu), opts)
    assert not _acceptable_abort(_stats("Restoration_Failed", 0.0, 0.0, 1e-9), opts)
    assert not _acceptable_abort({"return_status": "Error_In_Step_Computation"}, opts)


def test_range_holds_the_start_beyond_ipopts_bound_push():
    """A start outside the range, or within IPOPT's bound push (1e-2 max(1, |bound|)) of it,
    gets a bound twice that push beyond it, so IPOPT does not move the start: at 5 Hz the
    Aerosonde's envelope start has a coefficient of 4.17 (beyond 3.5), and a start moved by the
    push left the stable region before the first iteration (Invalid_Number_Detected)."""
    from optdisc.design.ipopt_reduced import coefficient_range
    from optdisc.design.objective import as_objective

    problem = make_problem(load_plant("rotor"), 30.0, 2)
    lo, hi = coefficient_range(as_objective(problem), [1.5, 3.499, 4.2, -2.0])
    r0, r1 = get_family(2).coefficient_range()
    np.testing.assert_array_equal(lo[:3], r0)  # inside, or beyond the upper bound only
    np.testing.assert_array_equal(hi[:1], r1)
    assert hi[1] == pytest.approx(3.499 + 2e-2 * 3.499) and hi[2] == pytest.approx(4.2 * 1.02)
    assert lo[3] == pytest.approx(-2.0 - 2e-2 * 2.0) and hi[3] == r1


def test_envelope_design_from_a_start_beyond_the_range_converges():
    """The Aerosonde's two-point envelope at 5 Hz (sum of J) starts beyond the range in one
    coefficient and converges inside its margin."""
    from optdisc.envelope import design_envelope, make_envelope

    ep = make_envelope("aerosonde", {"Va": [20.0, 35.0]}, 5.0, 2)
    res = design_envelope(ep, "sum")
    assert res.converged, res.message
    assert all(p.stable for p in res.points)
