"""Design studies: the study file (:mod:`.spec`), its tasks and their run on a pool
(:mod:`.run`), the run's journal and folder lock, the result bundle and the envelope studies.

``optdisc.study`` exports the names of the study file (:mod:`optdisc.study.spec`).
"""

from .spec import (
    ENVIRONMENT_KEYS,
    FORMULA_FAMILIES,
    DesignSpec,
    EnvelopeSpec,
    ModelSpec,
    ScenarioSpec,
    Study,
    check_solver_options,
    load_study,
    parse_study,
)

__all__ = [
    "ModelSpec",
    "DesignSpec",
    "ScenarioSpec",
    "EnvelopeSpec",
    "Study",
    "load_study",
    "parse_study",
    "FORMULA_FAMILIES",
    "ENVIRONMENT_KEYS",
    "check_solver_options",
]
