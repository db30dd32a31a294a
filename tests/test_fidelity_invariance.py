"""Property tests (hypothesis): J does not depend on the units or the order of the plant's
states.

The formulas act per state with a diagonal coefficient matrix B, and a diagonal change of
state coordinates ``x = D z`` (new units per state) or a permutation of the states commutes
with B. The plant's output, the prefilter, the input model and X0 (on the input-model state)
do not change, so J, e_ss^2, e_t^2 and the spectral radius must be the same for
``(D^-1 A D, D^-1 B, C D)`` and for the permuted plant with permuted coefficients, for every
hold. The library never uses this symmetry, so it checks the whole assembly of the augmented
system (Phi, Pi, N, M, Theta, X0) and the Lyapunov solves at once, on plants drawn at random.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from optdisc.fidelity import evaluate
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment
from optdisc.problem.holds import HOLDS

#: J is a sum of O(N^2) products of Lyapunov-solution entries; rescaling the states by up to
#: 1e2 in condition number costs a few digits of the double-precision result, not more.
RTOL = 1e-7

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True)


def _plant(seed: int, n: int, m: int, p: int):
    """A stable random plant (poles with real part <= -0.5 rad/s) with a feedthrough."""
    rng = np.random.default_rng(seed)
    X, Y = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    A = -(X @ X.T) / n - 0.5 * np.eye(n) + 2.0 * (Y - Y.T)
    B, C = rng.standard_normal((n, m)), rng.standard_normal((p, n))
    return A, B, C, 0.1 * rng.standard_normal((p, m))


def _same(a, b):
    assert a.stable == b.stable
    assert a.spectral_radius == pytest.approx(b.spectral_radius, rel=1e-10)
    if a.stable:
        for name in ("J", "e_ss2", "e_t2"):
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=RTOL, abs=1e-300), name


cases = st.fixed_dictionaries({
    "seed": st.integers(0, 2**31 - 1),
    "n": st.integers(1, 4),
    "m": st.integers(1, 2),
    "p": st.integers(1, 2),
    "steps": st.sampled_from((1, 2)),
    "fs": st.floats(10.0, 80.0),
    "hold": st.sampled_from(sorted(HOLDS)),
    "noise": st.booleans(),
}).filter(lambda c: c["steps"] == 2 or c["hold"] != "extrapolate")  # it needs x_hat_{k-1}


def _env(case):
    noise = 0.3 if case["noise"] else 0.0
    return Environment(hold=case["hold"], alpha=0.6 if case["noise"] else 1.0,
                       input_noise=noise, discretization_noise=noise)


def _beta(case, data):
    return np.array(data.draw(st.lists(st.floats(0.6, 1.8), min_size=case["n"],
                                       max_size=case["n"]), label="beta"))


@PROPERTY
@given(case=cases, data=st.data())
def test_J_independent_of_state_units(case, data):
    A, B, C, D = _plant(case["seed"], case["n"], case["m"], case["p"])
    scale = np.array(data.draw(st.lists(st.floats(0.1, 10.0), min_size=case["n"],
                                        max_size=case["n"]), label="scale"))
    beta = _beta(case, data)
    env = _env(case)
    Dm, Di = np.diag(scale), np.diag(1.0 / scale)
    base = make_problem((A, B, C, D), case["fs"], case["steps"], env)
    env_scaled = env
    if case["noise"]:  # W_I = w I in x-units is w D^-2 in z-units (z = D^-1 x)
        env_scaled = Environment(hold=case["hold"], alpha=0.6, input_noise=0.3,
                                 discretization_noise=list(0.3 / scale**2))
    scaled = make_problem((Di @ A @ Dm, Di @ B, C @ Dm, D), case["fs"], case["steps"], env_scaled)
    _same(evaluate(base, beta), evaluate(scaled, beta))


@PROPERTY
@given(case=cases, data=st.data())
def test_J_independent_of_state_order(case, data):
    A, B, C, D = _plant(case["seed"], case["n"], case["m"], case["p"])
    perm = np.array(data.draw(st.permutations(range(case["n"])), label="perm"))
    beta = _beta(case, data)
    env = _env(case)
    base = make_problem((A, B, C, D), case["fs"], case["steps"], env)
    permuted = make_problem((A[np.ix_(perm, perm)], B[perm], C[:, perm], D), case["fs"],
                            case["steps"], env)
    _same(evaluate(base, beta), evaluate(permuted, beta[perm]))
