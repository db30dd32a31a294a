"""The newton solver: exact-Hessian Newton steps where they apply, ipopt-reduced where not.

Agreement with ipopt-reduced over the whole rotor sweep (both families, every rate) is in
``tests/test_design_ipopt.py`` (every registered solver); here: which path a design takes, that
a hand-over gives ipopt-reduced's answer, that the answer is a minimum by J alone (central
differences and perturbations, independent of the adjoint gradient and the Hessian), the
iteration limit and the options.
"""

import numpy as np
import pytest

from optdisc.design import design
from optdisc.errors import ParameterValueError, SolverError, SolverOptionError
from optdisc.families.registry import family_for
from optdisc.fidelity import cost
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


def test_newton_path_reaches_ipopt_reduceds_minimum(rotor):
    """Two-step 30 Hz: every Hessian on the path is positive definite, so Newton's method
    runs alone, in IPOPT's 9 iterations, to its J (1e-12 relative: both stop at
    |g| <= 1e-10 J_ref, J_ref = 0.396 the J of the start, where J - J* is about
    |g|^2 / lambda_min(H), 1e-18; J's own rounding is about 1e-13) and beta (1e-7:
    |g| / lambda_min(H) with lambda_min 0.04)."""
    problem = make_problem(rotor, 30.0, 2)
    ref = design(problem, "ipopt-reduced")
    r = design(problem, "newton")
    assert r.converged and r.solver == "newton"
    assert r.stop_reason == "converged" and [ph.solver for ph in r.phases] == ["newton"]
    assert r.phases[0].reason.startswith("Newton (exact Hessian) converged"), r.message
    assert r.message.startswith(r.phases[0].reason)  # the message renders the fields
    assert r.iterations == ref.iterations == 9
    assert r.J == pytest.approx(ref.J, rel=1e-12)
    assert np.max(np.abs(r.beta - ref.beta)) < 1e-7
    assert [h.iteration for h in r.history] == list(range(10))


def test_newton_answer_is_a_minimum_of_J_itself(rotor):
    """Independent of the adjoint gradient and the exact Hessian: central differences of J
    (step 1e-5, truncation error about 1e-10 times the third derivative) vanish to 1e-7,
    against J's slope of about 1 at the start, and 40 seeded perturbations of size 1e-3
    all raise J."""
    problem = make_problem(rotor, 30.0, 2)
    r = design(problem, "newton")
    h = 1e-5
    fd = np.array([(cost(problem, r.beta + h * e) - cost(problem, r.beta - h * e)) / (2 * h)
                   for e in np.eye(r.beta.size)])
    assert np.max(np.abs(fd)) < 1e-7, fd
    rng = np.random.default_rng(11)
    for _ in range(40):
        d = rng.normal(size=r.beta.size)
        assert cost(problem, r.beta + 1e-3 * d / np.linalg.norm(d)) > r.J


def test_indefinite_hessian_hands_over_to_ipopt_reduced(rotor):
    """One-step 30 Hz: J's Hessian turns indefinite on the Newton path, so the design goes to
    ipopt-reduced from the same start: its answer bit for bit, under this solver's name, with
    the reason and both solvers' iterations."""
    problem = make_problem(rotor, 30.0, 1)
    ref = design(problem, "ipopt-reduced")
    r = design(problem, "newton")
    assert r.converged and r.solver == "newton"
    assert [ph.solver for ph in r.phases] == ["newton", "ipopt-reduced"]
    assert r.phases[0].reason.startswith("J's Hessian is not positive definite")
    assert r.phases[1] == ref.phases[0] and r.stop_reason == ref.stop_reason == "converged"
    assert r.J == ref.J and np.array_equal(r.beta, ref.beta)
    assert r.phases[0].iterations > 0
    assert r.iterations == r.phases[0].iterations + ref.iterations
    assert r.message.startswith(f"newton handed over to ipopt-reduced after "
                                f"{r.phases[0].iterations} iteration(s): {r.phases[0].reason}")
    assert r.lyapunov_solves > ref.lyapunov_solves
    assert [h.iteration for h in r.history] == list(range(len(r.history)))
    with pytest.raises(SolverError, match=r"Newton's method at fs = 30 Hz cannot go on: J's "
                       r"Hessian is not positive definite .*ipopt-reduced"):
        design(problem, "newton", fallback=False)


def test_margin_cases_end_as_ipopt_reduceds(rotor):
    """The free two-step family at 25 Hz converges onto the design margin (ipopt-reduced's
    constrained phase): newton hands it over and returns ipopt-reduced's answer."""
    problem = make_problem(rotor, 25.0, family_for(2, 0))
    ref = design(problem, "ipopt-reduced")
    r = design(problem, "newton")
    assert r.converged and r.phases[0].solver == "newton" and r.phases[1:] == ref.phases
    assert any(n.startswith("on the simulator margin") for n in r.notes), r.notes
    assert r.J == ref.J and np.array_equal(r.beta, ref.beta)


def test_newton_iteration_limit(rotor):
    problem = make_problem(rotor, 30.0, 2)
    r = design(problem, "newton", max_iter=3)
    assert not r.converged and r.stable and r.iterations == 3
    assert r.stop_reason == "iteration-limit" and "iteration limit (3)" in r.stop_detail
    assert len(r.history) == 4
    with pytest.raises(SolverOptionError, match=r"max_iter must be >= 1, got 0"):
        design(problem, "newton", max_iter=0)


def test_newton_options(rotor):
    problem = make_problem(rotor, 30.0, 2)
    with pytest.raises(ParameterValueError, match=r"unknown option 'tol' for solver 'newton'"):
        design(problem, "newton", tol=1e-8)
    # ipopt-reduced's own options hand over at once: the same answer as ipopt-reduced's
    for opts in ({"bounds": (0.0, 1.3)}, {"hessian": "limited-memory"},
                 {"ipopt": {"tol": 1e-9}}):
        r = design(problem, "newton", **opts)
        ref = design(problem, "ipopt-reduced", **opts)
        assert r.phases[0].solver == "newton" and r.phases[0].iterations == 0, opts
        assert "ipopt-reduced's" in r.phases[0].reason and r.start == ref.start, opts
        assert r.J == ref.J and np.array_equal(r.beta, ref.beta), opts
    with pytest.raises(SolverError, match=r"option\(s\) bounds are ipopt-reduced's"):
        design(problem, "newton", bounds=(0.0, 1.3), fallback=False)
    with pytest.raises(ParameterValueError, match=r"hessian must be one of 'auto', 'exact', "
                       r"'limited-memory', got 'bfgs'"):
        design(problem, "newton", hessian="bfgs")
    with pytest.raises(ParameterValueError, match=r"fallback must be true or false, got 'no'"):
        design(problem, "newton", fallback="no")
    seen = []
    r = design(problem, "newton", progress=seen.append)
    assert [rec.iteration for rec in seen] == [h.iteration for h in r.history]


def test_hand_over_names_the_start_it_was_given(rotor):
    """One-step 30 Hz (handed over): the start is the automatic one Newton's method began
    from (a scalar member), not the "given beta0" ipopt-reduced received; a beta0 given is
    named so."""
    problem = make_problem(rotor, 30.0, 1)
    r = design(problem, "newton")
    assert len(r.phases) == 2 and r.start.startswith("scalar member"), r.start
    assert f"start: {r.start}" in r.message
    given = design(problem, "newton", beta0=r.beta0)
    assert given.start == "given beta0", given.start
    assert given.J == r.J
