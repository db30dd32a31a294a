"""The design problem: linearized plant, frame rate and environment assembled into the
augmented discrete system of Eqs. (17)-(58)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .environment import LTI, Environment, as_lti, intensity_matrix
from .errors import DimensionError, ParameterValueError, UnstablePlantError
from .family import FormulaFamily, FrameContext, Layout
from .formulas import get_family
from .holds import HoldContext, get_hold
from .lyapunov import STABILITY_MARGIN, is_stable
from .plant import Linearization, Plant
from .vanloan import expm_gramian, expm_moments, expm_output_gramian, integrated_gramian

__all__ = ["Layout", "DesignProblem", "make_problem", "check_fs"]  # Layout: from .family


def check_fs(fs) -> float:
    """A frame rate in Hz: positive and finite."""
    try:
        v = float(fs)
    except (TypeError, ValueError):
        raise ParameterValueError(f"fs must be a number (Hz), got {fs!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ParameterValueError(f"fs must be positive and finite (Hz), got {fs!r}")
    return v


def _rng(start, size):
    return np.arange(start, start + size, dtype=int)


@dataclass(frozen=True, eq=False)
class DesignProblem:
    """All the β-independent matrices of the fidelity measure for one frame rate.

    ``Phi_bar(beta) = Phi + Pi diag(beta) N`` (Eq. 51), with ``Phi``'s simulator rows, ``Pi``
    and ``N`` from the formula ``family`` (:class:`optdisc.family.FormulaFamily`);
    ``J = tr(P M) + const`` with
    ``Phi_bar P Phi_bar^T - P + Z = 0`` (Eq. 46, with our weight of tr M', see
    :mod:`optdisc.fidelity`).
    """

    fs: float
    dt: float
    steps: int
    env: Environment
    plant: LTI
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    layout: Layout
    prefilter: LTI
    input_model: LTI
    Abar: np.ndarray
    Bbar: np.ndarray
    K: np.ndarray
    Cc: np.ndarray
    Us: np.ndarray
    Phi_c: np.ndarray
    W_c: np.ndarray
    Phi: np.ndarray
    Pi: np.ndarray
    N: np.ndarray
    Theta: np.ndarray
    X0: np.ndarray
    Z: np.ndarray
    M: np.ndarray
    hold_coefficients: tuple
    trace_Mprime: float
    const: float
    model: str = "plant"
    extra: dict = field(default_factory=dict)
    family: FormulaFamily | None = None

    def __post_init__(self):
        if self.family is None:  # built without make_problem: the family registered for steps
            object.__setattr__(self, "family", get_family(self.steps))

    @property
    def n(self) -> int:
        """Number of plant states (= number of free coefficients of the built-in families)."""
        return self.plant.n

    @property
    def n_params(self) -> int:
        """Number of free coefficients of the family."""
        return self.Pi.shape[1]

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """A name per free coefficient of the family."""
        return self.family.parameter_names(self.state_names)

    @property
    def size(self) -> int:
        """Dimension of the augmented state."""
        return self.layout.size

    def check_beta(self, beta) -> np.ndarray:
        """``beta`` checked by the family: a float vector, one entry per coefficient."""
        return self.family.check_parameters(beta, self.state_names)

    @cached_property
    def coefficient_rows(self) -> np.ndarray:
        """The row of ``Phi_bar`` each coefficient acts on (the unit entry of its column of
        ``Pi``)."""
        return np.argmax(self.Pi, axis=0)

    @cached_property
    def _rows_distinct(self) -> bool:
        return bool(np.unique(self.coefficient_rows).size == self.coefficient_rows.size)

    def phibar(self, beta) -> np.ndarray:
        """``Phi + Pi diag(beta) N``."""
        b = self.check_beta(beta)
        out = self.Phi.copy()
        if self._rows_distinct:
            out[self.coefficient_rows, :] += b[:, None] * self.N
        else:  # several coefficients on one row
            np.add.at(out, self.coefficient_rows, b[:, None] * self.N)
        return out


def _as_linear(source) -> tuple[LTI, tuple, tuple, str]:
    if isinstance(source, Plant):
        lin = source.linearize()
        return (as_lti((lin.A, lin.B, lin.C, lin.D), "plant"), lin.state_names,
                lin.output_names, source.name)
    if isinstance(source, Linearization):
        return (as_lti((source.A, source.B, source.C, source.D), "plant"),
                source.state_names, source.output_names, "plant")
    lti = as_lti(source, "plant")
    states = getattr(source, "state_labels", None)
    outputs = getattr(source, "output_labels", None)
    states = tuple(states) if states is not None and len(states) == lti.n else tuple(
        f"x{i}" for i in range(lti.n)
    )
    outputs = tuple(outputs) if outputs is not None and len(outputs) == lti.outputs else tuple(
        f"y{i}" for i in range(lti.outputs)
    )
    return lti, states, outputs, getattr(source, "name", None) or "plant"


def check_plant_stable(A: np.ndarray, names=None) -> None:
    """Raise :class:`UnstablePlantError` unless every eigenvalue of ``A`` has Re < 0."""
    ev = np.linalg.eigvals(A)
    worst = ev[np.argmax(ev.real)]
    if worst.real >= 0:
        kind = "marginally stable" if abs(worst.real) <= 1e-9 * max(1, abs(worst)) else "unstable"
        raise UnstablePlantError(
            f"the plant linearization is {kind}: eigenvalue {worst:.6g} has real part "
            f"{worst.real:.3g} >= 0. The fidelity measure needs an asymptotically stable plant; "
            "approximate a marginal mode (an integrator) by a slightly stable one, as the paper "
            "does, or close the loop around an unstable plant."
        )


def _check_resolvable(blocks, fs) -> None:
    """Refuse a continuous mode so slow that one frame shrinks it by less than the stability
    margin of Phi_bar: its eigenvalue exp(lambda dt) of Phi_bar would read as unstable."""
    for A, what in blocks:
        if A.size == 0:
            continue
        ev = np.linalg.eigvals(A)
        worst = ev[np.argmax(ev.real)]
        if not is_stable(np.exp(worst.real / fs)):
            raise UnstablePlantError(
                f"the {what} has a mode (eigenvalue {worst:.6g}) that decays by less than the "
                f"stability margin {STABILITY_MARGIN:g} per frame at fs = {fs:g} Hz, so the "
                "discretization could not be told from an unstable one (the mode is "
                "numerically marginally stable): move its real part below "
                f"{-STABILITY_MARGIN * fs:.3g} rad/s or lower fs"
            )


def make_problem(source, fs, steps=2, env: Environment | None = None) -> DesignProblem:
    """Assemble the design problem.

    Parameters
    ----------
    source : Plant, Linearization, control.StateSpace or (A, B, C[, D])
        The plant; a :class:`Plant` is trimmed and linearized with its default trim.
    fs : float
        Frame rate in Hz (dt = 1/fs).
    steps : int, str or FormulaFamily
        The formula family: a number of steps (1: Eq. 47, 2: Eq. 50), a family name of
        :data:`optdisc.formulas.FAMILIES` or a family object.
    env : Environment, optional
        Prefilter, input model, noises, X0, hold, alpha (default ``Environment()``).

    Returns
    -------
    DesignProblem
    """
    env = env if env is not None else Environment()
    family = get_family(steps)
    fs = check_fs(fs)
    dt = 1.0 / fs
    plant, state_names, output_names, model = _as_linear(source)
    A, B, C, D = plant.A, plant.B, plant.C, plant.D
    n, m, p = plant.n, plant.inputs, plant.outputs
    check_plant_stable(A)
    filt = env.prefilter_lti(fs, m)
    inp = env.input_lti(m)
    nf, nu = filt.n, inp.n

    # continuous augmented system eta = [x_f, x, x_u] (Eqs. 17-18)
    ne = nf + n + nu
    jf, jp, ju = _rng(0, nf), _rng(nf, n), _rng(nf + n, nu)
    Abar = np.zeros((ne, ne))
    Abar[np.ix_(jf, jf)] = filt.A
    Abar[np.ix_(jf, ju)] = filt.B @ inp.C
    Abar[np.ix_(jp, jp)] = A
    Abar[np.ix_(jp, ju)] = B @ inp.C
    Abar[np.ix_(ju, ju)] = inp.A
    nw = inp.inputs
    Bbar = np.zeros((ne, nf + nw))
    Bbar[np.ix_(jf, _rng(0, nf))] = np.eye(nf)
    Bbar[np.ix_(ju, _rng(nf, nw))] = inp.B
    K = np.zeros((nf + nw, nf + nw))
    K[:nf, :nf] = intensity_matrix("prefilter_noise", env.prefilter_noise, nf)
    K[nf:, nf:] = intensity_matrix("input_noise", env.input_noise, nw)
    Q = Bbar @ K @ Bbar.T
    Cc = np.zeros((p, ne))  # plant output y = C x + D u (Eq. 20)
    Cc[:, jp] = C
    Cc[:, ju] = D @ inp.C
    Us_eta = np.zeros((m, ne))  # sampled (prefiltered) input u_f = C_f x_f + D_f u
    Us_eta[:, jf] = filt.C
    Us_eta[:, ju] = filt.D @ inp.C

    # discrete augmented layout: the family's (x_hat, its memory) around eta
    reads = []  # eta blocks the sampled input reads: a family with memory keeps them (Eq. 55)
    if nf and np.any(filt.C):
        reads.append(jf)
    if nu and np.any(Us_eta[:, ju]):
        reads.append(ju)
    read_idx = np.concatenate(reads) if reads else np.zeros(0, dtype=int)
    layout = family.layout(n, nf, nu, read_idx.size)
    Nn = layout.size
    eta = layout.eta
    xhat, uu = layout.xhat, layout.u

    _check_resolvable(((plant.A, "plant"), (filt.A, "prefilter"), (inp.A, "input model")), fs)
    Phi_c, W_c = expm_gramian(Abar, Q, dt)
    block = family.matrices(FrameContext(A, B, dt, layout, Us_eta, read_idx))
    Phi = block.Phi.copy()
    Phi[np.ix_(eta, eta)] = Phi_c
    Nmat, Pi, S_prev = block.N, block.Pi, block.S_prev
    Us = np.zeros((m, Nn))
    Us[:, eta] = Us_eta

    Theta = np.zeros((Nn, Nn))
    Theta[np.ix_(xhat, xhat)] = intensity_matrix(
        "discretization_noise", env.discretization_noise, n
    )
    Theta[np.ix_(eta, eta)] = W_c
    ic = env.initial_covariance
    if isinstance(ic, str):
        X0 = np.zeros((Nn, Nn))
        if ic == "input":
            X0[np.ix_(uu, uu)] = np.eye(nu)
        else:  # uniform on the unit sphere of R^N: E{x x^T} = I / N
            X0 = np.eye(Nn) / Nn
    else:
        X0 = np.asarray(ic, dtype=float)
        if X0.shape != (Nn, Nn):
            raise DimensionError(
                f"initial_covariance has shape {X0.shape}; the augmented state of this "
                f"problem has dimension {Nn} (layout: {layout.block_names(state_names, m)})"
            )
    alpha = env.alpha
    Z = (1.0 - alpha) / dt * Theta + alpha * X0

    # M = int_0^dt Cbar(s)^T Cbar(s) ds, Cbar(s) = Cc Phi_c(s) S_eta - C_hat(s) (Eqs. 28, 38)
    S_xhat = np.zeros((n, Nn))
    S_xhat[:, xhat] = np.eye(n)
    hold = get_hold(env.hold)
    G = hold.coefficients(HoldContext(A, B, C, D, dt, S_xhat, S_prev, Us, family.steps))
    deg = len(G) - 1
    M = np.zeros((Nn, Nn))
    M[np.ix_(eta, eta)] = expm_output_gramian(Abar, Cc.T @ Cc, dt)
    moments = expm_moments(Abar, dt, deg)
    for j, Gj in enumerate(G):
        Rj = np.zeros((p, Nn))
        Rj[:, eta] = Cc @ moments[j]  # int (s/dt)^j Cc Phi_c(s) ds
        cross = Rj.T @ Gj
        M -= cross + cross.T
        for i, Gi in enumerate(G):
            M += Gi.T @ Gj * dt / (i + j + 1)
    M = 0.5 * (M + M.T)

    # tr M' is part of e_ss^2 (Eq. 37) whatever alpha; only J's constant is weighted by it
    if np.any(Q):
        V = integrated_gramian(Abar, W_c, Q, dt)
        trace_Mprime = float(np.trace(Cc @ V @ Cc.T))
    else:
        trace_Mprime = 0.0
    const = (1.0 - alpha) / dt * trace_Mprime
    return DesignProblem(
        fs=fs, dt=dt, steps=family.steps, env=env, plant=plant, state_names=tuple(state_names),
        output_names=tuple(output_names), layout=layout, prefilter=filt, input_model=inp,
        Abar=Abar, Bbar=Bbar, K=K, Cc=Cc, Us=Us, Phi_c=Phi_c, W_c=W_c, Phi=Phi, Pi=Pi,
        N=Nmat, Theta=Theta, X0=X0, Z=Z, M=M, hold_coefficients=tuple(G),
        trace_Mprime=trace_Mprime, const=const, model=model, family=family,
    )
