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

import importlib

from ._version import __version__

# ``design`` names a function and a subpackage: bound here, the function stays
# ``optdisc.design`` after any import of the subpackage's modules
from .design import SOLVERS, DesignResult, design

#: The other public names by the module that defines them: each module is imported on first
#: use of one of its names (PEP 562), so that ``import optdisc`` and the command line load
#: only the stages a run needs.
_LAZY = {
    ".analysis.comparison": ("ComparisonRow", "compare_problem", "comparison_table"),
    ".analysis.simulate": ("InputSignal", "SimulationResult", "parse_input", "simulate"),
    ".design.checks": ("LemmaWarning",),
    ".envelope": ("EnvelopeDesign", "EnvelopeFidelity", "EnvelopeProblem", "PointFidelity",
        "Schedule", "ScheduleCheck", "ScheduleWarning", "design_envelope", "design_schedule",
        "envelope_grid", "evaluate_envelope", "make_envelope",),
    ".errors": ("BundleError", "ConfigError", "DimensionError", "FmuError",
        "FolderLockedError", "LinearModelFileError", "ModelError", "ModelNotFoundError",
        "NoStableStartError", "NothingToOptimiseError", "NumericalAccuracyError",
        "NumericalOverflowError", "OptdiscError", "ParameterValueError", "PlantKindError",
        "SerializationError", "SolverError", "SolverOptionError", "TrimError",
        "UnknownParameterError", "UnstableDesignError", "UnstablePlantError",),
    ".export.codegen": ("GeneratedCode", "generate_c", "generate_scheduled_c"),
    ".export.fmu": ("FmuBuild", "build_fmu"),
    ".families.base": ("Formula", "FormulaFamily"),
    ".families.registry": ("FAMILIES", "FORMULAS", "get_family", "get_formula"),
    ".fidelity": ("Fidelity", "Sensitivity", "cost", "cost_and_gradient", "evaluate",
        "exact_hessian", "simulator_spectral_radius",),
    ".model.fmi": ("FmuDescription", "FmuPlant", "FmuSelection", "load_fmu_plant", "read_fmu"),
    ".model.linear_file": ("LinearFilePlant", "load_linear_file"),
    ".model.loading": ("known_models", "load_plant"),
    ".model.parameters": ("Parameter", "resolve_parameters"),
    ".model.parametric": ("Model", "ParametricPlant", "PlantEquations", "PointLinearizer"),
    ".model.plant": ("Linearization", "OperatingPoint", "Plant", "SignalInfo", "TrimSpec"),
    ".numerics.lyapunov": ("is_stable", "solve_dlyap", "spectral_radius"),
    ".paper.reproduce": ("reproduce",),
    ".problem.augmented": ("DesignProblem", "make_problem"),
    ".problem.environment": ("LTI", "Environment"),
    ".problem.holds": ("HOLDS", "Hold", "get_hold"),
    ".serialize": ("jsonable", "software_versions"),
    ".study.run": ("StudyResult", "run_study"),
    ".study.spec": ("Study", "load_study", "parse_study"),
}
_MODULE_OF = {name: module for module, names in _LAZY.items() for name in names}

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


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
