"""optdisc: optimal open multistep discretization formulas for real-time simulation."""

from .errors import (
    ConfigError,
    DimensionError,
    ModelError,
    ModelNotFoundError,
    NoStableStartError,
    OptdiscError,
    ParameterValueError,
    SolverError,
    TrimError,
    UnknownParameterError,
    UnstableDesignError,
    UnstablePlantError,
)
from .loading import known_models, load_plant
from .parameters import Parameter, resolve_parameters
from .plant import Linearization, OperatingPoint, Plant, SignalInfo, TrimSpec

__version__ = "0.1.0"

__all__ = [
    "Plant",
    "TrimSpec",
    "SignalInfo",
    "OperatingPoint",
    "Linearization",
    "Parameter",
    "resolve_parameters",
    "load_plant",
    "known_models",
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
]
