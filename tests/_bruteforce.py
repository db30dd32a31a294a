"""Independent reference computations of e_t^2 and e_ss^2 for the fidelity tests.

Nothing here uses the library's Phi, Pi, N, Theta, M, holds or Van Loan integrals. From a
:class:`optdisc.problem.augmented.DesignProblem` we read only the *inputs* of the problem -- the
plant,
prefilter and input-model state-space blocks, dt, beta, the number of steps, the hold name,
the noise intensities and X0 -- plus the documented layout of the augmented state (to unpack
an initial augmented vector into its physical parts). Everything else is rebuilt from the
paper's definitions:

* the simulator is stepped in discrete time exactly as Eqs. (47)/(48) read:
  ``xdot_k = A x_hat_k + B u_f,k``, ``x_hat_{k+1} = x_hat_k + dt beta*xdot_k`` (one step) or
  ``x_hat_k + dt [beta*xdot_k + (1 - beta)*xdot_{k-1}]`` (two steps), with the sampled
  prefilter output ``u_f,k = C_f x_f(t_k) + D_f u(t_k)``;
* the continuous plant, prefilter and input model are propagated together on a fine grid of
  ``ns`` sub-steps per frame with ``expm`` of the small continuous system for one sub-step;
* the simulator output is reconstructed with the hold written out directly, the error
  ``e = y - y_hat`` is squared and integrated with composite Simpson on each frame;
* the expectation over x0 is taken exactly by linearity, ``X0 = sum_i v_i v_i^T`` with
  ``v_i = sqrt(lambda_i) q_i``;
* the steady-state part uses the covariance of the simulator + continuous state stepped through
  each frame (stationary covariance by the doubling form of the iteration ``P <- T P T^T + Theta``
  with ``T`` obtained by stepping basis vectors), ``W_c(tau)`` by direct quadrature of
  ``exp(A s) Q exp(A^T s)`` and the intersample error variance integrated on the fine grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = ["Reference", "reference_e_t2", "reference_e_ss2", "simpson_weights", "horizon_frames"]


def simpson_weights(ns: int, h: float) -> np.ndarray:
    """Composite Simpson weights on ``ns + 1`` equally spaced points (``ns`` even)."""
    if ns % 2:
        raise ValueError("Simpson needs an even number of sub-intervals")
    w = np.ones(ns + 1)
    w[1:-1:2] = 4.0
    w[2:-1:2] = 2.0
    return w * h / 3.0


@dataclass(frozen=True)
class Reference:
    """The continuous blocks and the simulator written out from the problem's inputs."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Acont: np.ndarray  # continuous [x_f, x, x_u]
    Ycont: np.ndarray  # y = Ycont eta (plant output, driven by the true input u)
    Ufcont: np.ndarray  # u_f = Ufcont eta (prefilter output, what the simulator samples)
    Qcont: np.ndarray  # intensity of the continuous noise on eta
    nf: int
    n: int
    nu: int
    m: int
    dt: float
    steps: int
    hold: str

    @property
    def ne(self) -> int:
        return self.nf + self.n + self.nu


def build_reference(problem) -> Reference:
    pl, fi, im = problem.plant, problem.prefilter, problem.input_model
    n, m, nf, nu = pl.n, pl.inputs, fi.n, im.n
    ne = nf + n + nu
    # eta = [x_f, x, x_u]:  x_f' = A_f x_f + B_f u,  x' = A x + B u,  x_u' = A_u x_u,  u = C_u x_u
    Ac = np.zeros((ne, ne))
    Ac[:nf, :nf] = fi.A
    Ac[:nf, nf + n:] = fi.B @ im.C
    Ac[nf:nf + n, nf:nf + n] = pl.A
    Ac[nf:nf + n, nf + n:] = pl.B @ im.C
    Ac[nf + n:, nf + n:] = im.A
    Y = np.hstack([np.zeros((pl.outputs, nf)), pl.C, pl.D @ im.C])
    Uf = np.hstack([fi.C, np.zeros((m, n)), fi.D @ im.C])
    env = problem.env

    def intensity(v, size):
        a = np.asarray(v, dtype=float)
        return a * np.eye(size) if a.ndim == 0 else (np.diag(a) if a.ndim == 1 else a)

    Q = np.zeros((ne, ne))
    Q[:nf, :nf] = intensity(env.prefilter_noise, nf)  # d x_f = ... dt + d pi  (Eq. 11)
    Wu = intensity(env.input_noise, im.inputs)
    Q[nf + n:, nf + n:] = im.B @ Wu @ im.B.T  # d x_u = A_u x_u dt + B_u dw  (Eq. 8)
    return Reference(pl.A, pl.B, pl.C, pl.D, Ac, Y, Uf, Q, nf, n, nu, m, problem.dt,
                     problem.steps, env.hold)


def unpack(problem, ref: Reference, V: np.ndarray):
    """Physical initial values from augmented vectors (columns of ``V``), following the
    documented :class:`optdisc.problem.augmented.Layout`: ``x_hat_0``, ``x_hat_{-1}``, ``u_f,-1``
    and
    ``eta_0 = [x_f, x, x_u]``. The history block keeps the previous values of the prefilter
    state (if the prefilter output reads it) and then of the input-model state (if the
    prefilter has feedthrough); ``u_f,-1`` is rebuilt from them."""
    L = problem.layout
    R = V.shape[1]
    xh = V[L.xhat]
    xhp = V[L.xhat_prev] if L.xhat_prev.size else np.zeros((ref.n, R))
    eta = np.vstack([V[L.f], V[L.p], V[L.u]])
    ufp = np.zeros((ref.m, R))
    if L.hist.size:
        hist = V[L.hist]
        Cf = ref.Ufcont[:, :ref.nf]
        Du = ref.Ufcont[:, ref.nf + ref.n:]
        i = 0
        if ref.nf and np.any(Cf):
            ufp += Cf @ hist[i:i + ref.nf]
            i += ref.nf
        if ref.nu and np.any(Du):
            ufp += Du @ hist[i:i + ref.nu]
            i += ref.nu
        if i != L.hist.size:
            raise AssertionError("history block does not match the documented layout")
    return xh, xhp, ufp, eta


def _hold_output(ref: Reference, xh, xhp, uf, tau):
    """``y_hat(tau)`` for every tau (shape (J,)) and column: array (J, p, R)."""
    base = ref.C @ xh + ref.D @ uf
    if ref.hold == "zoh":  # y_hat = C x_hat_k + D u_f,k
        return np.broadcast_to(base, (tau.size, *base.shape))
    if ref.hold == "foh":  # y_hat = C (x_hat_k + tau xdot_k) + D u_f,k
        slope = ref.C @ (ref.A @ xh + ref.B @ uf)
        return base[None] + tau[:, None, None] * slope[None]
    if ref.hold == "extrapolate":  # y_hat = C (x_hat_k + tau/dt (x_hat_k - x_hat_{k-1})) + D u_f,k
        slope = ref.C @ (xh - xhp) / ref.dt
        return base[None] + tau[:, None, None] * slope[None]
    raise ValueError(ref.hold)


def fine_propagators(A: np.ndarray, dt: float, ns: int) -> np.ndarray:
    """``E[j] = exp(A h)^j`` for ``j = 0..ns``, ``h = dt/ns`` (repeated fine steps)."""
    Eh = sla.expm(A * (dt / ns))
    E = np.empty((ns + 1, *A.shape))
    E[0] = np.eye(A.shape[0])
    for j in range(ns):
        E[j + 1] = Eh @ E[j]
    return E


def _step(ref: Reference, beta, xh, xhp, ufp, eta, Edt):
    """One frame of simulator and continuous system (noise-free)."""
    uf = ref.Ufcont @ eta  # sampled prefilter output u_f,k
    xdot = ref.A @ xh + ref.B @ uf
    if ref.steps == 1:  # Eq. (47)
        xh_next = xh + ref.dt * beta[:, None] * xdot
    else:  # Eq. (48) with B_1 = I - B_0 (Eq. 50)
        xdot_prev = ref.A @ xhp + ref.B @ ufp
        xh_next = xh + ref.dt * (beta[:, None] * xdot + (1.0 - beta[:, None]) * xdot_prev)
    return xh_next, xh, uf, Edt @ eta


def transition_matrix(ref: Reference, beta) -> np.ndarray:
    """The frame map on ``s = [x_hat, x_hat_prev, u_f,prev, eta]`` by stepping basis vectors."""
    n, m, ne = ref.n, ref.m, ref.ne
    size = 2 * n + m + ne
    I = np.eye(size)
    Edt = fine_propagators(ref.Acont, ref.dt, 64)[-1]
    parts = (I[:n], I[n:2 * n], I[2 * n:2 * n + m], I[2 * n + m:])
    return np.vstack(_step(ref, beta, *parts, Edt))


def horizon_frames(rho: float, tol: float = 1e-9) -> int:
    """Frames after which ``rho^(2k) < tol``: the squared error has decayed below ``tol``
    of its initial size along the slowest mode (plus a margin for non-normal transients)."""
    return int(np.ceil(np.log(tol) / (2.0 * np.log(rho)))) + 200


def reference_e_t2(problem, beta, *, ns: int = 32, tol: float = 1e-9, frames: int | None = None):
    """Brute-force ``e_t^2 = sum_k int_0^dt E{e^T e} dtau`` from ``x0 ~ X0``.

    Returns ``(e_t2, frames)``.
    """
    ref = build_reference(problem)
    beta = np.asarray(beta, dtype=float)
    lam, Qv = np.linalg.eigh(problem.X0)
    keep = lam > 1e-14 * max(1.0, lam.max())
    V = Qv[:, keep] * np.sqrt(lam[keep])
    if V.shape[1] == 0:
        return 0.0, 0
    if frames is None:
        rho = np.max(np.abs(np.linalg.eigvals(transition_matrix(ref, beta))))
        if rho >= 1:
            raise ValueError("reference: unstable")
        frames = horizon_frames(rho, tol)
    E = fine_propagators(ref.Acont, ref.dt, ns)
    Edt = E[-1]
    tau = np.linspace(0.0, ref.dt, ns + 1)
    w = simpson_weights(ns, ref.dt / ns)
    YE = np.einsum("pe,jef->jpf", ref.Ycont, E)  # y(tau_j) = Y exp(A tau_j) eta_k
    xh, xhp, ufp, eta = unpack(problem, ref, V)
    R = V.shape[1]
    # discrete recursion first (the only sequential part), then the intersample errors
    XH = np.empty((frames, ref.n, R))
    XHP = np.empty((frames, ref.n, R))
    UF = np.empty((frames, ref.m, R))
    ETA = np.empty((frames, ref.ne, R))
    for k in range(frames):
        XH[k], XHP[k], ETA[k] = xh, xhp, eta
        UF[k] = ref.Ufcont @ eta
        xh, xhp, ufp, eta = _step(ref, beta, xh, xhp, ufp, eta, Edt)
    total = 0.0
    chunk = max(1, 200000 // (ns * R))
    for k0 in range(0, frames, chunk):
        sl = slice(k0, k0 + chunk)
        y = np.einsum("jpe,ker->kjpr", YE, ETA[sl])
        base = np.einsum("pn,knr->kpr", ref.C, XH[sl]) + np.einsum("pm,kmr->kpr", ref.D, UF[sl])
        yhat = np.broadcast_to(base[:, None], y.shape)
        if ref.hold == "foh":
            slope = np.einsum("pn,knr->kpr", ref.C,
                              np.einsum("ab,kbr->kar", ref.A, XH[sl])
                              + np.einsum("am,kmr->kar", ref.B, UF[sl]))
            yhat = yhat + tau[None, :, None, None] * slope[:, None]
        elif ref.hold == "extrapolate":
            slope = np.einsum("pn,knr->kpr", ref.C, XH[sl] - XHP[sl]) / ref.dt
            yhat = yhat + tau[None, :, None, None] * slope[:, None]
        elif ref.hold != "zoh":
            raise ValueError(ref.hold)
        e2 = np.sum((y - yhat) ** 2, axis=(2, 3))  # (k, j): sum over outputs and x0 terms
        total += float(np.sum(e2 @ w))
    return total, frames


def _intensity(v, size):
    a = np.asarray(v, dtype=float)
    return a * np.eye(size) if a.ndim == 0 else (np.diag(a) if a.ndim == 1 else a)


def gramian_on_grid(A, Q, dt, ns, sub=8):
    """``W(tau_j) = int_0^tau_j exp(A s) Q exp(A^T s) ds`` on the fine grid, by Simpson on
    ``sub`` points of each sub-step and ``W(t + h) = E_h W(t) E_h^T + W(h)``."""
    h = dt / ns
    Es = fine_propagators(A, h, sub)
    ws = simpson_weights(sub, h / sub)
    Wh = np.einsum("j,jab,bc,jdc->ad", ws, Es, Q, Es)
    Eh = Es[-1]
    W = np.empty((ns + 1, *A.shape))
    W[0] = 0.0
    for j in range(ns):
        W[j + 1] = Eh @ W[j] @ Eh.T + Wh
    return W


def reference_e_ss2(problem, beta, *, ns: int = 32) -> float:
    """Brute-force mean-squared steady-state error (Eq. 1) of the noise-driven simulation."""
    ref = build_reference(problem)
    beta = np.asarray(beta, dtype=float)
    n, m = ref.n, ref.m
    T = transition_matrix(ref, beta)
    Wgrid = gramian_on_grid(ref.Acont, ref.Qcont, ref.dt, ns)
    size = T.shape[0]
    Theta = np.zeros((size, size))
    Theta[:n, :n] = _intensity(problem.env.discretization_noise, n)  # w_I,k (Eq. 15)
    Theta[2 * n + m:, 2 * n + m:] = Wgrid[-1]  # w_c,k(dt)
    # stationary covariance: P = sum_k T^k Theta T^k^T, summed by doubling to convergence
    P, Tk = Theta.copy(), T.copy()
    for _ in range(80):
        P_new = P + Tk @ P @ Tk.T
        Tk = Tk @ Tk
        if np.max(np.abs(P_new - P)) <= 1e-15 * np.max(np.abs(P_new)):
            P = P_new
            break
        P = P_new
    else:
        raise AssertionError("stationary covariance did not converge")
    # error map on the fine grid: e(tau) = Y exp(A tau) eta - y_hat(tau) (+ noise since t_k)
    E = fine_propagators(ref.Acont, ref.dt, ns)
    tau = np.linspace(0.0, ref.dt, ns + 1)
    I = np.eye(size)
    xh, xhp, eta = I[:n], I[n:2 * n], I[2 * n + m:]
    uf = ref.Ufcont @ eta
    yhat = _hold_output(ref, xh, xhp, uf, tau)
    Cbar = np.einsum("pe,jef,fr->jpr", ref.Ycont, E, eta) - yhat
    var = np.einsum("jpr,rs,jps->j", Cbar, P, Cbar) + np.einsum(
        "pe,jef,pf->j", ref.Ycont, Wgrid, ref.Ycont
    )
    return float(var @ simpson_weights(ns, ref.dt / ns)) / ref.dt
