"""Tests of dspolicy.obstacles: signed distances, containment, configuration entries, validation."""

import numpy as np
import pytest

from dspolicy.improve.obstacles import Box, Bucket, Cylinder, Sphere, check_free, obstacle_from_dict, obstacles_from_config


def sdf(ob, x):
    return np.asarray(ob.sdf(np.asarray(x, float)))


# --------------------------------------------------------------------------
# signed distances, closed form
# --------------------------------------------------------------------------

def test_sphere_sdf_2d_and_3d():
    s3 = Sphere([1.0, 0.0, 0.0], 0.5)
    np.testing.assert_allclose(sdf(s3, [[1, 0, 0], [1, 0, 2], [1.3, 0, 0], [1, 0.5, 0]]), [-0.5, 1.5, -0.2, 0.0])
    s2 = Sphere([0.0, 0.0], 1.0)
    np.testing.assert_allclose(sdf(s2, [[3.0, 4.0]]), [4.0])
    assert s2.contains([[0.5, 0.5], [1.0, 0.0], [2.0, 0.0]]).tolist() == [True, False, False]  # surface is free


def test_sdf_is_vectorized_over_leading_dims_and_matches_numpy():
    s = Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    x = np.random.default_rng(0).normal(size=(4, 5, 3)) * 3
    out = sdf(s, x)
    assert out.shape == (4, 5)
    np.testing.assert_allclose(out, s.sdf_numpy(x), rtol=1e-12)


def test_box_sdf():
    b = Box([0.0, 0.0], [1.0, 2.0])
    # inside: distance to the nearest face; outside a face; outside a corner
    np.testing.assert_allclose(sdf(b, [[0.0, 0.0], [0.5, 1.9], [3.0, 0.0], [4.0, 6.0]]), [-1.0, -0.1, 2.0, 5.0])
    b3 = Box([1.0, 1.0, 1.0], [0.5, 0.5, 0.5])
    np.testing.assert_allclose(sdf(b3, [[1, 1, 1], [1, 1, 2], [2.5, 2.5, 1]]), [-0.5, 0.5, np.sqrt(2.0)])


def test_cylinder_sdf_3d_axis_z_from_the_bottom():
    c = Cylinder([0.0, 0.0, 1.0], radius=0.5, height=2.0)  # z in [1, 3]
    pts = [[0, 0, 2],      # centre: 0.5 to the side wall (1 to the caps)
           [0, 0, 0.5],    # below the bottom cap
           [0, 0, 3.25],   # above the top cap
           [1.5, 0, 2],    # beside
           [1.5, 0, 4.0],  # off the top rim: distance to the edge
           [0.0, 0.45, 2.9]]
    np.testing.assert_allclose(sdf(c, pts), [-0.5, 0.5, 0.25, 1.0, np.sqrt(2.0), -0.05])


def test_cylinder_in_2d_is_a_disc():
    c = Cylinder([1.0, 1.0], radius=0.5, height=10.0)
    np.testing.assert_allclose(sdf(c, [[1.0, 1.0], [1.0, 3.0]]), [-0.5, 1.5])


def test_bucket_inside_of_the_cup_is_free_and_walls_collide():
    b = Bucket([0.0, 0.0, 0.0], radius=0.1, height=0.2, wall=0.01, bottom=0.02)
    goal = b.inside_bottom + [0, 0, 0.005]  # just above the plate
    np.testing.assert_allclose(goal, [0, 0, 0.025])
    assert not b.contains(goal)
    np.testing.assert_allclose(sdf(b, goal), 0.005)
    cup = [0.0, 0.0, 0.1]  # well inside: 0.1 to the inner wall, 0.08 to the floor
    np.testing.assert_allclose(sdf(b, cup), 0.08)
    assert not b.contains(cup)
    wall = [0.105, 0.0, 0.1]
    assert b.contains(wall)
    np.testing.assert_allclose(sdf(b, wall), -0.005)
    bottom = [0.05, 0.03, 0.01]
    assert b.contains(bottom)
    np.testing.assert_allclose(sdf(b, bottom), -0.01)
    # above the rim: distance to the rim's top face
    np.testing.assert_allclose(sdf(b, [0.105, 0.0, 0.25]), 0.05)
    # over the opening: distance to the rim's inner edge
    np.testing.assert_allclose(sdf(b, [0.0, 0.0, 0.2 + 0.1]), np.hypot(0.1, 0.1))
    # outside, beside the wall; below the bottom
    np.testing.assert_allclose(sdf(b, [0.0, 0.3, 0.1]), 0.19)
    np.testing.assert_allclose(sdf(b, [0.0, 0.0, -0.04]), 0.04)


def test_bucket_2d_cross_section():
    b = Bucket([0.0, 0.0], radius=0.1, height=0.2, wall=0.01, bottom=0.01)
    assert b.contains([[0.105, 0.1], [0.0, 0.005], [-0.105, 0.1]]).tolist() == [True, True, True]
    assert b.contains([[0.0, 0.1], [0.2, 0.1], [0.0, 0.3]]).tolist() == [False, False, False]


# --------------------------------------------------------------------------
# configuration entries and validation
# --------------------------------------------------------------------------

@pytest.mark.parametrize("ob", [Sphere([0, 1, 2], 0.3), Box([0, 0], [1, 2]), Cylinder([0, 0, 0], 0.2, 0.4),
                                Bucket([1, 2, 3], 0.1, 0.3, wall=0.02, bottom=0.03)])
def test_dict_round_trip(ob):
    doc = ob.to_dict()
    assert doc["type"] == ob.kind
    back = obstacle_from_dict(doc)
    assert back == ob and type(back) is type(ob)
    assert type(ob).from_dict(doc) == ob


def test_from_dict_errors_name_the_problem():
    with pytest.raises(ValueError, match="unknown obstacle type 'cone'"):
        obstacle_from_dict({"type": "cone", "center": [0, 0]})
    with pytest.raises(ValueError, match="missing field 'radius'"):
        obstacle_from_dict({"type": "sphere", "center": [0, 0]})
    with pytest.raises(ValueError, match="unknown field.*'colour'"):
        obstacle_from_dict({"type": "sphere", "center": [0, 0], "radius": 1, "colour": "red"})
    assert obstacle_from_dict({"type": "bucket", "center": [0, 0, 0], "radius": 0.1, "height": 0.2}).wall == 0.01


def test_validation_errors_name_the_field():
    with pytest.raises(ValueError, match="radius"):
        Sphere([0, 0], -1.0)
    with pytest.raises(ValueError, match="half_sizes"):
        Box([0, 0], [1.0, -2.0])
    with pytest.raises(ValueError, match="half_sizes"):
        Box([0, 0, 0], [1.0, 2.0])
    with pytest.raises(ValueError, match="height"):
        Cylinder([0, 0, 0], 0.1, 0.0)
    with pytest.raises(ValueError, match="wall"):
        Bucket([0, 0, 0], 0.1, 0.2, wall=-0.01)
    with pytest.raises(ValueError, match="bottom"):
        Bucket([0, 0, 0], 0.1, 0.2, bottom=0.3)
    with pytest.raises(ValueError, match="center"):
        Sphere([0, np.nan], 1.0)
    with pytest.raises(ValueError, match="center has 2 entries, expected 3"):
        Sphere([0, 0], 1.0).validate(3)
    with pytest.raises(ValueError, match="dimension 4"):
        Cylinder([0, 0, 0, 0], 0.1, 0.2).validate(4)
    assert Sphere([0, 0, 0], 1.0).validate(3) is not None
    with pytest.raises(ValueError, match="obstacle 1: sphere: center"):
        obstacles_from_config([Sphere([0, 0], 1.0), {"type": "sphere", "center": [0, 0, 0], "radius": 1}], dim=2)


def test_check_free_rejects_an_obstacle_on_the_goal_or_a_start():
    obs = [Sphere([5.0, 5.0], 1.0), Box([0.0, 0.0], [0.5, 0.5])]
    check_free(obs, [[2.0, 2.0], [3.0, 3.0]], ["goal", "start 0"])
    with pytest.raises(ValueError, match=r"obstacle 1 \(box\) contains the goal"):
        check_free(obs, [[0.1, 0.0], [3.0, 3.0]], ["goal", "start 0"])
    with pytest.raises(ValueError, match=r"obstacle 0 \(sphere\) contains the start 0"):
        check_free(obs, [[2.0, 2.0], [5.0, 5.5]], ["goal", "start 0"])
    with pytest.raises(ValueError, match="center has 2 entries"):
        check_free(obs, [[0.0, 0.0, 0.0]], ["goal"])
    # a goal inside the cup of a bucket is fine
    b = Bucket([0.0, 0.0, 0.0], 0.1, 0.2)
    check_free([b], [b.inside_bottom + [0, 0, 0.01]], ["goal"])
