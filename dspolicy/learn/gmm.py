"""Gaussian mixture models fitted by expectation-maximisation (EM).

This is the density model of the paper's equation (2): a mixture of ``K``
Gaussians over a ``D``-dimensional vector.  The dynamical systems use it over
the joint vector ``[x; xdot]`` (``D = 2 d``).

Everything here is plain NumPy: EM is cheap at the sizes of demonstration
data (a few thousand samples, ``D <= 6``) and needs no gradients.

Notation
--------
``priors`` (K,), ``means`` (K, D), ``covariances`` (K, D, D).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

logger = logging.getLogger(__name__)

LOG_2PI = float(np.log(2.0 * np.pi))


def mvn_logpdf(X, mean, covariance):
    """Log-density of a multivariate normal distribution.

    Parameters
    ----------
    X : array, shape (n, D)
    mean : array, shape (D,)
    covariance : array, shape (D, D), symmetric positive definite

    Returns
    -------
    logp : array, shape (n,)
    """
    X = np.atleast_2d(X)
    L = np.linalg.cholesky(covariance)
    Y = np.linalg.solve(L, (X - mean).T)  # (D, n)
    D = X.shape[1]
    return -0.5 * np.sum(Y * Y, axis=0) - np.sum(np.log(np.diag(L))) - 0.5 * D * LOG_2PI


def _workspace(work, n, K, D):
    """``work`` (an array of at least n K D floats) as the scratch array (n K D,), or a new one if None.

    EM's iterations reuse two: a new (n, K, D) array in every step cost more than the arithmetic on it
    (docs/benchmarks.md, "Long demonstrations"), and the values are the same bit for bit.
    """
    if work is None:
        return np.empty(n * K * D)
    if work.dtype != np.float64 or work.size < n * K * D or not work.flags.c_contiguous:
        raise ValueError(f"work must be a C-contiguous float64 array of at least {n * K * D} values")
    return work.reshape(-1)[: n * K * D]


def component_log_densities(X, priors, means, covariances, work=None):
    """``log pi_k + log N(x_n; mu_k, Sigma_k)`` for every sample and component.

    Parameters
    ----------
    X : array, shape (n, D)
    priors : array, shape (K,)
    means : array, shape (K, D)
    covariances : array, shape (K, D, D)
    work : array of float64, at least n K D values, optional
        Scratch memory, overwritten (EM passes the same one in every iteration); None allocates one.

    Returns
    -------
    logp : array, shape (n, K)
    """
    X = np.atleast_2d(X)
    n, D = X.shape
    K = means.shape[0]
    L = np.linalg.cholesky(covariances)  # (K, D, D)
    P = np.linalg.inv(L)  # lower-triangular precision factors: Sigma_k^-1 = P_k^T P_k
    # P_k (x_n - mu_k) for all n and k as one matrix product, (n, K, D); the (K, n, D) triangular
    # solve it replaces was 4x slower at K = 40 (docs/benchmarks.md, "Long demonstrations")
    Y = np.matmul(X, P.reshape(K * D, D).T, out=_workspace(work, n, K, D).reshape(n, K * D)).reshape(n, K, D)
    Y -= np.einsum("kij,kj->ki", P, means)[None]
    log_det = np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
    with np.errstate(divide="ignore"):
        log_priors = np.log(priors)
    return log_priors[None, :] - 0.5 * np.einsum("nkd,nkd->nk", Y, Y) - log_det[None, :] - 0.5 * D * LOG_2PI


def _logsumexp_rows(a):
    """``log sum_k exp(a_nk)`` (n, K) -> (n,), shifted by the row's largest finite entry (rows of -inf give -inf).

    scipy's logsumexp, without its generality, at half the cost on the (n, K) arrays of EM.
    """
    m = np.max(a, axis=1, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return (m + np.log(np.sum(np.exp(a - m), axis=1, keepdims=True)))[:, 0]


def n_parameters(n_components, n_features):
    """Free parameters of a full-covariance GMM (for BIC)."""
    K, D = n_components, n_features
    return (K - 1) + K * D + K * D * (D + 1) // 2


@dataclass
class GMM:
    """A Gaussian mixture fitted by EM.

    Follows the scikit-learn convention: ``__init__`` stores the settings,
    :meth:`fit` returns ``self``, and learned attributes end in ``_``.

    Parameters
    ----------
    n_components : int
        Number of Gaussians ``K``.
    max_iter : int
        Maximum EM iterations per initialisation.
    tol : float
        Stop when the mean log-likelihood improves by less than this.
    reg_covar : float
        Added to the diagonal of every covariance (in the data's units
        squared) so that components cannot collapse.
    n_init : int
        Number of k-means++ initialisations; the best likelihood wins.
    random_state : int or None
        Seed of the initialisation.

    Attributes
    ----------
    priors_ : array, shape (K,)
    means_ : array, shape (K, D)
    covariances_ : array, shape (K, D, D)
    log_likelihood_ : float
        Mean log-likelihood per sample of the training data.
    n_iter_ : int
    """

    n_components: int = 3
    max_iter: int = 200
    tol: float = 1e-5
    reg_covar: float = 1e-6
    n_init: int = 1
    random_state: int | None = None

    @classmethod
    def from_params(cls, priors, means, covariances):
        """A mixture with the given parameters, as if fitted (for densities and responsibilities).

        Parameters
        ----------
        priors : array (K,)
        means : array (K, D)
        covariances : array (K, D, D), symmetric positive definite
        """
        gmm = cls(n_components=int(np.shape(priors)[0]))
        gmm.priors_ = np.array(priors, float)
        gmm.means_ = np.array(means, float)
        gmm.covariances_ = np.array(covariances, float)
        return gmm

    def fit(self, X):
        """Fit the mixture to samples ``X`` of shape (n, D). Returns ``self``."""
        X = np.asarray(X, dtype=float)
        if X.ndim != 2:
            raise ValueError(f"X must have shape (n, D), got {X.shape}")
        n = X.shape[0]
        if self.n_components < 1:
            raise ValueError(f"n_components must be >= 1, got {self.n_components}")
        if self.n_components > n:
            raise ValueError(
                f"more components ({self.n_components}) than samples ({n})"
            )
        rng = np.random.default_rng(self.random_state)
        best = None
        for _ in range(max(1, self.n_init)):
            resp = _kmeans_pp_responsibilities(X, self.n_components, rng)
            result = self._em(X, resp)
            if best is None or result[3] > best[3]:
                best = result
        self.priors_, self.means_, self.covariances_, self.log_likelihood_, self.n_iter_ = best
        return self

    def _em(self, X, resp):
        ll_old = -np.inf
        ll = -np.inf
        it = 0
        n, D = X.shape
        work = np.empty((2, n * resp.shape[1] * D))  # the two scratch arrays that every iteration reuses
        for it in range(1, self.max_iter + 1):
            priors, means, covs = _m_step(X, resp, self.reg_covar, work)
            logp = component_log_densities(X, priors, means, covs, work[0])
            log_norm = _logsumexp_rows(logp)
            ll = float(np.mean(log_norm))
            resp = np.exp(np.subtract(logp, log_norm[:, None], out=logp), out=logp)
            if abs(ll - ll_old) < self.tol:
                break
            ll_old = ll
        priors, means, covs = _m_step(X, resp, self.reg_covar, work)
        ll = float(np.mean(_logsumexp_rows(component_log_densities(X, priors, means, covs, work[0]))))
        return priors, means, covs, ll, it

    def score_samples(self, X):
        """Log-density of each sample, shape (n,)."""
        return logsumexp(
            component_log_densities(np.asarray(X, float), self.priors_, self.means_, self.covariances_),
            axis=1,
        )

    def predict_proba(self, X):
        """Responsibilities ``p(k | x_n)``, shape (n, K)."""
        logp = component_log_densities(np.asarray(X, float), self.priors_, self.means_, self.covariances_)
        return np.exp(logp - logsumexp(logp, axis=1, keepdims=True))

    def bic(self, X):
        """Bayesian information criterion ``-2 log L + p ln n`` (lower is better)."""
        X = np.asarray(X, float)
        n, D = X.shape
        return float(-2.0 * np.sum(self.score_samples(X)) + n_parameters(self.n_components, D) * np.log(n))


def _m_step(X, resp, reg_covar, work=None):
    """Priors, means and covariances of the responsibilities ``resp`` (n, K); ``work``: None, or scratch
    memory of 2 n K D floats (two rows, as EM's), overwritten."""
    n, D = X.shape
    K = resp.shape[1]
    nk = resp.sum(axis=0) + 10.0 * np.finfo(float).eps
    priors = nk / n
    means = (resp.T @ X) / nk[:, None]
    w0, w1 = (None, None) if work is None else (work[0], work[1])
    diff = np.subtract(X[None, :, :], means[:, None, :], out=_workspace(w0, n, K, D).reshape(K, n, D))
    weighted = np.multiply(diff, resp.T[:, :, None], out=_workspace(w1, n, K, D).reshape(K, n, D))
    covs = np.swapaxes(weighted, 1, 2) @ diff / nk[:, None, None]
    covs += reg_covar * np.eye(D)
    return priors, means, covs


def _kmeans_pp_responsibilities(X, K, rng, n_iter=20):
    """Hard responsibilities from k-means with k-means++ seeding."""
    n = X.shape[0]
    centers = [X[rng.integers(n)]]
    d2 = np.sum((X - centers[0]) ** 2, axis=1)
    for _ in range(1, K):
        total = d2.sum()
        idx = rng.integers(n) if total <= 0 else rng.choice(n, p=d2 / total)
        centers.append(X[idx])
        d2 = np.minimum(d2, np.sum((X - X[idx]) ** 2, axis=1))
    centers = np.array(centers)
    labels = np.zeros(n, dtype=int)
    for _ in range(n_iter):
        dist = ((X[:, None, :] - centers[None]) ** 2).sum(-1)
        labels = np.argmin(dist, axis=1)
        for k in range(K):
            members = X[labels == k]
            if len(members):
                centers[k] = members.mean(axis=0)
    resp = np.zeros((n, K))
    resp[np.arange(n), labels] = 1.0
    # Empty clusters get one nearest sample, so every component starts with mass.
    for k in range(K):
        if resp[:, k].sum() == 0:
            i = int(np.argmin(((X - centers[k]) ** 2).sum(-1)))
            resp[i] = 0.0
            resp[i, k] = 1.0
    return resp


def select_n_components_bic(X, max_components, random_state=None, n_init=1, reg_covar=1e-6):
    """Choose ``K`` in ``1..max_components`` by the BIC of an EM fit.

    Returns
    -------
    K : int
    bics : list of float, one per candidate K
    """
    X = np.asarray(X, float)
    max_components = int(min(max_components, X.shape[0]))
    bics = []
    for K in range(1, max_components + 1):
        gmm = GMM(n_components=K, n_init=n_init, reg_covar=reg_covar, random_state=random_state).fit(X)
        bics.append(gmm.bic(X))
    K = int(np.argmin(bics)) + 1
    logger.debug("BIC over K=1..%d: %s -> K=%d", max_components, np.round(bics, 1), K)
    return K, bics
