"""The design problem: linearized plant, frame rate and environment assembled into the
augmented discrete system of Eqs. (17)-(58)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from ..errors import (
    ConfigError,
    DimensionError,
    NumericalOverflowError,
    ParameterValueError,
    UnstablePlantError,
)
from ..families.base import FormulaFamily, FrameContext, Layout
from ..families.registry import get_family
from ..model.plant import Linearization, Plant
from ..numerics.integrals import interval_integrals
from ..numerics.lyapunov import STABILITY_MARGIN, DiscreteLyapunov, spectral_radius
from .environment import LTI, Environment, as_lti, intensity_matrix
from .holds import HoldContext, get_hold

__all__ = ["Layout", "DesignProblem", "ErrorCoordinates", "ExactPart", "make_problem",
           "check_fs",
           "check_problem", "MAX_MODE_DT"]  # Layout: from .family


def check_fs(fs) -> float:
    """A frame rate in Hz: a real number (not a string or a bool), positive and finite."""
    if isinstance(fs, (bool, np.bool_)) or not isinstance(fs, (numbers.Real, np.number)):
        raise ParameterValueError(f"fs must be a number (Hz), got {type(fs).__name__} {fs!r}")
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
    and ``N`` from the formula ``family`` (:class:`optdisc.families.base.FormulaFamily`);
    ``J = tr(P M) + const`` with
    ``Phi_bar P Phi_bar^T - P + Z = 0`` (Eq. 46, with our weight of tr M', see
    :mod:`optdisc.fidelity`). ``linearization`` is the plant's
    :class:`~optdisc.Linearization` it was built from (``None`` for matrices given as such).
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
    error_coordinates: ErrorCoordinates
    model: str = "plant"
    extra: dict = field(default_factory=dict)
    family: FormulaFamily | None = None
    linearization: Linearization | None = None

    def __post_init__(self):
        if self.family is None:  # built without make_problem: the family registered for steps
            object.__setattr__(self, "family", get_family(self.steps))

    @cached_property
    def displaced(self) -> tuple[DesignProblem, ...]:
        """The same problem with one column of the :attr:`linearization`'s ``[[A, B], [C,
        D]]`` (the derivatives by one state or input) at its displaced values
        (:attr:`optdisc.Linearization.displaced`: each entry moved by its error estimate),
        a problem per state and input; empty where the Jacobians are exact. J's changes
        there estimate J's error from the linearization (:func:`optdisc.fidelity.evaluate`)."""
        lin = self.linearization
        if lin is None or lin.displaced is None:
            return ()
        n = lin.A.shape[0]
        exact = np.block([[lin.A, lin.B], [lin.C, lin.D]])
        moved = np.block([[lin.displaced[0], lin.displaced[1]],
                          [lin.displaced[2], lin.displaced[3]]])
        out = []
        for j in range(exact.shape[1]):
            M = exact.copy()
            M[:, j] = moved[:, j]
            one = replace(lin, A=M[:n, :n], B=M[:n, n:], C=M[n:, :n], D=M[n:, n:],
                          displaced=None)
            out.append(make_problem(one, self.fs, self.family, self.env))
        return tuple(out)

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

    @cached_property
    def exact_part(self) -> ExactPart:
        """The beta-independent block of ``Phi_bar`` (error coordinates) and its Lyapunov
        solver, with the bottom block of P for ``Z`` (see
        :class:`optdisc.numerics.lyapunov.TriangularLyapunov`)."""
        top = self.layout.simulator
        bottom = np.setdiff1d(np.arange(self.size), top)
        E = self.error_coordinates.Phi[np.ix_(bottom, bottom)]
        lower = DiscreteLyapunov(E)
        Zbb = self.error_coordinates.Z[np.ix_(bottom, bottom)]
        return ExactPart(top, bottom, lower, lower.solve(Zbb), spectral_radius(E))

    def phibar_error(self, beta) -> np.ndarray:
        """``Phi_bar`` in error coordinates: ``T^-1 Phi_bar T = Phi_e + Pi diag(beta) N_e``."""
        b = self.check_beta(beta)
        ec = self.error_coordinates
        out = ec.Phi.copy()
        if self._rows_distinct:
            out[self.coefficient_rows, :] += b[:, None] * ec.N
        else:
            np.add.at(out, self.coefficient_rows, b[:, None] * ec.N)
        return out


@dataclass(frozen=True, eq=False)
class ExactPart:
    """The exactly discretized, beta-independent diagonal block of ``Phi_bar`` (rows and
    columns ``bottom``; the simulator's are ``top``), its Lyapunov solver, the bottom block
    ``P_bb`` of the covariance for ``Z`` and the block's spectral radius."""

    top: np.ndarray
    bottom: np.ndarray
    lyapunov: DiscreteLyapunov
    P_bottom: np.ndarray
    radius: float


@dataclass(frozen=True, eq=False)
class ErrorCoordinates:
    """The problem's matrices in error coordinates, where the fidelity measure is computed.

    The augmented state ``x_bar = T x_e`` with ``x_e`` holding ``x_hat_k - x_k`` (and
    ``x_hat_{k-1} - x_k``) in place of the simulator's states. In the paper's coordinates the
    covariance P of an accurate simulation has large, nearly equal blocks for ``x_hat`` and
    ``x``, and ``J = tr(P M)`` is their small difference (eight digits lost on a lag plant at
    ``p dt = 100``); in error coordinates the terms of the trace are of the size of J. ``T`` is
    unit triangular with entries 0 and 1, so ``T^-1 Pi = Pi`` and
    ``T^-1 Phi_bar(beta) T = Phi_e + Pi diag(beta) N_e`` keeps the affine form of Eq. (51): J,
    its gradient and the Eq. (65) matrix have the same formulas in either coordinates.
    """

    T: np.ndarray
    Tinv: np.ndarray
    Phi: np.ndarray
    N: np.ndarray
    Theta: np.ndarray
    X0: np.ndarray
    Z: np.ndarray
    M: np.ndarray

    def to_paper_covariance(self, Pe: np.ndarray) -> np.ndarray:
        """``P = T P_e T^T``."""
        return self.T @ Pe @ self.T.T

    def to_paper_adjoint(self, Le: np.ndarray) -> np.ndarray:
        """``L = T^-T L_e T^-1``."""
        return self.Tinv.T @ Le @ self.Tinv


def _error_coordinates(layout: Layout, Phi, Psi, Pi, N, Theta, X0, Z, Cc, G, ints,
                       dt) -> ErrorCoordinates:
    """The matrices of :class:`ErrorCoordinates`, formed without cancellation.

    ``Phi`` holds ``Phi_c = I + Psi`` on the continuous block; ``T^-1 Phi T`` is taken of the
    identity part (its differences of equal entries are exact) and of ``Psi`` separately, so
    the truncation error ``x_hat_{k+1} - x_{k+1}`` of an accurate formula keeps its digits. M
    is integrated directly in error coordinates: ``Cbar_e(s) = Cc Psi(s) S_eta + sum_j
    (s/dt)^j K_j`` with ``K_0 = Cc S_eta - G_0 T`` and ``K_j = -G_j T``.
    """
    size = layout.size
    eta = layout.eta
    T = np.eye(size)
    Tinv = np.eye(size)
    sim = layout.simulator
    plant_of = np.tile(layout.p, sim.size // layout.p.size) if layout.p.size else layout.p
    T[sim, plant_of] = 1.0
    Tinv[sim, plant_of] = -1.0

    def cov(X):
        out = Tinv @ X @ Tinv.T
        return 0.5 * (out + out.T)

    Phi_id = Phi.copy()
    Phi_id[np.ix_(eta, eta)] = np.eye(eta.size)
    Phi_psi = np.zeros_like(Phi)
    Phi_psi[np.ix_(eta, eta)] = Psi
    Phi_e = Tinv @ Phi_id @ T + Tinv @ Phi_psi @ T
    if np.any(Pi[eta, :]):
        raise ConfigError("a formula family's coefficients must act on simulator rows only "
                          "(Pi has entries on the rows of the continuous state)")
    S_eta = np.zeros((eta.size, size))
    S_eta[np.arange(eta.size), eta] = 1.0
    K = [Cc @ S_eta - G[0] @ T] + [-Gj @ T for Gj in G[1:]]
    Me = S_eta.T @ ints.G_psi @ S_eta
    for j, Kj in enumerate(K):
        cross = S_eta.T @ ints.psi_moments[j].T @ Cc.T @ Kj
        Me += cross + cross.T
        for i, Ki in enumerate(K):
            Me += Ki.T @ Kj * (dt / (i + j + 1))
    return ErrorCoordinates(T=T, Tinv=Tinv, Phi=Phi_e, N=N @ T, Theta=cov(Theta),
                            X0=cov(X0), Z=cov(Z), M=0.5 * (Me + Me.T))


def _as_linear(source) -> tuple[LTI, tuple, tuple, str, Linearization | None]:
    if isinstance(source, Plant):
        lin = source.linearize()
        return (as_lti((lin.A, lin.B, lin.C, lin.D), "plant"), lin.state_names,
                lin.output_names, source.name, lin)
    if isinstance(source, Linearization):
        return (as_lti((source.A, source.B, source.C, source.D), "plant"),
                source.state_names, source.output_names, source.model, source)
    lti = as_lti(source, "plant")
    states = getattr(source, "state_labels", None)
    outputs = getattr(source, "output_labels", None)
    states = tuple(states) if states is not None and len(states) == lti.n else tuple(
        f"x{i}" for i in range(lti.n)
    )
    outputs = tuple(outputs) if outputs is not None and len(outputs) == lti.outputs else tuple(
        f"y{i}" for i in range(lti.outputs)
    )
    return lti, states, outputs, getattr(source, "name", None) or "plant", None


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


#: Largest |lambda| dt of a continuous mode (plant, prefilter, input model) that the fidelity
#: measure accepts. The frame integrals take log2(|lambda| dt) + 1 doublings; against 50-digit
#: references the error of J grows from 6e-14 at 6e3 to 3e-11 at 6e7 and 3e-9 at 2e8 (rotor,
#: AB2 at 35 Hz, Butterworth cutoff swept), so 1e7 keeps a wide margin to the 1e-9 accuracy.
MAX_MODE_DT = 1e7


def _check_resolvable(blocks, fs) -> None:
    """Refuse a continuous mode so slow that one frame shrinks it by less than the stability
    margin of Phi_bar (its eigenvalue exp(lambda dt) of Phi_bar would read as unstable), or so
    fast that ``|lambda| dt > MAX_MODE_DT`` (outside the range where J is accurate)."""
    for A, what in blocks:
        if A.size == 0:
            continue
        ev = np.linalg.eigvals(A)
        fastest = ev[np.argmax(np.abs(ev))]
        if abs(fastest) / fs > MAX_MODE_DT:
            raise ParameterValueError(
                f"the {what} has a mode (eigenvalue {fastest:.6g} rad/s) with |lambda| dt = "
                f"{abs(fastest) / fs:.3g} at fs = {fs:g} Hz, beyond the range |lambda| dt <= "
                f"{MAX_MODE_DT:g} in which J is computed to its stated accuracy; such a mode "
                "settles within 1e-6 of a frame: replace it by its static gain (e.g. no "
                "prefilter, or a lower cutoff)"
            )
        worst = ev[np.argmax(ev.real)]
        if np.exp(worst.real / fs) >= 1.0 - STABILITY_MARGIN:
            raise UnstablePlantError(
                f"the {what} has a mode (eigenvalue {worst:.6g}) that decays by less than the "
                f"stability margin {STABILITY_MARGIN:g} per frame at fs = {fs:g} Hz, so the "
                "discretization could not be told from an unstable one (the mode is "
                "numerically marginally stable): move its real part below "
                f"{-STABILITY_MARGIN * fs:.3g} rad/s or lower fs"
            )


def _largest_entries(blocks) -> str:
    """``"C[0, 0] = 1e+200, B[1, 0] = 1e+200, ..."``: the largest entry of each nonempty block
    ``(name, matrix)``, largest first."""
    found = []
    for name, X in blocks:
        X = np.asarray(X, dtype=float)
        if X.size:
            k = np.unravel_index(int(np.argmax(np.abs(X))), X.shape)
            found.append((abs(float(X[k])), f"{name}[{', '.join(map(str, k))}] = {X[k]:.3g}"))
    found.sort(key=lambda t: -t[0])
    return ", ".join(text for _, text in found[:3])


def _check_finite(matrices, blocks, fs) -> None:
    """Raise :class:`NumericalOverflowError` naming the first of ``matrices`` (``(name,
    meaning, array)``) with a non-finite entry, with the largest entries of the continuous
    ``blocks`` it was computed from."""
    for name, meaning, X in matrices:
        if not np.all(np.isfinite(X)):
            raise NumericalOverflowError(
                f"the design problem overflows the float range at fs = {fs:g} Hz: {name} "
                f"({meaning}) has non-finite entries, from the model's largest entries "
                f"{_largest_entries(blocks)}; rescale the model (its states, inputs or "
                "outputs to other units) so that its matrices have moderate entries")


def check_problem(problem, what: str = "problem") -> DesignProblem:
    """``problem`` itself when it is a :class:`DesignProblem`, else a :class:`ConfigError`
    naming ``what`` and saying how to build one."""
    if not isinstance(problem, DesignProblem):
        raise ConfigError(
            f"{what} must be an optdisc DesignProblem (from optdisc.problem.augmented.make_problem("
            f"plant, fs, steps, env)), got {type(problem).__name__} {_short(problem)}"
        )
    return problem


def _short(obj) -> str:
    text = repr(obj)
    return text if len(text) <= 60 else text[:57] + "..."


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
        :data:`optdisc.families.registry.FAMILIES` or a family object.
    env : Environment, optional
        Prefilter, input model, noises, X0, hold, alpha (default ``Environment()``).

    Returns
    -------
    DesignProblem

    Raises
    ------
    NumericalOverflowError
        A matrix of the problem overflows the float range (a model with huge gains), naming
        the matrix and the model's largest entries.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # overflow: checked by _check_finite
        return _make_problem(source, fs, steps, env)


def _make_problem(source, fs, steps, env) -> DesignProblem:
    """:func:`make_problem` with floating point warnings off."""
    env = env if env is not None else Environment()
    if not isinstance(env, Environment):
        raise ConfigError(
            f"env must be an optdisc.Environment (e.g. Environment(alpha=0.5)), "
            f"got {type(env).__name__} {_short(env)}"
        )
    family = get_family(steps)
    fs = check_fs(fs)
    dt = 1.0 / fs
    plant, state_names, output_names, model, lin = _as_linear(source)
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
    block = family.matrices(FrameContext(A, B, dt, layout, Us_eta, read_idx))
    Nmat, Pi, S_prev = block.N, block.Pi, block.S_prev
    Us = np.zeros((m, Nn))
    Us[:, eta] = Us_eta
    # the hold's polynomial C_hat(tau) = sum_j G_j (tau/dt)^j (Eq. 16) fixes the moments needed
    S_xhat = np.zeros((n, Nn))
    S_xhat[:, xhat] = np.eye(n)
    hold = get_hold(env.hold)
    G = hold.coefficients(HoldContext(A, B, C, D, dt, S_xhat, S_prev, Us, family.steps))
    # every frame integral of Eqs. (21), (22), (38) and (39) from one doubling pass
    ints = interval_integrals(Abar, dt, Q=Q, R=Cc.T @ Cc, degree=len(G) - 1, psi=True)
    Phi_c, W_c = ints.Phi, ints.W
    Phi = block.Phi.copy()
    Phi[np.ix_(eta, eta)] = Phi_c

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
    M = np.zeros((Nn, Nn))
    M[np.ix_(eta, eta)] = ints.G
    moments = ints.moments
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
        V = ints.V
        trace_Mprime = float(np.trace(Cc @ V @ Cc.T))
    else:
        trace_Mprime = 0.0
    const = (1.0 - alpha) / dt * trace_Mprime
    ec = _error_coordinates(layout, Phi, ints.Psi, Pi, Nmat, Theta, X0, Z, Cc, G, ints, dt)
    blocks = (("A", A), ("B", B), ("C", C), ("D", D), ("prefilter A", filt.A),
              ("input model A", inp.A))
    _check_finite((("Phi", "the augmented transition over a frame, Eq. 51", Phi),
                   ("N", "the formula's coefficient rows, Eq. 51", Nmat),
                   ("W_c", "the frame's input covariance, Eq. 22", W_c),
                   ("Z", "the covariance data of P, Eq. 46", Z),
                   ("M", "the output error weight over a frame, Eq. 28", M),
                   ("tr M'", "the intersample output variance, Eq. 37", np.array(const)),
                   ("Phi_e", "Phi in error coordinates", ec.Phi),
                   ("N_e", "N in error coordinates", ec.N),
                   ("Z_e", "Z in error coordinates", ec.Z),
                   ("M_e", "M in error coordinates", ec.M)), blocks, fs)
    return DesignProblem(
        fs=fs, dt=dt, steps=family.steps, env=env, plant=plant, state_names=tuple(state_names),
        output_names=tuple(output_names), layout=layout, prefilter=filt, input_model=inp,
        Abar=Abar, Bbar=Bbar, K=K, Cc=Cc, Us=Us, Phi_c=Phi_c, W_c=W_c, Phi=Phi, Pi=Pi,
        N=Nmat, Theta=Theta, X0=X0, Z=Z, M=M, hold_coefficients=tuple(G),
        trace_Mprime=trace_Mprime, const=const, error_coordinates=ec, model=model,
        family=family, linearization=lin,
    )
