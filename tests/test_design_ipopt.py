"""IPOPT designs (reduced and full space) against the paper's algorithm: the rotor sweep,
random plants, the exact reduced Hessian, stability handling and failures."""

import re

import numpy as np
import pytest

from optdisc.design import SOLVERS, design
from optdisc.design.checks import design_margin
from optdisc.design.ipopt_reduced import ON_BOUND_RTOL, barrier_start
from optdisc.errors import SolverError, UnstableDesignError
from optdisc.families.registry import family_for
from optdisc.fidelity import (
    STABILITY_MARGIN,
    cost,
    cost_and_gradient,
    evaluate,
    exact_hessian,
    simulator_radius_derivatives,
)
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

#: Required agreement in J between solvers.
J_RTOL = 1e-6
RATES = (18, 20, 22, 25, 28, 30, 32, 35, 40, 45, 50, 60)
ALL = tuple(SOLVERS)  # paper, ipopt (full space), ipopt-reduced, newton


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


@pytest.mark.slow
def test_rotor_sweep_all_solvers_agree(rotor):
    """Every rate, both formulas, every solver from its default start: stable and J within
    1e-6 relative of the best. (One test: ~1 min, dominated by the paper's algorithm.)"""
    worst = 0.0
    for steps in (1, 2):
        for fs in RATES:
            problem = make_problem(rotor, float(fs), steps)
            res = {s: design(problem, s) for s in ALL}
            for s, r in res.items():
                assert r.stable and r.spectral_radius < 1 - STABILITY_MARGIN, (s, fs, steps)
                assert r.converged, (s, fs, steps, r.message)
            # the margin is inactive on the paper's families; where the unconstrained phase
            # ran cleanly (no trial point refused) it is the answer: at 30 Hz two-step
            red = res["ipopt-reduced"]
            assert not _on_margin(red), (fs, steps, red.notes)
            if (fs, steps) == (30, 2):
                assert [p.solver for p in red.phases] == ["ipopt-reduced"], red.message
            Js = np.array([r.J for r in res.values()])
            spread = (Js.max() - Js.min()) / Js.min()
            worst = max(worst, spread)
            assert spread <= J_RTOL, (fs, steps, {s: r.J for s, r in res.items()})
    assert worst > 0  # the solvers are independent: they never agree to the last bit


@pytest.mark.parametrize("n,m,steps", [(2, 1, 2), (3, 2, 2), (4, 1, 1), (6, 2, 2)])
def test_random_plants_all_solvers_agree(n, m, steps, random_stable_plant):
    rng = np.random.default_rng(7000 + 100 * n + 10 * m + steps)
    problem = make_problem(random_stable_plant(rng, n, m), 20.0, steps)
    res = {s: design(problem, s) for s in ALL}
    Js = np.array([r.J for r in res.values()])
    assert (Js.max() - Js.min()) / Js.min() <= J_RTOL, {s: r.J for s, r in res.items()}
    for s, r in res.items():
        assert r.stable and r.converged, (s, r.message)
        # stationary: |grad| tiny against J (the adjoint gradient itself is accurate to
        # ~1e-13 here)
        assert r.gradient_norm <= 1e-6 * (1 + r.J), (s, r.gradient_norm)


def test_exact_reduced_hessian_matches_central_differences(rotor):
    problem = make_problem(rotor, 35.0, 2)
    b = np.array([1.07, 1.81, 1.53, 1.56])
    H, _ = exact_hessian(problem, b)
    h = 1e-5  # central differences of the adjoint gradient: error O(h^2) ~ 1e-10
    fd = np.column_stack([
        (cost_and_gradient(problem, b + h * e).gradient
         - cost_and_gradient(problem, b - h * e).gradient) / (2 * h)
        for e in np.eye(4)])
    assert np.max(np.abs(H - fd)) <= 1e-7 * np.max(np.abs(H))
    assert np.allclose(H, H.T)
    # and it is not the Eq. (65) matrix (which freezes P and L)
    assert np.max(np.abs(H - cost_and_gradient(problem, b).hessian)) > 0.1


def test_reduced_limited_memory_agrees(rotor):
    problem = make_problem(rotor, 35.0, 2)
    a = design(problem, "ipopt-reduced")
    b = design(problem, "ipopt-reduced", hessian="limited-memory")
    assert abs(a.J - b.J) / a.J <= J_RTOL
    assert b.stable and b.converged


def test_reduced_cuts_back_unstable_trial_points_and_keeps_the_margin(rotor):
    """Free two-step family, 25 Hz, from the one-step optimum embedded: J falls towards a
    formula with an undamped mode (B0 + B1 of the flap rate -> 0), so the margin constraint
    ends active. On the way IPOPT's trial points land on unstable beta (the callback reports
    inf and IPOPT backtracks). The answer is stable, converged, on the margin (its simulator
    radius in [1 - 1.5 margin, 1 - margin]), and evaluates to the reported J."""
    one = design(make_problem(rotor, 25.0, 1), "ipopt-reduced")
    problem = make_problem(rotor, 25.0, family_for(steps=2, order=0))
    r = design(problem, "ipopt-reduced", beta0=np.concatenate([one.beta, np.zeros(4)]))
    n_unstable = int(re.search(r"(\d+) trial point\(s\) unstable", r.stop_detail).group(1))
    assert n_unstable > 0
    assert r.stable and r.converged
    assert _on_margin(r), r.notes
    # the constraint came in a second phase, after a trial point beyond the margin
    assert _constrained_phase(r) and "beyond the design margin" in r.phases[0].reason
    margin = design_margin(problem)  # (1 - exp(-0.694 / 25)) / 100 = 2.7e-4
    assert 2.6e-4 < margin < 2.8e-4
    assert 1.0 - 1.5 * margin <= r.simulator_spectral_radius <= 1.0 - margin + 1e-10
    assert r.J < one.J  # the larger family is better, and J stays within the guard
    fid = evaluate(problem, r.beta)
    assert fid.J == r.J and fid.J_error_bound <= 1e-9 * fid.J
    B = np.asarray(problem.family.coefficients(r.beta, 4))
    # flap rate (state 1): B0 and B1 (about 0.44 each) cancel to within 1e-3, the direction
    # that leaves the mode undamped (its distance from z = 1 is proportional to the sum)
    assert abs(B[0, 1]) > 0.1 and abs(B[0, 1] + B[1, 1]) < 1e-3


def test_an_active_margin_takes_the_constrained_phase(rotor):
    """Two-step at 30 Hz with a margin of 0.03: the unconstrained optimum (simulator radius
    above 0.97) lies beyond it, so the first phase gives way to the constrained NLP, whose
    answer sits on the margin, with a J above the unconstrained one; a step from it towards
    the unconstrained optimum lowers J but leaves the margin."""
    problem = make_problem(rotor, 30.0, 2)
    free = design(problem, "ipopt-reduced")
    assert free.simulator_spectral_radius > 0.97
    r = design(problem, "ipopt-reduced", margin=0.03)
    assert r.converged and _constrained_phase(r)
    assert _on_margin(r), r.notes
    assert 0.97 - 1e-4 <= r.simulator_spectral_radius <= 0.97 + 1e-9
    assert r.J > free.J
    # towards the unconstrained optimum J falls but the radius leaves the margin
    towards = r.beta + 0.1 * (free.beta - r.beta)
    fid = evaluate(problem, towards)
    assert fid.J < r.J and fid.simulator_spectral_radius > 0.97


def test_paper_algorithm_stops_at_the_margin(rotor):
    """The paper's algorithm rejects steps beyond the margin like unstable ones and reports
    that it has no constraint step (not converged) when the margin stops it."""
    one = design(make_problem(rotor, 25.0, 1), "ipopt-reduced")
    problem = make_problem(rotor, 25.0, family_for(steps=2, order=0))
    r = design(problem, "paper", beta0=np.concatenate([one.beta, np.zeros(4)]), max_iter=300)
    assert r.stable and r.simulator_spectral_radius <= 1.0 - design_margin(problem) + 1e-10
    assert r.J < one.J


@pytest.mark.parametrize("solver", ["ipopt-reduced", "ipopt"])
def test_ipopt_failure_status_in_message(rotor, solver):
    problem = make_problem(rotor, 30.0, 2)
    with pytest.raises(SolverError, match="Maximum_CpuTime_Exceeded"):
        design(problem, solver, ipopt={"max_cpu_time": 1e-6})


def test_first_phase_takes_tiny_newton_steps_whole(rotor):
    """Rotor one-step at 30 Hz: the first phase ends cleanly, within 14 iterations, at IPOPT's
    tol on J / J_ref; IPOPT's default tiny_step_tol (no step taken whole) takes no fewer
    iterations to the same minimum. The answer is the same minimum: J agrees with the
    full-space solver's (independent iterations) to 1e-12, and the gradient is at IPOPT's
    tol times J_ref (J at the start)."""
    problem = make_problem(rotor, 30.0, 1)
    r = design(problem, "ipopt-reduced")
    assert r.converged and not _constrained_phase(r), r.message
    assert r.iterations <= 14, [(h.iteration, h.J, h.gradient_norm) for h in r.history]
    assert r.gradient_norm <= 1e-10 * cost(problem, r.beta0)
    old = design(problem, "ipopt-reduced", ipopt={"tiny_step_tol": 10 * np.finfo(float).eps})
    assert old.converged and old.iterations >= r.iterations, (old.iterations, r.iterations)
    assert abs(old.J - r.J) <= 1e-13 * r.J
    full = design(problem, "ipopt")
    assert abs(r.J - full.J) <= 1e-12 * full.J, (r.J, full.J)


@pytest.mark.parametrize("fs,steps", [(18.0, 3), (25.0, 2)])
def test_free_families_converge_onto_the_margin(rotor, fs, steps):
    """The free (order 0) families at low rates: the answer lies on the margin, and it is a
    KKT point of min J s.t. rho_sim <= 1 - margin, checked here from the adjoint gradient
    and the radius's perturbation gradient (not from IPOPT's own figures): a positive
    multiplier and a stationarity residual at rounding level. With IPOPT's default barrier
    start the second phase ended at an unstable beta after 3000 iterations (18 Hz, three
    steps) and took 1562 iterations (25 Hz, two steps)."""
    problem = make_problem(rotor, fs, family_for(steps, 0))
    r = design(problem, "ipopt-reduced")
    assert r.converged and _constrained_phase(r), r.message
    assert r.iterations <= 400, r.iterations
    gap = 1.0 - design_margin(problem) - r.simulator_spectral_radius
    assert 0.0 <= gap <= 1e-8, gap
    g = cost_and_gradient(problem, r.beta, with_hessian=False).gradient
    rho, drho, _ = simulator_radius_derivatives(problem, r.beta)
    lam = -float(drho @ g) / float(drho @ drho)
    assert lam > 0.0
    assert np.max(np.abs(g + lam * drho)) <= 1e-8 * max(1.0, np.max(np.abs(g)))


def test_barrier_start_is_relative_to_J_with_ipopts_floor():
    assert barrier_start(3.0) == pytest.approx(3e-4, rel=1e-15)
    assert barrier_start(0.0) == 1e-11 and barrier_start(1e-9) == 1e-11


def test_diverging_coefficients_are_reported(rotor):
    """The free two-step family at 20 Hz: J keeps falling along the margin as two
    coefficients grow without bound (past 2000 with J still falling, when let run); the
    design stops where they pass DIVERGING_BETA and says so."""
    problem = make_problem(rotor, 20.0, family_for(2, 0))
    with pytest.raises(SolverError, match=r"coefficients diverge \(\|beta\| beyond 1000 "
                       r".*found no minimizer.*bounds=\(-3, 3\)"):
        design(problem, "ipopt-reduced")
    r = design(problem, "ipopt-reduced", bounds=(-3.0, 3.0))
    assert r.converged and r.stable and np.all(np.abs(r.beta) <= 3.0)


def test_iteration_limit(rotor):
    problem = make_problem(rotor, 30.0, 2)
    r = design(problem, "ipopt-reduced", max_iter=1)
    assert not r.converged and r.stop_reason == "iteration-limit" and r.stable
    assert "Maximum_Iterations_Exceeded" in r.stop_detail
    # the full-space solver likewise returns its last iterate, not converged
    r = design(problem, "ipopt", max_iter=1)
    assert not r.converged and r.stop_reason == "iteration-limit" and r.stable
    assert "Maximum_Iterations_Exceeded" in r.stop_detail


def _message_eigenvalues(note: str) -> tuple[float, float]:
    m = re.search(r"eigenvalues (\S+) to ([^)]+)\)", note)
    return float(m.group(1)), float(m.group(2))


def _curvature(r) -> str:
    """The note on J's Hessian at an unconverged last iterate."""
    (note,) = [n for n in r.notes if n.startswith("J's Hessian at the last iterate")]
    return note


def _on_margin(r) -> bool:
    return any(n.startswith("on the simulator margin") for n in r.notes)


def _constrained_phase(r) -> bool:
    """The design went through the phase with the margin constraint (and ended with it, or
    with the Newton steps on the active margin that follow its certificate)."""
    names = [p.solver for p in r.phases]
    return names[-1:] == ["ipopt-reduced (margin constraint)"] or names[-2:] == [
        "ipopt-reduced (margin constraint)", "margin Newton"]


def test_iteration_limit_names_the_curvature_there(rotor):
    """An unconverged design says what J's exact Hessian at its last iterate shows. Two-step
    30 Hz after 3 iterations: positive definite, and continuing from there converges;
    one-step 30 Hz after 5: indefinite. The eigenvalues in the message are checked against
    the Hessian recomputed at the returned beta (3 significant digits, as printed)."""
    two = make_problem(rotor, 30.0, 2)
    r = design(two, "ipopt-reduced", max_iter=3)
    assert not r.converged and "is positive definite" in _curvature(r)
    w = np.linalg.eigvalsh(exact_hessian(two, r.beta)[0])
    assert np.allclose(_message_eigenvalues(_curvature(r)), (w[0], w[-1]), rtol=5e-3)
    assert w[0] > 0.0
    assert design(two, "ipopt-reduced", beta0=r.beta).converged
    one = make_problem(rotor, 30.0, 1)
    r = design(one, "ipopt-reduced", max_iter=5)
    assert not r.converged and "is indefinite (1 of 4 eigenvalues negative" in _curvature(r)
    w = np.linalg.eigvalsh(exact_hessian(one, r.beta)[0])
    assert np.allclose(_message_eigenvalues(_curvature(r)), (w[0], w[-1]), rtol=5e-3)
    assert np.sum(w < 0.0) == 1


def test_iteration_limit_on_the_box_names_no_curvature(rotor):
    """With coefficients on the box, J's Hessian alone does not tell a minimizer: an
    unconverged box design names the coefficients on the bounds, calls it no optimum and
    says nothing of the curvature (two-step 30 Hz, box (0, 1.3), 6 iterations: two
    coefficients there; the optimum has three)."""
    problem = make_problem(rotor, 30.0, 2)
    r = design(problem, "ipopt-reduced", max_iter=6, bounds=(0.0, 1.3))
    assert not r.converged and len(r.on_bounds) == 2 and r.bounds == (0.0, 1.3)
    assert set(r.on_bounds) <= set(r.parameter_names)
    assert "coefficient(s) on the bounds (0, 1.3)" in r.message  # rendered from the fields
    assert "optimum" not in r.message and not r.notes


def test_iteration_limit_names_an_ill_conditioned_hessian(rotor, monkeypatch):
    """The ill-conditioned branch of the curvature note (no rotor design stops on one within
    a test's budget): the Hessian is replaced by one whose eigenvalues span 1e-9 to 1."""
    from optdisc.design import objective

    monkeypatch.setattr(objective, "hessian_at",
                        lambda problem, state: np.diag([1e-9, 1e-3, 0.1, 1.0]))
    r = design(make_problem(rotor, 30.0, 2), "ipopt-reduced", max_iter=3)
    assert "is ill-conditioned (eigenvalues 1e-09 to 1)" in _curvature(r)
    assert "narrow valley" in _curvature(r)


@pytest.mark.parametrize("solver", ["ipopt-reduced", "ipopt"])
def test_unstable_beta0(rotor, solver):
    problem = make_problem(rotor, 30.0, 2)
    with pytest.raises(UnstableDesignError, match=r"spectral radius 1\.024"):
        design(problem, solver, beta0=[1.5] * 4)
    r = design(problem, solver, beta0=[1.5] * 4, auto_start=True)
    assert r.stable and r.converged


def test_reduced_box_bounds_kkt(rotor):
    # rotor one-step at 18 Hz: the unbounded optimum has a coefficient outside (0, 3), so the
    # box is active. Check the box-constrained optimum by its KKT conditions with the exact
    # adjoint gradient: interior components stationary, components on a bound pushing outward.
    problem = make_problem(rotor, 18.0, 1)
    free = design(problem, "ipopt-reduced")
    assert free.on_bounds == () and "bounds" not in free.message  # unbounded: none
    r = design(problem, "ipopt-reduced", bounds=(0.0, 3.0))
    assert r.converged and r.stable and r.on_bounds and r.bounds == (0.0, 3.0)
    assert np.any((free.beta < 0.0) | (free.beta > 3.0))  # why the box is active here
    assert np.all((r.beta >= 0.0) & (r.beta <= 3.0))
    assert r.J >= free.J  # a box cannot do better than the unbounded optimum
    g = cost_and_gradient(problem, r.beta, with_hessian=False).gradient
    tol = ON_BOUND_RTOL * 3.0  # as ipopt_reduced._at_bounds
    lower, upper = r.beta <= tol, r.beta >= 3.0 - tol
    inner = ~(lower | upper)
    assert np.any(lower | upper)
    assert r.on_bounds == tuple(np.array(r.parameter_names)[lower | upper])
    # interior: same gradient test as the unbounded designs (IPOPT tol 1e-10 on the
    # gradient's infinity norm, plus the barrier's influence near the box: 1e-8 * J)
    assert np.all(np.abs(g[inner]) <= 1e-8 * r.J + 1e-10)
    assert np.all(g[lower] > 0.0) and np.all(g[upper] < 0.0)


def test_reduced_bounds_bad_input(rotor):
    from optdisc.errors import ParameterValueError

    problem = make_problem(rotor, 35.0, 2)
    for bad in ((1.0, 0.0), (0.0, float("inf")), "0,3", (1.0,)):
        with pytest.raises(ParameterValueError, match="bounds"):
            design(problem, "ipopt-reduced", bounds=bad)
    with pytest.raises(ParameterValueError, match=r"outside the bounds \(0, 1\)"):
        design(problem, "ipopt-reduced", beta0=[1.5] * 4, bounds=(0.0, 1.0))


def _same(a, b):
    assert np.array_equal(a.beta, b.beta) and a.J == b.J and a.iterations == b.iterations
    assert [h.J for h in a.history] == [h.J for h in b.history]


def test_cached_first_phase_serves_later_designs_of_the_shape(rotor):
    """The first phase's nlpsol is built once per problem shape: a design on the cached solver
    (the same problem again, or another problem of the shape) gives bit for bit the answer
    of a design on a freshly built one."""
    from optdisc.design import ipopt_reduced

    p30, p40 = make_problem(rotor, 30.0, 2), make_problem(rotor, 40.0, 2)
    ipopt_reduced.clear_cache()
    cold30 = design(p30, "ipopt-reduced")
    assert len(ipopt_reduced._FIRST_PHASES) == 1
    ipopt_reduced.clear_cache()
    cold40 = design(p40, "ipopt-reduced")
    # both on the solver built for p40
    warm30, warm40 = design(p30, "ipopt-reduced"), design(p40, "ipopt-reduced")
    assert len(ipopt_reduced._FIRST_PHASES) == 1
    _same(cold30, warm30)
    _same(cold40, warm40)
    assert cold30.J != cold40.J
    # the cached solver holds no reference to the last problem after the design
    (phase,) = ipopt_reduced._FIRST_PHASES.values()
    assert phase.values.oracle is None and phase.itcb.history is None


def test_designs_in_threads_do_not_share_a_first_phase(rotor):
    """Designs running at once in several threads each get a first phase of their own (the
    cached one is locked while in use) and the answers of designs run one at a time."""
    from concurrent.futures import ThreadPoolExecutor

    problems = [make_problem(rotor, fs, 2) for fs in (25.0, 30.0, 35.0, 40.0)]
    alone = [design(p, "ipopt-reduced") for p in problems]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(lambda p: design(p, "ipopt-reduced"), problems * 2))
    for a, b in zip(alone * 2, together):
        _same(a, b)
