"""Multi-point (envelope) designs, their CLI, schedules and the bad input they refuse."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import scipy.optimize as sopt

import optdisc
from optdisc.cli import main
from optdisc.design.registry import envelope_solvers
from optdisc.envelope import (
    ScheduleWarning,
    design_envelope,
    design_schedule,
    envelope_grid,
    evaluate_envelope,
    make_envelope,
)
from optdisc.errors import (
    ConfigError,
    NoStableStartError,
    ParameterValueError,
    TrimError,
    UnknownParameterError,
    UnstablePlantError,
)
from optdisc.families.registry import family_for
from optdisc.fidelity import cost_and_gradient

WEIGHTS = (12000.0, 16400.0, 22000.0)

TOY = '''
import casadi as ca
from optdisc import Parameter, Plant, TrimSpec, resolve_parameters
PARAMETERS = (Parameter("a", 1.0, "1/s", "pole"), Parameter("c", 1.0, "", "trim target"))
def make_plant(**overrides):
    p = resolve_parameters(PARAMETERS, overrides)
    a, c = p["a"].value, p["c"].value
    x = ca.SX.sym("x")
    u = ca.SX.sym("u")
    return Plant(states=x, inputs=u, rhs=-a * x + u, outputs=x, name="toy", parameters=p,
                 state_names=("x",), input_names=("u",),
                 trim=TrimSpec(guess={"u": 1.0}, equations={"level": u * u - c}))
'''


@pytest.fixture
def toy(tmp_path):
    """xdot = -a x + u, y = x; trimmed at u^2 = c (no trim for c < 0, unstable for a < 0)."""
    path = tmp_path / "toy.py"
    path.write_text(TOY)
    return str(path)


def run_json(capsys, argv):
    code = main(argv + ["--json"])
    out = capsys.readouterr().out
    return code, json.loads(out)


@pytest.fixture(scope="module")
def rotor_envelope():
    return make_envelope("rotor", {"W": list(WEIGHTS)}, 30.0)


@pytest.fixture(scope="module")
def hover_beta():
    return optdisc.design(optdisc.make_problem(optdisc.load_plant("rotor"), 30.0, 2)).beta


def _cli_point_J(capsys, W, beta):
    code, out = run_json(capsys, ["evaluate", "rotor", "--fs", "30", "--set", f"W={W!r}",
                                  "--beta", ",".join(repr(float(b)) for b in beta)])
    assert code == 0 and out["stable"]
    return out["J"]


@pytest.mark.parametrize("objective", ["sum", "max"])
def test_cli_envelope_design_matches_pointwise_evaluate_and_beats_hover(capsys, objective,
                                                                         hover_beta):
    code, res = run_json(capsys, ["design", "rotor", "--fs", "30", "--envelope",
                                  "W=12000,16400,22000", "--objective", objective])
    assert code == 0
    assert res["converged"] and res["stable"] and res["objective"] == objective
    assert [p["parameters"] for p in res["points"]] == [{"W": w} for w in WEIGHTS]
    Js = []
    for p in res["points"]:
        assert p["stable"] and p["spectral_radius"] < 1 and p["simulator_spectral_radius"] < 1
        # the same J from the single-point command at that weight (same code path: equal to
        # rounding of the trim, 1e-12)
        J = _cli_point_J(capsys, p["parameters"]["W"], res["beta"])
        assert p["J"] == pytest.approx(J, rel=1e-12)
        Js.append(J)
    value = sum(Js) if objective == "sum" else max(Js)
    assert res["value"] == pytest.approx(value, rel=1e-12)
    # the hover (W = 16400) design over the same points, by the CLI's evaluate --envelope
    code, hover = run_json(capsys, ["evaluate", "rotor", "--fs", "30", "--envelope",
                                    "W=12000,16400,22000", "--beta",
                                    ",".join(repr(float(b)) for b in hover_beta)])
    assert code == 0 and hover["stable"]
    # the envelope design is optimal for its objective, so no worse than the hover design;
    # strictly better beyond J's relative accuracy (1e-9) since hover is not optimal here
    assert value < hover[objective] * (1 - 1e-7)


def test_free_family_envelope_design(capsys):
    """The free two-step family (8 coefficients for 4 states) over three weights at 25 Hz:
    the common start takes the family's classical members for the plant's 4 states (it once
    passed the coefficient count and raised a DimensionError), and the summed design
    converges onto the margins (with IPOPT's default barrier start it ended in
    Error_In_Step_Computation); every point's J equals the single-point evaluation of the
    same coefficients."""
    code, res = run_json(capsys, ["design", "rotor", "--fs", "25", "--steps", "2", "--order",
                                  "0", "--envelope", "W=12000,16400,22000"])
    assert code == 0, res
    assert res["converged"] and res["stable"] and len(res["beta"]) == 8
    ep = make_envelope("rotor", {"W": list(WEIGHTS)}, 25.0, family_for(2, 0))
    again = evaluate_envelope(ep, res["beta"])
    for p, q in zip(res["points"], again.points):
        assert p["stable"] and p["J"] == pytest.approx(q.J, rel=1e-12)
    assert res["value"] == pytest.approx(sum(q.J for q in again.points), rel=1e-12)


def test_max_agrees_with_slsqp_epigraph(rotor_envelope):
    res = design_envelope(rotor_envelope, "max")
    probs = rotor_envelope.problems

    def cons(x):
        return np.array([x[-1] - cost_and_gradient(p, x[:-1]).J for p in probs])

    def cons_jac(x):
        return np.array([np.concatenate([-cost_and_gradient(p, x[:-1]).gradient, [1.0]])
                         for p in probs])

    b0 = res.beta0
    x0 = np.concatenate([b0, [max(cost_and_gradient(p, b0).J for p in probs) * 1.01]])
    ref = sopt.minimize(lambda x: x[-1], x0, jac=lambda x: np.eye(x.size)[-1],
                        constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}],
                        method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    assert ref.success
    ref_max = max(cost_and_gradient(p, ref.x[:-1]).J for p in probs)
    assert res.value == pytest.approx(ref_max, rel=1e-7)
    # and it is no worse in the worst case than the sum design
    assert res.value <= design_envelope(rotor_envelope, "sum").points[-1].J * (1 + 1e-12)


def test_weights_select_a_point(rotor_envelope):
    """Weights (0, 0, 1): the sum is J at W = 22000 alone, so its minimum is the single-point
    design there (the other points only have to stay stable, and they do)."""
    ep = make_envelope("rotor", {"W": list(WEIGHTS)}, 30.0, weights=[0, 0, 1])
    res = design_envelope(ep)
    single = optdisc.design(rotor_envelope.problems[2])
    assert res.value == pytest.approx(single.J, rel=1e-9)
    np.testing.assert_allclose(res.beta, single.beta, rtol=1e-4)


def test_product_grid_and_evaluate_formula(capsys):
    code, out = run_json(capsys, ["evaluate", "rotor", "--fs", "30", "--envelope",
                                  "W=12000,22000", "--envelope", "Omega=25.65,28.35",
                                  "--formula", "ab2"])
    assert code == 0
    assert [p["parameters"] for p in out["points"]] == [
        {"W": 12000.0, "Omega": 25.65}, {"W": 12000.0, "Omega": 28.35},
        {"W": 22000.0, "Omega": 25.65}, {"W": 22000.0, "Omega": 28.35}]
    # AB2 at 30 Hz: stable at the low rotor speed, unstable at the high one
    assert [p["stable"] for p in out["points"]] == [True, False, True, False]
    assert out["sum"] is None and out["max"] is None  # infinite, not a number
    for p in out["points"]:
        prob = optdisc.make_problem(optdisc.load_plant("rotor", p["parameters"]), 30.0, 2)
        fid = optdisc.evaluate(prob, optdisc.get_formula("ab2").beta_vector(4))
        assert p["spectral_radius"] == pytest.approx(fid.spectral_radius, rel=1e-14)


def test_bad_envelope_input(capsys, toy):
    with pytest.raises(UnknownParameterError, match="did you mean 'Omega'"):
        envelope_grid("rotor", {"Omgea": [27.0]})
    with pytest.raises(ParameterValueError, match="no values"):
        envelope_grid("rotor", {"W": []})
    with pytest.raises(ParameterValueError, match="not finite"):
        envelope_grid("rotor", {"W": [1.0, float("inf")]})
    with pytest.raises(ParameterValueError, match="at least one"):
        envelope_grid("rotor", {})
    with pytest.raises(ParameterValueError, match="2 weight"):
        make_envelope("rotor", {"W": list(WEIGHTS)}, 30.0, weights=[1, 2])
    with pytest.raises(ParameterValueError, match="negative"):
        make_envelope("rotor", {"W": list(WEIGHTS)}, 30.0, weights=[1, -2, 1])
    with pytest.raises(TrimError, match="operating point c=-1"):
        make_envelope(toy, {"c": [1.0, -1.0]}, 30.0)
    with pytest.raises(UnstablePlantError, match="operating point a=-1"):
        make_envelope(toy, {"a": [-1.0, 1.0]}, 30.0)
    with pytest.raises(NoStableStartError, match="operating point.*a=1000"):
        design_envelope(make_envelope(toy, {"a": [1.0, 1000.0]}, 30.0))
    ep = make_envelope(toy, {"a": [1.0, 2.0]}, 30.0)
    with pytest.raises(ConfigError, match="paper"):
        design_envelope(ep, "max", "paper")
    with pytest.raises(ConfigError, match="full-space"):
        design_envelope(ep, "sum", "ipopt")
    # the CLI: message, exit 2, no traceback, before any computing
    for argv, msg in [
        (["--envelope", "Wt=1,2"], "did you mean 'W'"),
        (["--envelope", "W=1,nan"], "not finite"),
        (["--envelope", "W="], "no values"),
        (["--envelope", "W=12000,16400", "--weights", "1"], "1 weight"),
        (["--envelope", "W=12000,16400", "--weights", "1,-1"], "negative"),
        (["--envelope", "W=12000,16400", "--objective", "max", "--solver", "paper"], "paper"),
        (["--envelope", "W=12000", "--set", "W=1"], "both"),
        (["--objective", "max"], "need --envelope"),
    ]:
        assert main(["design", "rotor", "--fs", "30"] + argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)


def test_schedule_interpolates_and_checks_midpoints():
    sched = design_schedule("rotor", "W", [12000, 22000], 30.0)
    np.testing.assert_array_equal(sched.knots, [12000.0, 22000.0])
    for v, b, J in zip(sched.knots, sched.betas, sched.knot_J):
        single = optdisc.design(optdisc.make_problem(optdisc.load_plant("rotor", {"W": v}),
                                                     30.0, 2))
        assert J == pytest.approx(single.J, rel=1e-9)
        np.testing.assert_allclose(b, single.beta, rtol=1e-5)
    (mid,) = sched.midpoints
    assert mid.value == 17000.0 and mid.stable
    np.testing.assert_allclose(mid.beta, sched.betas.mean(axis=0), rtol=1e-15)
    np.testing.assert_allclose(sched.beta_at(0.0), sched.betas[0])  # clamped
    np.testing.assert_allclose(sched.beta_at(14500.0), 0.75 * sched.betas[0]
                               + 0.25 * sched.betas[1], rtol=1e-14)
    prob = optdisc.make_problem(optdisc.load_plant("rotor", {"W": 17000.0}), 30.0, 2)
    assert mid.J == pytest.approx(optdisc.evaluate(prob, mid.beta).J, rel=1e-12)
    # the interpolated coefficients are near-optimal at the midpoint: within 1 % of the
    # design made there (the rotor's lag damping moves by 18 % over the envelope)
    assert mid.J <= optdisc.design(prob).J * 1.01


def test_schedule_warns_where_a_midpoint_is_unstable(toy):
    """One-step formula on xdot = -a x + u at 10 Hz, knots a = 2 and 80: the simulator
    eigenvalue is 1 - beta a dt, so the interpolated beta at a = 41 has the closed-form radius
    |1 - beta_mid 41 / 10|."""
    with pytest.warns(ScheduleWarning, match="a = 41"):
        sched = design_schedule(toy, "a", [2.0, 80.0], 10.0, 1)
    (mid,) = sched.midpoints
    assert not mid.stable and mid.J is None
    assert mid.simulator_spectral_radius == pytest.approx(abs(1 - mid.beta[0] * 41 / 10),
                                                          rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ScheduleWarning)
        with pytest.raises(ParameterValueError, match="two knots"):
            design_schedule(toy, "a", [2.0], 10.0, 1)


def test_evaluate_envelope_is_pointwise(rotor_envelope, hover_beta):
    fid = evaluate_envelope(rotor_envelope, hover_beta)
    for p, prob in zip(fid.points, rotor_envelope.problems):
        assert p.J == optdisc.evaluate(prob, hover_beta).J
    assert fid.sum == pytest.approx(sum(p.J for p in fid.points), rel=1e-15)


def test_module_example_runs():
    import doctest

    import optdisc.envelope

    res = doctest.testmod(optdisc.envelope)
    assert res.attempted > 0 and res.failed == 0


def test_one_point_envelope_is_the_single_point_design():
    ep = make_envelope("rotor", {"W": [19000.0]}, 25.0)
    single = optdisc.design(ep.problems[0])
    for objective in ("sum", "max"):
        res = design_envelope(ep, objective)
        assert res.converged
        assert res.value == pytest.approx(single.J, rel=1e-9)
        np.testing.assert_allclose(res.beta, single.beta, rtol=1e-5)


@pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")
@pytest.mark.parametrize("solver", envelope_solvers("sum"))
def test_one_point_envelope_equals_the_point_design_by_every_solver(solver):
    """A one-point sum is J itself: every solver takes the same path on it as on the point
    (same start, same values and derivatives), so J and beta agree to 1e-12 (the paper's
    iteration, thousands of iterations long here, capped at 200: the same path either way)."""
    ep = make_envelope("rotor", {"W": [19000.0]}, 25.0)
    opts = {"max_iter": 200} if solver == "paper" else {}
    single = optdisc.design(ep.problems[0], solver, **opts)
    res = design_envelope(ep, "sum", solver, **opts)
    assert res.converged == single.converged and res.iterations == single.iterations
    assert res.value == pytest.approx(single.J, rel=1e-12)
    np.testing.assert_allclose(res.beta, single.beta, rtol=1e-12)


def test_sum_design_agrees_across_solvers(rotor_envelope, hover_beta):
    """The rotor over three weights at 30 Hz: ipopt-reduced, newton and the paper's
    algorithm minimize the same sum. IPOPT and Newton (exact Hessian, quadratic convergence)
    agree to 1e-9 in J and 1e-6 in beta; the paper's iteration converges linearly and stops
    on the relative change of J (rtol), so its beta is held to J's agreement only: 1e-9 in
    J, and 1e-4 in beta (a minimum's J is flat to second order in beta)."""
    ref = design_envelope(rotor_envelope, "sum", "ipopt-reduced")
    assert ref.converged
    # the gradient of the sum vanishes at the answer (adjoint, independent of IPOPT's tol)
    g = sum(cost_and_gradient(p, ref.beta).gradient for p in rotor_envelope.problems)
    assert np.max(np.abs(g)) < 1e-10 * ref.value
    for solver in envelope_solvers("sum"):
        # the paper's iteration from the hover design (its linear convergence is slow from
        # the automatic start: the CLI test below takes that)
        res = design_envelope(rotor_envelope, "sum", solver,
                              beta0=hover_beta if solver == "paper" else None)
        assert res.converged, (solver, res.message)
        assert res.solver == solver
        assert res.value == pytest.approx(ref.value, rel=1e-9), solver
        np.testing.assert_allclose(res.beta, ref.beta, rtol=1e-4 if solver == "paper" else 1e-6,
                                   err_msg=solver)


def test_every_sum_solver_keeps_the_design_margin(rotor_envelope):
    """A margin of 0.05 (simulator radius <= 0.95) is active on the rotor at 30 Hz (the
    unconstrained sum design has radii up to 0.975, the start 0.993). IPOPT and Newton (which
    hands over to IPOPT's constrained phase) end inside it at every point; the paper's
    algorithm, which has no constraint step, refuses every step beyond it and so stays at a
    start beyond it: its answer is reported as not converged, never as a design within the
    margin."""
    for solver in envelope_solvers("sum"):
        res = design_envelope(rotor_envelope, "sum", solver, margin=0.05)
        worst = max(p.simulator_spectral_radius for p in res.points)
        if solver == "paper":
            assert not res.converged and "beyond the design margin" in res.message
            assert worst > 0.975
        else:
            assert res.converged and worst <= 0.95 + 1e-9, solver


def test_ipopt_full_refuses_an_envelope_by_its_registry_capability(rotor_envelope):
    from optdisc.design.registry import get_solver

    assert "sum" not in get_solver("ipopt").envelope
    with pytest.raises(ConfigError, match="full-space"):
        design_envelope(rotor_envelope, "sum", "ipopt")


def test_envelope_solver_options_are_the_solvers(rotor_envelope):
    """design_envelope checks its options by the registry's one rule."""
    from optdisc.errors import SolverOptionError

    with pytest.raises(SolverOptionError, match="max_iter"):
        design_envelope(rotor_envelope, "sum", "newton", max_iter=0)
    with pytest.raises(SolverOptionError, match="unknown option"):
        design_envelope(rotor_envelope, "sum", "paper", hessian="exact")


@pytest.mark.parametrize("solver", ["newton"])
def test_cli_envelope_design_by_any_sum_solver(capsys, solver):
    """``--solver`` reaches every sum solver (``paper`` on the command line:
    test_cli_iteration_limit_exits_3; its full run takes seconds)."""
    code, res = run_json(capsys, ["design", "rotor", "--fs", "30", "--envelope",
                                  "W=12000,16400,22000", "--solver", solver])
    assert code == 0 and res["solver"] == solver and res["converged"]
    ep = make_envelope("rotor", {"W": list(WEIGHTS)}, 30.0)
    assert evaluate_envelope(ep, res["beta"]).sum == pytest.approx(res["value"], rel=1e-12)


def test_cli_iteration_limit_exits_3(capsys):
    argv = ["design", "rotor", "--fs", "30", "--envelope", "W=12000,22000", "--solver", "paper",
            "--max-iter", "2"]
    assert main(argv) == 3
    assert "NOT CONVERGED" in capsys.readouterr().out
    assert main(argv + ["--allow-unconverged"]) == 0


def test_a_guard_failure_is_a_failed_trial_never_a_converged_answer(monkeypatch,
                                                                    rotor_envelope):
    """A trial point whose J fails the accuracy guard at one operating point counts as
    failed (like an unstable one); a final answer that fails it raises instead of being
    reported. (The guard itself is tested on real data in the fidelity tests; here only
    what the envelope code does with its error.)"""
    import optdisc.envelope as envelope
    from optdisc.design import objective
    from optdisc.errors import NumericalAccuracyError

    real = objective.value_and_gradient
    bad_problem = rotor_envelope.problems[1]

    def guarded(problem, state):
        if problem is bad_problem and state.beta[0] > 1.0:
            raise NumericalAccuracyError("residual too large (test)")
        return real(problem, state)

    monkeypatch.setattr(objective, "value_and_gradient", guarded)
    values = envelope._PointValues(envelope.envelope_objective(rotor_envelope))
    assert np.all(np.isinf(values.f(np.array([1.2, 1.5, 1.5, 1.5])))) and values.failures == 1
    assert np.all(np.isfinite(values.f(np.array([0.9, 1.5, 1.5, 1.5]))))

    def failing_evaluate(problem, beta):
        raise NumericalAccuracyError("J is accurate only to 1e-3 (test)")

    monkeypatch.setattr(objective, "value_and_gradient", real)
    monkeypatch.setattr(objective, "evaluate", failing_evaluate)
    with pytest.raises(NumericalAccuracyError, match="operating point W=12000"):
        design_envelope(rotor_envelope)


def test_cli_schedule(capsys, toy):
    code = main(["design", toy, "--fs", "10", "--steps", "1", "--schedule", "a=2,80",
                 "--json"])
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert code == 0
    assert out["knots"] == [2.0, 80.0] and out["stable"] is False
    (mid,) = out["midpoints"]
    assert mid["value"] == 41.0 and mid["J"] is None
    assert "unstable at a = 41" in cap.err
    for argv, msg in [(["--schedule", "a=2"], "two knots"),
                      (["--schedule", "ab=2,3"], "did you mean 'a'"),
                      (["--schedule", "a=2,3", "--envelope", "a=1,2"], "neither"),
                      (["--schedule", "a=2,3", "--set", "a=1"], "both")]:
        assert main(["design", toy, "--fs", "10"] + argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, (argv, err)


def test_sum_objective_is_the_weighted_sum_of_the_points(rotor_envelope, hover_beta):
    """SumObjective's value, gradient, Eq. (65) matrix and exact Hessian are the weighted
    sums of the points' (weights 1, 0.5, 2; the weight-zero case is the test above), and
    its gradient matches central differences of its value (step 1e-5: J's relative rounding
    of about 1e-13 gives an error of about 1e-9 absolute, truncation less; held to 1e-6 of
    the gradient's largest entry)."""
    from optdisc.design.objective import PointObjective, SumObjective

    w = np.array([1.0, 0.5, 2.0])
    obj = SumObjective(rotor_envelope.problems, w)
    st = obj.state(hover_beta)
    J, g = obj.value_and_gradient(st)
    points = [PointObjective(p) for p in rotor_envelope.problems]
    states = [p.state(hover_beta) for p in points]
    parts = [p.value_and_gradient(s) for p, s in zip(points, states)]
    assert J == pytest.approx(sum(wi * Ji for wi, (Ji, _) in zip(w, parts)), rel=1e-14)
    np.testing.assert_allclose(g, sum(wi * gi for wi, (_, gi) in zip(w, parts)), rtol=1e-13)
    np.testing.assert_allclose(obj.eq65_matrix(st), sum(
        wi * p.eq65_matrix(s) for wi, p, s in zip(w, points, states)), rtol=1e-13)
    np.testing.assert_allclose(obj.hessian(st), sum(
        wi * p.hessian(s) for wi, p, s in zip(w, points, states)), rtol=1e-12)
    h = 1e-5
    fd = np.array([(obj.cost(hover_beta + h * e) - obj.cost(hover_beta - h * e)) / (2 * h)
                   for e in np.eye(hover_beta.size)])
    np.testing.assert_allclose(fd, g, rtol=0, atol=1e-6 * np.max(np.abs(g)))
    assert obj.cost(hover_beta) == pytest.approx(J, rel=1e-12)


@pytest.mark.parametrize("objective", ["sum", "max"])
def test_envelope_design_carries_the_structured_outcome(rotor_envelope, objective):
    """An envelope design has the outcome fields of a point design (start, phases, stop
    reason and detail, notes) in the API and its JSON, its message their rendering; the
    worst-case design's last phase is the epigraph NLP, after the sum design it starts
    from."""
    from optdisc.design.result import STOP_REASONS

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = design_envelope(rotor_envelope, objective)
    assert r.converged and r.stop_reason == "converged" and r.stop_reason in STOP_REASONS
    assert r.start and r.start in r.message and r.stop_detail in r.message
    assert sum(p.iterations for p in r.phases) == r.iterations
    if objective == "max":
        assert [p.solver for p in r.phases] == ["ipopt-reduced", "ipopt (epigraph, max)"]
        assert "starts from the sum design" in r.phases[0].reason
    else:
        assert [p.solver for p in r.phases] == ["ipopt-reduced"]
    d = json.loads(json.dumps(r.as_dict()))
    assert d["stop_reason"] == r.stop_reason and d["start"] == r.start
    assert [p["solver"] for p in d["phases"]] == [p.solver for p in r.phases]


@pytest.mark.parametrize("objective", ["sum", "max"])
def test_cli_envelope_design_keeps_the_margin_given(capsys, objective):
    """``--margin`` reaches the envelope design: every point's simulator radius within
    ``1 - margin`` (to IPOPT's constraint tolerance), where without it the design lies
    beyond that at some point (so the option changes the answer)."""
    argv = ["design", "rotor", "--fs", "30", "--envelope", "W=12000,16400,22000",
            "--objective", objective]
    _, free = run_json(capsys, argv)
    code, res = run_json(capsys, argv + ["--margin", "0.05"])
    assert code == 0 and res["converged"], res["message"]
    assert max(p["simulator_spectral_radius"] for p in free["points"]) > 0.96
    assert max(p["simulator_spectral_radius"] for p in res["points"]) <= 0.95 + 1e-9
