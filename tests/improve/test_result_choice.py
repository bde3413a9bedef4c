"""Tests of the result's policy, ``optimizer.result`` (dspolicy.improve.run; docs/method.md, section 3.9).

``"best"`` (the default) returns the best mean seen at any update, a success before a failure and
then the lower cost; ``"final"`` returns Algorithm 1's final mean.  The oracle here re-evaluates
every mean the loop produced (recorded from the optimizer after each update) with a fresh
rollout object, and picks the best one itself.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from improve_support import hand_model, small_config

from dspolicy.improve import ImprovementRun, build_task
from dspolicy.improve.checkpoint import CheckpointError


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "hand.json"
    hand_model(d=2, K=3).save(path)
    return path


def jittery_task(model_path, result):
    """The small task with a large step: the mean jumps about, so the last mean is not the best one."""
    doc = small_config(model_path)
    doc["optimizer"].update({"sigma0": 1.0, "updates": 12, "restarts": 0, "result": result,
                            "speed": "free", "local_width": 0.0})  # the best mean is not the last (checked below)
    return build_task(doc)


def run_recording_means(task, out=None):
    """Run ``task``; returns the run and the mean after every update (as the loop left it)."""
    run = ImprovementRun(task, out)
    means = []
    run.run(lambda update, total, row: means.append(np.array(run.optimizer.mean, float)))
    return run, means


def oracle_best(task, policy, means, via_tol, goal_tol):
    """Index of the best mean: success first, then the lower total cost (first of equals), evaluated afresh."""
    res = task.make_rollouts(policy).evaluate(np.array(means))
    keys = []
    for i in range(len(means)):
        ok = (np.all(res.via_point_errors[i] <= via_tol) and not np.any(res.collided[i])
              and np.all(res.goal_error[i] <= goal_tol) and res.finite[i])
        keys.append((not ok, float(res.total[i])))
    return min(range(len(means)), key=keys.__getitem__), res


def test_best_is_the_best_mean_of_the_run(model_path):
    task = jittery_task(model_path, "best")
    run, means = run_recording_means(task)
    via_tol, goal_tol = task.tolerances()
    i, res = oracle_best(task, run.policy, means, via_tol, goal_tol)
    np.testing.assert_array_equal(run.final_theta, means[i])
    assert run.result["result"] == "best" and run.result["result_update"] == i + 1
    assert run.result["final_cost"] == pytest.approx(float(res.total[i]), rel=1e-12)
    # the task is one where the choice matters: the last mean is worse than the best one
    assert i != len(means) - 1 and float(res.total[-1]) > float(res.total[i])
    snaps = run.snapshot_list()  # in update order, the result and the final mean both shown
    labels = [label for label, _ in snaps]
    numbers = [int(label.split()[1]) for label in labels]
    assert numbers == sorted(numbers) and labels[-1] == f"update {len(means)} (final)"
    (chosen,) = [theta for label, theta in snaps if label == f"update {i + 1} (best)"]
    np.testing.assert_array_equal(chosen, means[i])
    np.testing.assert_array_equal(snaps[-1][1], means[-1])


def test_final_is_the_last_mean(model_path):
    task = jittery_task(model_path, "final")
    run, means = run_recording_means(task)
    np.testing.assert_array_equal(run.final_theta, means[-1])
    assert run.result["result"] == "final" and run.result["result_update"] == len(means)
    assert run.snapshot_list()[-1][0] == f"update {len(means)} (final)"


def test_best_is_never_worse_than_final(model_path):
    best = ImprovementRun(jittery_task(model_path, "best")).run()
    final = ImprovementRun(jittery_task(model_path, "final")).run()
    # the same seed gives the same updates; the choice is made only at the end
    assert (not best["success"], best["final_cost"]) <= (not final["success"], final["final_cost"])
    assert best["rollouts"] == final["rollouts"]


def test_the_best_mean_survives_a_resume(model_path, tmp_path):
    task = jittery_task(model_path, "best")
    full = ImprovementRun(task, str(tmp_path / "full")).run()

    class Crash(Exception):
        pass

    def crash(update, total, row):
        if update == 7:
            raise Crash

    with pytest.raises(Crash):
        ImprovementRun(task, str(tmp_path / "crashed")).run(crash)
    ck = json.loads((tmp_path / "crashed" / "checkpoint.json").read_text())
    assert ck["best_mean"]["update"] <= 7
    run = ImprovementRun(task, str(tmp_path / "crashed"))
    assert run.resume()
    resumed = run.run()
    assert {k: v for k, v in resumed.items() if k != "seconds"} == {k: v for k, v in full.items() if k != "seconds"}


@pytest.mark.parametrize("field, value, message", [
    ("theta", "abc", "best_mean.theta: expected a list of numbers"),
    ("success", 1, "best_mean.success: expected true or false"),
    ("cost", "low", "best_mean.cost: expected a number"),
    ("update", 0, "best_mean.update: expected an update number >= 1"),
    (None, None, "best_mean: expected an object with theta, success, cost and update"),
])
def test_a_damaged_best_mean_is_refused(model_path, tmp_path, field, value, message):
    task = jittery_task(model_path, "best")
    out = tmp_path / "r"
    ImprovementRun(task, str(out)).run()
    path = out / "checkpoint.json"
    doc = json.loads(path.read_text())
    if field is None:
        doc["best_mean"] = {"theta": [1.0]}
    else:
        doc["best_mean"][field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match=message):
        ImprovementRun(task, str(out)).resume()


def test_a_best_mean_of_the_wrong_size_is_refused(model_path, tmp_path):
    task = jittery_task(model_path, "best")
    out = tmp_path / "r"
    ImprovementRun(task, str(out)).run()
    path = out / "checkpoint.json"
    doc = json.loads(path.read_text())
    doc["best_mean"]["theta"] = doc["best_mean"]["theta"][:-1]
    path.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="best_mean.theta has"):
        ImprovementRun(task, str(out)).resume()
