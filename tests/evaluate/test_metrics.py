"""Tests of dspolicy.evaluate.metrics: velocity errors (rmse, edot), DTW, swept error area, arrival.

These are the metrics of the LASA protocol (docs/method.md, 7; the ds-opt
definitions).  Every metric is checked against hand-computed cases and,
where the definition is a formula, against a plain reference implementation
written here (the double-loop DTW, the per-point rmse and edot).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dspolicy.evaluate import metrics
from dspolicy.evaluate.metrics import (
    converged_fraction,
    dtw_distance,
    dtwd,
    edot,
    first_arrival,
    reached_goal,
    rmse,
    sea,
    swept_error_area,
    trim_at_arrival,
)

# --------------------------------------------------------------------------
# references
# --------------------------------------------------------------------------


def dtw_reference(a, b):
    """Plain O(nm) double-loop DTW."""
    n, m = len(a), len(b)
    D = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            c = math.sqrt(sum((float(a[i, k]) - float(b[j, k])) ** 2 for k in range(a.shape[1])))
            if i == 0 and j == 0:
                D[i, j] = c
                continue
            best = math.inf
            if i > 0:
                best = min(best, D[i - 1, j])
            if j > 0:
                best = min(best, D[i, j - 1])
            if i > 0 and j > 0:
                best = min(best, D[i - 1, j - 1])
            D[i, j] = c + best
    return D[n - 1, m - 1]


def rmse_reference(p, r):
    return float(np.mean([math.sqrt(np.mean((p[i] - r[i]) ** 2)) for i in range(len(p))]))


def edot_reference(p, r):
    """mean_i |1 - p_i . r_i / (|p_i| |r_i| + 1e-12)|, point by point in plain Python."""
    total = 0.0
    for pi, ri in zip(p.tolist(), r.tolist()):
        dot = sum(a * b for a, b in zip(pi, ri))
        norms = math.sqrt(sum(a * a for a in pi)) * math.sqrt(sum(b * b for b in ri))
        total += abs(1.0 - dot / (norms + 1e-12))
    return total / len(p)


# --------------------------------------------------------------------------
# rmse
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("c", [0.5, -2.0])
def test_rmse_constant_offset(d, c):
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(20, d))
    assert rmse(ref + c, ref) == pytest.approx(abs(c), rel=1e-12)


def test_rmse_hand_example():
    # point 0: diff (3, 4) -> sqrt((9 + 16) / 2) = 5 / sqrt(2)
    # point 1: diff (0, 2) -> sqrt((0 + 4) / 2) = sqrt(2)
    pred = np.array([[3.0, 4.0], [1.0, 3.0]])
    ref = np.array([[0.0, 0.0], [1.0, 1.0]])
    expected = 0.5 * (5 / math.sqrt(2) + math.sqrt(2))
    assert rmse(pred, ref) == pytest.approx(expected, rel=1e-14)
    # not the root of the global mean square
    assert expected != pytest.approx(math.sqrt((9 + 16 + 0 + 4) / 4))


def test_rmse_zero_and_type():
    x = np.ones((5, 2))
    out = rmse(x, x)
    assert out == 0.0 and type(out) is float


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 10), st.integers(1, 4), st.data())
def test_rmse_matches_reference(n, d, data):
    el = st.floats(-1e3, 1e3)
    p = data.draw(arrays(np.float64, (n, d), elements=el))
    r = data.draw(arrays(np.float64, (n, d), elements=el))
    assert rmse(p, r) == pytest.approx(rmse_reference(p, r), rel=1e-12, abs=1e-12)


# --------------------------------------------------------------------------
# edot
# --------------------------------------------------------------------------


def test_edot_parallel_opposite_orthogonal():
    ref = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0]])
    assert edot(2.5 * ref, ref) == pytest.approx(0.0, abs=1e-12)
    assert edot(-ref, ref) == pytest.approx(2.0, abs=1e-12)
    orth = ref[:, ::-1] * np.array([1.0, -1.0])
    assert edot(orth, ref) == pytest.approx(1.0, abs=1e-12)


def test_edot_mixed_mean():
    ref = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    pred = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    expected = (0 + 2 + 1 + (1 - 1 / math.sqrt(2))) / 4
    assert edot(pred, ref) == pytest.approx(expected, rel=1e-12)


def test_edot_zero_vector_counts_as_one():
    ref = np.array([[1.0, 0.0], [1.0, 1.0]])
    pred = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert edot(pred, ref) == pytest.approx(0.5, abs=1e-12)
    assert edot(np.zeros((3, 2)), np.zeros((3, 2))) == pytest.approx(1.0)


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 10), st.integers(1, 4), st.data())
def test_edot_matches_reference(n, d, data):
    el = st.floats(-1e3, 1e3)
    p = data.draw(arrays(np.float64, (n, d), elements=el))
    r = data.draw(arrays(np.float64, (n, d), elements=el))
    assert edot(p, r) == pytest.approx(edot_reference(p, r), rel=1e-12, abs=1e-12)


def test_edot_angles_in_the_plane():
    # |1 - cos(a)| for a velocity turned by a against the reference; here |p| |r| = 1, so
    # the epsilon makes the cosine cos(a) / (1 + 1e-12)
    angles = np.array([0.0, np.pi / 6, np.pi / 3, np.pi / 2, 2 * np.pi / 3, np.pi])
    ref = np.array([[2.0, 0.0]] * len(angles))
    pred = 0.5 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    expected = 1 - np.cos(angles) / (1 + 1e-12)
    for a, p, e in zip(angles, pred, expected):
        assert edot(p[None], ref[:1]) == pytest.approx(e, rel=1e-14, abs=1e-15)
    assert edot(pred, ref) == pytest.approx(float(np.mean(expected)), rel=1e-14)
    # the epsilon: |p| |r| = 1e-12 halves the cosine of parallel vectors
    tiny = np.array([[1e-6, 0.0]])
    assert edot(tiny, tiny) == pytest.approx(0.5, rel=1e-9)
    assert metrics.EDOT_EPS == 1e-12


# --------------------------------------------------------------------------
# dtw
# --------------------------------------------------------------------------


def test_dtw_alias():
    assert dtwd is dtw_distance


def test_dtw_identical_is_zero():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(40, 3))
    assert dtw_distance(a, a) == pytest.approx(0.0, abs=1e-12)


def test_dtw_time_stretched_copy_is_zero():
    rng = np.random.default_rng(2)
    a = np.cumsum(rng.normal(size=(30, 2)), axis=0)
    counts = rng.integers(1, 5, size=len(a))
    b = np.repeat(a, counts, axis=0)
    assert len(b) > len(a)
    assert dtw_distance(a, b) == pytest.approx(0.0, abs=1e-9)
    assert dtw_distance(b, a) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("n", [1, 2, 7, 50])
def test_dtw_offset_lines(n):
    # Every cell costs >= h (the y coordinates differ by h) and every path
    # through an n x n grid visits >= n cells; the diagonal achieves n * h.
    h = 0.3
    x = np.linspace(0.0, 5.0, n)
    a = np.stack([x, np.zeros(n)], axis=1)
    b = np.stack([x, np.full(n, h)], axis=1)
    assert dtw_distance(a, b) == pytest.approx(n * h, rel=1e-12)


def test_dtw_single_point_is_sum_of_distances():
    # with n = 1 the only path runs along the single row
    rng = np.random.default_rng(3)
    a = rng.normal(size=(1, 2))
    b = rng.normal(size=(25, 2))
    expected = float(np.sum(np.linalg.norm(b - a, axis=1)))
    assert dtw_distance(a, b) == pytest.approx(expected, rel=1e-12)
    assert dtw_distance(b, a) == pytest.approx(expected, rel=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(1, 3), st.data())
def test_dtw_matches_reference(n, m, d, data):
    el = st.floats(-100.0, 100.0)
    a = data.draw(arrays(np.float64, (n, d), elements=el))
    b = data.draw(arrays(np.float64, (m, d), elements=el))
    ref = dtw_reference(a, b)
    # the prefix-sum form has an absolute rounding error of order eps times
    # a row's total cost, hence the small absolute tolerance next to rel
    assert dtw_distance(a, b) == pytest.approx(ref, rel=1e-9, abs=1e-9)
    assert dtw_distance(b, a) == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_dtw_matches_reference_across_chunks(monkeypatch):
    # force several row chunks, so that the carry-over between chunks is used
    monkeypatch.setattr(metrics, "_DTW_CHUNK_CELLS", 64)
    rng = np.random.default_rng(4)
    a = rng.normal(size=(23, 2))
    b = rng.normal(size=(31, 2))
    assert dtw_distance(a, b) == pytest.approx(dtw_reference(a, b), rel=1e-9)


def test_dtw_larger_random_matches_reference():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(60, 2))
    b = rng.normal(size=(90, 2))
    assert dtw_distance(a, b) == pytest.approx(dtw_reference(a, b), rel=1e-9)


# --------------------------------------------------------------------------
# swept error area
# --------------------------------------------------------------------------


def test_sea_alias():
    assert sea is swept_error_area


@pytest.mark.parametrize("n", [2, 10, 101])
def test_sea_parallel_lines(n):
    L, h = 4.0, 0.7
    s = np.linspace(0.0, L, n)
    demo = np.stack([s, np.zeros(n)], axis=1)
    repro = np.stack([s, np.full(n, h)], axis=1)
    assert swept_error_area(repro, demo) == pytest.approx(L * h, rel=1e-12)
    assert swept_error_area(demo, repro) == pytest.approx(L * h, rel=1e-12)


def test_sea_parallel_lines_3d_rotated():
    # the triangle formula is valid in any d; rotate the parallel lines
    L, h, n = 3.0, 0.25, 40
    s = np.linspace(0.0, L, n)
    demo = np.stack([s, np.zeros(n), np.zeros(n)], axis=1)
    repro = np.stack([s, np.zeros(n), np.full(n, h)], axis=1)
    q, _ = np.linalg.qr(np.random.default_rng(6).normal(size=(3, 3)))
    assert swept_error_area(repro @ q.T, demo @ q.T) == pytest.approx(L * h, rel=1e-10)


def test_sea_identical_is_zero():
    t = np.linspace(0, 2 * np.pi, 50)
    demo = np.stack([np.cos(t), np.sin(2 * t)], axis=1)
    assert swept_error_area(demo, demo) == pytest.approx(0.0, abs=1e-14)


def test_sea_same_line_different_sampling():
    demo = np.stack([np.linspace(0, 2, 100), np.linspace(1, -3, 100)], axis=1)
    repro = np.stack([np.linspace(0, 2, 37), np.linspace(1, -3, 37)], axis=1)
    assert swept_error_area(repro, demo) == pytest.approx(0.0, abs=1e-10)


def test_sea_same_curve_different_sampling():
    def curve(k):
        t = np.linspace(0.0, 1.0, k)
        return np.stack([np.cos(3 * t), np.sin(3 * t) + t], axis=1)

    demo = curve(100)
    # a finely sampled reproduction of the same path and timing
    assert swept_error_area(curve(5000), demo) < 1e-5
    # much smaller than a visibly different reproduction
    assert swept_error_area(curve(5000) + 0.05, demo) > 1e-2


def test_sea_one_dimensional_trapezoid():
    demo = np.zeros((5, 1))
    repro = np.array([[0.0], [1.0], [1.0], [1.0], [0.0]])
    # trapezoid of |r - g| = [0, 1, 1, 1, 0] with step 1/4
    assert swept_error_area(repro, demo) == pytest.approx(0.75, rel=1e-12)


def test_sea_one_dimensional_resampled():
    # repro 0 -> 2 in 3 samples, resampled to the demo's 5 over normalized time: 0, .5, 1, 1.5, 2
    demo = np.zeros((5, 1))
    repro = np.array([[0.0], [1.0], [2.0]])
    # trapezoid of [0, .5, 1, 1.5, 2] with step 1/4: (0 + 2 * 3 + 2) / 8
    assert swept_error_area(repro, demo) == pytest.approx(1.0, rel=1e-12)


def test_sea_crossing_paths_add():
    # repro and demo swap sides half way: the two triangles of each quadrilateral add
    demo = np.array([[0.0, 0.0], [1.0, 1.0]])
    repro = np.array([[0.0, 1.0], [1.0, 0.0]])
    # triangles (r0, r1, g1) and (r0, g1, g0), each of area 1/2
    assert swept_error_area(repro, demo) == pytest.approx(1.0, rel=1e-12)


def test_sea_bad_inputs():
    with pytest.raises(ValueError, match="same dimension"):
        swept_error_area(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least 2"):
        swept_error_area(np.zeros((4, 2)), np.zeros((1, 2)))


# --------------------------------------------------------------------------
# arrival
# --------------------------------------------------------------------------


@pytest.fixture
def approach():
    # distances to the origin: 3, 2, 1, 0.5, 0.1, 0.05
    r = np.array([3.0, 2.0, 1.0, 0.5, 0.1, 0.05])
    return np.stack([r, np.zeros_like(r)], axis=1)


def test_first_arrival_and_reached(approach):
    goal = np.zeros(2)
    assert first_arrival(approach, goal, 0.5) == 3
    assert first_arrival(approach, goal, 0.2) == 4
    assert first_arrival(approach, goal, 3.0) == 0
    assert first_arrival(approach, goal, 0.01) == -1
    assert reached_goal(approach, goal, 0.5) is True
    assert reached_goal(approach, goal, 0.01) is False
    assert type(first_arrival(approach, goal, 0.5)) is int


def test_trim_at_arrival(approach):
    goal = np.zeros(2)
    np.testing.assert_array_equal(trim_at_arrival(approach, goal, 0.5), approach[:4])
    np.testing.assert_array_equal(trim_at_arrival(approach, goal, 0.01), approach)
    np.testing.assert_array_equal(trim_at_arrival(approach, goal, 10.0), approach[:1])


def test_batch_versions(approach):
    goal = np.zeros(2)
    away = approach[::-1] + 10.0  # never arrives
    late = approach + np.array([0.0, 0.3])  # |(0.05, 0.3)| ~ 0.304
    batch = np.stack([approach, away, late])
    np.testing.assert_array_equal(first_arrival(batch, goal, 0.5), [3, -1, 4])
    np.testing.assert_array_equal(reached_goal(batch, goal, 0.5), [True, False, True])
    assert first_arrival(batch, goal, 0.5).dtype.kind == "i"
    assert reached_goal(batch, goal, 0.5).dtype == bool
    assert converged_fraction(batch, goal, 0.5) == pytest.approx(2 / 3)
    assert converged_fraction(batch, goal, 0.2) == pytest.approx(1 / 3)
    assert converged_fraction(batch, goal, 0.01) == 0.0


def test_arrival_tolerance_is_inclusive_and_results_are_copies(approach):
    goal = np.array([0.5, 0.0])  # sample 3 sits exactly on the goal
    assert first_arrival(approach, goal, 0.0) == 3
    assert first_arrival(approach, np.array([0.0, 0.0]), 0.1) == 4  # |x_4| = 0.1 <= 0.1
    out = trim_at_arrival(approach, goal, 0.0)
    out[0, 0] = 99.0
    assert approach[0, 0] == 3.0
    never = trim_at_arrival(approach, goal, 0.0 + 1e-300)
    never[0, 0] = 99.0
    assert approach[0, 0] == 3.0
    assert trim_at_arrival(approach.tolist(), goal, 0.0).dtype == np.float64


def test_diverged_rollout_with_inf_never_arrives():
    traj = np.array([[1.0, 1.0], [1e300, 1e300], [np.inf, np.inf]])
    assert first_arrival(traj, np.zeros(2), 0.1) == -1
    assert converged_fraction(traj[None], np.zeros(2), 0.1) == 0.0


def test_arrival_bad_inputs(approach):
    goal = np.zeros(2)
    with pytest.raises(ValueError, match="goal"):
        first_arrival(approach, np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="tol"):
        reached_goal(approach, goal, -1.0)
    with pytest.raises(ValueError, match="3-D"):
        converged_fraction(approach, goal, 0.1)
    with pytest.raises(ValueError, match="2-D"):
        trim_at_arrival(approach[None], goal, 0.1)
    bad = approach.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        reached_goal(bad, goal, 0.1)
    with pytest.raises(ValueError, match="no trajectories"):
        converged_fraction(np.zeros((0, 5, 2)), goal, 0.1)


# --------------------------------------------------------------------------
# validation common to the error metrics
# --------------------------------------------------------------------------


@pytest.mark.parametrize("fn", [rmse, edot])
def test_velocity_metrics_validate(fn):
    with pytest.raises(ValueError, match="same shape"):
        fn(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="2-D"):
        fn(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="no samples"):
        fn(np.zeros((0, 2)), np.zeros((0, 2)))
    bad = np.ones((3, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fn(bad, np.ones((3, 2)))


@pytest.mark.parametrize("fn", [dtw_distance, swept_error_area])
def test_trajectory_metrics_validate(fn):
    with pytest.raises(ValueError, match="same dimension"):
        fn(np.zeros((5, 2)), np.zeros((6, 3)))
    with pytest.raises(ValueError, match="no samples"):
        fn(np.zeros((0, 2)), np.zeros((6, 2)))
    bad = np.ones((5, 2))
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fn(bad, np.ones((5, 2)))
    with pytest.raises(ValueError, match="NaN"):
        fn(np.ones((5, 2)), bad)


def test_errors_are_dspolicy_errors():
    from dspolicy.exceptions import DataError

    with pytest.raises(DataError):
        rmse(np.zeros((3, 2)), np.zeros((3, 3)))


# --------------------------------------------------------------------------
# outward_fraction
# --------------------------------------------------------------------------


def test_outward_fraction_closed_forms():
    goal = np.array([1.0, -2.0])
    ang = np.linspace(0.0, 2 * np.pi, 40, endpoint=False)
    r = np.c_[np.cos(ang), np.sin(ang)] * 3.0
    X = goal + r
    assert metrics.outward_fraction(X, -0.7 * r, goal) == 0.0  # straight at the goal
    assert metrics.outward_fraction(X, 0.7 * r, goal) == pytest.approx(1.0, rel=1e-12)  # straight away
    tangent = np.c_[-r[:, 1], r[:, 0]]
    assert metrics.outward_fraction(X, tangent, goal) == pytest.approx(0.0, abs=1e-12)  # around it
    # half the samples away at speed 2, half towards at speed 2: sqrt((0.5 * 4) / 4)
    V = np.where((np.arange(40) % 2 == 0)[:, None], 1.0, -1.0) * 2.0 * r / 3.0
    assert metrics.outward_fraction(X, V, goal) == pytest.approx(np.sqrt(0.5), rel=1e-12)
    # 45 degrees off the outward radius: the radial part is cos 45
    rot = np.array([[np.cos(np.pi / 4), -np.sin(np.pi / 4)], [np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    assert metrics.outward_fraction(X, r @ rot.T, goal) == pytest.approx(np.cos(np.pi / 4), rel=1e-12)


def test_outward_fraction_edge_cases_and_errors():
    X = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert metrics.outward_fraction(X, np.array([[5.0, 5.0], [1.0, 0.0]]), np.zeros(2)) == pytest.approx(
        np.sqrt(0.5 * 1.0 / (0.5 * (50.0 + 1.0))))  # a sample at the goal counts 0
    assert metrics.outward_fraction(X, np.zeros((2, 2)), np.zeros(2)) == 0.0
    with pytest.raises(ValueError, match=r"goal must be a finite array of shape \(2,\)"):
        metrics.outward_fraction(X, X, np.zeros(3))
    with pytest.raises(ValueError, match="Xdot"):
        metrics.outward_fraction(X, np.zeros((3, 2)), np.zeros(2))
