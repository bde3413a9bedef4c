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
    """The tables (and the first-fit line) of "Long demonstrations" and "BIC on trajectories" are those of the
    committed results."""
    import importlib
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        md = (ROOT / "docs" / "benchmarks.md").read_text()
        for name, module in (("scale", "bench_scale"), ("bic", "bench_bic")):
            doc = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
            assert importlib.import_module(module).markdown(doc).split("\n\n")[0] in md, name
        doc = json.loads((ROOT / "benchmarks" / "results" / "first_fit.json").read_text())
        assert importlib.import_module("bench_first_fit").summary(doc) in md
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_outward_fraction_separates_the_shapes_where_a_learned_p_helps():
    """docs/benchmarks.md, "When to learn P": the counts and means quoted there, from the committed results
    of the LASA protocol with and without a learned P and the data's outward fraction."""
    import numpy as np

    from dspolicy.data import load_lasa
    from dspolicy.evaluate.metrics import OUTWARD_HINT, outward_fraction

    res = {name: json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())["shapes"]
           for name in ("lasa", "lasa_learned")}
    high, low = [], []
    for shape in res["lasa"]:
        d = load_lasa(shape)
        (high if outward_fraction(*d.stacked(), d.goal) >= OUTWARD_HINT else low).append(shape)

    def counts(shapes, split):
        a, b = ([res[n][shape][f"rmse_{split}"] for shape in shapes] for n in ("lasa", "lasa_learned"))
        return len(shapes), sum(y < x for x, y in zip(a, b)), round(np.mean(a), 2), round(np.mean(b), 2)

    assert counts(high, "train") == (18, 18, 3.67, 2.55) and counts(high, "test") == (18, 16, 5.66, 4.66)
    assert counts(low, "train") == (8, 7, 2.11, 1.90) and counts(low, "test") == (8, 2, 3.72, 4.79)
