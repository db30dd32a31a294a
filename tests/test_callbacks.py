"""The CasADi callbacks of the reduced-space designs hand CasADi exactly the numpy values,
Jacobians and Hessians, in CasADi's layouts (buffers of column-major nonzeros)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from optdisc.design.callbacks import ObjectiveGradient, ObjectiveHessian, VectorCallback


class _Two:
    """Two smooth functions of three variables with hand-written derivatives."""

    m, n = 2, 3

    def f(self, b):
        return np.array([b[0] ** 2 * b[1] + np.sin(b[2]), b[0] * b[1] * b[2] + b[2] ** 3])

    def jac(self, b):
        return np.array([[2 * b[0] * b[1], b[0] ** 2, np.cos(b[2])],
                         [b[1] * b[2], b[0] * b[2], b[0] * b[1] + 3 * b[2] ** 2]])

    def hess(self, b):
        h0 = np.array([[2 * b[1], 2 * b[0], 0.0], [2 * b[0], 0.0, 0.0],
                       [0.0, 0.0, -np.sin(b[2])]])
        h1 = np.array([[0.0, b[2], b[1]], [b[2], 0.0, b[0]], [b[1], b[0], 6 * b[2]]])
        return np.stack([h0, h1])


class _One(_Two):
    m = 1

    def f(self, b):
        return super().f(b)[:1]

    def jac(self, b):
        return super().jac(b)[:1]

    def hess(self, b):
        return super().hess(b)[:1]


B = np.array([0.7, -1.3, 0.4])


def test_vector_callback_values_jacobian_and_hessians_reach_casadi():
    values = _Two()
    cb = VectorCallback("two", values)
    x = ca.MX.sym("x", 3)
    y = cb(x)
    lam = ca.MX.sym("lam", 2)
    fun = ca.Function("d", [x, lam], [y, ca.jacobian(y, x),
                                       ca.hessian(ca.dot(lam, y), x)[0]])
    weights = np.array([0.3, -2.0])
    v, J, H = (np.array(o) for o in fun(B, weights))
    np.testing.assert_array_equal(v.ravel(), values.f(B))
    np.testing.assert_array_equal(J, values.jac(B))
    np.testing.assert_allclose(H, np.tensordot(weights, values.hess(B), axes=1),
                               rtol=1e-15, atol=1e-15)


def test_objective_gradient_and_hessian_layouts():
    values = _One()
    g = ObjectiveGradient(values)
    h = ObjectiveHessian(values)
    f, grad = g(B, ca.DM())
    assert float(f) == values.f(B)[0]
    np.testing.assert_array_equal(np.array(grad).ravel(), values.jac(B)[0])
    upper = np.array(ca.densify(h(B, ca.DM(), 2.5, ca.DM())))
    np.testing.assert_array_equal(upper, np.triu(2.5 * values.hess(B)[0]))


def test_inputs_are_copied_out_of_casadis_buffers():
    """The callbacks keep no view on CasADi's input memory: a value computed from beta is
    still right after later calls reuse that memory."""
    seen = []

    class Keep(_One):
        def f(self, b):
            seen.append(b)
            return super().f(b)

    cb = VectorCallback("keep", Keep())
    for b in (B, 2 * B, 3 * B):
        cb(b)
    np.testing.assert_array_equal(np.array(seen), np.array([B, 2 * B, 3 * B]))
