"""Tests of dspolicy.scenes: the bucket of the obstacle task, its goal, the hand spheres, the demos.

docs/method.md, section 3.4 (the tool model) and section 7 (experiment VI-A).  Values are
computed by hand from the bucket's geometry: radius 0.15 m, wall and plate 1 cm, height 0.15 m,
on the table at (0.5, 0, 0).
"""

import numpy as np
import pytest

from dspolicy.improve.obstacles import Bucket, obstacle_from_dict, tool_sdf
from dspolicy.scenes import BUCKET, BUCKET_GOAL, PANDA_HAND_SPHERES, make_bucket_demos

GOAL = np.asarray(BUCKET_GOAL)
CUP = Bucket([0.5, 0.0, 0.0], radius=0.15, height=0.15, wall=0.01, bottom=0.01)


def test_bucket_entry_is_the_documented_bucket():
    ob = obstacle_from_dict(BUCKET)
    assert ob == CUP
    assert ob.to_dict() == BUCKET


def test_goal_is_free_at_the_bottom_centre_of_the_cup():
    np.testing.assert_allclose(GOAL[:2], CUP.center[:2])
    # 2 cm above the plate (its top at z = 0.01), 15 cm from the inner wall
    assert float(CUP.sdf_numpy(GOAL)) == pytest.approx(0.02, abs=1e-15)
    np.testing.assert_allclose(CUP.inside_bottom + [0.0, 0.0, 0.02], GOAL, atol=1e-15)


def test_hand_spheres_clear_the_bucket_at_the_goal():
    """Per sphere, by hand: the fingertips 5 mm above the plate, the hand 1-4.5 cm from plate and rim."""
    S = np.asarray(PANDA_HAND_SPHERES)
    assert S.shape == (5, 4) and np.all(S[:, 3] > 0)
    per_sphere = [float(CUP.sdf_numpy(GOAL + s[:3])) - s[3] for s in S]
    expect = [0.05 - 0.01 - 0.035,                       # fingertips, centre z = 0.05, over the plate
              0.13 - 0.01 - 0.11,                        # hand, z = 0.13, over the plate
              0.16 - 0.01 - 0.11,                        # z = 0.16: the plate is nearer than the rim
              np.hypot(0.15, 0.19 - 0.15) - 0.11,        # z = 0.19: the rim's inner edge
              np.hypot(0.155 - 0.05 - 0.005, 0.30 - 0.15) - 0.10]  # link 6, 5 cm off the axis, z = 0.30
    np.testing.assert_allclose(per_sphere, expect, atol=1e-12)
    assert float(tool_sdf([CUP], S, GOAL)) == pytest.approx(0.005, abs=1e-12)


def test_three_hand_spheres_cover_the_hand_box():
    """The hand, a 0.2 x 0.06 m box 8-18 cm above the tips, lies inside spheres 1-3 at every height."""
    S = np.asarray(PANDA_HAND_SPHERES)[1:4]
    x, y, z = np.meshgrid(np.linspace(-0.1, 0.1, 21), np.linspace(-0.03, 0.03, 7), np.linspace(0.08, 0.18, 51))
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    inside = np.linalg.norm(pts[:, None, :] - S[None, :, :3], axis=-1) <= S[None, :, 3]
    assert inside.any(axis=1).all()
    assert np.hypot(0.1, 0.03) == pytest.approx(0.104, abs=5e-4)  # the corners' distance from the axis


def test_bucket_demos_shape_and_metadata():
    demos = make_bucket_demos()
    assert demos.positions.shape == (5, 300, 3)
    assert demos.dt == pytest.approx(0.01) and demos.name == "bucket"
    np.testing.assert_array_equal(demos.goal, GOAL)
    small = make_bucket_demos(n_demos=2, n_steps=50, dt=0.02, seed=3)
    assert small.positions.shape == (2, 50, 3) and small.dt == pytest.approx(0.02)
    np.testing.assert_array_equal(make_bucket_demos().positions, demos.positions)  # deterministic
    assert not np.allclose(make_bucket_demos(seed=1).positions, demos.positions)


def test_bucket_demos_end_at_the_goal_and_start_outside_the_bucket():
    demos = make_bucket_demos()
    P = demos.positions
    np.testing.assert_allclose(P[:, -1], np.broadcast_to(GOAL, (5, 3)), atol=1e-12)
    start = P[:, 0]
    horizontal = start[:, :2] - GOAL[:2]
    dist = np.linalg.norm(horizontal, axis=1)
    assert np.all((dist >= 0.35) & (dist <= 0.45))
    angle = np.mod(np.degrees(np.arctan2(horizontal[:, 1], horizontal[:, 0])), 360)
    assert np.all((angle >= 145) & (angle <= 215))  # from -x, as the arm reaches
    assert np.all((start[:, 2] >= 0.22) & (start[:, 2] <= 0.32))
    # outside: at least 0.35 - 0.16 = 0.19 from the bucket, and the hand is clear there too
    assert np.all(CUP.sdf_numpy(start) >= 0.19 - 1e-12)
    assert np.all(tool_sdf([CUP], PANDA_HAND_SPHERES, start) > 0)
    # minimum-jerk phase: at rest at both ends
    step = np.linalg.norm(np.diff(P, axis=1), axis=-1)
    assert np.all(step[:, 0] < 1e-3 * step.max(axis=1)) and np.all(step[:, -1] < 1e-3 * step.max(axis=1))


def test_bucket_demos_pass_through_the_wall_below_the_rim():
    """Recorded without the bucket: each demo crosses the wall annulus (rho in [0.15, 0.16]) below 0.15 m."""
    P = make_bucket_demos().positions
    rho = np.linalg.norm(P[..., :2] - CUP.center[:2], axis=-1)
    for i in range(P.shape[0]):
        in_wall = (rho[i] >= 0.15) & (rho[i] <= 0.16) & (P[i, :, 2] < 0.15)
        assert in_wall.any()
        assert CUP.contains(P[i]).any()  # samples inside the solid wall
        j = int(np.argmax(rho[i] < 0.155))  # where the demo crosses the middle of the wall
        assert P[i, j, 2] < 0.15
