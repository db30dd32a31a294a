"""Stability of a discretization and the discrete Lyapunov sum ``X = sum_k F^k Q F^kT``."""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg
import scipy.linalg.blas
import scipy.linalg.lapack

from ..errors import DimensionError, NumericalOverflowError, ParameterValueError, SolverError
from .threads import blas_threads

__all__ = [
    "STABILITY_MARGIN",
    "is_stable",
    "format_radius",
    "spectral_radius",
    "solve_dlyap",
    "DiscreteLyapunov",
    "TriangularLyapunov",
    "KRONECKER_MAX_UNKNOWNS",
    "SCHUR_MIN_RHS",
]

#: A discretization counts as stable when its spectral radius is below ``1 - STABILITY_MARGIN``.
STABILITY_MARGIN = 1e-9

_DOUBLING_MAX_ITERATIONS = 64  # rho^(2^64) < eps for any rho < 1 - 1e-15

#: Largest number of unknowns of a block equation of :class:`TriangularLyapunov` solved
#: directly (one LU factorization of its Kronecker matrix, then a triangular solve per
#: right-hand side) instead of by doubling. Measured with ``python
#: benchmarks/bench_envelope.py``: on the rotor (blocks of 8 and 9 states: 64, 72 and 81
#: unknowns) the direct solves make the two-step design's Lyapunov work several times
#: cheaper than the doubling sums, whose numpy calls per iteration dominate at these sizes;
#: an LU of 128 unknowns still costs about one small doubling sum.
KRONECKER_MAX_UNKNOWNS = 128

#: Size of the column groups of the Schur solve of :class:`_Stein`: the products with the
#: finished columns (``Z_K (T_b)_JK^T``) are formed once per group of about this many columns
#: (one more where a group would split a 2x2 block), the rest column block by column block.
_SCHUR_GROUP = 10

#: Smallest number of right-hand sides (a stack, or 1) that :class:`_Stein` solves by its
#: Schur forms when its equation has more than :data:`KRONECKER_MAX_UNKNOWNS` unknowns;
#: fewer are doubling sums. The Schur solve pays a fixed price per ``Phi_bar`` (the simulator
#: block's Schur form, the column factors and a Python step per column block) for a lower
#: price per right-hand side, so it pays from a stack of about this many right-hand sides on
#: (the exact Hessian's stack has one per coefficient); ``python benchmarks/bench_schur.py``
#: prints where the two break even on the machine that runs it.
SCHUR_MIN_RHS = 20


def _kernel(method):
    """Run ``method`` of a solver with the BLAS threads of its order ``self.order`` (of ``F``;
    of the larger block for :class:`_Stein`): see :func:`optdisc.numerics.threads.blas_threads`."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with blas_threads(self.order):
            return method(self, *args, **kwargs)

    return wrapper


def is_stable(rho: float) -> bool:
    """The one definition of a stable discretization: spectral radius below
    ``1 - STABILITY_MARGIN``."""
    return bool(rho < 1.0 - STABILITY_MARGIN)


def format_radius(rho: float) -> str:
    """A spectral radius for a message: six decimals, and where those cannot tell it from 1
    (within 1e-4), its distance from 1 as well, and the stability margin when that decides:
    ``"0.999999 (1 - 5e-10, within the stability margin 1e-09 of 1)"``.

    >>> format_radius(0.5)
    '0.500000'
    >>> format_radius(1 - 3e-7)
    '1.000000 (1 - 3e-07)'
    >>> format_radius(9.309169730616435e+149)
    '9.30917e+149'
    """
    rho = float(rho)
    if np.isfinite(rho) and rho >= 1e6:  # far outside: significant digits, not 150 of them
        return f"{rho:.6g}"
    if not np.isfinite(rho) or abs(rho - 1.0) >= 1e-4:
        return f"{rho:.6f}"
    if rho == 1.0:
        return "1.000000 (exactly 1)"
    d = rho - 1.0
    text = f"{rho:.6f} (1 {'-' if d < 0 else '+'} {abs(d):.2g}"
    if d < 0 and not is_stable(rho):
        text += f", within the stability margin {STABILITY_MARGIN:g} of 1"
    return text + ")"


def _check_square(F, what: str) -> np.ndarray:
    """``F`` as a square 2-D numeric array with finite entries, else a named error."""
    try:
        A = np.asarray(F)
        if A.dtype == object or A.dtype.kind not in "biufc":
            raise TypeError
        A = A.astype(complex if A.dtype.kind == "c" else float)
    except (TypeError, ValueError):
        raise ParameterValueError(f"{what} must be a square numeric matrix, got "
                                  f"{type(F).__name__} {_short(F)}") from None
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise DimensionError(f"{what} must be a square matrix, got shape {A.shape}")
    bad = np.argwhere(~np.isfinite(A))
    if bad.size:
        i, j = bad[0]
        raise ParameterValueError(f"{what} has non-finite entries ({what}[{i}, {j}] = "
                                  f"{A[i, j]}; {len(bad)} in all)")
    return A


def _short(obj) -> str:
    text = repr(obj)
    return text if len(text) <= 60 else text[:57] + "..."


def spectral_radius(F: np.ndarray) -> float:
    """Largest eigenvalue modulus of the square matrix ``F`` (LAPACK ``dgeev`` directly for
    a finite real ``F``, which skips numpy's checks and complex output;
    ``numpy.linalg.eigvals`` otherwise).

    Raises
    ------
    ParameterValueError
        ``F`` is not numeric or has non-finite entries.
    DimensionError
        ``F`` is not a square matrix.
    """
    if (isinstance(F, np.ndarray) and F.dtype == np.float64 and F.ndim == 2
            and F.shape[0] == F.shape[1]):
        if not F.size:
            return 0.0
        big = np.max(np.abs(F))
        if np.isfinite(big):
            scale = _power_of_two_scale(big)
            G = F if scale == 1.0 else F * scale
            wr, wi, _, _, info = scipy.linalg.lapack.dgeev(G, compute_vl=0, compute_vr=0)
            if info == 0:
                return float(np.max(np.hypot(wr, wi))) / scale
    F = _check_square(F, "F")
    if not F.size:
        return 0.0
    scale = _power_of_two_scale(np.max(np.abs(F)))
    return float(np.max(np.abs(np.linalg.eigvals(F * scale)))) / scale


#: Largest entry magnitude handed to the eigenvalue solver unscaled. LAPACK's ``dgeev`` scales
#: a matrix whose largest entry exceeds about 1e138 internally and, for some matrices
#: (``[[0.5, 1e200], [0, 0.5]]``), loses the small eigenvalues on the way back; above this
#: bound the matrix is scaled by a power of two (exact in floating point) to entries of order 1.
_EIG_SCALE_ABOVE = 2.0**300


def _power_of_two_scale(big: float) -> float:
    """1, or the power of two that brings a largest entry ``big`` above
    :data:`_EIG_SCALE_ABOVE` to the order of 1 (eigenvalues scale with it exactly)."""
    if big <= _EIG_SCALE_ABOVE:
        return 1.0
    return float(np.ldexp(1.0, -int(np.frexp(big)[1])))


def _unstable(what: str, radius) -> SolverError:
    """The error of a Lyapunov solve that ``what`` (did not converge, diverged, failed), with
    the spectral radius ``radius()`` of the matrix whose stability it needs: a
    :class:`NumericalOverflowError` when a sum of a stable matrix turned non-finite (it
    overflowed the float range; it did not diverge)."""
    rho = radius()
    if what == "diverged" and is_stable(rho):
        return NumericalOverflowError(
            f"the discrete Lyapunov sum is not finite although its matrix is stable (computed "
            f"spectral radius {rho:.6g}): it overflowed the float range (the entries of the "
            "matrix or of the right-hand side are too large), or its data are not finite")
    return SolverError(f"discrete Lyapunov solve {what} (is Phi_bar stable? spectral radius "
                       f"{rho:.12g})")


def _doubling_single(power_a, power_b, X: np.ndarray, radius) -> np.ndarray:
    """:func:`_doubling_sum` for one right-hand side ``X`` (2-D, a copy it may overwrite):
    the same iteration and stopping rule, without the stack's bookkeeping."""
    stopped = False
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(_DOUBLING_MAX_ITERATIONS):
            A, B = power_a(j), power_b(j)
            X_next = X + A @ X @ B.T
            if not np.isfinite(X_next.sum()):
                X = X_next
                stopped = True  # diverging (not stable): reported below
                break
            if (X_next == X).all():
                stopped = True
                break
            X = X_next
    return _finished(X, stopped, radius)


def _finished(X: np.ndarray, stopped: bool, radius) -> np.ndarray:
    """``X``, a doubling sum that ``stopped`` (its entries no longer changed, or it turned
    non-finite), if it is finite.

    Raises
    ------
    SolverError
        The sum did not stop within the iteration limit, or it is not finite.
    """
    if not stopped:
        raise _unstable("did not converge", radius)
    if not np.all(np.isfinite(X)):
        raise _unstable("diverged", radius)
    return X


def _doubling_sum(power_a, power_b, R, radius) -> np.ndarray:
    """``Y = sum_k A^k R B^kT`` by doubling, ``Y <- Y + A_j Y B_j^T`` with ``A_j = A^(2^j)``
    from ``power_a(j)`` (likewise B), for one right-hand side (``R`` 2-D) or a stack (3-D, each
    stopping when its own sum no longer changes in any entry).

    Raises
    ------
    SolverError
        The sum does not converge or is not finite (``radius()`` names the spectral radius).
    """
    X = np.array(R, dtype=float)
    if X.size == 0:
        return X
    if X.ndim == 2:
        return _doubling_single(power_a, power_b, X, radius)
    active = np.arange(X.shape[0])
    stopped = False
    for j in range(_DOUBLING_MAX_ITERATIONS):
        A, B = power_a(j), power_b(j)
        Xa = X[active]
        with np.errstate(over="ignore", invalid="ignore"):
            X_next = Xa + A @ Xa @ B.T
        if not np.isfinite(X_next.sum()):  # one reduction: inf or nan anywhere shows
            X[active] = X_next
            stopped = True  # diverging (not stable): reported below
            break
        # stop when the sum no longer changes in any entry (not only relative to the
        # largest: a small, slowly decaying block must converge too); A^(2^k) falls doubly
        # exponentially, so this costs a few iterations beyond the largest entries'
        same = np.all(X_next == Xa, axis=(1, 2))
        X[active[~same]] = X_next[~same]
        active = active[~same]
        if not active.size:
            stopped = True
            break
    return _finished(X, stopped, radius)


def _index_groups(T: np.ndarray, size: int) -> list[slice]:
    """Contiguous groups of about ``size`` indices of the quasi-triangular ``T``, none
    splitting a 2x2 diagonal block (a group that would end inside one takes its second row)."""
    n, cuts = T.shape[0], [0]
    while cuts[-1] < n:
        end = min(cuts[-1] + size, n)
        if end < n and T[end, end - 1] != 0.0:
            end += 1
        cuts.append(end)
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


def _block_runs(T: np.ndarray) -> list[tuple[int, int, int]]:
    """The diagonal blocks of the quasi upper triangular ``T`` as maximal runs
    ``(start, count, size)`` of consecutive blocks of one size (1, or 2 for a complex pair)."""
    n = T.shape[0]
    pair = np.zeros(n, dtype=bool)
    pair[:-1] = np.diag(T, -1) != 0.0
    runs: list[tuple[int, int, int]] = []
    i = 0
    while i < n:
        z = 2 if pair[i] else 1
        if runs and runs[-1][2] == z:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1, z)
        else:
            runs.append((i, 1, z))
        i += z
    return runs


def _complex_first(re: float, im: float) -> bool:
    return im != 0.0


class _SchurForm:
    """The real Schur form ``F = U T U^T`` of a square matrix (``T`` quasi upper triangular,
    ``U`` orthogonal), its diagonal blocks (``runs``, see :func:`_block_runs`, and ``blocks``,
    each ``(start, size)``), the column groups of the Schur solve of :class:`_Stein` and its
    spectral radius (from ``T``'s diagonal blocks)."""

    def __init__(self, T: np.ndarray, U: np.ndarray, groups: list[slice] | None = None):
        self.T, self.U = T, U
        self.runs = _block_runs(T)
        self.blocks = [(r0 + z * i, z) for r0, count, z in self.runs for i in range(count)]
        self.groups = _index_groups(T, _SCHUR_GROUP) if groups is None else groups
        self._transposed = None

    @classmethod
    def of(cls, F: np.ndarray) -> _SchurForm:
        """The Schur form with the complex pairs first (two runs of blocks: the column solves
        of :func:`_schur_triangular` scale each run with one batched product); where that
        reordering fails (eigenvalues too close to swap), the form as it comes."""
        try:
            T, U, _ = scipy.linalg.schur(F, output="real", sort=_complex_first)
        except np.linalg.LinAlgError:
            T, U = scipy.linalg.schur(F, output="real")
        return cls(T, U)

    @property
    def radius(self) -> float:
        """Largest eigenvalue modulus: ``|T_ii|`` of a 1x1 block, ``sqrt(det)`` of a 2x2 one
        (a complex pair)."""
        T = self.T
        if not T.size:
            return 0.0
        moduli = np.abs(np.diag(T))
        pair = np.flatnonzero(np.diag(T, -1))
        if pair.size:
            det = T[pair, pair] * T[pair + 1, pair + 1] - T[pair, pair + 1] * T[pair + 1, pair]
            moduli[pair] = moduli[pair + 1] = np.sqrt(np.abs(det))
        return float(np.max(moduli))

    def transposed(self) -> _SchurForm:
        """The Schur form of ``F^T`` from this one, with the indices reversed:
        ``F^T = (U P) (P T^T P) (U P)^T`` (``P`` the reversal; ``P T^T P`` is quasi upper
        triangular again). Built once."""
        if self._transposed is None:
            n = self.T.shape[0]
            groups = [slice(n - g.stop, n - g.start) for g in reversed(self.groups)]
            self._transposed = _SchurForm(self.T.T[::-1, ::-1].copy(),
                                          self.U[:, ::-1].copy(), groups)
            self._transposed._transposed = self
        return self._transposed


class _ColumnFactors:
    """The triangular factors of the column-block equations of one group of
    :func:`_schur_triangular`: for each diagonal block ``b`` of ``T_b`` in the group (``s``
    = 1 or 2 columns), ``M_b = I - T_a[:n, :n] kron (T_b)_bb`` (unknowns ordered row by row,
    the ``s`` columns of a row together, so ``M_b`` is block upper triangular with blocks of
    ``T_a``'s diagonal-block size times ``s``) as ``M_b = D_b U_b``: ``D_b`` its block
    diagonal, ``U_b = D_b^-1 M_b`` unit upper triangular. A solve scales by ``D_b^-1`` (one
    batched product per run of ``T_a``'s blocks) and back-substitutes with ``U_b`` (one BLAS
    ``trsm`` for every right-hand side): the Bartels-Stewart recursion over ``T_a``'s rows
    runs inside BLAS. The blocks of the group with one ``s`` are built together, for ``n``
    rows (all, or those of :func:`_solved_rows` for the symmetric equation).

    Raises
    ------
    SolverError
        A diagonal block of some ``M_b`` is singular (``1 - lam mu = 0`` for an eigenvalue
        pair).
    """

    def __init__(self, sa: _SchurForm, Tb: np.ndarray, blocks: list[tuple[int, int]], n: int,
                 radius, work: dict):
        Ta = sa.T
        self.where, self.U, self.D = {}, {}, {}
        for s in (1, 2):
            starts = [c0 for c0, size in blocks if size == s]
            if not starts:
                continue
            idx = np.add.outer(starts, np.arange(s))
            Tbb = Tb[idx[:, :, None], idx[:, None, :]]  # (blocks, s, s)
            nb, m = len(starts), n * s
            # U lives in ``work`` (one buffer per s, reused by the next group: no fresh pages
            # per group); only its upper triangle is read (unit diagonal), the rest stays unset
            buf = work.get(s)
            if buf is None or buf.size < nb * m * m:
                buf = work[s] = np.empty(nb * m * m)
            U = buf[:nb * m * m].reshape(nb, m, m)
            D = []
            for r0, count, z in sa.runs:
                if r0 >= n:
                    break
                count = min(count, (n - r0) // z)
                c = z * s
                rows = r0 + z * np.arange(count)
                ia = np.add.outer(rows, np.arange(z))
                Taa = Ta[ia[:, :, None], ia[:, None, :]]  # (count, z, z)
                K = (Taa[None, :, :, None, :, None]
                     * Tbb[:, None, None, :, None, :]).reshape(nb, count, c, c)
                try:
                    Dinv = np.linalg.inv(np.eye(c) - K)  # per column block and row block
                except np.linalg.LinAlgError:
                    raise _unstable("failed", radius) from None
                IK = np.zeros((nb, 1, z, s, z, s))
                for i in range(z):
                    IK[:, 0, i, :, i, :] = -Tbb
                G = Dinv @ IK.reshape(nb, 1, c, c)  # -D^-1 (I_z kron Tbb)
                # U's block rows: G (T_a[rows, :n] kron I_s), the identity on the diagonal
                block = U[:, r0 * s:(r0 + count * z) * s].reshape(nb, count, c, n, s)
                np.matmul(Ta[r0:r0 + count * z, :n].reshape(count, z, n).transpose(0, 2, 1)[
                    None, :, None], G.reshape(nb, count, c, z, s), out=block)
                d = np.add.outer(s * rows, np.arange(c))
                U[:, d[:, :, None], d[:, None, :]] = np.eye(c)
                D.append((r0 * s, count, c, Dinv))
            for i, c0 in enumerate(starts):
                self.where[c0] = (s, i)
            self.U[s], self.D[s] = U, D

    def solve(self, c0: int, Y: np.ndarray) -> np.ndarray:
        """``M_b^-1 Y`` for the block at column ``c0`` (``Y`` Fortran ordered, ``(n s, k)``,
        overwritten)."""
        s, i = self.where[c0]
        k = Y.shape[1]
        for a, count, c, Dinv in self.D[s]:
            b = a + count * c
            Y[a:b] = (Dinv[i] @ Y[a:b].reshape(count, c, k)).reshape(b - a, k)
        # U^T is Fortran ordered and lower triangular: trsm with its transpose solves U X = Y
        return scipy.linalg.blas.dtrsm(1.0, self.U[s][i].T, Y, lower=1, trans_a=1, diag=1,
                                       overwrite_b=1)


def _solved_rows(groups: list[slice], jj: int) -> int:
    """The rows that column group ``jj`` of the symmetric equation solves: up to the end of
    the next group (see :func:`_schur_triangular`)."""
    return groups[min(jj + 1, len(groups) - 1)].stop


def _schur_triangular(sa: _SchurForm, sb: _SchurForm, factors, R: np.ndarray,
                      symmetric: bool) -> np.ndarray:
    """``Z = T_a Z T_b^T + R`` for quasi upper triangular ``T_a`` (``p x p``) and ``T_b``
    (``q x q``), for a stack of right-hand sides held as ``R[j, r, i]`` (column ``j``,
    right-hand side ``r``, row ``i``; ``Z`` likewise).

    Bartels-Stewart by column blocks (Kitagawa's column recursion for the discrete
    equation): the diagonal blocks ``b`` of ``T_b`` from the last (one column, or two for a
    complex pair), each with ``Z_b - T_a Z_b (T_b)_bb^T = R_b + T_a U_b``, ``U_b = sum_{c > b}
    Z_c (T_b)_bc^T``, whose Kronecker matrix is block upper triangular: solved for all rows
    and right-hand sides at once by its factors (``factors(jj)``, a :class:`_ColumnFactors`
    of column group ``jj``). The part of ``U_b`` from the finished column groups is one
    product per group; every product acts on the whole stack.

    ``symmetric`` (``T_a`` is ``T_b``, ``R`` symmetric): a column group solves only its rows
    up to the end of the next group (the blocks on and above the diagonal and one group
    below); the rows further down are the transposes of finished entries and enter the
    right-hand side, and the solved entries below the diagonal are averaged with their
    transposes. (Taking the transposes for every row below the group's own, the fewest
    unknowns, made the rotor's two-step Hessian with forced groups of 3 five times less
    accurate, 1.4e-12 against 2.9e-13: the errors of transposed entries enter the column
    equations through the couplings of a strongly non-normal ``T_a``, entries of 40 against
    eigenvalues below 1, which the solved rows of the next group avoid.)
    """
    q, k, p = R.shape
    Ta, Tb = sa.T, sb.T
    TaT = Ta.T
    Z = np.empty_like(R)
    Zf = Z.reshape(q, k * p)
    blocks = sb.blocks
    bi = len(blocks) - 1
    for jj in range(len(sb.groups) - 1, -1, -1):
        J = sb.groups[jj]
        end = J.stop
        top = _solved_rows(sb.groups, jj) if symmetric else q
        if symmetric and top < q:
            Z[J, :, top:] = Z[top:, :, J].transpose(2, 1, 0)
        S = Tb[J, end:] @ Zf[end:] if end < q else None  # sum over the finished groups
        group = factors(jj)
        while bi >= 0 and blocks[bi][0] >= J.start:
            c0, s = blocks[bi]
            c1 = c0 + s
            if c1 < end:
                U = Tb[c0:c1, c1:end] @ Zf[c1:end]
                if S is not None:
                    U += S[c0 - J.start:c1 - J.start]
            elif S is not None:
                U = S[c0 - J.start:c1 - J.start].copy()
            else:
                U = np.zeros((s, k * p))
            n = top if symmetric else p
            if symmetric:
                if n < p:  # the known rows of Z_b enter with T_a's rows above them
                    V = U.reshape(s, k, p)
                    V[:, :, n:] += (Tb[c0:c1, c0:c1] @ Z[c0:c1, :, n:].reshape(s, -1)).reshape(
                        s, k, p - n)
                H = R[c0:c1, :, :n] + (U.reshape(s * k, p) @ TaT[:, :n]).reshape(s, k, n)
            else:
                H = R[c0:c1] + (U.reshape(s * k, p) @ TaT).reshape(s, k, p)
            # the column-block equation's unknowns row by row, the s columns of a row together
            Y = np.ascontiguousarray(H.transpose(1, 2, 0)).reshape(k, n * s).T
            Z[c0:c1, :, :n] = group.solve(c0, Y).T.reshape(k, n, s).transpose(2, 0, 1)
            bi -= 1
        if symmetric:
            d = 0.5 * (Z[J, :, J.start:top] + Z[J.start:top, :, J].transpose(2, 1, 0))
            Z[J, :, J.start:top] = d
            Z[J.start:top, :, J] = d.transpose(2, 1, 0)
    return Z


class DiscreteLyapunov:
    """Solves ``F X F^T - X + Q = 0`` (and, with ``transpose=True``, ``F^T X F - X + Q = 0``)
    for many right-hand sides with one stable ``F``.

    Method: Smith's doubling iteration ``X <- X + A X A^T``, ``A <- A^2`` (from ``X = Q``,
    ``A = F``), which sums ``X = sum_k F^k Q F^kT`` in ``log2`` of the number of frames the
    slowest mode needs to decay (18 iterations for the rotor at 35 Hz, rho = 0.9997). The
    powers ``F^(2^j)`` are computed once and kept (their transposes serve the transposed
    equation), so further right-hand sides cost only the sums.

    The doubling sum is used instead of ``scipy.linalg.solve_discrete_lyapunov`` (and instead
    of a Schur form of its bilinear transform ``(F + I)^-1 (F - I)``) because the bilinear
    transform loses accuracy when rho is close to 1: on the two-mass drive at 1200 Hz
    (two-step, rho ~ 0.9996) it leaves a residual of 1e-3 and an error of 1.6e-5 in J (J is a
    small difference of large covariances there), against < 1e-9 for the doubling sum
    (checked against brute-force simulation and residuals in the tests).

    Examples
    --------
    >>> import numpy as np
    >>> lyap = DiscreteLyapunov(np.array([[0.5]]))
    >>> float(lyap.solve(np.array([[3.0]]))[0, 0])
    4.0
    """

    def __init__(self, F: np.ndarray):
        self.F = np.array(F, dtype=float)
        self.order = self.F.shape[0] if self.F.ndim else 0
        self._powers = [self.F]
        self._stein = None
        self._schur = None

    def schur(self) -> _SchurForm:
        """``F``'s real Schur form (for the Schur solves of :class:`_Stein`), computed once."""
        if self._schur is None:
            self._schur = _SchurForm.of(self.F)
        return self._schur

    def stein(self) -> _Stein:
        """``X = F X F^T + R`` as a :class:`_Stein` (direct when small), built once."""
        if self._stein is None:
            self._stein = _Stein(self, self, self.radius)
        return self._stein

    def _power(self, j: int, transpose: bool) -> np.ndarray:
        while len(self._powers) <= j:
            A = self._powers[-1]
            self._powers.append(A @ A)
        # (F^T)^(2^j) = (F^(2^j))^T: one set of powers serves both equations
        return self._powers[j].T if transpose else self._powers[j]

    def power(self, transpose: bool = False):
        """``j -> F^(2^j)`` (or its transpose), computed once per ``j``."""
        return lambda j: self._power(j, transpose)

    def radius(self) -> float:
        return spectral_radius(self.F)

    @_kernel
    def solve(self, Q: np.ndarray, transpose: bool = False) -> np.ndarray:
        """The symmetrized solution ``X`` for right-hand side ``Q``.

        Raises
        ------
        SolverError
            The sum does not converge (``F`` not stable) or is not finite.
        """
        pw = self.power(transpose)
        X = _doubling_sum(pw, pw, Q, self.radius)
        return 0.5 * (X + X.T) if X.size else X

    @_kernel
    def solve_many(self, Qs, transpose: bool = False) -> np.ndarray:
        """:meth:`solve` for a stack of right-hand sides ``Qs`` (shape ``(k, N, N)``), summed
        together: the same iteration per right-hand side (each stops when its own sum no
        longer changes), with one batched product per step for all of them.

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        pw = self.power(transpose)
        X = _doubling_sum(pw, pw, Qs, self.radius)
        return 0.5 * (X + np.swapaxes(X, 1, 2)) if X.size else X


class _Stein:
    """``Y = A Y B^T + R`` (``transpose``: ``Y = A^T Y B + R``) for one pair of square blocks,
    ``A`` and ``B`` the matrices of the :class:`DiscreteLyapunov` objects ``a`` and ``b``.

    Three methods, by size:

    - At most :data:`KRONECKER_MAX_UNKNOWNS` unknowns: directly. Row-major
      ``vec(A Y B^T) = (A kron B) vec(Y)``, so ``(I - A kron B) vec(Y) = vec(R)`` with one LU
      factorization (the transposed equation is the transposed system, the same factors).
    - A stack of right-hand sides of a larger equation (at least :data:`SCHUR_MIN_RHS`):
      Bartels-Stewart on the real Schur forms ``A = U_a T_a U_a^T``, ``B = U_b T_b U_b^T``
      (each computed once by its :class:`DiscreteLyapunov`, so ``E``'s once per problem):
      ``Z = U_a^T Y U_b`` solves ``Z = T_a Z T_b^T + U_a^T R U_b``, which
      :func:`_schur_triangular` solves column block by column block, each by a triangular
      factorization of its Kronecker matrix (:class:`_ColumnFactors`, built per column group
      when the recursion reaches it); the transposed equation is the same with the Schur
      forms of ``A^T`` and ``B^T``. :meth:`solve_triangular` takes a stack already in Schur
      coordinates. Real arithmetic throughout (the 2x2 blocks of complex pairs stay inside
      the small diagonal blocks of those factorizations), no bilinear transform.
    - Otherwise the doubling sum with ``a``'s and ``b``'s powers.

    The direct and Schur solves need ``rho(A) rho(B) < 1`` (the caller's stability check);
    the Schur solve also tests it, from the Schur forms. Accuracy: the computed Schur forms
    are exact for matrices within a few ``eps`` of ``A`` and ``B``, so a Schur solution
    carries an error of about ``eps / (1 - rho(A) rho(B))`` relative (1e-12 at
    ``1 - rho = 1e-4``, against a few 1e-13 for the doubling sum, whose positive terms add
    up with little rounding: measured in the tests against 40-digit sums); the stacks it
    serves are the exact Hessian's, whose use (a Newton step) needs far less. Single
    right-hand sides (P and L, which the accuracy guard checks) stay doubling sums.
    """

    def __init__(self, a: DiscreteLyapunov, b: DiscreteLyapunov, radius):
        self.a, self.b, self.radius = a, b, radius
        self.shape = (a.F.shape[0], b.F.shape[0])
        p, q = self.shape
        self.order = max(p, q)
        self.lu = None
        self._work = {False: {}, True: {}}
        if 0 < p * q <= KRONECKER_MAX_UNKNOWNS:
            kron = (a.F[:, None, :, None] * b.F[None, :, None, :]).reshape(p * q, p * q)
            lu, piv, info = scipy.linalg.lapack.dgetrf(np.eye(p * q) - kron)
            if info != 0:  # a singular system: 1 - lam mu = 0, not stable
                raise _unstable("failed", radius)
            self.lu = (lu, piv)

    @_kernel
    def solve(self, R: np.ndarray, transpose: bool = False,
              symmetric: bool = False) -> np.ndarray:
        """``Y`` for ``R`` (one right-hand side, 2-D, or a stack, 3-D).

        ``symmetric`` says that ``R`` is symmetric (so is ``Y`` when ``a`` is ``b``; ignored
        otherwise): the Schur solve then solves only the blocks on and above the diagonal.

        Raises
        ------
        SolverError
            The solution is not finite, a Schur solve's ``rho(A) rho(B)`` is not below 1 or a
            leaf system is singular (or, by doubling, the sum does not converge).
        """
        R = np.asarray(R, dtype=float)
        if self.lu is not None:
            return self._kronecker_solve(R, transpose)
        if R.size and (R.shape[0] if R.ndim == 3 else 1) >= SCHUR_MIN_RHS:
            Y = self._schur_solve(R if R.ndim == 3 else R[None], transpose,
                                  symmetric and self.a is self.b)
            return Y if R.ndim == 3 else Y[0]
        return _doubling_sum(self.a.power(transpose), self.b.power(transpose), R,
                             self.radius)

    def _kronecker_solve(self, R: np.ndarray, transpose: bool) -> np.ndarray:
        p, q = self.shape
        stack = R.ndim == 3
        rhs = R.reshape(-1, p * q).T
        Y, _ = scipy.linalg.lapack.dgetrs(*self.lu, rhs, trans=1 if transpose else 0)
        if not np.isfinite(Y.sum()):  # a NaN or inf entry (or entries near overflow)
            raise _unstable("diverged", self.radius)
        Y = Y.T.reshape(-1, p, q)
        return Y if stack else Y[0]

    def schur_forms(self, transpose: bool = False) -> tuple[_SchurForm, _SchurForm]:
        """The Schur forms of ``A`` and ``B`` (``transpose``: of ``A^T`` and ``B^T``), checked
        for ``rho(A) rho(B) < 1``.

        Raises
        ------
        SolverError
            A matrix has no Schur form (not finite, or QR not converged) or
            ``rho(A) rho(B)`` is not below 1.
        """
        try:
            sa, sb = self.a.schur(), self.b.schur()
        except (ValueError, np.linalg.LinAlgError) as exc:  # not finite, or QR not converged
            raise SolverError(f"discrete Lyapunov solve failed: no Schur form ({exc})") from exc
        if transpose:  # Y = A^T Y B + R is the plain equation of A^T and B^T
            sa, sb = sa.transposed(), sb.transposed()
        if not is_stable(sa.radius * sb.radius):
            raise _unstable("failed", self.radius)
        return sa, sb

    @_kernel
    def solve_triangular(self, R: np.ndarray, transpose: bool = False,
                         symmetric: bool = False) -> np.ndarray:
        """``Z = T_a Z T_b^T + R`` (``transpose``: with the Schur forms of ``A^T`` and
        ``B^T``) for a stack ``R`` given in Schur coordinates and held as ``R[j, r, i]``
        (column, right-hand side, row: see :func:`_schur_triangular`); ``Z`` likewise.

        Raises
        ------
        SolverError
            As :meth:`schur_forms`, or a diagonal block of a column-block equation is
            singular, or ``Z`` is not finite.
        """
        sa, sb = self.schur_forms(transpose)
        Z = _schur_triangular(sa, sb, self._column_factors(sa, sb, transpose, symmetric),
                              np.ascontiguousarray(R, dtype=float), symmetric)
        if not np.isfinite(Z.sum()):
            raise _unstable("diverged", self.radius)
        return Z

    def _schur_solve(self, R: np.ndarray, transpose: bool, symmetric: bool) -> np.ndarray:
        sa, sb = self.schur_forms(transpose)
        # U_a^T R U_b, held as [column, right-hand side, row] (see _schur_triangular)
        Rs = np.ascontiguousarray((sa.U.T @ R @ sb.U).transpose(2, 0, 1))
        Z = _schur_triangular(sa, sb, self._column_factors(sa, sb, transpose, symmetric), Rs,
                              symmetric)
        Y = sa.U @ np.ascontiguousarray(Z.transpose(1, 2, 0)) @ sb.U.T
        if not np.isfinite(Y.sum()):
            raise _unstable("diverged", self.radius)
        return Y

    def _column_factors(self, sa: _SchurForm, sb: _SchurForm, transpose: bool,
                        symmetric: bool):
        """``jj -> `` the :class:`_ColumnFactors` of column group ``jj`` of ``sb`` (the rows of
        :func:`_solved_rows` when ``symmetric``), built when the recursion reaches the group,
        in workspace kept for the next group and the next solve."""
        work = self._work[transpose]

        def factors(jj: int) -> _ColumnFactors:
            J = sb.groups[jj]
            blocks = [(c0, z) for c0, z in sb.blocks if J.start <= c0 < J.stop]
            return _ColumnFactors(sa, sb.T, blocks,
                                  _solved_rows(sb.groups, jj) if symmetric else sa.T.shape[0],
                                  self.radius, work)

        return factors


def _as_slice(idx: np.ndarray) -> slice | None:
    """``idx`` as a basic slice when it is a contiguous ascending range, else ``None``."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return None


def _block_index(rows: np.ndarray, cols: np.ndarray) -> tuple:
    """``(..., rows, cols)`` for indexing one block of a matrix or a stack of them: basic
    slices (a view, no copy) where both index sets are contiguous, else ``np.ix_``."""
    r, c = _as_slice(rows), _as_slice(cols)
    if r is not None and c is not None:
        return (Ellipsis, r, c)
    return (Ellipsis,) + np.ix_(rows, cols)


@functools.lru_cache(maxsize=64)
def _split_index(top: bytes, bottom: bytes) -> dict:
    """The four block indices of :class:`TriangularLyapunov` for the index sets ``top`` and
    ``bottom`` (their int64 bytes), built once per split: every ``Phi_bar`` of a problem has
    the same."""
    t, b = np.frombuffer(top, dtype=np.int64), np.frombuffer(bottom, dtype=np.int64)
    return {"tt": _block_index(t, t), "tb": _block_index(t, b),
            "bt": _block_index(b, t), "bb": _block_index(b, b)}


class TriangularLyapunov:
    """The Lyapunov equations of a block upper triangular ``F = [[S, C], [0, E]]`` (rows and
    columns ``top``, then ``bottom``; ``F[bottom, top] = 0``) solved block by block, with
    ``E``'s solver (a :class:`DiscreteLyapunov`: its powers, or its direct factorization)
    shared by every ``F`` with that block.

    ``Phi_bar`` has this form: the simulator block ``S`` depends on the coefficients, the
    exactly discretized rest ``E`` does not. ``F X F^T - X + Q = 0`` splits into
    ``E X_bb E^T - X_bb + Q_bb = 0`` (solved once per problem when ``Q`` is fixed, passed as
    ``bottom``), the Sylvester equation ``S X_tb E^T - X_tb + (Q_tb + C X_bb E^T) = 0`` and
    ``S X_tt S^T - X_tt + (Q_tt + S X_tb C^T + C X_bt S^T + C X_bb C^T) = 0``; the transposed
    equation ``F^T L F - L + M = 0`` into ``L_tt`` (with ``S`` only), then ``L_tb``, then
    ``L_bb`` (with ``E``). A block equation of at most :data:`KRONECKER_MAX_UNKNOWNS`
    unknowns is solved directly (the LU of its Kronecker matrix, once per ``F``, serves every
    right-hand side and both equations); a larger one is, for a stack of at least
    :data:`SCHUR_MIN_RHS` right-hand sides (the exact Hessian's), solved by the Schur forms of
    ``S`` (once per ``F``) and ``E`` (once per problem, through ``lower``), else a doubling
    sum, the Sylvester one converging at the rate ``rho(S) rho(E)``, so the slow exact modes
    (rho(E) near 1) cost their iterations only in the once-per-problem ``E`` solves and in
    ``L_bb`` (see :class:`_Stein`). Where a stack goes by the Schur forms
    (:meth:`stack_by_schur`), :meth:`solve_many_schur` takes and returns it in their
    coordinates, for a caller that keeps its data there (the exact Hessian).
    """

    def __init__(self, F: np.ndarray, top: np.ndarray, bottom: np.ndarray,
                 lower: DiscreteLyapunov):
        self.F = np.asarray(F, dtype=float)
        self.order = self.F.shape[0]
        self.top = np.asarray(top, dtype=np.int64)
        self.bottom = np.asarray(bottom, dtype=np.int64)
        self._ix = _split_index(self.top.tobytes(), self.bottom.tobytes())
        self.S = self.F[self._ix["tt"]]
        self.C = self.F[self._ix["tb"]]
        self.upper = DiscreteLyapunov(self.S)
        self.lower = lower
        self._tt = _Stein(self.upper, self.upper, self.radius)
        self._tb = _Stein(self.upper, lower, self.radius)
        self._c_schur = None

    def radius(self) -> float:
        return spectral_radius(self.F)

    def _assemble(self, Xtt, Xtb, Xbb, k=None) -> np.ndarray:
        N = self.F.shape[0]
        X = np.zeros((N, N) if k is None else (k, N, N))
        ix = self._ix
        X[ix["tt"]] = Xtt
        X[ix["tb"]] = Xtb
        X[ix["bt"]] = np.swapaxes(Xtb, -1, -2)
        if Xbb is not None:
            X[ix["bb"]] = Xbb
        return X

    @_kernel
    def solve(self, Q: np.ndarray, transpose: bool = False,
              bottom: np.ndarray | None = None) -> np.ndarray:
        """The symmetrized solution of ``F X F^T - X + Q = 0`` (``transpose``: of
        ``F^T X F - X + Q = 0``); ``bottom`` is ``X``'s bottom block when known (the
        non-transposed equation: it depends on ``E`` and ``Q`` only).

        Raises
        ------
        SolverError
            A sum does not converge (``F`` not stable) or is not finite.
        """
        Q = np.asarray(Q, dtype=float)
        Qtt, Qtb, Qbb = Q[self._ix["tt"]], Q[self._ix["tb"]], Q[self._ix["bb"]]
        S, C, E = self.S, self.C, self.lower.F
        if not transpose:
            Xbb = self.lower.solve(Qbb) if bottom is None else bottom
            Xtb = self._tb.solve(Qtb + C @ Xbb @ E.T)
            cross = S @ Xtb @ C.T
            Xtt = self._tt.solve(Qtt + cross + cross.T + C @ Xbb @ C.T, symmetric=True)
        else:
            Xtt = self._tt.solve(Qtt, transpose=True, symmetric=True)
            Xtb = self._tb.solve(Qtb + S.T @ Xtt @ C, transpose=True)
            cross = C.T @ Xtb @ E
            Xbb = self.lower.stein().solve(Qbb + C.T @ Xtt @ C + cross + cross.T,
                                           transpose=True, symmetric=True)
        Xtt = 0.5 * (Xtt + Xtt.T)
        Xbb = 0.5 * (Xbb + Xbb.T)
        return self._assemble(Xtt, Xtb, Xbb)

    @_kernel
    def solve_many(self, Qs) -> np.ndarray:
        """:meth:`solve` (not transposed) for a stack of right-hand sides whose bottom blocks
        are zero (the exact Hessian's: ``dPhi_bar/dbeta`` has simulator rows only); the bottom
        blocks of the solutions are then zero.

        Raises
        ------
        SolverError
            A sum does not converge or is not finite.
        """
        Qs = np.asarray(Qs, dtype=float)
        if Qs.size == 0:
            return Qs
        Xtb = self._tb.solve(Qs[self._ix["tb"]])
        cross = self.S @ Xtb @ self.C.T
        Xtt = self._tt.solve(Qs[self._ix["tt"]] + cross + np.swapaxes(cross, 1, 2),
                            symmetric=True)
        Xtt = 0.5 * (Xtt + np.swapaxes(Xtt, 1, 2))
        return self._assemble(Xtt, Xtb, None, k=Qs.shape[0])

    def stack_by_schur(self, k: int) -> bool:
        """Whether :meth:`solve_many` solves a stack of ``k`` right-hand sides by the Schur
        forms of ``S`` and ``E`` (both block equations above
        :data:`KRONECKER_MAX_UNKNOWNS` unknowns, ``k`` at least :data:`SCHUR_MIN_RHS`):
        then :meth:`solve_many_schur` solves it in their coordinates."""
        return (k >= SCHUR_MIN_RHS and self.top.size > 0 and self.bottom.size > 0
                and self._tt.lu is None and self._tb.lu is None)

    @_kernel
    def schur_forms(self) -> tuple[_SchurForm, _SchurForm]:
        """The real Schur forms ``S = U_a T_a U_a^T`` (once per ``F``) and
        ``E = U_b T_b U_b^T`` (once per problem), each with its ``T`` and ``U``.

        Raises
        ------
        SolverError
            A block has no Schur form, or ``rho(S) rho(E)`` is not below 1.
        """
        return self._tb.schur_forms()

    @_kernel
    def solve_many_schur(self, Rtt: np.ndarray,
                         Rtb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`solve_many` in the coordinates of :meth:`schur_forms`: for the blocks
        ``Rtt = U_a^T Q_tt U_a`` (symmetric) and ``Rtb = U_a^T Q_tb U_b`` of a stack whose
        bottom blocks are zero, the blocks ``Z_tt = U_a^T X_tt U_a`` and
        ``Z_tb = U_a^T X_tb U_b`` of its solutions (``X_bb = 0``).

        In these coordinates the block equations are triangular: ``Z_tb = T_a Z_tb T_b^T +
        Rtb``, then ``Z_tt = T_a Z_tt T_a^T + Rtt + T_a Z_tb C~^T + C~ Z_tb^T T_a^T`` with
        ``C~ = U_a^T C U_b`` (computed once per ``F``), each solved by
        :func:`_schur_triangular`. A caller that holds its data as vectors transforms those
        (``U^T v``) and forms the stacks by outer products, instead of ``U^T Q U`` and back
        for every right-hand side; it never needs ``X`` itself.

        Stacks have shape ``(k, p, p)`` and ``(k, p, q)`` (``p``, ``q`` the sizes of ``S``
        and ``E``). The recursion holds them as ``[column, right-hand side, row]``: a stack
        passed as the view ``R.transpose(1, 2, 0)`` of such an array is read without a copy,
        and ``Z_tt``, ``Z_tb`` are returned as such views (``Z_tt`` symmetric to the last
        bit).

        Raises
        ------
        SolverError
            As :meth:`schur_forms`, or a leaf system is singular, or a solution is not finite.
        """
        if not self.stack_by_schur(Rtt.shape[0]):
            raise SolverError(f"a stack of {Rtt.shape[0]} right-hand sides of blocks "
                              f"{self.top.size} and {self.bottom.size} is not solved by Schur "
                              "forms (see stack_by_schur)")
        Ztb = self._tb.solve_triangular(Rtb.transpose(2, 0, 1))
        q, k, p = Ztb.shape
        sa, _ = self.schur_forms()
        if self._c_schur is None:
            self._c_schur = sa.U.T @ self.C @ self.lower.schur().U
        # T_a Z_tb C~^T as [column, right-hand side, row]: T_a on the rows, then C~ on the
        # columns (q p^2 + q p^2 products per right-hand side; C~ first would take q p^2 + p^3)
        TZ = Ztb.reshape(q * k, p) @ sa.T.T
        cross = (self._c_schur @ TZ.reshape(q, k * p)).reshape(p, k, p)
        H = Rtt.transpose(2, 0, 1) + cross
        H += cross.transpose(2, 1, 0)
        Ztt = self._tt.solve_triangular(H, symmetric=True)
        return Ztt.transpose(1, 2, 0), Ztb.transpose(1, 2, 0)


def solve_dlyap(F: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Solve ``F X F^T - X + Q = 0`` (``F`` stable) and return the symmetrized X.

    One right-hand side of :class:`DiscreteLyapunov` (Smith's doubling sum; see there for the
    method and why it replaces ``scipy.linalg.solve_discrete_lyapunov``).

    Raises
    ------
    SolverError
        The sum does not converge (``F`` not stable) or is not finite.
    DimensionError
        ``F`` or ``Q`` is not square, or their sizes differ.
    ParameterValueError
        ``F`` or ``Q`` is not numeric or has non-finite entries.
    """
    F = _check_square(F, "F")
    Q = _check_square(Q, "Q")
    if F.shape != Q.shape:
        raise DimensionError(f"F has shape {F.shape} but Q has shape {Q.shape}: both must be "
                             "N x N")
    if np.iscomplexobj(F) or np.iscomplexobj(Q):
        raise ParameterValueError("F and Q must be real matrices")
    return DiscreteLyapunov(F).solve(Q)
