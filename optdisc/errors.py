"""Exception hierarchy of optdisc: every user error subclasses a built-in and names the culprit."""

__all__ = [
    "OptdiscError",
    "DimensionError",
    "ModelError",
    "ModelNotFoundError",
    "UnknownParameterError",
    "ParameterValueError",
    "TrimError",
    "UnstablePlantError",
    "UnstableDesignError",
    "SolverError",
    "NoStableStartError",
    "ConfigError",
    "SolverOptionError",
    "NumericalAccuracyError",
    "NumericalOverflowError",
    "NothingToOptimiseError",
    "BundleError",
    "FolderLockedError",
    "SerializationError",
    "TemplateError",
    "FmuError",
    "LinearModelFileError",
    "PlantKindError",
    "message_line",
]


def message_line(exc: BaseException, last: bool = True) -> str:
    """One non-empty line of an exception's message, stripped: the last (CasADi's and
    IPOPT's messages run over several lines with the reason last) or, with ``last=False``,
    the first (optdisc's own text, before what it quotes); the exception type's name where
    the message is empty."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    return lines[-1] if last else lines[0]


class OptdiscError(Exception):
    """Base class of every error optdisc raises on purpose (the CLI prints these without a
    traceback)."""


class DimensionError(OptdiscError, ValueError):
    """An array or symbol has the wrong shape."""


class ModelError(OptdiscError, ValueError):
    """A plant model is malformed (symbols, expressions, names)."""


class FmuError(ModelError):
    """An FMU cannot serve as a plant: the file, its archive or modelDescription is unusable,
    it has no Model Exchange interface or no binary for this platform, or a call into it
    fails or returns non-finite values."""


class LinearModelFileError(ModelError):
    """A linear model file (``A, B, C, D`` as JSON or ``.npz``) lacks a key or has an entry of
    the wrong shape, a non-finite entry or a name list of the wrong length."""


class PlantKindError(ModelError):
    """A command needs what this kind of plant does not have: the nonlinear equations (a
    plant read from a linear model file has only its linearization) or CasADi expressions
    (an FMU plant's equations are the FMU's binary)."""


class ModelNotFoundError(OptdiscError, LookupError):
    """A model name, path or ``module:factory`` reference cannot be resolved."""


class UnknownParameterError(OptdiscError, KeyError):
    """A parameter override names a parameter the model does not have."""

    def __str__(self):  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class ParameterValueError(OptdiscError, ValueError):
    """A parameter or setting has a non-numeric, non-finite or out-of-range value."""


class TrimError(OptdiscError, RuntimeError):
    """The trim (operating point) solve did not converge."""


class UnstablePlantError(OptdiscError, ValueError):
    """The linearized plant (or prefilter, or input model) is not asymptotically stable."""


class UnstableDesignError(OptdiscError, ValueError):
    """A discretization (formula and coefficients) is unstable where stability is required."""


class SolverError(OptdiscError, RuntimeError):
    """A numerical solver (IPOPT, a Lyapunov solve) failed."""


class NoStableStartError(OptdiscError, RuntimeError):
    """No stable starting coefficient vector could be found for a design."""


class ConfigError(OptdiscError, ValueError):
    """A study file or command-line setting is invalid."""


class SolverOptionError(ParameterValueError, ConfigError):
    """A solver option is unknown to its solver, or its value has the wrong type or lies out
    of range (the same error from the API, a study file and the command line)."""


class NumericalAccuracyError(SolverError):
    """A computed fidelity value failed its accuracy guard (a Lyapunov residual, a negative or
    non-finite integral, an indefinite covariance): it is not J to the stated accuracy."""


class NumericalOverflowError(NumericalAccuracyError, ArithmeticError):
    """A computation left the range of floating point numbers (a matrix of the design problem
    or a Lyapunov sum overflowed): the message names the overflowed quantity and the largest
    entries of its data (the model's gains, a coefficient)."""


class NothingToOptimiseError(ConfigError):
    """The design problem has no excitation (``Z = 0``) or no error weight (``M = 0``), so J is
    identically zero and every coefficient vector is optimal."""


class BundleError(OptdiscError, OSError):
    """A study's result folder cannot be written (not a folder, not writable, disk full)."""


class FolderLockedError(BundleError):
    """Another run holds the lock on a study's result folder."""


class SerializationError(OptdiscError, TypeError):
    """A value has no JSON form (:func:`optdisc.serialize.jsonable`)."""


class TemplateError(OptdiscError, LookupError):
    """A C or XML template of :mod:`optdisc.export.render` and the values given for it do not match
    (a placeholder without a value, a value without a placeholder)."""
