"""Plants with symbolic parameters: one trim rootfinder and one Jacobian Function for a model
at many parameter values.

A map or an envelope trims and linearizes one model at hundreds of parameter values. Building
the plant anew at each (the model's CasADi graph, its Functions and a rootfinder) costs far
more than the numbers asked of it. A :class:`ParametricPlant` keeps the varying parameters as
CasADi symbols, so its trim (:class:`optdisc.plant.TrimSolver`) and its Jacobians are built
once and each point only calls them with numbers.

A model offers this by giving its factory a ``parametric`` attribute: a function
``parametric(names, **overrides) -> ParametricPlant`` with the parameters ``names`` symbolic
and ``overrides`` fixed, whose trim and linearization at any values equal those of
``factory(**overrides, **values)`` (the bundled rotor and Aerosonde do). A model without it is
built point by point. :class:`PointLinearizer` chooses, and checks the parametric plant
against the factory at the first point it linearizes.

Examples
--------
>>> lin = PointLinearizer("rotor", ("W", "Omega"))
>>> lin.parametric
True
>>> lin.linearize({"W": 16400.0, "Omega": 27.0}).A.shape
(4, 4)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from .errors import (
    ModelError,
    ModelMismatchError,
    OptdiscError,
    ParameterValueError,
    TrimError,
)
from .loading import check_overrides, load_factory, load_plant
from .plant import (
    Linearization,
    OperatingPoint,
    TrimSolver,
    TrimSpec,
    _column,
    _names,
    make_linearization,
)

__all__ = ["ParametricPlant", "PointLinearizer", "load_parametric", "MATCH_RTOL"]

#: Largest difference, relative to the largest entry of each, between a parametric plant's
#: operating point and Jacobians and those of the model's factory at the same values. The two
#: are the same expressions evaluated with constants folded differently, so they agree to a
#: few rounding errors (1e-15 on the rotor and the Aerosonde); 1e-9 flags a parametric factory
#: that is a different model while leaving room for ill-conditioned trims.
MATCH_RTOL = 1e-9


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
        try:
            equations = ca.Function("equations", [x, u, p], [f, h])
        except RuntimeError as exc:
            raise ModelError(f"parametric model {self.name!r}: rhs/outputs use symbols that are "
                             f"neither states, inputs nor parameters ({_last_line(exc)})") from None
        if equations.has_free():
            raise ModelError(f"parametric model {self.name!r}: free symbols "
                             f"{equations.get_free()} are neither states, inputs nor "
                             "parameters")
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
    or ``None`` when its factory has no ``parametric`` attribute or that returns ``None``
    (these parameters cannot stay symbolic).

    Raises
    ------
    ModelNotFoundError, ModelError, UnknownParameterError, ParameterValueError
        As :func:`optdisc.load_plant` for the same reference and overrides.
    """
    factory, label = load_factory(ref)
    make = getattr(factory, "parametric", None)
    if make is None:
        return None
    overrides = check_overrides(factory, label, overrides)
    try:
        out = make(tuple(names), **overrides)
    except OptdiscError:
        raise
    except Exception as exc:  # a model's own failure, CasADi's too
        raise ModelError(f"model {ref!r}: building the parametric plant failed: "
                         f"{type(exc).__name__}: {_last_line(exc)}") from exc
    if out is not None and not isinstance(out, ParametricPlant):
        raise ModelError(f"the parametric factory of model {ref!r} returned "
                         f"{type(out).__name__}, not a ParametricPlant or None")
    return out


class PointLinearizer:
    """Linearizations of one model at many parameter values: by one :class:`ParametricPlant`
    when the model offers it, else by building the plant at each point.

    Either way ``linearize(point)`` is the default trim and linearization of
    ``load_plant(model, {**fixed, **point})`` and raises its errors. The parametric plant is
    checked against that at the first point it linearizes: the operating point and the
    Jacobians must agree to :data:`MATCH_RTOL`, else :class:`ModelMismatchError`; a point
    where it fails before that must fail with the factory too.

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
        self._checked = False

    @property
    def parametric(self) -> bool:
        """True when the points are linearized by one parametric plant."""
        return self._plant is not None

    def linearize(self, point: Mapping[str, float]) -> Linearization:
        """The linearization at ``point`` (values of ``names``; other names are passed to the
        factory as overrides, point by point)."""
        if self._plant is None or set(point) != set(self.names):
            return load_plant(self.model, {**self.fixed, **point}).linearize()
        try:
            lin = self._plant.linearize(point)
        except OptdiscError as exc:
            if not self._checked:  # until one point has matched, a failure must match too
                self._compare_failure(point, exc)
            raise
        if not self._checked:
            self._compare(point, lin)
        return lin

    def _compare_failure(self, point, exc) -> None:
        try:
            load_plant(self.model, {**self.fixed, **point}).linearize()
        except OptdiscError:
            return
        where = ", ".join(f"{k}={v:g}" for k, v in point.items())
        raise ModelMismatchError(
            f"model {self.model!r}: its parametric plant fails at {where} ({_last_line(exc)}), "
            "where its factory linearizes") from exc

    def _compare(self, point, lin: Linearization) -> None:
        where = ", ".join(f"{k}={v:g}" for k, v in point.items())
        try:
            ref = load_plant(self.model, {**self.fixed, **point}).linearize()
        except OptdiscError as exc:
            raise ModelMismatchError(
                f"model {self.model!r}: its parametric plant linearizes at {where}, where its "
                f"factory fails: {_last_line(exc)}") from exc
        # one scale per operating point and per Jacobian: an entry that is zero in one and a
        # rounding error in the other is measured against its neighbours
        pairs = (("operating point (x0, u0)", np.concatenate([lin.x0, lin.u0]),
                  np.concatenate([ref.x0, ref.u0])),
                 ("Jacobian [A B; C D]", np.block([[lin.A, lin.B], [lin.C, lin.D]]),
                  np.block([[ref.A, ref.B], [ref.C, ref.D]])))
        for what, a, b in pairs:
            if a.shape != b.shape:
                raise ModelMismatchError(
                    f"model {self.model!r}: its parametric plant and its factory disagree at "
                    f"{where}: {what} has shape {a.shape} against {b.shape}")
            scale = max(float(np.max(np.abs(b), initial=0.0)), np.finfo(float).tiny)
            diff = float(np.max(np.abs(a - b), initial=0.0))
            if not diff <= MATCH_RTOL * scale:
                raise ModelMismatchError(
                    f"model {self.model!r}: its parametric plant and its factory disagree at "
                    f"{where}: {what} differs by {diff:.3g} (relative {diff / scale:.3g}, limit "
                    f"{MATCH_RTOL:g}); the parametric factory must build the same model")
        self._checked = True


def _last_line(exc) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__
