"""Tests of dspolicy.optim: xNES, the pycma adapter, PI^BB, states and files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy.optim import (
    CMAES,
    PIBB,
    XNES,
    OptimResult,
    Optimizer,
    OptimizerState,
    XNESState,
    default_popsize,
    load_optimizer,
    make_optimizer,
    pibb_weights,
    xnes_utilities,
)
from dspolicy.optim.purexnes import xnes_minimize

ALL = (XNES, CMAES, PIBB)


# --- test functions ---------------------------------------------------------------------

def sphere(X):
    X = np.atleast_2d(X)
    return np.sum(X ** 2, axis=1)


def rosenbrock(X):
    X = np.atleast_2d(X)
    return np.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1)


def rotation(m, seed):
    Q, R = np.linalg.qr(np.random.default_rng(seed).standard_normal((m, m)))
    return Q * np.sign(np.diag(R))


def ellipsoid_hessian(m, condition=100.0, rotated=True, seed=3):
    D = np.diag(condition ** (np.arange(m) / (m - 1)))
    if not rotated:
        return D
    Q = rotation(m, seed)
    return Q @ D @ Q.T


def quadratic(H):
    def f(X):
        X = np.atleast_2d(X)
        return 0.5 * np.einsum("ij,jk,ik->i", X, H, X)
    return f


def run(opt, f, iterations=None, repair=None):
    """Drive ``opt`` until it stops (or for a number of iterations)."""
    k = 0
    while not opt.stop() and (iterations is None or k < iterations):
        X = opt.ask()
        if repair is not None:
            X = repair(X)
        opt.tell(X, f(X))
        k += 1
    return opt


def evals_to_target(cls, f, x0, sigma0, target, budget, seed):
    opt = cls(x0, sigma0, seed=seed, ftarget=target, max_evals=budget, tolx=None, tolfun=None)
    run(opt, f)
    return opt.evals if opt.result.fbest <= target else math.inf


# --- interface ----------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("m", [1, 2, 5, 10, 30])
def test_ask_shape_and_default_popsize(cls, m):
    opt = cls(np.zeros(m), 0.3, seed=1)
    assert opt.popsize == 4 + math.floor(3 * math.log(m)) == default_popsize(m)
    X = opt.ask()
    assert X.shape == (opt.popsize, m)
    assert np.all(np.isfinite(X))
    assert opt.stop() == {}
    opt2 = cls(np.zeros(m), 0.3, seed=1, popsize=7)
    assert opt2.ask().shape == (7, m)


def test_default_popsize_values():
    assert [default_popsize(m) for m in (1, 2, 3, 10, 100)] == [4, 6, 7, 10, 17]


@pytest.mark.parametrize("n", [2, 3, 4, 7, 10, 17, 50])
def test_utilities_sum_to_zero_and_non_increasing(n):
    u = xnes_utilities(n)
    assert u.shape == (n,)
    assert abs(u.sum()) < 1e-14
    assert np.all(np.diff(u) <= 0)
    assert u[0] > 0
    # ranks i >= l/2 + 1 get exactly -1/l
    i = np.arange(1, n + 1)
    np.testing.assert_allclose(u[i >= n / 2 + 1], -1.0 / n, rtol=0, atol=1e-15)


def test_make_optimizer_names_and_errors():
    for name, cls in (("xnes", XNES), ("CMAES", CMAES), ("pibb", PIBB)):
        opt = make_optimizer(name, np.zeros(3), 0.5, seed=0, popsize=6)
        assert type(opt) is cls and opt.popsize == 6
        assert isinstance(opt, Optimizer)
    with pytest.raises(ValueError, match="cmaes.*pibb.*xnes"):
        make_optimizer("nes", np.zeros(3), 0.5)
    with pytest.raises(TypeError, match="unknown option"):
        XNES(np.zeros(3), 0.5, eta_b=0.1)
    with pytest.raises(ValueError):
        XNES(np.zeros(3), -1.0)
    with pytest.raises(ValueError):
        XNES(np.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError):
        PIBB(np.zeros(3), 1.0, covar_update="nope")


def test_result_and_attributes():
    opt = XNES(np.ones(3), 0.5, seed=0, eta_sigma=0.3)
    r = opt.result
    assert isinstance(r, OptimResult)
    assert r.xbest is None and r.fbest == math.inf and r.evals == 0 and r.iterations == 0
    run(opt, sphere, iterations=5)
    r = opt.result
    assert r.evals == 5 * opt.popsize and r.iterations == 5
    assert r.fbest == pytest.approx(sphere(r.xbest)[0])
    np.testing.assert_array_equal(r.xmean, opt.mean)
    assert r.sigma == opt.sigma > 0
    assert opt.learning_rates[1] == 0.3
    np.testing.assert_allclose(opt.covariance, opt.sigma ** 2 * opt.B @ opt.B.T)


# --- xNES invariants ---------------------------------------------------------------------------

def test_det_B_stays_one():
    H = ellipsoid_hessian(6, 1e4)
    opt = XNES(np.ones(6), 1.0, seed=2, tolx=None, tolfun=None)
    run(opt, quadratic(H), iterations=1500)
    assert abs(np.linalg.det(opt.B) - 1.0) < 1e-8
    assert opt.sigma > 0


def test_matches_pure_reference():
    H = ellipsoid_hessian(5, 100.0)
    f = quadratic(H)
    ref = xnes_minimize(lambda x: float(f(x)[0]), np.ones(5), 0.7, max_evals=150 * 8, seed=11)
    opt = XNES(np.ones(5), 0.7, seed=11, tolx=None, tolfun=None)
    means = []
    for _ in range(len(ref["means"])):
        X = opt.ask()
        opt.tell(X, f(X))
        means.append(opt.mean)
    np.testing.assert_allclose(np.array(means), ref["means"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(opt.B, ref["B"], rtol=0, atol=1e-10)
    assert opt.sigma == pytest.approx(ref["sigma"], rel=1e-10)
    assert opt.evals == ref["evals"] and opt.result.fbest == pytest.approx(ref["fbest"], rel=1e-10)


def _late_xnes(H, seed=4, iterations=400):
    m = H.shape[0]
    opt = XNES(np.ones(m), 1.0, seed=seed, tolx=None, tolfun=None)
    return run(opt, quadratic(H), iterations=iterations)


def _corr(C):
    d = np.sqrt(np.diag(C))
    return C / np.outer(d, d)


def test_sample_covariance_approaches_sigma2_BBt():
    H = ellipsoid_hessian(4, 100.0)
    opt = _late_xnes(H)
    probe = Optimizer.from_state(opt.get_state())     # leave opt untouched
    n_draws = 20000
    X = np.concatenate([probe.ask() for _ in range(n_draws // probe.popsize + 1)])[:n_draws]
    C = opt.sigma ** 2 * opt.B @ opt.B.T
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


def test_B_learns_rotation_and_stays_diagonal_when_axis_aligned():
    m = 4
    off = ~np.eye(m, dtype=bool)
    H_rot = ellipsoid_hessian(m, 100.0, rotated=True)
    R_target = _corr(np.linalg.inv(H_rot))
    assert np.abs(R_target[off]).max() > 0.5          # the problem is strongly correlated
    C_rot, cond_rot = _average_shape(H_rot, seed=4)
    R_rot = _corr(C_rot)
    assert np.abs(R_rot[off]).max() > 0.5             # B learned the correlations
    assert np.abs(R_rot - R_target).max() < 0.15
    L = np.linalg.cholesky(H_rot)
    ev = np.linalg.eigvalsh(L.T @ C_rot @ L)          # whitened average shape ~ I
    assert ev[-1] / ev[0] < 2.0
    assert cond_rot < 20.0                             # against cond(H) = 100
    C_ax, cond_ax = _average_shape(ellipsoid_hessian(m, 100.0, rotated=False), seed=4)
    assert np.abs(_corr(C_ax)[off]).max() < 0.15      # no spurious correlations
    assert cond_ax < 20.0
    d = np.diag(C_ax)
    assert np.all(np.diff(d) < 0)                      # variances ordered like 1 / diag(H)


# --- budgets -------------------------------------------------------------------------------------

SEEDS = range(9)


def test_budget_sphere_10d():
    evals = [evals_to_target(XNES, sphere, np.ones(10), 0.5, 1e-8, 20000, s) for s in SEEDS]
    assert np.median(evals) < 8000, evals


def test_budget_rosenbrock_10d():
    evals = [evals_to_target(XNES, rosenbrock, np.zeros(10), 0.5, 1e-8, 40000, s) for s in SEEDS]
    assert np.median(evals) < 15000, evals


def test_cmaes_solves_sphere_5d():
    for seed in range(3):
        opt = CMAES(np.ones(5), 0.5, seed=seed, ftarget=1e-8, max_evals=3000)
        run(opt, sphere)
        assert opt.result.fbest <= 1e-8
        assert "ftarget" in opt.stop()


def test_pibb_decreases_sphere():
    for seed in range(3):
        x0 = np.ones(5)
        opt = PIBB(x0, 0.5, seed=seed, max_evals=2000)
        run(opt, sphere)
        assert sphere(opt.mean)[0] < 1e-3 * sphere(x0)[0]
        assert opt.sigma == pytest.approx(np.sqrt(np.linalg.eigvalsh(opt.covariance).max()))


def test_pibb_weights():
    w = pibb_weights(np.array([3.0, 1.0, 2.0, np.inf, np.nan]), h=10.0)
    assert w.sum() == pytest.approx(1.0)
    assert w[3] == w[4] == 0
    assert w[1] > w[2] > w[0] > 0
    assert w[0] / w[1] == pytest.approx(math.exp(-10.0))
    np.testing.assert_allclose(pibb_weights(np.array([2.0, 2.0])), [0.5, 0.5])
    assert np.all(pibb_weights(np.array([np.inf, np.nan])) == 0)


# --- repaired solutions --------------------------------------------------------------------------------

def test_xnes_tell_uses_repaired_noise_hand_computation():
    opt = XNES(np.array([0.2, -0.1]), 0.5, seed=5)
    run(opt, sphere, iterations=3)                      # B != I, sigma != sigma0
    mu, sigma, B = opt.mean, opt.sigma, opt.B
    X = opt.ask()
    Xr = np.clip(X, -0.3, 0.3)
    assert not np.array_equal(X, Xr)
    f = sphere(Xr - 0.25)
    opt.tell(Xr, f)
    # by hand
    eta_mu, eta_sigma, eta_B = opt.learning_rates
    S = np.linalg.solve(sigma * B, (Xr - mu).T).T
    norms = np.linalg.norm(S, axis=1)
    cap = math.sqrt(2) + 2 * 2 / (2 + 2)
    S = S * np.minimum(1.0, cap / norms)[:, None]      # long repaired steps are capped
    S = S[np.argsort(f)]
    u = xnes_utilities(len(f))
    G_delta = u @ S
    G_M = sum(ui * (np.outer(s, s) - np.eye(2)) for ui, s in zip(u, S))
    G_sigma = np.trace(G_M) / 2
    np.testing.assert_allclose(opt.mean, mu + eta_mu * sigma * B @ G_delta, rtol=0, atol=1e-12)
    assert opt.sigma == pytest.approx(sigma * math.exp(0.5 * eta_sigma * G_sigma), rel=1e-12)
    import scipy.linalg
    np.testing.assert_allclose(opt.B, B @ scipy.linalg.expm(0.5 * eta_B * (G_M - G_sigma * np.eye(2))),
                               rtol=0, atol=1e-10)


def test_unrepaired_rows_reuse_sampled_noise_exactly():
    a = XNES(np.zeros(3), 1.0, seed=9)
    b = XNES(np.zeros(3), 1.0, seed=9)
    Xa, Xb = a.ask(), b.ask()
    S = a.noise_of(Xa)
    Xb2 = Xb.copy()
    Xb2[0] += 0.1
    Sb = b.noise_of(Xb2)
    np.testing.assert_array_equal(S[1:], Sb[1:])
    np.testing.assert_allclose(Sb[0], S[0] + 0.1 / b.sigma, atol=1e-12)


BOX = (-1.0, 1.0)


def box_repair(X):
    return np.clip(X, *BOX)


def shifted_sphere(X):
    return sphere(np.atleast_2d(X) - 2.0)    # optimum (2, 2, 2) outside the box


def ball_repair(X):
    return X / np.maximum(1.0, np.linalg.norm(X, axis=-1, keepdims=True))


def test_xnes_repair_and_projected_mean_reach_boundary_optimum():
    # optimum of the shifted sphere on the unit ball: the boundary point nearest to c
    c = np.array([2.0, 0.5, -0.3])
    x_star = c / np.linalg.norm(c)
    f = lambda X: sphere(np.atleast_2d(X) - c)   # noqa: E731
    for seed in range(3):
        # xNES's mean update is not convex: project the mean back after each tell (NOTES.md).
        # In m = 3 the default eta_B = 0.47 over-reacts to the collapse of the radial
        # direction and can stall on the boundary; a smaller eta_B converges.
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
    opt = XNES(np.zeros(2), 1.0, seed=0)
    opt.ask()
    far = np.array([[1e6, 0.0], [0.0, 1e6], [-1e6, 0.0], [0.0, -1e6], [1.0, 1.0], [2.0, 2.0]])
    opt.tell(far, np.arange(6.0))
    assert np.isfinite(opt.sigma) and abs(np.linalg.det(opt.B) - 1) < 1e-8
    assert np.abs(opt.mean).max() < 100 * 1.0                # far repairs are capped


def test_repair_box_corner_pibb_and_cmaes():
    corner = np.full(3, BOX[1])
    pb = PIBB(np.zeros(3), 0.5, seed=1)
    for _ in range(150):
        X = box_repair(pb.ask())
        pb.tell(X, shifted_sphere(X))
        # the new mean is a convex combination of told (feasible) solutions
        assert np.all(pb.mean >= BOX[0] - 1e-12) and np.all(pb.mean <= BOX[1] + 1e-12)
    assert np.abs(pb.mean - corner).max() < 0.05
    # pycma with repaired solutions finds the corner (then stops on its own flat-fitness
    # criterion: the repaired costs tie at the corner)
    cm = run(CMAES(np.zeros(3), 0.5, seed=1, max_evals=1500), shifted_sphere, repair=box_repair)
    assert cm.result.fbest == pytest.approx(3.0)
    np.testing.assert_allclose(cm.result.xbest, corner)


def test_pibb_mean_is_weighted_sum_of_told_solutions():
    opt = PIBB(np.zeros(2), 1.0, seed=3)
    X = box_repair(opt.ask())
    f = shifted_sphere(X)
    cov = opt.covariance
    opt.tell(X, f)
    P = pibb_weights(f)
    np.testing.assert_allclose(opt.mean, P @ X, rtol=0, atol=1e-14)
    D = X - 0.0
    C = (D.T * P) @ D
    w = np.linalg.eigvalsh(C)
    if w[0] >= 0.01 * w[-1]:
        np.testing.assert_allclose(opt.covariance, C, atol=1e-12)
    assert cov.shape == (2, 2)


# --- non-finite costs -------------------------------------------------------------------------------------

def _told(cls, f_mod, seed=0, **kw):
    opt = cls(np.ones(4), 0.5, seed=seed, **kw)
    run(opt, sphere, iterations=3)
    X = opt.ask()
    f = sphere(X)
    opt.tell(X, f_mod(f))
    return opt


@pytest.mark.parametrize("cls", ALL)
def test_nan_and_inf_rank_last(cls):
    def with_nan(f):
        f = f.copy()
        f[2] = np.nan
        return f

    def with_inf(f):
        f = f.copy()
        f[2] = np.inf
        return f

    def with_huge(f):
        f = f.copy()
        f[2] = 1e300
        return f

    a, b = _told(cls, with_nan), _told(cls, with_inf)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.sigma == b.sigma
    np.testing.assert_array_equal(a.ask(), b.ask())
    assert math.isfinite(a.result.fbest)
    if cls is PIBB:
        # weight 0: the same as not telling that sample at all
        opt = cls(np.ones(4), 0.5, seed=0)
        run(opt, sphere, iterations=3)
        X = opt.ask()
        keep = np.arange(len(X)) != 2
        opt.tell(X[keep], sphere(X[keep]))
        np.testing.assert_allclose(b.mean, opt.mean, rtol=0, atol=1e-14)
        np.testing.assert_allclose(b.covariance, opt.covariance, rtol=0, atol=1e-14)
    else:
        # rank-based: a single non-finite cost acts as the worst one
        c = _told(cls, with_huge)
        np.testing.assert_allclose(b.mean, c.mean, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cls", ALL)
def test_mixed_nonfinite_costs_do_not_crash(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        X = opt.ask()
        f = sphere(X)
        f[rng.random(f.size) < 0.4] = np.nan
        f[rng.random(f.size) < 0.2] = np.inf
        opt.tell(X, f)
        assert np.all(np.isfinite(opt.mean)) and opt.sigma > 0
    assert sphere(opt.mean)[0] < 3.0


@pytest.mark.parametrize("cls", ALL)
def test_all_inf_keeps_mean_but_counts(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    run(opt, sphere, iterations=2)
    mean, sigma, evals = opt.mean, opt.sigma, opt.evals
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.inf))
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.nan))
    np.testing.assert_array_equal(opt.mean, mean)
    assert opt.sigma == sigma
    assert opt.evals == evals + 2 * opt.popsize and opt.iterations == 4
    assert math.isfinite(opt.result.fbest)
    fresh = cls(np.ones(3), 0.5, seed=0)
    X = fresh.ask()
    fresh.tell(X, np.full(len(X), np.inf))
    assert fresh.result.xbest is None and fresh.result.fbest == math.inf
    np.testing.assert_array_equal(fresh.mean, np.ones(3))


# --- stop criteria ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_stop_max_evals_and_ftarget(cls):
    opt = run(cls(np.ones(3), 0.5, seed=0, max_evals=100), sphere)
    assert opt.stop() == {"max_evals": 100}
    assert 100 <= opt.evals < 100 + opt.popsize
    opt = run(cls(np.ones(3), 0.5, seed=0, ftarget=1e-2, max_evals=5000), sphere)
    assert "ftarget" in opt.stop() and opt.result.fbest <= 1e-2


@pytest.mark.parametrize("cls", ALL)
def test_stop_tolx_tolfun_stagnation(cls):
    assert "tolx" in cls(np.ones(3), 0.5, seed=0, tolx=1.0).stop()
    const = lambda X: np.ones(len(X))   # noqa: E731
    opt = cls(np.ones(3), 0.5, seed=0, stagnation=5, tolfun=None)
    for _ in range(5):
        X = opt.ask()
        opt.tell(X, const(X))
    assert "stagnation" not in opt.stop()      # best found in iteration 1, 4 iterations since
    X = opt.ask()
    opt.tell(X, const(X))
    assert opt.stop().get("stagnation") == 5
    if cls is CMAES:
        assert "cma_tolflatfitness" in opt.stop()   # pycma's own criteria are reported too
    opt = cls(np.ones(3), 0.5, seed=0)
    k = 0
    while "tolfun" not in opt.stop():
        X = opt.ask()
        opt.tell(X, const(X))
        k += 1
        assert k < 200
    assert k == opt._tolfun_window


# --- state and files -------------------------------------------------------------------------------------

def _history_run(opt, n, f=sphere, rng_seed=0):
    """Run n iterations with repairs, mean projections and non-finite costs mixed in;
    return the asked populations."""
    rng = np.random.default_rng(rng_seed + opt.iterations)
    asked = []
    for _ in range(n):
        X = opt.ask()
        asked.append(X.copy())
        Xt = np.clip(X, -1.5, 1.5) if rng.random() < 0.5 else X
        c = f(Xt)
        if rng.random() < 0.3:
            c[rng.integers(len(c))] = np.nan
        opt.tell(Xt, c)
        if rng.random() < 0.3:
            opt.mean = np.clip(opt.mean, -0.9, 0.9)
    return asked


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("fmt", ["json", "npz"])
def test_resume_is_exact(cls, fmt, tmp_path):
    a = cls(np.ones(4), 0.8, seed=123)
    _history_run(a, 10)
    path = tmp_path / f"state.{fmt}"
    a.save(path)
    b = cls.load(path)
    assert type(b) is cls
    c = load_optimizer(path)                 # generic loader
    assert type(c) is cls
    for opt in (b, c):
        assert opt.iterations == a.iterations and opt.evals == a.evals and opt.seed == a.seed
        np.testing.assert_array_equal(opt.mean, a.mean)
        assert opt.sigma == a.sigma
    # continue all three in lockstep: bit-identical asks
    for k in range(5):
        Xa, Xb, Xc = _history_run(a, 1, rng_seed=k)[0], _history_run(b, 1, rng_seed=k)[0], \
            _history_run(c, 1, rng_seed=k)[0]
        np.testing.assert_array_equal(Xa, Xb)
        np.testing.assert_array_equal(Xa, Xc)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.result.fbest == b.result.fbest


@pytest.mark.parametrize("cls", ALL)
def test_get_set_state_and_save_between_ask_and_tell(cls, tmp_path):
    a = cls(np.ones(3), 0.5, seed=7)
    _history_run(a, 4)
    X = a.ask()
    state = a.get_state()
    assert isinstance(state, OptimizerState) and isinstance(state, cls.state_class)
    a.save(tmp_path / "mid.json")
    b = cls.from_state(state)
    c = cls.load(tmp_path / "mid.json")
    Xt = np.clip(X, -0.5, 0.5)
    for opt in (a, b, c):
        opt.tell(Xt, sphere(Xt))
    Xa, Xb, Xc = a.ask(), b.ask(), c.ask()
    np.testing.assert_array_equal(Xa, Xb)
    np.testing.assert_array_equal(Xa, Xc)
    np.testing.assert_array_equal(a.mean, c.mean)
    # set_state on an existing object rewinds it
    d = cls(np.zeros(3), 2.0, seed=99)
    d.set_state(state)
    d.tell(Xt, sphere(Xt))
    np.testing.assert_array_equal(d.mean, b.mean)


def test_tell_with_a_different_number_of_solutions():
    for cls in (XNES, PIBB):
        opt = cls(np.ones(3), 0.5, seed=0)
        X = opt.ask()
        opt.tell(X[:3], sphere(X[:3]))               # e.g. some rollouts failed to run
        opt.tell(np.vstack([X, X]), sphere(np.vstack([X, X])))
        assert opt.evals == 3 + 2 * len(X) and np.all(np.isfinite(opt.mean))
    opt = CMAES(np.ones(3), 0.5, seed=0)
    X = opt.ask()
    with pytest.raises(ValueError, match="popsize"):
        opt.tell(X[:3], sphere(X[:3]))
    with pytest.raises(ValueError):
        opt.tell(X, sphere(X)[:-1])
    with pytest.raises(ValueError):
        opt.tell(X[:, :2], sphere(X))


@pytest.mark.parametrize("cls", ALL)
def test_mean_assignment(cls):
    opt = cls(np.zeros(2), 1.0, seed=0)
    X = opt.ask()
    opt.tell(X, sphere(X))
    opt.mean = [0.5, 0.5]
    np.testing.assert_array_equal(opt.mean, [0.5, 0.5])
    np.testing.assert_array_equal(opt.get_state().mean, [0.5, 0.5])
    X = opt.ask()
    assert np.abs(X.mean(axis=0) - 0.5).max() < 3 * opt.sigma * 2
    with pytest.raises(ValueError):
        opt.mean = [np.nan, 0.0]
    with pytest.raises(ValueError):
        opt.mean = [1.0, 2.0, 3.0]
    # an assignment between ask and tell is replayed / restored as well
    opt.mean = [0.25, 0.25]
    b = cls.from_state(opt.get_state())
    opt.tell(X, sphere(X))
    b.tell(X, sphere(X))
    np.testing.assert_array_equal(opt.ask(), b.ask())


def test_state_is_a_copy():
    a = XNES(np.ones(3), 0.5, seed=0)
    s = a.get_state()
    s.mean[:] = 100.0
    s.B[:] = 0.0
    assert np.all(a.mean == 1.0) and np.all(np.diag(a.B) == 1.0)


def test_json_file_is_strict_json(tmp_path):
    a = XNES(np.ones(2), 0.5, seed=0)
    X = a.ask()
    a.tell(X, np.full(len(X), np.inf))       # fbest stays inf
    a.save(tmp_path / "s.json")
    text = (tmp_path / "s.json").read_text()
    d = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert d["format"] == "dspolicy-optimizer" and d["format_version"] == 1 and d["class"] == "XNES"
    assert XNES.load(tmp_path / "s.json").result.fbest == math.inf


def test_corrupt_and_unknown_files_raise_valueerror(tmp_path):
    a = XNES(np.ones(3), 0.5, seed=0)
    run(a, sphere, iterations=3)
    good_json, good_npz = tmp_path / "a.json", tmp_path / "a.npz"
    a.save(good_json)
    a.save(good_npz)

    garbage = tmp_path / "garbage.json"
    garbage.write_bytes(b"\x00\x01 not a state")
    with pytest.raises(ValueError):
        load_optimizer(garbage)

    d = json.loads(good_json.read_text())
    for edit in (lambda d: d.update(format_version=99), lambda d: d.update(format="other"),
                 lambda d: d.update({"class": "Nelder"}), lambda d: d["state"].pop("B"),
                 lambda d: d["state"].update(extra=1),
                 lambda d: d["state"].update(B={"__ndarray__": [2.0, 0, 0, 0, 1, 0, 0, 0, 1],
                                                "dtype": "<f8", "shape": [3, 3]}),
                 lambda d: d["state"].update(sigma=-1.0),
                 lambda d: d["state"].update(mean={"__ndarray__": [1.0], "dtype": "<f8", "shape": [1]})):
        bad = json.loads(good_json.read_text())
        edit(bad)
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(bad))
        with pytest.raises(ValueError):
            XNES.load(p)
    assert d["format_version"] == 1

    truncated = tmp_path / "t.npz"
    truncated.write_bytes(good_npz.read_bytes()[:200])
    with pytest.raises(ValueError):
        load_optimizer(truncated)

    p = tmp_path / "pibb.json"
    PIBB(np.ones(3), 0.5, seed=0).save(p)
    with pytest.raises(ValueError, match="PIBBState"):
        XNES.load(p)
    assert type(Optimizer.load(p)) is PIBB

    with pytest.raises(ValueError):
        XNES(np.ones(3), 0.5).set_state(PIBB(np.ones(3), 0.5).get_state())


def test_cmaes_is_isolated_from_global_numpy_random():
    a = CMAES(np.ones(3), 0.5, seed=1)
    b = CMAES(np.ones(3), 0.5, seed=1)
    for _ in range(5):
        np.random.seed(12345)
        np.random.standard_normal(17)        # other users of the global generator
        Xa = a.ask()
        Xb = b.ask()
        np.testing.assert_array_equal(Xa, Xb)
        a.tell(Xa, sphere(Xa))
        b.tell(Xb, sphere(Xb))


# --- property-based ---------------------------------------------------------------------------------------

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
    state = opt.get_state()
    assert isinstance(state, XNESState)
