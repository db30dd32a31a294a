"""optdisc reproduce: one end-to-end run (files, report content) and its helpers."""

import json
import math

import numpy as np
import pytest

from optdisc.cli import main
from optdisc.fidelity import cost
from optdisc.model.loading import load_plant
from optdisc.paper.reproduce import PAPER_BETA, bisect_rate, ordering_table
from optdisc.problem.augmented import make_problem


def test_reproduce_end_to_end(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["reproduce", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ("fig2_ab2_35hz.png", "fig3_ab2_30hz.png", "fig4_optimized_30hz.png",
                 "fig5_optimized_25hz.png", "J_vs_fs.png", "beta_vs_fs.png", "report.md",
                 "report.json"):
        assert (out / name).stat().st_size > 1000, name
    data = json.loads((out / "report.json").read_text())
    # the paper's stability facts for AB2 are reproduced
    assert data["ab2"]["stable_35"] and not data["ab2"]["stable_30"]
    assert 30.0 < data["ab2"]["lowest_stable_rate"] < 35.0
    for fs in ("30", "25"):
        d = data["designs"][fs]
        assert len(d["orderings"]) == 24
        assert d["design"]["stable"]
        # our optimum is no worse than the paper's vector under any ordering
        assert d["design"]["J"] <= d["J_paper"]
    # the four figure runs and the long run are there; AB2 at 30 Hz diverges in the long run
    sims = data["simulations"]
    assert sims["ab2_30hz_long"]["diverged"]
    assert not sims["fig2_ab2_35hz"]["diverged"]
    assert [r["name"] for r in data["readings"]][0] == "default"
    assert len(data["readings"]) == 5
    md = (out / "report.md").read_text()
    for heading in ("## Verdict", "## Designed β beside the paper's", "## The 29 % claim",
                    "## Readings of the open modelling choices", "## Software"):
        assert heading in md
    assert summary["wall_s"] > 0


def test_reproduce_unwritable_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["reproduce", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("optdisc: error: cannot write to")


def test_reproduce_unknown_solver(capsys):
    rc = main(["reproduce", "--solver", "nope", "--out", "unused"])
    assert rc == 2 and "unknown solver 'nope'" in capsys.readouterr().err


def test_reproduce_unknown_check_solver(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["reproduce", "--check-solver", "bogus", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "--check-solver: unknown solver 'bogus'" in err
    assert "known solvers: paper" in err and "Traceback" not in err
    assert not out.exists()  # refused before any work


def test_reproduce_api_unknown_check_solver(tmp_path):
    from optdisc.errors import ConfigError
    from optdisc.paper.reproduce import reproduce

    with pytest.raises(ConfigError, match="check_solver: unknown solver 'bogus'"):
        reproduce(tmp_path / "rep", check_solver="bogus")
    assert not (tmp_path / "rep").exists()


def test_ordering_table_covers_all_permutations():
    plant = load_plant("rotor", {})
    pr = make_problem(plant.linearize(), 30.0, 2)
    rows = ordering_table(pr, PAPER_BETA[30.0])
    assert len(rows) == 24 and len({r["order"] for r in rows}) == 24
    # entry j goes to state perm[j]; the identity keeps the printed order
    ident = next(r for r in rows if r["perm"] == [0, 1, 2, 3])
    assert ident["beta"] == list(PAPER_BETA[30.0])
    J = cost(pr, np.asarray(ident["beta"]))
    assert (ident["J"] is None) == (not math.isfinite(J))
    finite = [r["J"] for r in rows if r["J"] is not None]
    assert finite == sorted(finite)


def test_bisect_rate():
    assert bisect_rate(lambda f: f >= 12.345, 0.0, 40.0, tol=1e-3) == pytest.approx(12.345,
                                                                                  abs=1e-3)
    assert bisect_rate(lambda f: True, 5.0, 40.0) == 5.0
