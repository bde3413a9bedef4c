"""xNES (``dspolicy.optim.xnes``), docs/method.md, sections 3.5 and 3.7.

The utilities against their closed form, the learning rates, updates computed
by hand in the test (ties, repaired solutions, the cap on repaired noise, the
condition limit), the invariants ``det B = 1``, sample covariance
``sigma^2 B B^T`` and the rotation learned by ``B``, repairs with a projected
mean, and the evaluation budgets on the sphere and Rosenbrock's function.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from optim_helpers import (
    ball_repair,
    box_repair,
    ellipsoid_hessian,
    evals_to_target,
    quadratic,
    rosenbrock,
    run,
    shifted_sphere,
    sphere,
)

from dspolicy.optim import XNES, Optimizer, xnes_utilities
from dspolicy.optim.xnes import default_learning_rates, tied_utilities

LN = math.log


# --- utilities and learning rates -------------------------------------------------------------------

#: u_i = w_i / sum w - 1/l with w_i = max(0, ln(l/2 + 1) - ln i), written out by hand
CLOSED_FORM = {
    1: [0.0],
    4: [LN(3) / LN(4.5) - 1 / 4, LN(1.5) / LN(4.5) - 1 / 4, -1 / 4, -1 / 4],
    6: [LN(4) / LN(32 / 3) - 1 / 6, LN(2) / LN(32 / 3) - 1 / 6, LN(4 / 3) / LN(32 / 3) - 1 / 6] + [-1 / 6] * 3,
    7: [v / LN(4.5 * 2.25 * 1.5 * 1.125) - 1 / 7 for v in (LN(4.5), LN(2.25), LN(1.5), LN(1.125))] + [-1 / 7] * 3,
    10: [v / LN(64.8) - 1 / 10 for v in (LN(6), LN(3), LN(2), LN(1.5), LN(1.2))] + [-1 / 10] * 5,
}


@pytest.mark.parametrize("n", sorted(CLOSED_FORM))
def test_utilities_closed_form(n):
    np.testing.assert_allclose(xnes_utilities(n), CLOSED_FORM[n], rtol=0, atol=1e-15)


@pytest.mark.parametrize("n", [2, 3, 4, 7, 10, 17, 50])
def test_utilities_sum_to_zero_and_are_non_increasing(n):
    u = xnes_utilities(n)
    assert abs(u.sum()) < 1e-14
    assert np.all(np.diff(u) <= 0) and u[0] > 0
    # ranks i >= l/2 + 1 get exactly -1/l; the ranks above share the positive part
    i = np.arange(1, n + 1)
    np.testing.assert_allclose(u[i >= n / 2 + 1], -1.0 / n, rtol=0, atol=1e-15)
    assert np.all(u[i < n / 2 + 1] > -1.0 / n)


def test_utilities_need_one_sample():
    with pytest.raises(ValueError):
        xnes_utilities(0)


def test_default_learning_rates():
    for m in (1, 2, 3, 20, 45, 50):
        eta = (9 + 3 * LN(m)) / (5 * m * math.sqrt(m))
        assert default_learning_rates(m) == pytest.approx((1.0, eta, eta), rel=1e-15)
    # the values quoted in docs/method.md, section 3.5, and in the xnes module docstring
    assert [round(default_learning_rates(m)[1], 4) for m in (20, 45, 50)] == [0.0402, 0.0135, 0.0117]
    assert round(default_learning_rates(3)[2], 2) == 0.47
    opt = XNES(np.ones(3), 0.5, seed=0, eta_sigma=0.3)
    assert opt.learning_rates == (1.0, 0.3, default_learning_rates(3)[2])


@pytest.mark.parametrize("option, value", [("eta_mu", 0.0), ("eta_sigma", -1.0), ("eta_B", math.inf),
                                           ("max_repair_norm", 0.0), ("max_condition", 1.0)])
def test_bad_xnes_options_are_refused(option, value):
    with pytest.raises(ValueError, match=option):
        XNES(np.ones(3), 0.5, **{option: value})


def test_tied_utilities_share_the_mean_of_their_ranks():
    u = xnes_utilities(6)
    assert tied_utilities(np.arange(6.0), u) is u                         # no ties: the same array
    f = np.array([0.0, 1.0, 1.0, 1.0, np.inf, np.inf])
    t = tied_utilities(f, u)
    expected = [u[0], *[(u[1] + u[2] + u[3]) / 3] * 3, *[(u[4] + u[5]) / 2] * 2]
    np.testing.assert_allclose(t, expected, rtol=0, atol=1e-16)
    assert abs(t.sum()) < 1e-15


# --- one update, by hand ----------------------------------------------------------------------------------

def _natural_gradient_step(mu, sigma, B, S_sorted, u, rates):
    """The xNES update of docs/method.md, section 3.5, with scipy's expm."""
    m = mu.size
    eta_mu, eta_sigma, eta_B = rates
    G_delta = u @ S_sorted
    G_M = sum(ui * (np.outer(s, s) - np.eye(m)) for ui, s in zip(u, S_sorted))
    G_sigma = np.trace(G_M) / m
    return (mu + eta_mu * sigma * B @ G_delta,
            sigma * math.exp(0.5 * eta_sigma * G_sigma),
            B @ scipy.linalg.expm(0.5 * eta_B * (G_M - G_sigma * np.eye(m))))


def test_first_update_with_tied_costs_by_hand():
    x0, sigma0, seed = np.array([0.3, -0.2, 0.1]), 0.4, 8
    opt = XNES(x0, sigma0, seed=seed)
    X = opt.ask()
    S = np.random.default_rng(seed).standard_normal((7, 3))               # x_i = x0 + sigma0 s_i
    f = np.array([2.0, 0.5, 2.0, np.inf, 0.5, np.nan, 1.0])
    opt.tell(X, f)
    # ranks: 0.5 (rows 1, 4), 1.0 (row 6), 2.0 (rows 0, 2), inf (rows 3, 5); ties share their mean utility
    order = [1, 4, 6, 0, 2, 3, 5]
    u = xnes_utilities(7)
    u = np.array([(u[0] + u[1]) / 2] * 2 + [u[2]] + [(u[3] + u[4]) / 2] * 2 + [(u[5] + u[6]) / 2] * 2)
    mu, sigma, B = _natural_gradient_step(x0, sigma0, np.eye(3), S[order], u, opt.learning_rates)
    np.testing.assert_allclose(opt.mean, mu, rtol=0, atol=1e-14)
    assert opt.sigma == pytest.approx(sigma, rel=1e-13)
    np.testing.assert_allclose(opt.B, B, rtol=0, atol=1e-12)
    np.testing.assert_allclose(opt.covariance, sigma ** 2 * B @ B.T, rtol=1e-11, atol=0)


def test_order_among_tied_samples_does_not_matter():
    a, b = XNES(np.ones(3), 0.5, seed=1), XNES(np.ones(3), 0.5, seed=1)
    X = a.ask()
    b.ask()
    f = np.array([1.0, 0.0, 1.0, np.inf, 1.0, np.inf, 2.0])
    perm = [4, 1, 0, 5, 2, 3, 6]                          # swaps within the tied groups
    a.tell(X, f)
    b.tell(X[perm], f[perm])                              # rows moved: their noise is recomputed
    np.testing.assert_allclose(a.mean, b.mean, rtol=0, atol=1e-14)
    assert a.sigma == pytest.approx(b.sigma, rel=1e-13)
    np.testing.assert_allclose(a.B, b.B, rtol=0, atol=1e-13)


def test_repaired_solutions_use_the_applied_noise_by_hand():
    opt = XNES(np.array([0.2, -0.1]), 0.5, seed=5)
    run(opt, sphere, iterations=3)                      # B != I, sigma != sigma0
    mu, sigma, B = opt.mean, opt.sigma, opt.B
    assert np.abs(B - np.eye(2)).max() > 1e-3
    X = opt.ask()
    Xr = np.clip(X, -0.3, 0.3)
    assert not np.array_equal(X, Xr)
    f = sphere(Xr - 0.25)
    opt.tell(Xr, f)
    S = np.linalg.solve(sigma * B, (Xr - mu).T).T         # s_i' = (sigma B)^-1 (x_i' - mu)
    cap = math.sqrt(2) + 2 * 2 / (2 + 2)
    S = S * np.minimum(1.0, cap / np.linalg.norm(S, axis=1))[:, None]
    mu1, sigma1, B1 = _natural_gradient_step(mu, sigma, B, S[np.argsort(f)], xnes_utilities(len(f)),
                                             opt.learning_rates)
    np.testing.assert_allclose(opt.mean, mu1, rtol=0, atol=1e-12)
    assert opt.sigma == pytest.approx(sigma1, rel=1e-12)
    np.testing.assert_allclose(opt.B, B1, rtol=0, atol=1e-10)


def test_far_repairs_are_capped_by_hand():
    opt = XNES(np.zeros(2), 1.0, seed=0)
    assert opt.max_repair_norm == math.sqrt(2) + 1.0
    opt.ask()
    far = np.array([[1e6, 0.0], [0.0, 1e6], [-1e6, 0.0], [0.0, -1e6], [1.0, 1.0], [2.0, 2.0]])
    opt.tell(far, np.arange(6.0))
    cap = math.sqrt(2) + 1.0
    S = np.array([[cap, 0], [0, cap], [-cap, 0], [0, -cap], [1, 1], [cap / math.sqrt(2)] * 2])
    mu, sigma, B = _natural_gradient_step(np.zeros(2), 1.0, np.eye(2), S, xnes_utilities(6), opt.learning_rates)
    np.testing.assert_allclose(opt.mean, mu, rtol=0, atol=1e-13)
    assert opt.sigma == pytest.approx(sigma, rel=1e-13)
    np.testing.assert_allclose(opt.B, B, rtol=0, atol=1e-12)


def test_unrepaired_rows_reuse_the_sampled_noise_exactly():
    a = XNES(np.zeros(3), 1.0, seed=9)
    Xa = a.ask()
    S = np.random.default_rng(9).standard_normal((a.popsize, 3))
    np.testing.assert_array_equal(a.noise_of(Xa), S)
    Xb = Xa.copy()
    Xb[0] += 0.1
    Sb = a.noise_of(Xb)
    np.testing.assert_array_equal(Sb[1:], S[1:])
    np.testing.assert_allclose(Sb[0], S[0] + 0.1, rtol=0, atol=1e-12)
    # extra rows (beyond the asked population) are recomputed too
    Sx = a.noise_of(np.vstack([Xa, Xa[:2]]))
    np.testing.assert_array_equal(Sx[:a.popsize], S)
    np.testing.assert_allclose(Sx[a.popsize:], S[:2], rtol=0, atol=1e-12)


def test_mean_assignment_discards_the_pending_noise():
    opt = XNES(np.zeros(2), 0.5, seed=3)
    X = opt.ask()
    opt.mean = [0.1, -0.1]
    assert opt.state.pending_x is None and opt.state.pending_s is None
    S = (X - [0.1, -0.1]) / 0.5                           # measured from the new mean, B = I
    S *= np.minimum(1.0, opt.max_repair_norm / np.linalg.norm(S, axis=1))[:, None]
    np.testing.assert_allclose(opt.noise_of(X), S, rtol=0, atol=1e-14)


def test_stds_start_with_det_B_one_and_sigma_scaled_by_the_geometric_mean():
    stds = np.array([1.0, 1.0, 10.0, 0.1])
    opt = XNES(np.zeros(4), 0.5, seed=0, stds=stds)
    g = math.prod(stds) ** 0.25
    assert g == pytest.approx(1.0) and opt.sigma == pytest.approx(0.5 * g, rel=1e-15)
    stds2 = np.array([2.0, 4.0, 8.0])
    opt2 = XNES(np.zeros(3), 0.5, seed=0, stds=stds2)
    assert opt2.sigma == pytest.approx(0.5 * 4.0, rel=1e-15)              # (2 * 4 * 8)^(1/3) = 4
    np.testing.assert_allclose(opt2.B, np.diag([0.5, 1.0, 2.0]), rtol=1e-15)
    assert np.linalg.det(opt2.B) == pytest.approx(1.0, rel=1e-14)


# --- numerical safeguards -----------------------------------------------------------------------------

def test_condition_limit_by_hand():
    """``B = diag(10, 1, 0.1)`` (cond(B B^T) = 1e4) with ``max_condition = 100`` and a null gradient step."""
    opt = XNES(np.zeros(3), 1.0, seed=0, max_condition=100.0, eta_sigma=1e-300, eta_B=1e-300)
    s = opt.get_state()
    s.B = np.diag([10.0, 1.0, 0.1])
    opt.set_state(s)
    X = opt.ask()
    opt.tell(X, sphere(X))
    # squared singular values of B / 10: (1, 1e-2, 1e-4); d_add = (1 - 100e-4) / 99 = 0.01
    sq = np.array([1.0, 1e-2, 1e-4]) + 0.01
    B = np.diag(np.sqrt(sq))
    B /= np.linalg.det(B) ** (1 / 3)
    np.testing.assert_allclose(opt.B, B, rtol=0, atol=1e-12)
    ev = np.linalg.eigvalsh(opt.B @ opt.B.T)
    assert ev[-1] / ev[0] == pytest.approx(100.0, rel=1e-10)


def test_condition_limit_holds_along_a_run():
    opt = XNES(np.ones(4), 1.0, seed=0, max_condition=10.0, tolx=None, tolfun=None)
    f = quadratic(ellipsoid_hessian(4, 1e4))
    conds = []
    for _ in range(200):
        X = opt.ask()
        opt.tell(X, f(X))
        ev = np.linalg.eigvalsh(opt.B @ opt.B.T)
        conds.append(ev[-1] / ev[0])
    assert max(conds) <= 10.0 * (1 + 1e-9)
    assert max(conds) > 9.0                               # the limit binds on this problem


def test_a_non_finite_update_is_skipped(caplog):
    """Without the cap, noise of length 1e6 overflows ``expm(eta_B / 2 G_B)``: the update is skipped."""
    opt = XNES(np.zeros(2), 1.0, seed=0, max_repair_norm=math.inf)
    opt.ask()
    far = np.array([[1e6, 0.0], [0.0, 1e6], [-1e6, 0.0], [0.0, -1e6], [1.0, 1.0], [2.0, 2.0]])
    with caplog.at_level(logging.WARNING, logger="dspolicy.optim.xnes"), np.errstate(over="ignore"):
        opt.tell(far, np.arange(6.0))
    assert "the update is not finite; distribution left unchanged" in caplog.text
    np.testing.assert_array_equal(opt.mean, np.zeros(2))
    assert opt.sigma == 1.0
    np.testing.assert_array_equal(opt.B, np.eye(2))
    assert opt.iterations == 1 and opt.evals == 6 and opt.result.fbest == 0.0
    assert opt.state.pending_x is None


# --- invariants -------------------------------------------------------------------------------------------

def test_det_B_stays_one():
    f = quadratic(ellipsoid_hessian(6, 1e4))
    opt = XNES(np.ones(6), 1.0, seed=2, tolx=None, tolfun=None)
    for _ in range(1500):
        X = opt.ask()
        opt.tell(X, f(X))
        assert abs(np.linalg.det(opt.B) - 1.0) < 1e-8
    ev = np.linalg.eigvalsh(opt.B @ opt.B.T)
    assert ev[-1] / ev[0] > 100.0                          # B is far from the identity


@settings(max_examples=40, deadline=None)
@given(m=st.integers(1, 6), seed=st.integers(0, 2 ** 32 - 1), n_iter=st.integers(1, 25),
       data=st.data())
def test_det_B_and_sigma_under_random_tells(m, seed, n_iter, data):
    opt = XNES(np.zeros(m), data.draw(st.floats(1e-3, 10.0)), seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n_iter):
        X = opt.ask()
        kind = data.draw(st.sampled_from(["random", "repair", "nonfinite", "ties"]))
        f = rng.standard_normal(len(X))
        if kind == "repair":
            X = X + rng.standard_normal(X.shape) * opt.sigma * rng.random()
        elif kind == "nonfinite":
            f[rng.random(len(f)) < 0.5] = rng.choice([np.nan, np.inf])
        elif kind == "ties":
            f = np.round(f)
        opt.tell(X, f)
        assert abs(np.linalg.det(opt.B) - 1.0) < 1e-8
        assert 0 < opt.sigma < np.inf
        assert np.all(np.isfinite(opt.mean))


def _late_xnes(H, seed=4, iterations=400):
    m = H.shape[0]
    opt = XNES(np.ones(m), 1.0, seed=seed, tolx=None, tolfun=None)
    return run(opt, quadratic(H), iterations=iterations)


def _corr(C):
    d = np.sqrt(np.diag(C))
    return C / np.outer(d, d)


def test_sample_covariance_approaches_sigma2_BBt():
    opt = _late_xnes(ellipsoid_hessian(4, 100.0))
    probe = Optimizer.from_state(opt.get_state())     # leave opt untouched
    n_draws = 20000
    X = np.concatenate([probe.ask() for _ in range(n_draws // probe.popsize + 1)])[:n_draws]
    C = opt.sigma ** 2 * opt.B @ opt.B.T
    ev = np.linalg.eigvalsh(C)
    assert ev[-1] / ev[0] > 10.0                         # a shaped covariance, not sigma^2 I
    C_hat = np.cov(X, rowvar=False)
    # whitened comparison: L^-1 C_hat L^-T ~ I, entries ~ N(0, 1/n) (about 0.007)
    L = np.linalg.cholesky(C)
    W = np.linalg.solve(L, np.linalg.solve(L, C_hat).T)
    assert np.abs(W - np.eye(4)).max() < 0.05
    np.testing.assert_allclose(X.mean(axis=0), opt.mean, atol=5 * np.sqrt(np.diag(C)).max() / np.sqrt(n_draws))


def _average_shape(H, seed, burn_in=300, iterations=800):
    """Average of B B^T over late iterations, and the median whitened condition cond(B^T H B).

    With the default learning rates (no evolution paths) the instantaneous B
    fluctuates around its stationary shape (cond(B^T H B) ~ 5-10 in 4-D for a
    condition-100 problem); its average is close to H^-1 / det(H^-1)^(1/m).
    """
    m = H.shape[0]
    opt = XNES(np.ones(m), 1.0, seed=seed, tolx=None, tolfun=None)
    f = quadratic(H)
    acc, conds = np.zeros((m, m)), []
    for k in range(iterations):
        X = opt.ask()
        opt.tell(X, f(X))
        if k >= burn_in:
            B = opt.B
            acc += B @ B.T
            ev = np.linalg.eigvalsh(B.T @ H @ B)
            conds.append(ev[-1] / ev[0])
    return acc / (iterations - burn_in), float(np.median(conds))


def test_B_learns_the_rotation_and_stays_diagonal_when_axis_aligned():
    m = 4
    off = ~np.eye(m, dtype=bool)
    H_rot = ellipsoid_hessian(m, 100.0, rotated=True)
    R_target = _corr(np.linalg.inv(H_rot))
    assert np.abs(R_target[off]).max() > 0.5          # the problem is strongly correlated
    C_rot, cond_rot = _average_shape(H_rot, seed=4)
    R_rot = _corr(C_rot)
    assert np.abs(R_rot[off]).max() > 0.5             # B learned the correlations ...
    assert np.abs(R_rot - R_target).max() < 0.15      # ... of H^-1
    L = np.linalg.cholesky(H_rot)
    ev = np.linalg.eigvalsh(L.T @ C_rot @ L)          # whitened average shape ~ I
    assert ev[-1] / ev[0] < 2.0
    assert cond_rot < 20.0                             # against cond(H) = 100
    C_ax, cond_ax = _average_shape(ellipsoid_hessian(m, 100.0, rotated=False), seed=4)
    assert np.abs(_corr(C_ax)[off]).max() < 0.15      # no spurious correlations
    assert cond_ax < 20.0
    assert np.all(np.diff(np.diag(C_ax)) < 0)          # variances ordered like 1 / diag(H)


# --- repairs and mean projection ---------------------------------------------------------------------------

def test_repair_and_projected_mean_reach_the_boundary_optimum():
    # optimum of the shifted sphere on the unit ball: the boundary point nearest to c
    c = np.array([2.0, 0.5, -0.3])
    x_star = c / np.linalg.norm(c)
    f = lambda X: sphere(np.atleast_2d(X) - c)   # noqa: E731
    for seed in range(3):
        # xNES's mean update is not convex: project the mean back after each tell (docs/method.md,
        # section 3.2). In m = 3 the default eta_B = 0.47 over-reacts to the collapse of the radial
        # direction and can stall on the boundary; a smaller eta_B converges (xnes module docstring).
        opt = XNES(np.zeros(3), 0.5, seed=seed, max_evals=3000, eta_B=0.05)
        while not opt.stop():
            X = ball_repair(opt.ask())
            opt.tell(X, f(X))
            opt.mean = ball_repair(opt.mean)
        assert np.abs(opt.mean - x_star).max() < 1e-5
        assert np.linalg.norm(opt.mean) <= 1 + 1e-12


def test_repair_without_mean_projection_stays_finite():
    # the mean may leave the box, where all repairs collapse onto the boundary; the
    # capped repaired noise and the condition limit keep the update finite
    for seed in range(3):
        opt = run(XNES(np.zeros(3), 0.5, seed=seed, max_evals=3000, tolfun=None), shifted_sphere,
                  repair=box_repair)
        assert np.all(np.isfinite(opt.B)) and abs(np.linalg.det(opt.B) - 1) < 1e-8
        s = np.linalg.svd(opt.B, compute_uv=False)
        assert (s[0] / s[-1]) ** 2 <= 1e14 * (1 + 1e-6)
        assert opt.result.fbest == pytest.approx(3.0)      # the corner (1, 1, 1) was found
        np.testing.assert_allclose(opt.result.xbest, np.ones(3))


# --- budgets ---------------------------------------------------------------------------------------------

SEEDS = range(9)


@pytest.mark.slow
def test_budget_sphere_10d():
    evals = [evals_to_target(XNES, sphere, np.ones(10), 0.5, 1e-8, 20000, s) for s in SEEDS]
    assert np.median(evals) < 8000, evals


@pytest.mark.slow
def test_budget_rosenbrock_10d():
    evals = [evals_to_target(XNES, rosenbrock, np.zeros(10), 0.5, 1e-8, 40000, s) for s in SEEDS]
    assert np.median(evals) < 15000, evals
