"""The interface of a formula family: what a family of open integration formulas gives the
design problem, the nonlinear simulation, the code generator and the stable start.

A family is one object (a :class:`FormulaFamily` subclass instance) in one module; the
registry :data:`optdisc.families.registry.FAMILIES` lists the built-in ones. Everything that depends
on the formula goes through it:

========================  ============================================================
coefficients              :meth:`~FormulaFamily.parameter_names`,
                          :meth:`~FormulaFamily.check_parameters`, the step weights
                          :meth:`~FormulaFamily.coefficients`
classical members         :attr:`~FormulaFamily.members` (:class:`Formula`)
augmented layout          :meth:`~FormulaFamily.layout` (``lags`` previous frames kept)
linear model              :meth:`~FormulaFamily.matrices`: its block of ``Phi``, ``Pi``,
                          ``N`` with ``Phi_bar(beta) = Phi + Pi diag(beta) N``
nonlinear frame           :meth:`~FormulaFamily.frame_function` (``simulate`` steps it,
                          ``generate_c`` compiles it by CasADi's code generator)
start-point candidates    :meth:`~FormulaFamily.start_candidates`,
                          :meth:`~FormulaFamily.scalar_candidates`
========================  ============================================================

``Phi_bar`` is affine in the family's free parameters: each parameter ``p`` scales one row
``N[p]`` added to the row of ``Phi_bar`` that column ``p`` of ``Pi`` selects (``Pi`` has one
unit entry per column). A constraint on the coefficients (consistency, an order condition)
is written into ``Phi`` and ``N`` by the family, as the two-step family does with
``beta_{k-1} = 1 - beta_k``.

The update rule is written once, in :meth:`~FormulaFamily.frame_function`. The linear
matrices are the frame function on the linearized plant: :func:`frame_transition` derives
them from it, and a family's :meth:`~FormulaFamily.matrices` (its structured, affine form)
must equal what :func:`frame_transition` gives at every ``beta``; the tests check that for
every registered family.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import DimensionError, ParameterValueError

__all__ = [
    "Formula",
    "FormulaFamily",
    "FrameContext",
    "FamilyMatrices",
    "Layout",
    "check_beta",
    "derivative_map",
    "memory_shift",
    "frame_inputs",
    "frame_function",
    "frame_transition",
    "FAST_MODE_STEP",
]

#: The largest ``|lambda| dt`` of an unmodelled decaying mode on which a formula of the
#: coefficient range (:meth:`FormulaFamily.coefficient_range`) stays stable: a time constant
#: of three frames. The range excludes formulas that weigh the derivative history so strongly
#: that such a mode, absent from the model (which is all J sees), would make the simulator
#: diverge; the plant's own modes, which may be faster, J and the design margin account for.
FAST_MODE_STEP = 1.0 / 3.0


def check_beta(beta, n: int, names=None) -> np.ndarray:
    """Return ``beta`` as a float vector of length ``n`` (a scalar is broadcast); booleans and
    complex numbers are refused."""
    kinds = ({beta.dtype.kind} if isinstance(beta, np.ndarray)
             else {np.asarray(v).dtype.kind for v in np.asarray(beta, dtype=object).ravel()})
    try:
        arr = np.asarray(beta, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if kinds & {"b", "c"}:
        what = "booleans" if "b" in kinds else "complex numbers"
        raise ParameterValueError(f"beta must be real numbers, not {what}: got {beta!r}")
    if arr is None:
        raise ParameterValueError(f"beta must be real numbers, got {beta!r}")
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim != 1:
        raise DimensionError(f"beta must be a vector, got an array of shape {arr.shape}")
    if arr.size != n:
        label = f" ({', '.join(names)})" if names is not None else ""
        raise DimensionError(f"beta has {arr.size} entries, expected one per state: {n}{label}")
    if not np.all(np.isfinite(arr)):
        raise ParameterValueError(f"beta is not finite: {arr.tolist()}")
    return arr


def frame_inputs(n: int, n_prev: int, n_params: int) -> tuple:
    """The CasADi inputs of a frame function: ``x`` (n), ``xdot`` (n), ``xdot_prev``
    (``n_prev``), ``beta`` (``n_params``) and ``dt``."""
    return (ca.SX.sym("x", n), ca.SX.sym("xdot", n), ca.SX.sym("xdot_prev", n_prev),
            ca.SX.sym("beta", n_params), ca.SX.sym("dt"))


def frame_function(name: str, inputs, x_next) -> ca.Function:
    """The ``Function`` of :meth:`FormulaFamily.frame_function` from :func:`frame_inputs` and
    the update expression."""
    return ca.Function(name, list(inputs), [x_next], ["x", "xdot", "xdot_prev", "beta", "dt"],
                       ["x_next"])


@dataclass(frozen=True)
class Formula:
    """A named classical member of a family: the same coefficient ``beta`` on every state.

    ``family`` is the name of the family it belongs to (``"one-step"``, ``"two-step"``);
    ``steps`` that family's number of steps.
    """

    name: str
    steps: int
    beta: float
    description: str
    family: str = ""

    def beta_vector(self, n: int) -> np.ndarray:
        """The coefficient vector for ``n`` states."""
        return np.full(n, float(self.beta))


@dataclass(frozen=True)
class Layout:
    """Index ranges of the blocks of the augmented state ``x_bar``.

    ``[x_hat_k | x_hat memory | x_f | input memory | x | x_u]``: the simulator state, the
    simulator states of the ``lags`` previous frames (``xhat_prev``: ``x_hat_{k-1}`` first),
    the prefilter, the previous frames' values of the continuous states the sampled input
    reads (``hist``: ``x_f,k-1`` behind a strictly proper prefilter, as in Eq. 55), the
    plant and the input model. One-step: no memory; two-step: one frame.
    """

    xhat: np.ndarray
    xhat_prev: np.ndarray
    f: np.ndarray
    hist: np.ndarray
    p: np.ndarray
    u: np.ndarray
    size: int

    @property
    def simulator(self) -> np.ndarray:
        """Indices of the simulator's own states ``x_hat`` and its memory: the beta-dependent
        diagonal block of the block upper triangular ``Phi_bar``."""
        return np.concatenate([self.xhat, self.xhat_prev])

    @property
    def eta(self) -> np.ndarray:
        """Indices of the continuous state ``eta = [x_f, x, x_u]`` (Eq. 18) in ``x_bar``."""
        return np.concatenate([self.f, self.p, self.u])

    def block_names(self, state_names, m) -> list[str]:
        """A label per augmented state, for reports."""
        n = len(state_names)
        names = [""] * self.size
        for i, k in enumerate(self.xhat):
            names[k] = f"xhat[{state_names[i]}]"
        for i, k in enumerate(self.xhat_prev):
            lag = "" if i < n else f"{i // n + 1}"
            names[k] = f"xhat_prev{lag}[{state_names[i % n]}]"
        for i, k in enumerate(self.f):
            names[k] = f"xf[{i}]"
        for i, k in enumerate(self.hist):
            names[k] = f"hist[{i}]"
        for i, k in enumerate(self.p):
            names[k] = f"x[{state_names[i]}]"
        for i, k in enumerate(self.u):
            names[k] = f"xu[{i}]"
        return names


def _rng(start, size):
    return np.arange(start, start + size, dtype=int)


@dataclass(frozen=True)
class FrameContext:
    """What a family's :meth:`~FormulaFamily.matrices` may read.

    ``A, B`` are the plant's linearization (the simulator computes ``x_hat' = A x_hat + B
    u_f``), ``dt`` the frame time; ``Us_eta`` maps ``eta`` to the sampled input ``u_f``;
    ``input_reads`` are the ``eta`` indices (relative to ``eta``) of the states the sampled
    input reads, in the order the input memory ``layout.hist`` keeps them (per lag).
    """

    A: np.ndarray
    B: np.ndarray
    dt: float
    layout: Layout
    Us_eta: np.ndarray
    input_reads: np.ndarray

    @property
    def Us(self) -> np.ndarray:
        """The sampled input ``u_f,k`` as a map of the augmented state."""
        Us = np.zeros((self.Us_eta.shape[0], self.layout.size))
        Us[:, self.layout.eta] = self.Us_eta
        return Us


@dataclass(frozen=True)
class FamilyMatrices:
    """A family's block of the augmented discrete system.

    ``Phi`` holds the family's entries of the transition matrix (the simulator rows and the
    memory rows; zero on ``eta`` x ``eta``, where the design problem puts ``Phi_c``); ``Pi``
    (size x parameters, one unit entry per column) and ``N`` (parameters x size) give
    ``Phi_bar(beta) = Phi + Phi_c + Pi diag(beta) N``; ``S_prev`` selects ``x_hat_{k-1}``
    from the augmented state (``None`` when the family keeps no previous frame).
    """

    Phi: np.ndarray
    Pi: np.ndarray
    N: np.ndarray
    S_prev: np.ndarray | None


class FormulaFamily:
    """Base class of a family of open integration formulas with one coefficient per state.

    Subclasses set :attr:`name`, :attr:`steps`, :attr:`lags`, :attr:`description`,
    :attr:`update_text`, :attr:`members` and implement :meth:`frame_function` (the update
    rule, for simulation and generated code), :meth:`matrices` (its affine form in the
    coefficients, equal to :func:`frame_transition`) and :meth:`coefficients` (the step
    weights every design result reports; :meth:`parameters_from_coefficients` reads them
    back).
    """

    #: Registry key, the name studies use (``design.formulas``) and reports print.
    name: str = ""
    #: Derivative values one update reads (the CLI's ``--steps``).
    steps: int = 0
    #: Previous frames the augmented state keeps (x_hat and the input's states).
    lags: int = 0
    description: str = ""
    #: The update in formula form, for reports and generated code.
    update_text: str = ""
    #: Classical members, tried first by the stable start.
    members: tuple[Formula, ...] = ()
    #: Previous derivatives the nonlinear frame keeps (``xdot_prev``, newest first).
    derivative_memory: int = 1
    #: Order conditions imposed on the coefficients (0: free, 1: consistent, ...).
    order: int = 0
    #: ``"diagonal"`` (one coefficient per state and step) or ``"full"`` (n x n per step).
    structure: str = "diagonal"

    def __repr__(self) -> str:
        return f"<formula family {self.name!r}>"

    # -- coefficients ---------------------------------------------------------------------
    def parameter_names(self, state_names) -> tuple[str, ...]:
        """A name per free coefficient (here one per state: the state's name)."""
        return tuple(state_names)

    def check_parameters(self, beta, state_names) -> np.ndarray:
        """``beta`` as a float vector, one entry per coefficient (a scalar is broadcast)."""
        return check_beta(beta, len(self.parameter_names(state_names)), tuple(state_names))

    def coefficients(self, beta, n: int) -> np.ndarray:
        """The step weights of the update ``x_{k+1} = x_k + dt sum_j B_j x'_{k-j}`` at the
        parameters ``beta``: shape ``(steps, n)`` (diagonal ``B_j``, row ``j`` multiplies
        ``x'_{k-j}``) or ``(steps, n, n)`` (full)."""
        raise NotImplementedError(f"the {self.name} family does not list its step weights")

    def parameters_from_coefficients(self, B, n: int) -> np.ndarray:
        """The parameters ``beta`` whose :meth:`coefficients` are ``B`` (raises when ``B``
        is not a member of the family)."""
        raise NotImplementedError(f"the {self.name} family does not map step weights back")

    def coefficient_range(self) -> tuple[float, float] | None:
        """The coefficients (one interval for every coefficient) with which a state's formula
        stays stable on every unmodelled decaying mode ``x' = lambda x``, ``-lambda dt`` in
        ``(0, FAST_MODE_STEP]`` (the scalar test equation of the formula); ``None`` where the
        family has no such per-coefficient interval (the default: families whose
        coefficients are not one weight per state). The default design imposes it where J
        alone has no minimizer inside it (:mod:`optdisc.design.ipopt_reduced`)."""
        return None

    def nested_family(self):
        """The family with one step fewer at the same order and structure, embedded in this
        one with ``B_{s-1} = 0`` (``None`` when there is none): its optimum is a start of
        :func:`optdisc.design.search.search`."""
        return None

    def diagonal_family(self):
        """The family of the same steps and order with diagonal ``B_j`` (itself when
        diagonal)."""
        return self

    def describe(self, beta, state_names) -> dict:
        """``steps``, ``order``, ``structure``, the family's name and ``coefficients`` (a
        list of ``steps`` lists of n numbers, or of n x n row-major nested lists) at
        ``beta``, for JSON output."""
        B = self.coefficients(beta, len(state_names))
        return {"family": self.name, "steps": int(self.steps), "order": int(self.order),
                "structure": self.structure, "coefficients": np.asarray(B).tolist()}

    # -- linear model ---------------------------------------------------------------------
    def layout(self, n: int, nf: int, nu: int, n_reads: int) -> Layout:
        """The augmented layout with ``lags`` previous frames of x_hat and of the ``n_reads``
        input-read states."""
        start = 0
        xhat = _rng(start, n)
        start += n
        xhat_prev = _rng(start, n * self.lags)
        start += xhat_prev.size
        f = _rng(start, nf)
        start += nf
        hist = _rng(start, n_reads * self.lags)
        start += hist.size
        pp = _rng(start, n)
        start += n
        uu = _rng(start, nu)
        start += nu
        return Layout(xhat, xhat_prev, f, hist, pp, uu, start)

    def coefficient_matrix(self, layout: Layout, n: int) -> np.ndarray:
        """``Pi``: coefficient ``i`` acts on the row of ``x_hat_i``."""
        Pi = np.zeros((layout.size, n))
        Pi[layout.xhat, :] = np.eye(n)
        return Pi

    def matrices(self, ctx: FrameContext) -> FamilyMatrices:  # pragma: no cover
        """The family's block of ``Phi``, ``Pi``, ``N`` (see :class:`FamilyMatrices`)."""
        raise NotImplementedError

    # -- nonlinear frame: simulation and generated code ---------------------------------
    def frame_function(self, n: int) -> ca.Function:  # pragma: no cover
        """One real-time frame as a CasADi ``Function``: inputs ``x``, ``xdot`` (derivative
        at this frame), ``xdot_prev`` (``derivative_memory`` previous derivatives stacked,
        newest first), ``beta``, ``dt``; output ``x_next``.
        :func:`optdisc.analysis.simulate.simulate`
        evaluates it and :func:`optdisc.export.codegen.generate_c` compiles it to C, so both run
        the same update; it must be linear in ``x``, ``xdot`` and ``xdot_prev`` (an open
        formula) for :meth:`matrices` to describe it."""
        raise NotImplementedError

    # -- design start ---------------------------------------------------------------------
    def start_candidates(self, n: int) -> list[tuple[str, np.ndarray]]:
        """``(name, beta)`` of the classical members: the stable start tries them first and
        starts its Nelder-Mead search from them."""
        return [(f.name, f.beta_vector(n)) for f in self.members]

    def scalar_candidates(self, n: int, grid) -> list[tuple[str, np.ndarray]]:
        """``(label, beta)`` of the scalar members ``beta = c`` on every state, ``c`` in
        ``grid``."""
        return [(f"scalar member beta = {c:g}", np.full(n, float(c))) for c in grid]


def derivative_map(ctx: FrameContext, j: int) -> np.ndarray:
    """The derivative ``j`` frames back, ``x'_{k-j} = A x_hat_{k-j} + B u_f,k-j``, as a map
    of the augmented state (``x_hat_{k-j}`` from slot ``j - 1`` of ``layout.xhat_prev``,
    ``u_f,k-j`` from slot ``j - 1`` of ``layout.hist``; ``j = 0``: the current ones)."""
    lay = ctx.layout
    n, size, r = lay.xhat.size, lay.size, ctx.input_reads.size
    S, U = np.zeros((n, size)), np.zeros((ctx.Us_eta.shape[0], size))
    if j == 0:
        S[:, lay.xhat] = np.eye(n)
        U = ctx.Us
    else:
        S[:, lay.xhat_prev[(j - 1) * n: j * n]] = np.eye(n)
        U[:, lay.hist[(j - 1) * r: j * r]] = ctx.Us_eta[:, ctx.input_reads]
    return ctx.A @ S + ctx.B @ U


def frame_transition(family: FormulaFamily, ctx: FrameContext, beta) -> np.ndarray:
    """The family's rows of ``Phi_bar(beta)`` derived from its frame function.

    On the linearized plant the derivative ``j`` frames back is ``x'_{k-j} = A x_hat_{k-j} +
    B u_f,k-j``, read from the augmented state (``x_hat_{k-j}`` in slot ``j - 1`` of
    ``layout.xhat_prev``, ``u_f,k-j`` from slot ``j - 1`` of ``layout.hist``). The frame
    function is linear in ``x``, ``xdot`` and ``xdot_prev``, so its Jacobians at ``beta``
    give the ``x_hat`` rows of ``Phi_bar``; the memory rows shift each slot one frame back.
    The result is a ``layout.size`` square matrix that is zero on the rows of ``eta`` (the
    design problem puts ``Phi_c`` there) and equals ``Phi + Pi diag(beta) N`` of
    :meth:`FormulaFamily.matrices`.

    Raises
    ------
    DimensionError
        The frame function reads more previous derivatives than the layout keeps.
    """
    lay = ctx.layout
    n, size = lay.xhat.size, lay.size
    frame = family.frame_function(n)
    args = [ca.SX.sym(frame.name_in(i), frame.sparsity_in(i)) for i in range(frame.n_in())]
    x_next = frame.call(args)[0]
    jac = ca.Function("frame_jacobians", [args[3], args[4]],
                      [ca.jacobian(x_next, a) for a in args[:3]])
    J_x, J_xdot, J_prev = (np.asarray(v.full()).reshape(n, -1)
                           for v in jac(np.asarray(beta, dtype=float), ctx.dt))

    S_xhat = np.zeros((n, size))
    S_xhat[:, lay.xhat] = np.eye(n)
    out = np.zeros((size, size))
    out[lay.xhat, :] = J_x @ S_xhat + J_xdot @ derivative_map(ctx, 0)
    for j in range(1, J_prev.shape[1] // n + 1):
        block = J_prev[:, (j - 1) * n: j * n]
        if not np.any(block):
            continue
        if j > family.lags:
            raise DimensionError(
                f"the {family.name} frame function reads x'_(k-{j}); its layout keeps "
                f"{family.lags} previous frames")
        out[lay.xhat, :] += block @ derivative_map(ctx, j)
    memory_shift(ctx, out, family.lags)
    return out


def memory_shift(ctx: FrameContext, out: np.ndarray, lags: int) -> None:
    """Write the memory rows of ``Phi_bar`` into ``out``: slot ``j`` of ``layout.xhat_prev``
    takes ``x_hat`` one frame older (slot 1 the current ``x_hat``), and slot ``j`` of
    ``layout.hist`` the input reads likewise (slot 1 from ``eta``), for ``j = 1..lags``."""
    lay = ctx.layout
    n, r = lay.xhat.size, ctx.input_reads.size
    for j in range(1, lags + 1):
        dst = lay.xhat_prev[(j - 1) * n: j * n]
        src = lay.xhat if j == 1 else lay.xhat_prev[(j - 2) * n: (j - 1) * n]
        out[np.ix_(dst, src)] = np.eye(n)
        hd = lay.hist[(j - 1) * r: j * r]
        hs = lay.eta[ctx.input_reads] if j == 1 else lay.hist[(j - 2) * r: (j - 1) * r]
        out[np.ix_(hd, hs)] = np.eye(r)
