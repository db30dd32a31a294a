"""The reduced-space IPOPT's margin phase ends at a certified KKT point on the active design
margin and finishes with Newton steps there: the answer lies on the margin, satisfies the KKT
conditions of min J s.t. rho_sim <= 1 - margin (checked here from the adjoint gradient and the
radius's perturbation gradient, independently of the certificate), and is no worse than IPOPT's
own exit from the same start."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from optdisc.design import design
from optdisc.design import ipopt_reduced as ir
from optdisc.design.checks import design_margin
from optdisc.families.registry import family_for
from optdisc.fidelity import (
    adjoint_state,
    evaluate,
    hessian_at,
    simulator_radius_derivatives,
    value_and_gradient,
)
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

#: The reduced gradient of J on the margin at the answer, relative to |grad J|: the
#: stationarity a Newton step on the margin leaves (J's gradient is accurate to about 1e-9 of
#: its size on the margin, where the block solves lose digits).
REDUCED_GRADIENT_RTOL = 1e-6


@pytest.fixture(scope="module")
def free_30():
    """The free two-step family on the rotor at 30 Hz from the default start, designed with
    the certificate and with IPOPT's own exit (the certificate switched off)."""
    problem = make_problem(load_plant("rotor", {}), 30.0, family_for(2, 0, "diagonal"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        certified = design(problem)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(ir, "_margin_certificate", lambda *a, **k: (lambda beta: None))
            own = design(problem)
    return problem, certified, own


def test_margin_phase_ends_with_newton_steps_on_the_margin(free_30):
    problem, r, _ = free_30
    names = [p.solver for p in r.phases]
    assert names[-2:] == ["ipopt-reduced (margin constraint)", ir.MARGIN_NEWTON], names
    assert r.converged and r.stop_reason == "converged"
    assert "KKT point" in r.phases[-2].reason
    top = 1.0 - design_margin(problem)
    assert top - 1e-12 <= r.simulator_spectral_radius <= top + ir.RADIUS_ATOL
    assert r.iterations == sum(p.iterations for p in r.phases)


def test_the_answer_is_a_kkt_point_on_the_margin(free_30):
    problem, r, _ = free_30
    st = adjoint_state(problem, r.beta)
    J, g = value_and_gradient(problem, st)
    rho, c, Hc = simulator_radius_derivatives(problem, r.beta)
    lam = -float(g @ c) / float(c @ c)
    assert lam > 0.0  # J would fall beyond the margin: the constraint is active
    reduced = g + lam * c  # the Lagrangian's gradient
    assert np.linalg.norm(reduced) <= REDUCED_GRADIENT_RTOL * np.linalg.norm(g)
    # second order: the Lagrangian's Hessian is positive definite on the margin's tangent
    W = hessian_at(problem, st) + lam * Hc
    Q, _ = np.linalg.qr(np.column_stack([c, np.eye(c.size)]))
    Z = Q[:, 1:]
    assert np.min(np.linalg.eigvalsh(Z.T @ W @ Z)) > 0.0
    model = ir.margin_model(float(J), g, hessian_at(problem, st), rho, c, Hc,
                            1.0 - design_margin(problem))
    assert model is not None and model.decrease <= ir.STATIONARY_RTOL


def test_certified_answer_is_no_worse_than_ipopts_own_exit(free_30):
    """Same minimum to J's accuracy (1e-9), not above it, in fewer iterations."""
    _, r, own = free_30
    assert own.converged and ir.MARGIN_NEWTON not in [p.solver for p in own.phases]
    assert r.J <= own.J * (1.0 + 1e-12)
    assert r.J == pytest.approx(own.J, rel=1e-9)
    assert r.iterations < own.iterations


def test_margin_newton_moves_a_point_beyond_the_margin_onto_it(free_30):
    """A start beyond the margin by IPOPT's violation tolerance is moved onto it, though J
    rises: within the margin comes first."""
    problem, r, _ = free_30
    top = 1.0 - design_margin(problem)
    _, c, _ = simulator_radius_derivatives(problem, r.beta)
    beyond = r.beta + 1e-10 * c / float(c @ c)  # radius about 1e-10 beyond the margin
    assert evaluate(problem, beyond).simulator_spectral_radius > top + ir.RADIUS_ATOL
    out = ir.margin_newton(problem, beyond, top)
    assert out.steps >= 1
    assert evaluate(problem, out.beta).simulator_spectral_radius <= top + ir.RADIUS_ATOL
    assert out.J == pytest.approx(r.J, rel=1e-9)


def test_margin_model_needs_an_active_margin():
    """A positive multiplier only: where J rises towards the margin there is no model."""
    g = np.array([1.0, 0.0])
    c = np.array([1.0, 0.0])  # the radius grows where J grows: J falls inside
    H = np.eye(2)
    assert ir.margin_model(1.0, g, H, 0.5, c, np.zeros((2, 2)), 0.9) is None
    m = ir.margin_model(1.0, -g, H, 0.9, c, np.zeros((2, 2)), 0.9)
    assert m is not None and m.multiplier == pytest.approx(1.0)
    assert np.allclose(m.step, 0.0) and m.decrease == pytest.approx(0.0)
