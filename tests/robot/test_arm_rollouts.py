"""Rollouts on the simulated arm as a rollout kind of the high level (dspolicy.robot.rollouts,
dspolicy.improve.executed): the costs of an executed rollout are those of the tool trajectory the arm
produced, computed by hand here; a rollout stops at its first contact; a tiny improvement run on the arm."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import ArmExecutor, PandaSim, run_ds
    from dspolicy.robot.panda import panda_asset_dir

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

from dspolicy.improve import CostWeights, DSPolicy  # noqa: E402
from dspolicy.improve.executed import ExecutedRollouts  # noqa: E402

BASE = (-0.25, 0.0, 0.0)
DT, T = 0.01, 60  # 0.6 s on the arm
ACC = 13.0  # the start ramp (m/s^2): a target that jumps to speed asks for torques beyond the limits


def linear_policy(goal, rate=2.0):
    """``f(x) = -rate (x - goal)``, one component."""
    goal = np.asarray(goal, float)
    return DSPolicy([1.0], [goal], [np.eye(3) * 0.01], [-rate * np.eye(3)], goal)


class Recorder:
    """An ArmExecutor that keeps what it returned."""

    def __init__(self, scene):
        self.arm = ArmExecutor(BASE, k_p=1000.0, max_acceleration=ACC, scene=scene)
        self.calls = []

    def __call__(self, models, starts, n_steps, dt):
        out = self.arm(models, starts, n_steps, dt)
        self.calls.append(out)
        return out


def test_costs_are_those_of_the_recorded_tool_trajectory():
    goal, x0 = np.array([0.35, 0.1, 0.3]), np.array([0.3, -0.05, 0.35])
    policy = linear_policy(goal)
    rec = Recorder("empty")
    via = np.array([[0.32, 0.0, 0.33]])
    w = CostWeights(terminal=2.0, via_point=3.0, acceleration=0.5, velocity=0.7, control=0.11)
    ro = ExecutedRollouts(policy, x0, rec, dt=DT, n_steps=T, via_points=via, weights=w)
    res = ro.evaluate(policy.theta0)
    o = rec.calls[0][0][0]
    X = o["x"]
    assert X.shape == (T + 1, 3) and o["stop_step"] == -1 and o["stop_reason"] is None
    # the samples are the arm's own tool positions every 10 ms: a plain run_ds from the same start
    sim = PandaSim("empty", base=BASE)
    full = run_ds(sim, policy.with_theta(policy.theta0), x0, duration=(T * 10 + 1) * sim.dt, k_p=1000.0,
                  max_acceleration=ACC)["x"]
    np.testing.assert_allclose(X, full[::10], atol=1e-12)
    assert np.linalg.norm(X[-1] - X[0]) > 0.05  # the arm moved
    # by hand: the velocities are the tool's differences
    V = np.diff(X, axis=0) / DT
    by_hand = {"terminal": np.sum((goal - X[-1]) ** 2),
               "via_point": np.min(np.sum((X - via[0]) ** 2, axis=1)),
               "acceleration": np.sum(np.linalg.norm(V[1:] - V[:-1], axis=1)) * DT,
               "velocity": np.sum(np.linalg.norm(V, axis=1)) * DT,
               "control": 0.5 * np.sum(V ** 2) * DT, "collision": 0.0, "imitation": 0.0}
    for name, value in by_hand.items():
        assert res.raw_components[name][0] == pytest.approx(value, rel=1e-9, abs=1e-15), name
    total = sum(getattr(w, k) * v for k, v in by_hand.items())
    assert res.total[0] == pytest.approx(total, rel=1e-9)
    assert res.goal_error[0, 0] == pytest.approx(np.linalg.norm(X[-1] - goal))
    assert res.via_point_errors[0, 0] == pytest.approx(np.sqrt(by_hand["via_point"]))
    assert not res.collided.any() and res.stable.all() and not res.contact.any()


def test_a_rollout_stops_at_its_first_contact():
    goal, x0 = np.array([0.5, 0.0, 0.05]), np.array([0.15, 0.0, 0.06])  # the straight line goes through the wall
    policy = linear_policy(goal, rate=1.0)
    rec = Recorder("bucket")
    n_steps = 150
    ro = ExecutedRollouts(policy, x0, rec, dt=DT, n_steps=n_steps, weights=CostWeights(collision_penalty=7.0))
    res = ro.evaluate(policy.theta0)
    o = rec.calls[0][0][0]
    assert o["stop_reason"] == "contact" and o["contacts"] > 0
    # the first contact of a run that does not stop, at the same 1 ms step
    sim = PandaSim("bucket", base=BASE)
    full = run_ds(sim, policy.with_theta(policy.theta0), x0, duration=(n_steps * 10 + 1) * sim.dt, k_p=1000.0,
                  max_acceleration=ACC)
    first = int(np.flatnonzero(full["contacts_per_step"])[0])
    t_c = -(-first // 10)
    assert 0 < t_c < n_steps and o["stop_step"] == t_c
    X = o["x"]
    np.testing.assert_allclose(X[:t_c], full["x"][:first:10], atol=1e-12)
    np.testing.assert_allclose(X[t_c:], np.broadcast_to(full["x"][first], X[t_c:].shape), atol=1e-12)
    # counted and costed: C (1 + (T - t_c) / T), and the running costs stop there
    assert res.collided[0, 0] and res.contact[0, 0] and not res.violation[0, 0]
    assert res.collision_step[0, 0] == t_c
    assert res.raw_components["collision"][0] == pytest.approx(7.0 * (1 + (n_steps - t_c) / n_steps))
    assert res.raw_components["velocity"][0] == pytest.approx(np.sum(np.linalg.norm(np.diff(X, axis=0), axis=1)))


def test_a_sample_that_violates_stability_is_not_run():
    policy = linear_policy([0.35, 0.1, 0.3])
    rec = Recorder("empty")
    ro = ExecutedRollouts(policy, [0.3, 0.0, 0.35], rec, dt=DT, n_steps=5)
    bad = -policy.theta0  # A = +2 I: unstable
    res = ro.evaluate(np.array([bad]))
    assert rec.calls == [[]] and res.total[0] == np.inf and res.n_unstable == 1


def test_a_limit_violation_stops_the_rollout_like_a_contact():
    goal, x0 = np.array([0.35, 0.1, 0.3]), np.array([0.1, -0.3, 0.45])
    policy = linear_policy(goal, rate=40.0)  # some 16 m/s at the start: the ramp reaches the joints' limits
    rec = Recorder("empty")
    res = ExecutedRollouts(policy, x0, rec, dt=DT, n_steps=50).evaluate(policy.theta0)
    o = rec.calls[0][0][0]
    assert o["stop_reason"] is not None and ("speed" in o["stop_reason"] or "torque" in o["stop_reason"])
    assert 0 < o["stop_step"] < 50
    assert res.collided[0, 0] and res.violation[0, 0] and not res.contact[0, 0]
    assert res.raw_components["collision"][0] > 0
    # the same sample without the limit checks runs to the end
    sim = PandaSim("empty", base=BASE)
    full = run_ds(sim, policy.with_theta(policy.theta0), x0, duration=0.501, k_p=1000.0, max_acceleration=ACC,
                  qdot_max=np.inf)
    assert full["stop_step"] is None and len(full["x"]) == 501


# --- the config key and the improvement loop ------------------------------------------------------------------

from dspolicy._cliutil import attach_arm  # noqa: E402
from dspolicy.improve import ImprovementRun  # noqa: E402
from dspolicy.improve.config import build_task  # noqa: E402
from dspolicy.improve.presets import preset  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUCKET_MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")


def tiny_bucket_doc(updates=2):
    """The bucket from the sphere model's result, on the arm: 2 starts, a 0.8 s horizon, 2 x 3 rollouts."""
    doc = preset("bucket")
    doc["model"] = {"path": BUCKET_MODEL}
    doc["task"].update(starts=[[0.15, 0.0, 0.3], [0.1, 0.15, 0.3]], n_steps=80, test_starts=[[0.2, -0.1, 0.3]],
                       rollouts="panda")
    doc["optimizer"].update(popsize=3, updates=updates, speed="imitated")
    return doc


def _history(run):
    return [{k: v for k, v in row.items()} for row in run.history]


@pytest.mark.slow  # some 30 arm rollouts of 0.8 s
def test_an_improvement_run_on_the_arm_resumes_exactly(tmp_path):
    task = attach_arm(build_task(tiny_bucket_doc()))
    run = ImprovementRun(task, str(tmp_path / "a"))
    result = run.run()
    assert result["rollouts"] == 6 and result["updates"] == 2 and result["n_steps"] == 80
    assert set(result["test_starts"]) >= {"n", "collisions", "goal_error", "success"}
    # the arm ran every sample and every mean: 2 x (3 + 1) x 2 starts, then the result and the test start
    assert task.executor.n_rollouts >= 2 * (3 + 1) * 2 + 2 + 1
    # an interrupted run resumed gives the same history (the arm's rollouts are deterministic)
    first = ImprovementRun(attach_arm(build_task(tiny_bucket_doc(updates=1))), str(tmp_path / "b"))
    first.run()
    task_b = attach_arm(build_task(tiny_bucket_doc()))
    again = ImprovementRun(task_b, str(tmp_path / "b")).open(resume=True)
    again.run()
    again.close()
    assert _history(again) == _history(run)
