"""Tests of dspolicy.data._synthetic: curved reaching motions with exact velocities.

The generator solves ``edot = -k e + w0 |e| J e`` (``e = x - goal``, ``J``
rotates the first two coordinates, ``k = 8 / ((n_steps - 1) dt)``,
``w0 = 2 k``) in closed form; ``J e`` is orthogonal to ``e``, so
``|e(t)| = |e(0)| exp(-k t)`` and the first two coordinates turn by
``w0 |e(0)| (1 - exp(-k t)) / k``.
"""

import warnings

import numpy as np
import pytest

from dspolicy.data import make_synthetic
from dspolicy.exceptions import DataError


def _rates(n_steps, dt):
    k = 8.0 / ((n_steps - 1) * dt)
    return k, 2.0 * k


def _ode(e, k, w0):
    """The right-hand side -k e + w0 |e| J e, row by row."""
    out = -k * e
    if e.shape[1] >= 2:
        r = np.linalg.norm(e, axis=1)
        out[:, 0] += -w0 * r * e[:, 1]
        out[:, 1] += w0 * r * e[:, 0]
    return out


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_make_synthetic_reaches_goal(d):
    demos = make_synthetic(n_demos=4, n_steps=200, d=d, dt=0.01)
    assert demos.positions.shape == (4, 200, d)
    assert demos.name == f"synthetic-{d}d"
    np.testing.assert_array_equal(demos.goal, np.zeros(d))
    np.testing.assert_allclose(demos.times, np.tile(np.arange(200) * 0.01, (4, 1)), rtol=1e-15)
    starts = demos.positions[:, 0]
    dist0 = np.linalg.norm(starts - demos.goal, axis=1)
    assert np.all((dist0 >= 0.85) & (dist0 <= 1.15))
    dist_end = np.linalg.norm(demos.end_points - demos.goal, axis=1)
    # |e(T)| = |e(0)| exp(-8)
    np.testing.assert_allclose(dist_end, dist0 * np.exp(-8.0), rtol=1e-12)
    # exact velocities agree with finite differences of the positions
    fd = demos.with_finite_difference_velocities()
    _, Xd = demos.stacked()
    _, Xd_fd = fd.stacked()
    err = np.median(np.linalg.norm(Xd - Xd_fd, axis=1))
    assert err < 0.05 * np.median(np.linalg.norm(Xd, axis=1))


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_make_synthetic_closed_form(d):
    n_steps, dt = 120, 0.02
    goal = np.arange(1.0, d + 1.0)
    demos = make_synthetic(n_demos=3, n_steps=n_steps, d=d, dt=dt, goal=goal, seed=7)
    k, w0 = _rates(n_steps, dt)
    t = np.arange(n_steps) * dt
    for i in range(3):
        p, v, _ = demos.trajectory(i)
        e = p - goal
        r = np.linalg.norm(e, axis=1)
        # the distance to the goal decays exactly as exp(-k t)
        np.testing.assert_allclose(r, r[0] * np.exp(-k * t), rtol=1e-12)
        # the velocities are the ODE's right-hand side at the positions
        np.testing.assert_allclose(v, _ode(e, k, w0), rtol=1e-10, atol=1e-12)
        # coordinates 3.. are not rotated: they decay like the distance
        np.testing.assert_allclose(e[:, 2:], e[0, 2:] * np.exp(-k * t)[:, None], rtol=1e-12, atol=1e-15)
        if d >= 2:
            # the first two coordinates turn by w0 r0 (1 - exp(-k t)) / k = 2 r0 (1 - exp(-k t))
            ang = np.unwrap(np.arctan2(e[:, 1], e[:, 0]))
            np.testing.assert_allclose(ang - ang[0], 2.0 * r[0] * (1.0 - np.exp(-k * t)), rtol=0, atol=1e-9)


@pytest.mark.parametrize("d", [2, 3, 6])
def test_make_synthetic_starts_in_a_cap(d):
    demos = make_synthetic(n_demos=50, n_steps=10, d=d, seed=3)
    u0 = np.ones(d)
    u0[0] = 2.0
    u0 /= np.linalg.norm(u0)
    e0 = demos.positions[:, 0]
    cos = e0 @ u0 / np.linalg.norm(e0, axis=1)
    # within 35 degrees of the common start direction, and spread over the cap
    assert np.all(cos >= np.cos(np.deg2rad(35.0)) - 1e-12)
    assert cos.min() < np.cos(np.deg2rad(20.0))
    r0 = np.linalg.norm(e0, axis=1)
    assert r0.min() < 0.9 and r0.max() > 1.1


def test_make_synthetic_1d_starts_on_the_positive_side():
    demos = make_synthetic(n_demos=5, n_steps=50, d=1, goal=[-2.0])
    e0 = demos.positions[:, 0, 0] + 2.0
    assert np.all((e0 >= 0.85) & (e0 <= 1.15))
    assert len(set(e0.tolist())) == 5


def test_make_synthetic_curved_and_goal():
    demos = make_synthetic(n_demos=3, d=2, goal=[1.0, -2.0])
    np.testing.assert_array_equal(demos.goal, [1.0, -2.0])
    p = demos.positions[0] - demos.goal
    # not a straight line: the path turns by more than 45 degrees
    a0 = np.arctan2(p[0, 1], p[0, 0])
    a1 = np.arctan2(p[100, 1], p[100, 0])
    assert abs(np.angle(np.exp(1j * (a1 - a0)))) > np.pi / 4


def test_make_synthetic_demos_end_together():
    # consistent demos: no OutlierDemoWarning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_synthetic(n_demos=4, d=2)
        make_synthetic(n_demos=6, d=3, noise=0.01)


def test_make_synthetic_deterministic_and_noise():
    a = make_synthetic(seed=3, noise=0.01)
    b = make_synthetic(seed=3, noise=0.01)
    c = make_synthetic(seed=4, noise=0.01)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert not np.array_equal(a.positions, c.positions)
    clean = make_synthetic(seed=3)
    assert 0.005 < np.std(a.positions - clean.positions) < 0.02
    # with noise, the velocities are finite differences of the noisy positions
    np.testing.assert_array_equal(a.velocities, a.with_finite_difference_velocities().velocities)
    assert (a.n_demos, a.n_steps, a.n_dims) == (5, 200, 3)


@pytest.mark.parametrize("kwargs", [
    dict(d=0), dict(d=2.0), dict(n_steps=2), dict(n_demos=0), dict(n_demos=True), dict(dt=0.0),
    dict(dt=-0.1), dict(dt=np.nan), dict(dt=True), dict(dt="0.1"), dict(noise=-0.1), dict(noise=np.inf),
    dict(noise=True), dict(goal=[0.0, 0.0]), dict(goal=[0.0, np.nan, 0.0]),
])
def test_make_synthetic_rejects_bad_arguments(kwargs):
    with pytest.raises(DataError):
        make_synthetic(**kwargs)
