"""Tests of dspolicy.improve.obstacles: signed distances, containment, tool spheres, config entries.

docs/method.md, section 3.4.  Besides closed-form values, two properties that the segment
collision test of ``dspolicy.improve.rollout`` relies on are checked with hypothesis for every
obstacle type in 2-D and 3-D: the sign of ``sdf`` agrees with a membership test written here from
the geometric definition, and ``sdf`` is 1-Lipschitz, ``|sdf(x) - sdf(y)| <= |x - y|`` (so is the
tool-sphere clearance ``min_j sdf(x + o_j) - r_j``), at random points including points inside,
near surfaces, edges and corners.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from improve_support import KINDS, feature_points, obstacles, point_pairs, points_near, unit

from dspolicy._jax import jax, jnp
from dspolicy.improve.obstacles import (
    Box,
    Bucket,
    Cylinder,
    Sphere,
    as_tool_spheres,
    check_free,
    obstacle_from_dict,
    obstacles_from_config,
    tool_sdf,
)


def sdf(ob, x):
    return ob.sdf_numpy(x)  # = the JAX sdf, test_sdf_is_vectorized_..._jax_matches_numpy


# --------------------------------------------------------------------------
# signed distances, closed form
# --------------------------------------------------------------------------

def test_sphere_sdf_2d_and_3d():
    s3 = Sphere([1.0, 0.0, 0.0], 0.5)
    np.testing.assert_allclose(sdf(s3, [[1, 0, 0], [1, 0, 2], [1.3, 0, 0], [1, 0.5, 0]]), [-0.5, 1.5, -0.2, 0.0])
    s2 = Sphere([0.0, 0.0], 1.0)
    np.testing.assert_allclose(sdf(s2, [[3.0, 4.0]]), [4.0])
    assert s2.contains([[0.5, 0.5], [1.0, 0.0], [2.0, 0.0]]).tolist() == [True, False, False]  # surface is free


@pytest.mark.parametrize("ob", [Sphere([0.5, -0.5, 1.0], 0.7), Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]),
                                Cylinder([0.0, 0.0, -1.0], 1.0, 2.0), Bucket([0.0, 0.0, 0.0], 1.0, 2.0, 0.1, 0.2),
                                Sphere([0.0, 1.0], 0.5), Box([0.0, 0.0], [1.0, 0.5]), Cylinder([1.0, 0.0], 0.5, 1.0),
                                Bucket([0.0, 0.0], 1.0, 2.0, 0.1, 0.2)], ids=repr)
def test_sdf_is_vectorized_over_leading_dims_and_jax_matches_numpy(ob):
    """The JAX sdf (used by the rollouts) equals the numpy one, also at and near the kinks."""
    rng = np.random.default_rng(0)
    feats = feature_points(ob)
    offsets = 10.0 ** rng.uniform(-9, 0, (len(feats), 20, 1)) * rng.normal(size=(len(feats), 20, ob.dim))
    near = feats[:, None, :] + offsets
    # compiled, as inside the rollouts
    jitted = jax.jit(lambda p, x: type(ob).sdf_from_params(p, x, jnp))
    np.testing.assert_allclose(jitted(ob.params(), near), ob.sdf_numpy(near), rtol=1e-12, atol=1e-15)
    x = rng.normal(size=(4, 5, ob.dim)) * 2
    out = np.asarray(ob.sdf(x))
    assert out.shape == (4, 5)
    np.testing.assert_allclose(out, ob.sdf_numpy(x), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(ob.contains(x), ob.sdf_numpy(x) < 0)
    with pytest.raises(ValueError, match="dimension"):
        ob.contains(np.zeros((2, ob.dim + 1)))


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
    np.testing.assert_allclose(b.sdf_numpy([[0.0, 0.1], [-0.3, 0.1]]), [0.09, 0.19])
    np.testing.assert_allclose(b.inside_bottom, [0.0, 0.01])


# --------------------------------------------------------------------------
# properties: sign and 1-Lipschitz continuity, every type, 2-D and 3-D
# --------------------------------------------------------------------------

def _inside(ob, x, margin):
    """Membership from the geometric definition (module docstring of obstacles).

    Whether ``x`` lies in the solid shrunk by ``margin`` (``margin < 0``: grown by ``-margin``).
    """
    x = np.asarray(x, float)
    d, c, m = ob.dim, ob.center, margin

    def between(lo, v, hi):
        return (lo + m < v) & (v < hi - m)

    if isinstance(ob, Box):
        return np.all(np.abs(x - c) < ob.half_sizes - m, axis=-1)
    if isinstance(ob, Sphere) or (isinstance(ob, Cylinder) and d == 2):
        return np.linalg.norm(x - c, axis=-1) < ob.radius - m
    if d == 2:
        rho, z = np.abs(x[..., 0] - c[0]), x[..., 1]
    else:
        rho, z = np.hypot(x[..., 0] - c[0], x[..., 1] - c[1]), x[..., 2]
    zc = c[-1]
    if isinstance(ob, Cylinder):
        return (rho < ob.radius - m) & between(zc, z, zc + ob.height)
    r, w = ob.radius, ob.wall
    walls = between(r, rho, r + w) & between(zc, z, zc + ob.height)
    plate = (rho < r + w - m) & between(zc, z, zc + ob.bottom)
    return walls | plate


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_sdf_is_1_lipschitz(kind, d, data):
    ob = data.draw(obstacles(kind, d))
    x, y = data.draw(point_pairs(ob))
    fx, fy = ob.sdf_numpy(np.stack([x, y]))  # = the JAX sdf (test above)
    assert abs(fx - fy) <= np.linalg.norm(x - y) * (1 + 1e-9) + 1e-12


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_sdf_sign_agrees_with_the_geometric_definition(kind, d, data):
    ob = data.draw(obstacles(kind, d))
    x = data.draw(points_near(ob))
    v = float(ob.sdf_numpy(x))
    tol = 1e-9  # round-off: coordinates are at most a few units
    if _inside(ob, x, tol):
        assert v < 0
    if not _inside(ob, x, -tol):
        assert v > 0
    assert ob.contains(x) == (v < 0)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_tool_sdf_is_1_lipschitz_and_the_minimum_over_pairs(data):
    d = data.draw(st.sampled_from([2, 3]))
    obs = [data.draw(obstacles(d=d)) for _ in range(data.draw(st.integers(1, 3)))]
    J = data.draw(st.integers(1, 3))
    spheres = np.array([np.append(0.3 * np.array(data.draw(unit)[:d]), data.draw(st.floats(0.0, 0.3)))
                        for _ in range(J)])
    x, y = data.draw(point_pairs(obs[data.draw(st.integers(0, len(obs) - 1))]))
    fx, fy = tool_sdf(obs, spheres, np.stack([x, y]))
    assert abs(fx - fy) <= np.linalg.norm(x - y) * (1 + 1e-9) + 1e-12
    expect = min(float(ob.sdf_numpy(x + s[:d])) - s[d] for ob in obs for s in spheres)
    assert fx == pytest.approx(expect, rel=1e-12, abs=1e-15)


def test_tool_sdf_closed_form_and_bad_spheres():
    ob = Sphere([0.0, 0.0, 0.0], 0.5)
    x = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    S = [[0.1, 0.0, 0.0, 0.2], [0.0, 0.0, 0.0, 0.0]]
    # min(|x + o| - 0.5 - r) over the two spheres
    np.testing.assert_allclose(tool_sdf([ob], S, x), [min(1.1 - 0.7, 1.0 - 0.5), min(np.hypot(0.1, 2.0) - 0.7, 1.5)])
    # no spheres: the point itself; no obstacles: +inf
    np.testing.assert_allclose(tool_sdf([ob], None, x), [0.5, 1.5])
    assert tool_sdf([], S, x).tolist() == [np.inf, np.inf]
    np.testing.assert_array_equal(as_tool_spheres(None, 3), np.zeros((1, 4)))
    np.testing.assert_array_equal(as_tool_spheres([0.0, 0.0, 0.1, 0.2], 3), [[0.0, 0.0, 0.1, 0.2]])
    for bad in ([[0.0, 0.0, 0.0, -0.1]], [[0.0, 0.0, 0.1]], [[np.nan, 0.0, 0.0, 0.1]], "x", []):
        with pytest.raises(ValueError, match="tool sphere"):
            as_tool_spheres(bad, 3)


# --------------------------------------------------------------------------
# configuration entries and validation
# --------------------------------------------------------------------------

@pytest.mark.parametrize("ob", [Sphere([0, 1, 2], 0.3), Box([0, 0], [1, 2]), Cylinder([0, 0, 0], 0.2, 0.4),
                                Bucket([1, 2, 3], 0.1, 0.3, wall=0.02, bottom=0.03)], ids=repr)
def test_dict_round_trip(ob):
    doc = ob.to_dict()
    assert doc["type"] == ob.kind
    back = obstacle_from_dict(doc)
    assert back == ob and type(back) is type(ob)
    assert hash(back) == hash(ob)
    assert type(ob).from_dict(doc) == ob
    assert obstacle_from_dict(ob) is ob
    np.testing.assert_array_equal(back.params(), ob.params())


def test_to_dict_values_and_inequality():
    assert Bucket([1, 2, 3], 0.1, 0.3).to_dict() == {"type": "bucket", "center": [1.0, 2.0, 3.0], "radius": 0.1,
                                                     "height": 0.3, "wall": 0.01, "bottom": 0.01}
    assert Sphere([0, 0], 1.0) != Sphere([0, 0], 2.0)
    assert Sphere([0, 0], 1.0) != Cylinder([0, 0], 1.0, 1.0)  # same disc in 2-D, another type


def test_from_dict_errors_name_the_problem():
    with pytest.raises(ValueError, match="unknown obstacle type 'cone'"):
        obstacle_from_dict({"type": "cone", "center": [0, 0]})
    with pytest.raises(ValueError, match="missing field 'radius'"):
        obstacle_from_dict({"type": "sphere", "center": [0, 0]})
    with pytest.raises(ValueError, match="missing field 'center'"):
        obstacle_from_dict({"type": "sphere", "radius": 1.0})
    with pytest.raises(ValueError, match="unknown field.*'colour'"):
        obstacle_from_dict({"type": "sphere", "center": [0, 0], "radius": 1, "colour": "red"})
    with pytest.raises(ValueError, match="mapping"):
        obstacle_from_dict([0, 0, 1])
    with pytest.raises(ValueError, match="has type 'box'"):
        Sphere.from_dict({"type": "box", "center": [0, 0], "radius": 1})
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
    with pytest.raises(ValueError, match="center"):
        Sphere("abc", 1.0)
    with pytest.raises(ValueError, match="center has 2 entries, expected 3"):
        Sphere([0, 0], 1.0).validate(3)
    with pytest.raises(ValueError, match="dimension 4"):
        Cylinder([0, 0, 0, 0], 0.1, 0.2).validate(4)
    s = Sphere([0, 0, 0], 1.0)
    assert s.validate(3) is s
    with pytest.raises(ValueError, match="obstacle 1: sphere: center"):
        obstacles_from_config([Sphere([0, 0], 1.0), {"type": "sphere", "center": [0, 0, 0], "radius": 1}], dim=2)
    assert obstacles_from_config(None) == ()


def test_check_free_rejects_an_obstacle_on_the_goal_or_a_start():
    obs = [Sphere([5.0, 5.0], 1.0), Box([0.0, 0.0], [0.5, 0.5])]
    check_free(obs, [[2.0, 2.0], [3.0, 3.0]], ["goal", "start 0"])
    with pytest.raises(ValueError, match=r"obstacle 1 \(box\) contains the goal"):
        check_free(obs, [[0.1, 0.0], [3.0, 3.0]], ["goal", "start 0"])
    with pytest.raises(ValueError, match=r"obstacle 0 \(sphere\) contains the start 0"):
        check_free(obs, [[2.0, 2.0], [5.0, 5.5]], ["goal", "start 0"])
    with pytest.raises(ValueError, match="center has 2 entries"):
        check_free(obs, [[0.0, 0.0, 0.0]], ["goal"])
    with pytest.raises(ValueError, match="point 1"):
        check_free(obs, [[2.0, 2.0], [5.0, 5.0]])
    with pytest.raises(ValueError, match="2 names for 1 points"):
        check_free(obs, [[2.0, 2.0]], ["a", "b"])
    # a goal inside the cup of a bucket is fine
    b = Bucket([0.0, 0.0, 0.0], 0.1, 0.2)
    check_free([b], [b.inside_bottom + [0, 0, 0.01]], ["goal"])


def test_check_free_with_tool_spheres():
    """The point is 0.2 from the sphere's surface: free alone, refused with a 0.25 tool sphere."""
    obs = [Sphere([1.0, 0.0], 0.3)]
    check_free(obs, [[0.5, 0.0]], ["start 0"])
    check_free(obs, [[0.5, 0.0]], ["start 0"], tool_spheres=[[0.0, 0.0, 0.15]])
    with pytest.raises(ValueError, match="contains the start 0"):
        check_free(obs, [[0.5, 0.0]], ["start 0"], tool_spheres=[[0.0, 0.0, 0.25]])
    # an offset pointing away keeps it free
    check_free(obs, [[0.5, 0.0]], ["start 0"], tool_spheres=[[-0.2, 0.0, 0.25]])
