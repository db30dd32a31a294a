"""Time-domain check of a formula: the nonlinear plant integrated accurately against the
real-time simulation (prefilter, sampling, one- or two-step formula, output hold).

The real-time simulation of a frame ``k`` (``t_k = k dt``) does what a simulator does:

* sample the prefiltered input ``u_f,k = u0 + C_f x_f(t_k) + D_f (u(t_k) - u0)`` (the analog
  Butterworth of the environment, in deviation from the trim input; unit DC gain);
* evaluate the nonlinear right-hand side once, ``x_hat'_k = f(x_hat_k, u_f,k)``
  (``plant.rhs_function``), and step with the family's frame function
  (:meth:`optdisc.families.base.FormulaFamily.frame_function`);
* release ``y_hat(t)`` for ``t in [t_k, t_k+1)`` with the hold, ``h(s(tau), u_f,k)`` with
  ``s(tau)`` from :meth:`optdisc.problem.holds.Hold.reconstruct` (``zoh``: ``x_hat_k``; ``foh``:
  ``x_hat_k + tau x_hat'_k``; ``extrapolate``: ``x_hat_k + (tau/dt)(x_hat_k - x_hat_k-1)``:
  the nonlinear versions of the linear holds the fidelity measure uses).

It starts from the trim point with the derivative history at trim (``x_hat'_-1 = f(x0, u0)``,
zero at a trim) and ``x_hat_-1 = x0``: the same initial condition as the fidelity measure's
``X0`` on the input-model state. The accurate trajectory integrates the plant driven by the
unfiltered input together with the prefilter (scipy ``solve_ivp``, ``rtol = 1e-10``,
``atol = 1e-12``; DOP853, or Radau with the exact Jacobian when the plant or the prefilter is
stiff over the horizon: :data:`STIFF_PRODUCT`), in pieces split at the input's switching time
``t0`` so the step is handled exactly. It ends in any case: a state that overflows, or more
right-hand-side evaluations than :data:`MAX_EVALUATIONS` (or :data:`EVALUATIONS_PER_FRAME` per
frame, when that is more), raises :class:`SolverError`
(:data:`OVERFLOW` is where a state counts as overflowed).
The squared-error integral ``int e^T e dt`` is summed frame by frame
with Gauss-Legendre quadrature (pieces split at the frame boundaries, where the held output
jumps, and at ``t0``), so it does not depend on the plotting grid.

Divergence: the run stops (no overflow is raised) when ``x_hat`` becomes non-finite or
``max_i |x_hat_i - x_i| > divergence_factor * scale`` at a frame, with ``scale`` the largest
peak-to-peak excursion of any accurate state over the horizon (floor 1e-12).
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import (
    ConfigError,
    DimensionError,
    ModelError,
    OptdiscError,
    ParameterValueError,
    SolverError,
)
from ..families.registry import get_family
from ..model.plant import OperatingPoint, Plant
from ..problem.augmented import check_fs
from ..problem.environment import Environment
from ..problem.holds import get_hold

__all__ = [
    "InputSignal",
    "SimulationResult",
    "parse_input",
    "simulate",
    "MAX_FRAMES",
    "MAX_EVALUATIONS",
    "EVALUATIONS_PER_FRAME",
    "STIFF_PRODUCT",
    "DEFAULT_RTOL",
    "DEFAULT_ATOL",
]

#: Largest number of real-time frames (``t_end * fs``) one simulation will step. The frame
#: loop runs in Python (about 20 us a frame) and the result keeps a fine grid of
#: ``points_per_frame`` samples per frame: 1e5 frames is a few seconds and tens of MB.
MAX_FRAMES = 100_000
#: Tolerances of the accurate integration (relative, absolute).
DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-12
#: The accurate integration may evaluate the right-hand side (a CasADi call from Python)
#: ``max(MAX_EVALUATIONS, EVALUATIONS_PER_FRAME * frames)`` times, well above what the bundled
#: studies' scenarios need; a run needing more (a trajectory too fast or stiff for the method)
#: is stopped with an error naming the time it reached, instead of running for minutes.
MAX_EVALUATIONS = 50_000
EVALUATIONS_PER_FRAME = 100
#: A state or derivative entry beyond this ends the accurate integration as an overflow: the
#: integrator's error norm squares them (above about 1e154 the square is infinite and every
#: step is rejected).
OVERFLOW = 1e150
#: ``method="auto"`` integrates with an implicit method (Radau) when the fastest mode of the
#: linearization at the start (plant and prefilter), times the horizon, exceeds this: an
#: explicit method's steps are bounded by that mode for stability, however smooth the answer.
STIFF_PRODUCT = 1e4
_GAUSS_NODES = 8  # per quadrature piece: exact for polynomials of degree 15
_INTEGRATORS = ("auto", "DOP853", "Radau", "RK45", "LSODA", "BDF")


class _Stop(Exception):
    """Raised inside the right-hand side to end ``solve_ivp`` (non-finite state, budget)."""

    def __init__(self, why: str, t: float):
        super().__init__(why)
        self.why, self.t = why, t


@dataclass(frozen=True)
class InputSignal:
    """The input in deviation from the trim input, per channel.

    ``kind == "step"``: ``u(t) = u0 + amplitude`` for ``t >= t0``; ``kind == "exp"``:
    ``u(t) = u0 + amplitude exp(pole (t - t0))`` for ``t >= t0``; ``u0`` before ``t0``.
    """

    kind: str
    amplitude: np.ndarray
    t0: float
    pole: float = 0.0

    def value(self, t, u0: np.ndarray) -> np.ndarray:
        """``u(t)`` (right-continuous at ``t0``) for scalar ``t``."""
        if t < self.t0:
            return u0.copy()
        if self.kind == "step":
            return u0 + self.amplitude
        return u0 + self.amplitude * math.exp(self.pole * (t - self.t0))

    def describe(self) -> str:
        amp = ",".join(f"{a:g}" for a in self.amplitude)
        if self.kind == "step":
            return f"step:{amp}@{self.t0:g}"
        return f"exp:{amp}@{self.t0:g}:{self.pole:g}"


_SPEC = re.compile(r"^\s*(step|exp)\s*:\s*([^@]+?)\s*@\s*([^:]+?)\s*(?::\s*(.+?))?\s*$")


def _number(text: str, what: str, spec: str) -> float:
    t = text.strip()
    scale = 1.0
    if t.lower().endswith("deg"):
        t, scale = t[:-3].strip(), math.pi / 180.0
    try:
        v = float(t)
    except ValueError:
        raise ConfigError(f"input spec {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"input spec {spec!r}: {what} {text!r} is not finite")
    return v * scale


def parse_input(spec: str, channels: int) -> InputSignal:
    """Parse ``step:AMPL@T0`` or ``exp:AMPL@T0:POLE``.

    ``AMPL`` is in the input's units (one value for every channel, or a comma-separated value
    per channel); a ``deg`` suffix converts degrees to radians (``step:3deg@0.05`` is
    ``step:0.0523599@0.05``). ``T0`` is in seconds, ``POLE`` in 1/s (negative decays).
    """
    if not isinstance(spec, str):
        raise ConfigError(f"input spec must be a string like 'step:0.05@0.1', got {spec!r}")
    if (isinstance(channels, bool) or not isinstance(channels, (int, np.integer))
            or channels < 1):
        raise DimensionError(f"channels must be the plant's number of inputs (a positive "
                             f"integer), got {channels!r}")
    m = _SPEC.match(spec)
    if not m:
        raise ConfigError(
            f"input spec {spec!r} does not parse; expected 'step:AMPL@T0' (e.g. step:0.05236@0.05 "
            "or step:3deg@0.05) or 'exp:AMPL@T0:POLE'"
        )
    kind, amp_text, t0_text, pole_text = m.groups()
    amps = [_number(a, "amplitude", spec) for a in amp_text.split(",")]
    if len(amps) == 1:
        amps = amps * channels
    if len(amps) != channels:
        raise DimensionError(
            f"input spec {spec!r} gives {len(amps)} amplitudes; the plant has {channels} inputs"
        )
    t0 = _number(t0_text, "switching time", spec)
    if kind == "step":
        if pole_text is not None:
            raise ConfigError(f"input spec {spec!r}: a step takes no pole (':{pole_text}')")
        pole = 0.0
    else:
        if pole_text is None:
            raise ConfigError(f"input spec {spec!r}: 'exp' needs a pole, as in exp:1@0:-2")
        pole = _number(pole_text, "pole", spec)
    return InputSignal(kind, np.asarray(amps, dtype=float), t0, pole)


@dataclass(frozen=True)
class SimulationResult:
    """Accurate and real-time trajectories of one run.

    Grid arrays have one row per time in ``t`` (``points_per_frame`` samples per frame,
    starting at each frame time); frame arrays one row per frame time ``t_frames``. After a
    divergence the simulated values are NaN.
    """

    model: str
    fs: float
    steps: int
    beta: np.ndarray
    hold: str
    input: InputSignal
    t_end: float
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    y_hat: np.ndarray
    error: np.ndarray
    u: np.ndarray
    t_frames: np.ndarray
    x_frames: np.ndarray
    x_hat_frames: np.ndarray
    u_f_frames: np.ndarray
    error_integral: float
    error_integral_partial: float
    diverged: bool
    diverged_at: float | None
    divergence_bound: float
    frames: int
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    x0: np.ndarray
    u0: np.ndarray
    integrator: str
    rtol: float
    atol: float
    prefilter_states: int

    def as_dict(self, *, trajectories: bool = False) -> dict:
        """A JSON-friendly summary (trajectories only when asked)."""
        out = {
            "model": self.model,
            "fs": self.fs,
            "steps": self.steps,
            "beta": [float(b) for b in self.beta],
            "state_names": list(self.state_names),
            "output_names": list(self.output_names),
            "hold": self.hold,
            "input": self.input.describe(),
            "t_end": self.t_end,
            "frames": self.frames,
            "error_integral": self.error_integral if not self.diverged else None,
            "error_integral_until_stop": self.error_integral_partial,
            "diverged": self.diverged,
            "diverged_at": self.diverged_at,
            "divergence_bound": self.divergence_bound,
            "max_abs_error": [float(v) for v in np.nanmax(np.abs(self.error), axis=0)],
            "integrator": self.integrator,
            "rtol": self.rtol,
            "atol": self.atol,
            "x0": self.x0.tolist(),
            "u0": self.u0.tolist(),
        }
        if trajectories:
            out.update(t=self.t, y=self.y, y_hat=self.y_hat, t_frames=self.t_frames,
                       x_hat_frames=self.x_hat_frames)
        return out


def _accurate(plant, filt, sig, x0, u0, t_end, method, rtol, atol, budget):
    """Dense solutions of ``[x, x_f]`` for each piece ``[a, b]`` (split at ``t0``), with at
    most ``budget`` right-hand-side evaluations."""
    n, nf = plant.n, filt.n
    f = plant.rhs_function
    jac_fn = plant.jacobian_function
    Af, Bf = filt.A, filt.B

    calls = [0]

    def make(u_of_t):
        def rhs(t, z):
            calls[0] += 1
            if calls[0] > budget:
                raise _Stop("budget", t)
            u = u_of_t(t)
            out = np.empty(n + nf)
            out[:n] = np.asarray(f(z[:n], u)).reshape(-1)
            if nf:
                out[n:] = Af @ z[n:] + Bf @ (u - u0)
            # NaN fails the test too; beyond OVERFLOW the integrator's error norm overflows
            if not (np.max(np.abs(out), initial=0.0) <= OVERFLOW
                    and np.max(np.abs(z), initial=0.0) <= OVERFLOW):
                raise _Stop("finite", t)
            return out

        def jac(t, z):
            u = u_of_t(t)
            J = np.zeros((n + nf, n + nf))
            J[:n, :n] = np.asarray(jac_fn(z[:n], u)[0])
            if nf:
                J[n:, n:] = Af
            return J

        return rhs, jac

    pieces = []
    z = np.concatenate([x0, np.zeros(nf)])
    bounds = [0.0, sig.t0, t_end] if 0.0 < sig.t0 < t_end else [0.0, t_end]
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a:
            continue
        after = a >= sig.t0

        def u_of_t(t, after=after):
            if not after:
                return u0
            if sig.kind == "step":
                return u0 + sig.amplitude
            return u0 + sig.amplitude * math.exp(sig.pole * (t - sig.t0))

        rhs, jac = make(u_of_t)
        kw = {"jac": jac} if method in ("Radau", "BDF", "LSODA") else {}
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                from scipy.integrate import solve_ivp  # here: 0.2 s of start-up

                sol = solve_ivp(rhs, (a, b), z, method=method, rtol=rtol, atol=atol,
                                dense_output=True, **kw)
        except _Stop as stop:
            if stop.why == "finite":
                raise SolverError(
                    f"the accurate integration ({method}) is not finite at t = {stop.t:.6g} s: "
                    f"the plant's state or derivative overflows (is NaN or beyond "
                    f"{OVERFLOW:g}) under the input {sig.describe()}; use a smaller "
                    "input") from None
            raise SolverError(
                f"the accurate integration ({method}) needs more than {budget:,} "
                f"evaluations of the right-hand side and reached only t = {stop.t:.6g} s of "
                f"[{a:g}, {b:g}] s: the trajectory under the input {sig.describe()} is too fast "
                "or stiff for it; try method='Radau' (for a stiff plant), a smaller input or a "
                "shorter horizon") from None
        if sol.status != 0:
            raise SolverError(f"accurate integration failed on [{a:g}, {b:g}] s: {sol.message}")
        pieces.append((a, b, sol.sol))
        z = sol.y[:, -1]
    return pieces


def _choose_method(plant, filt, x0, u0, t_end) -> str:
    """DOP853, or Radau when the fastest mode of the linearization at ``(x0, u0)`` (plant and
    prefilter) times ``t_end`` exceeds :data:`STIFF_PRODUCT`."""
    A = np.asarray(plant.jacobian_function(x0, u0)[0], dtype=float)
    fastest = 0.0
    for M in (A, np.asarray(filt.A, dtype=float)):
        if M.size and np.all(np.isfinite(M)):
            fastest = max(fastest, float(np.max(np.abs(np.linalg.eigvals(M)))))
    return "Radau" if fastest * t_end > STIFF_PRODUCT else "DOP853"


def _eval_pieces(pieces, t: np.ndarray, side: str = "right") -> np.ndarray:
    """Evaluate the piecewise dense solution at times ``t`` (at a split time the later piece
    is used for ``side == 'right'``)."""
    out = np.empty((t.size, pieces[0][2](pieces[0][0]).size))
    starts = np.array([p[0] for p in pieces])
    idx = np.searchsorted(starts, t, side=side) - 1
    idx = np.clip(idx, 0, len(pieces) - 1)
    for j, (_, _, sol) in enumerate(pieces):
        sel = idx == j
        if np.any(sel):
            out[sel] = sol(t[sel]).T
    return out


def _inputs_at(sig, t: np.ndarray, u0: np.ndarray) -> np.ndarray:
    U = np.tile(u0, (t.size, 1))
    on = t >= sig.t0
    if sig.kind == "step":
        U[on] += sig.amplitude
    else:
        U[on] += np.exp(sig.pole * (t[on] - sig.t0))[:, None] * sig.amplitude[None, :]
    return U


def _plant_failures(run):
    """``run`` with a failed evaluation of the plant's CasADi Functions (a ``RuntimeError``:
    an FMU plant's binary returning ``fmi2Error``) raised as a :class:`ModelError` naming the
    model."""

    @functools.wraps(run)
    def checked(plant, *args, **kwargs):
        try:
            return run(plant, *args, **kwargs)
        except OptdiscError:
            raise
        except RuntimeError as exc:
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
            raise ModelError(f"{getattr(plant, 'origin', repr(plant))}: evaluating the plant "
                             "failed during the simulation: "
                             f"{lines[-1] if lines else type(exc).__name__}") from None

    return checked


@_plant_failures
def simulate(
    plant: Plant,
    fs,
    beta,
    steps: int = 2,
    env: Environment | None = None,
    input_signal: InputSignal | str = "step:0.01@0",
    t_end: float = 1.0,
    *,
    hold: str | None = None,
    operating_point: OperatingPoint | None = None,
    points_per_frame: int = 10,
    divergence_factor: float = 1e3,
    method: str = "auto",
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
) -> SimulationResult:
    """Run the accurate and the real-time simulation of ``plant`` side by side.

    Parameters
    ----------
    plant : Plant
        The nonlinear plant (its ``rhs_function`` is what the simulator evaluates).
    fs : float
        Frame rate, Hz.
    beta : float or array_like
        Formula coefficients, one per state (a scalar is broadcast).
    steps : int, str or FormulaFamily
        The formula family (see :func:`optdisc.families.registry.get_family`): 1 (Eq. 47), 2 (Eqs.
        48-50), a family name or a family object.
    env : Environment, optional
        Supplies the prefilter (Butterworth of ``env.prefilter_order`` at the cutoff, ``fs``
        by default) and the hold; the input model and X0 are not used here.
    input_signal : InputSignal or str
        See :func:`parse_input`; ``t0`` must lie in ``[0, t_end)``.
    t_end : float
        Horizon, s. ``t_end * fs`` must not exceed :data:`MAX_FRAMES`.
    hold : str, optional
        Overrides ``env.hold`` (``"zoh"``, ``"foh"``, ``"extrapolate"``).
    operating_point : OperatingPoint, optional
        Start point (default ``plant.trim()``).
    points_per_frame : int
        Samples of the returned grid per frame (the error integral does not use it).
    divergence_factor : float
        Stop when the simulator state error exceeds this times the accurate trajectory's
        largest peak-to-peak excursion.
    method : str
        ``solve_ivp`` method of the accurate integration; ``"auto"`` (default) is DOP853, or
        Radau when the start's linearization is stiff over the horizon (its fastest mode,
        plant or prefilter, times ``t_end`` above :data:`STIFF_PRODUCT`). The result's
        ``integrator`` names the method used.
    rtol, atol : float
        Its tolerances.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        An input spec that does not parse, a switching time outside ``[0, t_end)``, too many
        frames, an unknown hold or integrator.
    PlantKindError
        The plant is only a linearization (a linear model file).
    ModelError
        Evaluating the plant fails (an FMU plant's binary returns ``fmi2Error``).
    """
    if not isinstance(plant, Plant):
        raise ConfigError(f"simulate needs a Plant (the nonlinear model), got {type(plant)!r}")
    plant.check_nonlinear("simulate")
    env = env if env is not None else Environment()
    fs = check_fs(fs)
    family = get_family(steps)
    steps = family.steps
    b = family.check_parameters(beta, plant.state_names)
    held = get_hold(env.hold if hold is None else hold)
    hold_name = held.name
    if held.needs_previous_state and not family.lags:
        raise ConfigError(f"hold {hold_name!r} needs x_hat_{{k-1}}: use steps=2 or hold 'foh'")
    sig = parse_input(input_signal, plant.m) if isinstance(input_signal, str) else input_signal
    try:
        t_end = float(t_end)
    except (TypeError, ValueError):
        raise ParameterValueError(f"t_end must be a number of seconds, got {t_end!r}") from None
    if not math.isfinite(t_end) or t_end <= 0:
        raise ParameterValueError(f"t_end must be positive and finite (s), got {t_end!r}")
    if not 0.0 <= sig.t0 < t_end:
        raise ConfigError(
            f"the input switches at t0 = {sig.t0:g} s, outside the horizon [0, {t_end:g}) s"
        )
    frames = int(math.ceil(t_end * fs - 1e-9))
    if frames > MAX_FRAMES:
        raise ConfigError(
            f"t_end = {t_end:g} s at fs = {fs:g} Hz needs {frames} frames, more than the limit "
            f"of {MAX_FRAMES}; shorten the horizon or lower fs"
        )
    if method not in _INTEGRATORS:
        raise ConfigError(f"unknown integrator {method!r}; choose one of {', '.join(_INTEGRATORS)}")
    ppf = int(points_per_frame)
    if ppf < 1 or ppf > 1000:
        raise ParameterValueError(f"points_per_frame must be 1..1000, got {points_per_frame!r}")
    if not (math.isfinite(divergence_factor) and divergence_factor > 0):
        raise ParameterValueError(f"divergence_factor must be positive, got {divergence_factor!r}")

    op = operating_point if operating_point is not None else plant.trim()
    x0 = np.asarray(op.x0, dtype=float).reshape(-1)
    u0 = np.asarray(op.u0, dtype=float).reshape(-1)
    n, m, p = plant.n, plant.m, plant.p
    filt = env.prefilter_lti(fs, m)
    nf = filt.n
    dt = 1.0 / fs

    if method == "auto":
        method = _choose_method(plant, filt, x0, u0, t_end)
    # accurate trajectory of [x, x_f]
    budget = max(MAX_EVALUATIONS, EVALUATIONS_PER_FRAME * frames)
    pieces = _accurate(plant, filt, sig, x0, u0, t_end, method, rtol, atol, budget)
    t_frames = np.minimum(np.arange(frames + 1) * dt, t_end)
    t_frames[-1] = frames * dt  # the last frame time may pass t_end by less than a frame
    tf_eval = np.minimum(t_frames, t_end)
    Zf = _eval_pieces(pieces, tf_eval)
    x_frames = Zf[:, :n]
    U_frames = _inputs_at(sig, t_frames, u0)
    u_f = np.tile(u0, (frames + 1, 1))
    if nf:
        u_f += Zf[:, n:] @ filt.C.T
    u_f += (U_frames - u0) @ filt.D.T

    ptp = np.ptp(x_frames, axis=0)
    scale = max(float(np.max(ptp)), 1e-12)
    bound = divergence_factor * scale

    # real-time frames
    f = plant.rhs_function
    step = family.frame_function(n)
    memory = family.derivative_memory
    xh = np.full((frames + 1, n), np.nan)
    xd = np.full((frames + 1, n), np.nan)
    xh[0] = x0
    xdot_prev = np.tile(np.asarray(f(x0, u0)).reshape(-1), memory)  # newest first
    diverged_at = None
    last = frames  # last frame index with a valid x_hat
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(frames + 1):
            xk = xh[k]
            dev = np.abs(xk - x_frames[k])
            if not np.all(np.isfinite(xk)) or np.max(dev) > bound:
                diverged_at = float(t_frames[k])
                xh[k] = np.nan
                last = k - 1
                break
            xd[k] = np.asarray(f(xk, u_f[k])).reshape(-1)
            if k < frames:
                xh[k + 1] = np.asarray(step(xk, xd[k], xdot_prev, b, dt)).reshape(-1)
                xdot_prev = xd[k] if memory == 1 else np.concatenate([xd[k], xdot_prev[:-n]])
    diverged = diverged_at is not None

    # output reconstruction y_hat(t) = h(state(t), u_f,k) within frame k
    xh_prev = np.vstack([x0[None, :], xh[:-1]])

    def held_state(k, tau):
        return held.reconstruct(xh[k], xd[k], xh_prev[k], tau, dt)

    h = plant.output_function

    def outputs(X, U):
        if X.shape[0] == 0:
            return np.zeros((0, p))
        with np.errstate(invalid="ignore"):
            good = np.all(np.isfinite(X), axis=1)
        Y = np.full((X.shape[0], p), np.nan)
        if np.any(good):
            Y[good] = np.asarray(h.map(int(good.sum()))(X[good].T, U[good].T)).T
        return Y

    # fine grid
    kk = np.repeat(np.arange(frames), ppf)
    tau = np.tile(np.arange(ppf) * dt / ppf, frames)
    t = kk * dt + tau
    keep = t <= t_end + 1e-12
    kk, tau, t = kk[keep], tau[keep], t[keep]
    Zg = _eval_pieces(pieces, t)
    xg = Zg[:, :n]
    Ug = _inputs_at(sig, t, u0)
    y = outputs(xg, Ug)
    y_hat = outputs(held_state(kk, tau), u_f[kk])
    err = y - y_hat

    # error integral by Gauss-Legendre per piece [frame boundaries, t0, t_end]
    gx, gw = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    edges = np.unique(np.concatenate([np.arange(frames + 1) * dt, [sig.t0, t_end]]))
    edges = edges[(edges >= 0) & (edges <= t_end)]
    a, c = edges[:-1], edges[1:]
    good_piece = c - a > 1e-14 * max(1.0, t_end)
    a, c = a[good_piece], c[good_piece]
    frame_of = np.floor((a + 1e-12 * dt) / dt).astype(int)
    frame_of = np.minimum(frame_of, frames - 1)
    tq = (0.5 * (c - a)[:, None] * (gx[None, :] + 1.0) + a[:, None]).ravel()
    wq = (0.5 * (c - a)[:, None] * gw[None, :]).ravel()
    kq = np.repeat(frame_of, _GAUSS_NODES)
    # evaluate each node with the piece it belongs to: nodes are interior, so no tie at t0
    Zq = _eval_pieces(pieces, tq)
    yq = outputs(Zq[:, :n], _inputs_at(sig, tq, u0))
    tauq = tq - kq * dt
    yhq = outputs(held_state(kq, tauq), u_f[kq])
    e2 = np.sum((yq - yhq) ** 2, axis=1)
    valid = kq <= last if diverged else np.ones_like(e2, dtype=bool)
    valid &= np.isfinite(e2)
    partial = float(np.sum(wq[valid] * e2[valid]))
    integral = float("inf") if diverged else partial

    return SimulationResult(
        model=plant.name, fs=fs, steps=steps, beta=b, hold=hold_name, input=sig, t_end=t_end,
        t=t, x=xg, y=y, y_hat=y_hat, error=err, u=Ug, t_frames=t_frames, x_frames=x_frames,
        x_hat_frames=xh, u_f_frames=u_f, error_integral=integral,
        error_integral_partial=partial, diverged=diverged, diverged_at=diverged_at,
        divergence_bound=bound, frames=frames, state_names=tuple(plant.state_names),
        output_names=tuple(plant.output_names), input_names=tuple(plant.input_names),
        x0=x0, u0=u0, integrator=method, rtol=rtol, atol=atol, prefilter_states=nf,
    )
