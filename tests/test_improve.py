"""Tasks, configs and improvement runs (issue 3): validation, determinism, resume."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from dspolicy.improve import ImprovementRun
from dspolicy.improve import ConfigError, build_task, preset
from dspolicy.scenes import make_bucket_demos


@pytest.fixture(scope="module")
def viapoint_task():
    return build_task(preset("viapoint"))


def _with(doc, section, **kw):
    doc = copy.deepcopy(doc)
    doc[section].update(kw)
    return doc


@pytest.mark.parametrize("section, change, field", [
    ("task", {"via_points": [[1.0, 2.0, 3.0]]}, "task.via_points[0]"),
    ("task", {"obstacles": [{"type": "sphere", "center": [0.0, 0.0], "radius": 1.0}]}, "goal"),
    ("task", {"obstacles": [{"type": "sphere", "center": [-46.9, 1.1], "radius": 3.0}]}, "start"),
    ("cost", {"via_point": -1.0}, "via_point"),
    ("optimizer", {"popsize": 1}, "optimizer.popsize"),
    ("optimizer", {"name": "sgd"}, "optimizer.name"),
    ("optimizer", {"exploration": "wild"}, "optimizer.exploration"),
    ("task", {"dt": -0.01}, "task.dt"),
])
def test_bad_configs_fail_naming_the_field(section, change, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        build_task(_with(preset("viapoint"), section, **change))


def test_unknown_fields_and_sections_are_rejected():
    doc = preset("viapoint")
    doc["task"]["horizon_s"] = 3
    with pytest.raises(ConfigError, match="task.horizon_s"):
        build_task(doc)
    with pytest.raises(ConfigError, match="section"):
        build_task({**preset("viapoint"), "robot": {}})


def test_run_is_deterministic_and_keeps_every_policy_stable(viapoint_task):
    a = ImprovementRun(viapoint_task, None, updates=6).run()
    b = ImprovementRun(viapoint_task, None, updates=6).run()
    assert a["final_cost"] == b["final_cost"]
    assert a["unstable"] == 0 and a["rollouts"] == 60
    for key in ("success", "final_cost", "components", "via_point_errors", "collisions", "goal_error",
                "rollouts", "seconds", "unstable"):
        assert key in a


@pytest.mark.parametrize("optimizer, exploration", [("xnes", "chart"), ("cmaes", "paper"), ("pibb", "paper"),
                                                    ("cmaes", "chart"), ("pibb", "chart")])
def test_all_optimizers_and_modes_run_stably(viapoint_task, optimizer, exploration):
    res = ImprovementRun(viapoint_task, None, optimizer=optimizer, exploration=exploration, updates=4).run()
    assert res["unstable"] == 0
    assert np.isfinite(res["final_cost"])


class _Crash(Exception):
    pass


@pytest.mark.parametrize("optimizer", ["xnes", "cmaes"])
def test_resume_after_a_crash_matches_an_uninterrupted_run(viapoint_task, tmp_path, optimizer):
    full = ImprovementRun(viapoint_task, str(tmp_path / "full"), optimizer=optimizer, updates=8).run()

    def crash(update, total, row):
        if update == 5:
            raise _Crash()

    out = str(tmp_path / "crashed")
    with pytest.raises(_Crash):
        ImprovementRun(viapoint_task, out, optimizer=optimizer, updates=8).run(crash)
    run = ImprovementRun(viapoint_task, out, optimizer=optimizer, updates=8)
    assert run.resume()
    assert len(run.history) == 5
    resumed = run.run()
    assert resumed["final_cost"] == full["final_cost"]
    assert resumed["rollouts"] == full["rollouts"]
    hist = (tmp_path / "crashed" / "history.csv").read_text().strip().splitlines()
    assert len(hist) == 1 + 8
    header = hist[0].split(",")
    for col in ("update", "rollouts", "cost_mean", "cost_best", "sigma", "terminal", "via_point",
                "acceleration", "control", "unstable"):
        assert col in header
    result = json.loads((tmp_path / "crashed" / "result.json").read_text())
    assert result["unstable"] == 0


def test_resume_refuses_other_settings(viapoint_task, tmp_path):
    out = str(tmp_path / "r")
    ImprovementRun(viapoint_task, out, updates=2).run()
    with pytest.raises(ValueError, match="other optimizer settings"):
        ImprovementRun(viapoint_task, out, seed=7, updates=4).resume()


def test_bucket_demos_and_imitation_collides():
    demos = make_bucket_demos()
    assert demos.positions.shape == (5, 300, 3)
    task = build_task(preset("bucket"))
    run = ImprovementRun(task, None, updates=1)
    res = run.rollouts.evaluate(run.policy.theta0[None])
    assert np.any(res.collided[0]), "the imitated DS should hit the bucket from the demo starts"


@pytest.mark.parametrize("name", ["viapoint", "bucket"])
def test_example_config_files_are_the_presets(name):
    import os

    from dspolicy.improve import load_config

    path = os.path.join(os.path.dirname(__file__), "..", "examples", f"{name}.toml")
    assert load_config(path) == preset(name)


@pytest.mark.slow
def test_cli_resume_after_kill_9_matches_uninterrupted(tmp_path):
    """``dspolicy improve`` killed with SIGKILL mid-run, then ``--resume``: same result as a clean run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    exe = os.path.join(os.path.dirname(sys.executable), "dspolicy")
    if not os.path.exists(exe):
        pytest.skip("console script not installed")
    args = ["improve", "--preset", "viapoint", "--updates", "30", "--no-figures"]
    clean = tmp_path / "clean"
    subprocess.run([exe, "-q", *args, "--out", str(clean)], check=True, capture_output=True, timeout=300)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([exe, "-q", *args, "--out", str(killed)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = killed / "checkpoint.json"
    deadline = time.time() + 240
    while time.time() < deadline:
        if ckpt.exists() and '"update": 5,' in ckpt.read_text():
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "result.json").exists(), "the run finished before it could be killed"
    subprocess.run([exe, "-q", *args, "--out", str(killed), "--resume"], check=True, capture_output=True,
                   timeout=300)
    a = json.loads((clean / "result.json").read_text())
    b = json.loads((killed / "result.json").read_text())
    for key in ("final_cost", "via_point_errors", "rollouts", "rollouts_to_success", "unstable"):
        assert a[key] == b[key], key


def test_user_defined_cost_is_reported_by_name():
    def detour(traj, xdot):
        return float(np.sum(np.linalg.norm(np.diff(traj, axis=0), axis=1)))

    task = build_task(preset("viapoint"), user_costs={"path_length": detour})
    res = ImprovementRun(task, None, updates=2).run()
    assert "path_length" in res["components"] and res["components"]["path_length"] > 0


def test_example_stiffness_config_is_the_preset():
    import os

    from dspolicy.improve import load_config

    path = os.path.join(os.path.dirname(__file__), "..", "examples", "stiffness.toml")
    assert load_config(path) == preset("stiffness")


@pytest.mark.parametrize("change, field", [
    ({"k_bounds": [0.0, 100.0]}, "task.impedance.k_bounds"),
    ({"k_bounds": [500.0, 100.0]}, "task.impedance.k_bounds"),
    ({"force": [0.0, 8.0, 1.0]}, "task.impedance.force"),
    ({"stiff": 1}, "task.impedance"),
])
def test_bad_impedance_configs_name_the_field(change, field):
    doc = preset("stiffness")
    doc["task"]["impedance"].update(change)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        build_task(doc)


def test_stiffness_task_runs_with_stable_motion_and_bounded_stiffness():
    task = build_task(preset("stiffness"))
    run = ImprovementRun(task, None, updates=3)
    res = run.run()
    assert res["unstable"] == 0
    assert "stiffness" in res["components"] and res["components"]["stiffness"] > 0
    k = run.rollouts.stiffness_profiles(run.optimizer.mean[None])
    assert np.all(k >= 100.0) and np.all(k <= 3000.0)


def test_stiffness_and_motion_get_their_own_initial_step_sizes():
    from dspolicy.improve import initial_step_sizes

    task = build_task(preset("stiffness"))
    run = ImprovementRun(task, None, updates=1)
    pol = run.policy
    sig, stds = initial_step_sizes(pol, 0.005, 0.5)
    rms = np.sqrt(np.mean(pol.theta0[: pol.n_motion] ** 2))
    assert sig == pytest.approx(0.005 * rms)
    np.testing.assert_allclose(sig * stds[pol.n_motion:], 0.5)
    np.testing.assert_array_equal(stds[: pol.n_motion], 1.0)
    # the optimizer's initial per-coordinate standard deviations are the requested ones
    st = run.optimizer.get_state()
    sd = run.optimizer.sigma * np.sqrt(np.sum(st.B**2, axis=1))
    np.testing.assert_allclose(sd[: pol.n_motion], 0.005 * rms)
    np.testing.assert_allclose(sd[pol.n_motion:], 0.5)


def test_stiffness_preset_passes_its_via_points_under_the_force():
    """Experiment B at robot scale: a few updates already meet the 1 % targets (docs/stiffness.md)."""
    task = build_task(preset("stiffness"))
    run = ImprovementRun(task, None, updates=10)
    res = run.run()
    assert res["unstable"] == 0
    assert run.first_success is not None
    r0 = run.rollouts.evaluate(run.policy.theta0[None])
    assert np.max(r0.via_point_errors) > run.via_tol  # the imitated DS with mid stiffness misses one


def test_bucket_preset_models_the_hand_and_refuses_a_bad_tool():
    doc = preset("bucket")
    assert doc["task"]["tool_spheres"]  # the Panda hand, not a point
    bad = copy.deepcopy(doc)
    bad["task"]["tool_spheres"] = [[0.0, 0.0, 0.1]]
    with pytest.raises(ConfigError, match=r"task\.tool_spheres"):
        build_task(bad)
    # a start where the point is free but the hand would overlap the bucket rim is refused
    bad = copy.deepcopy(doc)
    bad["task"]["starts"] = [[0.5 + 0.15 + 0.005 + 0.02, 0.0, 0.05]]  # 2 cm outside the wall, 5 cm up
    with pytest.raises(ConfigError, match="tool spheres"):
        build_task(bad)
