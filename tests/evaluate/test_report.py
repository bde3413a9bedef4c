"""Tests of dspolicy.evaluate.report: the reproduction settings and the ``metrics.json`` of ``dspolicy fit``.

The models are hand-built single-component linear systems ``f(x) = A x + b``
(docs/method.md, 2.2, (5)-(6): with one component the weight is 1 everywhere), so
their forward-Euler reproductions are closed form: with ``A = -I`` and
step ``dt``, ``x_n - x* = (1 - dt)^n (x_0 - x*)`` where ``x* = -A^{-1} b``.
The stability report ((41), docs/method.md 2.3) is judged against
``eigvalsh(A + A^T)`` and ``|b + A x_g|`` computed here.
"""

import math
import warnings

import numpy as np
import pytest

from dspolicy import GMRDS, StableDS
from dspolicy.data import Demonstrations
from dspolicy.evaluate import fit_report, metrics, reproduction_settings
from dspolicy.exceptions import OutlierDemoWarning

DT = 0.1
Q = 1.0 - DT  # the Euler factor of A = -I
GOAL = np.array([1.0, -1.0])
ALPHA = np.pi / 3  # the demos' velocities are the model's turned by 60 degrees


def _ray(r, phi, n):
    """Samples GOAL + Q^j r (cos phi, sin phi), j < n: exactly the model's Euler path."""
    e = (Q ** np.arange(n))[:, None] * r * np.array([np.cos(phi), np.sin(phi)])
    return GOAL + e, e


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        return fn(*args, **kwargs)


@pytest.fixture(scope="module")
def ray_demos():
    """Demo 0: from GOAL + (1, 0), 10 samples; demo 1: from GOAL + (0, 0.1), 8 samples."""
    (p0, e0), (p1, e1) = _ray(1.0, 0.0, 10), _ray(0.1, np.pi / 2, 8)
    R = np.array([[np.cos(ALPHA), -np.sin(ALPHA)], [np.sin(ALPHA), np.cos(ALPHA)]])
    return _quiet(Demonstrations.from_list, [p0, p1], velocities=[-e0 @ R.T, -e1 @ R.T], dt=DT)


@pytest.fixture(scope="module")
def linear_model():
    A = -np.eye(2)
    return StableDS.from_arrays([1.0], [GOAL], [np.eye(2)], [A], GOAL)


@pytest.fixture(scope="module")
def ray_report(linear_model, ray_demos):
    return fit_report(linear_model, ray_demos)


def test_reproduction_settings_by_hand(ray_demos):
    dt, n_steps, tol = reproduction_settings(ray_demos)
    assert dt == pytest.approx(DT, rel=1e-12)
    assert n_steps == 30 and type(n_steps) is int  # three times the longest demo (10)
    # bounding box of the valid samples: x in [1, 2], y in [-1, -0.9]
    assert tol == pytest.approx(0.01 * math.sqrt(1.0 + 0.1**2), rel=1e-12)


def test_reproduction_settings_other_cases():
    t = np.array([0.0, 0.2, 0.3, 0.5, 0.6])  # steps 0.2, 0.1, 0.2, 0.1, and 0.1 below: median 0.1
    p = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 12.0], [3.0, 4.0, 12.0]])
    demos = _quiet(Demonstrations.from_list, [p, p[:3]], times=[t, np.array([0.0, 0.1, 0.2])])
    assert reproduction_settings(demos) == pytest.approx((0.1, 15, 0.01 * 13.0), rel=1e-12)
    # all positions equal (but given velocities): no extent, the tolerance falls back to 0.01
    still = Demonstrations(np.ones((1, 4, 2)), np.ones((1, 4, 2)), dt=0.5)
    assert reproduction_settings(still) == pytest.approx((0.5, 12, 0.01))


def test_fit_report_reproductions_are_the_closed_form(ray_report, ray_demos):
    _, traj = ray_report
    assert traj.shape == (2, 31, 2)
    j = np.arange(31)[:, None]
    np.testing.assert_allclose(traj[0], GOAL + Q**j * np.array([1.0, 0.0]), rtol=0, atol=1e-13)
    np.testing.assert_allclose(traj[1], GOAL + Q**j * np.array([0.0, 0.1]), rtol=0, atol=1e-13)
    # they start at each demo's first sample and, being the same Euler path, run through the demo
    np.testing.assert_allclose(traj[0, :10], ray_demos.trajectory(0)[0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(traj[1, :8], ray_demos.trajectory(1)[0], rtol=0, atol=1e-13)


def test_fit_report_values(ray_report, linear_model):
    report, _ = ray_report
    tol = 0.01 * math.sqrt(1.01)
    # velocities: pred - ref = (I - R(60 deg)) f, and |1 - exp(i pi/3)| = 1, so each point's rms
    # error over the 2 dimensions is |f(x_j)| / sqrt(2) = Q^j r / sqrt(2); the angle is 60 degrees
    speeds = np.r_[Q ** np.arange(10), 0.1 * Q ** np.arange(8)]
    assert report["rmse"] == pytest.approx(speeds.mean() / math.sqrt(2), rel=1e-12)
    assert report["edot"] == pytest.approx(1 - math.cos(ALPHA), rel=1e-8)  # 1e-12 / |f|^2 from the epsilon
    # demo 0 (r = 1) needs Q^j <= tol, j >= 44 > 30: it never arrives; demo 1 (r = 0.1) arrives at 22
    k1 = math.ceil(math.log(tol / 0.1) / math.log(Q))
    assert k1 == 22
    assert report["converged_fraction"] == 0.5
    assert report["final_distance_max"] == pytest.approx(Q**30, rel=1e-12)
    # DTW of a reproduction that extends its demo along the same ray: the demo is matched sample
    # by sample, the rest of the reproduction (up to its arrival) to the demo's last sample
    dtw0 = sum(Q**9 - Q**j for j in range(10, 31))
    dtw1 = sum(0.1 * (Q**7 - Q**j) for j in range(8, k1 + 1))
    assert report["dtwd_mean"] == pytest.approx(0.5 * (dtw0 + dtw1), rel=1e-10)
    # each reproduction lies on its demo's ray: no area between them (a mix-up of demos would
    # sweep the quarter plane between the rays)
    assert report["sea_mean"] == pytest.approx(0.0, abs=1e-8)
    assert report["reproduction"] == pytest.approx({"dt": DT, "n_steps": 30, "tol": tol}, rel=1e-12)
    assert (report["model"], report["n_components"], report["n_dims"], report["n_demos"]) == \
        ("StableDS", 1, 2, 2)
    A = linear_model.A_[0]
    stab = dict(report["stability"])
    assert stab.pop("lyapunov") == "identity"  # the test of (41) with V = 1/2 |x - x_g|^2
    assert stab == pytest.approx({
        "max_sym_eig": float(np.linalg.eigvalsh(A + A.T).max()),  # -2
        "max_bias_residual": float(np.linalg.norm(linear_model.b_[0] + A @ GOAL)),  # 0
        "eps": 1e-3,
        "stable": True,
    }, abs=1e-12)
    assert "fit_seconds" not in report  # a model that was never fitted


def test_fit_report_trims_at_arrival(ray_report, ray_demos):
    # the composition, checked with the metrics themselves: demo 1's reproduction cut after
    # sample 22 (its first within tol), demo 0's kept whole
    report, traj = ray_report
    _, _, tol = reproduction_settings(ray_demos)
    assert metrics.first_arrival(traj, GOAL, tol).tolist() == [-1, 22]
    cut = [traj[0], traj[1, :23]]
    refs = [ray_demos.trajectory(i)[0] for i in range(2)]
    assert report["dtwd_mean"] == pytest.approx(np.mean([metrics.dtw_distance(c, g) for c, g in zip(cut, refs)]),
                                                rel=1e-12)
    # trimming matters: demo 1 against its untrimmed reproduction would cost more
    assert metrics.dtw_distance(traj[1], refs[1]) > metrics.dtw_distance(cut[1], refs[1]) + 1e-3


def test_fit_report_fit_seconds(ray_demos, linear_model):
    model = StableDS.from_arrays(linear_model.priors_, linear_model.means_x_, linear_model.covariances_x_,
                                 linear_model.A_, linear_model.attractor_, fit_info={"seconds": 1.25})
    report, _ = fit_report(model, ray_demos)
    assert report["fit_seconds"] == 1.25


def test_fit_report_gmrds_with_a_displaced_fixed_point():
    # 1-D GMRDS f(x) = -(x - g) + delta: the fixed point x* = g + delta is not the attractor g
    g, delta = 0.5, 0.2
    xs = g + delta
    n = np.arange(10)
    starts = np.array([2.5, 1.5])
    P = [(g + Q**n * (x0 - g))[:, None] for x0 in starts]
    V = [-(p - g) for p in P]  # the demos are the delta-free system
    demos = _quiet(Demonstrations.from_list, P, velocities=V, dt=DT)
    A = np.array([[[-1.0]]])
    b = np.array([[g + delta]])
    model = GMRDS.from_arrays([1.0], [[g]], [[[1.0]]], A, [g], b=b)
    report, traj = fit_report(model, demos)
    j = np.arange(31)
    for i, x0 in enumerate(starts):
        np.testing.assert_allclose(traj[i, :, 0], xs + Q**j * (x0 - xs), rtol=0, atol=1e-13)
    assert report["rmse"] == pytest.approx(delta, rel=1e-12)  # pred - ref = delta everywhere
    assert report["edot"] == pytest.approx(0.0, abs=1e-10)  # same sign everywhere
    # the reproductions stay more than delta from g: none arrives (tol = 0.01 x 1.61)
    assert report["reproduction"]["tol"] == pytest.approx(0.01 * (2.0 - Q**9), rel=1e-12)
    assert report["converged_fraction"] == 0.0
    assert report["final_distance_max"] == pytest.approx(delta + Q**30 * (2.5 - xs), rel=1e-12)
    expected_dtw = np.mean([metrics.dtw_distance(traj[i], P[i]) for i in range(2)])
    assert report["dtwd_mean"] == pytest.approx(expected_dtw, rel=1e-12)
    assert "sea_mean" not in report  # no swept area in one dimension
    assert report["model"] == "GMRDS" and report["n_dims"] == 1
    # the stability report sees the bias: |b + A g| = delta
    assert report["stability"]["max_sym_eig"] == pytest.approx(np.linalg.eigvalsh(A[0] + A[0].T).max())
    assert report["stability"]["max_bias_residual"] == pytest.approx(abs(b[0, 0] + A[0, 0, 0] * g), rel=1e-12)
    assert report["stability"]["stable"] is False


def test_bounded_dtw_is_exact_up_to_its_cells_and_close_beyond():
    """Closed form: two straight lines ``delta`` apart, sampled alike, have DTW ``n delta`` (the diagonal, every
    cell ``delta``).  Above the bound, every s-th sample of both (and the last) times s: ``s k delta`` with ``k``
    the samples kept, within ``s / n`` of the exact value."""
    from dspolicy.evaluate.report import DTW_MAX_CELLS, bounded_dtw, dtw_stride

    n, delta = 3001, 0.3
    a = np.stack([np.linspace(0.0, 1.0, n), np.zeros(n)], axis=1)
    b = a + np.array([0.0, delta])
    assert dtw_stride(n, n) == 1 and n * n <= DTW_MAX_CELLS
    assert bounded_dtw(a, b) == pytest.approx(n * delta, rel=1e-12)
    s = dtw_stride(n, n, max_cells=n * n // 9 + 1)
    assert s == 3
    k = len(range(0, n, s)) + (0 if (n - 1) % s == 0 else 1)
    assert bounded_dtw(a, b, max_cells=n * n // 9 + 1) == pytest.approx(s * k * delta, rel=1e-12)
    assert abs(s * k - n) <= s
    # a pair too long for an exact DTW in a report (30000 x 10000 samples) is scored on a stride of 6
    assert dtw_stride(30_000, 10_000) == 6
