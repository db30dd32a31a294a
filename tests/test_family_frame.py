"""Every registered family writes its update rule once, in its frame function: its linear
matrices (what J is computed from) equal the frame function on a linear plant, and the C of
``generate_c`` is CasADi's code of that same function (compiled and stepped against the
simulation in tests/test_codegen.py, tests/test_family_multistep.py and
tests/test_family_plugin.py)."""

from __future__ import annotations

import numpy as np
import pytest
from _frame_context import family_transition, random_context

from optdisc.errors import DimensionError
from optdisc.families.base import frame_transition
from optdisc.families.one_step import ONE_STEP, OneStepFamily
from optdisc.families.registry import FAMILIES


def _betas(family, n, rng):
    k = len(family.parameter_names([f"s{i}" for i in range(n)]))
    starts = [b for _, b in family.start_candidates(n)] or [np.zeros(k)]
    return [starts[0], starts[-1] + 0.3 * rng.normal(size=k)]


@pytest.mark.parametrize("name", list(FAMILIES))
def test_matrices_equal_the_frame_function(name):
    """``Phi + Pi diag(beta) N`` of ``matrices()`` against the Jacobians of
    ``frame_function()`` composed with the layout, at a classical member and at a random
    point: equal to rounding (1e-13 of the largest entry; the entries are O(1) and a few
    products deep). A drift of either (a weight, a sign, a lag) changes entries by O(dt)."""
    fam = FAMILIES[name]
    rng = np.random.default_rng(sum(map(ord, name)))
    ctx = random_context(fam, rng)
    for beta in _betas(fam, 3, rng):
        want = frame_transition(fam, ctx, beta)
        got = family_transition(fam, ctx, beta)
        assert got.shape == want.shape == (ctx.layout.size, ctx.layout.size)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
        # the rows of eta are the design problem's (Phi_c), not the family's
        assert not np.any(want[ctx.layout.eta])


def test_drift_is_detected():
    """matrices() of one update against the frame function of another fail the comparison:
    the two-step family's frame function against its own matrices with the memory weight
    dropped (the one-step update at the same beta) differs by O(dt)."""
    two = FAMILIES["two-step"]
    ctx = random_context(two, np.random.default_rng(0))
    beta = np.full(3, 1.5)
    want = frame_transition(two, ctx, beta)
    assert np.allclose(family_transition(two, ctx, beta), want, rtol=0, atol=1e-13)

    class DroppedMemory(type(two)):
        name = "test-dropped-memory"

        def frame_function(self, n):
            return ONE_STEP.frame_function(n)

    drifted = frame_transition(DroppedMemory(), ctx, beta)
    assert np.abs(drifted - want).max() > 0.1 * ctx.dt


def test_frame_reading_beyond_the_layout_is_refused():
    """A frame function that reads more previous derivatives than the family's layout keeps
    is a DimensionError naming the lag."""

    class ReadsOneBack(OneStepFamily):
        name = "test-reads-one-back"

        def frame_function(self, n):
            return FAMILIES["two-step"].frame_function(n)

    with pytest.raises(DimensionError, match=r"x'_\(k-1\)"):
        frame_transition(ReadsOneBack(), random_context(ONE_STEP, np.random.default_rng(2)),
                         np.full(3, 1.5))
