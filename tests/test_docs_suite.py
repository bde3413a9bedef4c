"""The docs show what the commands wrote: docs/improvement.md the tables of ``dspolicy suite`` (docs/suite),
docs/benchmarks.md the LASA, scale and BIC tables of benchmarks/results."""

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


def test_benchmarks_md_holds_the_lasa_summary_tables_of_the_results_files():
    """Every LASA summary in docs/benchmarks.md is the library's table of a committed results file."""
    from dspolicy.evaluate.lasa_benchmark import markdown_table

    md = (ROOT / "docs" / "benchmarks.md").read_text()
    for name in ("lasa", "lasa_mse", "lasa_learned", "lasa_mse_learned", "lasa_likelihood", "lasa_likelihood_learned"):
        doc = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
        assert markdown_table(doc).split("\n\n", 1)[1] in md, name


def test_benchmarks_md_holds_the_scale_and_bic_tables_of_the_results_files():
    """The tables of "Long demonstrations" and "BIC on trajectories" are those of the committed results."""
    import importlib
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        md = (ROOT / "docs" / "benchmarks.md").read_text()
        for name, module in (("scale", "bench_scale"), ("bic", "bench_bic")):
            doc = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
            assert importlib.import_module(module).markdown(doc).split("\n\n")[0] in md, name
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
