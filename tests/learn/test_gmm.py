"""dspolicy.learn.gmm: Gaussian densities, EM against scikit-learn, BIC (docs/method.md, section 2.1)."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from sklearn.mixture import GaussianMixture

from dspolicy.learn import gmm as gmm_module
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


def reference_m_step(X, resp, reg_covar):
    """The M-step of section 2.1, written out: priors, weighted means and covariances (+ reg I)."""
    n, D = X.shape
    nk = resp.sum(axis=0) + 10.0 * np.finfo(float).eps
    means = np.stack([resp[:, k] @ X / nk[k] for k in range(resp.shape[1])])
    covs = np.stack([(resp[:, k, None] * (X - means[k])).T @ (X - means[k]) / nk[k] + reg_covar * np.eye(D)
                     for k in range(resp.shape[1])])
    return nk / n, means, covs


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
    # one point (1-D input), so far away that the density underflows to 0 while its log is finite
    mean = np.zeros(2)
    cov = np.diag([1.0, 4.0])
    x = np.array([1e6, -1e6])
    out = mvn_logpdf(x, mean, cov)
    expected = -0.5 * (1e12 / 1.0 + 1e12 / 4.0) - 0.5 * np.log(4.0) - np.log(2 * np.pi)
    assert out.shape == (1,)
    np.testing.assert_allclose(out, [expected], rtol=1e-14)
    assert multivariate_normal(mean, cov).pdf(x) == 0.0


def test_component_log_densities_closed_form_1d():
    priors = np.array([0.2, 0.5, 0.3])
    mu = np.array([-1.0, 0.5, 4.0])
    var = np.array([0.25, 1.0, 9.0])
    x = np.linspace(-5, 10, 31)
    out = component_log_densities(x[:, None], priors, mu[:, None], var[:, None, None])
    expected = (np.log(priors)[None] - 0.5 * (x[:, None] - mu[None]) ** 2 / var[None]
                - 0.5 * np.log(2 * np.pi * var)[None])
    np.testing.assert_allclose(out, expected, rtol=1e-13, atol=1e-13, strict=True)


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
    np.testing.assert_allclose(out[:, 1], -0.5 * np.log(2 * np.pi), rtol=1e-15)


def test_from_params_scores_like_the_mixture_density():
    rng = np.random.default_rng(8)
    K, D = 3, 2
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, D)) * 3
    covs = np.stack([random_spd(rng, D) for _ in range(K)])
    g = GMM.from_params(priors, means, covs)
    assert g.n_components == K
    X = rng.normal(size=(15, D)) * 4
    dens = sum(priors[k] * multivariate_normal(means[k], covs[k]).pdf(X) for k in range(K))
    np.testing.assert_allclose(g.score_samples(X), np.log(dens), rtol=1e-12)
    resp = np.stack([priors[k] * multivariate_normal(means[k], covs[k]).pdf(X) for k in range(K)], axis=1)
    np.testing.assert_allclose(g.predict_proba(X), resp / dens[:, None], rtol=1e-10, atol=1e-14)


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


def test_predict_proba_matches_sklearn_near_and_far(em_pair, blobs):
    # the same parameters in both implementations; far from the data every density underflows,
    # and both normalise in log space
    _, sk = em_pair
    g = GMM.from_params(sk.weights_, sk.means_, sk.covariances_)
    far = np.array([[1e6, -1e6], [0.0, 0.0], [-3e5, 7.0]])
    for X in (blobs, far):
        np.testing.assert_allclose(g.predict_proba(X), sk.predict_proba(X), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(g.predict_proba(X).sum(axis=1), 1.0, atol=1e-12)


def test_converged_em_is_a_fixed_point_of_the_m_step(blobs):
    g = GMM(n_components=3, max_iter=500, tol=1e-13, reg_covar=1e-3, random_state=1)
    assert g.fit(blobs) is g
    assert g.n_iter_ < 500  # stopped by tol, not by max_iter
    priors, means, covs = reference_m_step(blobs, g.predict_proba(blobs), 1e-3)
    np.testing.assert_allclose(g.priors_, priors, rtol=0, atol=1e-9)
    np.testing.assert_allclose(g.means_, means, rtol=0, atol=1e-7)
    np.testing.assert_allclose(g.covariances_, covs, rtol=0, atol=1e-7)


def test_tol_zero_runs_max_iter(blobs):
    g = GMM(n_components=2, max_iter=20, tol=0.0, random_state=1).fit(blobs)
    assert g.n_iter_ == 20


def test_em_is_deterministic_given_seed(blobs):
    a = GMM(n_components=3, max_iter=30, random_state=7).fit(blobs)
    b = GMM(n_components=3, max_iter=30, random_state=7).fit(blobs)
    np.testing.assert_array_equal(a.means_, b.means_)
    np.testing.assert_array_equal(a.covariances_, b.covariances_)


def test_em_log_likelihood_does_not_decrease(blobs):
    lls = [GMM(n_components=3, max_iter=it, tol=0.0, random_state=3).fit(blobs).log_likelihood_
           for it in (1, 2, 4, 8, 16)]
    assert np.all(np.diff(lls) >= -1e-10), lls


def test_n_init_keeps_the_best_of_its_starts():
    # the starts draw their k-means++ seeds from one generator, in turn; replayed here by hand
    X = three_blobs(n_per=40, seed=5)
    rng = np.random.default_rng(1)
    runs = [GMM(n_components=4, max_iter=50)._em(X, gmm_module._kmeans_pp_responsibilities(X, 4, rng))
            for _ in range(4)]
    lls = [r[3] for r in runs]
    assert np.ptp(lls) > 1e-2  # the starts differ, so the choice matters (here the 3rd is best)
    best = GMM(n_components=4, max_iter=50, n_init=4, random_state=1).fit(X)
    assert best.log_likelihood_ == max(lls)
    np.testing.assert_array_equal(best.means_, runs[int(np.argmax(lls))][1])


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
    g = GMM.from_params(sk.weights_, sk.means_, sk.covariances_)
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


def test_bic_closed_form_one_component(blobs):
    # K = 1: EM is the (regularised) sample mean and covariance, in one step
    g = GMM(n_components=1, reg_covar=1e-6).fit(blobs)
    n, D = blobs.shape
    cov = np.cov(blobs.T, bias=True) + 1e-6 * np.eye(D)
    ll = multivariate_normal(blobs.mean(axis=0), cov).logpdf(blobs).sum()
    np.testing.assert_allclose(g.bic(blobs), -2 * ll + (D + D * (D + 1) // 2) * np.log(n), rtol=1e-10)


def test_select_n_components_bic_picks_three(blobs):
    K, bics = select_n_components_bic(blobs, max_components=5, random_state=0)
    assert K == 3
    # each entry is the BIC of the EM fit with that K (same seed and settings)
    expected = [GMM(n_components=k, random_state=0).fit(blobs).bic(blobs) for k in range(1, 6)]
    np.testing.assert_allclose(bics, expected, rtol=1e-12)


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


def test_row_logsumexp_matches_scipy_with_zero_priors():
    """EM's row log-sum-exp against scipy's, on large, small and -inf (zero-prior) entries."""
    from scipy.special import logsumexp

    rng = np.random.default_rng(0)
    a = rng.normal(scale=300.0, size=(200, 6))
    a[:, 2] = -np.inf  # a component with prior 0
    a[5, :5] = -np.inf  # a row with one finite entry
    np.testing.assert_allclose(gmm_module._logsumexp_rows(a), logsumexp(a, axis=1), rtol=1e-14, atol=1e-12)


def _em_before_scratch_arrays(X, resp, reg, n_iter):
    """EM as it was written before the scratch arrays (9121f34): new arrays in every step; the oracle."""
    def m_step(resp):
        n, D = X.shape
        nk = resp.sum(axis=0) + 10.0 * np.finfo(float).eps
        means = (resp.T @ X) / nk[:, None]
        diff = X[None, :, :] - means[:, None, :]
        covs = np.swapaxes(diff * resp.T[:, :, None], 1, 2) @ diff / nk[:, None, None] + reg * np.eye(D)
        return nk / n, means, covs

    def log_densities(priors, means, covs):
        n, D = X.shape
        K = means.shape[0]
        L = np.linalg.cholesky(covs)
        P = np.linalg.inv(L)
        Y = (X @ P.reshape(K * D, D).T).reshape(n, K, D) - np.einsum("kij,kj->ki", P, means)[None]
        log_det = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        return np.log(priors)[None, :] - 0.5 * np.einsum("nkd,nkd->nk", Y, Y) - log_det[None, :] - 0.5 * D * np.log(2 * np.pi)

    for _ in range(n_iter):
        logp = log_densities(*m_step(resp))
        resp = np.exp(logp - gmm_module._logsumexp_rows(logp)[:, None])
    return m_step(resp)


def test_em_scratch_memory_changes_no_bit(blobs):
    """EM reuses two scratch arrays in every iteration (docs/benchmarks.md, "Long demonstrations"): the
    result equals, bit for bit, EM as it was written before them, with new arrays in every step."""
    rng = np.random.default_rng(4)
    X = np.hstack([blobs, rng.normal(size=(blobs.shape[0], 2))])  # D = 4, as the fit's [z; zdot]
    g = GMM(n_components=7, max_iter=25, tol=0.0, reg_covar=1e-4, random_state=2).fit(X)
    resp = gmm_module._kmeans_pp_responsibilities(X, 7, np.random.default_rng(2))
    priors, means, covs = _em_before_scratch_arrays(X, resp, 1e-4, 25)
    for got, want in ((g.priors_, priors), (g.means_, means), (g.covariances_, covs)):
        np.testing.assert_array_equal(got, want)
    work = np.full((2, X.shape[0] * 7 * 4 + 3), np.nan)  # larger than needed, and dirty
    np.testing.assert_array_equal(component_log_densities(X, priors, means, covs, work[0]),
                                  component_log_densities(X, priors, means, covs))


@pytest.mark.parametrize("work", [np.empty(10), np.empty(1000, dtype=np.float32), np.empty((40, 50))[:, ::2]])
def test_scratch_memory_too_small_or_wrong_is_refused(work):
    X = np.zeros((50, 2))
    with pytest.raises(ValueError, match="work must be a C-contiguous float64 array of at least 500"):
        component_log_densities(X, np.full(5, 0.2), np.zeros((5, 2)), np.tile(np.eye(2), (5, 1, 1)), work)
