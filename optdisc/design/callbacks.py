"""CasADi callbacks that hand an IPOPT NLP a vector of values computed in numpy, with their
Jacobian and Hessians (the reduced-space designs: one J, or one J per operating point).

``VectorCallback(name, values)`` is a CasADi ``Function`` of ``beta`` (``n``) returning
``values.f(beta)`` (``m``); its Jacobian is ``values.jac(beta)`` (``m x n``) and the Jacobian of
that is ``values.hess(beta)`` (``m x n x n``), so IPOPT's exact Hessian of the Lagrangian uses
the numpy Hessians. Non-finite values make IPOPT treat a trial point as an evaluation error and
cut its step back.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["VectorCallback"]


def _vec(arg) -> np.ndarray:
    return np.asarray(arg, dtype=float).ravel()


class _Hess(ca.Callback):
    """Jacobian of :class:`_Jac`: rows ``j m + i`` (column-major of the m-by-n Jacobian)."""

    def __init__(self, name, values, opts=None):
        ca.Callback.__init__(self)
        self.values = values
        self.construct(name, opts or {})

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        m, n = self.values.m, self.values.n
        return [ca.Sparsity.dense(n, 1), ca.Sparsity.dense(m, 1), ca.Sparsity.dense(m, n)][i]

    def get_sparsity_out(self, i):
        m, n = self.values.m, self.values.n
        return ca.Sparsity.dense(m * n, n) if i == 0 else ca.Sparsity.dense(m * n, m)

    def eval(self, arg):
        m, n = self.values.m, self.values.n
        H = self.values.hess(_vec(arg[0]))  # H[i, j, l] = d2 v_i / dbeta_j dbeta_l
        return [ca.DM(H.transpose(1, 0, 2).reshape(m * n, n)), ca.DM.zeros(m * n, m)]


class _Jac(ca.Callback):
    def __init__(self, name, values, opts=None):
        ca.Callback.__init__(self)
        self.values = values
        self._jac = None
        self.construct(name, opts or {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.values.n, 1) if i == 0 else ca.Sparsity.dense(
            self.values.m, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.values.m, self.values.n)

    def eval(self, arg):
        return [ca.DM(self.values.jac(_vec(arg[0])))]

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Hess(name, self.values, opts)
        return self._jac


class VectorCallback(ca.Callback):
    """``values.f`` as a CasADi function of ``beta`` (see the module docstring)."""

    def __init__(self, name, values, opts=None):
        ca.Callback.__init__(self)
        self.values = values
        self._jac = None
        self.construct(name, opts or {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.values.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.values.m, 1)

    def eval(self, arg):
        return [ca.DM(self.values.f(_vec(arg[0])))]

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jac(name, self.values, opts)
        return self._jac
