"""Tests of the GMR velocity field (dspolicy.gmr) and MixtureDS / GMRDS (dspolicy.ds)."""

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from dspolicy import GMRDS
from dspolicy import gmr
from dspolicy._jax import jax, jnp
from dspolicy.learn.field import precision_factors


# jitted: eager JAX compiles every operation separately, which is slow
_component_log_density = jax.jit(gmr.component_log_density)
_weights = jax.jit(gmr.weights)
_velocity = jax.jit(gmr.velocity)


def hand_model(priors, means_x, covariances_x, A, b, attractor=None):
    """A bare GMRDS with its learned attributes set by hand."""
    m = GMRDS()
    m.priors_ = np.asarray(priors, float)
    m.means_x_ = np.asarray(means_x, float)
    m.covariances_x_ = np.asarray(covariances_x, float)
    m.A_ = np.asarray(A, float)
    m.b_ = np.asarray(b, float)
    d = m.means_x_.shape[1]
    m.attractor_ = np.zeros(d) if attractor is None else np.asarray(attractor, float)
    return m


def numpy_gmr(X, priors, means, covs):
    """Reference GMR from a joint GMM over [x; xdot]: weights and conditional mean."""
    d = means.shape[1] // 2
    K = len(priors)
    logp = np.stack([np.log(priors[k]) + multivariate_normal(means[k, :d], covs[k, :d, :d]).logpdf(X)
                     for k in range(K)], axis=1).reshape(X.shape[0], K)
    w = np.exp(logp - logsumexp(logp, axis=1, keepdims=True))
    f = np.zeros_like(X)
    for k in range(K):
        Ak = covs[k, d:, :d] @ np.linalg.inv(covs[k, :d, :d])
        f += w[:, k:k + 1] * (means[k, d:] + (X - means[k, :d]) @ Ak.T)
    return w, f


# A fixed two-component model used by several tests (2-D).
A1 = np.array([[-1.0, 0.5], [-0.5, -2.0]])
A2 = np.array([[-3.0, 0.0], [1.0, -1.0]])
B1 = np.array([0.25, -1.0])
B2 = np.array([2.0, 0.5])


@pytest.fixture(scope="module")
def two_equal():
    """Two components, equal priors and identity covariances, at (-1, 2) and (1, 2)."""
    return hand_model([0.5, 0.5], [[-1.0, 2.0], [1.0, 2.0]], [np.eye(2), np.eye(2)],
                      [A1, A2], [B1, B2])


# --------------------------------------------------------------------------
# closed forms
# --------------------------------------------------------------------------


def test_precision_factors():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(3, 3, 3))
    S = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(3)
    P = precision_factors(S)
    np.testing.assert_allclose(np.swapaxes(P, 1, 2) @ P, np.linalg.inv(S), rtol=1e-10, atol=1e-10)
    # lower triangular (to round-off: the factors come from a general solve)
    np.testing.assert_allclose(np.triu(P, 1), 0, atol=1e-14 * np.abs(P).max())
    assert np.all(np.diagonal(P, axis1=1, axis2=2) > 0)
    # so log|det P_k| is the sum of the log-diagonal, as gmr.component_log_density assumes
    np.testing.assert_allclose(np.sum(np.log(np.diagonal(P, axis1=1, axis2=2)), axis=1),
                               -0.5 * np.linalg.slogdet(S)[1], rtol=1e-12, atol=1e-12)


def test_component_log_density_matches_scipy():
    rng = np.random.default_rng(1)
    K, d = 3, 2
    pri = rng.dirichlet(np.ones(K))
    mu = rng.normal(size=(K, d))
    M = rng.normal(size=(K, d, d))
    S = M @ np.swapaxes(M, 1, 2) + 0.2 * np.eye(d)
    x = rng.normal(size=(11, d)) * 3
    out = np.asarray(_component_log_density(jnp.asarray(x), jnp.asarray(np.log(pri)), jnp.asarray(mu),
                                               jnp.asarray(precision_factors(S))))
    for k in range(K):
        np.testing.assert_allclose(out[:, k], np.log(pri[k]) + multivariate_normal(mu[k], S[k]).logpdf(x),
                                   rtol=1e-12, atol=1e-12)


def test_single_component_hand_built_is_exactly_linear():
    A = np.array([[-1.0, 2.0], [-0.5, -0.3]])
    b = np.array([0.7, -1.1])
    m = hand_model([1.0], [[3.0, -2.0]], [np.diag([2.0, 0.5])], [A], [b])
    X = np.random.default_rng(2).normal(size=(25, 2)) * [10, 1000]
    np.testing.assert_allclose(m.predict(X), X @ A.T + b, rtol=1e-13, atol=1e-10)
    np.testing.assert_array_equal(m.weights(X), 1.0)


def test_single_component_fit_gives_regression_line():
    rng = np.random.default_rng(3)
    n, d = 300, 2
    A_true = np.array([[-1.0, 0.8], [-0.4, -2.0]])
    b_true = np.array([0.5, -0.3])
    X = rng.normal(size=(n, d)) * [2.0, 1.0] + [1.0, -1.0]
    Xdot = X @ A_true.T + b_true + 0.05 * rng.normal(size=(n, d))
    m = GMRDS(n_components=1, random_state=0).fit(X, Xdot)
    # expected: the regularised sample covariance of [x; xdot] (EM with K=1 is exact)
    Z = np.hstack([X, Xdot])
    scale = np.sqrt(np.mean(np.sum((X - m.attractor_) ** 2, axis=1)))
    S = np.cov(Z.T, bias=True) + m.reg_covar * scale**2 * np.eye(2 * d)
    mu = Z.mean(axis=0)
    A = S[d:, :d] @ np.linalg.inv(S[:d, :d])
    b = mu[d:] - A @ mu[:d]
    np.testing.assert_allclose(m.means_[0], mu, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(m.covariances_[0], S, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(m.A_[0], A, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(m.b_[0], b, rtol=1e-9, atol=1e-10)
    Xq = rng.normal(size=(40, d)) * 50
    np.testing.assert_allclose(m.predict(Xq), Xq @ A.T + b, rtol=1e-9, atol=1e-8)
    # and the regression recovers the true system (noise and a tiny regulariser)
    np.testing.assert_allclose(m.A_[0], A_true, atol=0.02)
    np.testing.assert_allclose(m.b_[0], b_true, atol=0.02)


def test_single_component_fit_noise_free_recovers_system_exactly():
    rng = np.random.default_rng(4)
    A_true = np.array([[-1.0, 0.8, 0.0], [-0.4, -2.0, 0.3], [0.1, 0.0, -0.5]])
    b_true = np.array([0.5, -0.3, 2.0])
    X = rng.normal(size=(200, 3))
    m = GMRDS(n_components=1, reg_covar=1e-14, random_state=0).fit(X, X @ A_true.T + b_true)
    np.testing.assert_allclose(m.A_[0], A_true, atol=1e-9)
    np.testing.assert_allclose(m.b_[0], b_true, atol=1e-9)


def test_midpoint_weights_are_half_and_f_is_average(two_equal):
    x = np.array([[0.0, 2.0]])
    w = two_equal.weights(x)
    np.testing.assert_allclose(w, [[0.5, 0.5]], rtol=0, atol=1e-15)
    f = two_equal.predict(x)
    expected = 0.5 * (A1 @ x[0] + B1) + 0.5 * (A2 @ x[0] + B2)
    np.testing.assert_allclose(f[0], expected, rtol=1e-14, atol=1e-14)


def test_midplane_weights_are_half_everywhere_on_it(two_equal):
    x = np.stack([np.zeros(7), np.linspace(-50, 50, 7)], axis=1)
    np.testing.assert_allclose(two_equal.weights(x), 0.5, atol=1e-12)


def test_far_away_weights_pick_smallest_mahalanobis():
    # component 0 is narrow and close, component 1 is wide and (Euclidean) farther away
    means = np.array([[1.0, 0.0], [-1.0, 0.0]])
    covs = np.array([np.eye(2), 4.0 * np.eye(2)])
    m = hand_model([0.5, 0.5], means, covs, [A1, A2], [B1, B2])
    X = np.array([[1e6, 0.0], [0.0, -1e6], [-1e6, 1e6], [7e5, 7e5]])
    # the densities underflow: a naive ratio would be 0 / 0
    for k in range(2):
        assert np.all(multivariate_normal(means[k], covs[k]).pdf(X) == 0.0)
    w = m.weights(X)
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    maha = np.stack([np.einsum("ni,ij,nj->n", X - means[k], np.linalg.inv(covs[k]), X - means[k])
                     for k in range(2)], axis=1)
    best = np.argmin(maha, axis=1)
    np.testing.assert_array_equal(best, 1)
    np.testing.assert_allclose(w[np.arange(len(X)), best], 1.0, atol=1e-15)
    f = m.predict(X)
    assert np.all(np.isfinite(f))
    np.testing.assert_allclose(f, X @ A2.T + B2, rtol=1e-12)


def test_far_away_picks_nearer_of_equal_components(two_equal):
    w = two_equal.weights(np.array([[1e6, 3.0], [-1e6, 3.0]]))
    assert np.all(np.isfinite(w))
    np.testing.assert_allclose(w, [[0.0, 1.0], [1.0, 0.0]], atol=1e-15)


def test_weights_rows_sum_to_one():
    rng = np.random.default_rng(5)
    K, d = 4, 3
    M = rng.normal(size=(K, d, d))
    m = hand_model(rng.dirichlet(np.ones(K)), rng.normal(size=(K, d)),
                   M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(d), rng.normal(size=(K, d, d)),
                   rng.normal(size=(K, d)))
    for s in (1e-3, 1.0, 1e3, 1e6, 1e8):
        X = rng.normal(size=(9, d)) * s
        w = m.weights(X)
        assert w.shape == (9, K)
        assert np.all(np.isfinite(w)) and np.all(w >= 0)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
        assert np.all(np.isfinite(m.predict(X)))


def test_velocity_from_weights_matches_velocity():
    rng = np.random.default_rng(6)
    K, d = 3, 2
    lp = jnp.asarray(np.log(rng.dirichlet(np.ones(K))))
    mu = jnp.asarray(rng.normal(size=(K, d)))
    prec = jnp.asarray(precision_factors(np.stack([np.eye(d)] * K)))
    A = rng.normal(size=(K, d, d))
    b = rng.normal(size=(K, d))
    x = rng.normal(size=(8, d))
    w = np.asarray(_weights(jnp.asarray(x), lp, mu, prec))
    expected = np.einsum("nk,nki->ni", w, np.einsum("kij,nj->nki", A, x) + b[None])
    out = np.asarray(_velocity(jnp.asarray(x), lp, mu, prec, jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------


def test_simulate_shape_and_first_row(two_equal):
    x0 = np.array([[0.3, 1.0], [-2.0, 4.0], [5.0, 5.0]])
    X = two_equal.simulate(x0, dt=0.01, n_steps=7)
    assert X.shape == (3, 8, 2)
    np.testing.assert_array_equal(X[:, 0], x0)
    X1 = two_equal.simulate(x0[0], dt=0.01, n_steps=7)
    assert X1.shape == (1, 8, 2)
    np.testing.assert_allclose(X1[0], X[0], rtol=1e-14, atol=1e-14)
    X0 = two_equal.simulate(x0, dt=0.01, n_steps=0)
    assert X0.shape == (3, 1, 2)
    np.testing.assert_array_equal(X0[:, 0], x0)


def test_simulate_one_euler_step_is_x_plus_dt_f(two_equal):
    x0 = np.array([[0.3, 1.0], [-2.0, 4.0], [5.0, 5.0]])
    dt = 0.037
    X = two_equal.simulate(x0, dt=dt, n_steps=1, method="euler")
    np.testing.assert_allclose(X[:, 1], x0 + dt * two_equal.predict(x0), rtol=1e-15, atol=1e-15)


def test_simulate_euler_many_steps(two_equal):
    x = np.array([[0.3, 1.0], [-2.0, 4.0], [5.0, 5.0]])
    dt = 0.01
    X = two_equal.simulate(x, dt=dt, n_steps=7)
    for t in range(7):
        x = x + dt * two_equal.predict(x)
        np.testing.assert_allclose(X[:, t + 1], x, rtol=1e-13, atol=1e-13)


def test_simulate_rk4_one_step(two_equal):
    x0 = np.array([[0.3, 1.0], [-2.0, 4.0], [5.0, 5.0]])
    dt = 0.05
    f = two_equal.predict
    k1 = f(x0)
    k2 = f(x0 + 0.5 * dt * k1)
    k3 = f(x0 + 0.5 * dt * k2)
    k4 = f(x0 + dt * k3)
    X = two_equal.simulate(x0, dt=dt, n_steps=1, method="rk4")
    np.testing.assert_allclose(X[:, 1], x0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-13,
                               atol=1e-13)


def test_simulate_rk4_matches_linear_solution():
    from scipy.linalg import expm

    A = np.array([[-1.0, 2.0], [-2.0, -1.0]])
    xg = np.array([1.0, -1.0])
    m = hand_model([1.0], [[0.0, 0.0]], [np.eye(2)], [A], [-A @ xg], attractor=xg)
    x0 = np.array([[3.0, 2.0]])
    dt, n = 0.01, 100
    X = m.simulate(x0, dt=dt, n_steps=n, method="rk4")
    exact = xg + expm(A * dt * n) @ (x0[0] - xg)
    # RK4 global error ~ n (dt |lambda|)^5 / 120 ~ 5e-9 here
    np.testing.assert_allclose(X[0, -1], exact, rtol=0, atol=3e-8)
    Xe = m.simulate(x0, dt=dt, n_steps=n, method="euler")
    assert np.linalg.norm(Xe[0, -1] - exact) > 10 * np.linalg.norm(X[0, -1] - exact)


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "midpoint"}, "method"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -1.0}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"n_steps": -1}, "n_steps"),
])
def test_simulate_bad_arguments(two_equal, kwargs, match):
    with pytest.raises(ValueError, match=match):
        two_equal.simulate(np.zeros((1, 2)), **kwargs)


def test_predict_bad_points(two_equal):
    with pytest.raises(ValueError, match="shape"):
        two_equal.predict(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        two_equal.predict(np.array([[np.nan, 0.0]]))


def test_unfitted_model_raises():
    with pytest.raises(RuntimeError, match="not fitted"):
        GMRDS().check_stability()


# --------------------------------------------------------------------------
# GMRDS fitted by EM
# --------------------------------------------------------------------------


def test_gmrds_attributes_consistent_with_joint_gmm(gmr_lasa):
    m = gmr_lasa
    d = m.n_dims_
    assert m.n_components_ == 5 and d == 2
    np.testing.assert_allclose(m.priors_.sum(), 1.0, atol=1e-12)
    np.testing.assert_array_equal(m.means_x_, m.means_[:, :d])
    np.testing.assert_array_equal(m.covariances_x_, m.covariances_[:, :d, :d])
    for k in range(m.n_components_):
        S = m.covariances_[k]
        A = S[d:, :d] @ np.linalg.inv(S[:d, :d])
        np.testing.assert_allclose(m.A_[k], A, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(m.b_[k], m.means_[k, d:] - A @ m.means_[k, :d], rtol=1e-9,
                                   atol=1e-7)
        np.testing.assert_allclose(S, S.T, atol=1e-10)
        assert np.all(np.linalg.eigvalsh(S) > 0)


def test_gmrds_predict_matches_numpy_gmr(gmr_lasa, lasa_demos):
    m = gmr_lasa
    X, _ = lasa_demos.stacked()
    rng = np.random.default_rng(7)
    Xq = np.concatenate([X, X[:50] + rng.normal(size=(50, 2)) * 20])
    w_ref, f_ref = numpy_gmr(Xq, m.priors_, m.means_, m.covariances_)
    np.testing.assert_allclose(m.weights(Xq), w_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.predict(Xq), f_ref, rtol=1e-8, atol=1e-8 * np.abs(f_ref).max())


def test_gmrds_fits_demonstrations_velocity(gmr_lasa, lasa_demos):
    from dspolicy.evaluate.metrics import rmse

    X, Xdot = lasa_demos.stacked()
    speed = np.mean(np.linalg.norm(Xdot, axis=1))
    assert rmse(gmr_lasa.predict(X), Xdot) < 0.25 * speed
