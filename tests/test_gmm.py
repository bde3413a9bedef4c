"""Tests of dspolicy.gmm: Gaussian densities, EM against scikit-learn, BIC."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from sklearn.mixture import GaussianMixture

from dspolicy.learn.gmm import (
    GMM,
    component_log_densities,
    mvn_logpdf,
    n_parameters,
    select_n_components_bic,
)


def random_spd(rng, D, cond=10.0):
    """A random symmetric positive definite D x D matrix with condition number <= cond."""
    Q, _ = np.linalg.qr(rng.normal(size=(D, D)))
    w = np.exp(rng.uniform(0.0, np.log(cond), size=D))
    return (Q * w) @ Q.T


def three_blobs(n_per=200, seed=0, D=2):
    """Three well-separated Gaussian blobs with different shapes and sizes."""
    rng = np.random.default_rng(seed)
    centers = np.array([[-10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [10.0, -5.0, 0.0]])[:, :D]
    sizes = [n_per, int(1.5 * n_per), int(0.7 * n_per)]
    X = []
    for c, m in zip(centers, sizes):
        C = random_spd(rng, D, cond=4.0)
        X.append(rng.multivariate_normal(c, C, size=m))
    return np.concatenate(X)


# --------------------------------------------------------------------------
# densities
# --------------------------------------------------------------------------


@pytest.mark.parametrize("D", [1, 2, 3, 5])
def test_mvn_logpdf_matches_scipy(D):
    rng = np.random.default_rng(D)
    mean = rng.normal(size=D) * 3
    cov = random_spd(rng, D, cond=100.0)
    X = mean + rng.normal(size=(50, D)) * 4
    expected = multivariate_normal(mean, cov).logpdf(X).reshape(-1)
    np.testing.assert_allclose(mvn_logpdf(X, mean, cov), expected, rtol=1e-12, atol=1e-12)


def test_mvn_logpdf_single_point_and_far_away():
    mean = np.zeros(2)
    cov = np.diag([1.0, 4.0])
    x = np.array([1e6, -1e6])
    out = mvn_logpdf(x, mean, cov)
    assert out.shape == (1,)
    np.testing.assert_allclose(out, multivariate_normal(mean, cov).logpdf(x), rtol=1e-12)
    assert np.isfinite(out).all()  # the density underflows, its log does not


def test_component_log_densities_closed_form_1d():
    priors = np.array([0.2, 0.5, 0.3])
    mu = np.array([-1.0, 0.5, 4.0])
    var = np.array([0.25, 1.0, 9.0])
    x = np.linspace(-5, 10, 31)
    out = component_log_densities(x[:, None], priors, mu[:, None], var[:, None, None])
    expected = (np.log(priors)[None] - 0.5 * (x[:, None] - mu[None]) ** 2 / var[None]
                - 0.5 * np.log(2 * np.pi * var)[None])
    assert out.shape == (31, 3)
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-13)


def test_component_log_densities_matches_scipy_multivariate():
    rng = np.random.default_rng(3)
    K, D = 4, 3
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, D))
    covs = np.stack([random_spd(rng, D) for _ in range(K)])
    X = rng.normal(size=(20, D)) * 2
    out = component_log_densities(X, priors, means, covs)
    for k in range(K):
        np.testing.assert_allclose(
            out[:, k], np.log(priors[k]) + multivariate_normal(means[k], covs[k]).logpdf(X),
            rtol=1e-12, atol=1e-12)


def test_component_log_densities_zero_prior_is_minus_inf():
    out = component_log_densities(np.zeros((2, 1)), np.array([0.0, 1.0]), np.zeros((2, 1)),
                                  np.ones((2, 1, 1)))
    assert np.all(out[:, 0] == -np.inf)
    assert np.all(np.isfinite(out[:, 1]))


# --------------------------------------------------------------------------
# EM against scikit-learn
# --------------------------------------------------------------------------


def _sorted(means, covs, priors):
    order = np.lexsort(means.T[::-1])
    return means[order], covs[order], priors[order]


@pytest.fixture(scope="module")
def blobs():
    return three_blobs()


@pytest.fixture(scope="module")
def em_pair(blobs):
    reg = 1e-6
    ours = GMM(n_components=3, max_iter=500, tol=1e-12, reg_covar=reg, random_state=0).fit(blobs)
    sk = GaussianMixture(n_components=3, covariance_type="full", reg_covar=reg, tol=1e-12,
                         max_iter=500, random_state=0).fit(blobs)
    assert sk.converged_
    return ours, sk


def test_em_matches_sklearn_parameters(em_pair):
    ours, sk = em_pair
    m1, c1, p1 = _sorted(ours.means_, ours.covariances_, ours.priors_)
    m2, c2, p2 = _sorted(sk.means_, sk.covariances_, sk.weights_)
    np.testing.assert_allclose(m1, m2, rtol=0, atol=1e-8)
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-8)
    np.testing.assert_allclose(p1, p2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ours.priors_.sum(), 1.0, atol=1e-12)


def test_em_matches_sklearn_log_likelihood(em_pair, blobs):
    ours, sk = em_pair
    np.testing.assert_allclose(ours.log_likelihood_, sk.score(blobs), rtol=1e-10)
    np.testing.assert_allclose(ours.score_samples(blobs), sk.score_samples(blobs), rtol=1e-8,
                               atol=1e-8)
    np.testing.assert_allclose(ours.log_likelihood_, np.mean(ours.score_samples(blobs)),
                               rtol=1e-12)


def test_em_recovers_blob_structure(em_pair, blobs):
    ours, _ = em_pair
    m, _, p = _sorted(ours.means_, ours.covariances_, ours.priors_)
    np.testing.assert_allclose(m, [[-10, 0], [0, 10], [10, -5]], atol=0.5)
    np.testing.assert_allclose(p, np.array([200, 300, 140]) / 640, atol=1e-9)
    # hard assignments are one blob each
    labels = np.argmax(ours.predict_proba(blobs), axis=1)
    assert len(set(labels[:200])) == len(set(labels[200:500])) == len(set(labels[500:])) == 1
    assert len(set(labels)) == 3


def test_predict_proba_rows_sum_to_one(em_pair, blobs):
    ours, sk = em_pair
    far = np.array([[1e6, -1e6], [0.0, 0.0], [-3e5, 7.0]])
    for X in (blobs, far):
        R = ours.predict_proba(X)
        assert R.shape == (X.shape[0], 3)
        assert np.all(np.isfinite(R)) and np.all(R >= 0)
        np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-12)


def test_fit_returns_self_and_sets_attributes(blobs):
    g = GMM(n_components=2, max_iter=20, random_state=1)
    assert g.fit(blobs) is g
    assert g.means_.shape == (2, 2)
    assert g.covariances_.shape == (2, 2, 2)
    assert g.priors_.shape == (2,)
    assert 1 <= g.n_iter_ <= 20
    np.testing.assert_allclose(g.covariances_, np.swapaxes(g.covariances_, 1, 2))
    assert np.all(np.linalg.eigvalsh(g.covariances_) > 0)


def test_em_is_deterministic_given_seed(blobs):
    a = GMM(n_components=3, max_iter=30, random_state=7).fit(blobs)
    b = GMM(n_components=3, max_iter=30, random_state=7).fit(blobs)
    np.testing.assert_array_equal(a.means_, b.means_)
    np.testing.assert_array_equal(a.covariances_, b.covariances_)


def test_em_log_likelihood_does_not_decrease(blobs):
    lls = [GMM(n_components=3, max_iter=it, tol=0.0, random_state=3).fit(blobs).log_likelihood_
           for it in (1, 2, 4, 8, 16)]
    assert np.all(np.diff(lls) >= -1e-10), lls


# --------------------------------------------------------------------------
# BIC
# --------------------------------------------------------------------------


def test_n_parameters_matches_sklearn(em_pair):
    _, sk = em_pair
    assert n_parameters(3, 2) == sk._n_parameters()
    assert n_parameters(1, 1) == 2
    assert n_parameters(2, 3) == 1 + 6 + 12


def test_bic_equals_sklearn_for_same_parameters(em_pair, blobs):
    _, sk = em_pair
    g = GMM(n_components=3)
    g.priors_, g.means_, g.covariances_ = sk.weights_, sk.means_, sk.covariances_
    np.testing.assert_allclose(g.bic(blobs), sk.bic(blobs), rtol=1e-12)
    n = blobs.shape[0]
    np.testing.assert_allclose(
        g.bic(blobs), -2 * n * sk.score(blobs) + sk._n_parameters() * np.log(n), rtol=1e-12)


def test_bic_of_fitted_models_matches_sklearn(blobs):
    for K in (1, 2):
        ours = GMM(n_components=K, max_iter=500, tol=1e-12, random_state=0).fit(blobs)
        sk = GaussianMixture(n_components=K, reg_covar=1e-6, tol=1e-12, max_iter=500,
                             random_state=0).fit(blobs)
        np.testing.assert_allclose(ours.bic(blobs), sk.bic(blobs), rtol=1e-6)


def test_select_n_components_bic_picks_three(blobs):
    K, bics = select_n_components_bic(blobs, max_components=5, random_state=0)
    assert K == 3
    assert len(bics) == 5
    assert int(np.argmin(bics)) == 2
    assert all(np.isfinite(bics))


def test_select_n_components_bic_picks_three_in_3d():
    X = three_blobs(n_per=150, seed=4, D=3)
    K, _ = select_n_components_bic(X, max_components=4, random_state=0)
    assert K == 3


def test_select_n_components_bic_caps_at_n_samples():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    _, bics = select_n_components_bic(X, max_components=10, random_state=0)
    assert len(bics) == 3


# --------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------


def test_more_components_than_samples_raises():
    X = np.random.default_rng(0).normal(size=(4, 2))
    with pytest.raises(ValueError, match="more components"):
        GMM(n_components=5).fit(X)


def test_zero_components_raises():
    with pytest.raises(ValueError, match="n_components"):
        GMM(n_components=0).fit(np.zeros((5, 2)))


def test_bad_rank_raises():
    with pytest.raises(ValueError, match="shape"):
        GMM(n_components=1).fit(np.zeros(5))
