"""Tests of dspolicy.improve.compare: optimizers compared over seeds (docs/method.md, section 7).

``compare`` is checked against the same runs made one by one with ``ImprovementRun``: the
rollouts to success, the final costs and the curves per seed, the summary statistics, and the
callbacks.  A fast version runs a cheap task on a saved hand-built model; the slow one a tiny
budget (2 updates) of the viapoint preset, fitted once per session.
"""

from __future__ import annotations

import numpy as np
import pytest
from improve_support import hand_model, preset_task, small_config

from dspolicy.improve import ConfigError, ImprovementRun, build_task, compare, parse_entries
from dspolicy.improve.compare import quartiles


def test_parse_entries():
    assert parse_entries("xnes,cmaes,xnes-chart") == [("xnes", "xnes", None), ("cmaes", "cmaes", None),
                                                      ("xnes-chart", "xnes", "chart")]
    assert parse_entries(" pibb-paper , ,cmaes ") == [("pibb-paper", "pibb", "paper"), ("cmaes", "cmaes", None)]
    for bad in ("sgd", "xnes-wild", "xnes,adam", "chart-xnes"):
        with pytest.raises(ConfigError, match="unknown entry"):
            parse_entries(bad)
    for empty in ("", " , "):
        with pytest.raises(ConfigError, match="at least one"):
            parse_entries(empty)


def test_quartiles():
    assert quartiles([40, 10, None, 20, 30]) == (25.0, 17.5, 32.5)  # numpy's linear percentiles
    assert quartiles([7]) == (7.0, 7.0, 7.0)
    assert quartiles([None, None]) == (None, None, None)
    assert quartiles([]) == (None, None, None)


@pytest.mark.parametrize("seeds", [0, -1, 2.0, "3"])
def test_bad_seeds(seeds):
    with pytest.raises(ConfigError, match="seeds: must be an integer >= 1"):
        compare(None, parse_entries("xnes"), seeds)


def check_compare(task, spec, seeds, updates):
    """Run ``compare`` and check every number against runs made one at a time."""
    entries = parse_entries(spec)
    progressed, updated, finished = [], [], []

    def progress(label, seed, n):
        progressed.append((label, seed, n))
        return lambda update, total, row: updated.append((label, seed, update))

    doc = compare(task, entries, seeds, updates=updates, progress=progress,
                  on_entry=lambda label, summary: finished.append((label, summary)))
    assert doc["seeds"] == seeds
    assert progressed == [(label, s, updates) for label, _, _ in entries for s in range(seeds)]
    assert updated == [(label, s, u) for label, _, _ in entries for s in range(seeds) for u in range(1, updates + 1)]
    assert [label for label, _ in finished] == [label for label, _, _ in entries] == list(doc["optimizers"])
    unstable = 0
    for label, opt, mode in entries:
        summary = doc["optimizers"][label]
        assert dict(finished)[label] is summary
        runs = [ImprovementRun(task, None, optimizer=opt, exploration=mode, seed=s, updates=updates) for s in
                range(seeds)]
        results = [r.run() for r in runs]
        unstable += sum(r["unstable"] for r in results)
        per_seed = [r["rollouts_to_success"] for r in results]
        finals = [r["final_cost"] for r in results]
        assert summary["rollouts_to_success"] == per_seed
        assert summary["final_costs"] == finals
        assert summary["final_cost_median"] == float(np.median(finals))
        assert summary["success_rate"] == np.mean([v is not None for v in per_seed])
        assert (summary["median"], summary["q1"], summary["q3"]) == quartiles(per_seed)
        assert summary["optimizer"] == opt
        assert summary["exploration"] == (mode or task.optimizer_settings()["exploration"])
        assert doc["curves"][label] == [{"rollouts": [h["rollouts"] for h in r.history],
                                         "cost": [h["cost_mean"] for h in r.history]} for r in runs]
        popsize = task.optimizer_settings()["popsize"]
        assert [c["rollouts"][-1] for c in doc["curves"][label]] == [updates * popsize] * seeds
    assert doc["unstable_total"] == unstable == 0
    return doc


def test_compare_on_a_cheap_task(tmp_path):
    path = tmp_path / "hand.json"
    hand_model(d=2, K=3).save(path)
    task = build_task(small_config(path))
    doc = check_compare(task, "xnes,pibb-chart", seeds=2, updates=2)
    assert doc["optimizers"]["pibb-chart"]["exploration"] == "chart"


@pytest.mark.slow
def test_compare_on_the_viapoint_preset():
    doc = check_compare(preset_task("viapoint"), "xnes,cmaes-chart", seeds=2, updates=2)
    assert doc["optimizers"]["xnes"]["exploration"] == "paper"


def test_compare_without_callbacks(tmp_path):
    path = tmp_path / "hand.json"
    hand_model(d=2, K=3).save(path)
    task = build_task(small_config(path))
    doc = compare(task, parse_entries("cmaes"), 1, updates=1)
    run = ImprovementRun(task, None, optimizer="cmaes", seed=0, updates=1)
    assert doc["optimizers"]["cmaes"]["final_costs"] == [run.run()["final_cost"]]
