"""dspolicy.learn.transforms: a model moved to a new goal (paper Fig. 13) and rescaled; docs/method.md, 2.6.

Condition (41) at the new attractor is judged here, with ``eigvalsh(A + A^T)`` and
``b + A x_g``.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy import GMRDS, StableDS
from dspolicy.learn import scaled, with_goal

EPS = 0.05


def assert_41(model, eps, goal):
    """(41) at ``goal`` with margin ``eps``, computed here."""
    A, b = model.A_, model.b_
    scale = 1.0 + np.abs(A).max()
    assert np.max(np.linalg.eigvalsh(A + np.swapaxes(A, 1, 2))) <= -eps + 1e-10 * scale
    np.testing.assert_allclose(b + np.einsum("kij,j->ki", A, goal), 0.0, rtol=0,
                               atol=1e-12 * scale * (1 + np.abs(goal).max()))
    np.testing.assert_array_equal(model.attractor_, goal)


def stable_arrays(seed=0, K=3, d=2):
    """Arrays of a K-component stable mixture: A_k = -(M M^T + eps I) + skew."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(K, d, d))
    W = rng.normal(size=(K, d, d))
    A = -(M @ np.swapaxes(M, 1, 2) + EPS * np.eye(d)) + (W - np.swapaxes(W, 1, 2))
    C = rng.normal(size=(K, d, d)) * 0.3
    covs = C @ np.swapaxes(C, 1, 2) + 0.2 * np.eye(d)
    return rng.dirichlet(np.ones(K) * 3), rng.normal(size=(K, d)), covs, A, np.array([0.4, -0.3, 0.2][:d])


@pytest.fixture(scope="module")
def model():
    priors, means, covs, A, xg = stable_arrays()
    return StableDS.from_arrays(priors, means, covs, A, xg, eps=EPS)


@pytest.fixture(scope="module")
def gmr():
    priors, means, covs, A, _ = stable_arrays(1)
    b = np.random.default_rng(1).normal(size=(3, 2))  # not tied to the attractor
    return GMRDS.from_arrays(priors, means, covs, A, [0.1, 0.2], b=b)


X = np.random.default_rng(0).normal(size=(50, 2))


# --------------------------------------------------------------------------
# with_goal, mode="translate"
# --------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["model", "gmr"])
def test_translate_is_a_rigid_shift(request, which):
    m = request.getfixturevalue(which)
    delta = np.array([0.3, -0.2])
    moved = with_goal(m, m.attractor_ + delta)
    assert type(moved) is type(m)
    np.testing.assert_allclose(moved.predict(X + delta), m.predict(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(moved.A_, m.A_)
    np.testing.assert_allclose(moved.means_x_, m.means_x_ + delta, rtol=1e-15)
    np.testing.assert_array_equal(moved.covariances_x_, m.covariances_x_)
    np.testing.assert_allclose(moved.b_, m.b_ - m.A_ @ delta, rtol=1e-14)
    np.testing.assert_allclose(moved.attractor_, m.attractor_ + delta, rtol=1e-15)


def test_translate_keeps_condition_41(model):
    goal = np.array([5.0, -7.0])
    moved = with_goal(model, goal)
    assert_41(moved, EPS, goal)
    assert moved.eps_ == model.eps_


def test_with_goal_leaves_the_original_alone(model):
    before = {k: np.copy(getattr(model, k)) for k in ("means_x_", "b_", "attractor_")}
    with_goal(model, [1.0, 1.0])
    with_goal(model, [1.0, 1.0], mode="attractor")
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(model, k), v)


# --------------------------------------------------------------------------
# with_goal, mode="attractor"
# --------------------------------------------------------------------------


def test_attractor_mode_keeps_the_mixture_and_moves_the_zero(model):
    goal = model.attractor_ + np.array([-0.5, 0.4])
    moved = with_goal(model, goal, mode="attractor")
    np.testing.assert_array_equal(moved.means_x_, model.means_x_)
    np.testing.assert_array_equal(moved.covariances_x_, model.covariances_x_)
    np.testing.assert_array_equal(moved.A_, model.A_)
    np.testing.assert_allclose(moved.predict(goal[None])[0], 0.0, atol=1e-12)
    assert_41(moved, EPS, goal)
    # the weights are those of the model: f'(x) = sum_k w_k(x) A_k (x - x_g')
    w = model.weights(X)
    expected = np.einsum("nk,kij,nj->ni", w, model.A_, X - goal)
    np.testing.assert_allclose(moved.predict(X), expected, rtol=1e-10, atol=1e-12)
    # the joint GMM's velocity means stay consistent with the new b_k
    np.testing.assert_allclose(moved.means_[:, 2:], np.einsum("kij,kj->ki", moved.A_, moved.means_x_) + moved.b_,
                               atol=1e-12)


def test_attractor_mode_needs_a_tied_bias(gmr):
    with pytest.raises(ValueError, match="mode='attractor'"):
        with_goal(gmr, [0.0, 0.0], mode="attractor")
    # a GMRDS whose b_k happen to be -A_k x_g is accepted
    tied = gmr.with_arrays(b=-np.einsum("kij,j->ki", gmr.A_, gmr.attractor_))
    moved = with_goal(tied, [1.0, 2.0], mode="attractor")
    np.testing.assert_allclose(moved.predict([[1.0, 2.0]]), 0.0, atol=1e-12)
    # "tied" is the round-off rule of (41): |b_k + A_k x_g| <= 1e-9 (1 + max|A|) (1 + |x_g|)
    bound = 1e-9 * (1 + np.abs(gmr.A_).max()) * (1 + np.linalg.norm(gmr.attractor_))
    for factor, accepted in [(0.5, True), (2.0, False)]:
        b = tied.b_.copy()
        b[2, 0] += factor * bound
        if accepted:
            with_goal(tied.with_arrays(b=b), [1.0, 2.0], mode="attractor")
        else:
            with pytest.raises(ValueError, match="mode='attractor'"):
                with_goal(tied.with_arrays(b=b), [1.0, 2.0], mode="attractor")


def test_with_goal_on_a_fitted_model(stable_synth3):
    m = stable_synth3
    goal = m.attractor_ + np.array([0.2, -0.1, 0.3])
    for mode in ("translate", "attractor"):
        moved = with_goal(m, goal, mode=mode)
        assert_41(moved, m.eps, goal)
        assert moved.fit_info_ == m.fit_info_
        np.testing.assert_allclose(moved.predict(goal), 0.0, atol=1e-12)


@settings(max_examples=15, deadline=None)
@given(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), st.sampled_from(["translate", "attractor"]))
def test_every_new_goal_is_reached_from_far_away(model, goal, mode):
    goal = np.array(goal)
    moved = with_goal(model, goal, mode=mode)
    x0 = goal + np.array([[40.0, -30.0], [-25.0, 35.0]])
    dt = 0.5 / float(np.max(np.abs(np.linalg.eigvals(model.A_))))
    traj = moved.simulate(x0, dt, 2000, method="rk4")
    dist = np.linalg.norm(traj - goal, axis=-1)
    # |x - x_g'| never grows (41), up to round-off near the goal
    assert np.all(dist[:, 1:] - dist[:, :-1] * (1 + 1e-9) - 1e-12 * (1 + np.abs(goal).max()) <= 0)
    assert np.all(dist[:, -1] < 1e-2 * dist[:, 0])


def test_bad_goals_are_refused(model):
    for bad in ([1.0], [np.nan, 0.0], [np.inf, 0.0], "x"):
        with pytest.raises(ValueError):
            with_goal(model, bad)
    with pytest.raises(ValueError, match="mode"):
        with_goal(model, [0.0, 0.0], mode="shift")


# --------------------------------------------------------------------------
# scaled
# --------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["model", "gmr"])
@pytest.mark.parametrize("s", [1e-3, 7.5])
def test_scaled_is_the_same_motion_in_new_units(request, which, s):
    m = request.getfixturevalue(which)
    ms = scaled(m, s)
    np.testing.assert_array_equal(ms.A_, m.A_)
    # f_s(s x) = s f(x), and the weights move with the points
    np.testing.assert_allclose(ms.predict(s * X), s * m.predict(X), rtol=1e-10, atol=1e-13 * s)
    np.testing.assert_allclose(ms.weights(s * X), m.weights(X), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ms.attractor_, s * m.attractor_, rtol=1e-15)
    np.testing.assert_allclose(ms.means_x_, s * m.means_x_, rtol=1e-15)
    np.testing.assert_allclose(ms.covariances_x_, s**2 * m.covariances_x_, rtol=1e-15)
    np.testing.assert_allclose(ms.velocity_covariances_, s**2 * m.velocity_covariances_, rtol=1e-15)
    np.testing.assert_allclose(ms.means_, s * m.means_, rtol=1e-13, atol=1e-15 * s)
    np.testing.assert_allclose(ms.covariances_, s**2 * m.covariances_, rtol=1e-13, atol=1e-15 * s**2)


def test_scaled_keeps_condition_41(model):
    ms = scaled(model, 1e-2)
    assert_41(ms, EPS, 1e-2 * model.attractor_)


def test_scaled_and_with_goal_commute(model):
    s, goal = 0.3, np.array([2.0, -1.0])
    a = scaled(with_goal(model, goal), s)
    b = with_goal(scaled(model, s), s * goal)
    np.testing.assert_allclose(a.predict(s * X), b.predict(s * X), rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("s", [0.0, -1.0, float("nan"), float("inf")])
def test_scaled_refuses_bad_factors(model, s):
    with pytest.raises(ValueError, match="scale"):
        scaled(model, s)
