"""The documentation: every relative link and image of every tracked Markdown file resolves,
the README is short, its commands are the ones CI runs, its example runs and its headline
numbers are the reproduction report's; no product file points outside the repository."""

from __future__ import annotations

import re
import subprocess
import warnings
from pathlib import Path

import pytest

from optdisc.design.checks import LemmaWarning

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
REPORT = ROOT / "docs" / "reproduce" / "report.md"


def _tracked(pattern: str) -> list[Path]:
    """Files under version control matching ``pattern`` (all files if this is no checkout)."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", pattern], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout
        files = [ROOT / f for f in out.split("\0") if f]
    except (OSError, subprocess.CalledProcessError):
        skip = {".venv", "out", "build", "results", ".git"}
        files = [p for p in ROOT.rglob(pattern.lstrip("*/"))
                 if not skip & set(p.relative_to(ROOT).parts)]
    assert files, pattern
    return sorted(files)


def _prose(text: str) -> str:
    """Markdown without fenced code blocks and inline code (links there are not links)."""
    text = re.sub(r"^(```|~~~).*?^\1", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    heading = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", heading).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = _prose(path.read_text(encoding="utf-8"))
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*$", text, re.M)}


def _links(path: Path):
    for m in LINK.finditer(_prose(path.read_text(encoding="utf-8"))):
        yield m.group(1)


MARKDOWN = _tracked("*.md")


@pytest.mark.parametrize("md", MARKDOWN, ids=[str(p.relative_to(ROOT)) for p in MARKDOWN])
def test_relative_links_and_images_resolve(md):
    broken = []
    for target in _links(md):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (md.parent / file).resolve() if file else md
        if not dest.exists():
            broken.append(f"{target} (no file {dest})")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target} (no heading #{anchor})")
    assert not broken, f"{md.relative_to(ROOT)}: broken links: {broken}"


def test_link_checker_finds_links():
    """The checker sees the links it must check (a regex that matched nothing would pass)."""
    readme_links = set(_links(README))
    assert {"docs/paper.md", "docs/reproduce/fig3_ab2_30hz.png"} <= readme_links
    assert "reproduce/report.md" in set(_links(ROOT / "docs" / "reproduce.md"))
    assert "simulating-any-model" in _anchors(ROOT / "docs" / "reproduce.md")


def test_readme_is_short():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 250


def test_readme_commands_are_the_ci_commands():
    readme, ci = README.read_text(encoding="utf-8"), (ROOT / ".ci" / "run").read_text()
    install = ('python3 -m venv .venv && .venv/bin/pip install -q -e ".[test]" && '
               ".venv/bin/optdisc reproduce --out out/reproduce")
    test = ".venv/bin/python -m pytest -q"
    for command in (install, test):
        assert f"\n{command}\n" in readme, command
        assert f"\n{command}\n" in ci, command


def test_readme_headline_numbers_are_the_reports():
    """Every number in the README's headline table is in the reproduction's report.md."""
    readme = README.read_text(encoding="utf-8")
    table = re.search(r"<!-- headline:.*?-->(.*?)<!-- /headline -->", readme, re.S).group(1)
    report = REPORT.read_text(encoding="utf-8")
    numbers = set(re.findall(r"\d+(?:\.\d+)?", table))
    assert len(numbers) >= 15
    missing = [x for x in sorted(numbers) if not re.search(rf"(?<![\d.]){re.escape(x)}(?![\d])",
                                                           report)]
    assert not missing, f"README headline numbers not in {REPORT.relative_to(ROOT)}: {missing}"


def test_readme_example_runs():
    blocks = re.findall(r"^```python\n(.*?)^```", README.read_text(encoding="utf-8"), re.S | re.M)
    assert len(blocks) == 1
    namespace: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LemmaWarning)  # the rotor design's Lemma conditions
        exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert namespace["ab2"].stable is False
    assert namespace["best"].stable and namespace["best"].J > 0


#: Phrases product files and docs must not contain: references outside the repository and
#: narratives of how the code came about.
FORBIDDEN = [r"\.\./shared", r"shared/paper", r"NOTES item", r"\bissue #?\d+",
             r"this session", r"loaded machine", r"\bthe brief\b", r"\bbrief's\b",
             r"\bhelper notes?\b", r"\bthe issue asks\b", r"\(issue\b"]


def test_no_references_outside_the_repository_or_history():
    files = [p for p in _tracked("*") if p.suffix in {".py", ".md", ".toml"}
             and p.relative_to(ROOT).parts[0] in {"optdisc", "models", "docs", "studies",
                                                  "tests", "benchmarks", "scripts",
                                                  "README.md"}
             and p.name != "test_docs.py"]  # this file spells the phrases out
    assert any(p.name == "rotor.py" for p in files)
    hits = []
    for path in files:
        text = path.read_text(encoding="utf-8")
        for pattern in FORBIDDEN:
            for m in re.finditer(pattern, text, re.I):
                line = text.count("\n", 0, m.start()) + 1
                hits.append(f"{path.relative_to(ROOT)}:{line}: {m.group(0)}")
    assert not hits, hits
