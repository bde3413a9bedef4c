"""Tests of dspolicy.data: demonstrations, loaders and the synthetic generator."""

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dspolicy.data import (
    LASA_NAMES,
    LASA_SINGLE_PATTERN,
    Demonstrations,
    load_csv,
    load_demonstrations,
    load_lasa,
    load_npz,
    make_synthetic,
    save_csv,
    save_npz,
)
from dspolicy.exceptions import DataError, OutlierDemoWarning

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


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
    """One straight demo from (1, ..., 1) to the origin, then nothing."""
    s = np.linspace(1.0, 0.0, n)
    return np.repeat(s[:, None], d, axis=1)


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
    assert (demos.n_demos, demos.n_steps, demos.n_dims) == (3, 200, 2)
    assert demos.dt == pytest.approx(0.01)
    assert demos.name == "circ"
    np.testing.assert_allclose(demos.end_points, P[:, -1])
    np.testing.assert_allclose(demos.goal, P[:, -1].mean(axis=0))
    assert demos.positions.dtype == np.float64


def test_explicit_goal_and_times_shared():
    P, V, t = circle_demos()
    demos = Demonstrations(P, V, times=t, goal=[0.5, 0.5])
    np.testing.assert_array_equal(demos.goal, [0.5, 0.5])
    np.testing.assert_array_equal(demos.times[2], t)


def test_arrays_are_read_only_and_copied():
    P, V, _ = circle_demos()
    demos = Demonstrations(P, V, dt=0.01)
    P[0, 0, 0] = 99.0
    assert demos.positions[0, 0, 0] != 99.0
    with pytest.raises(ValueError):
        demos.positions[0, 0, 0] = 1.0
    X, _ = demos.stacked()
    X[0, 0] = 5.0  # stacked() returns writable copies


def test_dt_or_times_required():
    P, V, _ = circle_demos()
    with pytest.raises(DataError, match="dt"):
        Demonstrations(P, V)


def test_finite_differences_match_analytic():
    P, V, _ = circle_demos(n=400, dt=0.005)
    demos = Demonstrations(P, dt=0.005)
    err = np.abs(demos.velocities - V).max()
    assert err < 1e-4  # second order: O(dt^2) inside and at the edges
    # non-uniform times
    tt = np.sort(np.random.default_rng(1).uniform(0, 2, 300))
    tt = np.unique(tt)
    x = np.stack([np.sin(tt), np.cos(2 * tt)], axis=1)
    d2 = Demonstrations(x[None], times=tt[None])
    exact = np.stack([np.cos(tt), -2 * np.sin(2 * tt)], axis=1)
    assert np.abs(d2.velocities[0] - exact).max() < 5e-3


def test_with_finite_difference_velocities():
    P, V, _ = circle_demos(n=400, dt=0.005)
    demos = Demonstrations(P, np.zeros_like(V) + 1.0, dt=0.005)
    fd = demos.with_finite_difference_velocities()
    assert np.abs(fd.velocities - V).max() < 1e-4
    np.testing.assert_array_equal(fd.positions, demos.positions)
    assert demos.velocities[0, 0, 0] == 1.0  # original untouched


def test_shift_to_goal():
    P, V, _ = circle_demos()
    demos = Demonstrations(P, V, dt=0.01, goal=[1.0, 2.0])
    s = demos.shift_to_goal()
    np.testing.assert_array_equal(s.goal, [0.0, 0.0])
    np.testing.assert_allclose(s.positions, P - np.array([1.0, 2.0]))
    np.testing.assert_array_equal(s.velocities, demos.velocities)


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
    demos = Demonstrations.from_list([line_demo(4), line_demo(30)], dt=0.1)
    sm = demos.smooth(window=11, polyorder=3)  # window shrunk for the 4-sample demo
    assert sm.lengths.tolist() == [4, 30]
    with pytest.raises(DataError):
        demos.smooth(window=10)
    with pytest.raises(DataError):
        demos.smooth(window=3, polyorder=3)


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
    assert demos.subsample(1).n_steps == 100
    with pytest.raises(DataError, match="demo 0"):
        demos.subsample(50)
    with pytest.raises(DataError):
        demos.subsample(0)


def test_trim_rest_keeps_end_point():
    moving = line_demo(40)
    rest = np.repeat(moving[-1:], 25, axis=0)
    pos = np.concatenate([moving, rest])  # 65 samples, the last 25 at rest
    vel = np.gradient(pos, 0.01, axis=0)
    vel[40:] = 0.0
    demos = Demonstrations.from_list([pos, moving], velocities=[vel, vel[:40]], dt=0.01)
    tr = demos.trim_rest()
    assert tr.lengths[0] <= 42
    assert tr.lengths[1] == 40
    np.testing.assert_array_equal(tr.end_points, demos.end_points)
    _, _, t = tr.trajectory(0)
    assert np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(0.64)  # the end point keeps its time
    # a huge tolerance still leaves 3 samples
    assert tr.trim_rest(speed_tol=1e9).lengths.tolist() == [3, 3]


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
    p, v, t = demos.trajectory(0)
    assert p.shape == (10, 2) and v.shape == (10, 2) and t.shape == (10,)
    np.testing.assert_allclose(demos.goal, [0.0, 0.0])


def test_from_list_with_times():
    a = line_demo(10)
    t = np.cumsum(np.full(10, 0.2)) - 0.2
    demos = Demonstrations.from_list([a, a], times=[t, t])
    assert demos.dt == pytest.approx(0.2)


def test_select():
    P, V, _ = circle_demos(n_demos=4)
    demos = Demonstrations(P, V, dt=0.01, goal=[0.1, 0.2])
    sub = demos.select([3, 1])
    assert sub.n_demos == 2
    np.testing.assert_array_equal(sub.positions[0], P[3])
    np.testing.assert_array_equal(sub.goal, [0.1, 0.2])
    assert demos.select(np.array([True, False, False, True])).n_demos == 2
    with pytest.raises(DataError):
        demos.select([4])
    with pytest.raises(DataError):
        demos.select([])


def test_select_trims_padding():
    demos = Demonstrations.from_list([line_demo(10), line_demo(30)], dt=0.1)
    assert demos.select([0]).n_steps == 10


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


def test_nan_in_padding_is_ignored():
    P, _, _ = circle_demos()
    P[0, 150:] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)  # demo 0 ends early
        demos = Demonstrations(P, dt=0.01, lengths=[150, 200, 200])
    assert np.all(np.isfinite(demos.positions))


def test_too_few_samples():
    with pytest.raises(DataError, match="demo 1 has only 2 samples") as ei:
        Demonstrations.from_list([line_demo(10), line_demo(2)], dt=0.1)
    assert isinstance(ei.value, ValueError)
    with pytest.raises(DataError, match="only 2 samples"):
        Demonstrations(line_demo(2)[None], dt=0.1)


def test_different_dimensions():
    with pytest.raises(DataError, match="demo 1 has 3 dimensions") as ei:
        Demonstrations.from_list([line_demo(10, d=2), line_demo(10, d=3)], dt=0.1)
    assert isinstance(ei.value, ValueError)


def test_wrong_ranks():
    with pytest.raises(DataError, match="3-D"):
        Demonstrations(line_demo(10), dt=0.1)
    with pytest.raises(DataError, match="2-D"):
        Demonstrations.from_list([np.ones(10)], dt=0.1)
    P, V, _ = circle_demos()
    with pytest.raises(DataError, match="velocities"):
        Demonstrations(P, V[:, :-1], dt=0.01)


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
    with pytest.raises(DataError, match="demo 1.*increasing"):
        Demonstrations(P, times=tt)


def test_bad_goal_and_dt():
    P, V, _ = circle_demos()
    with pytest.raises(DataError, match="goal"):
        Demonstrations(P, V, dt=0.01, goal=[0.0, 0.0, 0.0])
    with pytest.raises(DataError, match="goal"):
        Demonstrations(P, V, dt=0.01, goal=[0.0, np.nan])
    with pytest.raises(DataError, match="dt"):
        Demonstrations(P, V, dt=-1.0)
    with pytest.raises(DataError, match="not both"):
        Demonstrations(P, V, dt=0.01, times=np.arange(200) * 0.01)


def test_outlier_warning_names_demo():
    demos = [line_demo(30) * s for s in (1.0, 1.1, 0.9, 1.05)]
    demos[2] = demos[2] + np.array([0.8, -0.5])  # ends far from the origin
    with pytest.warns(OutlierDemoWarning, match="demo 2"):
        Demonstrations.from_list(demos, dt=0.1)


def test_no_outlier_warning_for_consistent_demos():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = make_synthetic(n_demos=4, d=2)
        d.select([0, 1])  # methods do not repeat the warning anyway


# --------------------------------------------------------------------------
# LASA
# --------------------------------------------------------------------------


def test_lasa_names():
    assert len(LASA_NAMES) == 30
    assert len(LASA_SINGLE_PATTERN) == 26
    assert LASA_SINGLE_PATTERN[:3] == ("Angle", "BendedLine", "CShape")
    assert LASA_NAMES[-1] == "Multi_Models_4"
    assert not any(n.startswith("Multi") for n in LASA_SINGLE_PATTERN)


def test_load_lasa_angle(capsys):
    demos = load_lasa("Angle")
    assert demos.positions.shape == (7, 1000, 2)
    assert demos.velocities.shape == (7, 1000, 2)
    assert demos.name == "Angle"
    assert np.linalg.norm(demos.goal) < 1.0  # mm
    assert 0.001 < demos.dt < 0.01
    assert np.abs(demos.positions).max() > 10  # millimetres, not metres
    assert load_lasa("angle") is demos  # cached, immutable
    assert "Using LASA" not in capsys.readouterr().out


def test_load_lasa_unknown_name():
    with pytest.raises(DataError, match="Angel") as ei:
        load_lasa("Angel")
    assert "Angle" in str(ei.value)


# --------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3])
def test_csv_round_trip(tmp_path, d):
    demos = make_synthetic(n_demos=3, n_steps=40, d=d, noise=0.01, seed=d)
    path = tmp_path / f"demos{d}.csv"
    save_csv(demos, path)
    back = load_csv(path)
    assert back.name == f"demos{d}"
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.velocities, demos.velocities)
    np.testing.assert_array_equal(back.times, demos.times)
    np.testing.assert_array_equal(back.lengths, demos.lengths)


def test_csv_ragged_round_trip_and_no_velocity_columns(tmp_path):
    demos = Demonstrations.from_list([line_demo(5), line_demo(9) * 1.1], dt=0.5)
    path = tmp_path / "r.csv"
    save_csv(demos, path)
    back = load_csv(path, name="r2")
    assert back.name == "r2"
    np.testing.assert_array_equal(back.lengths, [5, 9])
    np.testing.assert_array_equal(back.positions, demos.positions)
    # without dx columns: finite differences; ids need not start at 0
    path2 = tmp_path / "nov.csv"
    path2.write_text(
        "# units: m, s\ndemo,t,x1\n7,0,1.0\n7,0.5,0.5\n\n7,1.0,0.0\n3,0,2\n3,1,1\n3,2,0\n"
    )
    d2 = load_csv(path2)
    assert d2.lengths.tolist() == [3, 3]
    np.testing.assert_allclose(d2.velocities[0, :, 0], -1.0)
    np.testing.assert_allclose(d2.positions[1, :, 0], [2, 1, 0])


def _write(tmp_path, text):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


GOOD_ROWS = "0,0,1,1\n0,1,0.5,0.5\n0,2,0,0\n"


def test_csv_bad_number_names_line(tmp_path):
    p = _write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,1,abc,0.5\n0,2,0,0\n")
    with pytest.raises(DataError, match="line 3: could not parse 'abc' as a number"):
        load_csv(p)


def test_csv_missing_column(tmp_path):
    with pytest.raises(DataError, match="missing column.*'t'"):
        load_csv(_write(tmp_path, "demo,x1,x2\n0,1,1\n0,2,2\n0,3,3\n"))
    with pytest.raises(DataError, match="'demo'"):
        load_csv(_write(tmp_path, "t,x1,x2\n0,1,1\n1,2,2\n2,3,3\n"))
    with pytest.raises(DataError, match="x1"):
        load_csv(_write(tmp_path, "demo,t,x2\n" + "0,0,1\n0,1,0.5\n0,2,0\n"))


def test_csv_unknown_column(tmp_path):
    with pytest.raises(DataError, match="unknown column.*'speed'"):
        load_csv(_write(tmp_path, "demo,t,x1,x2,speed\n0,0,1,1,3\n0,1,0.5,0.5,2\n0,2,0,0,1\n"))


def test_csv_other_errors(tmp_path):
    with pytest.raises(DataError, match="line 3: expected 4 fields"):
        load_csv(_write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,1,0.5\n0,2,0,0\n"))
    with pytest.raises(DataError, match="header"):
        load_csv(_write(tmp_path, GOOD_ROWS))
    with pytest.raises(DataError, match="line 3: t=0"):
        load_csv(_write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,0,0.5,0.5\n0,2,0,0\n"))
    with pytest.raises(DataError, match="contiguous"):
        load_csv(
            _write(tmp_path, "demo,t,x1\n0,0,1\n0,1,0.5\n0,2,0\n1,0,1\n1,1,.5\n1,2,0\n0,3,0\n")
        )
    with pytest.raises(DataError, match="only 2 samples"):
        load_csv(_write(tmp_path, "demo,t,x1\n0,0,1\n0,1,0\n"))
    with pytest.raises(DataError, match="line 2: NaN or inf"):
        load_csv(_write(tmp_path, "demo,t,x1\n0,0,nan\n0,1,0\n0,2,1\n"))
    with pytest.raises(DataError, match="no such file"):
        load_csv(tmp_path / "nope.csv")


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n_demos=st.integers(1, 3),
    d=st.integers(1, 3),
    data=st.data(),
)
def test_csv_round_trip_property(tmp_path, n_demos, d, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    P, V, T = [], [], []
    for _ in range(n_demos):
        n = data.draw(st.integers(3, 6))
        scale = data.draw(st.sampled_from([1e-6, 1.0, 1e4]))
        P.append(rng.normal(size=(n, d)) * scale)
        V.append(rng.normal(size=(n, d)) * scale + 1.0)
        T.append(np.cumsum(rng.uniform(1e-3, 1.0, n)) + data.draw(st.floats(-10, 10)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        demos = Demonstrations.from_list(P, velocities=V, times=T)
        path = tmp_path / "prop.csv"
        save_csv(demos, path)
        back = load_csv(path)
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.velocities, demos.velocities)
    np.testing.assert_array_equal(back.times, demos.times)
    np.testing.assert_array_equal(back.goal, demos.goal)


# --------------------------------------------------------------------------
# NPZ
# --------------------------------------------------------------------------


def test_npz_round_trip(tmp_path):
    demos = Demonstrations.from_list(
        [line_demo(10), line_demo(20) * 1.2], dt=0.05, goal=[0.01, 0.02], name="ragged"
    )
    path = tmp_path / "d.npz"
    save_npz(demos, path)
    back = load_npz(path)
    assert back.name == "ragged"
    for key in ("positions", "velocities", "times", "lengths", "goal"):
        np.testing.assert_array_equal(getattr(back, key), getattr(demos, key))
    with np.load(path, allow_pickle=False) as f:
        assert int(f["format_version"]) == 1
        assert f["name"].shape == () and f["name"].dtype.kind == "U"


def test_npz_minimal_and_errors(tmp_path):
    P, V, _ = circle_demos()
    p = tmp_path / "min.npz"
    np.savez(p, positions=P, dt=0.01)
    d = load_npz(p)
    assert d.name == "min" and d.dt == pytest.approx(0.01)
    np.testing.assert_allclose(d.velocities, V, atol=1e-3)

    np.savez(tmp_path / "nopos.npz", velocities=V, dt=0.01)
    with pytest.raises(DataError, match="positions"):
        load_npz(tmp_path / "nopos.npz")

    np.savez(tmp_path / "notime.npz", positions=P)
    with pytest.raises(DataError, match="dt"):
        load_npz(tmp_path / "notime.npz")

    np.savez(tmp_path / "shape.npz", positions=P[0], dt=0.01)
    with pytest.raises(DataError, match="3-D"):
        load_npz(tmp_path / "shape.npz")

    np.savez(tmp_path / "obj.npz", positions=np.array([P, "x"], dtype=object), dt=0.01)
    with pytest.raises(DataError, match="not a dspolicy demonstrations file"):
        load_npz(tmp_path / "obj.npz")

    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(DataError, match="not a dspolicy demonstrations file"):
        load_npz(tmp_path / "junk.npz")

    np.savez(tmp_path / "v2.npz", positions=P, dt=0.01, format_version=2)
    with pytest.raises(DataError, match="format_version"):
        load_npz(tmp_path / "v2.npz")


# --------------------------------------------------------------------------
# synthetic
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_make_synthetic_reaches_goal(d):
    demos = make_synthetic(n_demos=4, n_steps=200, d=d, dt=0.01)
    assert demos.positions.shape == (4, 200, d)
    starts = demos.positions[:, 0]
    dist0 = np.linalg.norm(starts - demos.goal, axis=1)
    assert np.all((dist0 > 0.5) & (dist0 < 1.5))
    dist_end = np.linalg.norm(demos.end_points - demos.goal, axis=1)
    assert np.all(dist_end < 1e-3 * dist0)
    # exact velocities agree with finite differences of the positions
    fd = demos.with_finite_difference_velocities()
    _, Xd = demos.stacked()
    _, Xd_fd = fd.stacked()
    err = np.median(np.linalg.norm(Xd - Xd_fd, axis=1))
    assert err < 0.05 * np.median(np.linalg.norm(Xd, axis=1))


def test_make_synthetic_curved_and_goal():
    demos = make_synthetic(n_demos=3, d=2, goal=[1.0, -2.0])
    np.testing.assert_array_equal(demos.goal, [1.0, -2.0])
    p = demos.positions[0] - demos.goal
    # not a straight line: the path turns by more than 45 degrees
    a0 = np.arctan2(p[0, 1], p[0, 0])
    a1 = np.arctan2(p[100, 1], p[100, 0])
    assert abs(np.angle(np.exp(1j * (a1 - a0)))) > np.pi / 4


def test_make_synthetic_deterministic_and_noise():
    a = make_synthetic(seed=3, noise=0.01)
    b = make_synthetic(seed=3, noise=0.01)
    c = make_synthetic(seed=4, noise=0.01)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    assert not np.array_equal(a.positions, c.positions)
    clean = make_synthetic(seed=3)
    assert 0.005 < np.std(a.positions - clean.positions) < 0.02
    with pytest.raises(DataError):
        make_synthetic(d=0)
    with pytest.raises(DataError):
        make_synthetic(n_steps=2)


# --------------------------------------------------------------------------
# dispatch and the shipped example
# --------------------------------------------------------------------------


def test_load_demonstrations_dispatch(tmp_path):
    assert load_demonstrations("lasa:Angle").name == "Angle"
    assert load_demonstrations("synthetic").n_dims == 3
    assert load_demonstrations("synthetic:2d").n_dims == 2
    assert load_demonstrations("synthetic:3d").n_dims == 3
    demos = make_synthetic(n_demos=2, n_steps=30, d=2)
    save_csv(demos, tmp_path / "a.csv")
    save_npz(demos, tmp_path / "a.npz")
    assert load_demonstrations(str(tmp_path / "a.csv")).n_demos == 2
    assert load_demonstrations(tmp_path / "a.npz").n_demos == 2
    assert load_demonstrations(demos) is demos
    with pytest.raises(DataError, match="no such file"):
        load_demonstrations(str(tmp_path / "missing.csv"))
    with pytest.raises(DataError, match="no such file"):
        load_demonstrations(tmp_path / "missing.npz")
    with pytest.raises(DataError, match="unknown data source"):
        load_demonstrations("banana")
    with pytest.raises(DataError, match="unknown data source"):
        load_demonstrations(str(tmp_path / "a.txt"))
    with pytest.raises(DataError, match="Nope"):
        load_demonstrations("lasa:Nope")


def test_example_files_load():
    demos = load_demonstrations(str(EXAMPLES / "demos_3d.csv"))
    assert demos.positions.shape == (3, 100, 3)
    assert np.linalg.norm(demos.goal) < 1e-3
    npz = EXAMPLES / "demos_3d.npz"
    if npz.exists():
        d2 = load_npz(npz)
        np.testing.assert_allclose(d2.positions, demos.positions, atol=1e-6)


def test_repr():
    r = repr(make_synthetic(n_demos=2, n_steps=10, d=2))
    assert "n_demos=2" in r and "synthetic-2d" in r
