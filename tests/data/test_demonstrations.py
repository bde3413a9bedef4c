"""Tests of dspolicy.data.demonstrations: the Demonstrations container, its one padding, its methods.

The padding rule (module docstring): arrays are padded to the longest demo by
holding the end point with velocity 0, and the padded times continue with the
demo's median step.  Every constructor and method goes through one path, so
every output must obey that rule and equal what ``from_list`` builds from its
valid parts.
"""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import savgol_filter

from dspolicy.data import MIN_SAMPLES, Demonstrations, size_text
from dspolicy.data.demonstrations import MAX_ABS_VALUE
from dspolicy.exceptions import DataError, OutlierDemoWarning


def circle_demos(n_demos=3, n=200, dt=0.01):
    """Demos x(t) = (cos(t + phi), sin(t + phi)) with closed-form velocities."""
    t = np.arange(n) * dt
    P, V = [], []
    for i in range(n_demos):
        ph = 0.02 * i  # close phases: the demos end close together
        P.append(np.stack([np.cos(t + ph), np.sin(t + ph)], axis=1))
        V.append(np.stack([-np.sin(t + ph), np.cos(t + ph)], axis=1))
    return np.array(P), np.array(V), t


def line_demo(n=50, d=2):
    """One straight demo from (1, ..., 1) to the origin."""
    s = np.linspace(1.0, 0.0, n)
    return np.repeat(s[:, None], d, axis=1)


def valid_parts(demos):
    """The valid parts (lists of positions, velocities, times), read from the padded arrays."""
    idx = range(demos.n_demos)
    return tuple([a[i, : demos.lengths[i]] for i in idx] for a in (demos.positions, demos.velocities, demos.times))


def assert_padding_rule(demos):
    """Positions held at the end point, velocities 0, times continuing with the median step."""
    assert demos.n_steps == int(demos.lengths.max())
    assert demos.lengths.dtype.kind == "i"
    for i in range(demos.n_demos):
        n = int(demos.lengths[i])
        k = demos.n_steps - n
        p, v, t = demos.positions[i], demos.velocities[i], demos.times[i]
        np.testing.assert_array_equal(p[n:], np.broadcast_to(p[n - 1], (k, demos.n_dims)))
        np.testing.assert_array_equal(v[n:], np.zeros((k, demos.n_dims)))
        step = np.median(np.diff(t[:n]))
        np.testing.assert_allclose(t[n:], t[n - 1] + step * np.arange(1, k + 1), rtol=1e-14, atol=0)
    for a in (demos.positions, demos.velocities, demos.times, demos.lengths, demos.goal):
        assert not a.flags.writeable


def assert_same_demos(a, b):
    for key in ("positions", "velocities", "times", "lengths", "goal"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.name == b.name


def from_list_quiet(P, V, T, goal, name="demonstrations"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        return Demonstrations.from_list(P, velocities=V, times=T, goal=goal, name=name)


# --------------------------------------------------------------------------
# construction, shapes, defaults
# --------------------------------------------------------------------------


def test_shapes_and_default_goal():
    P, V, _ = circle_demos()
    demos = Demonstrations(P, V, dt=0.01, name="circ")
    assert demos.positions.shape == (3, 200, 2)
    assert demos.velocities.shape == (3, 200, 2)
    assert demos.times.shape == (3, 200)
    assert demos.lengths.tolist() == [200, 200, 200]
    assert (demos.n_demos, demos.n_steps, demos.n_dims, len(demos)) == (3, 200, 2, 3)
    assert demos.dt == pytest.approx(0.01)
    assert demos.name == "circ"
    np.testing.assert_array_equal(demos.positions, P)
    np.testing.assert_array_equal(demos.velocities, V)  # given velocities are kept as they are
    np.testing.assert_allclose(demos.times, np.tile(np.arange(200) * 0.01, (3, 1)))
    np.testing.assert_allclose(demos.end_points, P[:, -1])
    np.testing.assert_allclose(demos.goal, P[:, -1].mean(axis=0))
    assert demos.positions.dtype == np.float64


def test_explicit_goal_and_times_shared():
    P, V, t = circle_demos()
    demos = Demonstrations(P, V, times=t, goal=[0.5, 0.5])
    np.testing.assert_array_equal(demos.goal, [0.5, 0.5])
    np.testing.assert_array_equal(demos.times, np.tile(t, (3, 1)))


def test_per_demo_times():
    P, V, t = circle_demos()
    tt = np.stack([t, 2 * t, t + 5.0])
    demos = Demonstrations(P, V, times=tt)
    np.testing.assert_array_equal(demos.times, tt)
    # median step over all valid steps: 199 steps of 0.01, 199 of 0.02, 199 of 0.01
    assert demos.dt == pytest.approx(0.01)


def test_dt_is_median_of_valid_steps_only():
    # 2 valid steps of 0.1 and 9 of 0.3: the median is 0.3.  Counting the 7 padded steps of
    # 0.1 as well would give 9 and 9, and a median of 0.2.
    a = Demonstrations.from_list([line_demo(3), line_demo(10) * 0.5],
                                 times=[np.arange(3) * 0.1, np.arange(10) * 0.3])
    assert a.dt == pytest.approx(0.3)
    np.testing.assert_allclose(a.times[0], np.arange(10) * 0.1)


def test_arrays_are_read_only_and_copied():
    P, V, _ = circle_demos()
    demos = Demonstrations(P, V, dt=0.01)
    P[0, 0, 0] = 99.0
    V[0, 0, 0] = 99.0
    assert demos.positions[0, 0, 0] == 1.0 and demos.velocities[0, 0, 0] == 0.0
    for a in (demos.positions, demos.velocities, demos.times, demos.lengths, demos.goal):
        with pytest.raises(ValueError):
            a.flat[0] = 1.0
    # stacked() and trajectory() return writable copies; writing them leaves the demos alone
    X, Xd = demos.stacked()
    X[0, 0] = 5.0
    Xd[0, 0] = 5.0
    p, v, t = demos.trajectory(0)
    p[0, 0] = v[0, 0] = t[0] = 5.0
    assert demos.positions[0, 0, 0] == 1.0 and demos.velocities[0, 0, 0] == 0.0 and demos.times[0, 0] == 0.0
    e = demos.end_points
    e[0, 0] = 5.0
    assert demos.positions[0, -1, 0] != 5.0
    with pytest.raises(AttributeError):
        demos.name = "other"


def test_dt_or_times_required():
    P, V, _ = circle_demos()
    with pytest.raises(DataError, match="dt"):
        Demonstrations(P, V)
    with pytest.raises(DataError, match="dt"):
        Demonstrations.from_list(list(P))


def test_finite_differences_match_analytic():
    P, V, _ = circle_demos(n=400, dt=0.005)
    demos = Demonstrations(P, dt=0.005)
    err = np.abs(demos.velocities - V).max()
    assert err < 1e-4  # second order: O(dt^2) inside and at the edges
    # non-uniform times
    tt = np.unique(np.sort(np.random.default_rng(1).uniform(0, 2, 300)))
    x = np.stack([np.sin(tt), np.cos(2 * tt)], axis=1)
    d2 = Demonstrations(x[None], times=tt[None])
    exact = np.stack([np.cos(tt), -2 * np.sin(2 * tt)], axis=1)
    assert np.abs(d2.velocities[0] - exact).max() < 5e-3


def test_finite_differences_exact_on_quadratics():
    # second-order differences (one-sided at the ends too) are exact for quadratics,
    # also on a non-uniform grid: x(t) = 1 - 2 t + 3 t^2, xdot = -2 + 6 t
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.7, 1.0, 1.05])
    x = np.stack([1 - 2 * t + 3 * t**2, 0.5 * t**2], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)  # the two demos end apart
        demos = Demonstrations.from_list([x, x[:3]], times=[t, t[:3]])
    np.testing.assert_allclose(demos.velocities[0], np.stack([-2 + 6 * t, t], axis=1), rtol=0, atol=1e-12)
    # a 3-sample demo: the quadratic through its 3 points, differentiated
    np.testing.assert_allclose(demos.trajectory(1)[1], np.stack([-2 + 6 * t[:3], t[:3]], axis=1),
                               rtol=0, atol=1e-12)


def test_with_finite_difference_velocities():
    P, V, _ = circle_demos(n=400, dt=0.005)
    demos = Demonstrations(P, np.zeros_like(V) + 1.0, dt=0.005)
    fd = demos.with_finite_difference_velocities()
    assert np.abs(fd.velocities - V).max() < 1e-4
    np.testing.assert_array_equal(fd.positions, demos.positions)
    np.testing.assert_array_equal(fd.times, demos.times)
    np.testing.assert_array_equal(fd.goal, demos.goal)
    assert demos.velocities[0, 0, 0] == 1.0  # original untouched


def test_shift_to_goal():
    P, V, _ = circle_demos()
    demos = Demonstrations(P, V, dt=0.01, goal=[1.0, 2.0])
    s = demos.shift_to_goal()
    np.testing.assert_array_equal(s.goal, [0.0, 0.0])
    np.testing.assert_allclose(s.positions, P - np.array([1.0, 2.0]))
    np.testing.assert_array_equal(s.velocities, demos.velocities)
    np.testing.assert_array_equal(s.times, demos.times)


def test_scaled_values_and_padding():
    t0 = np.array([0.0, 0.5, 1.0, 2.0])  # steps 0.5, 0.5, 1.0: median 0.5
    p0 = np.array([[4.0, 0.0], [2.0, 1.0], [1.0, 1.0], [0.0, 0.0]])
    v0 = np.array([[-4.0, 2.0], [-3.0, 1.0], [-1.0, -1.0], [0.0, -1.0]])
    p1 = line_demo(6)
    v1 = np.full((6, 2), -1.0)
    demos = Demonstrations.from_list([p0, p1], velocities=[v0, v1], times=[t0, np.arange(6) * 0.2],
                                     goal=[0.5, -0.5], name="mm")
    s = demos.scaled(1e-3)
    np.testing.assert_allclose(s.trajectory(0)[0], p0 * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(s.trajectory(0)[1], v0 * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(s.trajectory(1)[0], p1 * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(s.trajectory(1)[1], v1 * 1e-3, rtol=1e-15)
    np.testing.assert_allclose(s.goal, [0.5e-3, -0.5e-3], rtol=1e-15)
    np.testing.assert_array_equal(s.times, demos.times)
    np.testing.assert_array_equal(s.lengths, [4, 6])
    assert s.name == "mm"
    # padding of demo 0, by hand: end point (0, 0) held, velocity 0, times 2.5, 3.0
    np.testing.assert_array_equal(s.positions[0, 4:], np.zeros((2, 2)))
    np.testing.assert_array_equal(s.velocities[0, 4:], np.zeros((2, 2)))
    np.testing.assert_allclose(s.times[0, 4:], [2.5, 3.0])
    np.testing.assert_allclose(s.scaled(1e3).positions, demos.positions, rtol=1e-14)
    # the velocities stay those of the data (not recomputed)
    np.testing.assert_allclose(demos.scaled(2.0).velocities[0, :4], 2 * v0)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_scaled_rejects_bad_scale(bad):
    demos = Demonstrations(line_demo(10)[None], dt=0.1)
    with pytest.raises(DataError, match="scale"):
        demos.scaled(bad)


def test_smooth_reduces_noise():
    rng = np.random.default_rng(0)
    clean = np.stack([line_demo(200) for _ in range(3)])
    noisy = clean + rng.normal(scale=0.01, size=clean.shape)
    demos = Demonstrations(noisy, dt=0.01)
    sm = demos.smooth(window=21, polyorder=2)
    before = np.sqrt(np.mean((demos.positions - clean) ** 2))
    after = np.sqrt(np.mean((sm.positions - clean) ** 2))
    assert after < 0.5 * before
    true_v = -1.0 / (199 * 0.01)
    assert np.abs(sm.velocities - true_v).mean() < np.abs(demos.velocities - true_v).mean()


def test_smooth_short_demo_and_bad_window():
    rng = np.random.default_rng(2)
    short = rng.normal(size=(4, 2))
    demos = Demonstrations.from_list([short, line_demo(30)], dt=0.1)
    sm = demos.smooth(window=11, polyorder=3)  # window shrunk for the 4-sample demo
    assert sm.lengths.tolist() == [4, 30]
    # the 4-sample demo gets window 3 and order 2: a quadratic through 3 points
    # interpolates them, so its positions are unchanged
    np.testing.assert_allclose(sm.trajectory(0)[0], short, rtol=0, atol=1e-12)
    # a polynomial of degree <= polyorder is kept by Savitzky-Golay: the line stays a line
    np.testing.assert_allclose(sm.trajectory(1)[0], line_demo(30), rtol=0, atol=1e-12)
    # and the velocities are the finite differences of the smoothed positions
    np.testing.assert_allclose(sm.trajectory(1)[1], np.full((30, 2), -1.0 / 2.9), rtol=1e-10)
    for bad in (dict(window=10), dict(window=3, polyorder=3), dict(window=0), dict(window=5, polyorder=-1),
                dict(window=5.0), dict(window=5, polyorder=1.5)):
        with pytest.raises(DataError):
            demos.smooth(**bad)


def test_subsample():
    P, V, t = circle_demos(n=100)
    demos = Demonstrations(P, V, dt=0.01)
    sub = demos.subsample(10)
    assert sub.n_steps == 10
    np.testing.assert_array_equal(sub.positions, P[:, ::10])
    np.testing.assert_array_equal(sub.velocities, V[:, ::10])
    np.testing.assert_allclose(sub.times[0], t[::10])
    assert sub.dt == pytest.approx(0.1)
    np.testing.assert_array_equal(sub.goal, demos.goal)
    assert_same_demos(demos.subsample(1), demos)
    with pytest.raises(DataError, match="demo 0"):
        demos.subsample(50)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(DataError, match="step"):
            demos.subsample(bad)


def test_subsample_keeps_final_sample_only_on_the_grid():
    demos = Demonstrations.from_list([line_demo(10), line_demo(9)], dt=0.1, goal=[0.0, 0.0])
    sub = demos.subsample(4)  # indices 0, 4, 8
    np.testing.assert_array_equal(sub.lengths, [3, 3])
    np.testing.assert_allclose(sub.end_points[0], line_demo(10)[8])  # not the last sample 9
    np.testing.assert_allclose(sub.end_points[1], line_demo(9)[8])  # 8 is the last sample of demo 1
    np.testing.assert_array_equal(sub.goal, [0.0, 0.0])


def test_trim_rest_keeps_end_point():
    moving = line_demo(40)
    rest = np.repeat(moving[-1:], 25, axis=0)
    pos = np.concatenate([moving, rest])  # 65 samples, the last 25 at rest
    vel = np.gradient(pos, 0.01, axis=0)
    vel[40:] = 0.0
    demos = Demonstrations.from_list([pos, moving], velocities=[vel, vel[:40]], dt=0.01)
    tr = demos.trim_rest()
    # samples 0..39 move (speed at 39 is half the line's: pos[40] == pos[39]); 40..63 rest
    # and are dropped; the end point 64 is kept
    np.testing.assert_array_equal(tr.lengths, [41, 40])
    np.testing.assert_array_equal(tr.end_points, demos.end_points)
    p, v, t = tr.trajectory(0)
    np.testing.assert_array_equal(p, pos[np.r_[0:40, 64]])
    np.testing.assert_array_equal(v, vel[np.r_[0:40, 64]])
    assert np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(0.64)  # the end point keeps its time
    np.testing.assert_allclose(t[:-1], np.arange(40) * 0.01)
    assert_same_demos(tr.select([1]), demos.select([1]))  # nothing to trim in demo 1
    # a huge tolerance still leaves 3 samples: the first two and the end point
    huge = tr.trim_rest(speed_tol=1e9)
    assert huge.lengths.tolist() == [3, 3]
    np.testing.assert_array_equal(huge.trajectory(0)[0], pos[[0, 1, 64]])
    # zero tolerance drops only samples that do not move at all
    np.testing.assert_array_equal(demos.trim_rest(speed_tol=0.0).lengths, [65, 40])
    for bad in (-1.0, np.nan, "fast"):
        with pytest.raises(DataError, match="speed_tol"):
            demos.trim_rest(speed_tol=bad)


def test_from_list_padding_and_stacked():
    a, b = line_demo(10), line_demo(25) * 2
    demos = Demonstrations.from_list([a, b], dt=0.1)
    assert demos.positions.shape == (2, 25, 2)
    assert demos.lengths.tolist() == [10, 25]
    np.testing.assert_array_equal(demos.positions[0, 10:], np.repeat(a[-1:], 15, axis=0))
    np.testing.assert_array_equal(demos.velocities[0, 10:], 0.0)
    np.testing.assert_allclose(np.diff(demos.times[0]), 0.1)  # padding continues dt
    X, Xd = demos.stacked()
    assert X.shape == (35, 2) and Xd.shape == (35, 2)
    np.testing.assert_array_equal(X[:10], a)
    np.testing.assert_array_equal(X[10:], b)
    np.testing.assert_allclose(Xd[:10], -1.0 / 0.9)
    np.testing.assert_allclose(Xd[10:], -2.0 / 2.4)
    p, v, t = demos.trajectory(0)
    np.testing.assert_array_equal(p, a)
    np.testing.assert_allclose(v, -1.0 / 0.9)
    np.testing.assert_allclose(t, np.arange(10) * 0.1)
    for i, q in ((1, b), (-1, b), (-2, a)):
        np.testing.assert_array_equal(demos.trajectory(i)[0], q)
    np.testing.assert_allclose(demos.goal, [0.0, 0.0])
    np.testing.assert_allclose(demos.end_points, [[0.0, 0.0], [0.0, 0.0]])


def test_from_list_padding_continues_each_demos_median_step():
    t = np.array([0.0, 1.0, 3.0, 4.0])  # steps 1, 2, 1: median 1
    p = np.array([[3.0], [2.0], [1.0], [0.0]])
    demos = Demonstrations.from_list([p, np.linspace(3, 0, 7)[:, None]], times=[t, np.arange(7) * 0.5])
    np.testing.assert_allclose(demos.times[0], [0, 1, 3, 4, 5, 6, 7])
    np.testing.assert_array_equal(demos.positions[0, 4:, 0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(demos.velocities[0, 4:, 0], [0.0, 0.0, 0.0])
    assert_padding_rule(demos)


def test_from_list_with_times():
    a = line_demo(10)
    t = np.cumsum(np.full(10, 0.2)) - 0.2
    demos = Demonstrations.from_list([a, a], times=[t, t])
    assert demos.dt == pytest.approx(0.2)
    np.testing.assert_array_equal(demos.times, [t, t])


def test_from_list_accepts_a_3d_array():
    P, V, _ = circle_demos()
    assert_same_demos(Demonstrations.from_list(P, velocities=V, dt=0.01), Demonstrations(P, V, dt=0.01))


def test_select():
    P, V, _ = circle_demos(n_demos=4)
    demos = Demonstrations(P, V, dt=0.01, goal=[0.1, 0.2])
    sub = demos.select([3, 1])
    assert sub.n_demos == 2
    np.testing.assert_array_equal(sub.positions, P[[3, 1]])
    np.testing.assert_array_equal(sub.velocities, V[[3, 1]])
    np.testing.assert_array_equal(sub.goal, [0.1, 0.2])
    assert_same_demos(demos.select(np.array([True, False, False, True])), demos.select([0, 3]))
    assert_same_demos(demos.select(-1), demos.select([3]))
    assert_same_demos(demos.select(np.int64(2)), demos.select([2]))
    for bad in ([4], [-5], [], [0.5], [[0, 1]], np.array([True, False])):
        with pytest.raises(DataError):
            demos.select(bad)


def test_select_trims_padding():
    demos = Demonstrations.from_list([line_demo(10), line_demo(30)], dt=0.1)
    one = demos.select([0])
    assert one.n_steps == 10
    np.testing.assert_array_equal(one.positions[0], line_demo(10))


def test_trajectory_bad_index():
    demos = Demonstrations.from_list([line_demo(10), line_demo(30)], dt=0.1)
    for bad in (2, -3, 1.0, True, "0"):
        with pytest.raises(DataError, match="index"):
            demos.trajectory(bad)


def test_repr():
    demos = Demonstrations.from_list([line_demo(4), line_demo(9)], dt=0.25, name="lines")
    assert repr(demos) == ("Demonstrations(name='lines', n_demos=2, n_steps=9, n_dims=2, lengths=4..9, "
                           "dt=0.25)")


# --------------------------------------------------------------------------
# one construction path: every output obeys the padding rule
# --------------------------------------------------------------------------


@st.composite
def ragged_demos(draw):
    """Ragged valid parts (P, V or None, T) with non-uniform times, some with a resting tail."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n_demos = draw(st.integers(1, 3))
    d = draw(st.integers(1, 3))
    with_velocities = draw(st.booleans())
    P, V, T = [], [], []
    for _ in range(n_demos):
        n = draw(st.integers(5, 10))
        rest = draw(st.integers(0, 4)) if with_velocities else 0
        p = rng.normal(size=(n, d)) * draw(st.sampled_from([1e-3, 1.0, 100.0]))
        v = rng.normal(size=(n, d))
        P.append(np.concatenate([p, np.repeat(p[-1:], rest, axis=0)]))
        V.append(np.concatenate([v, np.zeros((rest, d))]))
        T.append(draw(st.floats(-5, 5)) + np.cumsum(rng.uniform(0.01, 1.0, n + rest)))
    return P, (V if with_velocities else None), T


def _fd(P, T):
    return [np.gradient(p, t, axis=0, edge_order=2) for p, t in zip(P, T)]


def _expected(name, demos):
    """What ``name`` applied to ``demos`` should give: (P, V, T, goal), built from the valid parts."""
    P, V, T = valid_parts(demos)
    g = demos.goal
    if name == "shift_to_goal":
        return [p - g for p in P], V, T, np.zeros_like(g)
    if name == "scaled":
        return [2.5 * p for p in P], [2.5 * v for v in V], T, 2.5 * g
    if name == "with_finite_difference_velocities":
        return P, _fd(P, T), T, g
    if name == "smooth":
        S = [savgol_filter(p, 5, 2, axis=0) for p in P]
        return S, _fd(S, T), T, g
    if name == "subsample":
        return [p[::2] for p in P], [v[::2] for v in V], [t[::2] for t in T], g
    if name == "select":
        idx = [demos.n_demos - 1, 0]
        return [P[i] for i in idx], [V[i] for i in idx], [T[i] for i in idx], g
    raise AssertionError(name)


_METHODS = {
    "shift_to_goal": lambda d: d.shift_to_goal(),
    "scaled": lambda d: d.scaled(2.5),
    "with_finite_difference_velocities": lambda d: d.with_finite_difference_velocities(),
    "smooth": lambda d: d.smooth(window=5, polyorder=2),
    "subsample": lambda d: d.subsample(2),
    "select": lambda d: d.select([d.n_demos - 1, 0]),
}


@settings(max_examples=40, deadline=None)
@given(ragged_demos())
def test_every_constructor_and_method_pads_once(parts):
    P, V, T = parts
    demos = from_list_quiet(P, V, T, goal=None, name="prop")
    assert_padding_rule(demos)
    # the valid parts are the input (velocities: as given, or second-order differences)
    np.testing.assert_array_equal(demos.lengths, [len(p) for p in P])
    for i, (p, v, t) in enumerate(zip(*valid_parts(demos))):
        np.testing.assert_array_equal(p, P[i])
        np.testing.assert_array_equal(t, T[i])
        np.testing.assert_array_equal(v, V[i] if V is not None else _fd(P, T)[i])
    np.testing.assert_allclose(demos.goal, np.mean([p[-1] for p in P], axis=0), rtol=1e-14, atol=1e-300)
    before = {k: getattr(demos, k).copy() for k in ("positions", "velocities", "times", "lengths", "goal")}

    # the constructor on padded arrays whose padding is garbage (NaN even) gives the same object
    n_steps = demos.n_steps
    junk = np.full((demos.n_demos, n_steps, demos.n_dims), np.nan)
    pos, vel, tt = junk.copy(), junk.copy(), np.full((demos.n_demos, n_steps), np.nan)
    for i, (p, v, t) in enumerate(zip(*valid_parts(demos))):
        pos[i, : len(p)], vel[i, : len(p)], tt[i, : len(p)] = p, v, t
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        again = Demonstrations(pos, vel, times=tt, lengths=demos.lengths, goal=demos.goal, name="prop")
    assert_padding_rule(again)
    assert_same_demos(again, demos)

    for name, method in _METHODS.items():
        out = method(demos)
        assert_padding_rule(out)
        EP, EV, ET, eg = _expected(name, demos)
        ref = from_list_quiet(EP, EV, ET, goal=eg, name="prop")
        np.testing.assert_array_equal(out.lengths, ref.lengths, err_msg=name)
        for key in ("positions", "velocities", "times", "goal"):
            np.testing.assert_allclose(getattr(out, key), getattr(ref, key), rtol=1e-12, atol=1e-12,
                                       err_msg=f"{name}: {key}")
        assert out.name == "prop"

    # trim_rest: a prefix of each demo, then its end point, with the same padding
    out = demos.trim_rest()
    assert_padding_rule(out)
    OP, OV, OT = valid_parts(out)
    for (p, v, t), op, ov, ot in zip(zip(*valid_parts(demos)), OP, OV, OT):
        n, m = len(p), len(op)
        assert MIN_SAMPLES <= m <= n
        keep = np.r_[0 : m - 1, n - 1]
        np.testing.assert_array_equal(op, p[keep])
        np.testing.assert_array_equal(ov, v[keep])
        np.testing.assert_array_equal(ot, t[keep])
        speed = np.linalg.norm(v, axis=1)
        tol = 0.01 * speed.max()
        assert np.all(speed[m - 1 : n - 1] < tol)  # only resting samples were dropped
        if m > MIN_SAMPLES:
            assert speed[m - 2] >= tol  # and all of them
    assert_same_demos(out, from_list_quiet(OP, OV, OT, goal=demos.goal, name="prop"))

    # nothing changed the input
    for key, value in before.items():
        np.testing.assert_array_equal(getattr(demos, key), value)


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_inf_rejected(bad):
    P, V, _ = circle_demos()
    P[2, 7, 1] = bad
    with pytest.raises(DataError, match="demo 2 contains NaN or inf") as ei:
        Demonstrations(P, dt=0.01)
    assert isinstance(ei.value, ValueError)
    P, V, _ = circle_demos()
    V[1, 3, 0] = bad
    with pytest.raises(DataError, match="demo 1 contains NaN or inf"):
        Demonstrations(P, V, dt=0.01)
    t = np.arange(200) * 0.01
    t[5] = bad
    with pytest.raises(DataError, match="NaN or inf"):
        Demonstrations(circle_demos()[0], times=t)


@pytest.mark.parametrize("bad", [1e308, -1e13, 1.0000001e12])
def test_values_above_the_bound_are_rejected(bad):
    assert MAX_ABS_VALUE == 1e12
    P, V, t = circle_demos()
    P[2, 7, 1] = bad
    with pytest.raises(DataError, match=r"demo 2 positions: value \S+ at sample 7, coordinate 2 is too large"):
        Demonstrations(P, dt=0.01)
    P, V, t = circle_demos()
    V[1, 3, 0] = bad
    with pytest.raises(DataError, match="demo 1 velocities: value .* at sample 3, coordinate 1 is too large"):
        Demonstrations(P, V, dt=0.01)
    tt = np.tile(t, (3, 1))
    tt[0, -1] = abs(bad)
    with pytest.raises(DataError, match="demo 0 times: value .* at sample 199 is too large"):
        Demonstrations(P, V, times=tt)
    P, V, t = circle_demos()
    with pytest.raises(DataError, match="goal: value .* in coordinate 1 is too large"):
        Demonstrations(P, V, dt=0.01, goal=[bad, 0.0])
    with pytest.raises(DataError, match="dt must be"):
        Demonstrations(P, V, dt=abs(bad))
    with pytest.raises(DataError, match="demo 0 positions: value .* too large"):
        Demonstrations(P, V, dt=0.01).scaled(2e12)  # |x| <= 1 before


def test_finite_differences_of_too_small_time_steps_are_refused():
    # bounded positions, but steps so small that the velocities overflow: refused, not "all velocities are zero"
    P = np.linspace(1e12, -1e12, 5)[None, :, None]
    with pytest.raises(DataError, match="demo 0: the velocities computed from its positions and times exceed"):
        Demonstrations(P, times=np.arange(5) * 1e-300)
    d = Demonstrations(P, times=np.arange(5.0))  # 5e11 per second: accepted
    np.testing.assert_allclose(d.velocities[0, :, 0], -5e11)


def test_nan_in_padding_is_ignored():
    P, _, _ = circle_demos()
    P[0, 150:] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)  # demo 0 ends early
        demos = Demonstrations(P, dt=0.01, lengths=[150, 200, 200])
    np.testing.assert_array_equal(demos.positions[0, 150:], np.repeat(P[0, 149:150], 50, axis=0))
    np.testing.assert_array_equal(demos.end_points[0], P[0, 149])
    assert_padding_rule(demos)


def test_lengths_validation():
    P, V, _ = circle_demos()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        ok = Demonstrations(P, V, dt=0.01, lengths=np.array([100.0, 200.0, 50.0]))  # integral floats
    np.testing.assert_array_equal(ok.lengths, [100, 200, 50])
    for bad, msg in (([200, 200], "shape"), ([200, 200, 200.5], "integers"), ([201, 200, 200], "length 201"),
                     ([2, 200, 200], "only 2 samples"), (["a", "b", "c"], "integers")):
        with pytest.raises(DataError, match=msg):
            Demonstrations(P, V, dt=0.01, lengths=bad)


def test_too_few_samples():
    with pytest.raises(DataError, match="demo 1 has only 2 samples") as ei:
        Demonstrations.from_list([line_demo(10), line_demo(2)], dt=0.1)
    assert isinstance(ei.value, ValueError)
    with pytest.raises(DataError, match="only 2 samples"):
        Demonstrations(line_demo(2)[None], dt=0.1)
    assert MIN_SAMPLES == 3
    Demonstrations(line_demo(3)[None], dt=0.1)  # 3 is enough


def test_different_dimensions():
    with pytest.raises(DataError, match="demo 1 has 3 dimensions") as ei:
        Demonstrations.from_list([line_demo(10, d=2), line_demo(10, d=3)], dt=0.1)
    assert isinstance(ei.value, ValueError)


def test_wrong_ranks_and_shapes():
    with pytest.raises(DataError, match="3-D"):
        Demonstrations(line_demo(10), dt=0.1)
    with pytest.raises(DataError, match="reshape"):
        Demonstrations.from_list([np.ones(10)], dt=0.1)
    P, V, t = circle_demos()
    with pytest.raises(DataError, match="velocities"):
        Demonstrations(P, V[:, :-1], dt=0.01)
    with pytest.raises(DataError, match="n_demos is 0"):
        Demonstrations(np.zeros((0, 5, 2)), dt=0.1)
    with pytest.raises(DataError, match="0 dimensions"):
        Demonstrations(np.zeros((2, 5, 0)), dt=0.1)
    with pytest.raises(DataError, match="times has 199 samples"):
        Demonstrations(P, V, times=t[:-1])
    with pytest.raises(DataError, match="times must have shape"):
        Demonstrations(P, V, times=np.tile(t, (2, 1)))
    with pytest.raises(DataError, match="could not be read"):
        Demonstrations([[["a", "b"]] * 3], dt=0.1)
    with pytest.raises(DataError, match="empty list"):
        Demonstrations.from_list([], dt=0.1)
    with pytest.raises(DataError, match="list of"):
        Demonstrations.from_list(5, dt=0.1)
    with pytest.raises(DataError, match="got 1 velocity arrays for 2 demos"):
        Demonstrations.from_list([line_demo(5), line_demo(6)], velocities=[line_demo(5)], dt=0.1)
    with pytest.raises(DataError, match="demo 1: velocities have shape"):
        Demonstrations.from_list([line_demo(5), line_demo(6)], velocities=[line_demo(5), line_demo(5)], dt=0.1)
    with pytest.raises(DataError, match="demo 0: times must have shape"):
        Demonstrations.from_list([line_demo(5)], times=[np.arange(4.0)])
    with pytest.raises(DataError, match="name"):
        Demonstrations(P, V, dt=0.01, name=3)


def test_all_zero_velocities():
    P = np.ones((3, 20, 2))
    with pytest.raises(DataError, match="all velocities are zero") as ei:
        Demonstrations(P, dt=0.1)
    assert isinstance(ei.value, ValueError)
    P2, _, _ = circle_demos()
    with pytest.raises(DataError, match="all velocities are zero"):
        Demonstrations(P2, np.zeros_like(P2), dt=0.01)


def test_non_increasing_times():
    P, _, t = circle_demos()
    tt = np.repeat(t[None], 3, axis=0)
    tt[1, 10] = tt[1, 9]
    with pytest.raises(DataError, match=r"demo 1: times must be strictly increasing, but t\[10\]"):
        Demonstrations(P, times=tt)


def test_bad_goal_and_dt():
    P, V, _ = circle_demos()
    with pytest.raises(DataError, match="goal"):
        Demonstrations(P, V, dt=0.01, goal=[0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="goal"):
        Demonstrations(P, V, dt=0.01, goal=[0.0, np.nan])
    for bad in (-1.0, 0.0, np.inf, "fast"):
        with pytest.raises(DataError, match="dt"):
            Demonstrations(P, V, dt=bad)
    with pytest.raises(DataError, match="not both"):
        Demonstrations(P, V, dt=0.01, times=np.arange(200) * 0.01)


def test_outlier_warning_names_demo():
    demos = [line_demo(30) * s for s in (1.0, 1.1, 0.9, 1.05)]
    demos[2] = demos[2] + np.array([0.8, -0.5])  # ends far from the origin
    with pytest.warns(OutlierDemoWarning, match="demo 2") as record:
        made = Demonstrations.from_list(demos, dt=0.1)
    assert len(record) == 1  # only demo 2
    # methods do not repeat the warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        made.select([0, 1, 2, 3])
        made.shift_to_goal()
        made.subsample(2)
    # and one demo never warns, wherever it ends
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Demonstrations.from_list([demos[2]], dt=0.1)


def test_size_text_says_the_lengths_not_the_padded_length():
    """The loaders' and ``dspolicy fit``'s line: uneven demonstrations by their range and total, not by the
    padded ``n_steps`` of the longest."""
    t = np.linspace(0.0, 1.0, 50)
    even = Demonstrations(np.stack([np.c_[t, t, t] - 1.0, 2.0 * (np.c_[t, t, t] - 1.0)]), dt=0.02)
    assert size_text(even) == "2 demos x 50 samples, 3-D"
    uneven = Demonstrations.from_list([np.c_[t[-n:], t[-n:] ** 2] for n in (6, 50, 20)], dt=0.02)  # one end
    assert uneven.n_steps == 50
    assert size_text(uneven) == "3 demos of 6-50 samples (76 in all), 2-D"


def test_subsample_too_coarse_names_the_largest_step_that_works():
    t = np.linspace(0.0, 1.0, 50)
    d = Demonstrations.from_list([np.c_[t[-n:], t[-n:] ** 2] for n in (50, 6)], dt=0.02)
    with pytest.raises(DataError, match=r"a step of 3 leaves demo 1 \(6 samples\) with only 2; at least 3 are "
                                        r"needed: use a step of at most 2"):
        d.subsample(3)
    assert d.subsample(2).lengths.tolist() == [25, 3]  # the step it names works
