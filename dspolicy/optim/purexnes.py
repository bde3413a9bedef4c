"""A short, readable xNES (in the spirit of pycma's ``purecma.py``).

This is the plain Algorithm 1 (with the corrections of docs/method.md, section 3.5), used by the
tests as a reference for :class:`dspolicy.optim.XNES`: with the same seed it
draws the same normal deviates in the same order, so the two trajectories
agree to round-off.  It has no repairs, no state files and no stop criteria
except the budget.
"""

import math

import numpy as np


def xnes_minimize(f, x0, sigma0, max_evals, seed=None):
    """Minimise ``f`` with plain xNES.

    Parameters
    ----------
    f : callable
        ``f(x) -> float`` for ``x`` of shape (m,); ``NaN`` counts as ``+inf``.
    x0 : array_like of shape (m,)
        Initial mean.
    sigma0 : float
        Initial step size.
    max_evals : int
        Evaluation budget (whole generations only).
    seed : int, optional
        Seed of ``np.random.default_rng``.

    Returns
    -------
    dict
        ``xbest, fbest, mean, sigma, B, evals`` and ``means``, the mean after
        every generation, shape (iterations, m).
    """
    rng = np.random.default_rng(seed)
    mu = np.array(x0, dtype=float)
    m = mu.size
    sigma, B, eye = float(sigma0), np.eye(m), np.eye(m)
    l = 4 + int(math.floor(3 * math.log(m)))                     # population size
    eta_mu, eta_sigma = 1.0, (9 + 3 * math.log(m)) / (5 * m * math.sqrt(m))
    eta_B = eta_sigma
    w = np.maximum(0.0, math.log(l / 2 + 1) - np.log(np.arange(1, l + 1)))
    u = w / w.sum() - 1.0 / l                                     # utilities by rank
    xbest, fbest, evals, means = None, math.inf, 0, []
    while evals + l <= max_evals:
        S = rng.standard_normal((l, m))                           # s_i ~ N(0, I)
        X = mu + sigma * (S @ B.T)                                # x_i = mu + sigma B s_i
        fx = np.array([f(x) for x in X], dtype=float)
        fx[np.isnan(fx)] = np.inf
        evals += l
        order = np.argsort(fx, kind="stable")                     # rank 1 = lowest cost
        if fx[order[0]] < fbest:
            xbest, fbest = X[order[0]].copy(), float(fx[order[0]])
        S = S[order]
        G_delta = u @ S
        G_M = S.T @ (u[:, None] * S) - u.sum() * eye
        G_M = 0.5 * (G_M + G_M.T)
        G_sigma = np.trace(G_M) / m
        G_B = G_M - G_sigma * eye
        mu = mu + eta_mu * sigma * (B @ G_delta)
        sigma = sigma * math.exp(0.5 * eta_sigma * G_sigma)
        w, V = np.linalg.eigh(0.5 * eta_B * G_B)                  # B <- B expm(eta_B/2 G_B)
        B = B @ ((V * np.exp(w)) @ V.T)
        logdet = np.linalg.slogdet(B)[1]                          # keep det(B) = 1
        if abs(logdet) > 1e-12:
            B = B * math.exp(-logdet / m)
        means.append(mu.copy())
    return {"xbest": xbest, "fbest": fbest, "mean": mu, "sigma": sigma, "B": B,
            "evals": evals, "means": np.array(means).reshape(-1, m)}
