"""A DS moved to a new goal (paper Fig. 13): dspolicy.ds.with_goal."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy import StableDS
from dspolicy.data import make_synthetic
from dspolicy.learn import with_goal


@pytest.fixture(scope="module")
def model():
    return StableDS(3, random_state=0).fit(make_synthetic(n_demos=3, n_steps=200, d=2, seed=0))


def test_translate_is_a_rigid_shift(model):
    delta = np.array([0.3, -0.2])
    moved = with_goal(model, model.attractor_ + delta)
    x = np.random.default_rng(0).normal(size=(50, 2))
    np.testing.assert_allclose(moved.predict(x + delta), model.predict(x), atol=1e-12)
    np.testing.assert_allclose(moved.attractor_, model.attractor_ + delta)
    assert moved.check_stability().stable


def test_attractor_mode_keeps_the_mixture_and_moves_the_zero(model):
    goal = model.attractor_ + np.array([-0.5, 0.4])
    moved = with_goal(model, goal, mode="attractor")
    np.testing.assert_array_equal(moved.means_x_, model.means_x_)
    np.testing.assert_allclose(moved.predict(goal[None])[0], 0.0, atol=1e-12)
    assert moved.check_stability().stable
    # the joint GMM's velocity means stay consistent with the new b_k
    d = moved.means_x_.shape[1]
    np.testing.assert_allclose(moved.means_[:, d:], np.einsum("kij,kj->ki", moved.A_, moved.means_x_) + moved.b_,
                               atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), st.sampled_from(["translate", "attractor"]))
def test_every_new_goal_is_reached_from_far_away(model, goal, mode):
    goal = np.array(goal)
    moved = with_goal(model, goal, mode=mode)
    x0 = goal + np.array([[40.0, -30.0], [-25.0, 35.0]])
    dt = 0.5 / float(np.max(np.abs(np.linalg.eigvals(model.A_))))
    traj = moved.simulate(x0, dt, 2000, method="rk4")
    assert np.all(np.isfinite(traj))
    dist = np.linalg.norm(traj - goal, axis=-1)
    # |x - x_g'| never grows (41), up to round-off near the goal
    assert np.all(dist[:, 1:] - dist[:, :-1] * (1 + 1e-9) - 1e-12 * (1 + np.abs(goal).max()) <= 0)
    assert np.all(dist[:, -1] < 1e-2 * dist[:, 0])


def test_bad_goals_are_refused(model):
    for bad in ([1.0], [np.nan, 0.0], "x"):
        with pytest.raises(ValueError):
            with_goal(model, bad)
    with pytest.raises(ValueError, match="mode"):
        with_goal(model, [0.0, 0.0], mode="shift")
