"""The geometric floor of benchmarks/imitation_floor.py: points pushed out of obstacles, closed-form."""

import importlib.util
import pathlib

import numpy as np
import pytest

from dspolicy.improve.obstacles import Box, Cylinder, Sphere

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("imitation_floor", ROOT / "benchmarks" / "imitation_floor.py")
floor = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(floor)


def test_a_point_inside_a_sphere_moves_radially_to_its_surface_and_outside_points_stay():
    X = np.array([[1.5, 2.0, 0.0], [1.0, 2.0, 0.9], [5.0, 5.0, 5.0]])
    Y = floor.push_out(X, [Sphere([1.0, 2.0, 0.0], 2.0)])
    np.testing.assert_allclose(Y[0], [3.0, 2.0, 0.0])
    np.testing.assert_allclose(Y[1], [1.0, 2.0, 2.0])
    np.testing.assert_array_equal(Y[2], X[2])
    np.testing.assert_array_equal(X[0], [1.5, 2.0, 0.0])  # the input is not changed


def test_a_point_inside_a_box_moves_to_the_nearest_face():
    box = Box([0.0, 0.0], [2.0, 1.0])
    Y = floor.push_out(np.array([[1.8, 0.1], [-0.5, -0.7], [0.0, 3.0]]), [box])
    np.testing.assert_allclose(Y, [[2.0, 0.1], [-0.5, -1.0], [0.0, 3.0]])
    assert np.all(box.sdf_numpy(Y[:2]) > -1e-12)


def test_other_obstacles_are_refused_by_name():
    with pytest.raises(ValueError, match="Cylinder"):
        floor.push_out(np.zeros((1, 3)), [Cylinder([0.0, 0.0, 0.0], 1.0, 1.0)])
