"""A frame context of random numbers for checking a family's matrices against its frame
function (:func:`optdisc.families.base.frame_transition`)."""

from __future__ import annotations

import numpy as np

from optdisc.families.base import FrameContext


def random_context(family, rng, n: int = 3, m: int = 2, nf: int = 2, nu: int = 1,
                   dt: float = 0.05) -> FrameContext:
    """A linear plant ``(A, B)`` with O(1) entries, a prefilter of ``nf`` states and an input
    model of ``nu`` states that the sampled input reads (as :func:`optdisc.make_problem`
    lays them out: ``eta = [x_f, x, x_u]``, the input memory keeps the read states)."""
    reads = np.r_[np.arange(nf), nf + n + np.arange(nu)]
    layout = family.layout(n, nf, nu, reads.size)
    Us_eta = np.zeros((m, nf + n + nu))
    Us_eta[:, reads] = rng.normal(size=(m, reads.size))
    return FrameContext(rng.normal(size=(n, n)), rng.normal(size=(n, m)), dt, layout, Us_eta,
                        reads)


def family_transition(family, ctx, beta) -> np.ndarray:
    """``Phi + Pi diag(beta) N`` of ``family.matrices(ctx)``."""
    mats = family.matrices(ctx)
    return mats.Phi + mats.Pi @ np.diag(np.asarray(beta, dtype=float)) @ mats.N
