"""Uses of a design in Python: the nonlinear time-domain check (:mod:`.simulate`), the solver
comparison (:mod:`.comparison`), fidelity maps over model parameters (:mod:`.fidelity_map`)
and the figures (:mod:`.plotting`).
"""

__all__: list[str] = []
