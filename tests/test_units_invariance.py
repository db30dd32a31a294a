"""Designs do not depend on units: every solver gives the same beta for the same plant with its
outputs, inputs or states in other units.

The rotor's linearization with its output matrix scaled by ``s`` (outputs in other units) has
``J_s(beta) = s^2 J(beta)`` for every beta: M is ``C^T C``, P does not involve C. Inputs in
other units (``B, D`` scaled by ``s``, the input model unchanged) scale the whole response, so
J scales by ``s^2`` too; states in other units (``x = D z``: ``D^-1 A D, D^-1 B, C D``) leave
J unchanged (the coefficients act per state; tests/test_fidelity_invariance.py checks J
itself). Each solver works on ``J / J_ref`` (J_ref: J at its start,
:mod:`optdisc.design.scale`), so its iterates do not depend on the scale beyond rounding.

Tolerances. beta to ``BETA_RTOL`` = 1e-7 relative: every gradient test stops at
``|dJ/dbeta|_inf <= 1e-10 J_ref`` (the paper's, newton's, ipopt-reduced's) or ``1e-8 J``
(the full-space solver's), which leaves beta within that over ``lambda_min(H / J_ref)``
(about 0.1 on this case) of the minimizer; two runs may stop on either side of it, and J's
rounding (1e-13 relative) moves the minimizer far less. J over ``s^2`` to ``J_RTOL`` = 1e-9
relative: J is stationary there (an error d in beta changes it by about ``lambda d^2``).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from optdisc.design import design, ipopt_reduced
from optdisc.design.scale import reference_J
from optdisc.design.search import search
from optdisc.envelope import design_envelope, make_envelope
from optdisc.fidelity import cost_and_gradient
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

BETA_RTOL = 1e-7
J_RTOL = 1e-9
SCALES = (1e-7, 1e-5, 1e-3, 1.0, 1e3, 1e5)


@pytest.fixture(scope="module")
def rotor():
    lin = load_plant("rotor", {}).linearize()
    return lin.A, lin.B, lin.C, lin.D


def _scaled(rotor, out=1.0, inp=1.0, states=None, steps=2, fs=30.0):
    A, B, C, D = rotor
    Dm = np.eye(A.shape[0]) if states is None else np.diag(states)
    Di = np.linalg.inv(Dm)
    return make_problem((Di @ A @ Dm, Di @ B * inp, out * C @ Dm, out * D * inp), fs, steps)


@pytest.fixture(scope="module")
def reference(rotor):
    """The two-step 30 Hz design in the model's own units, by ipopt-reduced."""
    return design(_scaled(rotor), "ipopt-reduced")


def _same_design(r, ref, factor):
    """``r`` is ``ref``'s design for J scaled by ``factor``."""
    assert r.converged, r.message
    assert r.iterations > 0, r.message
    np.testing.assert_allclose(r.beta, ref.beta, rtol=BETA_RTOL)
    assert r.J / factor == pytest.approx(ref.J, rel=J_RTOL)


def test_reference_J_scales_with_J():
    for J in (3.7e-25, 0.0379, 1.0, 4.2e8):
        assert reference_J(J) == J
    assert reference_J(0.0) == reference_J(float("inf")) == 1.0


@pytest.mark.parametrize("solver", ["newton", "ipopt-reduced", "ipopt"])
@pytest.mark.parametrize("s", SCALES)
def test_output_units_do_not_change_the_design(rotor, reference, solver, s):
    """C scaled by s: the same beta and J / s^2 from every scale. Before every J-space
    tolerance was relative, s = 1e-7 returned the start after 0 iterations as converged and
    s = 1e-5 a design with 2.3 times the optimal J."""
    _same_design(design(_scaled(rotor, out=s), solver), reference, s**2)


def test_output_units_do_not_change_the_paper_algorithm(rotor, reference):
    """The paper's algorithm converges linearly (about 1250 iterations here) and stops on the
    relative change in J (1e-13, at J's rounding level), in model units 1.2e-5 in beta short
    of the minimizer (which J's rounding decides); so its whole run is checked at the
    smallest scale only, against the minimizer to ten times that (1e-4) and J to J_RTOL; its
    path at every scale: the same iterates after 40 iterations (to 1e-9: the same steps on
    J / s^2, up to J's rounding)."""
    small = design(_scaled(rotor, out=1e-7), "paper")
    assert small.converged and small.iterations > 1000, small.message
    np.testing.assert_allclose(small.beta, reference.beta, rtol=1e-4)
    assert small.J / 1e-14 == pytest.approx(reference.J, rel=J_RTOL)
    path = design(_scaled(rotor), "paper", max_iter=40)
    for s in SCALES:
        r = design(_scaled(rotor, out=s), "paper", max_iter=40)
        assert r.iterations == 40 and not r.converged, r.message
        np.testing.assert_allclose(r.beta, path.beta, rtol=1e-9)


@pytest.mark.parametrize("solver", ["newton", "paper"])
@pytest.mark.parametrize("inp", [1e-6, 1e4])
def test_input_units_do_not_change_the_design(rotor, reference, solver, inp):
    """B and D scaled by inp (the input model unchanged): J scales by inp^2, beta does not
    (the paper's algorithm: its first 40 iterates)."""
    if solver == "paper":
        path = design(_scaled(rotor), "paper", max_iter=40)
        r = design(_scaled(rotor, inp=inp), "paper", max_iter=40)
        np.testing.assert_allclose(r.beta, path.beta, rtol=1e-9)
        assert r.J / inp**2 == pytest.approx(path.J, rel=1e-12)
        return
    _same_design(design(_scaled(rotor, inp=inp), solver), reference, inp**2)


#: New units per state (x = D z), spanning six decades.
STATE_UNITS = (1e-3, 1e2, 10.0, 1e-1)


@pytest.mark.parametrize("solver", ["newton", "ipopt-reduced", "paper"])
def test_state_units_do_not_change_the_design(rotor, reference, solver):
    """x = D z with D spanning six decades: J and beta unchanged (the paper's algorithm: its
    first 40 iterates)."""
    problem = _scaled(rotor, states=STATE_UNITS)
    if solver == "paper":
        path = design(_scaled(rotor), "paper", max_iter=40)
        r = design(problem, "paper", max_iter=40)
        np.testing.assert_allclose(r.beta, path.beta, rtol=1e-9)
        assert r.J == pytest.approx(path.J, rel=1e-12)
        return
    _same_design(design(problem, solver), reference, 1.0)


def test_search_does_not_depend_on_output_units(rotor, reference):
    """The multi-start search (classical and seeded random starts) on the two-step family at
    30 Hz: the same best beta and J / s^2, and the same number of distinct minima."""
    runs = {s: search(_scaled(rotor, out=s), starts=2) for s in (1e-7, 1.0, 1e5)}
    for s, r in runs.items():
        _same_design(r.best, reference, s**2)
        assert r.distinct_minima == runs[1.0].distinct_minima
        assert r.sources == runs[1.0].sources


@pytest.fixture(scope="module")
def envelope():
    return make_envelope("rotor", {"W": [12000.0, 22000.0]}, 30.0)


def _envelope_scaled(ep, s):
    """The same envelope with every point's output matrix scaled by s."""
    problems = tuple(
        make_problem((p.plant.A, p.plant.B, s * p.plant.C, s * p.plant.D), ep.fs, p.family,
                     p.env) for p in ep.problems)
    return dataclasses.replace(ep, problems=problems)


@pytest.mark.parametrize("objective, solver", [("sum", "ipopt-reduced"), ("max", "ipopt-reduced"),
                                               ("sum", "paper")])
def test_envelope_design_does_not_depend_on_output_units(envelope, objective, solver):
    """Summed and worst-case (epigraph) designs over two rotor weights, and the paper's
    algorithm on the sum (its first 40 iterates), with every point's C scaled by s."""
    max_iter = 40 if solver == "paper" else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = design_envelope(envelope, objective, solver, max_iter=max_iter)
        for s in (1e-7, 1e5):
            r = design_envelope(_envelope_scaled(envelope, s), objective, solver,
                                max_iter=max_iter)
            assert r.iterations > 0 and r.converged == ref.converged, r.message
            np.testing.assert_allclose(r.beta, ref.beta,
                                       rtol=1e-9 if solver == "paper" else BETA_RTOL)
            assert r.value / s**2 == pytest.approx(ref.value, rel=J_RTOL)
    if solver != "paper":
        assert ref.converged


@pytest.mark.parametrize("solver", ["newton", "ipopt-reduced"])
def test_high_frame_rate_design_converges_to_Js_accuracy(solver):
    """spring_mass at 1 MHz (J about 5e-12 at the start, |dJ/dbeta| about 5e-12): the design
    used to stop at the start as converged (an absolute gradient test of 1e-10), then to run
    for minutes (the adjoint gradient is accurate there only to about 1e-5 of its size at the
    start, so no gradient test passes: IPOPT cycled for 3000 iterations). It leaves the start
    and converges to J's accuracy (STATIONARY_RTOL: a positive definite Hessian whose Newton
    model predicts less than that relative decrease), the same J in other output units and
    from both solvers to that accuracy."""
    plant = load_plant("spring_mass", {})
    problem = make_problem(plant, 1e6, 2)
    r = design(problem, solver)
    start = cost_and_gradient(problem, r.beta0)
    assert r.converged, r.message
    assert 0 < r.iterations <= 200, r.message
    assert r.J < 0.9 * start.J
    other = design(problem, "ipopt-reduced" if solver == "newton" else "newton")
    assert r.J == pytest.approx(other.J, rel=ipopt_reduced.STATIONARY_RTOL)
    lin = plant.linearize()
    s = 1e-3
    scaled = design(make_problem((lin.A, lin.B, s * lin.C, s * lin.D), 1e6, 2), solver)
    assert scaled.converged, scaled.message
    assert scaled.J / s**2 == pytest.approx(r.J, rel=ipopt_reduced.STATIONARY_RTOL)


def test_newton_decrement_is_invariant_to_units(rotor, reference):
    """g^T H^-1 g / J, the certificate of a stalled design, is the same with J scaled (C by s)
    and with beta's effect unchanged: at a point off the optimum, to rounding."""
    from optdisc.fidelity import adjoint_state

    beta = np.asarray(reference.beta) * 1.01
    out = []
    for s in (1.0, 1e-5, 1e4):
        problem = _scaled(rotor, out=s)
        st = adjoint_state(problem, beta)
        out.append(ipopt_reduced.newton_decrement(problem, st))
    assert out[0] > 0
    np.testing.assert_allclose(out, out[0], rtol=1e-8)
