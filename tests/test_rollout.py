"""Tests of dspolicy.rollout: batched Euler rollouts, collisions, costs in closed form.

Compilation dominates the run time here, so the tests share a few shapes:
``n_steps`` is 200 (or 60) and the scan is not unrolled.
"""

import numpy as np
import pytest

from dspolicy.improve.costs import CostWeights, reference_costs
from dspolicy.improve.obstacles import Box, Sphere
from dspolicy.improve.policy import DSPolicy
from dspolicy.improve.rollout import Rollouts

T = 200
DT = 0.01


def linear_policy(d=2, goal=None, mode="paper", eps=1e-2):
    """K = 1, A = -I: ``x_t = x_g + (1 - dt)^t (x_0 - x_g)`` under Euler."""
    goal = np.zeros(d) if goal is None else np.asarray(goal, float)
    return DSPolicy(np.ones(1), goal[None], np.eye(d)[None], -np.eye(d)[None], goal, mode=mode, eps=eps)


def mixture_policy(K=3, d=2, seed=0):
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((K, d, d))
    W = rng.standard_normal((K, d, d))
    A = -(L @ np.swapaxes(L, 1, 2) + 0.5 * np.eye(d)) + (W - np.swapaxes(W, 1, 2))
    means = rng.standard_normal((K, d))
    covs = np.stack([0.5 * np.eye(d)] * K)
    return DSPolicy(rng.dirichlet(np.ones(K)), means, covs, A, np.zeros(d))


def closed_form(x0, goal, t):
    t = np.asarray(t)[..., None]
    return goal + (1 - DT) ** t * (x0 - goal)


def test_linear_ds_matches_closed_form_and_cost_formulas():
    goal = np.array([0.5, -1.0])
    pol = linear_policy(goal=goal)
    x0 = np.array([2.0, 1.0])
    e0 = np.linalg.norm(x0 - goal)
    via = closed_form(x0, goal, 37) + np.array([0.0, 0.02])  # off the path by 0.02, above sample 37
    w = CostWeights(terminal=1.0, via_point=2.0, acceleration=0.5, velocity=0.25, control=3.0, collision=1.0)
    ro = Rollouts(pol, x0, dt=DT, n_steps=T, via_points=via, weights=w, unroll=1)
    traj = ro.trajectories(pol.theta0)
    assert traj.shape == (1, 1, T + 1, 2)
    np.testing.assert_allclose(traj[0, 0], closed_form(x0, goal, np.arange(T + 1)), rtol=0, atol=1e-13)
    res = ro.evaluate(pol.theta0)
    r = 1 - DT
    raw = res.raw_components
    np.testing.assert_allclose(res.final[0, 0], closed_form(x0, goal, T), atol=1e-13)
    np.testing.assert_allclose(raw["terminal"], r ** (2 * T) * e0**2, rtol=1e-10)
    np.testing.assert_allclose(raw["velocity"], e0 * (1 - r**T), rtol=1e-12)  # the path length
    np.testing.assert_allclose(raw["acceleration"], DT * e0 * (1 - r ** (T - 1)), rtol=1e-10)
    np.testing.assert_allclose(raw["control"], 0.5 * e0**2 * DT * (1 - r ** (2 * T)) / (1 - r**2), rtol=1e-10)
    assert raw["collision"] == 0.0
    # the perpendicular offset of 0.02 is small next to the spacing of samples near step 37
    d37 = np.linalg.norm(via - traj[0, 0], axis=1)
    np.testing.assert_allclose(raw["via_point"], d37.min() ** 2, rtol=1e-12)
    np.testing.assert_allclose(res.via_point_errors, [[d37.min()]], rtol=1e-12)
    # weighted components sum to the total
    for name, weight in [("terminal", 1.0), ("via_point", 2.0), ("acceleration", 0.5), ("velocity", 0.25),
                         ("control", 3.0)]:
        np.testing.assert_allclose(res.components[name], weight * raw[name], rtol=1e-14)
    np.testing.assert_allclose(res.total, sum(res.components.values()), rtol=1e-12)
    np.testing.assert_allclose(res.goal_error, [[r**T * e0]], rtol=1e-10)
    assert res.stable.tolist() == [True] and res.finite.tolist() == [True]
    assert res.collision_step.tolist() == [[-1]]


def test_collision_freezes_the_state_at_the_first_step_inside():
    pol = linear_policy()
    x0 = np.array([1.0, 0.0])
    xs = closed_form(x0, np.zeros(2), np.arange(T + 1))
    ob = Sphere([0.5, 0.0], 0.1)  # the path crosses x = 0.6 .. 0.4
    t_c = int(np.argmax(np.linalg.norm(xs - ob.center, axis=1) < 0.1))
    assert 0 < t_c < T
    w = CostWeights(collision_penalty=100.0)
    ro = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[ob], weights=w, unroll=1)
    res = ro.evaluate(pol.theta0)
    assert res.collided.tolist() == [[True]]
    assert res.collision_step.tolist() == [[t_c]]
    np.testing.assert_allclose(res.final[0, 0], xs[t_c], atol=1e-13)
    traj = ro.trajectories(pol.theta0)[0, 0]
    np.testing.assert_allclose(traj[t_c:], np.broadcast_to(xs[t_c], (T + 1 - t_c, 2)), atol=1e-13)
    raw = res.raw_components
    np.testing.assert_allclose(raw["terminal"], np.sum(xs[t_c] ** 2), rtol=1e-12)  # where it stopped
    np.testing.assert_allclose(raw["velocity"], 1.0 - (1 - DT) ** t_c, rtol=1e-12)  # no running cost after
    np.testing.assert_allclose(raw["collision"], 100.0 * (1 + (T - t_c) / T), rtol=1e-12)
    assert res.total[0] > 100.0


def test_colliding_later_costs_less():
    pol = linear_policy()
    x0 = np.array([[1.0, 0.0]])
    early = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Box([0.85, 0.0], [0.05, 0.5])], unroll=1)
    late = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Box([0.3, 0.0], [0.05, 0.5])], unroll=1)
    e, l_ = early.evaluate(pol.theta0), late.evaluate(pol.theta0)
    assert 0 < e.collision_step[0, 0] < l_.collision_step[0, 0]
    assert e.components["collision"][0] > l_.components["collision"][0] > 0


def test_start_inside_an_obstacle_collides_at_step_zero():
    pol = linear_policy()
    ro = Rollouts(pol, [[1.0, 0.0], [0.0, 2.0]], dt=DT, n_steps=T, obstacles=[Sphere([1.0, 0.0], 0.2)], unroll=1)
    res = ro.evaluate(pol.theta0)
    assert res.collision_step.tolist() == [[0, -1]]
    np.testing.assert_array_equal(res.final[0, 0], [1.0, 0.0])
    assert res.raw_components["velocity"][0] == pytest.approx(0.5 * (2.0 * (1 - (1 - DT) ** T)))


def test_default_collision_penalty_scales_with_the_workspace():
    pol = linear_policy()
    ro = Rollouts(pol, [[3.0, 4.0], [1.0, 0.0]], dt=DT, n_steps=T, unroll=1)
    assert ro.collision_penalty == pytest.approx(1e3 * 25.0)


def test_nan_producing_theta_gives_inf_total_without_raising():
    pol = mixture_policy()
    bad = pol.theta0.copy()
    bad[:4] = 1e200  # unstable and huge: overflows within a few steps
    nan = pol.theta0.copy()
    nan[3] = np.nan
    ro = Rollouts(pol, [[1.0, 1.0], [-1.0, 0.5]], dt=DT, n_steps=T, obstacles=[Sphere([5.0, 5.0], 0.1)], unroll=1)
    res = ro.evaluate(np.stack([pol.theta0, bad, nan]))
    assert np.isfinite(res.total[0])
    assert res.total[1] == np.inf and res.total[2] == np.inf
    assert res.finite.tolist() == [True, False, False]
    assert res.stable.tolist() == [True, False, False]
    assert np.all(np.isfinite(res.total_per_start[0]))


def test_batched_equals_a_loop_over_members_and_starts_are_averaged():
    pol = mixture_policy()
    rng = np.random.default_rng(1)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.5 * rng.standard_normal((4, pol.n_params)))
    starts = np.array([[1.0, 1.0], [-1.5, 0.5], [0.2, -2.0]])
    obs = [Sphere([0.6, 0.6], 0.2)]
    via = np.array([[0.5, -0.5]])
    w = CostWeights(collision_penalty=50.0)  # the default depends on the starts
    ro = Rollouts(pol, starts, dt=DT, n_steps=T, obstacles=obs, via_points=via, weights=w, unroll=1)
    res = ro.evaluate(X)
    assert res.collided.any()
    assert res.total.shape == (4,) and res.collided.shape == (4, 3) and res.final.shape == (4, 3, 2)
    assert res.via_point_errors.shape == (4, 1) and res.goal_error.shape == (4, 3)
    for p in range(4):
        one = ro.evaluate(X[p])
        np.testing.assert_allclose(one.total, res.total[p:p + 1], rtol=1e-12)
        np.testing.assert_allclose(one.final[0], res.final[p], rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(one.collision_step[0], res.collision_step[p])
        for s in range(3):
            single = Rollouts(pol, starts[s], dt=DT, n_steps=T, obstacles=obs, via_points=via, weights=w, unroll=1)
            np.testing.assert_allclose(single.evaluate(X[p]).total, res.total_per_start[p, s], rtol=1e-12)
    np.testing.assert_allclose(res.total, res.total_per_start.mean(axis=1), rtol=1e-14)
    for name, v in res.components_per_start.items():
        np.testing.assert_allclose(res.components[name], v.mean(axis=1), rtol=1e-14)
    # via-point error: the worst start
    traj = ro.trajectories(X)
    dmin = np.linalg.norm(traj - via[0], axis=-1).min(axis=2)
    np.testing.assert_allclose(res.via_point_errors[:, 0], dmin.max(axis=1), rtol=1e-12)


def test_jax_costs_match_the_numpy_reference():
    pol = mixture_policy(seed=3)
    rng = np.random.default_rng(2)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.5 * rng.standard_normal((3, pol.n_params)))
    starts = np.array([[1.0, 1.0], [-1.5, 0.5]])
    via = np.array([[0.5, -0.5], [0.0, 0.3]])
    obs = [Sphere([0.6, 0.6], 0.25), Box([-0.8, 0.3], [0.1, 0.1])]
    ro = Rollouts(pol, starts, dt=DT, n_steps=T, obstacles=obs, via_points=via, unroll=1,
                  weights=CostWeights(acceleration=1.0, velocity=1.0, control=1.0))
    res = ro.evaluate(X)
    trajs, xdots = ro.trajectories(X, return_velocities=True)
    assert xdots.shape == trajs.shape == (3, 2, T + 1, 2)
    np.testing.assert_allclose(trajs[..., -1, :], res.final, rtol=1e-12)
    for p in range(3):
        for s in range(2):
            ref = reference_costs(trajs[p, s], xdots[p, s], pol.attractor, DT, via,
                                  collided=res.collided[p, s], collision_step=res.collision_step[p, s],
                                  penalty=ro.collision_penalty)
            for name, v in ref.items():
                np.testing.assert_allclose(res.components_per_start[name][p, s], v, rtol=1e-10, atol=1e-14)
    # the numpy velocity of the policy is what the rollout applied
    np.testing.assert_allclose(xdots[0, 0, 0], pol.velocity(X[0], starts[:1])[0], rtol=1e-12)


def test_user_costs_are_added_under_their_names():
    pol = linear_policy()
    x0 = np.array([1.0, 0.0])

    def max_speed(traj, xdot):
        return float(np.max(np.linalg.norm(xdot, axis=1)))

    def extras(traj, xdot):
        return {"lowest_y": float(traj[:, 1].min()), "bad": np.nan}

    ro = Rollouts(pol, x0, dt=DT, n_steps=60, user_costs=[max_speed, extras], unroll=1)
    res = ro.evaluate(pol.theta0)
    assert res.components["max_speed"][0] == pytest.approx(1.0)
    assert res.components["lowest_y"][0] == 0.0
    assert res.components["bad"][0] == np.inf
    assert res.total[0] == np.inf
    ro2 = Rollouts(pol, x0, dt=DT, n_steps=60, user_costs={"speed": max_speed}, unroll=1)
    res2 = ro2.evaluate(pol.theta0)
    builtin = sum(v for k, v in res2.components.items() if k != "speed")
    np.testing.assert_allclose(res2.total, builtin + 1.0, rtol=1e-12)
    with pytest.raises(ValueError, match="clashes"):
        Rollouts(pol, x0, dt=DT, n_steps=60, user_costs={"terminal": max_speed})


def test_chart_mode_rollouts_and_recompile_free_obstacle_moves():
    pol = linear_policy(mode="chart")
    x0 = np.array([1.0, 0.0])
    a = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Sphere([0.5, 0.0], 0.1)], unroll=1).evaluate(pol.theta0)
    b = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Sphere([0.3, 0.0], 0.1)], unroll=1).evaluate(pol.theta0)
    assert a.collided[0, 0] and b.collided[0, 0]
    assert a.collision_step[0, 0] < b.collision_step[0, 0]


def test_bad_arguments():
    pol = linear_policy()
    with pytest.raises(ValueError, match="starts"):
        Rollouts(pol, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dt"):
        Rollouts(pol, np.zeros(2), dt=0.0)
    with pytest.raises(ValueError, match="n_steps"):
        Rollouts(pol, np.zeros(2), n_steps=0)
    with pytest.raises(ValueError, match="center has 3 entries"):
        Rollouts(pol, np.zeros(2), obstacles=[Sphere([0, 0, 0], 1.0)])
    with pytest.raises(ValueError, match="via_points"):
        Rollouts(pol, np.zeros(2), via_points=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="acceleration"):
        Rollouts(pol, np.zeros(2), weights={"acceleration": -1.0})


def test_a_fast_rollout_cannot_jump_over_a_thin_wall():
    """Both samples of a step lie outside a 2 mm wall, but the step crosses it."""
    from dspolicy.improve.obstacles import Box

    policy = linear_policy(d=2)
    wall = Box(center=[-0.5, 0.0], half_sizes=[0.001, 1.0])
    ro = Rollouts(policy, np.array([[-1.0, 0.0]]), dt=0.1, n_steps=50, obstacles=[wall])
    theta = policy.theta0[None]
    traj = ro.trajectories(theta)[0, 0]
    assert not np.any(wall.contains(traj[:3])), "no sample should fall inside the wall at this step size"
    res = ro.evaluate(theta)
    assert res.collided[0, 0]
    assert res.final[0, 0, 0] < -0.45  # stopped at (or just past) the wall, not at the goal


def test_tool_spheres_collide_where_the_point_passes():
    """A straight path 0.15 from a sphere's centre: the point is free; a tool sphere of radius 0.1 is not."""
    pol = linear_policy()
    x0 = np.array([1.0, 0.0])
    ob = Sphere([0.5, 0.15], 0.1)  # 0.05 clearance for the point
    free = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[ob], unroll=1).evaluate(pol.theta0)
    assert not free.collided.any()
    tool = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.06]]  # the point and a 6 cm sphere around it
    hit = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[ob], unroll=1, tool_spheres=tool).evaluate(pol.theta0)
    assert hit.collided.all()
    # first step where the sphere overlaps: |x - c| < 0.16 (exact, closed-form path)
    xs = closed_form(x0, np.zeros(2), np.arange(T + 1))
    t_c = int(np.argmax(np.linalg.norm(xs - ob.center, axis=1) < 0.16))
    assert hit.collision_step[0, 0] <= t_c  # the segment test may stop it a step early, never late
    assert hit.collision_step[0, 0] >= t_c - 1
    # an offset moves the sphere: a sphere 0.2 below the point (y = -0.2) never comes near
    off = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[ob], unroll=1,
                   tool_spheres=[[0.0, -0.2, 0.06]]).evaluate(pol.theta0)
    assert not off.collided.any()


def test_tool_sdf_closed_form_and_bad_spheres():
    from dspolicy.improve.obstacles import as_tool_spheres, tool_sdf

    ob = Sphere([0.0, 0.0, 0.0], 0.5)
    x = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    S = [[0.1, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0, 0.0]]
    # min(|x + o| - 0.5 - r) over the two spheres
    np.testing.assert_allclose(tool_sdf([ob], S, x), [min(1.1 - 0.7, 1.0 - 0.5), min(np.hypot(0.1, 2.0) - 0.7, 1.5)])
    for bad in ([[0.0, 0.0, 0.0, -0.1]], [[0.0, 0.0, 0.1]], [[np.nan, 0.0, 0.0, 0.1]], "x"):
        with pytest.raises(ValueError, match="tool sphere"):
            as_tool_spheres(bad, 3)
