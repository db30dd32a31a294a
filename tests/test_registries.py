"""Every registry (holds, named formulas, solvers) refuses an unknown name, and every solver
refuses an unknown option, naming it and listing what is known. Driven by the registries, so a
new entry is covered without touching this file."""

from __future__ import annotations

import re

import pytest

from optdisc.design import SOLVERS, design, get_solver
from optdisc.errors import OptdiscError
from optdisc.families.registry import FORMULAS, get_formula
from optdisc.problem.augmented import make_problem
from optdisc.problem.environment import Environment
from optdisc.problem.holds import HOLDS, get_hold

#: (kind, registry, lookup): the lookup turns a registered name into its entry.
REGISTRIES = [
    ("hold", HOLDS, get_hold),
    ("formula", FORMULAS, get_formula),
    ("solver", SOLVERS, get_solver),
]


@pytest.mark.parametrize("kind,registry,lookup", REGISTRIES, ids=[r[0] for r in REGISTRIES])
def test_unknown_name_refused_listing_known(kind, registry, lookup):
    assert len(registry) >= 2
    for name in registry:
        assert lookup(name) is not None
    with pytest.raises(OptdiscError) as exc:
        lookup("no-such-" + kind)
    msg = str(exc.value)
    assert f"unknown {kind} 'no-such-{kind}'" in msg
    for name in registry:
        assert re.search(rf"\b{re.escape(name)}\b", msg), (name, msg)


def test_unknown_hold_refused_by_environment():
    with pytest.raises(OptdiscError, match="unknown hold 'zho'"):
        Environment(hold="zho")


@pytest.fixture(scope="module")
def problem():
    A, B, C = [[-1.0, 1.0], [-4.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]]
    return make_problem((A, B, C), 20.0, 2)


@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_solver_refuses_unknown_option(problem, solver):
    with pytest.raises(OptdiscError) as exc:
        design(problem, solver, max_itr=5)
    msg = str(exc.value)
    assert "unknown option" in msg and "max_itr" in msg and "max_iter" in msg, msg
