"""``dspolicy improve`` and ``dspolicy compare``: run directories, resuming, comparisons, input errors.

The runs use a tiny task (the session's small 2-D StableDS as a saved model,
3 starts, 100 steps, popsize 4) so that they take seconds.  ``compare.json``
is recomputed with :func:`dspolicy.improve.compare.compare`; the improved
model is checked against the stability condition (41) with numpy
(docs/method.md, sections 2.3 and 3).
"""

from __future__ import annotations

import csv
import json

import pytest
from cli_helpers import assert_input_error, assert_json_close, assert_stable_model_file, run_cli

from dspolicy.data import make_synthetic
from dspolicy.improve import build_task, compare, load_config, parse_entries

POPSIZE = 4


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory, small_stable_fit):
    """A task config (JSON) improving the session's small 2-D StableDS (K = 3, eps = 1e-2)."""
    d = tmp_path_factory.mktemp("task")
    small_stable_fit(2, "mse", 3).save(d / "model.json")
    demos = make_synthetic(n_demos=3, n_steps=60, d=2, seed=1)  # the data of that fit
    doc = {"model": {"path": str(d / "model.json")},
           "task": {"starts": demos.positions[:, 0].tolist(), "dt": 0.01, "n_steps": 100,
                    "via_points": demos.positions[0, 30:31].tolist()},
           "cost": {"terminal": 1.0, "via_point": 1.0},
           "optimizer": {"name": "xnes", "popsize": POPSIZE, "updates": 3, "seed": 0}}
    path = d / "tiny.json"
    path.write_text(json.dumps(doc))
    return path


def read_history(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow  # the task's rollouts compile (JAX), and the figures
def test_improve_writes_a_run_and_resumes_it(capsys, tmp_path, tiny_config):
    out = tmp_path / "run"
    code, stdout, stderr = run_cli(capsys, "-q", "improve", tiny_config, "--out", out)
    assert code == 0, stderr
    assert {"config.json", "history.csv", "checkpoint.json", "result.json", "model.json", "costs.png",
            "rollouts.png"} <= {p.name for p in out.iterdir()}
    result = json.loads((out / "result.json").read_text())
    history = read_history(out / "history.csv")
    assert [int(r["update"]) for r in history] == [1, 2, 3]
    assert [int(r["rollouts"]) for r in history] == [POPSIZE, 2 * POPSIZE, 3 * POPSIZE]
    assert (result["updates"], result["rollouts"], result["optimizer"], result["seed"]) == (3, 12, "xnes", 0)
    assert result["result"] == "best" and 1 <= result["result_update"] <= 3
    chosen = history[result["result_update"] - 1]
    assert result["final_cost"] == pytest.approx(float(chosen["cost_mean"]), rel=1e-12)
    assert result["final_cost"] == pytest.approx(
        min(float(r["cost_mean"]) for r in history if r["success"] == chosen["success"]), rel=1e-12)
    assert result["final_cost"] == pytest.approx(sum(result["components"].values()), rel=1e-9)
    assert json.loads((out / "config.json").read_text())["optimizer"]["popsize"] == POPSIZE
    assert_stable_model_file(out / "model.json", eps=1e-2)  # improving keeps the DS stable
    assert f"the best mean (update {result['result_update']}), cost {result['final_cost']:.4g}" in stdout
    assert stdout.splitlines()[0] == f"improving tiny: xnes (chart exploration), 3 updates x {POPSIZE} rollouts, seed 0"
    # a second run into the same directory needs --resume
    assert_input_error(capsys, ["improve", tiny_config, "--out", out], "--resume")
    # resumed to 5 updates: the same as 5 updates in one go
    code, _, stderr = run_cli(capsys, "-q", "improve", tiny_config, "--out", out, "--resume", "--updates", "5",
                              "--no-figures")
    assert code == 0, stderr
    code, _, stderr = run_cli(capsys, "-q", "improve", tiny_config, "--out", tmp_path / "clean", "--updates", "5",
                              "--no-figures")
    assert code == 0, stderr
    resumed, clean = (json.loads((p / "result.json").read_text()) for p in (out, tmp_path / "clean"))
    assert not (tmp_path / "clean" / "costs.png").exists()
    for key in ("final_cost", "via_point_errors", "rollouts", "rollouts_to_success", "updates", "unstable"):
        assert resumed[key] == clean[key], key
    drop = ("seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in read_history(out / "history.csv")] == \
        [{k: v for k, v in r.items() if k not in drop} for r in read_history(tmp_path / "clean" / "history.csv")]
    # a resume without --updates keeps the run's own budget (5), not the config's (3), and runs nothing more
    code, stdout, stderr = run_cli(capsys, "-q", "improve", tiny_config, "--out", out, "--resume", "--no-figures")
    assert code == 0, stderr
    assert stdout.splitlines()[0].endswith(f"5 updates x {POPSIZE} rollouts, seed 0")
    assert json.loads((out / "result.json").read_text())["updates"] == 5 and len(read_history(out / "history.csv")) == 5
    # a resume with another config is refused, naming what changed (and --updates is not a change)
    changed = json.loads(tiny_config.read_text())
    changed["task"]["n_steps"] = 120
    changed["optimizer"]["speed"] = "free"
    (tmp_path / "changed.json").write_text(json.dumps(changed))
    code, _, stderr = run_cli(capsys, "improve", tmp_path / "changed.json", "--out", out, "--resume", "--updates", "9")
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert 'another config (changed: optimizer.speed: "imitated" -> "free"; task.n_steps: 100 -> 120)' in stderr
    assert "--resume needs that run's own config, or use another --out" in stderr


def test_improve_bad_input_exits_2_with_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"model": {"source": "lasa:Sine"}, "task": {"n_steps": -5}}))
    for args, needle in [
        (["improve"], "--preset"),
        (["improve", tmp_path / "x.toml", "--preset", "viapoint"], "one of them"),
        (["improve", "--preset", "nosuch"], "nosuch"),
        (["improve", tmp_path / "missing.toml"], "no such config file"),
        (["improve", bad], "n_steps"),
    ]:
        assert_input_error(capsys, [*args, "--out", tmp_path / "out"], needle)
    assert not (tmp_path / "out").exists()


def test_compare_writes_the_library_comparison(capsys, tmp_path, tiny_config):
    out = tmp_path / "cmp"
    code, stdout, stderr = run_cli(capsys, "-q", "compare", tiny_config, "--optimizers", "xnes,pibb",
                                   "--seeds", "2", "--out", out)
    assert code == 0, stderr
    doc = json.loads((out / "compare.json").read_text())
    expected = compare(build_task(load_config(str(tiny_config))), parse_entries("xnes,pibb"), 2)
    assert doc["task"] == "tiny"
    assert_json_close({k: v for k, v in doc.items() if k != "task"}, json.loads(json.dumps(expected)))
    assert list(doc["curves"]) == ["xnes", "pibb"] and len(doc["curves"]["xnes"]) == 2
    assert doc["curves"]["pibb"][1]["rollouts"] == [POPSIZE, 2 * POPSIZE, 3 * POPSIZE]
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for label, s in doc["optimizers"].items():
        assert f"{label}: success {s['success_rate']:.0%}" in stdout
    assert f"(unstable policies: {doc['unstable_total']})" in stdout


def test_compare_bad_input_exits_2_with_one_line(capsys, tmp_path):
    for args, needle in [
        (["compare"], "--preset"),
        (["compare", "--preset", "viapoint", "--optimizers", "nope"], "unknown entry 'nope'"),
        (["compare", "--preset", "viapoint", "--optimizers", "xnes-fast"], "xnes-fast"),
        (["compare", "--preset", "viapoint", "--optimizers", ","], "at least one"),
        (["compare", "--preset", "viapoint", "--seeds", "0"], "--seeds"),
    ]:
        assert_input_error(capsys, [*args, "--out", tmp_path / "out"], needle)
    assert not (tmp_path / "out").exists()  # checked before the task is built


def test_a_scheduler_of_the_session_is_named_but_not_used_by_a_kinematic_improve(capsys, tmp_path, tiny_config,
                                                                                 monkeypatch):
    """$DSPOLICY_SCHEDULER (here one that nobody answers at) serves the sweeps and the arm's rollouts; a kinematic
    improve runs here, and says that it did not use it."""
    monkeypatch.setenv("DSPOLICY_SCHEDULER", "tcp://127.0.0.1:1")
    code, _, stderr = run_cli(capsys, "improve", tiny_config, "--updates", "1", "--no-figures", "--out",
                              tmp_path / "run")
    assert code == 0, stderr
    line = next(ln for ln in stderr.splitlines() if "$DSPOLICY_SCHEDULER not used" in ln)
    assert "rollouts run here" in line and len(line) <= 80
