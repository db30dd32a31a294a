"""The frame integrals and J of a badly scaled plant: an input or state in other units.

A plant whose input is measured in other units has its input matrix scaled by ``g``; J then
scales by exactly ``g**2`` (the simulation and the plant see the same input). The augmented
matrix then holds a gain ``g`` next to entries of order one; the integrals are computed on
its balanced form and mapped back exactly.
"""

import mpmath as mp
import numpy as np
import pytest

from optdisc.fidelity import evaluate
from optdisc.numerics.integrals import interval_integrals
from optdisc.problem.augmented import make_problem

A_SPRING = np.array([[0.0, 1.0], [-16.0, -1.6]])


def _plant(g=1.0, h=1.0):
    return A_SPRING, np.array([[0.0], [g]]), np.array([[h, 0.0]])


@pytest.mark.parametrize("steps,beta", [(2, [1.5, 1.5]), (1, [1.0, 1.0])])
@pytest.mark.parametrize("g", [1e3, 1e10, 1e20, 1e-10])
def test_J_scales_with_the_square_of_the_input_gain(g, steps, beta):
    # Before balancing the error was 1e-8 relative at g = 1e10 and 1.2 % at 1e20. The tolerance
    # 1e-13 is a few hundred roundings of the Lyapunov solves and doublings.
    J1 = evaluate(make_problem(_plant(), 30.0, steps), beta).J
    Jg = evaluate(make_problem(_plant(g=g), 30.0, steps), beta).J
    assert Jg / (J1 * g * g) == pytest.approx(1.0, abs=1e-13)


def _mp_expm_integrals(A, t, Q, R, dps=40):
    """Phi, W and G of a 2x2 A by mpmath's expm and tanh-sinh quadrature (independent)."""
    with mp.workdps(dps):
        Am, Qm, Rm = mp.matrix(A.tolist()), mp.matrix(Q.tolist()), mp.matrix(R.tolist())

        def E(s):
            return mp.expm(Am * s)

        def entry(f, i, j):
            return mp.quad(lambda s: f(s)[i, j], [0, t])

        W = mp.matrix(2, 2)
        G = mp.matrix(2, 2)
        for i in range(2):
            for j in range(2):
                W[i, j] = entry(lambda s: E(s) * Qm * E(s).T, i, j)
                G[i, j] = entry(lambda s: E(s).T * Rm * E(s), i, j)
        return tuple(np.array(X.tolist(), dtype=float) for X in (E(t), W, G))


def test_balanced_integrals_agree_with_mpmath():
    # A state in other units: x2 -> 1e12 x2 makes A = [[0, 1e-12], [-1.6e13, -1.6]].
    D = np.diag([1.0, 1e12])
    A = np.linalg.solve(D, A_SPRING) @ D
    Q = np.array([[1.0, 0.0], [0.0, 1e-24]])
    R = np.array([[1.0, 0.0], [0.0, 0.0]])
    t = 1.0 / 30.0
    out = interval_integrals(A, t, Q=Q, R=R)
    Phi, W, G = _mp_expm_integrals(A, t, Q, R)
    # entrywise relative to each entry's own size: the balanced path keeps every entry's
    # relative accuracy although they span 24 orders of magnitude
    for got, ref in ((out.Phi, Phi), (out.W, W), (out.G, G)):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0.0)
