"""The multi-start search with probes (starts stopped when they cannot win) and the Newton
polish on the active design margin: the same best J as the search that runs every start to
its end, on the rotor's rich families."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from optdisc.design import design
from optdisc.design.checks import design_margin
from optdisc.design.search import RADIUS_ATOL, polish_on_margin, search
from optdisc.families.registry import family_for
from optdisc.model.loading import load_plant
from optdisc.problem.augmented import make_problem

#: Agreement of the probed search's best J with the exhaustive search's (relative): the
#: minima on the margin are found by IPOPT to J's acceptable level, about 1e-8, and polished
#: to J's rounding, about 1e-10.
SAME_J_RTOL = 1e-9


@pytest.fixture(scope="module")
def rotor():
    return load_plant("rotor", {})


def _problem(rotor, fs, steps, order, structure):
    return make_problem(rotor, fs, family_for(steps, order, structure))


def _same_best(problem):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        probed = search(problem, starts=4, seed=0)
        every = search(problem, starts=4, seed=0, probe_iter=0)
    assert probed.best.converged and every.best.converged
    assert probed.best.J == pytest.approx(every.best.J, rel=SAME_J_RTOL)
    assert every.pruned == 0
    assert probed.runs == len(probed.sources)
    return probed, every


def test_full_one_step_search_keeps_the_exhaustive_optimum(rotor):
    """The full one-step family at 35 Hz (margin inactive): probes stop the starts that end
    at the incumbent's minimum, the best J is the exhaustive search's."""
    probed, _ = _same_best(_problem(rotor, 35.0, 1, 0, "full"))
    assert probed.pruned >= 1


@pytest.mark.slow
def test_free_two_step_search_keeps_the_exhaustive_optimum(rotor):
    """The free two-step family at 25 Hz: its minimum lies on the design margin; the probed
    search runs one start to its end and polishes it to the exhaustive search's J."""
    probed, _ = _same_best(_problem(rotor, 25.0, 2, 0, "diagonal"))
    assert probed.pruned >= 1
    assert probed.best.phases[-1].solver == "margin Newton"


def test_polish_lowers_J_on_the_margin_and_stays_within_it(rotor):
    pr = _problem(rotor, 25.0, 2, 0, "diagonal")
    start = embed_one_step_optimum(rotor, pr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = design(pr, beta0=start)
    top = 1.0 - design_margin(pr)
    assert r.converged and r.simulator_spectral_radius > 1.0 - 2.0 * design_margin(pr)
    p = polish_on_margin(pr, r)
    assert p.converged and p.J <= r.J
    assert p.simulator_spectral_radius <= top + RADIUS_ATOL
    assert p.iterations >= r.iterations
    if p is not r:
        assert p.phases[-1].solver == "margin Newton" and p.J < r.J


def test_polish_leaves_an_interior_minimum_alone(rotor):
    pr = _problem(rotor, 35.0, 2, 1, "diagonal")
    r = design(pr)
    assert r.simulator_spectral_radius < 1.0 - 2.0 * design_margin(pr)
    assert polish_on_margin(pr, r) is r


def embed_one_step_optimum(rotor, pr):
    from optdisc.design.search import embed

    one = family_for(1, 0)
    b = design(make_problem(rotor, pr.fs, one)).beta
    return embed(one, np.asarray(b), pr.family, pr.n)
