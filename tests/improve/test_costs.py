"""Tests of dspolicy.improve.costs: weights, the reference definitions, the JAX pieces, user costs.

docs/method.md, section 3.3.  ``reference_costs`` (numpy) is checked here against closed forms
of straight lines and hand-computed sums; it is then the oracle for the compiled rollout kernels
(tests/improve/test_rollout.py).  ``stack_components`` is the one place the component order is
built: it is checked against ``COMPONENTS``, ``CostWeights.vector`` and ``reference_costs``.
"""

import numpy as np
import pytest

from dspolicy._jax import jnp
from dspolicy.improve.costs import (
    COMPONENTS,
    CostWeights,
    collision_component,
    collision_penalty_default,
    evaluate_user_costs,
    nonfinite_to_inf,
    normalize_user_costs,
    reference_costs,
    stack_components,
    via_sq_dists,
)


def test_weights_defaults_are_the_obstacle_task_alphas():
    w = CostWeights()
    assert (w.acceleration, w.velocity, w.control) == (1e-5, 0.1, 1e-3)
    assert (w.terminal, w.via_point, w.collision, w.collision_penalty) == (1.0, 1.0, 1.0, None)
    assert w == CostWeights.obstacle_task()
    assert CostWeights.obstacle_task(velocity=0.5).velocity == 0.5
    v = CostWeights.via_point_task()
    assert (v.acceleration, v.velocity, v.control) == (1e-3, 0.0, 1e-6)
    assert CostWeights(terminal=2.0).vector().tolist() == [2.0, 1.0, 1e-5, 0.1, 1e-3, 1.0, 0.0]
    assert list(COMPONENTS) == ["terminal", "via_point", "acceleration", "velocity", "control", "collision",
                                "imitation"]
    assert w.imitation == 0.0  # raw costs are the paper's: no imitation term


@pytest.mark.parametrize("field", ["terminal", "via_point", "acceleration", "velocity", "control", "collision",
                                   "imitation", "collision_penalty"])
def test_negative_weight_names_the_field(field):
    with pytest.raises(ValueError, match=f"'{field}'"):
        CostWeights(**{field: -1.0})
    with pytest.raises(ValueError, match=f"'{field}'"):
        CostWeights(**{field: np.nan})
    assert getattr(CostWeights(**{field: 3}), field) == 3.0  # ints become floats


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
    assert list(c) == list(COMPONENTS)
    # a collision at step 20: running costs stop there, penalty by the remaining fraction
    c2 = reference_costs(traj, xdot, goal, dt, None, collided=True, collision_step=20, penalty=10.0)
    assert c2["velocity"] == pytest.approx(2.0 * 20 * dt)
    assert c2["control"] == pytest.approx(0.5 * 4.0 * 20 * dt)
    assert c2["collision"] == pytest.approx(10.0 * (1 + 30 / 50))
    assert c2["via_point"] == 0.0
    # starting inside (t_c = 0): no running cost at all, the full penalty twice
    c0 = reference_costs(traj, xdot, goal, dt, None, collided=True, collision_step=0, penalty=10.0)
    assert (c0["velocity"], c0["control"], c0["acceleration"]) == (0.0, 0.0, 0.0)
    assert c0["collision"] == pytest.approx(20.0)


def test_reference_acceleration_sums_consecutive_differences():
    dt = 0.5
    xdot = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    traj = np.zeros((4, 2))
    c = reference_costs(traj, xdot, np.zeros(2), dt)
    # T = 3 commands: |0| + |(-1, 1)|, no jump from rest at t = 0 and none to the final zero
    assert c["acceleration"] == pytest.approx(np.sqrt(2.0) * dt)


def test_collision_penalty_default():
    assert collision_penalty_default([[3.0, 4.0], [0.0, 1.0]], [0.0, 0.0]) == pytest.approx(25e3)
    assert collision_penalty_default([[1.0, 1.0]], [1.0, 1.0]) == 1e3
    assert collision_penalty_default([2.0, 1.0], [1.0, 1.0]) == pytest.approx(1e3)  # one start as (d,)


def test_nonfinite_to_inf():
    out = nonfinite_to_inf(np.array([1.0, np.nan, -np.inf, 2.0]), np.array([True, True, True, False]))
    assert out.tolist() == [1.0, np.inf, np.inf, np.inf]
    out_j = nonfinite_to_inf(jnp.array([1.0, np.nan, 3.0]), jnp.array([True, True, True]), jnp.array([True] * 3))
    assert np.asarray(out_j).tolist() == [1.0, np.inf, 3.0]


# --------------------------------------------------------------------------
# the JAX pieces of the rollout kernels
# --------------------------------------------------------------------------

def test_via_sq_dists():
    x = np.array([[0.0, 0.0], [1.0, 2.0], [-1.0, 0.5]])
    via = np.array([[1.0, 0.0], [0.0, 2.0]])
    expect = [[1.0, 4.0], [4.0, 1.0], [4.25, 3.25]]
    np.testing.assert_allclose(np.asarray(via_sq_dists(jnp.asarray(x), jnp.asarray(via))), expect, rtol=1e-15)


def test_collision_component_closed_form():
    collided = jnp.array([True, True, False, True])
    step = jnp.array([0, 25, 40, 100])
    out = np.asarray(collision_component(collided, step, 100, 7.0))
    np.testing.assert_allclose(out, [14.0, 7.0 * 1.75, 0.0, 7.0], rtol=1e-15)


def test_stack_components_rows_are_the_components_in_order():
    """Distinct inputs per component: row i of the stack is COMPONENTS[i], so vector() weighs it."""
    goal = jnp.array([1.0, 2.0])
    x_final = jnp.array([[1.0, 2.0], [4.0, 6.0]])  # terminal 0 and 25
    vmin = jnp.array([[0.5, 0.25], [0.0, 0.0]])
    running = jnp.array([[1.0, 2.0], [10.0, 20.0], [100.0, 200.0], [1000.0, 2000.0]])
    collision = jnp.array([0.0, 3.0])
    ref_min = jnp.array([[1.0, 3.0], [0.0, 0.5]])  # mean over the reference points: 2 and 0.25
    out = np.asarray(stack_components(goal, x_final, vmin, running, 0.1, collision, ref_min, 50))
    expect = {"terminal": [0.0, 25.0], "via_point": [0.75, 0.0], "acceleration": [0.1, 0.2],
              "velocity": [1.0, 2.0], "control": [10.0, 20.0], "collision": [0.0, 3.0],
              "imitation": [1000.0 / 50 + 2.0, 2000.0 / 50 + 0.25]}
    assert out.shape == (len(COMPONENTS), 2)
    for i, name in enumerate(COMPONENTS):
        np.testing.assert_allclose(out[i], expect[name], rtol=1e-14, err_msg=name)
    w = CostWeights(terminal=2.0, via_point=3.0, acceleration=5.0, velocity=7.0, control=11.0, collision=13.0,
                    imitation=17.0)
    total = w.vector() @ out
    hand = [3.0 * 0.75 + 5.0 * 0.1 + 7.0 * 1.0 + 11.0 * 10.0 + 17.0 * 22.0,
            2.0 * 25.0 + 5.0 * 0.2 + 7.0 * 2.0 + 11.0 * 20.0 + 13.0 * 3.0 + 17.0 * 40.25]
    np.testing.assert_allclose(total, hand, rtol=1e-14)


def test_stack_components_agrees_with_reference_costs():
    """The running sums of a random rollout fed through stack_components give reference_costs."""
    rng = np.random.default_rng(0)
    T, d, dt = 30, 3, 0.05
    xdot = rng.standard_normal((T + 1, d))
    xdot[-1] = 0.0
    traj = np.cumsum(np.vstack([rng.standard_normal((1, d)), dt * xdot[:-1]]), axis=0)
    goal, via = rng.standard_normal(d), rng.standard_normal((2, d))
    path = rng.standard_normal((7, d))
    ref = reference_costs(traj, xdot, goal, dt, via, collided=True, collision_step=T, penalty=4.0, reference=path)
    v = xdot[:T]
    # the polyline's nearest points by brute force: 2001 points on each segment
    u = np.linspace(0.0, 1.0, 2001)[:, None, None]
    dense = (path[:-1] + u * (path[1:] - path[:-1])).reshape(-1, d)
    nearest = [float(np.min(np.sum((dense - x) ** 2, axis=1))) for x in traj[:T]]
    running = np.array([[np.sum(np.linalg.norm(np.diff(v, axis=0), axis=1))], [np.sum(np.linalg.norm(v, axis=1))],
                        [0.5 * np.sum(v * v)], [np.sum(nearest)]])
    vmin = np.min(np.sum((traj[:, None] - via[None]) ** 2, axis=-1), axis=0)[None]
    # each reference point's squared distance to the rollout's polyline, densely sampled like the path's
    dense_traj = (traj[:-1] + u * (traj[1:] - traj[:-1])).reshape(-1, d)
    ref_min = np.array([[float(np.min(np.sum((dense_traj - r) ** 2, axis=1))) for r in path]])
    coll = collision_component(jnp.array([True]), jnp.array([T]), T, 4.0)
    out = np.asarray(stack_components(jnp.asarray(goal), jnp.asarray(traj[-1:]), jnp.asarray(vmin),
                                      jnp.asarray(running), dt, coll, jnp.asarray(ref_min), T))[:, 0]
    np.testing.assert_allclose(out[:-1], [ref[c] for c in COMPONENTS[:-1]], rtol=1e-12)
    assert out[-1] == pytest.approx(ref["imitation"], rel=1e-5)  # the dense sampling's error


# --------------------------------------------------------------------------
# user costs
# --------------------------------------------------------------------------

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
    xdots[0, 1] = 2.0
    out = evaluate_user_costs(normalize_user_costs([speed, lambda tr, xd: {"n": len(tr), "s": "x"}]), trajs, xdots)
    assert set(out) == {"speed", "n", "s"}
    np.testing.assert_array_equal(out["speed"], [[10.0, 20.0, 10.0], [10.0, 10.0, np.inf]])
    assert np.all(out["n"] == 5.0) and np.all(out["s"] == np.inf)
    with pytest.raises(ValueError, match="built-in"):
        evaluate_user_costs([("u", lambda tr, xd: {"terminal": 1.0})], trajs, xdots)
