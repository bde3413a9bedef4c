"""Obstacle growth: the obstacles start eroded to the initial path's depth in them and grow to full size
over the first updates of each restart (docs/method.md, section 3.9).

Oracles: the depth computed in the test from the rollout's states and the sphere's own distance, and the
schedule written out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
from improve_support import saved_hand_model, small_config

from dspolicy._jax import jnp
from dspolicy.improve import DSPolicy, Rollouts, Sphere, build_task
from dspolicy.improve.obstacles import Box, pair_clearance
from dspolicy.improve.run import ImprovementRun


def line_policy():
    """``xdot = -x`` in 2-D: from (2, 0) straight along the x axis to the goal at 0."""
    return DSPolicy([1.0], [[0.0, 0.0]], [np.eye(2)], [-np.eye(2)], [0.0, 0.0])


def test_the_path_depth_is_how_far_the_initial_path_enters_each_obstacle():
    pol = line_policy()
    obstacles = [Sphere([1.0, 0.05], 0.2), Sphere([1.0, 1.0], 0.2)]  # the second is off the path
    ro = Rollouts(pol, [[2.0, 0.0]], dt=0.01, n_steps=400, obstacles=obstacles)
    free = Rollouts(pol, [[2.0, 0.0]], dt=0.01, n_steps=400).trajectories(pol.theta0)[0, 0]  # (T+1, d)
    step = np.max(np.linalg.norm(np.diff(free, axis=0), axis=1))  # the swept test's resolution
    depth = [-float(np.min(np.linalg.norm(free - ob.center, axis=1) - ob.radius)) for ob in obstacles]
    np.testing.assert_allclose(ro.path_depths, [depth[0] + step, 0.0], rtol=1e-12)
    assert depth[0] == pytest.approx(0.15, abs=0.01) and depth[1] < 0


def test_at_growth_zero_the_initial_policy_clears_the_obstacles_and_at_one_it_does_not():
    pol = line_policy()
    ro = Rollouts(pol, [[2.0, 0.0], [0.0, 2.0]], dt=0.01, n_steps=400, obstacles=[Sphere([1.0, 0.0], 0.2)])
    full = ro.evaluate(pol.theta0)
    assert full.collided.tolist() == [[True, False]]
    assert ro.evaluate(pol.theta0, growth=0.0).collided.tolist() == [[False, False]]
    half = ro.evaluate(pol.theta0, growth=0.5)  # the sphere's radius is 0.1: the path still enters it
    assert half.collided.tolist() == [[True, False]]
    assert half.collision_step[0, 0] > full.collision_step[0, 0]  # it reaches the smaller sphere later
    with pytest.raises(ValueError, match="growth"):
        ro.evaluate(pol.theta0, growth=1.5)


def test_the_schedule_rises_over_the_first_updates_and_the_mean_sees_the_full_obstacles(tmp_path):
    path = saved_hand_model(tmp_path)
    plain = build_task(small_config(path, via_points=[])).fit()
    ro = plain.make_rollouts(plain.make_policy("paper"))
    X = ro.trajectories(ro.policy.theta0)[0, 0]  # the imitated path from the first start
    centre = X[len(X) // 4]
    doc = small_config(path, via_points=[], obstacles=[{"type": "sphere", "center": centre.tolist(), "radius": 0.05}])
    doc["optimizer"].update({"updates": 20, "obstacle_growth": 0.2, "restarts": 0})
    run = ImprovementRun(build_task(doc), None)
    run.run()
    growth = [row["growth"] for row in run.history]
    assert growth == pytest.approx([0.0, 0.25, 0.5, 0.75] + [1.0] * (len(growth) - 4))  # ceil(0.2 * 20) = 4
    assert run.rollouts.path_depths[0] > 0  # the hand model's path runs through the sphere
    # the history's mean rows are evaluated with the task's obstacles: the same numbers as a fresh evaluation
    mean = np.asarray(run.optimizer.mean)
    again = run.rollouts.evaluate(mean[None])
    assert run.history[-1]["cost_mean"] == pytest.approx(float(again.total[0]), rel=1e-12)


@pytest.mark.parametrize("case", ["no growth", "no obstacle on the path"])
def test_without_growth_every_update_sees_the_full_obstacles(tmp_path, case):
    obstacles = [{"type": "sphere", "center": [-0.5, -0.5], "radius": 0.1}]  # away from both starts' paths
    doc = small_config(saved_hand_model(tmp_path), obstacles=obstacles)
    doc["optimizer"].update({"updates": 4, "obstacle_growth": 0.0 if case == "no growth" else 0.5})
    run = ImprovementRun(build_task(doc), None)
    run.run()
    assert [row["growth"] for row in run.history] == [1.0] * 4
    assert np.all(np.isfinite([row["cost_best"] for row in run.history]))


def test_the_pair_clearance_is_the_same_in_numpy_and_jax():
    """path_depths computes the clearance in numpy, the kernels in JAX: one function, two array modules."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.0, 1.0, (50, 3))
    for ob in (Sphere([0.1, 0.0, 0.2], 0.3), Box([0.0, 0.2, 0.0], [0.2, 0.3, 0.1])):
        params = np.concatenate([ob.params(), [0.0, 0.0, 0.1, 0.05]])  # a tool sphere at offset (0, 0, 0.1)
        ours = pair_clearance(ob.kind, params, x, np)
        np.testing.assert_allclose(np.asarray(pair_clearance(ob.kind, jnp.asarray(params), jnp.asarray(x))), ours,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ours, ob.sdf_numpy(x + [0.0, 0.0, 0.1]) - 0.05, rtol=1e-12, atol=1e-12)
