"""The closed-form fidelity measure (optdisc.fidelity) against brute-force simulation.

The reference (tests/_bruteforce.py) steps the formula in discrete time, propagates the
continuous plant, prefilter and input model on a fine grid, reconstructs the simulator output
through the hold and integrates e(t)^2 with Simpson's rule; X0 is handled exactly by
linearity. It shares none of the library's Phi/N/M/Theta/Van Loan code.

Tolerance: RTOL = 1e-6 relative. The two error sources of the reference are (a) Simpson on 32
sub-steps per frame (measured: changing 16 -> 32 sub-steps moves the result by <= 1.4e-7, so the
32-step error is ~1e-8 since Simpson converges as h^4) and (b) truncating the infinite sum
after the squared slowest mode has decayed to 1e-9 of its start (horizon_frames). Both are well
below 1e-6, itself 100x tighter than a 1e-4 agreement.
"""

import control
import numpy as np
import pytest
from _bruteforce import build_reference, reference_e_ss2, reference_e_t2, transition_matrix

from optdisc.fidelity import evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import LTI, Environment

RTOL = 1e-6


def _lightly_damped():
    """Spring-mass with omega_n = 4 rad/s and damping ratio 0.02 (a control.StateSpace)."""
    wn, zeta = 4.0, 0.02
    return control.ss([[0, 1], [-wn**2, -2 * zeta * wn]], [[0], [wn**2]], [[1, 0]], [[0]])


def _leadlag():
    """A prefilter with feedthrough, (s + 30) / (s + 60) * 2: its output reads x_f and u, so the
    two-step history keeps both (exercises the Eq. 55 history block)."""
    return LTI(np.array([[-60.0]]), np.array([[1.0]]), np.array([[2 * (30.0 - 60.0)]]),
               np.array([[2.0]]))


def _second_order_input():
    """A coloured input model: u = C_u x_u with a damped second-order x_u (Eq. 7-8)."""
    return LTI(np.array([[0.0, 1.0], [-9.0, -3.0]]), np.array([[0.0], [3.0]]),
               np.array([[1.0, 0.2]]), np.zeros((1, 1)))


# (id, source, fs, steps, beta (scalar or per state), Environment)
E_T2_CASES = [
    ("rotor-ab2-35Hz-default-env", "rotor", 35.0, 2, 1.5, Environment()),
    ("rotor-2step-perstate-foh", "rotor", 40.0, 2, [1.3, 1.6, 1.2, 1.45],
     Environment(input_pole=-2.0, hold="foh")),
    ("rotor-2step-extrapolate-sphere", "rotor", 40.0, 2, 1.3,
     Environment(input_pole=-2.0, hold="extrapolate", initial_covariance="sphere",
                 prefilter_cutoff_hz=15.0)),
    ("rotor-euler-noprefilter", "rotor", 60.0, 1, 0.9,
     Environment(input_pole=-2.0, prefilter_order=0)),
    ("rotor-1step-foh-3rd-order-prefilter", "rotor", 80.0, 1, [1.0, 0.8, 1.1, 0.9],
     Environment(input_pole=-1.0, prefilter_order=3, prefilter_cutoff_hz=20.0, hold="foh")),
    ("pendulum-ab2-default-env", "pendulum", 20.0, 2, 1.5, Environment()),
    ("pendulum-1step-leadlag-sphere", "pendulum", 25.0, 1, 1.1,
     Environment(prefilter=_leadlag(), input_pole=-1.0, initial_covariance="sphere")),
    ("pendulum-2step-leadlag-sphere", "pendulum", 25.0, 2, [1.4, 1.2],
     Environment(prefilter=_leadlag(), input_pole=-1.0, initial_covariance="sphere",
                 hold="extrapolate")),
    ("two_mass-ab2-2inputs", "two_mass", 1200.0, 2, 1.5,
     Environment(input_pole=-5.0, prefilter_cutoff_hz=300.0)),
    ("two_mass-2step-foh", "two_mass", 2000.0, 2, [1.2, 1.4, 1.3, 1.1],
     Environment(input_pole=-5.0, hold="foh", prefilter_order=1)),
    ("lightly-damped-ab2", "lightly_damped", 50.0, 2, 1.5, Environment(input_pole=-1.0)),
    ("lightly-damped-euler-foh-coloured-input", "lightly_damped", 200.0, 1, 1.0,
     Environment(input_model=_second_order_input(), hold="foh")),
    ("lightly-damped-2step-extrapolate-sphere", "lightly_damped", 50.0, 2, [1.45, 1.5],
     Environment(input_pole=-1.0, hold="extrapolate", initial_covariance="sphere",
                 prefilter_order=1)),
]


def _source(name):
    if name == "lightly_damped":
        return _lightly_damped()
    return load_plant(name)


@pytest.fixture(scope="module")
def sources():
    return {name: _source(name) for name in ("rotor", "pendulum", "two_mass", "lightly_damped")}


@pytest.mark.parametrize("case", E_T2_CASES, ids=[c[0] for c in E_T2_CASES])
def test_e_t2_matches_brute_force(case, sources):
    _, name, fs, steps, beta, env = case
    problem = make_problem(sources[name], fs, steps, env)
    b = problem.check_beta(beta)
    fid = evaluate(problem, b)
    assert fid.stable
    ref, frames = reference_e_t2(problem, b)
    assert ref > 0
    assert fid.e_t2 == pytest.approx(ref, rel=RTOL), (fid.e_t2, ref, frames)
    assert fid.J == pytest.approx(fid.e_t2, rel=1e-12)  # alpha = 1: J is the transient part


# (id, source, fs, steps, beta, Environment) with noise: e_ss2 and J = (1-a) e_ss2 + a e_t2
E_SS2_CASES = [
    ("rotor-ab2-input-noise", "rotor", 35.0, 2, 1.5,
     Environment(alpha=0.5, input_noise=0.3, input_pole=-2.0)),
    ("rotor-ab2-default-pole-alpha1", "rotor", 35.0, 2, 1.5, Environment(input_noise=0.3)),
    ("rotor-2step-all-noises-foh", "rotor", 40.0, 2, [1.3, 1.6, 1.2, 1.45],
     Environment(alpha=0.3, input_noise=0.3, prefilter_noise=[1e-4, 2e-4],
                 discretization_noise=[1e-6, 1e-5, 1e-6, 1e-5], input_pole=-2.0, hold="foh")),
    ("rotor-2step-extrapolate-alpha0", "rotor", 40.0, 2, 1.3,
     Environment(alpha=0.0, input_noise=0.2, hold="extrapolate")),
    ("rotor-euler-noprefilter", "rotor", 60.0, 1, 0.9,
     Environment(alpha=0.2, input_noise=0.2, prefilter_order=0)),
    ("pendulum-leadlag-2step", "pendulum", 25.0, 2, [1.4, 1.2],
     Environment(alpha=0.4, prefilter=_leadlag(), input_noise=0.5, prefilter_noise=0.01,
                 input_pole=-1.0)),
    ("two_mass-noise", "two_mass", 1500.0, 2, 1.4,
     Environment(alpha=0.6, input_noise=[0.5, 2.0], input_pole=-5.0, prefilter_order=1,
                 discretization_noise=1e-8)),
    ("lightly-damped-ab2", "lightly_damped", 50.0, 2, 1.5,
     Environment(alpha=0.5, input_noise=1.0, input_pole=-1.0)),
    ("lightly-damped-coloured-input-euler", "lightly_damped", 200.0, 1, 1.0,
     Environment(alpha=0.5, input_noise=1.0, input_model=_second_order_input(), hold="foh")),
]


@pytest.mark.parametrize("case", E_SS2_CASES, ids=[c[0] for c in E_SS2_CASES])
def test_e_ss2_matches_stationary_covariance(case, sources):
    _, name, fs, steps, beta, env = case
    problem = make_problem(sources[name], fs, steps, env)
    b = problem.check_beta(beta)
    fid = evaluate(problem, b)
    assert fid.stable
    ref = reference_e_ss2(problem, b)
    assert ref > 0
    # quadrature of W_c and of the intersample variance on 32 Simpson sub-steps: measured
    # 16 -> 32 changes <= 1.5e-7 relative, so RTOL = 1e-6 holds with margin
    assert fid.e_ss2 == pytest.approx(ref, rel=RTOL), (fid.e_ss2, ref)
    alpha = env.alpha
    assert fid.J == pytest.approx((1 - alpha) * fid.e_ss2 + alpha * fid.e_t2, rel=1e-12)


def test_rotor_e_ss2_includes_mprime_when_alpha_is_one(sources):
    """Regression: with alpha = 1 the tr M' part of e_ss2 (Eq. 37) was dropped (it only
    affects the reported e_ss2, not J). It is the intersample noise through the plant, so it
    is there whatever alpha weights it by."""
    p1 = make_problem(sources["rotor"], 35.0, 2, Environment(input_noise=0.3, alpha=1.0))
    p5 = make_problem(sources["rotor"], 35.0, 2, Environment(input_noise=0.3, alpha=0.5))
    assert p1.trace_Mprime > 0
    assert p1.trace_Mprime == pytest.approx(p5.trace_Mprime, rel=1e-12)
    b = np.full(4, 1.5)
    assert evaluate(p1, b).e_ss2 == pytest.approx(evaluate(p5, b).e_ss2, rel=1e-12)


@pytest.mark.parametrize("case", E_T2_CASES[:4] + E_T2_CASES[6:9],
                         ids=[c[0] for c in E_T2_CASES[:4] + E_T2_CASES[6:9]])
def test_spectral_radius_matches_brute_force_frame_map(case, sources):
    """The spectral radius of Phi_bar equals that of the frame map the reference simulator
    applies (built by stepping basis vectors; its state keeps u_f,k-1 instead of the history
    block, so only the non-zero part of the spectrum is shared)."""
    _, name, fs, steps, beta, env = case
    problem = make_problem(sources[name], fs, steps, env)
    b = problem.check_beta(beta)
    T = transition_matrix(build_reference(problem), b)
    rho_ref = np.max(np.abs(np.linalg.eigvals(T)))
    # 1e-9: both are eigenvalues of small well-conditioned matrices; the reference builds
    # exp(A dt) as exp(A dt/64)^64, which differs from expm(A dt) at round-off level
    assert evaluate(problem, b).spectral_radius == pytest.approx(rho_ref, rel=1e-9)


# -- property test: random stable plants ---------------------------------------------------

def _random_plant(rng, n, m, p):
    """A random asymptotically stable plant with eigenvalue real parts in [-6, -0.4]."""
    A = rng.normal(size=(n, n)) * 2.0
    shift = np.max(np.linalg.eigvals(A).real) + rng.uniform(0.4, 3.0)
    A -= shift * np.eye(n)
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(p, n))
    D = rng.normal(size=(p, m)) * rng.choice([0.0, 0.5])
    return control.ss(A, B, C, D)


RANDOM_SHAPES = [(1, 1, 1), (2, 1, 2), (3, 2, 1), (4, 2, 2), (5, 1, 1), (5, 2, 2), (2, 2, 1),
                 (3, 1, 2)]


@pytest.mark.parametrize("shape", RANDOM_SHAPES, ids=[f"n{n}m{m}p{p}" for n, m, p in RANDOM_SHAPES])
def test_random_stable_plants_match_brute_force(shape):
    n, m, p = shape
    rng = np.random.default_rng(1000 * n + 100 * m + p)  # seeded per shape
    sys = _random_plant(rng, n, m, p)
    steps = int(rng.choice([1, 2]))
    holds = ["zoh", "foh"] + (["extrapolate"] if steps == 2 else [])
    env = Environment(
        alpha=float(rng.uniform(0.0, 1.0)),
        prefilter_order=int(rng.integers(0, 3)),
        input_pole=float(-rng.uniform(0.5, 3.0)),
        input_noise=float(rng.uniform(0.1, 1.0)),
        discretization_noise=float(rng.choice([0.0, 1e-4])),
        initial_covariance=str(rng.choice(["input", "sphere"])),
        hold=str(rng.choice(holds)),
    )
    beta = rng.uniform(0.9, 1.4, size=n) if steps == 2 else rng.uniform(0.7, 1.1, size=n)
    # frame rate: start at 3x the fastest plant or input rate (rad/s read as Hz, i.e. ~19
    # frames per time constant) and raise it until the formula is comfortably stable
    fastest = max(np.max(np.abs(np.linalg.eigvals(sys.A))), -env.input_pole)
    fs = 3.0 * fastest
    for _ in range(20):
        problem = make_problem(sys, fs, steps, env)
        fid = evaluate(problem, beta)
        if fid.stable and fid.spectral_radius < 0.995:
            break
        fs *= 1.5
    assert fid.stable
    assert np.isfinite(fid.J) and fid.J >= 0 and fid.e_t2 >= 0 and fid.e_ss2 >= 0
    ref_t, _ = reference_e_t2(problem, beta)
    ref_ss = reference_e_ss2(problem, beta)
    assert fid.e_t2 == pytest.approx(ref_t, rel=RTOL)
    assert fid.e_ss2 == pytest.approx(ref_ss, rel=RTOL)
    assert fid.J == pytest.approx((1 - env.alpha) * ref_ss + env.alpha * ref_t, rel=RTOL)
