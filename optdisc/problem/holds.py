"""Output reconstruction holds: the simulator's output across a frame, as
``C_hat(tau) = sum_j G_j (tau/dt)^j`` acting on the augmented state (the fidelity measure)
and as the state the output map ``h`` is evaluated at (the nonlinear simulation).

A hold is one object of :data:`HOLDS` that gives both: :meth:`Hold.coefficients` for J and
:meth:`Hold.reconstruct` for :func:`optdisc.analysis.simulate.simulate`. Adding a hold means writing
its class here and adding it to :data:`HOLDS`."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import ConfigError

__all__ = ["Hold", "HoldContext", "HOLDS", "get_hold"]


@dataclass(frozen=True)
class HoldContext:
    """What a hold may read: selectors of the simulator's own signals in the augmented state.

    ``S_xhat`` picks x_hat_k, ``S_xhat_prev`` picks x_hat_{k-1} (``None`` for the one-step
    formula), ``Us`` maps the augmented state to the sampled input u_f,k. ``A, B, C, D`` are
    the plant's linearization (the simulator computes ``x_hat' = A x_hat + B u_f``).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    S_xhat: np.ndarray
    S_xhat_prev: np.ndarray | None
    Us: np.ndarray
    steps: int


@dataclass(frozen=True)
class Hold:
    """A polynomial-in-time reconstruction. Subclasses give :meth:`coefficients` (the fidelity
    measure integrates ``C_hat(tau)`` in closed form for any degree) and :meth:`reconstruct`
    (its nonlinear counterpart), and set :attr:`needs_previous_state` when they read
    ``x_hat_{k-1}``."""

    name: str
    description: str

    #: The hold reads x_hat_{k-1}: only a family that keeps a previous frame can use it.
    needs_previous_state = False

    def coefficients(self, ctx: HoldContext) -> list[np.ndarray]:  # pragma: no cover
        """``[G_0, G_1, ...]``: ``C_hat(tau) = sum_j G_j (tau/dt)^j`` on the augmented state."""
        raise NotImplementedError

    def reconstruct(self, x, xdot, x_prev, tau, dt):  # pragma: no cover
        """The state ``h`` is evaluated at, at times ``tau`` into each frame.

        ``x``, ``xdot``, ``x_prev`` hold one row per time: ``x_hat_k``, ``x_hat'_k`` and
        ``x_hat_{k-1}`` of the frame the time falls in; ``tau`` (a vector) is the time since
        the frame started and ``dt`` the frame time.
        """
        raise NotImplementedError

    @staticmethod
    def _zoh(ctx: HoldContext) -> np.ndarray:
        return ctx.C @ ctx.S_xhat + ctx.D @ ctx.Us


class ZeroOrderHold(Hold):
    """``y_hat(tau) = C x_hat_k + D u_f,k`` (the paper)."""

    def coefficients(self, ctx):
        return [self._zoh(ctx)]

    def reconstruct(self, x, xdot, x_prev, tau, dt):
        return x


class DerivativeExtrapolation(Hold):
    """``y_hat(tau) = C (x_hat_k + tau x_hat'_k) + D u_f,k``: first-order extrapolation with the
    derivative the frame has already computed (one- and two-step)."""

    def coefficients(self, ctx):
        deriv = ctx.A @ ctx.S_xhat + ctx.B @ ctx.Us
        return [self._zoh(ctx), ctx.dt * ctx.C @ deriv]

    def reconstruct(self, x, xdot, x_prev, tau, dt):
        return x + tau[:, None] * xdot


class TwoPointExtrapolation(Hold):
    """``y_hat(tau) = C (x_hat_k + (tau/dt)(x_hat_k - x_hat_{k-1})) + D u_f,k`` (two-step
    formula only: it needs x_hat_{k-1} in the state)."""

    needs_previous_state = True

    def coefficients(self, ctx):
        if ctx.S_xhat_prev is None:
            raise ConfigError(
                "hold 'extrapolate' needs x_hat_{k-1}, which only the two-step formula keeps; "
                "use steps=2 or hold 'foh'"
            )
        return [self._zoh(ctx), ctx.C @ (ctx.S_xhat - ctx.S_xhat_prev)]

    def reconstruct(self, x, xdot, x_prev, tau, dt):
        return x + (tau / dt)[:, None] * (x - x_prev)


HOLDS = MappingProxyType(
    {
        "zoh": ZeroOrderHold("zoh", "zero-order hold of C x_hat_k (the paper)"),
        "foh": DerivativeExtrapolation(
            "foh", "first-order extrapolation with the frame's derivative"
        ),
        "extrapolate": TwoPointExtrapolation(
            "extrapolate", "first-order extrapolation from x_hat_k and x_hat_{k-1}"
        ),
    }
)


def get_hold(name) -> Hold:
    """Look up a hold by name (or pass a :class:`Hold` instance through)."""
    if isinstance(name, Hold):
        return name
    if name not in HOLDS:
        raise ConfigError(f"unknown hold {name!r}; known holds: {', '.join(HOLDS)}")
    return HOLDS[name]
