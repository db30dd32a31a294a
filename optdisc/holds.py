"""Output reconstruction holds: the simulator's output across a frame as
``C_hat(tau) = sum_j G_j (tau/dt)^j`` acting on the augmented state."""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .errors import ConfigError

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
    """A polynomial-in-time reconstruction. Subclasses give :meth:`coefficients`; the fidelity
    measure integrates ``C_hat(tau)`` in closed form for any degree."""

    name: str
    description: str

    def coefficients(self, ctx: HoldContext) -> list[np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    @staticmethod
    def _zoh(ctx: HoldContext) -> np.ndarray:
        return ctx.C @ ctx.S_xhat + ctx.D @ ctx.Us


class ZeroOrderHold(Hold):
    """``y_hat(tau) = C x_hat_k + D u_f,k`` (the paper)."""

    def coefficients(self, ctx):
        return [self._zoh(ctx)]


class DerivativeExtrapolation(Hold):
    """``y_hat(tau) = C (x_hat_k + tau x_hat'_k) + D u_f,k``: first-order extrapolation with the
    derivative the frame has already computed (one- and two-step)."""

    def coefficients(self, ctx):
        deriv = ctx.A @ ctx.S_xhat + ctx.B @ ctx.Us
        return [self._zoh(ctx), ctx.dt * ctx.C @ deriv]


class TwoPointExtrapolation(Hold):
    """``y_hat(tau) = C (x_hat_k + (tau/dt)(x_hat_k - x_hat_{k-1})) + D u_f,k`` (two-step
    formula only: it needs x_hat_{k-1} in the state)."""

    def coefficients(self, ctx):
        if ctx.S_xhat_prev is None:
            raise ConfigError(
                "hold 'extrapolate' needs x_hat_{k-1}, which only the two-step formula keeps; "
                "use steps=2 or hold 'foh'"
            )
        return [self._zoh(ctx), ctx.C @ (ctx.S_xhat - ctx.S_xhat_prev)]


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
