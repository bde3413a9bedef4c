"""Tests of dspolicy.improve.rollout: batched Euler rollouts, collisions, costs, the shared base.

docs/method.md, sections 3.3 (rollouts and their costs) and 3.4 (the segment collision test).
The numpy ``reference_costs`` (tests/improve/test_costs.py) is the oracle of the compiled
kernel; closed forms of the linear DS ``x_t = x_g + (1 - dt)^t (x_0 - x_g)`` give exact
values.  What ``RolloutBase`` shares (argument checks, the batch layout, non-finite
parameters, the ``stable`` flags, the assembly of the result) is checked for both
``Rollouts`` and ``ImpedanceRollouts``; stability flags are judged by the eigenvalue oracle.

Compilation dominates the run time here, so the tests share a few shapes: ``n_steps`` is 200,
60 or 1, and the scan is not unrolled.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from improve_support import KINDS, hand_model, obstacles, oracle_stable, paper_A, points_near, unit

from dspolicy.improve.costs import COMPONENTS, CostWeights, reference_costs
from dspolicy.improve.impedance import IMPEDANCE_COMPONENTS, ImpedanceRollouts, stiffness_policy
from dspolicy.improve.obstacles import Box, Bucket, Cylinder, Sphere, tool_sdf
from dspolicy.improve.policy import DSPolicy
from dspolicy.improve.rollout import Rollouts, flatten_batch, pack_outcomes, unpack_outcomes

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


# --------------------------------------------------------------------------
# what RolloutBase shares, for both kinds of rollouts
# --------------------------------------------------------------------------

KB = (50.0, 2000.0)
SHARED_STEPS = 60
STARTS = np.array([[1.0, 0.9], [0.6, -0.4]])
VIA = np.array([[0.5, 0.3]])


def make_rollouts(kind, starts=STARTS, **kw):
    """``(policy, rollouts)`` of ``kind``: 60 steps, the shapes shared by the tests below."""
    kw.setdefault("n_steps", SHARED_STEPS)
    if kind == "kinematic":
        pol = mixture_policy()
        return pol, Rollouts(pol, starts, dt=kw.pop("dt", DT), unroll=1, **kw)
    pol = stiffness_policy(hand_model(d=2, K=3), KB, k0=300.0)
    return pol, ImpedanceRollouts(pol, starts, dt=kw.pop("dt", 1e-3), force=[0.0, 8.0], **kw)


@pytest.fixture(scope="module", params=["kinematic", "impedance"])
def kind(request):
    return request.param


@pytest.mark.parametrize("bad, match", [
    ({"starts": np.zeros((2, 3))}, "starts"),
    ({"starts": np.zeros((0, 2))}, "starts"),
    ({"starts": [[0.0, np.nan]]}, "starts"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -1e-3}, "dt"),
    ({"dt": np.nan}, "dt"),
    ({"n_steps": 0}, "n_steps"),
    ({"via_points": np.zeros((2, 3))}, "via_points"),
    ({"via_points": [[0.0, np.inf]]}, "via_points"),
])
def test_bad_arguments_are_rejected_by_both_kinds(kind, bad, match):
    with pytest.raises(ValueError, match=match):
        make_rollouts(kind, **bad)


def test_one_start_as_a_vector_and_no_via_points(kind):
    pol, ro = make_rollouts(kind, starts=STARTS[0])
    assert ro.starts.shape == (1, 2) and ro.n_starts == 1
    assert ro.via_points.shape == (0, 2)
    np.testing.assert_array_equal(ro.goal, pol.attractor)


def test_results_are_assembled_from_the_per_start_values(kind):
    """Means over starts, weights times raw values, goal and via-point errors from the paths."""
    pol, ro = make_rollouts(kind, via_points=VIA)
    rng = np.random.default_rng(0)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.2 * rng.standard_normal((3, pol.n_params)))
    res = ro.evaluate(X)
    names = COMPONENTS if kind == "kinematic" else IMPEDANCE_COMPONENTS
    assert list(res.components) == list(names) == list(ro.components)
    w = ro.weight_vector()
    for i, c in enumerate(names):
        np.testing.assert_allclose(res.components_per_start[c].mean(axis=1), res.components[c], rtol=1e-14)
        np.testing.assert_allclose(res.components[c], w[i] * res.raw_components[c], rtol=1e-14)
    np.testing.assert_allclose(res.total_per_start.mean(axis=1), res.total, rtol=1e-14)
    np.testing.assert_allclose(sum(res.components.values()), res.total, rtol=1e-12)
    np.testing.assert_allclose(sum(res.components_per_start.values()), res.total_per_start, rtol=1e-12)
    traj = ro.trajectories(X)
    np.testing.assert_allclose(res.final, traj[:, :, -1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.goal_error, np.linalg.norm(traj[:, :, -1] - pol.attractor, axis=-1), rtol=1e-12)
    dmin = np.linalg.norm(traj - VIA[0], axis=-1).min(axis=2)  # (P, S)
    np.testing.assert_allclose(res.via_point_errors[:, 0], dmin.max(axis=1), rtol=1e-10)  # the worst start
    np.testing.assert_allclose(res.raw_components["via_point"], (dmin**2).mean(axis=1), rtol=1e-10)
    assert res.finite.all() and not res.collided.any()
    np.testing.assert_array_equal(res.collision_step, -1)


def test_batched_equals_one_member_at_a_time(kind):
    pol, ro = make_rollouts(kind, via_points=VIA)
    rng = np.random.default_rng(1)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.2 * rng.standard_normal((3, pol.n_params)))
    res = ro.evaluate(X)
    for p in range(3):
        one = ro.evaluate(np.repeat(X[p:p + 1], 3, axis=0))  # same shape: no recompile
        np.testing.assert_allclose(one.total, res.total[p], rtol=1e-12)
        np.testing.assert_allclose(one.final[0], res.final[p], rtol=1e-12, atol=1e-15)


def test_nonfinite_parameters_give_total_inf_and_stable_flags_follow_the_oracle(kind):
    pol, ro = make_rollouts(kind)
    K, d = pol.K, pol.d
    good = pol.theta0.copy()
    unstable = good.copy()
    unstable[0] += 50.0  # A_0[0, 0] > 0: lambda_max(A_0 + A_0^T) > 0
    nan_motion = good.copy()
    nan_motion[1] = np.nan
    X = np.stack([good, unstable, nan_motion])
    if kind == "impedance":
        nan_extra = good.copy()
        nan_extra[-1] = np.nan
        X[2] = nan_extra  # the stiffness part: the motion is stable, the rollout is not finite
    res = ro.evaluate(X)
    expect = oracle_stable(paper_A(np.nan_to_num(X, nan=0.0), K, d), pol.eps) & np.all(np.isfinite(X), axis=1)
    assert expect.tolist() == [True, False, False]
    np.testing.assert_array_equal(res.stable, expect)
    assert res.n_unstable == 2
    assert res.total[2] == np.inf and not res.finite[2]
    assert np.all(res.total_per_start[2] == np.inf)
    assert np.isfinite(res.total[:2]).all() and res.finite[:2].all()
    # the finite members do not depend on the others
    np.testing.assert_allclose(ro.evaluate(np.stack([good, unstable, good])).total[:2], res.total[:2], rtol=1e-12)


def test_flatten_batch_rows_are_p_times_S_plus_s():
    A = np.arange(3 * 2).reshape(3, 2).astype(float)  # three "policies"
    x0 = np.array([[10.0, 11.0], [20.0, 21.0]])  # two starts
    extra = np.array([[1.0], [2.0], [3.0]])
    An, xn, en = (np.asarray(a) for a in flatten_batch(A, x0, extra))
    for p in range(3):
        for s in range(2):
            np.testing.assert_array_equal(An[p * 2 + s], A[p])
            np.testing.assert_array_equal(xn[p * 2 + s], x0[s])
            np.testing.assert_array_equal(en[p * 2 + s], extra[p])


def test_pack_unpack_round_trip_and_the_total():
    P, S, d, n = 2, 3, 2, 3
    rng = np.random.default_rng(2)
    raw = rng.random((n, P * S))
    raw[1, 4] = np.nan  # row 4 = member 1, start 1
    cw = np.array([1.0, 2.0, 0.5])
    x_final = rng.standard_normal((P * S, d))
    x_final[5, 0] = np.inf  # member 1, start 2
    vmin = rng.random((P * S, 1))
    collided = np.array([False, True, False, False, True, False])
    cstep = np.where(collided, 7, -1)
    out = unpack_outcomes(np.asarray(pack_outcomes(raw, cw, x_final, vmin, collided, cstep, P, S)), n, d)
    np.testing.assert_array_equal(out["raw"], raw.reshape(n, P, S))
    np.testing.assert_array_equal(out["final"], x_final.reshape(P, S, d))
    np.testing.assert_array_equal(out["via_min"], vmin.reshape(P, S, 1))
    np.testing.assert_array_equal(out["collided"], collided.reshape(P, S))
    np.testing.assert_array_equal(out["collision_step"], cstep.reshape(P, S))
    finite = np.ones(P * S, bool)
    finite[[4, 5]] = False
    np.testing.assert_array_equal(out["finite"], finite.reshape(P, S))
    total = np.where(finite, cw @ np.nan_to_num(raw, nan=0.0), np.inf)
    np.testing.assert_allclose(out["total"], total.reshape(P, S), rtol=1e-15)


# --------------------------------------------------------------------------
# kinematic rollouts: closed forms and the numpy reference
# --------------------------------------------------------------------------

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
    expect = (np.sum(xs[t_c] ** 2) + 0.1 * raw["velocity"][0] + 1e-5 * raw["acceleration"][0]
              + 1e-3 * raw["control"][0] + 100.0 * (1 + (T - t_c) / T))
    np.testing.assert_allclose(res.total, [expect], rtol=1e-12)


def test_colliding_later_costs_less():
    pol = linear_policy()
    x0 = np.array([[1.0, 0.0]])
    early = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Box([0.85, 0.0], [0.05, 0.5])], unroll=1)
    late = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Box([0.3, 0.0], [0.05, 0.5])], unroll=1)
    e, l_ = early.evaluate(pol.theta0), late.evaluate(pol.theta0)
    assert 0 < e.collision_step[0, 0] < l_.collision_step[0, 0]
    assert e.components["collision"][0] > l_.components["collision"][0] > 0
    assert e.total[0] > l_.total[0]


def test_start_inside_an_obstacle_collides_at_step_zero():
    pol = linear_policy()
    ro = Rollouts(pol, [[1.0, 0.0], [0.0, 2.0]], dt=DT, n_steps=T, obstacles=[Sphere([1.0, 0.0], 0.2)], unroll=1)
    res = ro.evaluate(pol.theta0)
    assert res.collision_step.tolist() == [[0, -1]]
    np.testing.assert_array_equal(res.final[0, 0], [1.0, 0.0])
    assert res.raw_components["velocity"][0] == pytest.approx(0.5 * (2.0 * (1 - (1 - DT) ** T)))
    np.testing.assert_allclose(res.components_per_start["collision"][0, 0], 2 * ro.collision_penalty, rtol=1e-14)


def test_default_collision_penalty_scales_with_the_workspace():
    pol = linear_policy()
    ro = Rollouts(pol, [[3.0, 4.0], [1.0, 0.0]], dt=DT, n_steps=T, unroll=1)
    assert ro.collision_penalty == pytest.approx(1e3 * 25.0)
    fixed = Rollouts(pol, [[3.0, 4.0]], dt=DT, n_steps=T, weights={"collision_penalty": 7.0}, unroll=1)
    assert fixed.collision_penalty == 7.0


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
    np.testing.assert_array_equal(res.stable, oracle_stable(paper_A(np.stack([pol.theta0, bad, nan]), 3, 2),
                                                            pol.eps))
    assert np.all(np.isfinite(res.total_per_start[0]))


@pytest.mark.slow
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
    assert res.collided.any() and not res.collided.all()
    one = ro.evaluate(X[2])  # a single member, alone
    np.testing.assert_allclose(one.total, res.total[2:3], rtol=1e-12)
    np.testing.assert_allclose(one.final[0], res.final[2], rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(one.collision_step[0], res.collision_step[2])
    for s in range(3):  # every start alone
        single = Rollouts(pol, starts[s], dt=DT, n_steps=T, obstacles=obs, via_points=via, weights=w,
                          unroll=1).evaluate(X)
        np.testing.assert_allclose(single.total, res.total_per_start[:, s], rtol=1e-12)
        np.testing.assert_array_equal(single.collision_step[:, 0], res.collision_step[:, s])
    np.testing.assert_allclose(res.total, res.total_per_start.mean(axis=1), rtol=1e-14)
    for name, v in res.components_per_start.items():
        np.testing.assert_allclose(res.components[name], v.mean(axis=1), rtol=1e-14)
    # via-point error: the worst start
    traj = ro.trajectories(X)
    dmin = np.linalg.norm(traj - via[0], axis=-1).min(axis=2)
    np.testing.assert_allclose(res.via_point_errors[:, 0], dmin.max(axis=1), rtol=1e-12)


@pytest.mark.parametrize("d", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_jax_costs_match_the_numpy_reference(d):
    """Every component of every rollout, with collisions, a start inside, via-points and a tool model."""
    pol = mixture_policy(seed=3, d=d)
    rng = np.random.default_rng(2)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.5 * rng.standard_normal((3, pol.n_params)))
    if d == 2:
        starts = np.array([[1.0, 1.0], [-1.5, 0.5], [-0.8, 0.3]])  # the last one starts inside the box
        via = np.array([[0.5, -0.5], [0.0, 0.3]])
        obs = [Sphere([0.6, 0.6], 0.25), Box([-0.8, 0.3], [0.1, 0.1]), Sphere([0.0, 0.2], 0.03)]
        tool = None
    else:
        starts = np.array([[1.0, 1.0, 0.5], [-1.5, 0.5, -0.2], [0.21, 0.0, 0.2]])  # the last one inside the wall
        via = np.array([[0.5, -0.5, 0.1]])
        obs = [Bucket([0.0, 0.0, 0.0], 0.2, 0.4, 0.02, 0.02), Cylinder([0.8, 0.8, -0.5], 0.15, 1.0),
               Sphere([-0.01, 0.3, -0.05], 0.04)]
        tool = [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.05, 0.03]]
    ro = Rollouts(pol, starts, dt=DT, n_steps=T, obstacles=obs, via_points=via, unroll=1, tool_spheres=tool,
                  weights=CostWeights(acceleration=1.0, velocity=1.0, control=1.0))
    res = ro.evaluate(X)
    trajs, xdots = ro.trajectories(X, return_velocities=True)
    assert xdots.shape == trajs.shape == (3, 3, T + 1, d)
    np.testing.assert_allclose(trajs[..., -1, :], res.final, rtol=1e-12)
    np.testing.assert_array_equal(res.collision_step[:, 2], 0)
    assert res.collided[:, :2].any()  # some rollouts hit an obstacle on the way
    for p in range(3):
        for s in range(3):
            # the stop point is the first state whose step was flagged (sdf at the state < 0 or the segment)
            ref = reference_costs(trajs[p, s], xdots[p, s], pol.attractor, DT, via,
                                  collided=res.collided[p, s], collision_step=res.collision_step[p, s],
                                  penalty=ro.collision_penalty)
            for name, v in ref.items():
                np.testing.assert_allclose(res.components_per_start[name][p, s], v, rtol=1e-10, atol=1e-14)
            if res.collided[p, s] and res.collision_step[p, s] > 0:
                t_c = res.collision_step[p, s]
                assert np.all(xdots[p, s, t_c:] == 0.0)
                # nothing was flagged before t_c: the earlier states are free
                assert np.all(tool_sdf(obs, tool, trajs[p, s, :t_c]) >= 0.0)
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
    np.testing.assert_allclose(res2.raw_components["speed"], [1.0])
    with pytest.raises(ValueError, match="clashes"):
        Rollouts(pol, x0, dt=DT, n_steps=60, user_costs={"terminal": max_speed})


def test_chart_mode_rollouts_and_recompile_free_obstacle_moves():
    pol = linear_policy(mode="chart")
    x0 = np.array([1.0, 0.0])
    a = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Sphere([0.5, 0.0], 0.1)], unroll=1).evaluate(pol.theta0)
    b = Rollouts(pol, x0, dt=DT, n_steps=T, obstacles=[Sphere([0.3, 0.0], 0.1)], unroll=1).evaluate(pol.theta0)
    assert a.collided[0, 0] and b.collided[0, 0]
    xs = closed_form(x0, np.zeros(2), np.arange(T + 1))
    for res, c in ((a, 0.5), (b, 0.3)):  # the first state inside, on the exact path
        assert res.collision_step[0, 0] == int(np.argmax(np.abs(xs[:, 0] - c) < 0.1))


def test_bad_arguments_of_the_kinematic_rollouts():
    pol = linear_policy()
    with pytest.raises(ValueError, match="center has 3 entries"):
        Rollouts(pol, np.zeros(2), obstacles=[Sphere([0, 0, 0], 1.0)])
    with pytest.raises(ValueError, match="acceleration"):
        Rollouts(pol, np.zeros(2), weights={"acceleration": -1.0})
    with pytest.raises(ValueError, match="tool spheres"):
        Rollouts(pol, np.zeros(2), tool_spheres=[[0.0, 0.0]])


# --------------------------------------------------------------------------
# the segment test (docs/method.md, section 3.4)
# --------------------------------------------------------------------------

def one_step(start, goal, obstacles, tool=None):
    """A single Euler step from ``start`` that lands exactly on ``goal`` (A = -I, dt = 1)."""
    pol = linear_policy(d=len(goal), goal=goal)
    return Rollouts(pol, start, dt=1.0, n_steps=1, obstacles=obstacles, tool_spheres=tool, unroll=1)


WALL = Box(center=[-0.5, 0.0], half_sizes=[0.001, 1.0])


def test_a_step_that_jumps_over_a_thin_wall_is_flagged():
    """Both ends of the step are ~0.5 from a 2 mm wall, but the step crosses it."""
    start = np.array([[-1.0, 0.0]])
    assert not WALL.contains(start) and not WALL.contains([0.0, 0.0])
    res = one_step(start, [0.0, 0.0], [WALL]).evaluate(linear_policy(goal=[0.0, 0.0]).theta0)
    assert res.collided[0, 0] and res.collision_step[0, 0] == 1
    np.testing.assert_allclose(res.final[0, 0], [0.0, 0.0])  # stopped at x_1


def test_a_step_beside_the_wall_passes_and_a_near_one_is_a_conservative_false_alarm():
    pol = linear_policy(goal=[0.0, 1.5])
    # 0.5 beside the wall's end: r0 + r1 = 2 sqrt(0.499^2 + 0.5^2) > L = 1
    res = one_step([[-1.0, 1.5]], [0.0, 1.5], [WALL]).evaluate(pol.theta0)
    assert not res.collided[0, 0]
    # 1 cm beside it: free, but r0 + r1 = 2 sqrt(0.499^2 + 0.01^2) < 1, so the step is stopped
    pol = linear_policy(goal=[0.0, 1.01])
    res = one_step([[-1.0, 1.01]], [0.0, 1.01], [WALL]).evaluate(pol.theta0)
    assert res.collided[0, 0] and res.collision_step[0, 0] == 1


def test_a_fast_rollout_cannot_jump_over_a_thin_wall():
    """Over 50 steps: no sample falls inside a 2 mm wall, yet the crossing step is flagged."""
    policy = linear_policy(d=2)
    ro = Rollouts(policy, np.array([[-1.0, 0.0]]), dt=0.1, n_steps=50, obstacles=[WALL])
    theta = policy.theta0[None]
    free = Rollouts(policy, np.array([[-1.0, 0.0]]), dt=0.1, n_steps=50).trajectories(theta)[0, 0]
    assert not np.any(WALL.contains(free)), "no sample should fall inside the wall at this step size"
    assert free[0, 0] < -0.5 < free[-1, 0]  # the free path does cross it
    j = int(np.argmax(free[:, 0] > -0.5))  # x_t = -0.9^t: the step 6 -> 7 crosses x = -0.5
    assert j == 7
    res = ro.evaluate(theta)
    assert res.collided[0, 0] and res.collision_step[0, 0] == j
    np.testing.assert_allclose(res.final[0, 0], free[j], atol=1e-15)  # stopped just past the wall


@pytest.mark.parametrize("d", [2, 3])
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_the_segment_test_never_misses_a_crossing(d, data):
    """Random obstacles of every type and a tool model; 8 random steps, each checked at 1001 points."""
    obs = [data.draw(obstacles(kind, d)) for kind in KINDS]
    tool = np.array([np.zeros(d + 1), np.append(0.2 * np.array(data.draw(unit)[:d]), data.draw(st.floats(0, 0.2)))])
    pick = st.integers(0, len(KINDS) - 1)
    starts = np.stack([data.draw(points_near(obs[data.draw(pick)])) for _ in range(8)])
    goal = data.draw(points_near(obs[data.draw(pick)]))
    res = one_step(starts, goal, obs, tool).evaluate(linear_policy(d=d, goal=goal).theta0)
    t = np.linspace(0.0, 1.0, 1001)[:, None]
    for s in range(8):
        seg = starts[s] + t * (goal - starts[s])
        clear = tool_sdf(obs, tool, seg)
        if clear[0] < -1e-9:  # started inside
            assert res.collided[0, s] and res.collision_step[0, s] == 0
            continue
        if clear[0] < 1e-9:  # on the surface to round-off (XLA flushes subnormal radii to 0; the kernel's
            continue         # arithmetic differs from NumPy's in the last bits): either answer
        if np.min(clear) < -1e-9:  # the step enters an obstacle: flagged
            assert res.collided[0, s] and res.collision_step[0, s] == 1
        if res.collided[0, s]:  # a flag is only raised with an end of the step within L/2 of an obstacle
            L = np.linalg.norm(goal - starts[s])
            assert clear[-1] < 1e-12 or min(clear[0], clear[-1]) < 0.5 * L + 1e-12
        else:
            np.testing.assert_allclose(res.final[0, s], goal, rtol=0, atol=1e-12)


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
