"""The simulation environment of a design: prefilter, input model, noises, X0, hold and
alpha."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import ConfigError, DimensionError, ParameterValueError, UnstablePlantError

__all__ = ["Environment", "LTI", "butterworth", "first_order_input_model", "as_lti"]


@dataclass(frozen=True)
class LTI:
    """A continuous state-space block ``x' = A x + B u``, ``y = C x + D u`` (numpy arrays)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def inputs(self) -> int:
        return self.B.shape[1]

    @property
    def outputs(self) -> int:
        return self.C.shape[0]


def as_lti(sys, what: str) -> LTI:
    """Convert a ``control.StateSpace``, an :class:`LTI` or an ``(A, B, C[, D])`` tuple."""
    if isinstance(sys, LTI):
        return sys
    if hasattr(sys, "A") and hasattr(sys, "B") and hasattr(sys, "C"):
        A, B, C = (np.atleast_2d(np.asarray(getattr(sys, k), dtype=float)) for k in "ABC")
        D = np.atleast_2d(np.asarray(getattr(sys, "D", np.zeros((C.shape[0], B.shape[1])))))
    elif isinstance(sys, (tuple, list)) and len(sys) in (3, 4):
        A, B, C = (np.atleast_2d(np.asarray(v, dtype=float)) for v in sys[:3])
        D = (
            np.atleast_2d(np.asarray(sys[3], dtype=float))
            if len(sys) == 4 else np.zeros((C.shape[0], B.shape[1]))
        )
    else:
        raise ConfigError(f"{what}: expected a control.StateSpace or (A, B, C[, D]), got {sys!r}")
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or D.shape != (
        C.shape[0], B.shape[1]
    ):
        raise DimensionError(
            f"{what}: inconsistent shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}"
        )
    for name, M in zip("ABCD", (A, B, C, D)):
        if not np.all(np.isfinite(M)):
            raise ParameterValueError(f"{what}: {name} is not finite")
    return LTI(A.astype(float), B.astype(float), C.astype(float), D.astype(float))


def butterworth(order: int, cutoff_hz: float, channels: int) -> LTI:
    """Analog Butterworth low-pass of ``order`` with cutoff ``2 pi cutoff_hz`` rad/s, one per
    channel (unit DC gain, no feedthrough). ``order == 0`` gives the identity (no states).
    The arrays are read-only (cached: a map or an envelope asks for the same filter at every
    point)."""
    return _butterworth(int(order), float(cutoff_hz), int(channels))


@functools.lru_cache(maxsize=256)
def _butterworth(order: int, cutoff_hz: float, channels: int) -> LTI:
    if order == 0:
        mats = (np.zeros((0, 0)), np.zeros((0, channels)), np.zeros((channels, 0)),
                np.eye(channels))
    else:
        blocks = _butterworth_block(order, cutoff_hz)
        mats = tuple(np.kron(np.eye(channels), blk) for blk in blocks)
    for M in mats:
        M.setflags(write=False)
    out = LTI(*mats)
    _check_stable(out.A, "prefilter")
    return out


def _butterworth_companion(order: int, wc: float) -> tuple[np.ndarray, ...]:
    """The analog Butterworth low-pass of ``order`` and cutoff ``wc`` rad/s in controller
    companion form: poles ``-wc exp(i pi m / (2 order))``, ``m = -order+1, -order+3, ...,
    order-1``, no zeros, gain ``wc^order``. The same arithmetic, to the bit, as
    ``scipy.signal.zpk2ss(*scipy.signal.butter(order, wc, analog=True, output="zpk"))``
    (checked in the tests), without importing ``scipy.signal``, which took half of
    ``import optdisc``'s time."""
    m = np.arange(-order + 1, order, 2)
    poles = wc * -np.exp(1j * np.pi * m / (2 * order))
    den = np.poly(poles).real.copy()  # the poles come in conjugate pairs
    a = np.vstack([-den[None, 1:], np.eye(order - 1, order)])
    b = np.eye(order, 1)
    c = np.zeros((1, order))
    c[0, -1] = float(wc) ** order
    return a, b, c, np.zeros((1, 1))


@functools.lru_cache(maxsize=256)
def _butterworth_block(order: int, cutoff_hz: float) -> tuple[np.ndarray, ...]:
    """One channel's balanced realization (read-only arrays; cached: a map or an envelope asks
    for the same filter at every point)."""
    wc = 2.0 * np.pi * cutoff_hz
    a, b, c, d = _butterworth_companion(order, wc)
    # diagonal similarity so the companion form is not badly scaled at high cutoffs
    _, (scale, _) = sla.matrix_balance(a, permute=False, separate=True)
    a = a * (1.0 / scale)[:, None] * scale[None, :]
    b = b / scale[:, None]
    c = c * scale[None, :]
    blocks = tuple(np.array(v, dtype=float) for v in (a, b, c, d))
    for blk in blocks:
        blk.setflags(write=False)
    return blocks


def first_order_input_model(pole: float, channels: int) -> LTI:
    """``dx_u = p x_u dt + dw``, ``u = x_u`` per channel (``B_u = C_u = I``). The arrays are
    read-only (cached, like :func:`butterworth`)."""
    return _first_order_input_model(float(pole), int(channels))


@functools.lru_cache(maxsize=256)
def _first_order_input_model(pole: float, channels: int) -> LTI:
    I = np.eye(channels)
    mats = (pole * I, I.copy(), I.copy(), np.zeros((channels, channels)))
    for M in mats:
        M.setflags(write=False)
    out = LTI(*mats)
    _check_stable(out.A, "input model")
    return out


def _nonneg(name, value):
    if _is_real(value):  # the common case: one number
        v = float(value)
        if not np.isfinite(v):
            raise ParameterValueError(f"{name} is not finite: {value!r}")
        if v < 0:
            raise ParameterValueError(f"{name} must be non-negative, got {value!r}")
        return np.asarray(v)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterValueError(f"{name} must be a number or an array of numbers, "
                                  f"got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        shown = repr(value) if arr.size <= 8 else f"an array of shape {arr.shape}"
        raise ParameterValueError(f"{name} is not finite: {shown}")
    if arr.ndim <= 1 and np.any(arr < 0):
        raise ParameterValueError(f"{name} must be non-negative, got {value!r}")
    if arr.ndim == 2:
        if arr.shape[0] != arr.shape[1] or not np.allclose(arr, arr.T, atol=1e-12):
            raise ParameterValueError(f"{name} must be a symmetric matrix, got shape {arr.shape}")
        if np.min(np.linalg.eigvalsh(arr)) < -1e-12 * max(1.0, np.abs(arr).max()):
            raise ParameterValueError(f"{name} must be positive semidefinite")
    return arr


def intensity_matrix(name: str, value, size: int) -> np.ndarray:
    """A scalar, per-channel vector or full PSD matrix as a ``size x size`` matrix."""
    arr = _nonneg(name, value)
    if arr.ndim == 0:
        return float(arr) * np.eye(size)
    if arr.ndim == 1:
        if arr.size != size:
            raise DimensionError(f"{name} has {arr.size} entries, expected {size}")
        return np.diag(arr)
    if arr.shape != (size, size):
        raise DimensionError(f"{name} has shape {arr.shape}, expected ({size}, {size})")
    return arr


@dataclass(frozen=True)
class Environment:
    """Everything around the plant that J depends on (Section II), except the frame rate.

    The defaults are our reading of the paper's Section IV set-up (see the report of
    ``optdisc reproduce`` for the alternatives).

    Parameters
    ----------
    alpha : float
        Weight of the transient error in ``J = (1 - alpha) e_ss^2 + alpha e_t^2`` (Eq. 4).
    prefilter_order : int
        Order of the Butterworth prefilter on every input (0 = none).
    prefilter_cutoff_hz : float, optional
        Its cutoff in Hz; ``None`` means equal to the frame rate fs (in Hz; reading 12 of
        docs/paper.md).
    prefilter : control.StateSpace or (A, B, C[, D]), optional
        Any stable LTI prefilter with m inputs and m outputs; replaces the Butterworth.
    input_pole : float
        Pole p (rad/s, negative) of the default first-order input model per input.
    input_model : control.StateSpace or (A, B, C), optional
        Any stable input model ``{A_u, B_u, C_u}`` (Eqs. 7-8); replaces the default.
    input_noise : float, sequence or matrix
        Intensity W of the Wiener increment dw (Eq. 9); stationary input variance of the
        default model is ``W / (2 |p|)``.
    prefilter_noise : float, sequence or matrix
        Intensity Pi of the prefilter measurement noise (Eqs. 11-12), per prefilter state.
    discretization_noise : float, sequence or matrix
        Covariance W_I of the discretization noise (Eq. 15), per simulator state.
    initial_covariance : "input", "sphere" or array
        X0 = E{x0 x0^T} (Eq. 43). ``"input"``: unit variance on each input-model state, zero
        elsewhere; ``"sphere"``: x0 uniform on the unit sphere of the whole augmented state,
        ``X0 = I / N``; or a full ``N x N`` PSD matrix in the augmented ordering.
    hold : str
        Output reconstruction, a key of :data:`optdisc.problem.holds.HOLDS` (``"zoh"`` is the
        paper's).
    """

    alpha: float = 1.0
    prefilter_order: int = 2
    prefilter_cutoff_hz: float | None = None
    prefilter: object = None
    input_pole: float = -0.01
    input_model: object = None
    input_noise: object = 0.0
    prefilter_noise: object = 0.0
    discretization_noise: object = 0.0
    initial_covariance: object = "input"
    hold: str = "zoh"

    def __post_init__(self):
        a = self.alpha
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not np.isfinite(a):
            raise ParameterValueError(f"alpha must be a number in [0, 1], got {a!r}")
        if not 0.0 <= a <= 1.0:
            raise ParameterValueError(f"alpha must be in [0, 1], got {a!r}")
        po = self.prefilter_order
        if isinstance(po, bool) or not isinstance(po, (int, np.integer)) or po < 0 or po > 12:
            raise ParameterValueError(f"prefilter_order must be an integer 0..12, got {po!r}")
        fc = self.prefilter_cutoff_hz
        if fc is not None and (not _is_real(fc) or not np.isfinite(fc) or fc <= 0):
            raise ParameterValueError(
                f"prefilter_cutoff_hz must be positive and finite, got {fc!r}"
            )
        p = self.input_pole
        if not _is_real(p):
            raise ParameterValueError(f"input_pole must be a number (rad/s), got {p!r}")
        if not np.isfinite(p) or p >= 0:
            raise UnstablePlantError(
                f"input_pole must be negative (an asymptotically stable input model), got {p!r}"
            )
        for name in ("input_noise", "prefilter_noise", "discretization_noise"):
            _nonneg(name, getattr(self, name))
        ic = self.initial_covariance
        if isinstance(ic, str):
            if ic not in ("input", "sphere"):
                raise ConfigError(
                    f"initial_covariance must be 'input', 'sphere' or a matrix, got {ic!r}"
                )
        else:
            _nonneg("initial_covariance", ic)
            if np.asarray(ic).ndim != 2:
                raise DimensionError("initial_covariance must be a square matrix")
        from .holds import get_hold

        get_hold(self.hold)

    def prefilter_lti(self, fs: float, channels: int) -> LTI:
        """The prefilter for frame rate ``fs`` and ``channels`` inputs (checked stable)."""
        if self.prefilter is not None:
            f = as_lti(self.prefilter, "prefilter")
            if f.inputs != channels or f.outputs != channels:
                raise DimensionError(
                    f"prefilter has {f.inputs} inputs and {f.outputs} outputs; the plant has "
                    f"{channels} inputs"
                )
            _check_stable(f.A, "prefilter")
        else:  # checked stable where it is made
            fc = fs if self.prefilter_cutoff_hz is None else self.prefilter_cutoff_hz
            f = butterworth(self.prefilter_order, fc, channels)
        return f

    def input_lti(self, channels: int) -> LTI:
        """The input model ``{A_u, B_u, C_u}`` (checked stable, ``m`` outputs)."""
        if self.input_model is not None:
            u = as_lti(self.input_model, "input model")
            if u.outputs != channels:
                raise DimensionError(
                    f"input model has {u.outputs} outputs; the plant has {channels} inputs"
                )
            if np.any(u.D):
                raise ConfigError(
                    "input model: D must be zero (Eq. 7 reads u = C_u x_u; a feedthrough of "
                    "the white noise w would give the input infinite variance)"
                )
            _check_stable(u.A, "input model")
        else:  # checked stable where it is made
            u = first_order_input_model(self.input_pole, channels)
        return u


def _is_real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _check_stable(A, what):
    if A.size == 0:
        return
    ev = np.linalg.eigvals(A)
    worst = ev[np.argmax(ev.real)]
    if worst.real >= 0:
        raise UnstablePlantError(
            f"the {what} is not asymptotically stable: eigenvalue {worst:.6g} has real part "
            f"{worst.real:.3g} >= 0"
        )
