"""docs/improvement.md shows what ``dspolicy suite`` wrote in docs/suite: its tables, from its records."""

from __future__ import annotations

import json
from pathlib import Path

from dspolicy.improve.suite import suite_markdown, summarize

ROOT = Path(__file__).resolve().parent.parent
SUITE = ROOT / "docs" / "suite"


def _doc():
    return json.loads((SUITE / "suite.json").read_text())


def test_the_suite_summary_is_computed_from_its_records():
    doc = _doc()
    entries = [(label,) for label in doc["optimizers"]]
    assert summarize(doc["records"], entries) == doc["summary"]
    tasks = sorted(p.stem for p in (ROOT / "benchmarks" / "tasks").glob("*.toml"))
    assert sorted({r["task"] for r in doc["records"]}) == tasks  # every task of the suite, no other
    assert len(doc["records"]) == len(tasks) * len(entries) * doc["seeds"]


def test_improvement_md_holds_the_suite_tables():
    doc = _doc()
    md = (ROOT / "docs" / "improvement.md").read_text()
    assert suite_markdown(doc) in md
    assert (SUITE / "suite.md").read_text() == suite_markdown(doc)
