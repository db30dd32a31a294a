"""Plants: declared parameters (:mod:`.parameters`), CasADi plants with trim and linearization
(:mod:`.plant`), loading a model by name or path (:mod:`.loading`) and the one model
definition that gives point and symbolic-parameter plants (:mod:`.parametric`).
"""

__all__: list[str] = []
