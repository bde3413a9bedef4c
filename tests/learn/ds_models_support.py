"""Random fitted models for the runtime and export tests (not a test file).

Every kind the field has: a ``StableDS`` (tied biases), one with the speed law of docs/method.md,
section 3.10 (``K_s = K``), an improved policy with local components (section 3.11; ``K_s < K``,
the gates open), and a ``GMRDS`` with free biases.
"""

from __future__ import annotations

import numpy as np

from dspolicy.improve import DSPolicy
from dspolicy.learn import GMRDS, StableDS

KINDS = ("stable", "speed", "local", "gmr")


def spd(rng, K, d, scale=0.3, jitter=0.05):
    L = scale * rng.normal(size=(K, d, d))
    return L @ np.swapaxes(L, 1, 2) + jitter * np.eye(d)


def stable_matrices(rng, K, d):
    """``A_k = -(B B^T + I/2) + (N - N^T)``: ``A_k + A_k^T <= -I``, (41) with a wide margin."""
    B, N = rng.normal(size=(2, K, d, d))
    return -(B @ np.swapaxes(B, 1, 2)) - 0.5 * np.eye(d) + 0.5 * (N - np.swapaxes(N, 1, 2))


def random_model(kind, seed=0, K=10, d=3):
    """A model of ``kind`` (one of :data:`KINDS`) with K components (K + 2 for ``local``) in d dimensions."""
    rng = np.random.default_rng(seed)
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, d))
    covs = spd(rng, K, d)
    goal = rng.normal(size=d)
    if kind == "gmr":
        return GMRDS.from_arrays(priors, means, covs, rng.normal(size=(K, d, d)), goal, b=rng.normal(size=(K, d)))
    A = stable_matrices(rng, K, d)
    if kind == "stable":
        return StableDS.from_arrays(priors, means, covs, A, goal)
    if kind == "speed":
        return StableDS.from_arrays(priors, means, covs, A, goal, speed_A=stable_matrices(rng, K, d))
    if kind != "local":
        raise ValueError(kind)
    model = StableDS.from_arrays(priors, means, covs, A, goal)
    centres = means[:2] + 0.3 * rng.normal(size=(2, d))
    pol = DSPolicy.from_model(model, mode="chart", speed="imitated", local_means=centres,
                              local_covariances=np.stack([0.2 * np.eye(d)] * 2), local_scale=0.1)
    theta = pol.theta0 + 0.05 * rng.normal(size=pol.theta0.shape)
    theta[pol.n_A: pol.n_motion] = [0.1, 0.3]  # both gates open
    return pol.with_theta(theta)


def sample_points(model, seed=0, n=200):
    """Points near the data, far from it (where every density underflows) and next to the goal, (n + 60, d)."""
    rng = np.random.default_rng(seed + 1000)
    d = model.n_dims_
    near = model.means_x_[rng.integers(model.n_components_, size=n)] + 0.5 * rng.normal(size=(n, d))
    far = 1e3 * rng.normal(size=(50, d))
    goal = model.attractor_ + 1e-9 * rng.normal(size=(10, d))
    return np.vstack([near, far, goal])


def term_scale(model, X):
    """``max_k ||A_k|| |x| + max_k |b_k|`` per point (n,): the size of the terms the field sums, for tolerances."""
    return (np.linalg.norm(model.A_, ord=2, axis=(1, 2)).max() * np.linalg.norm(X, axis=1)
            + np.linalg.norm(model.b_, axis=1).max())
