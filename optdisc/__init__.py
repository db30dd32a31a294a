"""optdisc: optimal open multistep discretization formulas for real-time simulation.

The pipeline, in data-path order (docs/architecture.md):

>>> import optdisc
>>> plant = optdisc.load_plant("rotor")                      # model
>>> problem = optdisc.make_problem(plant, 30.0, 2,            # problem: frame rate, family,
...                                optdisc.Environment())     #   environment
>>> fid = optdisc.evaluate(problem, optdisc.get_formula("ab2").beta_vector(plant.n))
>>> fid.stable                                                # fidelity (AB2 at 30 Hz)
False
>>> res = optdisc.design(problem)                             # design
>>> bool(res.stable and res.converged)
True
>>> sim = optdisc.simulate(plant, 30.0, res.beta, 2,          # applications
...                        input_signal="step:3deg@0.05")
>>> sim.diverged
False

Designs over an envelope of operating points (:func:`make_envelope`,
:func:`design_envelope`, :func:`design_schedule`), code generation (:func:`generate_c`),
studies (:func:`load_study`, :func:`run_study`), the solver comparison
(:func:`compare_problem`) and the paper's reproduction (:func:`reproduce`) build on these.
"""

from ._version import __version__
from .analysis.comparison import ComparisonRow, compare_problem, comparison_table
from .analysis.simulate import InputSignal, SimulationResult, parse_input, simulate
from .design import SOLVERS, DesignResult, design
from .design.checks import LemmaWarning
from .envelope import (
    EnvelopeDesign,
    EnvelopeFidelity,
    EnvelopeProblem,
    PointFidelity,
    Schedule,
    ScheduleCheck,
    ScheduleWarning,
    design_envelope,
    design_schedule,
    envelope_grid,
    evaluate_envelope,
    make_envelope,
)
from .errors import (
    BundleError,
    ConfigError,
    DimensionError,
    FmuError,
    FolderLockedError,
    LinearModelFileError,
    ModelError,
    ModelNotFoundError,
    NoStableStartError,
    NothingToOptimiseError,
    NumericalAccuracyError,
    NumericalOverflowError,
    OptdiscError,
    ParameterValueError,
    PlantKindError,
    SerializationError,
    SolverError,
    SolverOptionError,
    TrimError,
    UnknownParameterError,
    UnstableDesignError,
    UnstablePlantError,
)
from .export.codegen import GeneratedCode, generate_c, generate_scheduled_c
from .export.fmu import FmuBuild, build_fmu
from .families.base import Formula, FormulaFamily
from .families.registry import FAMILIES, FORMULAS, get_family, get_formula
from .fidelity import (
    Fidelity,
    Sensitivity,
    cost,
    cost_and_gradient,
    evaluate,
    exact_hessian,
    simulator_spectral_radius,
)
from .model.fmi import FmuDescription, FmuPlant, FmuSelection, load_fmu_plant, read_fmu
from .model.linear_file import LinearFilePlant, load_linear_file
from .model.loading import known_models, load_plant
from .model.parameters import Parameter, resolve_parameters
from .model.parametric import Model, ParametricPlant, PlantEquations, PointLinearizer
from .model.plant import Linearization, OperatingPoint, Plant, SignalInfo, TrimSpec
from .numerics.lyapunov import is_stable, solve_dlyap, spectral_radius
from .paper.reproduce import reproduce
from .problem.augmented import DesignProblem, make_problem
from .problem.environment import LTI, Environment
from .problem.holds import HOLDS, Hold, get_hold
from .serialize import jsonable, software_versions
from .study.run import StudyResult, run_study
from .study.spec import Study, load_study, parse_study

__all__ = [
    "__version__",
    # model
    "Model",
    "PlantEquations",
    "Plant",
    "ParametricPlant",
    "PointLinearizer",
    "SignalInfo",
    "TrimSpec",
    "OperatingPoint",
    "Linearization",
    "Parameter",
    "resolve_parameters",
    "load_plant",
    "known_models",
    "FmuPlant",
    "FmuDescription",
    "FmuSelection",
    "read_fmu",
    "load_fmu_plant",
    "LinearFilePlant",
    "load_linear_file",
    # problem: environment, holds, formula families
    "Environment",
    "LTI",
    "HOLDS",
    "Hold",
    "get_hold",
    "FAMILIES",
    "FORMULAS",
    "FormulaFamily",
    "Formula",
    "get_family",
    "get_formula",
    "DesignProblem",
    "make_problem",
    # fidelity
    "evaluate",
    "simulator_spectral_radius",
    "cost",
    "cost_and_gradient",
    "Fidelity",
    "Sensitivity",
    "exact_hessian",
    "is_stable",
    "spectral_radius",
    "solve_dlyap",
    # design
    "design",
    "SOLVERS",
    "DesignResult",
    "LemmaWarning",
    # design over an envelope
    "envelope_grid",
    "make_envelope",
    "evaluate_envelope",
    "design_envelope",
    "design_schedule",
    "EnvelopeProblem",
    "EnvelopeFidelity",
    "EnvelopeDesign",
    "PointFidelity",
    "Schedule",
    "ScheduleCheck",
    "ScheduleWarning",
    # applications
    "simulate",
    "parse_input",
    "InputSignal",
    "SimulationResult",
    "generate_c",
    "generate_scheduled_c",
    "build_fmu",
    "FmuBuild",
    "GeneratedCode",
    "compare_problem",
    "ComparisonRow",
    "comparison_table",
    "Study",
    "load_study",
    "parse_study",
    "run_study",
    "StudyResult",
    "reproduce",
    "jsonable",
    "software_versions",
    # errors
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
    "FmuError",
    "LinearModelFileError",
    "PlantKindError",
]
