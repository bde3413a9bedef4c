"""Tests of dspolicy.costs: weights, the reference cost definitions, user costs."""

import numpy as np
import pytest

from dspolicy.improve.costs import (COMPONENTS, CostWeights, collision_penalty_default, evaluate_user_costs,
                            nonfinite_to_inf, normalize_user_costs, reference_costs)


def test_weights_defaults_are_the_obstacle_task_alphas():
    w = CostWeights()
    assert (w.acceleration, w.velocity, w.control) == (1e-5, 0.1, 1e-3)
    assert w == CostWeights.obstacle_task()
    v = CostWeights.via_point_task()
    assert (v.acceleration, v.velocity, v.control) == (1e-3, 0.0, 1e-6)
    assert CostWeights(terminal=2.0).vector().tolist() == [2.0, 1.0, 1e-5, 0.1, 1e-3, 1.0]
    assert list(COMPONENTS) == ["terminal", "via_point", "acceleration", "velocity", "control", "collision"]


@pytest.mark.parametrize("field", ["terminal", "via_point", "acceleration", "velocity", "control", "collision",
                                   "collision_penalty"])
def test_negative_weight_names_the_field(field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        CostWeights(**{field: -1.0})
    with pytest.raises(ValueError, match=f"'{field}'"):
        CostWeights(**{field: np.nan})


def test_weights_from_dict():
    assert CostWeights.from_dict({"terminal": 3}).terminal == 3.0
    assert CostWeights.from_dict(None) == CostWeights()
    with pytest.raises(ValueError, match="unknown cost weight.*'jerk'"):
        CostWeights.from_dict({"jerk": 1.0})
    with pytest.raises(ValueError, match="'velocity'"):
        CostWeights.from_dict({"velocity": "fast"})
    assert CostWeights.from_dict(CostWeights(collision_penalty=5.0).as_dict()).collision_penalty == 5.0


def test_reference_costs_of_a_straight_line_at_constant_speed():
    # x_t = x_0 + t dt u, for T steps at speed 2 along u
    T, dt = 50, 0.1
    u = np.array([0.6, 0.8])
    x0 = np.array([1.0, 1.0])
    t = np.arange(T + 1)
    traj = x0 + (t * dt * 2.0)[:, None] * u
    xdot = np.tile(2.0 * u, (T + 1, 1))
    xdot[-1] = 0.0
    goal = traj[-1] + np.array([0.3, -0.4])
    via = np.array([traj[10] + np.array([-0.8, 0.6]) * 0.05, traj[40]])  # 0.05 off the line, on it
    c = reference_costs(traj, xdot, goal, dt, via)
    assert c["terminal"] == pytest.approx(0.25)
    assert c["via_point"] == pytest.approx(0.05**2)
    assert c["acceleration"] == pytest.approx(0.0, abs=1e-12)
    assert c["velocity"] == pytest.approx(2.0 * T * dt)  # the path length
    assert c["control"] == pytest.approx(0.5 * 4.0 * T * dt)
    assert c["collision"] == 0.0
    # a collision at step 20: running costs stop there, penalty by the remaining fraction
    c2 = reference_costs(traj, xdot, goal, dt, None, collided=True, collision_step=20, penalty=10.0)
    assert c2["velocity"] == pytest.approx(2.0 * 20 * dt)
    assert c2["collision"] == pytest.approx(10.0 * (1 + 30 / 50))
    assert c2["via_point"] == 0.0


def test_reference_acceleration_sums_consecutive_differences():
    dt = 0.5
    xdot = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    traj = np.zeros((4, 2))
    c = reference_costs(traj, xdot, np.zeros(2), dt)
    assert c["acceleration"] == pytest.approx(np.sqrt(2.0) * dt)


def test_collision_penalty_default():
    assert collision_penalty_default([[3.0, 4.0], [0.0, 1.0]], [0.0, 0.0]) == pytest.approx(25e3)
    assert collision_penalty_default([[1.0, 1.0]], [1.0, 1.0]) == 1e3


def test_nonfinite_to_inf():
    out = nonfinite_to_inf(np.array([1.0, np.nan, -np.inf, 2.0]), np.array([True, True, True, False]))
    assert out.tolist() == [1.0, np.inf, np.inf, np.inf]


def test_user_costs_normalization_and_evaluation():
    def speed(traj, xdot):
        return float(np.abs(xdot).sum())

    assert [n for n, _ in normalize_user_costs(speed)] == ["speed"]
    assert [n for n, _ in normalize_user_costs({"a": speed, "b": speed})] == ["a", "b"]
    assert normalize_user_costs(None) == []
    with pytest.raises(ValueError, match="not callable"):
        normalize_user_costs({"a": 3})
    with pytest.raises(ValueError, match="clashes"):
        normalize_user_costs({"collision": speed})
    with pytest.raises(ValueError, match="two user costs"):
        normalize_user_costs([speed, speed])
    trajs = np.zeros((2, 3, 5, 2))
    xdots = np.ones((2, 3, 5, 2))
    xdots[1, 2, 0, 0] = np.inf
    out = evaluate_user_costs(normalize_user_costs([speed, lambda tr, xd: {"n": len(tr), "s": "x"}]), trajs, xdots)
    assert out["speed"].shape == (2, 3)
    assert out["speed"][0, 0] == 10.0 and out["speed"][1, 2] == np.inf
    assert np.all(out["n"] == 5.0) and np.all(out["s"] == np.inf)
    with pytest.raises(ValueError, match="built-in"):
        evaluate_user_costs([("u", lambda tr, xd: {"terminal": 1.0})], trajs, xdots)
