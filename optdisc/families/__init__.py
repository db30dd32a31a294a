"""Formula families: the interface (:mod:`.base`), the registry of families and classical
members (:mod:`.registry`) and one module per family (:mod:`.one_step`, :mod:`.two_step`,
:mod:`.multistep`, and :mod:`.exact`, the exact discretization used as a reference).
"""

__all__: list[str] = []
