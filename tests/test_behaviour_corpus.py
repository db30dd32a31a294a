"""The behaviour corpus: a fast subset of tests/data/behaviour_corpus.json still
agrees, and a changed number is caught and named. The full comparison is run by hand:
``python scripts/behaviour_corpus.py compare tests/data/behaviour_corpus.json``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "behaviour_corpus.py"
CORPUS = ROOT / "tests" / "data" / "behaviour_corpus.json"

# AB1-AB4 on every model and rate (40 cases), one design of each paper family by IPOPT, and an
# environment: a few seconds
SUBSET = ["point/*/ab?", "point/rotor/35Hz/*/ipopt-reduced", "environment/rotor/30Hz/foh"]


def run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def only(patterns):
    return [a for p in patterns for a in ("--only", p)]


def test_corpus_subset_agrees():
    res = run("compare", str(CORPUS), *only(SUBSET))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "43 cases compared" in res.stdout and "0 failed" in res.stdout


def test_changed_number_fails_naming_case_and_quantity(tmp_path):
    doc = json.loads(CORPUS.read_text(encoding="utf-8"))
    case = "point/rotor/35Hz/two-step/ipopt-reduced"
    doc["cases"][case]["values"]["J"] *= 1 + 1e-11
    bad = tmp_path / "corpus.json"
    bad.write_text(json.dumps(doc))
    res = run("compare", str(bad), "--only", case, "--only", "point/rotor/35Hz/ab2")
    assert res.returncode == 1
    assert f"FAIL {case}: J: relative difference 1e-11 > 1e-12" in res.stdout
    assert "FAIL point/rotor/35Hz/ab2" not in res.stdout
    # the same change passes a looser tolerance
    assert run("compare", str(bad), "--only", case, "--rtol", "1e-10").returncode == 0
