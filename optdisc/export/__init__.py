"""Artefacts for other tools: C code of the real-time frame (:mod:`.codegen`), the FMI 2.0 FMU
around it (:mod:`.fmu`) and the renderer of their C and XML templates (:mod:`.render`; the
templates are package data in ``templates/``).
"""

__all__: list[str] = []
