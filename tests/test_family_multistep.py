"""The open s-step families (optdisc.families.multistep): order conditions, J against
brute-force time stepping and the paper's families, the textbook stability intervals of AB3
and AB4, the adjoint gradient, the solvers, simulation and generated C, and the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from fractions import Fraction

import control
import numpy as np
import pytest
from _bruteforce import build_reference, fine_propagators, horizon_frames, simpson_weights

from optdisc.analysis.simulate import simulate
from optdisc.design import design
from optdisc.errors import (
    DimensionError,
    NothingToOptimiseError,
    OptdiscError,
    ParameterValueError,
)
from optdisc.export.codegen import generate_c
from optdisc.families.multistep import MultistepFamily, adams_weights, order_conditions
from optdisc.families.registry import FAMILIES, family_for, get_family, get_formula
from optdisc.fidelity import cost, cost_and_gradient, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment

pytestmark = pytest.mark.filterwarnings("ignore::optdisc.design.checks.LemmaWarning")

ROTOR = load_plant("rotor")


def test_adams_weights_are_the_textbook_ones():
    expect = {1: [1], 2: [Fraction(3, 2), Fraction(-1, 2)],
              3: [Fraction(23, 12), Fraction(-16, 12), Fraction(5, 12)],
              4: [Fraction(55, 24), Fraction(-59, 24), Fraction(37, 24), Fraction(-9, 24)]}
    for s, w in expect.items():
        assert adams_weights(s) == pytest.approx([float(v) for v in w], rel=0, abs=1e-15)


@pytest.mark.parametrize("s,p", [(s, p) for s in range(1, 5) for p in range(s + 1)])
def test_parametrization_satisfies_the_order_conditions(s, p):
    """b0 + Z phi meets V b = c for any phi, and Z spans the whole null space of V."""
    fam = MultistepFamily(s, p)  # also (1, 0) and (2, 1), registered as the paper's families
    V, c = order_conditions(s, p)
    assert np.allclose(V @ fam.b0, c, atol=1e-14)
    assert np.allclose(V @ fam.Z, 0.0, atol=1e-13)
    assert np.linalg.matrix_rank(fam.Z) == s - p
    rng = np.random.default_rng(s * 10 + p)
    phi = rng.normal(size=(s - p) * 3)
    B = fam.coefficients(phi, 3)
    assert np.allclose(V @ B, c[:, None], atol=1e-12)
    assert np.allclose(fam.parameters_from_coefficients(B, 3), phi, atol=1e-12)


def test_order_violation_is_refused():
    with pytest.raises(ParameterValueError, match="order-1 conditions"):
        family_for(3, 1).parameters_from_coefficients(np.ones((3, 2)), 2)


def test_registry_and_paper_families():
    assert family_for(1, 0) is FAMILIES["one-step"] and family_for(2) is FAMILIES["two-step"]
    assert get_family(3) is family_for(3, 1) and get_family(4).order == 1
    assert get_formula("ab3").family == "3-step-order3"
    assert get_formula("ab1").beta == 1.0


@pytest.mark.parametrize("fs", [25.0, 50.0])
def test_members_equal_the_paper_families(fs):
    """The same formula written in two families has the same J (rel 1e-12: two Lyapunov
    solves of different size)."""
    two = make_problem(ROTOR, fs, 2)
    b = np.array([1.2, 1.6, 1.4, 1.5])
    ref = cost(two, b)
    for fam in (family_for(2, 0), family_for(2, 1, "full"), family_for(3, 1), family_for(4, 0),
                family_for(3, 0, "full")):
        n = 4
        raw = np.vstack([b, 1 - b] + [np.zeros(n)] * (fam.steps - 2))
        if fam.structure == "full":
            raw = np.array([np.diag(r) for r in raw])
        pr = make_problem(ROTOR, fs, fam)
        assert cost(pr, fam.parameters_from_coefficients(raw, n)) == pytest.approx(ref,
                                                                                  rel=1e-12)
    one = make_problem(ROTOR, fs, 1)
    full1 = make_problem(ROTOR, fs, family_for(1, 0, "full"))
    assert cost(full1, np.diag(b).ravel()) == pytest.approx(cost(one, b), rel=1e-12)


def _scalar(lam):
    return control.ss([[lam]], [[-lam]], [[1.0]], [[0.0]])


@pytest.mark.parametrize("name,edge", [("ab3", -6.0 / 11.0), ("ab4", -3.0 / 10.0)])
def test_real_axis_stability_interval(name, edge):
    """On x' = lam x at dt = 1 the simulator is stable exactly for h lam in (edge, 0):
    the textbook real-axis intervals of AB3 (-6/11, 0) and AB4 (-3/10, 0)."""
    f = get_formula(name)
    fam = get_family(f.family)
    for ratio, stable in ((0.05, True), (0.5, True), (0.99, True), (1.01, False),
                          (1.5, False)):
        pr = make_problem(_scalar(ratio * edge), 1.0, fam,
                          Environment(prefilter_order=0, input_pole=-0.01))
        fid = evaluate(pr, f.beta_vector(1))
        assert (fid.simulator_spectral_radius < 1.0) is stable, (ratio, fid)


def _reference_e_t2(problem, B, ns=32):
    """Brute-force e_t^2 of the s-step update with weights B (steps x n, diagonal), zoh hold,
    X0 on the input model only (every history starts at zero): the simulator stepped as the
    formula reads, the continuous blocks on a fine grid, Simpson in each frame."""
    ref = build_reference(problem)
    assert ref.hold == "zoh" and problem.env.initial_covariance == "input"
    lay = problem.layout
    lam, Q = np.linalg.eigh(problem.X0)
    keep = lam > 1e-14
    V = Q[:, keep] * np.sqrt(lam[keep])
    eta = np.vstack([V[lay.f], V[lay.p], V[lay.u]])
    R = V.shape[1]
    s = B.shape[0]
    E = fine_propagators(ref.Acont, ref.dt, ns)
    w = simpson_weights(ns, ref.dt / ns)
    xh = np.zeros((ref.n, R))
    hist = [np.zeros((ref.n, R)) for _ in range(s - 1)]
    frames = horizon_frames(0.9995, 1e-9) if problem.fs < 100 else 40000
    total = 0.0
    for _ in range(frames):
        uf = ref.Ufcont @ eta
        y = \
            np.einsum("pe,jer->jpr", ref.Ycont, E @ eta)
        yhat = ref.C @ xh + ref.D @ uf
        total += float(np.sum(np.sum((y - yhat[None]) ** 2, axis=(1, 2)) * w))
        d = ref.A @ xh + ref.B @ uf
        derivs = [d] + hist
        xh = xh + ref.dt * sum(B[j][:, None] * derivs[j] for j in range(s))
        hist = ([d] + hist)[: s - 1]
        eta = E[-1] @ eta
    return total


@pytest.mark.slow
@pytest.mark.parametrize("name,fs", [("ab3", 60.0), ("ab4", 100.0), ("random3", 60.0),
                                     ("random4", 100.0)])
def test_J_matches_brute_force_on_the_rotor(name, fs):
    """J of three- and four-step members (AB3, AB4 and random consistent weights per state)
    against the brute-force simulation (rel 1e-6: Simpson on 32 sub-steps and the truncated
    horizon)."""
    rng = np.random.default_rng(len(name) + int(fs))
    s = int(name[-1])
    if name.startswith("ab"):
        fam, beta = get_family(get_formula(name).family), get_formula(name).beta_vector(4)
    else:
        fam = family_for(s, 1)
        beta = fam.start_candidates(4)[0][1] + rng.uniform(-0.05, 0.05, (s - 1) * 4)
    pr = make_problem(ROTOR, fs, fam)
    fid = evaluate(pr, beta)
    assert fid.stable
    ref = _reference_e_t2(pr, fam.coefficients(beta, 4))
    assert fid.J == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_J_matches_brute_force_on_random_plants(seed):
    rng = np.random.default_rng(100 + seed)
    n, m = int(rng.integers(1, 4)), 1
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.5, 2.0)) * np.eye(n)
    plant = control.ss(A, rng.normal(size=(n, m)), rng.normal(size=(1, n)), np.zeros((1, m)))
    s = 3 + seed % 2
    fam = family_for(s, int(rng.integers(0, s)))
    env = Environment(prefilter_order=int(rng.integers(0, 2)), input_pole=-1.0)
    fs = 20.0 * max(np.max(np.abs(np.linalg.eigvals(A))), 1.0)
    beta = fam.start_candidates(n)[-1][1] + rng.uniform(-0.03, 0.03, (s - fam.order) * n)
    pr = make_problem(plant, fs, fam, env)
    fid = evaluate(pr, beta)
    assert fid.stable
    ref = _reference_e_t2(pr, fam.coefficients(beta, n))
    assert fid.J == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("fam", [family_for(3, 1), family_for(4, 2), family_for(3, 0, "full")],
                         ids=lambda f: f.name)
def test_gradient_and_newton_matrix_by_differences(fam):
    pr = make_problem(ROTOR, 40.0, fam)
    rng = np.random.default_rng(3)
    ab2 = next(b for name, b in fam.start_candidates(4) if name.startswith("ab2"))
    b = ab2 + 0.003 * rng.normal(size=pr.n_params)
    sens = cost_and_gradient(pr, b)
    h = 1e-5
    E = np.eye(pr.n_params)
    fd = np.array([(cost(pr, b + h * e) - cost(pr, b - h * e)) / (2 * h) for e in E])
    # central differences: h^2 J''' and J's rounding / h, both far below the gradient's size
    assert np.allclose(sens.gradient, fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))
    assert np.allclose(sens.hessian, sens.hessian.T, atol=1e-12 * np.max(np.abs(sens.hessian)))


def test_no_free_coefficient_is_refused_for_design():
    pr = make_problem(ROTOR, 60.0, get_family("3-step-order3"))
    with pytest.raises(NothingToOptimiseError, match="no free coefficient"):
        design(pr)
    with pytest.raises(DimensionError, match="no free coefficient"):
        evaluate(pr, [1.0])


@pytest.mark.slow
@pytest.mark.parametrize("s,fs", [(3, 30.0), (4, 60.0)])
def test_solvers_agree(s, fs):
    """IPOPT reduced and full space reach the same J (rel 1e-6); the paper's algorithm,
    whose Eq. (65) step converges linearly (it exceeds 10000 iterations from AB2 here),
    started 1e-3 away from that answer converges back to it."""
    pr = make_problem(ROTOR, fs, family_for(s, 1))
    red, full = design(pr, "ipopt-reduced"), design(pr, "ipopt")
    for r in (red, full):
        assert r.converged and r.stable
    assert full.J == pytest.approx(red.J, rel=1e-6)
    rng = np.random.default_rng(s)
    paper = design(pr, "paper", beta0=red.beta + 1e-3 * rng.normal(size=red.beta.size))
    assert paper.converged and paper.J == pytest.approx(red.J, rel=1e-6)
    # the larger family contains the two-step family: it is no worse
    two = design(make_problem(ROTOR, fs, 2))
    assert red.J <= two.J * (1 + 1e-9)


def test_simulate_steps_the_formula():
    plant = load_plant("pendulum")
    fam = family_for(4, 1, "full")
    rng = np.random.default_rng(5)
    beta = fam.start_candidates(2)[-1][1] + 0.02 * rng.normal(size=12)
    res = simulate(plant, 100.0, beta, fam, None, "step:0.05@0.02", 0.3)
    B = fam.coefficients(beta, 2)
    op = plant.trim()
    x = op.x0.copy()
    d0 = plant.rhs(op.x0, op.u0)
    hist = [d0] * 3
    out = [x.copy()]
    for k in range(res.frames):
        d = plant.rhs_function(x, res.u_f_frames[k]).full().ravel()
        x = x + 0.01 * sum(B[j] @ v for j, v in enumerate([d] + hist))
        hist = [d] + hist[:2]
        out.append(x.copy())
    assert np.allclose(res.x_hat_frames, np.array(out), rtol=0, atol=1e-13)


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
@pytest.mark.parametrize("fam", [family_for(3, 1), family_for(4, 0, "full"),
                                 get_family("3-step-order3")], ids=lambda f: f.name)
def test_generated_c_matches_python_stepping(fam, tmp_path):
    """The generated frame, compiled, against simulate()'s CasADi frames: 1e-12 relative
    (the same double arithmetic up to the compiler's ordering)."""
    plant = load_plant("pendulum")
    rng = np.random.default_rng(7)
    beta = fam.start_candidates(2)[-1][1]
    beta = beta + 0.02 * rng.normal(size=beta.size)
    gen = generate_c(plant, 100.0, beta, fam, tmp_path / "gen")
    frames = 200
    (tmp_path / "d.c").write_text(DRIVER.format(pre=gen.prefix, P=gen.prefix.upper(),
                                                frames=frames))
    exe = tmp_path / "d"
    r = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Werror", "-I", str(gen.source.parent),
                        str(tmp_path / "d.c"), str(gen.source), "-lm", "-o", str(exe)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    c_rows = np.array([[float(v) for v in line.split()] for line in run.stdout.splitlines()])
    op = plant.trim()
    u = np.array([op.u0 + (0.05 if k >= 5 else 0.0) for k in range(frames)])
    B = fam.coefficients(beta, 2)
    x, hist = op.x0.copy(), [plant.rhs(op.x0, op.u0)] * (fam.steps - 1)
    ref = []
    for k in range(frames):
        d = plant.rhs_function(x, u[k]).full().ravel()
        ders = [d] + hist
        x = x + 0.01 * sum((B[j] @ ders[j] if B.ndim == 3 else B[j] * ders[j])
                           for j in range(fam.steps))
        hist = ([d] + hist)[: fam.steps - 1]
        ref.append(x.copy())
    ref = np.array(ref)
    assert np.max(np.abs(c_rows - ref) / np.max(np.abs(ref), axis=0)) < 1e-12
    assert np.ptp(ref, axis=0).max() > 1e-4


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "optdisc", *args], capture_output=True,
                          text=True)


def test_cli_evaluate_ab3_ab4():
    for name in ("ab3", "ab4"):
        r = _cli("evaluate", "rotor", "--fs", "50", "--formula", name, "--json")
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["steps"] == int(name[-1]) and out["order"] == out["steps"]
        assert "simulator_spectral_radius" in out and "spectral_radius" in out
        assert np.allclose(out["coefficients"][0], adams_weights(out["steps"])[0])
    assert json.loads(_cli("evaluate", "rotor", "--fs", "50", "--formula", "ab3",
                           "--json").stdout)["J"] > 0


def test_cli_design_coefficients_evaluate_to_its_J():
    r = _cli("design", "rotor", "--fs", "60", "--steps", "3", "--order", "1", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["converged"] and d["stable"] and d["structure"] == "diagonal"
    text = ";".join(",".join(repr(v) for v in Bj) for Bj in d["coefficients"])
    e = _cli("evaluate", "rotor", "--fs", "60", "--coefficients", text, "--json")
    assert e.returncode == 0, e.stderr
    assert json.loads(e.stdout)["J"] == pytest.approx(d["J"], rel=1e-10)


@pytest.mark.parametrize("args,needle", [
    (["--steps", "0", "--beta", "1"], "invalid choice: 0"),
    (["--steps", "5", "--beta", "1"], "invalid choice: 5"),
    (["--steps", "2", "--order", "3", "--beta", "1"], "order must be an integer from 0 to"),
    (["--coefficients", "1,1,1;1,1"], "each step needs 4 numbers"),
    (["--coefficients", "1,1,1,x"], "'x' is not a number"),
    (["--coefficients", "1,1,1,1;0,0,0,0", "--order", "2"], "order-2 conditions"),
    (["--formula", "ab7"], "unknown formula 'ab7'"),
])
def test_cli_bad_input(args, needle):
    r = _cli("evaluate", "rotor", "--fs", "50", *args)
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr


def _nested_chain(plant, fs, env=None):
    """J of the consistent diagonal families s = 2, 3, 4, each designed by the search from
    its classical members and the previous family's optimum, embedded (B_{s-1} = 0)."""
    from optdisc.design.search import embed, search

    out, prev = [], None
    for s in (2, 3, 4):
        fam = family_for(s, 1)
        pr = make_problem(plant, fs, fam, env)
        start = [] if prev is None else [embed(prev[0], prev[1], fam, pr.n)]
        try:
            best = search(pr, starts=0, nested=False, previous=start).best
            out.append(best.J)
            prev = (fam, best.beta)
        except OptdiscError:
            out.append(None)
            prev = None
    return out


def _assert_monotone(chain):
    done = [j for j in chain if j is not None]
    assert done, chain
    for a, b in zip(chain, chain[1:]):
        if a is not None and b is not None:
            assert b <= a * (1 + 1e-9), chain


@pytest.mark.slow
@pytest.mark.parametrize("fs", [25.0, 35.0, 60.0])
def test_nested_monotonicity_on_the_rotor(fs):
    _assert_monotone(_nested_chain(ROTOR, fs))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(20))
def test_nested_monotonicity_on_random_plants(seed):
    rng = np.random.default_rng(500 + seed)
    n = int(rng.integers(1, 4))
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.3, 2.0)) * np.eye(n)
    plant = control.ss(A, rng.normal(size=(n, 1)), rng.normal(size=(1, n)), np.zeros((1, 1)))
    fs = float(rng.uniform(2.0, 8.0)) * max(np.max(np.abs(np.linalg.eigvals(A))), 1.0)
    _assert_monotone(_nested_chain(plant, fs, Environment(input_pole=-0.5)))


def test_search_reports_minima_and_embeds_the_nested_optimum():
    from optdisc.design.search import embed, search

    pr = make_problem(ROTOR, 50.0, family_for(3, 1))
    res = search(pr, starts=2, seed=1)
    assert res.distinct_minima >= 1 and res.runs >= 3
    assert any("nested family two-step" in s for s in res.sources)
    two = design(make_problem(ROTOR, 50.0, 2))
    b = embed(get_family(2), two.beta, family_for(3, 1), 4)
    assert cost(pr, b) == pytest.approx(two.J, rel=1e-10)
    assert res.best.J <= two.J


def test_cli_design_search_json():
    r = _cli("design", "rotor", "--fs", "50", "--steps", "3", "--json", "--starts", "1")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["distinct_minima"] >= 1 and d["search_runs"] >= 3 and d["order"] == 1


def test_cli_search_counts_no_minimum_where_no_run_converged():
    """The consistent full two-step family at 35 Hz converges from no start within 20
    iterations: the search reports its best answer as not converged (exit 3), counts the
    runs the limit stopped and no minimum."""
    args = ("design", "rotor", "--fs", "35", "--steps", "2", "--order", "1", "--structure",
            "full", "--max-iter", "20")
    r = _cli(*args, "--json")
    assert r.returncode == 3, r.stderr
    d = json.loads(r.stdout)
    assert not d["converged"] and d["distinct_minima"] == 0 and d["minima"] == []
    assert d["search_unconverged"] >= 1
    assert d["search_unconverged"] + d["search_failed"] == d["search_runs"]
    r = _cli(*args)
    assert r.returncode == 3 and "not converged), no run converged" in r.stdout


@pytest.mark.parametrize("fs", [12.0, 20.0])
def test_full_one_step_designs_below_30_hz_from_the_zoh_equivalent(fs):
    """No classical member of the free full one-step family is stable at these rates; the
    ZOH equivalent is (its simulator block is exactly e^{A dt}, to rounding), and the design
    started from it converges to a stable formula no worse than it."""
    import scipy.linalg as sla

    from optdisc.design.start import exact_candidates

    pr = make_problem(ROTOR, fs, family_for(1, 0, "full"))
    for _, b in pr.family.start_candidates(pr.n):
        assert not evaluate(pr, b).stable
    (label, b), = exact_candidates(pr)
    idx = pr.layout.simulator
    S = pr.phibar(b)[np.ix_(idx, idx)]
    assert np.max(np.abs(S - sla.expm(pr.plant.A / fs))) < 1e-13
    r = design(pr)
    assert r.converged and r.stable and "ZOH" in r.start
    assert r.J <= evaluate(pr, b).J


def test_beta_by_state_names_every_coefficient():
    pr = make_problem(ROTOR, 40.0, family_for(3, 1))
    r = design(pr, beta0=pr.family.start_candidates(pr.n)[0][1])
    d = r.as_dict()["beta_by_state"]
    assert list(d) == list(pr.parameter_names) and len(d) == pr.n_params
    assert list(d.values()) == [float(v) for v in r.beta]
    two = design(make_problem(ROTOR, 40.0, 2))
    assert list(two.beta_by_state) == list(ROTOR.linearize().state_names)
