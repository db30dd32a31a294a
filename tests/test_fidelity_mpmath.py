"""J against an independent 50-digit computation written from the paper's equations.

The reference builds the augmented system of Eqs. (17)-(29) and (51)-(58) itself, in mpmath,
for the paper's set-up (second-order Butterworth prefilter in controllable canonical form,
first-order input model, zero-order hold, X0 on the input state, optional input noise): it
diagonalizes the continuous matrix A_bar (50 digits), takes every frame integral of Eqs. (21),
(22), (38) and (39) in closed form per eigenvalue pair, sums the discrete Lyapunov series by
doubling, and forms J = (1 - a) e_ss^2 + a e_t^2 from Eqs. (35)-(44). Nothing of the library's
code path is used (not its realizations, its integrals, its layout or its Lyapunov solver).

Tolerance: 1e-9 relative (the library's stated accuracy, ``ACCURACY_RTOL``). The J of a
realization-independent set-up does not depend on the prefilter's state coordinates, because
the prefilter starts at rest and its noise is off, so the two realizations may differ.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

from optdisc.errors import NumericalAccuracyError
from optdisc.fidelity import ACCURACY_RTOL, evaluate
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment

DPS = 50


def _mat(a):
    a = np.atleast_2d(np.asarray(a, dtype=float))
    return mp.matrix([[mp.mpf(float(v)) for v in row] for row in a])


def _zeros(r, c):
    return mp.matrix(r, c)


def _block(M, rows, cols, B):
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            M[r, c] = B[i, j]


def _butter2(fc_hz):
    wc = 2 * mp.pi * mp.mpf(fc_hz)
    A = mp.matrix([[0, 1], [-wc**2, -mp.sqrt(2) * wc]])
    return A, mp.matrix([[0], [1]]), mp.matrix([[wc**2, 0]])


def _e_int(mu, t):
    """int_0^t exp(mu s) ds."""
    z = mu * t
    return t * (mp.expm1(z) / z) if abs(z) > mp.mpf(10) ** -30 else t


def _e_int2(mu, t):
    """int_0^t (t - r) exp(mu r) dr."""
    z = mu * t
    if abs(z) < mp.mpf(10) ** -12:
        return t**2 * (mp.mpf(1) / 2 + z / 6 + z**2 / 24)
    return (mp.expm1(z) - z) / mu**2


def reference_J(A, B, C, fs, beta, steps, *, cutoff_hz=None, input_pole=-0.01, alpha=1.0,
                input_noise=0.0):
    """J by the paper's equations in ``DPS``-digit arithmetic (see the module docstring)."""
    mp.mp.dps = DPS
    A, B, C = _mat(A), _mat(B), _mat(C)
    n, m, p = A.rows, B.cols, C.rows
    dt = 1 / mp.mpf(fs)
    beta = [mp.mpf(float(b)) for b in np.broadcast_to(np.asarray(beta, float), (n,))]
    fA, fB, fC = _butter2(fs if cutoff_hz is None else cutoff_hz)
    nf = 2 * m
    # eta = [x_f, x, x_u] (Eq. 18)
    ne = nf + n + m
    jf, jp, ju = list(range(nf)), list(range(nf, nf + n)), list(range(nf + n, ne))
    Ab = _zeros(ne, ne)
    Cf = _zeros(m, nf)
    for c in range(m):
        r = [2 * c, 2 * c + 1]
        _block(Ab, r, r, fA)
        for i in range(2):
            Ab[r[i], ju[c]] = fB[i, 0]
        Cf[c, r[0]] = fC[0, 0]
        Cf[c, r[1]] = fC[0, 1]
    _block(Ab, jp, jp, A)
    _block(Ab, jp, ju, B)
    for c in range(m):
        Ab[ju[c], ju[c]] = mp.mpf(input_pole)
    Qc = _zeros(ne, ne)  # B_bar K B_bar^T: white noise into the input model
    for c in range(m):
        Qc[ju[c], ju[c]] = mp.mpf(input_noise)
    Cc = _zeros(p, ne)
    _block(Cc, range(p), jp, C)
    lam, V = mp.eig(Ab)
    Vi = mp.inverse(V)

    def expm_at(s):
        return V * mp.diag([mp.exp(v * s) for v in lam]) * Vi

    Phi_c = expm_at(dt)
    Qt = Vi * Qc * Vi.T
    W_c = V * mp.matrix([[Qt[i, j] * _e_int(lam[i] + lam[j], dt) for j in range(ne)]
                         for i in range(ne)]) * V.T
    V2 = V * mp.matrix([[Qt[i, j] * _e_int2(lam[i] + lam[j], dt) for j in range(ne)]
                        for i in range(ne)]) * V.T
    # discrete augmented state: one-step [xh, eta]; two-step [xh, xh_prev, xf_prev, eta]
    nz = n if steps == 1 else 2 * n + nf
    N = nz + ne
    ih = list(range(n))
    iprev = list(range(n, 2 * n)) if steps == 2 else []
    ifp = list(range(2 * n, 2 * n + nf)) if steps == 2 else []
    ie = list(range(nz, N))
    F = _zeros(N, N)
    for i in ih:
        F[i, i] = 1
    _block(F, ie, ie, Phi_c)
    # x_hat' at frame k: A xh_k + B C_f xf_k; at frame k-1: A xh_{k-1} + B C_f xf_{k-1}
    BCf = B * Cf
    for i in range(n):
        b0 = beta[i]
        b1 = 1 - beta[i] if steps == 2 else 0
        for j in range(n):
            F[ih[i], ih[j]] += dt * b0 * A[i, j]
            if steps == 2:
                F[ih[i], iprev[j]] += dt * b1 * A[i, j]
        for j in range(nf):
            F[ih[i], ie[jf[j]]] += dt * b0 * BCf[i, j]
            if steps == 2:
                F[ih[i], ifp[j]] += dt * b1 * BCf[i, j]
    if steps == 2:
        for i in range(n):
            F[iprev[i], ih[i]] = 1
        for j in range(nf):
            F[ifp[j], ie[jf[j]]] = 1
    # M = int_0^dt Cbar(s)^T Cbar(s) ds, Cbar(s) = [-C on xh | Cc exp(A_bar s) on eta]
    a = _zeros(p, N)
    _block(a, range(p), ih, C)
    CV = Cc * V
    Eint = mp.diag([_e_int(v, dt) for v in lam])
    intb = _zeros(p, N)
    _block(intb, range(p), ie, CV * Eint * Vi)
    G = CV.T * CV
    Gint = mp.matrix([[G[i, j] * _e_int(lam[i] + lam[j], dt) for j in range(ne)]
                      for i in range(ne)])
    Mb = _zeros(N, N)
    _block(Mb, ie, ie, Vi.T * Gint * Vi)
    M = dt * a.T * a - a.T * intb - intb.T * a + Mb

    def dlyap(Q):
        X, Ak = Q.copy(), F.copy()
        for _ in range(200):
            X = X + Ak * X * Ak.T
            Ak = Ak * Ak
            if mp.mnorm(Ak, 1) < mp.mpf(10) ** (-DPS - 5):
                return X
        raise RuntimeError("reference Lyapunov sum did not converge")

    def tr(P, Mx):
        return mp.fsum(P[i, j] * Mx[i, j] for i in range(N) for j in range(N))

    J = mp.mpf(0)
    if alpha:
        X0 = _zeros(N, N)
        for c in range(m):
            X0[ie[ju[c]], ie[ju[c]]] = 1
        J += alpha * tr(dlyap(X0), M)
    if alpha != 1 and input_noise:
        Theta = _zeros(N, N)
        _block(Theta, ie, ie, W_c)
        Mprime = mp.fsum((Cc * V2 * Cc.T)[i, i] for i in range(p))
        J += (1 - alpha) * (tr(dlyap(Theta), M) + Mprime) / dt
    return mp.re(J)


def lag_plant(p):
    return (np.array([[-p, 0.0], [1.0, -1.0]]), np.array([[p], [0.0]]), np.array([[0.0, 1.0]]))


def _check(plant, fs, beta, steps, **env):
    A, B, C = plant
    lib_env = Environment(
        prefilter_cutoff_hz=env.get("cutoff_hz"), input_pole=env.get("input_pole", -0.01),
        alpha=env.get("alpha", 1.0), input_noise=env.get("input_noise", 0.0),
    )
    fid = evaluate(make_problem((A, B, C), fs, steps, lib_env), beta)
    assert fid.stable, "the test case must be a stable design"
    ref = reference_J(A, B, C, fs, beta, steps, **env)
    rel = abs(fid.J - float(ref)) / float(ref)
    assert rel <= ACCURACY_RTOL, (fid.J, float(ref), rel)
    assert fid.J_error_bound <= ACCURACY_RTOL * fid.J
    return rel


# The lag plant x0' = -p x0 + p u, x1' = -x1 + x0 at 100 Hz. One-step: beta_0 = 1 / (p dt)
# makes the fast state deadbeat, the only stable region at p dt >= 30. Two-step under Eq. (50):
# the fast state's characteristic polynomial z^2 - (1 + b q) z - (1 - b) q (q = -p dt) has
# both roots in the unit disc only for |q| < 2, so at 100 Hz no stable two-step member exists for
# these p; the two-step cases run at 10 kHz (q = -0.3 ... -1) instead.
@pytest.mark.parametrize("p", [3e3, 5e3, 1e4, 1e5])
def test_stiff_lag_one_step(p):
    _check(lag_plant(p), 100.0, [100.0 / p, 1.0], 1)


@pytest.mark.parametrize("p", [3e3, 5e3, 1e4])
def test_stiff_lag_two_step(p):
    _check(lag_plant(p), 1e4, [1.0, 1.5], 2)


def test_lightly_damped_oscillator():
    """zeta = 1e-5, omega = 4 pi rad/s at 50 Hz. Euler and AB2 are unstable on an undamped
    mode; the one-step member (0.3, 1.0) is stable: its determinant 1 - 2 zeta w h b2 +
    (w h)^2 b1 b2 is below 1 only for b1 < 2 zeta / (w h), so b1 = 1e-6 here."""
    w, z = 4 * np.pi, 1e-5
    A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    B = np.array([[0.0], [w * w]])
    C = np.array([[1.0, 0.0]])
    _check((A, B, C), 50.0, [1e-6, 1.0], 1)


@pytest.fixture(scope="module")
def rotor():
    lin = load_plant("rotor").linearize()
    return lin.A, lin.B, lin.C


@pytest.mark.parametrize("ratio", [100.0, 1000.0])
def test_rotor_prefilter_cutoff_far_above_fs(rotor, ratio):
    _check(rotor, 35.0, 1.5, 2, cutoff_hz=35.0 * ratio)


def test_rotor_10_khz(rotor):
    _check(rotor, 1e4, 1.5, 2)


def test_rotor_1_hz(rotor):
    """At 1 Hz |lambda| dt reaches 28 on the flap mode; beta below 1/(|lambda| dt) on the rate
    states gives a stable one-step member."""
    beta = [0.02, 0.02, 0.02, 0.02]
    _check(rotor, 1.0, beta, 1)


def _random_case(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    m = int(rng.integers(1, 3))
    p = int(rng.integers(1, 3))
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.2, 3.0)) * np.eye(n)
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(p, n))
    fs = float(rng.uniform(20.0, 200.0))
    steps = int(rng.integers(1, 3))
    for b in (1.0, 1.2, 0.8, 1.5, 0.5):
        beta = np.full(n, b) + rng.uniform(-0.05, 0.05, n)
        Fs = np.eye(n) + beta[:, None] * A / fs
        if steps == 2:  # companion block of the two-step member on the linear plant
            Fs = np.block([[np.eye(n) + beta[:, None] * A / fs, (1 - beta)[:, None] * A / fs],
                           [np.eye(n), np.zeros((n, n))]])
        if np.max(np.abs(np.linalg.eigvals(Fs))) < 0.999:
            break
    noisy = seed % 3 == 0
    env = {"alpha": 0.5, "input_noise": 0.3, "input_pole": -1.0} if noisy else {}
    return (A, B, C), fs, beta, steps, env


@pytest.mark.parametrize("seed", range(20))
def test_random_plants(seed):
    plant, fs, beta, steps, env = _random_case(seed)
    _check(plant, fs, beta, steps, **env)


def test_guard_decides_beyond_double_precision():
    """The one listed kind of case where the guard, not the value, answers: an input mode so
    slow that ``1 - exp(lambda dt)`` (2.9e-9 here) is stored to only ~8 digits."""
    A, B, C = lag_plant(1.0)
    with pytest.raises(NumericalAccuracyError, match="accurate only to"):
        evaluate(make_problem((A, B, C), 35.0, 1, Environment(input_pole=-1e-7)), [1.0, 1.0])
