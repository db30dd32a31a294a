"""The design problem: the environment (prefilter, input model, noises, X0;
:mod:`.environment`), the output holds (:mod:`.holds`) and the augmented discrete system of
the paper's Eqs. (17)-(58) (:mod:`.augmented`: :class:`~.augmented.DesignProblem`,
:func:`~.augmented.make_problem`).
"""

__all__: list[str] = []
