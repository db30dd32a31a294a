"""Symbolic plant models: CasADi right-hand side and outputs, exact trim and linearization."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np

from ..errors import DimensionError, ModelError, ParameterValueError, TrimError, message_line
from .parameters import Parameter

__all__ = ["Plant", "TrimSpec", "OperatingPoint", "Linearization", "SignalInfo", "TrimSolver",
           "make_linearization"]


@dataclass(frozen=True)
class SignalInfo:
    """Unit, description and plausible range of one state, input or output of a plant.

    Optional documentation for generated code and FMUs: ``unit`` and ``description`` label the
    signal; ``min`` and ``max`` bound the values a simulator may take as physical (an FMU
    refuses a frame whose state or input leaves them). ``None`` means unbounded.
    """

    unit: str = ""
    description: str = ""
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class TrimSpec:
    """How to find an operating point.

    The trim solves ``f(x, u) = 0`` together with the extra ``equations`` for every state and
    input not listed in ``fixed``.

    Parameters
    ----------
    fixed : mapping name -> float
        States or inputs held at a given value (e.g. rates zero).
    guess : mapping name -> float
        Starting values for free variables (default 0).
    equations : mapping name -> casadi expression
        Extra residuals ``g(x, u) = 0`` in the plant's own symbols (e.g. thrust minus weight),
        needed when inputs are free.
    """

    fixed: Mapping[str, float] = field(default_factory=dict)
    guess: Mapping[str, float] = field(default_factory=dict)
    equations: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class OperatingPoint:
    """A trim point: states ``x0``, inputs ``u0``, outputs ``y0`` and the solve's residuals."""

    x0: np.ndarray
    u0: np.ndarray
    y0: np.ndarray
    residual: float
    residuals: dict[str, float]
    free: tuple[str, ...]
    iterations: int | None = None


@dataclass(frozen=True)
class Linearization:
    """Perturbation model ``dx' = A dx + B du``, ``dy = C dx + D du`` at an operating point.

    ``method`` says how the Jacobians were computed: ``"exact"`` (CasADi's automatic
    differentiation of the plant's expressions, or matrices given as they are),
    ``"directional derivatives"`` (an FMU's ``fmi2GetDirectionalDerivative``) or
    ``"central differences"`` (an FMU without directional derivatives);
    ``error_estimate`` bounds the largest absolute error of an entry of ``A, B, C, D``
    (0 for the first two, whose error is rounding only). ``displaced`` is ``None`` for the
    first two; for central differences it is ``(A, B, C, D)`` with every entry moved by its
    own error estimate, towards the lower-order difference: the fidelity measure evaluated
    there as well gives J's error from the linearization
    (:attr:`optdisc.fidelity.Fidelity.J_linearization_error`). ``origin`` names the plant in
    messages where it is more than its name (``FMU 'PATH'``; empty otherwise).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    model: str = "plant"
    method: str = "exact"
    error_estimate: float = 0.0
    displaced: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
    origin: str = ""

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of ``A``, sorted by real part then imaginary part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    @property
    def is_stable(self) -> bool:
        """True when every eigenvalue of ``A`` has a negative real part."""
        return bool(np.all(self.eigenvalues.real < 0))

    def to_statespace(self):
        """The linearization as a ``control.StateSpace`` with named signals."""
        import control

        return control.ss(
            self.A,
            self.B,
            self.C,
            self.D,
            states=list(self.state_names),
            inputs=list(self.input_names),
            outputs=list(self.output_names),
        )


def _names(given, default_prefix, size, what):
    if given is None:
        return tuple(f"{default_prefix}{i}" for i in range(size))
    if isinstance(given, str):
        given = [given]
    names = tuple(str(g) for g in given)
    if len(names) != size:
        raise DimensionError(f"{len(names)} {what} names {list(names)} for {size} {what}s")
    if len(set(names)) != len(names):
        raise ModelError(f"{what} names are not unique: {list(names)}")
    return names


def _column(expr, what):
    if not isinstance(expr, (ca.SX, ca.MX)):
        if isinstance(expr, ca.DM) or (isinstance(expr, (numbers.Real, np.number))
                                       and not isinstance(expr, (bool, np.bool_))):
            expr = ca.SX(ca.DM(float(expr)) if not isinstance(expr, ca.DM) else expr)
        else:
            text = repr(expr)
            raise ModelError(
                f"{what} must be a CasADi SX or MX expression of the state and input symbols "
                f"(e.g. ca.vertcat(x[1], -x[0] + u)), got {type(expr).__name__} "
                f"{text if len(text) <= 40 else text[:37] + '...'}")
    if expr.size2() != 1:
        if expr.size1() == 1:
            expr = expr.T
        else:
            raise DimensionError(f"{what} must be a column vector, got shape {expr.shape}")
    return expr


class Plant:
    """A symbolic plant ``x' = f(x, u)``, ``y = h(x, u)`` defined with CasADi.

    Parameters
    ----------
    states, inputs : casadi.SX or casadi.MX
        Column vectors of *pure* symbols (``SX.sym("x", n)`` or ``vertcat`` of scalar symbols).
    rhs : casadi expression
        ``f(x, u)``, shape ``(n, 1)``, with no symbols other than ``states`` and ``inputs``
        (put parameter *values* in; named :class:`Parameter` objects only describe them).
    outputs : casadi expression
        ``h(x, u)``, shape ``(p, 1)``.
    name : str
        Model name for reports.
    state_names, input_names, output_names : sequence of str, optional
        Signal names (defaults ``x0, x1, ...``, ``u0, ...``, ``y0, ...``).
    parameters : iterable of Parameter or mapping name -> Parameter, optional
        The parameter values the expressions were built with, for reports.
    trim : TrimSpec, optional
        The default trim specification (default: all states and inputs free except inputs
        fixed at zero).
    description : str
        What the model is, with its source.
    signals : mapping name -> SignalInfo, optional
        Units, descriptions and bounds of states, inputs or outputs, by signal name (a state
        and an output of the same name share one entry).

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x", 2); u = ca.SX.sym("u")
    >>> p = Plant(states=x, inputs=u, rhs=ca.vertcat(x[1], -16*x[0] - 1.6*x[1] + 16*u),
    ...           outputs=x[0], name="spring-mass")
    >>> p.linearize().is_stable
    True
    """

    def __init__(
        self,
        states,
        inputs,
        rhs,
        outputs,
        *,
        name: str = "plant",
        state_names: Sequence[str] | None = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        parameters: Iterable[Parameter] | Mapping[str, Parameter] | None = None,
        trim: TrimSpec | None = None,
        description: str = "",
        signals: Mapping[str, SignalInfo] | None = None,
    ):
        if not isinstance(name, str) or not name.strip():
            raise ModelError(f"name must be a non-empty string (the model's name in reports), "
                             f"got {name!r}")
        if not isinstance(description, str):
            raise ModelError(f"model {name!r}: description must be a string, got "
                             f"{type(description).__name__}")
        if trim is not None and not isinstance(trim, TrimSpec):
            raise ModelError(f"model {name!r}: trim must be a TrimSpec, got "
                             f"{type(trim).__name__}")
        x = _column(states, "states")
        u = _column(inputs, "inputs")
        if type(x) is not type(u):
            raise ModelError("states and inputs must both be SX or both be MX symbols")
        for sym, what in ((x, "states"), (u, "inputs")):
            if not sym.is_valid_input():
                raise ModelError(f"{what} must be pure symbols (SX.sym / MX.sym), got {sym}")
        f = _column(rhs, "rhs")
        h = _column(outputs, "outputs")
        n, m, p = x.size1(), u.size1(), h.size1()
        if n == 0 or m == 0 or p == 0:
            raise DimensionError(f"plant needs states, inputs and outputs; got n={n} m={m} p={p}")
        if f.size1() != n:
            raise DimensionError(f"rhs has {f.size1()} rows but there are {n} states")
        if type(f) is not type(x):
            f = type(x)(f)
        if type(h) is not type(x):
            h = type(x)(h)
        self.name = str(name)
        self.description = description
        self.state_names = _names(state_names, "x", n, "state")
        self.input_names = _names(input_names, "u", m, "input")
        self.output_names = _names(output_names, "y", p, "output")
        overlap = set(self.state_names) & set(self.input_names)
        if overlap:
            raise ModelError(f"names used for both a state and an input: {sorted(overlap)}")
        if parameters is None:
            parameters = {}
        elif not isinstance(parameters, Mapping):
            parameters = {q.name: q for q in parameters}
        self.parameters: dict[str, Parameter] = dict(parameters)
        self.signals: dict[str, SignalInfo] = _check_signals(
            signals, self.state_names + self.input_names + self.output_names, self.name)
        self._x, self._u, self._f, self._h = x, u, f, h
        try:
            self.rhs_function = ca.Function(
                "rhs", [x, u], [f], ["x", "u"], ["xdot"]
            )
            self.output_function = ca.Function("output", [x, u], [h], ["x", "u"], ["y"])
        except RuntimeError as exc:
            try:
                declared = {str(s) for s in ca.symvar(ca.vertcat(x, u))}
                extra = sorted({str(s) for s in ca.symvar(ca.vertcat(f, h))} - declared)
                detail = "undeclared: " + ", ".join(extra) if extra else message_line(exc)
            except RuntimeError:
                detail = message_line(exc)
            raise ModelError(
                f"model {self.name!r}: rhs/outputs use symbols that are neither states nor "
                f"inputs ({detail}); substitute parameter values before building the Plant"
            ) from None
        for fn in (self.rhs_function, self.output_function):
            if fn.has_free():
                raise ModelError(
                    f"model {self.name!r}: {fn.name()} has free symbols {fn.get_free()} that are "
                    "neither states nor inputs; substitute parameter values before building "
                    "the Plant"
                )
        if not ca.depends_on(f, x):
            raise ModelError(f"model {self.name!r}: rhs does not depend on the states")
        if not (ca.depends_on(f, u) or ca.depends_on(h, u)):
            raise ModelError(f"model {self.name!r}: neither rhs nor outputs depend on the inputs")
        self.jacobian_function = ca.Function(
            "jacobians",
            [x, u],
            [ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(h, x), ca.jacobian(h, u)],
            ["x", "u"],
            ["A", "B", "C", "D"],
        )
        self.trim_spec = trim if trim is not None else TrimSpec(
            fixed={name: 0.0 for name in self.input_names}
        )
        self._check_trim_spec(self.trim_spec)

    # -- sizes and symbols ------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of states."""
        return self._x.size1()

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self._u.size1()

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self._h.size1()

    @property
    def units(self) -> dict[str, str]:
        """Declared units by signal name (signals without a unit are left out)."""
        return {k: v.unit for k, v in self.signals.items() if v.unit}

    @property
    def symbols(self):
        """``(x, u, f, h)``: the CasADi symbols and expressions."""
        return self._x, self._u, self._f, self._h

    def __repr__(self):
        return f"Plant({self.name!r}, n={self.n}, m={self.m}, p={self.p})"

    @property
    def origin(self) -> str:
        """What the plant is, for messages: ``model 'NAME'`` (an FMU or a file names its
        path)."""
        return f"model {self.name!r}"

    def check_nonlinear(self, purpose: str) -> None:
        """Refuse ``purpose`` (a command, e.g. ``"simulate"``) when the plant is only a
        linearization; a plant of a model's equations accepts every purpose.

        Raises
        ------
        PlantKindError
            In subclasses whose equations are not the nonlinear plant's (a linear model file).
        """

    def check_expressions(self, purpose: str) -> None:
        """Refuse ``purpose`` (e.g. ``"codegen"``) when the plant's equations are not CasADi
        expressions that code can be generated from; a plant of a model's equations accepts
        every purpose.

        Raises
        ------
        PlantKindError
            In subclasses whose equations are a binary (an FMU) or only a linearization.
        """

    # -- numerics ---------------------------------------------------------------------------
    def _vec(self, value, size, what) -> np.ndarray:
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.size != size:
            raise DimensionError(f"{what} has {arr.size} entries, expected {size}")
        if not np.all(np.isfinite(arr)):
            raise ParameterValueError(f"{what} is not finite: {arr}")
        return arr

    def rhs(self, x, u) -> np.ndarray:
        """Evaluate ``f(x, u)`` as a numpy vector."""
        x = self._vec(x, self.n, "x")
        u = self._vec(u, self.m, "u")
        return self.rhs_function(x, u).full().reshape(-1)

    def output(self, x, u) -> np.ndarray:
        """Evaluate ``h(x, u)`` as a numpy vector."""
        x = self._vec(x, self.n, "x")
        u = self._vec(u, self.m, "u")
        return self.output_function(x, u).full().reshape(-1)

    def _as_trim_spec(self, spec) -> TrimSpec:
        """``spec`` as a :class:`TrimSpec`: a TrimSpec, or a mapping with its fields
        (``fixed``, ``guess``, ``equations``)."""
        if isinstance(spec, TrimSpec):
            return spec
        keys = tuple(f.name for f in fields(TrimSpec))
        if not isinstance(spec, Mapping):
            raise ModelError(f"model {self.name!r}: the trim spec must be a TrimSpec (or a "
                             f"dict with keys {', '.join(keys)}), got {type(spec).__name__}")
        unknown = [k for k in spec if k not in keys]
        if unknown:
            hint = ("; to hold variables at values, pass {'fixed': {...}}"
                    if any(k in self.state_names + self.input_names for k in unknown) else "")
            raise ModelError(f"model {self.name!r}: the trim spec has unknown key(s) "
                             f"{', '.join(map(repr, unknown))}; its keys are "
                             f"{', '.join(keys)}{hint}")
        return TrimSpec(**spec)

    def _check_trim_spec(self, spec: TrimSpec):
        known = set(self.state_names) | set(self.input_names)
        for part in ("fixed", "guess", "equations"):
            table = getattr(spec, part)
            if not isinstance(table, Mapping):
                raise ModelError(f"model {self.name!r}: trim {part} must be a mapping name -> "
                                 f"value, got {type(table).__name__}")
        for part in ("fixed", "guess"):
            for key, value in getattr(spec, part).items():
                if key not in known:
                    raise ModelError(
                        f"model {self.name!r}: trim {part} names {key!r}, which is neither a "
                        f"state nor an input ({', '.join(self.state_names + self.input_names)})"
                    )
                if isinstance(value, (ca.SX, ca.MX, ca.DM)):
                    continue
                try:
                    ok = (not isinstance(value, (bool, np.bool_, str, bytes))
                          and np.ndim(value) == 0 and math.isfinite(float(value)))
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    raise ParameterValueError(
                        f"model {self.name!r}: trim {part}[{key!r}] must be a finite number, "
                        f"got {value!r}")
        for key, value in spec.equations.items():
            if not isinstance(value, (ca.SX, ca.MX)):
                raise ModelError(f"model {self.name!r}: trim equations[{key!r}] must be a "
                                 f"CasADi expression, got {type(value).__name__}")

    def trim(
        self, spec: TrimSpec | None = None, *, tol: float = 1e-10, max_iter: int = 100
    ) -> OperatingPoint:
        """Solve for an operating point with CasADi's Newton rootfinder (exact Jacobian).

        Parameters
        ----------
        spec : TrimSpec or mapping, optional
            Which variables are fixed and which extra equations hold (a mapping: the fields
            of a TrimSpec, e.g. ``{"fixed": {"u": 0.0}}``); default ``self.trim_spec``.
        tol : float
            Largest accepted absolute residual.
        max_iter : int
            Newton iteration limit.

        Returns
        -------
        OperatingPoint

        Raises
        ------
        TrimError
            When the system is not square or the residual stays above ``tol``; the message
            names the largest residual and the free variables.
        """
        spec = self.trim_spec if spec is None else self._as_trim_spec(spec)
        self._check_trim_spec(spec)
        if (isinstance(tol, bool) or not isinstance(tol, (numbers.Real, np.number))
                or not tol > 0 or not math.isfinite(tol)):
            raise ParameterValueError(f"tol must be a positive finite number, got {tol!r}")
        if (isinstance(max_iter, bool) or not isinstance(max_iter, (numbers.Integral, np.integer))
                or max_iter < 1):
            raise ParameterValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        x, u, f, h = self.symbols
        return TrimSolver(self.name, x, u, f, h, spec, self.state_names, self.input_names,
                          tol=tol, max_iter=max_iter).solve()

    def linearize(self, point: OperatingPoint | tuple | None = None) -> Linearization:
        """Exact Jacobians ``A, B, C, D`` at ``point`` (default: the default trim).

        ``point`` is an :class:`OperatingPoint` or a pair ``(x0, u0)``.
        """
        if point is None:
            point = self.trim()
        if isinstance(point, OperatingPoint):
            x0, u0 = point.x0, point.u0
        else:
            x0, u0 = point
        x0 = self._vec(x0, self.n, "x0")
        u0 = self._vec(u0, self.m, "u0")
        A, B, C, D = (np.asarray(M.full(), dtype=float) for M in self.jacobian_function(x0, u0))
        return make_linearization(self.name, A, B, C, D, x0, u0, self.state_names,
                                  self.input_names, self.output_names)


def make_linearization(model, A, B, C, D, x0, u0, state_names, input_names,
                       output_names, *, method: str = "exact",
                       error_estimate: float = 0.0, displaced=None,
                       origin: str = "") -> Linearization:
    """The :class:`Linearization` of Jacobians ``A, B, C, D`` at ``(x0, u0)`` computed by
    ``method`` (with ``error_estimate``, ``displaced`` and ``origin``), or a
    :class:`ModelError` naming the first non-finite Jacobian entries."""
    rows = {"A": state_names, "B": state_names, "C": output_names, "D": output_names}
    cols = {"A": state_names, "B": input_names, "C": state_names, "D": input_names}
    bad = []
    for key, M in (("A", A), ("B", B), ("C", C), ("D", D)):
        for i, j in zip(*np.nonzero(~np.isfinite(M))):
            bad.append(f"{key}[{rows[key][i]}, {cols[key][j]}] = {M[i, j]}")
    if bad:
        shown = ", ".join(bad[:4]) + (f" and {len(bad) - 4} more" if len(bad) > 4 else "")
        raise ModelError(
            f"model {model!r}: the linearization is not finite at the operating point "
            f"({shown}): the model's derivatives are undefined there (e.g. 0/0, sqrt or "
            "abs at 0); no stability or fidelity can be computed"
        )
    return Linearization(A=A, B=B, C=C, D=D, x0=x0, u0=u0, state_names=tuple(state_names),
                         input_names=tuple(input_names), output_names=tuple(output_names),
                         model=str(model), method=str(method),
                         error_estimate=float(error_estimate),
                         displaced=None if displaced is None else tuple(
                             np.asarray(M, dtype=float) for M in displaced),
                         origin=str(origin))


class TrimSolver:
    """One trim specification as a CasADi Newton rootfinder, built once and solved for any
    values of the model's parameter symbols.

    The free variables ``z`` (the states and inputs not in ``spec.fixed``) solve
    ``g(z, p) = 0``, ``g = [f; spec.equations]`` with the fixed values substituted, by
    CasADi's Newton rootfinder with the exact Jacobian. ``p`` is a column of parameter
    symbols: empty for a :class:`Plant` (its parameters are numbers in the expressions),
    the symbolic parameters of an :class:`optdisc.model.parametric.ParametricPlant`; there the
    fixed values and the guesses may be expressions of ``p``. With ``jacobians=True`` the
    exact Jacobians at the operating point come from the same call (:meth:`solve_linear`).

    Raises
    ------
    TrimError
        At construction: the system is not square, or its Jacobian is structurally singular.
    """

    def __init__(self, model, x, u, f, h, spec: TrimSpec, state_names, input_names,
                 params=None, *, tol: float = 1e-10, max_iter: int = 100,
                 jacobians: bool = False):
        self.model, self.tol = str(model), float(tol)
        self.n = x.size1()
        names = tuple(state_names) + tuple(input_names)
        allvars = ca.vertcat(x, u)
        p = params if params is not None else type(x).sym("p", 0)
        fixed = dict(spec.fixed)
        free_idx = [i for i, nm in enumerate(names) if nm not in fixed]
        self.free = free = tuple(names[i] for i in free_idx)
        self.eq_names = [f"d{nm}/dt" for nm in state_names] + list(spec.equations)
        eqs = [f] + [_column(e, f"trim equation {k}") for k, e in spec.equations.items()]
        g = ca.vertcat(*eqs)
        if g.size1() != len(free):
            raise TrimError(
                f"model {self.model!r}: trim has {g.size1()} equations "
                f"({', '.join(self.eq_names)}) but {len(free)} free variables ({', '.join(free)})"
            )
        z = type(x).sym("z", len(free))
        values = []
        k = 0
        for nm in names:
            if nm in fixed:
                values.append(_constant_or_expr(fixed[nm], type(x)))
            else:
                values.append(z[k])
                k += 1
        subs = ca.vertcat(*values)
        g_z = ca.substitute([g], [allvars], [subs])[0]
        self._resid = ca.Function("trim_residual", [z, p], [g_z])
        # everything after the Newton solve in one call (a CasADi call costs more than the
        # arithmetic here): residuals, [x0; u0], y0 and, with jacobians, A, B, C, D
        outs = [g_z, subs, ca.substitute([h], [allvars], [subs])[0]]
        if jacobians:
            outs += ca.substitute([ca.jacobian(f, x), ca.jacobian(f, u), ca.jacobian(h, x),
                                   ca.jacobian(h, u)], [allvars], [subs])
        # one column (each output's entries column by column): one conversion to numpy
        self._shapes = [o.shape for o in outs]
        self._result = ca.Function("trim_result", [z, p], [ca.vertcat(*[ca.vec(o)
                                                                         for o in outs])])
        guess = [_constant_or_expr(spec.guess.get(names[i], 0.0), type(x)) for i in free_idx]
        guess = ca.vertcat(*guess) if guess else type(x)(0, 1)
        self._guess_fn = ca.Function("trim_guess", [p], [guess])
        # a guess that does not depend on the parameters is computed once
        self._guess = (None if ca.depends_on(guess, p) else
                       self._guess_fn(ca.DM.zeros(p.size1(), 1)))
        self._rf = None
        if free:
            try:
                self._rf = ca.rootfinder(
                    "trim", "newton", self._resid,
                    # abstolStep: Newton stops on the residual, not on a small step (CasADi's
                    # default step tolerance 1e-12 left 2.5 % of the rotor's envelope points at
                    # residual 1.1e-10 > tol)
                    {"abstol": self.tol * 1e-2, "abstolStep": 1e-16, "max_iter": max_iter,
                     "error_on_fail": False, "show_eval_warnings": False},
                )
            except RuntimeError as exc:  # raised at set-up for a structurally singular Jacobian
                if "singular" not in str(exc):
                    raise
                raise TrimError(
                    f"model {self.model!r}: the trim equations are structurally singular in the "
                    f"free variables {', '.join(free)} (a state that no equation determines, "
                    "e.g. an integrator or a marginally stable mode): fix it with "
                    "TrimSpec(fixed=...)"
                ) from None

    def solve(self, p=()) -> OperatingPoint:
        """The operating point at parameter values ``p`` (in the order of the symbols), from
        the specification's guess.

        Raises
        ------
        TrimError
            The residual stays above ``tol`` or Newton produced non-finite values; the message
            names the largest residual and the free variables.
        """
        return self.solve_linear(p)[0]

    def solve_linear(self, p=(), *, iterations: bool = True
                     ) -> tuple[OperatingPoint, tuple[np.ndarray, ...]]:
        """:meth:`solve` and, when built with ``jacobians=True``, the Jacobians
        ``(A, B, C, D)`` at the operating point (else an empty tuple); ``iterations=False``
        leaves the operating point's Newton iteration count ``None`` (reading it costs a
        CasADi call)."""
        count = iterations
        p = ca.DM(np.asarray(p, dtype=float).reshape(-1, 1))
        free = self.free
        sol = self._guess if self._guess is not None else self._guess_fn(p)
        iterations = None
        if self._rf is not None:
            try:
                sol = self._rf(sol, p)
                if count:
                    iterations = int(self._rf.stats().get("iter_count", -1))
            except RuntimeError as exc:
                raise TrimError(
                    f"model {self.model!r}: trim failed for free variables {', '.join(free)}: "
                    f"{message_line(exc)}"
                ) from None
        flat = self._result(sol, p).full().reshape(-1)
        out, start = [], 0
        for rows, cols in self._shapes:
            out.append(flat[start:start + rows * cols].reshape((rows, cols), order="F"))
            start += rows * cols
        sol = sol.full().reshape(-1)
        r, full, y0 = (v.reshape(-1) for v in out[:3])
        if not np.all(np.isfinite(sol)) or not np.all(np.isfinite(r)):
            raise TrimError(
                f"model {self.model!r}: trim did not converge (Newton produced non-finite "
                f"values for {', '.join(free)}; is there an equilibrium near the guess?)"
            )
        worst = int(np.argmax(np.abs(r))) if r.size else 0
        rmax = float(np.max(np.abs(r))) if r.size else 0.0
        if rmax > self.tol:
            raise TrimError(
                f"model {self.model!r}: trim did not converge: residual {self.eq_names[worst]} "
                f"= {r[worst]:.3e} (tolerance {self.tol:g}); free variables: "
                + ", ".join(f"{nm}={v:.6g}" for nm, v in zip(free, sol))
            )
        op = OperatingPoint(
            x0=full[: self.n],
            u0=full[self.n:],
            y0=y0,
            residual=rmax,
            residuals={nm: float(v) for nm, v in zip(self.eq_names, r)},
            free=free,
            iterations=iterations,
        )
        return op, tuple(out[3:])


def _constant_or_expr(value, kind):
    """A trim value as a CasADi expression of ``kind`` (SX or MX): a number, or an expression
    of the parameter symbols."""
    if isinstance(value, (ca.SX, ca.MX)):
        return value
    return kind(float(value))


def _check_signals(signals, names, model) -> dict[str, SignalInfo]:
    out = {}
    for key, info in dict(signals or {}).items():
        if key not in names:
            raise ModelError(f"model {model!r}: signal information for {key!r}, which is not a "
                             f"state, input or output ({', '.join(dict.fromkeys(names))})")
        if not isinstance(info, SignalInfo):
            raise ModelError(f"model {model!r}: signals[{key!r}] must be a SignalInfo, got "
                             f"{type(info).__name__}")
        lo = -np.inf if info.min is None else float(info.min)
        hi = np.inf if info.max is None else float(info.max)
        if np.isnan(lo) or np.isnan(hi) or not lo < hi:
            raise ModelError(f"model {model!r}: signal {key!r} has bounds min = {info.min!r}, "
                             f"max = {info.max!r}; need min < max")
        out[str(key)] = info
    return out


