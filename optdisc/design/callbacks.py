"""CasADi callbacks that hand an IPOPT NLP a vector of values computed in numpy, with their
Jacobian and Hessians (the reduced-space designs: one J, or one J per operating point).

``VectorCallback(name, values)`` is a CasADi ``Function`` of ``beta`` (``n``) returning
``values.f(beta)`` (``m``); its Jacobian is ``values.jac(beta)`` (``m x n``) and the Jacobian of
that is ``values.hess(beta)`` (``m x n x n``), so IPOPT's exact Hessian of the Lagrangian uses
the numpy Hessians. Non-finite values make IPOPT treat a trial point as an evaluation error and
cut its step back.

``RadiusValues(problems, n)`` are such values: the simulator spectral radius of each problem
(the design margin's constraints), with its gradient and exact Hessian.

For an NLP without constraints, ``ObjectiveGradient(values)`` and ``ObjectiveHessian(values)``
(one value, ``m = 1``) are nlpsol's ``grad_f`` and ``hess_lag`` functions themselves, so that
IPOPT's gradient and Hessian calls reach numpy without CasADi's derivative chain of
:class:`VectorCallback` (the same numbers, fewer calls).

Every callback here is a :class:`BufferCallback`: CasADi hands it its inputs and outputs as
raw buffers of nonzeros (``eval_buffer``), so a call builds no ``DM`` objects; the inputs are
copied before use (CasADi reuses their memory).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..fidelity import simulator_radius_derivatives, simulator_spectral_radius

__all__ = [
    "VectorCallback",
    "RadiusValues",
    "ObjectiveGradient",
    "ObjectiveHessian",
    "BufferCallback",
]


class RadiusValues:
    """The simulator spectral radius of every problem of ``problems`` (one coefficient vector
    of ``n`` entries for all) for :class:`VectorCallback`: the radii alone at trial points,
    with the gradients and exact Hessians
    (:func:`~optdisc.fidelity.simulator_radius_derivatives`) where IPOPT asks for them."""

    def __init__(self, problems, n: int):
        self.problems, self.n, self.m = tuple(problems), n, len(problems)
        self.key = self.value = None

    def _at(self, b):
        key = b.tobytes()
        if key != self.key:
            d = [simulator_radius_derivatives(p, b) for p in self.problems]
            self.key = key
            self.value = tuple(np.array([x[i] for x in d]) for i in range(3))
        return self.value

    def f(self, b):
        if b.tobytes() == self.key:
            return self.value[0]
        return np.array([simulator_spectral_radius(p, p.phibar(b)) for p in self.problems])

    def jac(self, b):
        return self._at(b)[1]

    def hess(self, b):
        return self._at(b)[2]


def _vec(buf) -> np.ndarray:
    """A copy of an input buffer (CasADi reuses the memory after the call)."""
    return np.frombuffer(buf, dtype=np.float64).copy()


def _put(buf, values) -> None:
    """Write ``values`` (already in CasADi's column-major nonzero order) into an output buffer
    that the caller asked for (``None`` when it did not)."""
    if buf is not None:
        np.frombuffer(buf, dtype=np.float64)[:] = values


class BufferCallback(ca.Callback):
    """A CasADi callback evaluated on raw buffers (``eval_buffer``: no DM per call)."""

    def has_eval_buffer(self):
        return True


class _Hess(BufferCallback):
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

    def eval_buffer(self, arg, res):
        if res[0] is not None:
            H = np.asarray(self.values.hess(_vec(arg[0])))  # H[i, j, l] = d2 v_i/db_j db_l
            # output (j m + i, l), column-major: index l (m n) + j m + i
            _put(res[0], H.transpose(2, 1, 0).ravel())
        _put(res[1], 0.0)
        return 0


class _Jac(BufferCallback):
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

    def eval_buffer(self, arg, res):
        _put(res[0], np.asarray(self.values.jac(_vec(arg[0]))).T.ravel())
        return 0

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Hess(name, self.values, opts)
        return self._jac


class VectorCallback(BufferCallback):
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

    def eval_buffer(self, arg, res):
        _put(res[0], np.asarray(self.values.f(_vec(arg[0]))).ravel())
        return 0

    def has_jacobian(self, *args):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jac(name, self.values, opts)
        return self._jac


class ObjectiveGradient(BufferCallback):
    """nlpsol's ``grad_f`` for a single ``values.f``: inputs ``x`` and the (empty) parameters,
    outputs ``f`` and its gradient."""

    def __init__(self, values, opts=None):
        ca.Callback.__init__(self)
        self.values = values
        self.construct("grad_f", opts or {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.values.n, 1) if i == 0 else ca.Sparsity(0, 0)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.values.n, 1)

    def eval_buffer(self, arg, res):
        b = _vec(arg[0])
        _put(res[0], np.asarray(self.values.f(b)).ravel())
        _put(res[1], np.asarray(self.values.jac(b)).ravel())
        return 0


class ObjectiveHessian(BufferCallback):
    """nlpsol's ``hess_lag`` for a single ``values.f`` and no constraints: inputs ``x``, the
    (empty) parameters, ``lam_f`` and the (empty) ``lam_g``; output the upper triangle of
    ``lam_f`` times the Hessian."""

    def __init__(self, values, opts=None):
        ca.Callback.__init__(self)
        self.values = values
        # the upper triangle's nonzeros in CasADi's column-major order: column j, rows 0..j
        self._cols = np.concatenate([np.full(j + 1, j) for j in range(values.n)])
        self._rows = np.concatenate([np.arange(j + 1) for j in range(values.n)])
        self.construct("hess_lag", opts or {})

    def get_n_in(self):
        return 4

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        n = self.values.n
        return [ca.Sparsity.dense(n, 1), ca.Sparsity(0, 0), ca.Sparsity.dense(1, 1),
                ca.Sparsity(0, 0)][i]

    def get_sparsity_out(self, i):
        return ca.Sparsity.upper(self.values.n)

    def eval_buffer(self, arg, res):
        if res[0] is not None:
            lam_f = float(np.frombuffer(arg[2], dtype=np.float64)[0])
            H = np.asarray(self.values.hess(_vec(arg[0])))[0]
            _put(res[0], lam_f * H[self._rows, self._cols])
        return 0
