"""The README a newcomer reads stays short, and its headline table is the results' own."""

from __future__ import annotations

import json
import re
from pathlib import Path

from stages.metrics.tables import headline_markdown

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def test_the_readme_is_short_and_narrow() -> None:
    lines = README.splitlines()
    assert len(lines) < 150, len(lines)
    assert len(re.findall(r"\S+", README)) < 1500
    wide = [line for line in lines if len(line) > 100]
    assert wide == [], wide


def test_the_headline_table_is_generated_from_the_results_and_under_eight_columns() -> None:
    block = README.split("<!-- headline:start -->\n")[1].split("<!-- headline:end -->")[0]
    results = ROOT / "results"
    want = headline_markdown(json.loads((results / "table1.json").read_text()),
                             json.loads((results / "table2.json").read_text()))  # fmt: skip
    assert block == want, "README's headline differs from results/table1.json: paste headline_markdown's output"
    header = block.splitlines()[0]
    assert 2 <= header.count("|") - 1 < 8
    assert len(block.splitlines()) >= 4  # a header, its rule and rows


def test_the_headline_of_a_failing_row_says_na_not_zero() -> None:
    doc = {"rows": {"X": {"frechet_px": {"all": {"value": None, "low": None, "high": None, "n": 0}}}}}
    row = headline_markdown(doc).splitlines()[2]
    assert row.startswith("| X | N/A") and " 0.0" not in row
    hard = {"rows": {"X": {"compliant_pct": {"hard": {"value": 34.0, "low": 26.0, "high": 42.0, "n": 9}}}}}
    table = headline_markdown(doc, hard).splitlines()
    assert table[0].endswith("| Compliant hard % |") and table[2].endswith("| 34.0 ±8.0 |")


def test_docs_name_no_commit_outside_the_history() -> None:
    """The docs say what the code does now; which commit moved which number is docs/history.md's."""
    import shutil
    import subprocess

    import pytest

    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("no git checkout to tell commits from other hex words")
    word = re.compile(r"(?<![0-9a-zA-Z_/.#-])[0-9a-f]{7,40}(?![0-9a-zA-Z_])")
    found = {}
    for path in sorted((ROOT / "docs").glob("*.md")):
        if path.name == "history.md":
            continue
        words = {w for w in word.findall(path.read_text()) if re.search(r"[a-f]", w) and re.search(r"\d", w)}
        commits = [w for w in sorted(words) if subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "-q",
                                                                f"{w}^{{commit}}"], capture_output=True).returncode == 0]  # fmt: skip
        if commits:
            found[path.name] = commits
    assert found == {}, found
