"""A formula family defined here, outside the library, flows through evaluate, design,
simulate and code generation: the family object is the only family-specific code.

The family keeps two previous frames (the paper's families keep at most one), so it
exercises the generic parts of the layout, the derivative memory of the nonlinear frame and of
the C code, which is compiled from the family's frame function. Its member ``beta = 1`` is
forward Euler written with two frames of memory, which gives independent checks: its J,
simulation and C frames must equal those of the one-step Euler formula.
"""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest
from _frame_context import family_transition, random_context

from optdisc.analysis.simulate import simulate
from optdisc.design import design
from optdisc.export.codegen import generate_c
from optdisc.families.base import FamilyMatrices, Formula, FormulaFamily, frame_transition
from optdisc.families.registry import FAMILIES, get_family
from optdisc.fidelity import cost, cost_and_gradient, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment


class ThreeStepFamily(FormulaFamily):
    """``x+ = x + dt [beta x'_k + (1 - beta)(2 x'_{k-1} - x'_{k-2})]`` per state: consistent
    (the weights sum to 1) for every beta, one free coefficient per state."""

    name = "test-three-step"
    steps = 3
    lags = 2
    derivative_memory = 2
    description = "test-only three-step family"
    update_text = "x+ = x + dt*(beta .* xdot_k + (1 - beta) .* (2 xdot_{k-1} - xdot_{k-2}))"
    members = (Formula("euler3", 3, 1.0, "Euler with two frames of memory", name),)

    def matrices(self, ctx):
        lay, dt, A, B = ctx.layout, ctx.dt, ctx.A, ctx.B
        n, size, m = lay.xhat.size, lay.size, ctx.Us_eta.shape[0]
        p1, p2 = lay.xhat_prev[:n], lay.xhat_prev[n:]
        r = ctx.input_reads.size
        h1, h2 = lay.hist[:r], lay.hist[r:]
        U0 = ctx.Us
        U1 = np.zeros((m, size))
        U1[:, h1] = ctx.Us_eta[:, ctx.input_reads]
        U2 = np.zeros((m, size))
        U2[:, h2] = ctx.Us_eta[:, ctx.input_reads]
        S0, S1, S2 = (np.zeros((n, size)) for _ in range(3))
        S0[:, lay.xhat] = np.eye(n)
        S1[:, p1] = np.eye(n)
        S2[:, p2] = np.eye(n)
        d0, d1, d2 = (A @ S + B @ U for S, U in ((S0, U0), (S1, U1), (S2, U2)))
        Phi = np.zeros((size, size))
        Phi[lay.xhat, :] = S0 + dt * (2.0 * d1 - d2)  # the beta-free part (not on eta)
        Phi[np.ix_(p1, lay.xhat)] = np.eye(n)
        Phi[np.ix_(p2, p1)] = np.eye(n)
        Phi[np.ix_(h1, lay.eta[ctx.input_reads])] = np.eye(r)
        Phi[np.ix_(h2, h1)] = np.eye(r)
        N = dt * (d0 - 2.0 * d1 + d2)
        return FamilyMatrices(Phi, self.coefficient_matrix(lay, n), N, S1)

    def frame_function(self, n):
        x, xd = ca.SX.sym("x", n), ca.SX.sym("xdot", n)
        xdp, beta, dt = ca.SX.sym("xdot_prev", 2 * n), ca.SX.sym("beta", n), ca.SX.sym("dt")
        x_next = x + dt * (beta * xd + (1 - beta) * (2 * xdp[:n] - xdp[n:]))
        return ca.Function("three_step_frame", [x, xd, xdp, beta, dt], [x_next],
                           ["x", "xdot", "xdot_prev", "beta", "dt"], ["x_next"])

    def coefficients(self, beta, n):
        b = np.asarray(beta, dtype=float)
        return np.array([b, 2.0 * (1.0 - b), -(1.0 - b)])

    def parameters_from_coefficients(self, B, n):
        return np.asarray(B, dtype=float)[0]


FAMILY = ThreeStepFamily()

# the rotor's structurally uncontrollable modes fail the Lemma's rank test at any design (as
# for the built-in families); the warning says so and is not what these tests are about
pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")


def test_not_registered_and_passed_through():
    assert FAMILY.name not in FAMILIES
    assert get_family(FAMILY) is FAMILY


def test_matrices_are_the_frame_function_on_the_linear_plant():
    """The family's hand-written matrices() equal its frame function on a random linear
    plant (:func:`optdisc.families.base.frame_transition`) to rounding (1e-13 of the largest entry,
    entries O(1)), at its Euler member and away from it."""
    ctx = random_context(FAMILY, np.random.default_rng(1), n=2)
    assert ctx.layout.hist.size == 2 * ctx.input_reads.size > 0
    for beta in (np.ones(2), np.array([1.3, 0.7])):
        want = frame_transition(FAMILY, ctx, beta)
        got = family_transition(FAMILY, ctx, beta)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())


@pytest.mark.parametrize("env", [
    Environment(),
    Environment(hold="foh", alpha=0.4, input_noise=0.3, prefilter_order=2),
    Environment(hold="extrapolate", discretization_noise=0.2, alpha=0.5),
], ids=["paper", "noise-foh", "extrapolate-noise"])
def test_euler_member_has_eulers_J(env):
    """beta = 1 drops the memory from the update: J equals the one-step Euler J to rounding
    (1e-10 relative: two Lyapunov sums of different size, each accurate to ~1e-13). The
    extrapolating hold reads x_hat_{k-1}, which the one-step family has not got; there the
    reference is the two-step Euler member (also x+ = x + dt x'_k)."""
    plant = load_plant("rotor")
    ref_steps = 2 if env.hold == "extrapolate" else 1
    pr = make_problem(plant, 60.0, FAMILY, env)
    ref = make_problem(plant, 60.0, ref_steps, env)
    assert pr.family is FAMILY and pr.steps == 3
    assert pr.layout.xhat_prev.size == 2 * plant.n
    assert pr.layout.hist.size == 2 * make_problem(plant, 60.0, 2, env).layout.hist.size > 0
    fid, fref = evaluate(pr, np.ones(plant.n)), evaluate(ref, np.ones(plant.n))
    assert fid.stable and fref.stable
    assert fid.J == pytest.approx(fref.J, rel=1e-10)
    # away from the Euler member the memory matters: J differs
    assert abs(cost(pr, np.full(plant.n, 1.2)) - fref.J) > 1e-3 * fref.J


def test_gradient_of_the_family_by_central_differences():
    """The adjoint gradient uses only Pi and N, which the family supplies."""
    pr = make_problem(load_plant("rotor"), 60.0, FAMILY)
    b = np.array([1.1, 0.9, 1.05, 1.2])
    g = cost_and_gradient(pr, b, with_hessian=False).gradient
    h = 1e-4
    fd = np.array([(cost(pr, b + h * e) - cost(pr, b - h * e)) / (2 * h) for e in np.eye(4)])
    # central differences: truncation ~h^2 J''' ~ 1e-8 and J's rounding noise (~1e-14) / h
    # ~ 1e-10 (measured 1.3e-10); a wrong N or Pi shows at the size of g (1e-3..4e-2)
    assert np.allclose(g, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("solver", ["ipopt-reduced", "paper"])
def test_design_from_the_familys_start(solver):
    pr = make_problem(load_plant("rotor"), 60.0, FAMILY)
    res = design(pr, solver)
    assert res.stable and res.converged
    assert res.steps == 3
    assert "euler3" in res.start or solver == "paper"
    assert res.J < evaluate(pr, np.ones(4)).J  # better than its classical member
    assert res.gradient_norm < 1e-6


def test_solvers_agree_on_the_family():
    """The three solvers (reduced IPOPT, full-space IPOPT, the paper's algorithm) reach the
    same J to the required agreement between solvers (1e-6 relative)."""
    pr = make_problem(load_plant("rotor"), 60.0, FAMILY)
    answers = [design(pr, s) for s in ("ipopt-reduced", "ipopt", "paper")]
    for r in answers[1:]:
        assert r.J == pytest.approx(answers[0].J, rel=1e-6)


def _reference_frames(plant, fs, beta, u_f, frames):
    """x_hat of the three-step recursion written out by hand (no family code)."""
    op = plant.trim()
    dt = 1.0 / fs
    x = op.x0.copy()
    d1 = d2 = plant.rhs(op.x0, op.u0)
    out = [x.copy()]
    for k in range(frames):
        d0 = plant.rhs_function(x, u_f[k]).full().ravel()
        x = x + dt * (beta * d0 + (1 - beta) * (2 * d1 - d2))
        d1, d2 = d0, d1
        out.append(x.copy())
    return np.array(out)


def test_simulate_uses_the_familys_frame():
    plant = load_plant("pendulum")
    beta = np.array([1.3, 1.1])
    res = simulate(plant, 100.0, beta, FAMILY, None, "step:0.05@0.02", 0.5)
    assert res.steps == 3 and not res.diverged
    ref = _reference_frames(plant, 100.0, beta, res.u_f_frames, res.frames)
    assert np.allclose(res.x_hat_frames, ref, rtol=0, atol=1e-13)
    # the Euler member simulates like one-step Euler, frame for frame
    e3 = simulate(plant, 100.0, 1.0, FAMILY, None, "step:0.05@0.02", 0.5)
    e1 = simulate(plant, 100.0, 1.0, 1, None, "step:0.05@0.02", 0.5)
    assert np.array_equal(e3.x_hat_frames, e1.x_hat_frames)
    assert e3.error_integral == e1.error_integral


CC = shutil.which("cc") or shutil.which("gcc")

DRIVER = r"""
#include <stdio.h>
#include "{pre}_frame.h"
int main(void) {{
    {pre}_frame_state s;
    double u[{P}_FRAME_NU];
    int k, i;
    if ({pre}_frame_init(&s)) return 1;
    for (k = 0; k < {frames}; ++k) {{
        for (i = 0; i < {P}_FRAME_NU; ++i) u[i] = {pre}_frame_u0[i] + (k >= 5 ? 0.05 : 0.0);
        if ({pre}_frame_step(&s, u, 0)) return 2;
        for (i = 0; i < {P}_FRAME_NX; ++i) printf("%.17g ", s.x[i]);
        printf("\n");
    }}
    return 0;
}}
"""


@pytest.mark.skipif(CC is None, reason="no system C compiler (cc/gcc) on PATH")
def test_generated_c_runs_the_familys_update(tmp_path):
    plant = load_plant("pendulum")
    beta = np.array([1.3, 1.1])
    gen = generate_c(plant, 100.0, beta, FAMILY, tmp_path / "gen", formula="three-step test")
    assert gen.steps == 3
    header = gen.header.read_text()
    assert "PENDULUM_FRAME_NX * 2" in header and FAMILY.update_text in header
    frames = 200
    (tmp_path / "driver.c").write_text(DRIVER.format(pre=gen.prefix, P=gen.prefix.upper(),
                                                     frames=frames))
    exe = tmp_path / "driver"
    res = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Werror", "-I", str(gen.source.parent),
                          str(tmp_path / "driver.c"), str(gen.source), "-lm", "-o", str(exe)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    c_rows = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    op = plant.trim()
    u_f = np.array([op.u0 + (0.05 if k >= 5 else 0.0) for k in range(frames)])
    ref = _reference_frames(plant, 100.0, beta, u_f, frames)[1:]
    # same double arithmetic up to compiler reordering/FMA: rounding level after 200 frames
    scale = np.max(np.abs(ref), axis=0)
    assert np.max(np.abs(c_rows - ref) / scale) < 1e-12
    assert np.ptp(ref, axis=0).max() > 1e-4  # the step moved the state


class SplitTwoStep(FormulaFamily):
    """The two-step family with each coefficient split in two halves acting on the same row:
    ``Phi_bar(b, c) = Phi + Pi_1 diag(b) N/2 + Pi_1 diag(c) N/2`` (two coefficients per
    state, as a family with several coefficients per state has)."""

    name = "test-split-two-step"
    steps = 2
    lags = 1

    def __init__(self):
        from optdisc.families.registry import FAMILIES

        self.base = FAMILIES["two-step"]

    def parameter_names(self, state_names):
        return tuple(f"{s}.{half}" for half in ("a", "b") for s in state_names)

    def matrices(self, ctx):
        m = self.base.matrices(ctx)
        return FamilyMatrices(m.Phi, np.hstack([m.Pi, m.Pi]), np.vstack([m.N, m.N]) / 2.0,
                              m.S_prev)


def test_several_coefficients_on_one_row():
    """Phi_bar stays affine when coefficients share a row: (b, b) gives the two-step
    Phi_bar(b), and J follows."""
    plant = load_plant("rotor")
    split = make_problem(plant, 40.0, SplitTwoStep())
    ref = make_problem(plant, 40.0, 2)
    assert split.parameter_names[:2] == ("beta.a", "beta_dot.a") and len(split.parameter_names) == 8
    b = np.array([1.2, 1.6, 1.4, 1.5])
    # rounding of a sum of two halves: a few eps of the largest entry of N
    tol = 1e-14 * np.abs(ref.N).max()
    assert np.allclose(split.phibar(np.r_[b, b]), ref.phibar(b), rtol=0, atol=tol)
    c = np.array([0.3, 0.2, 0.1, 0.4])
    assert np.allclose(split.phibar(np.r_[b - c, b + c]), ref.phibar(b), rtol=0, atol=tol)
    assert not np.allclose(split.phibar(np.r_[b, b + c]), ref.phibar(b), rtol=0, atol=tol)
    assert cost(split, np.r_[b, b]) == pytest.approx(cost(ref, b), rel=1e-12)
