"""The objectives of the constrained fit and their exact gradients; docs/method.md, sections 2.4-2.5.

The parameters of :class:`~dspolicy.learn.stable.StableDS` (the stable chart,
the precision factors of ``S_k^xx`` and ``Q_k``, the priors' logits), the
three objectives, and their value and gradient by JAX autodiff, compiled once
per (objective, K, d, shape of the data).

Every objective is a mean over the samples of a per-sample term, divided by
a constant of the data (:func:`point_terms`, :func:`normaliser`)::

    "mse"         t_n = |v_n - zdot_n|^2                        J = mean_n t_n / ms
    "rmse"        t_n = sqrt(|v_n - zdot_n|^2 / d + 1e-6 ms)    J = mean_n t_n / sqrt(ms)
    "likelihood"  t_n = -log sum_k exp(...)                     J = mean_n t_n

with ``ms = mean_n |zdot_n|^2``.  :func:`value_and_grad` evaluates all samples
at once (the arrays it builds are (N, K, d)).  :func:`value_and_grad_batched`
evaluates the same sum in batches of ``B`` samples, a loop whose body takes
the value and gradient of one batch and adds them up: the gradient of a sum
is the sum of the gradients, so it is the same exact gradient (to the
round-off of the summation order), and the largest array it builds is
(B, K, d), whatever N (docs/method.md, section 2.5, "Long demonstrations").
"""

from __future__ import annotations

from functools import partial

import numpy as np
import scipy.special

from .._jax import jax, jnp
from . import field, stability

__all__ = ["CHOL_FLOOR", "RAW_MAX", "M_MAX", "BATCH", "BATCH_ABOVE", "unpack", "point_terms", "normaliser", "value_and_grad",
           "value_and_grad_batched", "batches", "mean_speed2", "packed_from_cov", "layout", "flatten",
           "unflatten"]

#: floor on the standard deviations of Q_k (velocity noise), in scaled units
CHOL_FLOOR = 1e-3

#: samples per batch of :func:`value_and_grad_batched`
BATCH = 2048
#: a fit with more samples than this evaluates its objective in batches of ``BATCH`` (with fewer, all at once,
#: as before issue 13: the LASA protocol's 2000 samples and GShape's 7000 take today's path unchanged)
BATCH_ABOVE = 8192

#: bounds that keep every S_k^xx and Q_k well conditioned, for any parameter
#: values: standard deviations at most ``floor + exp(RAW_MAX)`` and the
#: correlation factors ``M`` in (-M_MAX, M_MAX)
RAW_MAX = 5.0
M_MAX = 10.0


def _prec_from_packed(v, d, floor, xp=jnp):
    """Precision factors ``P = D (I + M)`` from packed parameters (..., d(d+1)/2).

    ``S = (P^T P)^-1``.  ``D`` is diagonal with entries
    ``1 / (floor + exp(min(raw, RAW_MAX)))``, so the standard deviations stay
    above about ``floor`` (components cannot collapse onto a point) and
    below ``floor + exp(RAW_MAX)``; ``M`` is strictly lower triangular with
    entries ``M_MAX tanh(m / M_MAX)``.  Any finite parameters give a
    well-conditioned positive definite ``S``.  ``xp``: ``jax.numpy`` or ``numpy``.
    """
    Pm = stability.tril_from_packed(v, d, xp)
    raw = xp.minimum(xp.diagonal(Pm, axis1=-2, axis2=-1), RAW_MAX)
    D = 1.0 / (floor + xp.exp(raw))
    M = M_MAX * xp.tanh(xp.tril(Pm, k=-1) / M_MAX)
    return D[..., :, None] * (xp.eye(d) + M)


def packed_from_cov(S, floor):
    """Inverse of :func:`_prec_from_packed` for covariances ``S`` (K, d, d)."""
    d = S.shape[-1]
    P = field.precision_factors(S)
    idx = np.arange(d)
    D = P[..., idx, idx]
    raw = np.log(np.maximum(1.0 / D - floor, 1e-12))
    M = np.tril(P / D[..., :, None], k=-1)
    m = M_MAX * np.arctanh(np.clip(M / M_MAX, -0.999, 0.999))
    out = np.array(m)
    out[..., idx, idx] = np.minimum(raw, RAW_MAX)
    rows, cols = np.tril_indices(d)
    return out[..., rows, cols]


def unpack(params, d, eps, min_std, xp=jnp):
    """Model arrays from a parameter tree (scaled, goal-centred coordinates).

    ``params`` is a dict with ``logits`` (K,), ``mu`` (K, d), ``P`` and ``R``
    (K, d(d+1)/2: packed precision factors of S^xx and of Q), ``L``
    (K, d(d+1)/2) and ``N`` (K, d(d-1)/2), and, for a learned Lyapunov
    function (docs/method.md, section 2.11), ``U`` (d(d+1)/2,): the packed
    factor ``R_V`` of ``P_V = R_V^T R_V``
    (:func:`~dspolicy.learn.stability.lyapunov_from_packed`); the chart then
    gives ``A~_k`` and ``A_k = R_V^-1 A~_k R_V``.  Returns
    ``log_priors, mu, prec_S, A, prec_Q`` (``prec_Q`` is None without ``R``).
    ``xp``: ``jax.numpy`` (the objectives, traced) or ``numpy`` (the fitted model's
    arrays, once per fit, where a compilation would cost more than it saves).
    """
    log_priors = (scipy.special.log_softmax if xp is np else jax.nn.log_softmax)(params["logits"])
    prec_S = _prec_from_packed(params["P"], d, min_std, xp)
    A = stability.A_from_chart(params["L"], params["N"], eps, xp)
    if "U" in params:
        R_V = stability.lyapunov_from_packed(params["U"], d, xp)
        A = xp.linalg.inv(R_V) @ A @ R_V
    prec_Q = _prec_from_packed(params["R"], d, CHOL_FLOOR, xp) if "R" in params else None
    return log_priors, params["mu"], prec_S, A, prec_Q


def _velocity_error(params, z, zdot, d, eps, min_std):
    """``|v_n - zdot_n|^2`` (N,), ``v_n = sum_k w_k(z_n) A_k z_n`` (b = 0: the goal is z = 0)."""
    log_priors, mu, prec_S, A, _ = unpack(params, d, eps, min_std)
    v = field.field(z, field.WeightParams(log_priors, mu, prec_S), A, xp=jnp)
    return jnp.sum((v - zdot) ** 2, axis=1)


def _nll_terms(params, z, zdot, d, eps, min_std):
    """``-log sum_k pi_k N(z_n; mu_k, S_k) N(zdot_n; A_k z_n, Q_k)`` (N,), through Claim 4 of section 2.4."""
    log_priors, mu, prec_S, A, prec_Q = unpack(params, d, eps, min_std)
    logp_x = field.component_log_density(z, field.WeightParams(log_priors, mu, prec_S), jnp)  # (n, K)
    resid = zdot[:, None, :] - field.stacked_matvec(A, z)  # zdot - A_k z, (n, K, d)
    y = jnp.einsum("kij,nkj->nki", prec_Q, resid)
    log_det = jnp.sum(jnp.log(jnp.diagonal(prec_Q, axis1=1, axis2=2)), axis=1)
    logp_v = -0.5 * jnp.sum(y * y, axis=-1) + log_det[None] - 0.5 * d * field.LOG_2PI
    return -jax.scipy.special.logsumexp(logp_x + logp_v, axis=1)


def point_terms(objective, params, z, zdot, d, eps, min_std, speed2):
    """The per-sample terms ``t_n`` of an objective, (N,); the objective is ``mean_n t_n / normaliser``.

    Parameters
    ----------
    objective : {"mse", "rmse", "likelihood"}
    params : dict
        The parameter tree of :func:`unpack`.
    z, zdot : array (N, d)
        Scaled, goal-centred positions and velocities.
    d : int
    eps, min_std : float
    speed2 : float
        ``ms = mean_n |zdot_n|^2`` over *all* samples (not only these).

    Returns
    -------
    array (N,)
        ``"mse"``: the squared velocity error.  ``"rmse"``: the per-point RMS
        error, smoothed at 1e-3 of the RMS speed so that the gradient exists
        where an error is zero (an L1-type loss: points that (41) cannot fit
        weigh in linearly).  ``"likelihood"``: the negative joint
        log-likelihood of ``[z; zdot]``, paper (44).
    """
    if objective == "likelihood":
        return _nll_terms(params, z, zdot, d, eps, min_std)
    err2 = _velocity_error(params, z, zdot, d, eps, min_std)
    if objective == "mse":
        return err2
    return jnp.sqrt(err2 / d + 1e-6 * speed2)


def normaliser(objective, speed2):
    """The constant that divides ``mean_n t_n``: ``ms`` (mse), ``sqrt(ms)`` (rmse), 1 (likelihood)."""
    return {"mse": speed2, "rmse": jnp.sqrt(speed2), "likelihood": 1.0}[objective]


def mean_speed2(zdot, xp=jnp):
    """``ms = mean_n |zdot_n|^2``, (N, d) -> scalar: the velocity scale that normalises the objectives."""
    return xp.mean(xp.sum(zdot**2, axis=1))


@partial(jax.jit, static_argnames=("objective", "d", "layout"))
def value_and_grad(theta, z, zdot, eps, min_std, objective, d, layout):
    """Objective and exact gradient at the flat vector ``theta``, all samples at once.

    ``z, zdot`` (N, d); ``layout`` is the static ``((key, shape), ...)`` of
    the parameter tree (:func:`layout`); unflattening happens inside the
    compiled function.  Compiled once per (objective, K, d, N).  The arrays
    it builds are (N, K, d).
    """
    speed2 = mean_speed2(zdot)

    def loss(t):
        terms = point_terms(objective, unflatten(t, layout), z, zdot, d, eps, min_std, speed2)
        return jnp.mean(terms) / normaliser(objective, speed2)

    return jax.value_and_grad(loss)(theta)


def batches(a, size=BATCH):
    """Samples ``a`` (N, ...) as ``(n_batches, size, ...)`` and a mask (n_batches, size) of the real ones.

    The last batch is padded with copies of the first sample, masked out
    (finite values, so a padded sample contributes an exact 0 to the value
    and the gradient).  NumPy in, NumPy out.
    """
    a = np.asarray(a, float)
    n = a.shape[0]
    n_batches = -(-n // size)
    pad = n_batches * size - n
    out = np.concatenate([a, np.broadcast_to(a[:1], (pad,) + a.shape[1:])]) if pad else a
    mask = np.arange(n_batches * size) < n
    return out.reshape((n_batches, size) + a.shape[1:]), mask.reshape(n_batches, size).astype(float)


@partial(jax.jit, static_argnames=("objective", "d", "layout"))
def value_and_grad_batched(theta, zb, zdotb, mask, n_real, speed2, eps, min_std, objective, d, layout):
    """:func:`value_and_grad` evaluated in batches: the same value and exact gradient, memory flat in N.

    Parameters
    ----------
    theta : array (m,)
    zb, zdotb : array (n_batches, B, d)
        The samples in batches (:func:`batches`).
    mask : array (n_batches, B)
        1 for a real sample, 0 for padding.
    n_real : int
        The batches evaluated, the first ``n_real`` (a traced value: buffers
        of one shape serve samples of any size up to ``n_batches B`` with one
        compilation); the mask of the others must be 0.
    speed2 : float
        ``ms`` of all real samples (:func:`mean_speed2`).
    eps, min_std, objective, d, layout
        As for :func:`value_and_grad`.

    Returns
    -------
    value : float, grad : array (m,)

    Notes
    -----
    A loop over the batches whose body takes the value and the gradient of
    ``sum_n mask_n t_n`` over one batch; nothing is differentiated through
    the loop, so only the running sums cross from one batch to the next, and
    the largest intermediate is (B, K, d).
    """

    def batch_sum(t, z, zdot, m):
        return jnp.sum(m * point_terms(objective, unflatten(t, layout), z, zdot, d, eps, min_std, speed2))

    vg = jax.value_and_grad(batch_sum)

    def body(i, carry):
        v, g = vg(theta, zb[i], zdotb[i], mask[i])
        return carry[0] + v, carry[1] + g

    v, g = jax.lax.fori_loop(0, n_real, body, (jnp.zeros(()), jnp.zeros_like(theta)))
    c = jnp.sum(mask) * normaliser(objective, speed2)
    return v / c, g / c


def layout(tree):
    """The static ``((key, shape), ...)`` of a parameter tree (keys sorted)."""
    return tuple((k, tuple(np.shape(tree[k]))) for k in sorted(tree))


def flatten(tree):
    """A parameter tree as one float vector, in the order of :func:`layout`."""
    return np.concatenate([np.asarray(tree[k], float).ravel() for k in sorted(tree)])


def unflatten(theta, layout):
    """The parameter tree of a flat vector (NumPy or JAX), inverse of :func:`flatten`."""
    out, i = {}, 0
    for key, shape in layout:
        size = int(np.prod(shape))
        out[key] = theta[i:i + size].reshape(shape)
        i += size
    return out
