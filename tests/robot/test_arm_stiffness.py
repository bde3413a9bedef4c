"""The stiffness task on the simulated arm (dspolicy.robot.tracking, dspolicy.improve.executed): the plane's maps,
one executed stiffness rollout costed by hand from the trajectory the arm recorded, a contact that stops the
tracking, and a tiny improvement run on the arm that resumes exactly."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import PandaSim, TrackingExecutor, track
    from dspolicy.robot.panda import panda_asset_dir
    from dspolicy.robot.tracking import plane_frame, stiffness_to_world, to_task, to_world

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "improve"))
from improve_support import hand_model  # noqa: E402

from dspolicy._cliutil import attach_arm  # noqa: E402
from dspolicy.improve import ImprovementRun  # noqa: E402
from dspolicy.improve.config import build_task  # noqa: E402
from dspolicy.improve.executed import ExecutedImpedanceRollouts  # noqa: E402
from dspolicy.improve.impedance import IMPEDANCE_COMPONENTS, stiffness_policy  # noqa: E402
from dspolicy.improve.presets import preset  # noqa: E402
from dspolicy.learn import scaled  # noqa: E402
from dspolicy.scenes import PANDA_PLANE  # noqa: E402

BASE = (-0.25, 0.0, 0.0)


def test_the_plane_maps_task_coordinates_onto_world_axes():
    plane = {"origin": [0.1, 0.2, 0.3], "e_u": [0.0, -1.0, 0.0], "e_v": [0.0, 0.0, 1.0], "k_normal": 700.0}
    origin, E = plane_frame(plane, 2)
    p = np.array([[0.05, -0.02], [0.0, 0.1]])
    world = to_world(p, origin, E)
    np.testing.assert_allclose(world, [[0.1, 0.2 - 0.05, 0.3 - 0.02], [0.1, 0.2, 0.4]], atol=1e-15)
    np.testing.assert_allclose(to_task(world + [0.003, 0.0, 0.0], origin, E), p, atol=1e-15)  # normal dropped
    np.testing.assert_allclose(stiffness_to_world([[300.0, 900.0]], E, 700.0), [[700.0, 300.0, 900.0]])
    np.testing.assert_allclose(to_world([0.0, 8.0], 0.0, E), [0.0, 0.0, 8.0])  # a force: no origin
    o3, E3 = plane_frame(None, 3)
    np.testing.assert_array_equal(to_world(world, o3, E3), world)
    np.testing.assert_array_equal(stiffness_to_world([1.0, 2.0, 3.0], E3), [1.0, 2.0, 3.0])
    for bad in ({**plane, "e_v": [0.0, 1.0, 0.0]}, {**plane, "e_u": [0.6, 0.8, 0.0]}):
        with pytest.raises(ValueError, match="two different world axes"):
            plane_frame(bad, 2)
    with pytest.raises(ValueError, match="needs"):
        plane_frame(None, 2)


def small_stiffness_policy():
    """A 2-D stiffness policy at arm scale: goal at the task's origin, components up to some 0.2 m away."""
    model = scaled(hand_model(d=2, K=3, goal=[0.0, 0.0]), 0.2)
    return stiffness_policy(model, (200.0, 2000.0), k0=[800.0, 1500.0])


def test_one_executed_stiffness_rollout_is_costed_from_the_trajectory_the_arm_recorded():
    pol = small_stiffness_policy()
    x0, T, dt = np.array([0.12, 0.1]), 300, 1e-3
    via = np.array([[0.08, 0.07]])
    arm = TrackingExecutor(BASE, dict(PANDA_PLANE), d=2)
    weights = {"terminal": 2.0, "via_point": 3.0, "acceleration": 0.5, "velocity": 0.7, "control": 1e-3,
               "stiffness": 1e-4}
    ro = ExecutedImpedanceRollouts(pol, x0, arm, dt=dt, n_steps=T, force=[0.0, 8.0], k_bounds=(200.0, 2000.0),
                                   via_points=via, weights=weights)
    theta = pol.theta0 + 0.3 * np.r_[np.zeros(pol.n_motion), np.ones(pol.n_extra)]  # a stiffer sample
    theta_b, _, outcomes = ro.execute(theta)
    o = outcomes[0][0]
    assert o["stop_step"] == -1 and o["stop_reason"] is None and arm.n_rollouts == 1
    X, cmd, K = o["x"], o["command"], ro.stiffness_profiles(theta)[0, 0]
    assert X.shape == (T + 1, 2) and cmd.shape == (T, 2)
    # what the arm ran: the point mass's x_d and K_P on the plane, the normal at k_normal, 8 N along world +x
    x_d = ro.model_rollouts.trajectories(theta, return_desired=True)[1][0, 0]
    origin, E = np.array(PANDA_PLANE["origin"]), np.array([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    xw = origin + x_d @ E.T
    kw = np.column_stack([K[:, 1], K[:, 0], np.full(T, PANDA_PLANE["k_normal"])])
    sim = PandaSim("empty", base=BASE)
    sim.reset(x0=xw[0])
    xdot = np.vstack([np.diff(xw, axis=0) / dt, np.diff(xw, axis=0)[-1:] / dt])
    plain = sim.run(xw, k_p=np.vstack([kw, kw[-1:]]), force=[8.0, 0.0, 0.0], xdot_d=xdot)
    np.testing.assert_allclose(o["x_world"], plain["x"], atol=1e-12)
    np.testing.assert_allclose(X, plain["x"][:, [1, 0]] - origin[[1, 0]], atol=1e-12)
    np.testing.assert_allclose(cmd, plain["command"][:T, [1, 0]], atol=1e-9)
    assert np.max(np.abs(plain["x"][:, 2] - origin[2])) < 5e-3  # held on the plane
    assert np.linalg.norm(X[-1] - X[0]) > 0.01  # the arm moved
    # the costs by hand from the recorded trajectory
    res = ro.evaluate(theta_b)
    V = np.diff(X, axis=0) / dt
    by_hand = {"terminal": np.sum((X[-1] - pol.attractor) ** 2),
               "via_point": np.min(np.sum((X - via[0]) ** 2, axis=1)),
               "acceleration": (np.linalg.norm(V[0]) + np.sum(np.linalg.norm(np.diff(V, axis=0), axis=1))) * dt,
               "velocity": np.sum(np.linalg.norm(V, axis=1)) * dt,
               "control": 0.5 * np.sum(cmd ** 2) * dt, "collision": 0.0, "imitation": 0.0,
               "stiffness": np.sum(np.linalg.norm(K, axis=1)) * dt}
    for name, value in by_hand.items():
        assert res.raw_components[name][0] == pytest.approx(value, rel=1e-9, abs=1e-15), name
    total = sum(weights.get(c, 0.0) * by_hand[c] for c in IMPEDANCE_COMPONENTS)
    assert res.total[0] == pytest.approx(total, rel=1e-9)
    assert res.via_point_errors[0, 0] == pytest.approx(np.sqrt(by_hand["via_point"]))
    assert not res.collided.any() and res.stable.all()


def test_a_contact_stops_the_tracking():
    sim = PandaSim("empty", base=BASE)
    T = 400
    x_d = np.tile([0.3, 0.0, 0.04], (T + 1, 1))
    out = track(sim, x_d, np.full((T, 3), 200.0), force=[0.0, 0.0, -40.0])  # 20 cm down at rest: the table
    t_c = out["stop_step"]
    assert out["stop_reason"] == "contact" and 0 < t_c < T and out["contacts"] >= 0
    assert np.all(out["x"][t_c:] == out["x"][t_c]) and np.all(out["command"][t_c:] == 0.0)
    assert np.any(out["command"][:t_c] != 0.0)


def tiny_stiffness_doc(updates=2, model=None):
    """The stiffness preset on the arm, 0.3 s, popsize 3; its model fitted, or the saved one at ``model``."""
    doc = preset("stiffness")
    doc["task"].update(rollouts="panda", n_steps=300)
    doc["optimizer"].update(popsize=3, updates=updates)
    if model is not None:
        doc["model"] = {"path": str(model)}
    return doc


def _history(run):
    return [dict(row) for row in run.history]


@pytest.mark.slow  # the preset's fit, and some 20 arm rollouts of 0.3 s
def test_an_improvement_run_of_the_stiffness_task_on_the_arm_resumes_exactly(tmp_path):
    task = attach_arm(build_task(tiny_stiffness_doc()))
    assert isinstance(task.executor, TrackingExecutor) and task.executor.d == 2
    run = ImprovementRun(task, str(tmp_path / "a"))
    result = run.run()
    assert result["rollouts"] == 6 and result["updates"] == 2 and result["n_steps"] == 300
    assert isinstance(run.rollouts, ExecutedImpedanceRollouts)
    assert task.executor.n_rollouts >= 2 * (3 + 1) + 1
    assert np.isfinite(result["final_cost"]) and len(result["via_point_errors"]) == 4
    # an interrupted run resumed repeats the history; the fitted model is saved, so as not to fit it twice more
    task.model.save(tmp_path / "model.json")
    saved = tmp_path / "model.json"
    ref = ImprovementRun(attach_arm(build_task(tiny_stiffness_doc(model=saved))), str(tmp_path / "b"))
    ref.run()
    first = ImprovementRun(attach_arm(build_task(tiny_stiffness_doc(updates=1, model=saved))), str(tmp_path / "c"))
    first.run()
    again = ImprovementRun(attach_arm(build_task(tiny_stiffness_doc(model=saved))), str(tmp_path / "c"))
    again.open(resume=True)
    again.run()
    again.close()
    assert _history(again) == _history(ref) and len(ref.history) == 2
