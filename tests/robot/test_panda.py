"""The simulated Panda (dspolicy.robot.panda): the scene, reach, runs, DS execution and the run summary.

``run_ds`` integrates the DS for the target with forward Euler at 1 ms
(docs/robot.md); with a linear DS ``f(x) = -a (x - g)`` the targets have the
closed form ``x_k = g + (1 - a s dt)^k (x_0 - g)``, checked here.  The
impedance law itself is tested in test_controller.py, rendering in
test_render.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import BUCKET_CENTER, PandaSim, build_spec, panda_asset_dir, run_ds, run_summary
    from dspolicy.robot.panda import R_DOWN

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

from support import linear_ds_file  # noqa: E402

from dspolicy.scenes import BUCKET  # noqa: E402

X0 = np.array([0.5, 0.0, 0.45])  # above the bucket
GOAL = np.array([0.4, 0.1, 0.4])
RATE = 3.0


@pytest.fixture(scope="module")
def sim_bucket():
    return PandaSim("bucket")


@pytest.fixture(scope="module")
def ds3(tmp_path_factory):
    return linear_ds_file(tmp_path_factory.mktemp("ds") / "ds3.json", 3, GOAL, rate=RATE)


def euler_targets(x0, goal, n, step, rate=RATE):
    """The closed form of forward Euler on xdot = -rate (x - goal): n points from x0."""
    k = np.arange(n)[:, None]
    return goal + (1.0 - rate * step) ** k * (np.asarray(x0) - goal)


@pytest.mark.slow  # a fresh interpreter importing JAX: 2-3 s
def test_import_dspolicy_does_not_import_mujoco():
    code = ("import sys, dspolicy\n"
            "assert 'mujoco' not in sys.modules, 'import dspolicy imported mujoco'\n"
            "import dspolicy.robot\n"
            "assert 'mujoco' in sys.modules\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


# --------------------------------------------------------------------------
# the scene
# --------------------------------------------------------------------------


def _bucket_geoms(model):
    return [g for g in range(model.ngeom) if model.geom(g).name.startswith("bucket")]


def test_bucket_is_the_obstacle_of_the_task(sim_bucket):
    """The MuJoCo bucket has the size of dspolicy.scenes.BUCKET: inner radius, wall, height."""
    m, d = sim_bucket.model, sim_bucket.data
    mujoco.mj_forward(m, d)
    c = np.array(BUCKET["center"])
    np.testing.assert_allclose(BUCKET_CENTER, c)
    walls = [g for g in _bucket_geoms(m) if "wall" in m.geom(g).name]
    assert len(walls) == 24
    for g in walls:
        p, s = d.geom_xpos[g], m.geom_size[g]
        inner = np.linalg.norm(p[:2] - c[:2]) - s[0]
        assert inner == pytest.approx(BUCKET["radius"], abs=1e-9)
        assert 2 * s[0] == pytest.approx(BUCKET["wall"], abs=1e-9)
        assert p[2] + s[2] == pytest.approx(c[2] + BUCKET["height"], abs=1e-9)
    assert PandaSim("empty").model.ngeom == m.ngeom - 25  # bottom and 24 wall segments
    assert _bucket_geoms(PandaSim("empty").model) == []


def test_bucket_center_moves_the_bucket():
    moved = PandaSim("bucket", bucket_center=[0.45, 0.12, 0.0])
    m, d = moved.model, moved.data
    mujoco.mj_forward(m, d)
    bottom = m.geom("bucket_bottom").id
    np.testing.assert_allclose(d.geom_xpos[bottom][:2], [0.45, 0.12], atol=1e-12)
    with pytest.raises(ValueError, match="table"):
        build_spec("bucket", bucket_center=[0.5, 0.0, 0.1])
    with pytest.raises(ValueError, match="scene"):
        build_spec("kitchen")


def test_base_option_makes_a_near_start_reachable():
    near = [0.128, -0.063, 0.224]  # first demo start of the bucket task: too close to a base at the origin
    with pytest.raises(ValueError, match="reach"):
        PandaSim("empty").reset(x0=near)
    sim = PandaSim("empty", base=[-0.25, 0.0, 0.0])
    sim.reset(x0=near)
    assert np.linalg.norm(sim.tool_position - near) < 1e-3
    np.testing.assert_allclose(sim.base, [-0.25, 0, 0])
    # the base really moved: link0 sits at base, the bucket task's goal is reachable too
    link0 = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "panda/panda0_link0")
    np.testing.assert_allclose(sim.data.xpos[link0], [-0.25, 0, 0], atol=1e-12)
    sim.reset(x0=[0.5, 0.0, 0.03])
    # the table is extended behind the moved base
    table = sim.model.geom("table").id
    assert sim.model.geom_pos[table][0] - sim.model.geom_size[table][0] <= -0.25 - 0.2 + 1e-12
    with pytest.raises(ValueError, match="base"):
        PandaSim("empty", base=[0.0, 0.0, 0.1])


def test_tool_point_is_the_fingertip_centre(sim_bucket):
    m, d = sim_bucket.model, sim_bucket.data
    sim_bucket.reset(x0=X0)
    mujoco.mj_forward(m, d)
    tip = sim_bucket.tool_position
    lowest = np.inf
    for g in range(m.ngeom):
        if "finger" in m.body(m.geom_bodyid[g]).name and m.geom_contype[g] and m.geom_type[g] == 3:
            R, p, s = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
            lowest = min(lowest, min(p[2] + R[2, 2] * s[1], p[2] - R[2, 2] * s[1]) - s[0])
    assert abs(lowest - tip[2]) < 2e-3  # the tool point is at the tips of the fingers
    ee = PandaSim("empty", tool="end_effector")
    assert ee.tool == "end_effector"
    ee.reset(x0=X0)
    mujoco.mj_forward(ee.model, ee.data)
    tip_site = ee.data.site_xpos[mujoco.mj_name2id(ee.model, mujoco.mjtObj.mjOBJ_SITE, "panda/fingertip")]
    # the package's end_effector site is 5 cm above the fingertips, on the hand's (vertical) axis
    np.testing.assert_allclose(tip_site, X0 - [0.0, 0.0, 0.2597 - 0.21], atol=2e-3)
    with pytest.raises(ValueError, match="tool"):
        PandaSim("empty", tool="wrist")


# --------------------------------------------------------------------------
# reset and reach
# --------------------------------------------------------------------------


def test_reset_puts_the_tool_at_x0_pointing_down(sim_bucket):
    for x0 in (X0, [0.3, -0.2, 0.15]):
        q = sim_bucket.reset(x0=x0)
        mujoco.mj_forward(sim_bucket.model, sim_bucket.data)
        np.testing.assert_allclose(sim_bucket.tool_position, x0, atol=2e-4)
        R = sim_bucket.data.site_xmat[sim_bucket.site].reshape(3, 3)
        np.testing.assert_allclose(R, R_DOWN, atol=2e-3)
        np.testing.assert_array_equal(sim_bucket.q, q)
        assert np.all(q >= sim_bucket.q_min) and np.all(q <= sim_bucket.q_max)
        np.testing.assert_array_equal(sim_bucket.data.qvel, 0.0)  # at rest


@pytest.mark.parametrize("x0", [[1.5, 0.0, 0.3], [0.0, 0.0, 1.4], [0.5, 0.0, -0.1]])
def test_start_outside_reach_raises(sim_bucket, x0):
    with pytest.raises(ValueError, match="reach"):
        sim_bucket.reset(x0=x0)


# --------------------------------------------------------------------------
# PandaSim.run
# --------------------------------------------------------------------------


def test_tracking_moves_the_tool(sim_bucket):
    sim_bucket.reset(x0=X0)
    goal = X0 + [-0.1, 0.15, 0.05]
    res = sim_bucket.run(lambda t: X0 + (goal - X0) * min(t / 1.0, 1.0), duration=2.0, k_p=1000.0)
    assert res["stable"] and res["unstable_step"] is None and res["unstable_reason"] is None
    t = np.arange(2000) * sim_bucket.dt
    np.testing.assert_allclose(res["t"], t)
    np.testing.assert_allclose(res["x_d"], X0 + np.outer(np.minimum(t, 1.0), goal - X0))
    assert res["x"].shape == (2000, 3)
    assert np.linalg.norm(res["x"][0] - X0) < 1e-3  # starts where reset put it
    # the summary numbers are those of the trajectories
    assert res["goal_error"] == pytest.approx(np.linalg.norm(res["x"][-1] - goal))
    assert res["goal_error"] < 0.01
    err = np.linalg.norm(res["x"] - res["x_d"], axis=1)
    assert res["tracking_error_rms"] == pytest.approx(np.sqrt(np.mean(err**2)))
    assert res["contacts"] == 0
    # joint postures kept every record_every = 50 steps, for rendering
    assert res["qpos_frames"].shape == (40, sim_bucket.model.nq) and res["frame_dt"] == pytest.approx(0.05)
    assert np.all(res["joint_speed_peak"] <= [2.175] * 4 + [2.61] * 3)
    assert res["joint_speed_ratio"] == pytest.approx(np.max(res["joint_speed_peak"] / ([2.175] * 4 + [2.61] * 3)))


def test_instability_is_reported_not_hung(sim_bucket):
    sim_bucket.reset(x0=X0)
    res = sim_bucket.run(np.tile(X0 + [0.0, 0.3, -0.2], (2000, 1)), k_p=1e7)
    assert not res["stable"]
    assert "speed" in res["unstable_reason"] or "non-finite" in res["unstable_reason"]
    assert res["unstable_step"] < 2000
    assert len(res["x"]) == len(res["t"]) == res["unstable_step"] + 1
    assert np.all(np.isfinite(res["x"]))


@pytest.mark.parametrize("kwargs, match", [
    (dict(x_d=np.zeros((10, 2))), "shape"),
    (dict(x_d=lambda t: X0), "duration"),
    (dict(x_d=np.tile(X0, (10, 1)), k_p=-1.0), "k_p"),
    (dict(x_d=np.tile(X0, (10, 1)), k_p=np.ones(7)), "k_p"),
    (dict(x_d=np.tile(X0, (10, 1)), force=[np.nan, 0.0, 0.0]), "NaN"),
])
def test_run_bad_input_raises(sim_bucket, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sim_bucket.run(**kwargs)


# --------------------------------------------------------------------------
# run_ds
# --------------------------------------------------------------------------


def test_run_ds_targets_are_the_euler_integration_of_the_ds(sim_bucket, ds3):
    res = run_ds(sim_bucket, ds3, x0=X0, duration=1.0, k_p=800.0)
    assert res["stable"], res["unstable_reason"]
    np.testing.assert_allclose(res["x_d"], euler_targets(X0, GOAL, 1000, sim_bucket.dt), atol=1e-12)
    np.testing.assert_allclose(res["attractor"], GOAL)
    assert res["goal_error"] == pytest.approx(np.linalg.norm(res["x"][-1] - GOAL))
    assert res["contacts"] == 0
    # offset: the DS runs in its own coordinates, the arm in world coordinates
    off = np.array([-0.05, -0.1, 0.02])
    shifted = run_ds(sim_bucket, ds3, x0=X0 - off, duration=1.0, k_p=800.0, offset=off)
    np.testing.assert_allclose(shifted["x_d"], euler_targets(X0 - off, GOAL, 1000, sim_bucket.dt) + off, atol=1e-12)
    np.testing.assert_allclose(shifted["x_d"][0], X0, atol=1e-12)
    np.testing.assert_allclose(shifted["attractor"], GOAL + off)
    assert shifted["goal_error"] == pytest.approx(np.linalg.norm(shifted["x"][-1] - GOAL - off))


def test_run_ds_reaches_the_attractor(sim_bucket, ds3):
    res = run_ds(sim_bucket, ds3, x0=X0, duration=2.0, k_p=800.0)
    assert res["stable"], res["unstable_reason"]
    assert res["goal_error"] < 0.01
    assert res["contacts"] == 0


def test_time_scale_keeps_the_path_and_slows_down(sim_bucket, ds3):
    fast = run_ds(sim_bucket, ds3, x0=X0, duration=1.0, k_p=800.0)
    slow = run_ds(sim_bucket, ds3, x0=X0, duration=2.0, k_p=800.0, time_scale=0.5)
    assert fast["stable"] and slow["stable"]
    assert slow["time_scale"] == 0.5 and len(slow["x_d"]) == 2 * len(fast["x_d"])
    np.testing.assert_allclose(slow["x_d"], euler_targets(X0, GOAL, 2000, 0.5 * sim_bucket.dt), atol=1e-12)
    # the same points, visited twice as late
    assert np.abs(slow["x_d"][::2] - fast["x_d"]).max() < 1e-3
    v_fast = np.linalg.norm(np.diff(fast["x_d"], axis=0), axis=1).max()
    v_slow = np.linalg.norm(np.diff(slow["x_d"], axis=0), axis=1).max()
    assert v_slow == pytest.approx(0.5 * v_fast, rel=0.01)
    with pytest.raises(ValueError, match="time_scale"):
        run_ds(sim_bucket, ds3, x0=X0, duration=0.1, time_scale=1.5)


def test_2d_model_raises(sim_bucket, tmp_path):
    path = linear_ds_file(tmp_path / "ds2.json", 2, [0.0, 0.0])
    with pytest.raises(ValueError, match="3-D"):
        run_ds(sim_bucket, path, duration=0.1)


# --------------------------------------------------------------------------
# run_summary
# --------------------------------------------------------------------------


def test_run_summary_is_the_run(sim_bucket, ds3):
    res = run_ds(sim_bucket, ds3, x0=X0, duration=1.0, k_p=800.0, time_scale=0.5)
    far = np.array([0.0, 0.5, 0.1])
    vias = np.array([res["x"][300], far])
    s = run_summary(res, X0, vias)
    assert json.loads(json.dumps(s)) == s  # JSON as it is
    assert s["start"] == X0.tolist()
    assert s["goal_error"] == pytest.approx(np.linalg.norm(res["x"][-1] - GOAL), rel=1e-12)
    assert s["via_point_errors"][0] == 0.0  # the tool passed exactly there
    assert s["via_point_errors"][1] == pytest.approx(np.min(np.linalg.norm(res["x"] - far, axis=1)), rel=1e-12)
    assert s["via_point_errors"][1] > 0.3
    err = np.linalg.norm(res["x"] - res["x_d"], axis=1)
    assert s["tracking_error_rms"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
    assert (s["contacts"], s["stable"], s["unstable_reason"], s["time_scale"]) == (0, True, None, 0.5)
    assert s["real_time_factor"] == res["real_time_factor"]
    assert run_summary(res, X0)["via_point_errors"] == []


def test_run_summary_of_a_path_through_the_bucket_wall(tmp_path):
    sim = PandaSim("bucket", base=[-0.25, 0.0, 0.0])
    model = linear_ds_file(tmp_path / "wall.json", 3, [0.5, 0.0, 0.05], rate=1.0)
    x0 = np.array([0.15, 0.0, 0.06])  # low, outside the bucket: the straight line goes through the wall
    res = run_ds(sim, model, x0=x0, duration=2.0, k_p=1000.0, time_scale=0.5)
    s = run_summary(res, x0)
    assert s["contacts"] == res["contacts"] == int(res["contacts_per_step"].sum()) > 0
    assert s["stable"] is True and s["unstable_reason"] is None
    assert s["goal_error"] > 0.1  # held back by the wall


# --------------------------------------------------------------------------
# speed limit and start ramp (docs/method.md, section 2.8)
# --------------------------------------------------------------------------


def test_run_ds_follows_the_limited_field_and_ramps_up(sim_bucket, ds3):
    from dspolicy.learn import load_model

    v_max, a_max = 0.2, 3.0  # v_max / (a_max dt) is not an integer: no tie between the cap and the speed
    model = load_model(ds3).with_max_speed(v_max)
    res = run_ds(sim_bucket, model, x0=X0, duration=1.0, k_p=800.0)
    step = np.linalg.norm(np.diff(res["x_d"], axis=0), axis=1) / sim_bucket.dt
    assert step.max() <= v_max * (1 + 1e-12) and step[0] == pytest.approx(v_max)  # |f(X0)| = 3 * 0.1 > v_max
    ramp = run_ds(sim_bucket, model, x0=X0, duration=1.0, k_p=800.0, max_acceleration=a_max)
    speed = np.linalg.norm(np.diff(ramp["x_d"], axis=0), axis=1) / sim_bucket.dt
    n = ramp["ramp_steps"]
    assert n == int(np.ceil(v_max / (a_max * sim_bucket.dt))) - 1  # the cap a (k + 1) dt is below v_max
    np.testing.assert_allclose(speed[:n], a_max * sim_bucket.dt * np.arange(1, n + 1), rtol=1e-9)
    assert np.max(np.diff(speed)) <= a_max * sim_bucket.dt * (1 + 1e-9)
    assert ramp["stable"] and ramp["goal_error"] < res["goal_error"] + v_max * v_max / a_max  # at most that late
    with pytest.raises(ValueError, match="max_acceleration"):
        run_ds(sim_bucket, model, x0=X0, duration=0.1, max_acceleration=0.0)


@pytest.mark.slow  # 11 MuJoCo runs of 5 s, ~15 s
def test_the_bucket_policy_runs_at_time_scale_1_within_the_joint_limits():
    """The issue's target: docs/bucket/model.json (improved with the tool's speed limit) at time scale 1 from
    the benchmark's 11 starts: contact-free, within 1 cm of the goal, every joint under its speed limit."""
    from dspolicy.learn import load_model
    from dspolicy.scenes import PANDA_CARTESIAN_ACCELERATION, PANDA_TOOL_SPEED, make_bucket_demos

    model = load_model(os.path.join(os.path.dirname(__file__), "..", "..", "docs", "bucket", "model.json"))
    assert model.max_speed == PANDA_TOOL_SPEED
    sim = PandaSim("bucket", base=[-0.25, 0.0, 0.0])
    starts = np.vstack([make_bucket_demos().positions[:, 0],
                        np.random.default_rng(0).uniform((0.0, -0.25, 0.22), (0.3, 0.25, 0.35), (6, 3))])
    for x0 in starts:
        res = run_ds(sim, model, x0=x0, duration=5.0, k_p=1000.0, max_acceleration=PANDA_CARTESIAN_ACCELERATION)
        assert res["stable"], res["unstable_reason"]
        assert res["contacts"] == 0 and res["goal_error"] < 0.01
        assert res["joint_speed_ratio"] < 1.0
