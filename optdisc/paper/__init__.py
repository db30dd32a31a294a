"""The paper's reproduction (:mod:`.reproduce`), its report (:mod:`.report`) and the open
s-step sweep beyond the paper (:mod:`.beyond`).
"""

__all__: list[str] = []
