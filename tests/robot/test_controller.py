"""The impedance controller of the simulated Panda (dspolicy.robot.controller).

The control law (paper (50)-(52), docs/robot.md)::

    tau = J_p^T (K_P (x_d - x) + K_D (xdot_d - xdot)) + J_r^T (K_R e_R - D_R omega)
        + N (K_N (q_0 - q) - D_N qdot) + qfrc_bias,     N = I - J^T (J J^T)^-1 J

checked term by term against a reference written here, then through its
consequences on the running arm: the steady-state deviation under an
external tool force is F / K_P (per axis for a diagonal K_P), stiffness
schedules stay stable.  Also :func:`apply_tool_force` (a pure force at the
tool point) and :class:`ContactCounter` (robot-bucket contact pairs).
"""

from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import PandaSim, panda_asset_dir
    from dspolicy.robot.controller import ContactCounter, apply_tool_force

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
    """Hold the tool at X0 with stiffness ``k_p`` under an external ``force`` for ``seconds``."""
    sim.reset(x0=X0)
    n = int(seconds / sim.dt)
    return sim.run(np.tile(X0, (n, 1)), k_p=k_p, force=force)


def site_jacobian(sim):
    m, d = sim.model, sim.data
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, sim.site)
    return np.vstack([jp, jr])[:, sim.dof]


# --------------------------------------------------------------------------
# the control law, term by term
# --------------------------------------------------------------------------


@pytest.mark.parametrize("k_p", [400.0, np.array([200.0, 900.0, 500.0])])
def test_torque_is_task_force_plus_nullspace_posture(sim_nofric, k_p):
    sim = sim_nofric
    m, d, ctrl = sim.model, sim.data, sim.controller
    q = sim.reset(x0=X0)
    q0 = q + np.array([0.1, -0.05, 0.08, 0.05, -0.1, 0.07, 0.1])
    ctrl.reset(R_d=None, q0=q0)  # the current orientation is the target: no rotation error
    qd = np.array([0.05, -0.03, 0.02, 0.04, -0.06, 0.03, 0.05])
    d.qvel[sim.dof] = qd
    mujoco.mj_forward(m, d)  # Coriolis terms of qfrc_bias at this velocity
    x = d.site_xpos[sim.site].copy()
    delta = np.array([0.01, -0.02, 0.015])
    xdot_d = np.array([0.02, 0.0, -0.01])

    tau = ctrl.compute(x + delta, xdot_d, k_p)

    J = site_jacobian(sim)
    M = np.zeros((m.nv, m.nv))
    if hasattr(d, "qM"):  # MuJoCo 3 takes data.qM, MuJoCo 4 data
        mujoco.mj_fullM(m, M, d.qM)
    else:
        mujoco.mj_fullM(m, d, M)
    Ma = M[np.ix_(sim.dof, sim.dof)]
    lam = np.linalg.inv(J @ np.linalg.solve(Ma, J.T))  # operational-space inertia
    mass, inertia_rot = np.trace(lam[:3, :3]) / 3, np.trace(lam[3:, 3:]) / 3
    assert ctrl.mass == pytest.approx(mass, rel=1e-9)  # estimated at reset (same posture)
    v = J @ qd
    k_d = 2.0 * ctrl.zeta * np.sqrt(np.asarray(k_p) * ctrl.mass)
    d_rot = 2.0 * ctrl.zeta_rot * np.sqrt(ctrl.k_rot * inertia_rot)
    F = np.concatenate([k_p * delta + k_d * (xdot_d - v[:3]), -d_rot * v[3:]])
    t0 = ctrl.k_null * (q0 - q) - 2.0 * np.sqrt(ctrl.k_null) * qd
    N = np.eye(7) - J.T @ np.linalg.solve(J @ J.T, J)
    expected = J.T @ F + N @ t0 + d.qfrc_bias[sim.dof]
    np.testing.assert_allclose(tau, expected, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(d.ctrl, tau)
    # the posture term makes no force at the tool: J^+T (tau - bias) is the task wrench alone
    np.testing.assert_allclose(np.linalg.solve(J @ J.T, J @ (tau - d.qfrc_bias[sim.dof])), F, rtol=1e-8, atol=1e-10)
    assert np.linalg.norm(N @ t0) > 0.1  # and it is not zero here
    sim.reset(x0=X0)


# --------------------------------------------------------------------------
# consequences on the running arm
# --------------------------------------------------------------------------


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
    np.testing.assert_allclose(dev, np.array([FORCE, FORCE, -FORCE]) / K, rtol=0.05)
    np.testing.assert_array_equal(res["k_p"][0], K)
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
    np.testing.assert_array_equal(res["k_p"], k)
    dev = res["x"][:, 0] - X0[0]
    assert dev[2499] == pytest.approx(FORCE / 100.0, rel=0.05)
    assert dev[-1] == pytest.approx(FORCE / 1000.0, rel=0.05)
    assert np.abs(dev).max() < 1.2 * FORCE / 100.0  # no overshoot beyond the soft deviation


def test_stiffness_sine_is_stable(sim_nofric):
    sim_nofric.reset(x0=X0)
    res = sim_nofric.run(lambda t: X0 + [0.0, 0.05 * np.sin(2 * np.pi * 0.5 * t), 0.0], duration=2.0,
                         k_p=lambda t: 550.0 + 450.0 * np.sin(2 * np.pi * 2.0 * t), force=[0, 0, -FORCE])
    assert res["stable"], res["unstable_reason"]
    t = np.arange(2000) * sim_nofric.dt
    np.testing.assert_allclose(res["k_p"], 550.0 + 450.0 * np.sin(2 * np.pi * 2.0 * t))  # the schedule used
    assert res["tracking_error_rms"] < 0.03
    assert np.all(np.isfinite(res["x"]))


# --------------------------------------------------------------------------
# external force, contacts
# --------------------------------------------------------------------------


def test_apply_tool_force_is_a_pure_force_at_the_tool(sim_nofric):
    sim = sim_nofric
    m, d = sim.model, sim.data
    sim.reset(x0=X0)
    mujoco.mj_forward(m, d)
    F = np.array([3.0, -2.0, 5.0])
    apply_tool_force(m, d, sim.tool_body, sim.site, F)
    r = d.site_xpos[sim.site] - d.xipos[sim.tool_body]  # xfrc_applied acts at the centre of mass
    assert np.linalg.norm(r) > 0.01
    np.testing.assert_allclose(d.xfrc_applied[sim.tool_body], np.concatenate([F, np.cross(r, F)]), atol=1e-12)
    apply_tool_force(m, d, sim.tool_body, sim.site, None)
    np.testing.assert_array_equal(d.xfrc_applied[sim.tool_body], 0.0)


def test_contact_counter_counts_robot_bucket_pairs_only():
    # geoms 0, 1: robot; 2, 3: bucket; 4: table
    counter = ContactCounter(SimpleNamespace(ngeom=5), robot_geoms=[0, 1], bucket_geoms=[2, 3])
    pairs = np.array([[0, 2], [3, 1], [0, 1], [0, 4], [2, 4], [1, 3], [4, 4]])
    data = SimpleNamespace(ncon=len(pairs), contact=SimpleNamespace(geom=pairs))
    assert counter(data) == 3
    assert sorted(counter.robot_geoms_in_contact(data)) == [0, 1, 1]
    data.ncon = 2  # only the first ncon rows are current
    assert counter(data) == 2
    empty = ContactCounter(SimpleNamespace(ngeom=5), robot_geoms=[0, 1], bucket_geoms=[])
    data.ncon = len(pairs)
    assert not empty.enabled and empty(data) == 0 and empty.robot_geoms_in_contact(data) == []


def test_contact_counter_matches_mujoco_contacts(sim_bucket):
    m, d = sim_bucket.model, sim_bucket.data
    sim_bucket.reset(x0=[0.345, 0.0, 0.08])  # the fingers inside the bucket wall (radius 0.15..0.16)
    mujoco.mj_forward(m, d)
    robot = {g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("panda/")}
    bucket = {g for g in range(m.ngeom) if m.geom(g).name.startswith("bucket")}
    expected = sum(1 for g1, g2 in d.contact.geom[: d.ncon]
                   if (g1 in robot and g2 in bucket) or (g1 in bucket and g2 in robot))
    assert expected > 0
    assert sim_bucket.contact_counter(d) == expected
    sim_bucket.reset(x0=X0)


def test_contact_with_bucket_is_detected(sim_bucket):
    sim_bucket.reset(x0=X0)
    t = np.arange(2000) * sim_bucket.dt
    # straight down onto the bucket rim (radius 0.15..0.16 around x = 0.5)
    xd = X0 + np.outer(np.minimum(t / 1.5, 1.0), [0.155, 0.0, -0.35])
    res = sim_bucket.run(xd, k_p=500.0)
    assert res["stable"], res["unstable_reason"]
    assert res["contacts"] > 0 and res["contact_steps"] > 0
    # the totals agree with the per-step counts, and every pair has one robot body
    assert res["contacts"] == res["contacts_per_step"].sum()
    assert res["contact_steps"] == np.count_nonzero(res["contacts_per_step"])
    assert sum(res["contact_bodies"].values()) == res["contacts"]
    assert set(res["contact_bodies"]) <= {"panda0_link7", "panda0_leftfinger", "panda0_rightfinger"}
    # no contact before the tool comes down to the rim (z = 0.15)
    first = int(np.argmax(res["contacts_per_step"] > 0))
    assert res["x"][first, 2] < 0.2
    # the same hold above the bucket touches nothing
    res = hold(sim_bucket, 300.0, None, 0.3)
    assert res["contacts"] == 0 and res["contact_bodies"] == {}
