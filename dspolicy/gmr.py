"""Gaussian mixture regression as a dynamical system, paper (4)-(8).

The velocity field is

    f(x) = sum_k w_k(x) (A_k x + b_k),
    w_k(x) = pi_k N(x; mu_k^x, S_k^xx) / sum_i pi_i N(x; mu_i^x, S_i^xx),

with ``A_k = S_k^{xdot x} (S_k^xx)^-1`` and ``b_k = mu_k^xdot - A_k mu_k^x``
(the paper's Lambda_k and d_k).  The weights are computed in log space with
log-sum-exp, so they stay finite far from the data, where every density
underflows.

These are pure JAX functions (jit-, vmap- and grad-able).  The position
marginal is passed as precision factors ``prec``: ``(S_k^xx)^-1 = P_k^T P_k``.

Shapes: ``x`` (n, d); ``log_priors`` (K,); ``means`` (K, d);
``prec`` (K, d, d) lower triangular; ``A`` (K, d, d); ``b`` (K, d).
"""

from __future__ import annotations

from ._jax import jax, jnp

LOG_2PI = 1.8378770664093453


def _stacked_matvec(M, x):
    """``M_k x_n`` for all n, k as one matrix product: (K, d, d), (n, d) -> (n, K, d)."""
    K, d, _ = M.shape
    return (x @ M.reshape(K * d, d).T).reshape(x.shape[0], K, d)


def component_log_density(x, log_priors, means, prec):
    """``log pi_k + log N(x; mu_k, S_k)``, shape (n, K).

    ``prec`` (K, d, d) are lower-triangular factors ``P_k`` of the precision,
    ``S_k^-1 = P_k^T P_k`` (``P_k = L_k^-1`` for the Cholesky factor ``L_k``
    of ``S_k``), so no linear system is solved here.
    """
    d = x.shape[-1]
    y = _stacked_matvec(prec, x) - jnp.einsum("kij,kj->ki", prec, means)[None]  # P_k (x - mu_k)
    log_det = jnp.sum(jnp.log(jnp.diagonal(prec, axis1=1, axis2=2)), axis=1)  # log |P_k|
    return log_priors[None, :] - 0.5 * jnp.sum(y * y, axis=-1) + log_det[None, :] - 0.5 * d * LOG_2PI


def log_weights(x, log_priors, means, prec):
    """Normalised log weights ``log w_k(x)``, shape (n, K)."""
    logp = component_log_density(x, log_priors, means, prec)
    return logp - jax.scipy.special.logsumexp(logp, axis=1, keepdims=True)


def weights(x, log_priors, means, prec):
    """Mixture weights ``w_k(x)``, shape (n, K); each row sums to 1."""
    return jnp.exp(log_weights(x, log_priors, means, prec))


def velocity(x, log_priors, means, prec, A, b):
    """The GMR velocity field ``f(x)``, shape (n, d)."""
    return velocity_from_weights(weights(x, log_priors, means, prec), x, A, b)


def velocity_from_weights(w, x, A, b):
    """``f(x)`` from precomputed weights ``w`` (n, K); used when w is frozen."""
    return jnp.sum(w[:, :, None] * _stacked_matvec(A, x), axis=1) + w @ b
