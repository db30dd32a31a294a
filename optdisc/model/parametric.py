"""One model definition: declared parameters and one function of them that gives both the
point plant and the plant with symbolic parameters of maps and envelopes.

A :class:`Model` holds a model's :class:`~optdisc.model.parameters.Parameter` declarations and a
function ``define(p)`` that builds its equations (:class:`PlantEquations`) from ``p``, which
maps every parameter to its value. ``Model`` is the model's factory:
``make_plant(**overrides)`` calls ``define`` with the numbers and returns the
:class:`optdisc.Plant`; :meth:`Model.parametric` calls the same ``define`` with the parameters
being varied as CasADi ``SX`` symbols and returns a :class:`ParametricPlant`. Both are the
same function of the parameters, so they are the same model by construction.

A map or an envelope trims and linearizes one model at hundreds of parameter values. Building
the plant anew at each (the model's CasADi graph, its Functions and a rootfinder) costs far
more than the numbers asked of it. A :class:`ParametricPlant` keeps the varying parameters as
CasADi symbols, so its trim (:class:`optdisc.model.plant.TrimSolver`) and its Jacobians are built
once and each point only calls them with numbers. :class:`PointLinearizer` uses it when the
model is a :class:`Model`; a factory written as a plain function returning a ``Plant`` is
built point by point.

Examples
--------
>>> lin = PointLinearizer("rotor", ("W", "Omega"))
>>> lin.parametric
True
>>> lin.linearize({"W": 16400.0, "Omega": 27.0}).A.shape
(4, 4)
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ..errors import (
    ModelError,
    OptdiscError,
    ParameterValueError,
    TrimError,
    UnknownParameterError,
    message_line,
)
from .loading import check_overrides, load_factory, load_plant
from .parameters import Parameter, resolve_parameters
from .plant import (
    Linearization,
    OperatingPoint,
    Plant,
    SignalInfo,
    TrimSolver,
    TrimSpec,
    _column,
    _names,
    make_linearization,
)

__all__ = ["Model", "PlantEquations", "ParametricEquations", "ParametricPlant",
           "PointLinearizer", "load_parametric", "load_parametric_equations"]


@dataclass(frozen=True)
class PlantEquations:
    """A model's equations as the ``define(p)`` of a :class:`Model` returns them: what a
    :class:`optdisc.Plant` or a :class:`ParametricPlant` is built from.

    Parameters
    ----------
    states, inputs : casadi.SX
        Column vectors of pure symbols, as for :class:`optdisc.Plant`.
    rhs, outputs : casadi.SX
        ``f(x, u, p)`` and ``h(x, u, p)``: expressions of the states, the inputs and the
        parameters ``p`` (numbers, or symbols for the parameters a map or envelope varies).
    state_names, input_names, output_names : sequence of str, optional
        As for :class:`optdisc.Plant`.
    trim : TrimSpec, optional
        The default trim; its fixed values and guesses may be expressions of the parameters,
        its equations expressions of the states, inputs and parameters.
    """

    states: object
    inputs: object
    rhs: object
    outputs: object
    state_names: Sequence[str] | None = None
    input_names: Sequence[str] | None = None
    output_names: Sequence[str] | None = None
    trim: TrimSpec | None = None


@dataclass(frozen=True)
class ParametricEquations:
    """A model's ``f(x, u, p)`` and ``h(x, u, p)`` with named parameters as CasADi symbols:
    what exporters compile when the parameters stay variables (an FMU's parameters), as
    :meth:`Model.parametric_equations` returns them.

    Parameters
    ----------
    states, inputs : casadi.SX
        Column vectors of pure symbols.
    parameters : casadi.SX
        The column of the parameter symbols, one per name of ``names`` in that order.
    names : tuple of str
        The parameters' names.
    rhs, outputs : casadi.SX
        Column expressions ``f`` and ``h`` of the states, inputs and parameters only.
    """

    states: object
    inputs: object
    parameters: object
    names: tuple[str, ...]
    rhs: object
    outputs: object


class Model:
    """A model defined once: its parameters and one function of them.

    ``define(p)`` receives ``p``, a dict of every declared parameter, and returns the model's
    :class:`PlantEquations`. Calling the model, ``model(**overrides)``, is its factory: the
    parameters with ``overrides`` applied (checked by :func:`optdisc.resolve_parameters` and
    ``check``) go to ``define`` as numbers, and the result is the :class:`optdisc.Plant` that
    :func:`optdisc.load_plant` returns. :meth:`parametric` gives ``define`` the parameters a
    map or an envelope varies as scalar CasADi ``SX`` symbols of their names (the others as
    numbers) and returns a :class:`ParametricPlant`. A point plant and a parametric plant at
    the same values are the same expressions; they differ only by the rounding of the
    constants that Python computes from numbers and CasADi from symbols (CasADi evaluates
    ``R**4`` as ``(R*R)*(R*R)``, Python as ``pow(R, 4)``). The point plant takes the numbers
    themselves, rather than substituting them into the symbolic expressions, so that its
    constants are the ones Python computes.

    ``define`` is therefore written with operations that take numbers and symbols alike:
    CasADi's (``ca.sin``, ``ca.sqrt``, ``ca.if_else``, ``ca.fmin``), not ``math`` functions or
    a Python ``if`` on a numeric parameter; the parametric plant refuses a definition that
    leaves NaN constants (``math.sin`` of a symbol) or fails on a symbol. Option parameters
    (those with ``choices``) are always their string value, so ``define`` may branch on
    them.

    Parameters
    ----------
    name : str
        The model's name in reports (the Plant's ``name``).
    parameters : sequence of Parameter
        The declared parameters: names, defaults, units, descriptions, options' choices.
    define : callable
        ``define(p) -> PlantEquations``.
    check : callable, optional
        ``check(params)`` with ``params`` the resolved dict name -> :class:`Parameter` raises
        :class:`~optdisc.errors.ParameterValueError` for values the model refuses (a negative
        mass); it runs for every plant and every point of a map or envelope.
    description : str or callable, optional
        What the model is, with its source; a callable receives the parameter values
        (name -> number or option string) and returns the text.
    signals : mapping name -> SignalInfo, optional
        Units, descriptions and bounds of the signals, as for :class:`optdisc.Plant`.

    Examples
    --------
    >>> import casadi as ca
    >>> from optdisc import Parameter
    >>> def define(p):
    ...     x, u = ca.SX.sym("x"), ca.SX.sym("u")
    ...     return PlantEquations(x, u, -p["a"] * x + u, x)
    >>> make_plant = Model("lag", (Parameter("a", 2.0, "1/s", "decay rate"),), define)
    >>> make_plant(a=3.0).linearize().A.tolist()
    [[-3.0]]
    >>> make_plant.parametric(("a",)).linearize({"a": 5.0}).A.tolist()
    [[-5.0]]
    """

    def __init__(self, name: str, parameters: Sequence[Parameter],
                 define: Callable[[dict], PlantEquations], *,
                 check: Callable[[dict[str, Parameter]], object] | None = None,
                 description: str | Callable[[dict], str] = "",
                 signals: Mapping[str, SignalInfo] | None = None):
        if not isinstance(name, str) or not name.strip():
            raise ModelError(f"a Model needs a non-empty name, got {name!r}")
        self.name = name
        params = tuple(parameters)
        bad = [q for q in params if not isinstance(q, Parameter)]
        if bad:
            raise ModelError(f"model {name!r}: parameters must be optdisc.Parameter "
                             f"declarations, got {type(bad[0]).__name__} {bad[0]!r}")
        names = [q.name for q in params]
        repeated = sorted({k for k in names if names.count(k) > 1})
        if repeated:
            raise ModelError(f"model {name!r}: parameter(s) declared twice: "
                             f"{', '.join(repeated)}")
        if not callable(define):
            raise ModelError(f"model {name!r}: define must be a function, got "
                             f"{type(define).__name__}")
        if check is not None and not callable(check):
            raise ModelError(f"model {name!r}: check must be a function, got "
                             f"{type(check).__name__}")
        if not (isinstance(description, str) or callable(description)):
            raise ModelError(f"model {name!r}: description must be a string or a function "
                             f"of the parameter values, got {type(description).__name__}")
        self.parameters: tuple[Parameter, ...] = params
        self.signals = dict(signals or {})
        self._define, self._check, self._description = define, check, description
        self.__doc__ = getattr(define, "__doc__", None) or f"The {name} model's plant."

    def __repr__(self):
        return f"Model({self.name!r}, parameters={tuple(q.name for q in self.parameters)})"

    def resolve(self, overrides: Mapping[str, object] | None = None) -> dict[str, Parameter]:
        """The declared parameters with ``overrides`` applied and checked by the model.

        Raises
        ------
        UnknownParameterError, ParameterValueError
        """
        params = resolve_parameters(self.parameters, overrides)
        if self._check is None:
            return params
        try:
            self._check(params)
        except OptdiscError:
            raise
        except Exception as exc:  # a model's own failure: named, as define's are
            raise ModelError(f"model {self.name!r} ({_source(self._check)}): check(params) "
                             f"failed: {type(exc).__name__}: {message_line(exc)}") from exc
        return params

    def describe(self, values: Mapping[str, object]) -> str:
        """The model's description at parameter ``values`` (name -> value)."""
        text = (self._description(dict(values)) if callable(self._description)
                else self._description)
        if not isinstance(text, str):
            raise ModelError(f"model {self.name!r}: its description function returned "
                             f"{type(text).__name__}, not a string")
        return text

    def __call__(self, **overrides) -> Plant:
        """The plant at the parameters with ``overrides`` applied.

        Raises
        ------
        UnknownParameterError, ParameterValueError, ModelError
        """
        params = self.resolve(overrides)
        values = {k: q.value for k, q in params.items()}
        eq = self._equations(values, {})
        return Plant(eq.states, eq.inputs, eq.rhs, eq.outputs, name=self.name,
                     state_names=eq.state_names, input_names=eq.input_names,
                     output_names=eq.output_names, parameters=params, trim=eq.trim,
                     description=self.describe(values), signals=self.signals)

    def parametric(self, names: Sequence[str],
                   overrides: Mapping[str, object] | None = None) -> ParametricPlant:
        """The plant with the numeric parameters ``names`` as symbols and the others at their
        values with ``overrides`` applied; each point's values are checked as the factory
        checks them.

        Raises
        ------
        UnknownParameterError, ParameterValueError
            A name that is not a declared numeric parameter; overrides the model refuses.
        ModelError
            ``define`` fails with these parameters as symbols (it uses ``math`` or a Python
            ``if`` on one of them).
        """
        names = tuple(names)
        fixed = dict(overrides or {})
        symbols, eq = self._symbolic(names, fixed)
        return ParametricPlant(
            eq.states, eq.inputs, eq.rhs, eq.outputs, symbols,
            check=lambda point: self.resolve({**fixed, **point}), name=self.name,
            state_names=eq.state_names, input_names=eq.input_names,
            output_names=eq.output_names, trim=eq.trim)

    def numeric_parameters(self) -> tuple[str, ...]:
        """The names of the declared parameters that are numbers (not options), in
        declaration order."""
        return tuple(q.name for q in self.parameters if q.choices is None)

    def parametric_equations(self, names: Sequence[str] | None = None,
                             overrides: Mapping[str, object] | None = None
                             ) -> ParametricEquations:
        """``f`` and ``h`` with the numeric parameters ``names`` (default: every numeric
        parameter) as symbols and the others at their values with ``overrides`` applied.

        Raises
        ------
        UnknownParameterError, ParameterValueError, ModelError
            As :meth:`parametric`.
        """
        names = self.numeric_parameters() if names is None else tuple(names)
        symbols, eq = self._symbolic(names, dict(overrides or {}))
        x, u = _column(eq.states, "states"), _column(eq.inputs, "inputs")
        f, h = _column(eq.rhs, "rhs"), _column(eq.outputs, "outputs")
        p = ca.vertcat(*symbols.values()) if symbols else ca.SX(0, 1)
        _check_symbols(f"model {self.name!r}", x, u, p, f, h)
        return ParametricEquations(x, u, p, names, f, h)

    def _symbolic(self, names: tuple[str, ...], fixed: dict) -> tuple[dict, PlantEquations]:
        """The parameter symbols (name -> SX) and the equations with ``names`` symbolic."""
        params = self.resolve(fixed)
        for k in names:
            if k not in params:
                known = ", ".join(params) or "(none)"
                raise UnknownParameterError(f"model {self.name!r} has no parameter {k!r}. "
                                            f"Known parameters: {known}")
            if params[k].choices is not None:
                raise ParameterValueError(f"parameter {k!r} of model {self.name!r} is an "
                                          f"option ({', '.join(params[k].choices)}), not a "
                                          "number to vary")
        symbols = {k: ca.SX.sym(k) for k in names}
        return symbols, self._equations({k: q.value for k, q in params.items()}, symbols)

    def _equations(self, values: Mapping, symbols: Mapping) -> PlantEquations:
        """``define`` at parameter ``values``, with ``symbols`` (name -> SX) in place of
        those values; trim values that are numbers become floats."""
        p = {k: symbols.get(k, v) for k, v in values.items()}
        try:
            eq = self._define(p)
        except OptdiscError:
            raise
        except Exception as exc:  # a model's own failure, CasADi's too
            how = (f" with {', '.join(symbols)} as CasADi SX symbols (use CasADi operations "
                   "on numeric parameters: ca.sin, ca.if_else, ca.fmin, not math functions "
                   "or a Python if)" if symbols else "")
            raise ModelError(f"model {self.name!r} ({_source(self._define)}): define(p) "
                             f"failed{how}: {type(exc).__name__}: {message_line(exc)}") from exc
        if not isinstance(eq, PlantEquations):
            raise ModelError(f"model {self.name!r}: define(p) returned {type(eq).__name__}, "
                             "not optdisc.PlantEquations")
        if eq.trim is not None and not isinstance(eq.trim, TrimSpec):
            raise ModelError(f"model {self.name!r}: the trim of its equations must be a "
                             f"TrimSpec, got {type(eq.trim).__name__}")
        if eq.trim is not None:
            eq = replace(eq, trim=replace(eq.trim, fixed=_numbers(eq.trim.fixed),
                                          guess=_numbers(eq.trim.guess)))
        if symbols and _has_nan(eq):
            raise ModelError(
                f"model {self.name!r} ({_source(self._define)}): define(p) with "
                f"{', '.join(symbols)} as CasADi SX symbols gives NaN constants: a math "
                "function or float() was applied to a parameter (a symbol has no number); "
                "use CasADi operations: ca.sin, ca.sqrt, ca.fabs")
        return eq


def _check_symbols(what: str, x, u, p, f, h) -> None:
    """``f`` and ``h`` are expressions of the states ``x``, inputs ``u`` and parameters ``p``
    only.

    Raises
    ------
    ModelError
        Naming ``what`` (the model) and the other symbols.
    """
    try:
        equations = ca.Function("equations", [x, u, p], [f, h])
    except RuntimeError as exc:
        raise ModelError(f"{what}: rhs/outputs use symbols that are neither states, inputs nor "
                         f"parameters ({message_line(exc)})") from None
    if equations.has_free():
        raise ModelError(f"{what}: free symbols {equations.get_free()} are neither states, "
                         "inputs nor parameters")


def _has_nan(eq: PlantEquations) -> bool:
    """True when a constant of the equations is NaN: what ``math.sin(symbol)`` or
    ``float(symbol)`` leaves in them (a CasADi symbol converts to NaN)."""
    trim = eq.trim if eq.trim is not None else TrimSpec()
    exprs = [eq.rhs, eq.outputs, *trim.equations.values()]
    for v in (*trim.fixed.values(), *trim.guess.values()):
        if isinstance(v, ca.SX):
            exprs.append(v)
        elif isinstance(v, float) and math.isnan(v):
            return True
    exprs = [e for e in exprs if isinstance(e, ca.SX)]
    if not exprs:
        return False
    out = ca.vertcat(*[ca.vec(e) for e in exprs])
    syms = ca.symvar(out)
    fn = ca.Function("constants", [ca.vertcat(*syms) if syms else ca.SX(0, 1)], [out])
    return any(fn.instruction_id(k) == ca.OP_CONST and math.isnan(fn.instruction_constant(k))
               for k in range(fn.n_instructions()))


def _numbers(table: Mapping) -> dict:
    """Trim values with CasADi constants (a ``DM``, or an ``SX`` of no symbol, as
    ``ca.if_else`` gives for numbers) as floats; expressions of parameter symbols as they
    are."""
    out = {}
    for key, v in table.items():
        if isinstance(v, ca.DM) or (isinstance(v, ca.SX) and v.is_constant()):
            v = float(ca.DM(v)) if v.numel() == 1 else v
        out[key] = v
    return out


def _source(fn) -> str:
    try:
        return inspect.getsourcefile(fn) or "?"
    except TypeError:
        return "?"


class ParametricPlant:
    """A plant ``x' = f(x, u, p)``, ``y = h(x, u, p)`` with named parameter symbols ``p``.

    Parameters
    ----------
    states, inputs : casadi.SX or casadi.MX
        Column vectors of pure symbols, as for :class:`optdisc.Plant`.
    rhs, outputs : casadi expression
        ``f`` and ``h`` in the states, inputs and parameter symbols only.
    parameters : mapping name -> casadi symbol
        The symbolic parameters, each a pure scalar symbol.
    check : callable, optional
        ``check(values)`` with ``values`` a dict name -> float raises the model's own error
        (e.g. :class:`~optdisc.errors.ParameterValueError`) for values it refuses, as its
        factory would; by default every finite value is accepted.
    name, state_names, input_names, output_names, description
        As for :class:`optdisc.Plant`.
    trim : TrimSpec, optional
        The trim; its fixed values and guesses may be expressions of the parameter symbols.
    """

    def __init__(self, states, inputs, rhs, outputs, parameters: Mapping[str, object], *,
                 check: Callable[[dict], None] | None = None, name: str = "plant",
                 state_names: Sequence[str] | None = None,
                 input_names: Sequence[str] | None = None,
                 output_names: Sequence[str] | None = None, trim: TrimSpec | None = None,
                 description: str = ""):
        x = _column(states, "states")
        u = _column(inputs, "inputs")
        f = _column(rhs, "rhs")
        h = _column(outputs, "outputs")
        self.name = str(name)
        self.description = description
        self.names = tuple(str(k) for k in parameters)
        syms = [parameters[k] for k in self.names]
        for k, s in zip(self.names, syms):
            if not isinstance(s, type(x)) or s.numel() != 1 or not s.is_valid_input():
                raise ModelError(f"parametric model {self.name!r}: parameter {k!r} must be a "
                                 f"pure scalar {type(x).__name__} symbol, got {s!r}")
        p = ca.vertcat(*syms) if syms else type(x).sym("p", 0)
        if f.size1() != x.size1():
            raise ModelError(f"parametric model {self.name!r}: rhs has {f.size1()} rows but "
                             f"there are {x.size1()} states")
        self.n, self.m, self.p = x.size1(), u.size1(), h.size1()
        self.state_names = _names(state_names, "x", self.n, "state")
        self.input_names = _names(input_names, "u", self.m, "input")
        self.output_names = _names(output_names, "y", self.p, "output")
        _check_symbols(f"parametric model {self.name!r}", x, u, p, f, h)
        self._check = check
        spec = trim if trim is not None else TrimSpec(fixed={k: 0.0 for k in self.input_names})
        known = set(self.state_names) | set(self.input_names)
        for key in list(spec.fixed) + list(spec.guess):
            if key not in known:
                raise ModelError(f"parametric model {self.name!r}: trim names {key!r}, which is "
                                 "neither a state nor an input")
        self._trim = TrimSolver(self.name, x, u, f, h, spec, self.state_names,
                                self.input_names, p, jacobians=True)

    def __repr__(self):
        return f"ParametricPlant({self.name!r}, parameters={self.names})"

    def values(self, values: Mapping[str, float]) -> np.ndarray:
        """The parameter vector of ``values`` (every name, finite), checked by the model."""
        missing = [k for k in self.names if k not in values]
        if missing:
            raise ParameterValueError(f"parametric model {self.name!r}: no value for "
                                      f"{', '.join(missing)}")
        vec = np.array([float(values[k]) for k in self.names])
        bad = [k for k, v in zip(self.names, vec) if not np.isfinite(v)]
        if bad:
            raise ParameterValueError(f"parameter {bad[0]}: value {values[bad[0]]!r} is not "
                                      "finite")
        if self._check is not None:
            self._check({k: float(v) for k, v in zip(self.names, vec)})
        return vec

    def trim(self, values: Mapping[str, float]) -> OperatingPoint:
        """The default trim at parameter ``values`` (:meth:`optdisc.Plant.trim`'s errors)."""
        return self._trim.solve(self.values(values))

    def linearize(self, values: Mapping[str, float]) -> Linearization:
        """The exact linearization at the default trim for parameter ``values``."""
        op, (A, B, C, D) = self._trim.solve_linear(self.values(values), iterations=False)
        return make_linearization(self.name, A, B, C, D, op.x0, op.u0, self.state_names,
                                  self.input_names, self.output_names)


def load_parametric(ref: str, names: Sequence[str],
                    overrides: Mapping[str, object] | None = None) -> ParametricPlant | None:
    """The model's :class:`ParametricPlant` with ``names`` symbolic and ``overrides`` fixed,
    or ``None`` when its factory is not a :class:`Model` (a plain function returning a
    Plant, which is built point by point).

    Raises
    ------
    ModelNotFoundError, ModelError, UnknownParameterError, ParameterValueError
        As :func:`optdisc.load_plant` for the same reference and overrides.
    """
    return _from_model(ref, overrides, "parametric plant",
                       lambda model, fixed: model.parametric(tuple(names), fixed))


def _from_model(ref: str, overrides, what: str, build):
    """``build(model, overrides)`` for the :class:`Model` of ``ref`` with the overrides it
    accepts, or ``None`` when its factory is a plain function; a failure of CasADi's is a
    ModelError naming the model and ``what`` was built."""
    factory, label = load_factory(ref)
    if not isinstance(factory, Model):
        return None
    overrides = check_overrides(factory, label, overrides)
    try:
        return build(factory, overrides)
    except OptdiscError:
        raise
    except Exception as exc:  # CasADi's, building the Functions
        raise ModelError(f"model {ref!r}: building the {what} failed: "
                         f"{type(exc).__name__}: {message_line(exc)}") from exc


def load_parametric_equations(ref: str, overrides: Mapping[str, object] | None = None
                              ) -> ParametricEquations | None:
    """The model's :class:`ParametricEquations` with every numeric parameter symbolic (the
    options at their values with ``overrides`` applied), or ``None`` when its factory is not a
    :class:`Model` (a plain function returning a Plant holds its parameters as numbers).

    Raises
    ------
    ModelNotFoundError, ModelError, UnknownParameterError, ParameterValueError
        As :func:`optdisc.load_plant` for the same reference and overrides.
    """
    return _from_model(ref, overrides, "parametric equations",
                       lambda model, fixed: model.parametric_equations(None, fixed))


class PointLinearizer:
    """Linearizations of one model at many parameter values: by one :class:`ParametricPlant`
    when the model is a :class:`Model`, else by building the plant at each point.

    Either way ``linearize(point)`` is the default trim and linearization of
    ``load_plant(model, {**fixed, **point})`` (the same expressions, with the point's
    values substituted or kept symbolic) and raises its errors.

    Parameters
    ----------
    model : str
        A model reference as for :func:`optdisc.load_plant`.
    names : sequence of str
        The parameters that vary from point to point.
    fixed : mapping, optional
        Parameter values common to every point.
    """

    def __init__(self, model: str, names: Sequence[str], fixed: Mapping | None = None):
        self.model = model
        self.names = tuple(names)
        self.fixed = dict(fixed or {})
        try:
            self._plant = load_parametric(model, self.names, self.fixed)
        except TrimError:  # a trim that is not square or singular: each point says so
            self._plant = None

    @property
    def parametric(self) -> bool:
        """True when the points are linearized by one parametric plant."""
        return self._plant is not None

    def linearize(self, point: Mapping[str, float]) -> Linearization:
        """The linearization at ``point`` (values of ``names``; other names are passed to the
        factory as overrides, point by point)."""
        if self._plant is None or set(point) != set(self.names):
            return load_plant(self.model, {**self.fixed, **point}).linearize()
        return self._plant.linearize(point)
