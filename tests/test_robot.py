"""The simulated Panda (dspolicy.robot): stiffness, stability, contacts, reach, DS execution, rendering."""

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
    from dspolicy.robot import PandaSim, panda_asset_dir, run_ds

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

X0 = np.array([0.5, 0.0, 0.45])  # above the bucket
FORCE = 8.0


@pytest.fixture(scope="module")
def sim_nofric():
    return PandaSim("empty", frictionloss=0.0)


@pytest.fixture(scope="module")
def sim_bucket():
    return PandaSim("bucket")


def hold(sim, k_p, force, seconds):
    sim.reset(x0=X0)
    n = int(seconds / sim.dt)
    return sim.run(np.tile(X0, (n, 1)), k_p=k_p, force=force)


@pytest.mark.parametrize("K", [100.0, 300.0, 1000.0])
def test_steady_state_deviation_is_F_over_K(sim_nofric, K):
    res = hold(sim_nofric, K, [FORCE, 0.0, 0.0], 3.0)
    assert res["stable"], res["unstable_reason"]
    dev = res["x"][-1] - X0
    assert dev[0] == pytest.approx(FORCE / K, rel=0.05)
    assert np.linalg.norm(dev[1:]) < 0.05 * FORCE / K
    # the force pushes along x only: also along y and z (sign and size)
    res = hold(sim_nofric, K, [0.0, 0.0, -FORCE], 3.0)
    assert (X0[2] - res["x"][-1][2]) == pytest.approx(FORCE / K, rel=0.05)


def test_per_axis_stiffness_gives_F_over_K_per_axis(sim_nofric):
    K = np.array([300.0, 1000.0, 600.0])
    res = hold(sim_nofric, K, [FORCE, FORCE, -FORCE], 3.0)
    assert res["stable"], res["unstable_reason"]
    dev = res["x"][-1] - X0
    np.testing.assert_allclose(np.abs(dev), FORCE / K, rtol=0.05)
    # a (T, 3) schedule is the same as the constant
    n = int(3.0 / sim_nofric.dt)
    res2 = hold(sim_nofric, np.tile(K, (n, 1)), [FORCE, FORCE, -FORCE], 3.0)
    np.testing.assert_allclose(res2["x"][-1], res["x"][-1], atol=1e-9)


def test_stiffness_step_100_to_1000_is_stable(sim_nofric):
    n = 4000
    k = np.where(np.arange(n) < 2500, 100.0, 1000.0)
    sim_nofric.reset(x0=X0)
    res = sim_nofric.run(np.tile(X0, (n, 1)), k_p=k, force=[FORCE, 0, 0])
    assert res["stable"], res["unstable_reason"]
    dev = res["x"][:, 0] - X0[0]
    assert dev[2499] == pytest.approx(FORCE / 100.0, rel=0.05)
    assert dev[-1] == pytest.approx(FORCE / 1000.0, rel=0.05)
    assert np.abs(dev).max() < 1.2 * FORCE / 100.0  # no overshoot beyond the soft deviation


def test_stiffness_sine_is_stable(sim_nofric):
    sim_nofric.reset(x0=X0)
    res = sim_nofric.run(lambda t: X0 + [0.0, 0.05 * np.sin(2 * np.pi * 0.5 * t), 0.0], duration=2.0,
                         k_p=lambda t: 550.0 + 450.0 * np.sin(2 * np.pi * 2.0 * t), force=[0, 0, -FORCE])
    assert res["stable"], res["unstable_reason"]
    assert res["tracking_error_rms"] < 0.03
    assert np.all(np.isfinite(res["x"]))


def test_instability_is_reported_not_hung(sim_nofric):
    sim_nofric.reset(x0=X0)
    res = sim_nofric.run(np.tile(X0 + [0.0, 0.3, -0.2], (2000, 1)), k_p=1e7)
    assert not res["stable"]
    assert res["unstable_reason"]
    assert res["unstable_step"] < 2000
    assert len(res["x"]) == res["unstable_step"] + 1


def test_contact_with_bucket_is_detected(sim_bucket):
    sim_bucket.reset(x0=X0)
    t = np.arange(2000) * sim_bucket.dt
    # straight down onto the bucket rim (radius 0.15..0.16 around x = 0.5)
    xd = X0 + np.outer(np.minimum(t / 1.5, 1.0), [0.155, 0.0, -0.35])
    res = sim_bucket.run(xd, k_p=500.0)
    assert res["stable"], res["unstable_reason"]
    assert res["contacts"] > 0 and res["contact_steps"] > 0
    # the same hold above the bucket touches nothing
    res = hold(sim_bucket, 300.0, None, 0.3)
    assert res["contacts"] == 0


def test_tracking_moves_the_tool(sim_bucket):
    sim_bucket.reset(x0=X0)
    goal = X0 + [-0.1, 0.15, 0.05]
    res = sim_bucket.run(lambda t: X0 + (goal - X0) * min(t / 1.0, 1.0), duration=2.0, k_p=1000.0)
    assert res["stable"]
    assert res["goal_error"] < 0.01
    assert res["real_time_factor"] > 0
    assert res["x"].shape == (2000, 3)


@pytest.mark.parametrize("x0", [[1.5, 0.0, 0.3], [0.0, 0.0, 1.4], [0.5, 0.0, -0.1]])
def test_start_outside_reach_raises(sim_bucket, x0):
    with pytest.raises(ValueError, match="reach"):
        sim_bucket.reset(x0=x0)


def linear_ds_file(path, d, goal, rate=3.0):
    """A one-component GMRDS file, xdot = -rate (x - goal)."""
    A = -rate * np.eye(d)
    doc = {
        "format": "dspolicy-model", "format_version": 1, "class": "GMRDS", "params": {},
        "n_dims": d, "n_components": 1, "priors": [1.0],
        "means_x": [list(goal)], "covariances_x": [np.eye(d).tolist()],
        "A": [A.tolist()], "b": [(-A @ np.asarray(goal)).tolist()], "attractor": list(goal),
        "state": {"means": [[0.0] * (2 * d)], "covariances": [np.eye(2 * d).tolist()]},
    }
    with open(path, "w") as fh:
        json.dump(doc, fh)
    return str(path)


def test_run_ds_reaches_the_attractor(sim_bucket, tmp_path):
    goal = [0.4, 0.1, 0.4]
    path = linear_ds_file(tmp_path / "ds3.json", 3, goal)
    res = run_ds(sim_bucket, path, x0=X0, duration=2.0, k_p=800.0)
    assert res["stable"], res["unstable_reason"]
    assert res["goal_error"] < 0.01
    assert res["contacts"] == 0


def test_2d_model_raises(sim_bucket, tmp_path):
    path = linear_ds_file(tmp_path / "ds2.json", 2, [0.0, 0.0])
    with pytest.raises(ValueError, match="3-D"):
        run_ds(sim_bucket, path, duration=0.1)


def _egl_ok():
    try:
        r = mujoco.Renderer(PandaSim("empty").model, height=48, width=64)
        r.close()
        return True
    except Exception:
        return False


def test_render_writes_png(sim_bucket, tmp_path):
    if not _egl_ok():
        pytest.skip("no OpenGL context (MUJOCO_GL=egl unavailable)")
    from dspolicy.robot.render import render_run

    res = hold(sim_bucket, 300.0, None, 0.05)
    paths = render_run(sim_bucket, res, tmp_path, fps=20)
    assert paths["png"] and os.path.getsize(paths["png"][0]) > 1000
    assert os.path.getsize(paths["gif"]) > 0


def test_import_dspolicy_does_not_import_mujoco():
    code = "import sys, dspolicy; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_base_option_makes_a_near_start_reachable():
    near = [0.128, -0.063, 0.224]  # first demo start of the bucket task: too close to a base at the origin
    with pytest.raises(ValueError, match="reach"):
        PandaSim("empty").reset(x0=near)
    sim = PandaSim("empty", base=[-0.25, 0.0, 0.0])
    sim.reset(x0=near)
    assert np.linalg.norm(sim.tool_position - near) < 1e-3
    assert np.allclose(sim.base, [-0.25, 0, 0])
    # the base really moved: link0 sits at base, the bucket task's goal is reachable too
    link0 = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "panda/panda0_link0")
    assert np.allclose(sim.data.xpos[link0], [-0.25, 0, 0])
    sim.reset(x0=[0.5, 0.0, 0.03])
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
    assert PandaSim("empty", tool="end_effector").tool == "end_effector"


def test_time_scale_keeps_the_path_and_slows_down(sim_bucket, tmp_path):
    goal = [0.4, 0.1, 0.4]
    path = linear_ds_file(tmp_path / "ds3.json", 3, goal)
    fast = run_ds(sim_bucket, path, x0=X0, duration=1.0, k_p=800.0)
    slow = run_ds(sim_bucket, path, x0=X0, duration=2.0, k_p=800.0, time_scale=0.5)
    assert fast["stable"] and slow["stable"]
    assert slow["time_scale"] == 0.5 and len(slow["x_d"]) == 2 * len(fast["x_d"])
    # the same points, visited twice as late
    assert np.abs(slow["x_d"][::2] - fast["x_d"]).max() < 1e-3
    v_fast = np.linalg.norm(np.diff(fast["x_d"], axis=0), axis=1).max()
    v_slow = np.linalg.norm(np.diff(slow["x_d"], axis=0), axis=1).max()
    assert v_slow == pytest.approx(0.5 * v_fast, rel=0.01)
    with pytest.raises(ValueError, match="time_scale"):
        run_ds(sim_bucket, path, x0=X0, duration=0.1, time_scale=1.5)
