"""The GMR weights ``w_k(x)`` and velocity field ``f(x)``, paper (4)-(8); docs/method.md, section 2.2.

One implementation, for NumPy and JAX alike: every function takes the array
module ``xp`` (``numpy`` or ``jax.numpy``), as the signed distances of
:mod:`dspolicy.improve.obstacles` do.  With ``xp = jax.numpy`` the functions
trace into jitted, differentiated and scanned code: the fit's objectives
(:mod:`dspolicy.learn.stable`), ``predict`` and ``simulate``
(:mod:`dspolicy.learn.mixture`), and the rollouts of the high level
(:mod:`dspolicy.improve.rollout`, :mod:`dspolicy.improve.impedance`).

Notation (shapes): ``x`` (N, d) points; ``K`` components; the position
marginal of component ``k`` is ``N(mu_k, S_k)`` with prior ``pi_k`` and the
precision factor ``P_k`` (lower triangular, ``S_k^-1 = P_k^T P_k``)::

    log pi_k N(x; mu_k, S_k) = log pi_k - 1/2 |P_k (x - mu_k)|^2 + log |P_k| - d/2 log 2 pi
    w_k(x) = pi_k N(x; mu_k, S_k) / sum_i pi_i N(x; mu_i, S_i)              (6)
    f(x)   = sum_k w_k(x) (A_k x + b_k)                                    (5), (7), (8)

The weights are normalised in log space (log-sum-exp; in the rollouts'
loop kernel, ``weights(fused=True)``, by the largest log density), so they
stay finite far from the data, where every density underflows.

:func:`affine_mix` evaluates ``sum_k w_k (M_k y + c_k)``, which is the field
in any origin: ``f(x)`` with ``(y, c) = (x, b)``, or, for a model with
``b_k = -A_k x_g``, ``sum_k w_k A_k (x - x_g)`` with ``y = x - x_g`` and no
``c`` (the policies of the high level, without cancellation near the goal).
The stiffness policy (60) has the same form.  ``M`` is shared by all points
(K, n, m) -- evaluated with one matrix product -- or given per point
(N, K, n, m) -- the matrices mixed first, with broadcasting, which XLA fuses
into the loop of a rollout scan (a batch of rollouts of different
policies); the rollouts also evaluate the weights that way (``fused=True``).

:func:`keep_speed` rescales a field to the speed of another one,
``|f_s(x)| f(x) / |f(x)|`` (docs/method.md, section 3.10): the field of an
improved policy that keeps the imitated DS's speed (``f_s``) and takes only
its direction from the search (``f``).

:func:`limit_speed` caps a field's speed, ``f(x) min(1, v_max / |f(x)|)``
(docs/method.md, section 2.8): a model's ``max_speed``, applied after
:func:`keep_speed` wherever a model's or a policy's field is evaluated.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.special

from .._jax import jax

__all__ = ["LOG_2PI", "WeightParams", "precision_factors", "weight_params", "component_log_density",
           "log_weights", "weights", "fused_log_densities", "first_weights", "speed_weights",
           "stacked_matvec", "affine_mix",
           "keep_speed", "limit_speed", "check_max_speed", "tied_velocity", "field"]

LOG_2PI = 1.8378770664093453


class WeightParams(NamedTuple):
    """The position marginal that defines the weights.

    Attributes
    ----------
    log_priors : array (K,)
        ``log pi_k`` (``-inf`` for a prior of 0: that component never has weight).
    means : array (K, d)
        ``mu_k``.
    prec : array (K, d, d)
        Lower-triangular ``P_k`` with ``S_k^-1 = P_k^T P_k``.
    c : array (K,) or None
        ``log pi_k + log |P_k|``, precomputed for the loop kernel
        (``fused=True``); filled in by :func:`weight_params`.
    prec_mu : array (K, d) or None
        ``P_k mu_k``, likewise.
    """

    log_priors: object
    means: object
    prec: object
    c: object = None
    prec_mu: object = None


def precision_factors(covariances):
    """Lower-triangular ``P_k = chol(S_k)^-1``, so that ``S_k^-1 = P_k^T P_k``.

    Parameters
    ----------
    covariances : array (K, d, d), symmetric positive definite

    Returns
    -------
    ndarray (K, d, d)

    Raises
    ------
    numpy.linalg.LinAlgError
        If a covariance is not positive definite.
    """
    L = np.linalg.cholesky(np.asarray(covariances, float))
    eye = np.eye(L.shape[-1])
    return np.stack([scipy.linalg.solve_triangular(Lk, eye, lower=True) for Lk in L])


def weight_params(priors, means, covariances):
    """:class:`WeightParams` from priors (K,), means (K, d) and covariances (K, d, d) (NumPy), all fields."""
    means = np.asarray(means, float)
    prec = precision_factors(covariances)
    with np.errstate(divide="ignore"):
        log_priors = np.log(np.asarray(priors, float))
        c = log_priors + np.sum(np.log(np.diagonal(prec, axis1=1, axis2=2)), axis=1)
    return WeightParams(log_priors, means, prec, c, np.einsum("kij,kj->ki", prec, means))


def stacked_matvec(M, y):
    """``M_k y_n`` for every point and component, ``M`` (K, n, m) and ``y`` (N, m) -> (N, K, n).

    One matrix product for all points and components (NumPy or JAX arrays).
    """
    K, n, m = M.shape
    return (y @ M.reshape(K * n, m).T).reshape(y.shape[0], K, n)


def component_log_density(x, wp, xp=np):
    """``log pi_k + log N(x; mu_k, S_k)``, (N, d) -> (N, K)."""
    d = x.shape[-1]
    y = stacked_matvec(wp.prec, x) - xp.einsum("kij,kj->ki", wp.prec, wp.means)[None]  # P_k (x - mu_k)
    log_det = xp.sum(xp.log(xp.diagonal(wp.prec, axis1=1, axis2=2)), axis=1)  # log |P_k|
    return wp.log_priors[None, :] - 0.5 * xp.sum(y * y, axis=-1) + log_det[None, :] - 0.5 * d * LOG_2PI


def _logsumexp(a, xp):
    if xp is np:
        return scipy.special.logsumexp(a, axis=1, keepdims=True)
    return jax.scipy.special.logsumexp(a, axis=1, keepdims=True)


def log_weights(x, wp, xp=np):
    """Normalised log weights ``log w_k(x)``, (N, d) -> (N, K)."""
    logp = component_log_density(x, wp, xp)
    return logp - _logsumexp(logp, xp)


def weights(x, wp, xp=np, fused=False):
    """Mixture weights ``w_k(x)``, (N, d) -> (N, K); each row sums to 1.

    ``fused=False``: ``exp(log_weights)``, one matrix product for all
    points.  ``fused=True``: the kernel for a compiled loop over a few points
    (a rollout scan), written with broadcasting and reductions only, which
    XLA fuses into the loop (a matrix product there is a separate library
    call at every step): ``c_k - 1/2 |P_k x - P_k mu_k|^2`` with the
    precomputed ``c`` and ``prec_mu`` of :class:`WeightParams`, normalised by
    its largest entry.  Both are the log-sum-exp normalisation of the same
    densities (the ``-d/2 log 2 pi`` cancels) and agree to round-off.
    """
    if wp.prec.shape[0] == 1:
        return xp.ones((x.shape[0], 1))
    if not fused:
        return xp.exp(log_weights(x, wp, xp))
    return first_weights(fused_log_densities(x, wp, xp), wp.prec.shape[0], xp)


def fused_log_densities(x, wp, xp=np):
    """``c_k - 1/2 |P_k x - P_k mu_k|^2``, (N, d) -> (N, K): the log densities up to a constant, for the
    loop kernel (``weights(fused=True)``; broadcasting and reductions only).  ``wp.c`` may be (N, K),
    one row of log-priors per point (the per-policy priors of local components)."""
    if wp.c is None or wp.prec_mu is None:
        raise ValueError("weights(fused=True) needs WeightParams.c and .prec_mu (use weight_params)")
    z = xp.sum(wp.prec[None] * x[:, None, None, :], axis=-1) - wp.prec_mu  # P_k x - P_k mu_k, (N, K, d)
    return wp.c - 0.5 * xp.sum(z * z, axis=-1)


def first_weights(logp, n, xp=np):
    """The weights of the first ``n`` components alone, from log densities ``logp`` (N, K) -> (N, n).

    ``w_k = exp(logp_k) / sum_{i < n} exp(logp_i)``, normalised by the
    largest entry: the mixture of the first ``n`` components, as if the
    others were not there (with ``n = K``, the weights (6)).  A log
    density of ``-inf`` (a prior of 0) gives a weight of 0.
    """
    a = logp[:, :n]
    w = xp.exp(a - xp.max(a, axis=1, keepdims=True))
    return w / xp.sum(w, axis=1, keepdims=True)


def speed_weights(logp, w, n, xp=np):
    """The weights of a speed field with matrices for the first ``n`` components (docs/method.md, sections
    3.10-3.11), (N, n): ``w`` (N, K) itself for ``n = K``, else :func:`first_weights` of ``logp`` (N, K)."""
    return w if n >= w.shape[1] else first_weights(logp, n, xp)


def affine_mix(w, y, M, c=None, xp=np):
    """``sum_k w_k (M_k y + c_k)`` for every point.

    Parameters
    ----------
    w : array (N, K)
        Weights.
    y : array (N, m)
    M : array (K, n, m) or (N, K, n, m)
    c : array (K, n) or (N, K, n), or None (zeros)
    xp : module

    Returns
    -------
    array (N, n)

    Notes
    -----
    Shared ``M``: ``sum_k w_k (M_k y)``, the products first (one matrix
    product for all points).  Per-point ``M``: ``(sum_k w_k M_k) y``, the
    matrices mixed first, with broadcasting only (the form XLA fuses into a
    rollout scan).  The two orders agree to round-off.
    """
    if M.ndim == 3:
        out = xp.sum(w[:, :, None] * stacked_matvec(M, y), axis=1)
    else:
        out = xp.sum(xp.sum(w[:, :, None, None] * M, axis=1) * y[:, None, :], axis=-1)
    if c is None:
        return out
    return out + (w @ c if c.ndim == 2 else xp.sum(w[:, :, None] * c, axis=1))


def _unit_scaled(v, xp):
    """``(m, u)`` row by row: ``m = max_i |v_i|`` (N, 1) and ``u = v / m`` (a zero row stays 0), so that
    ``|u|`` lies in ``[1, sqrt(d)]`` and its norm neither underflows nor overflows."""
    m = xp.max(xp.abs(v), axis=-1, keepdims=True)
    return m, v / xp.where(m > 0, m, 1.0)


def _row_norm(v, xp):
    """``|v|`` row by row as ``m |v / m|`` (:func:`_unit_scaled`), (N, d) -> (N, 1)."""
    m, u = _unit_scaled(v, xp)
    return m * xp.sqrt(xp.sum(u * u, axis=-1, keepdims=True))


def keep_speed(v, v_speed, xp=np):
    """``|v_s| v / |v|`` row by row: the direction of ``v`` at the speed of ``v_s``, (N, d), (N, d) -> (N, d).

    docs/method.md, section 3.10.  A row with ``|v| = 0`` gives 0 (at the
    goal both fields vanish).  For fields that satisfy (41) at the same
    goal, the result is a positive multiple of ``v`` wherever ``x != x_g``,
    so it keeps ``v``'s paths and its Lyapunov function.
    """
    m, u = _unit_scaled(v, xp)
    speed = _row_norm(v_speed, xp)
    return u * xp.where(m > 0, speed / xp.sqrt(xp.sum(u * u, axis=-1, keepdims=True) + (m <= 0)), 0.0)


def check_max_speed(value, name="max_speed"):
    """``value`` as a float > 0, or None; a ``ValueError`` naming ``name`` and the value otherwise."""
    if value is None:
        return None
    try:
        out = float(value)
    except (TypeError, ValueError):
        out = float("nan")
    if isinstance(value, (bool, str)) or not (np.isfinite(out) and out > 0):
        raise ValueError(f"{name} must be a positive number (in the data's units per second) or None, got {value!r}")
    return out


def limit_speed(v, max_speed, xp=np):
    """``v min(1, v_max / |v|)`` row by row: speeds capped at ``v_max``, directions kept, (N, d) -> (N, d).

    docs/method.md, section 2.8.  ``max_speed`` None: ``v`` unchanged.  The
    factor is a positive scalar at every point, so the result has the paths,
    the equilibrium and the Lyapunov function of ``v``'s field; it is the
    identity where ``|v| <= v_max``.  The norm is :func:`_row_norm`'s, which
    neither under- nor overflows.
    """
    if max_speed is None:
        return v
    speed = _row_norm(v, xp)
    return v * (max_speed / xp.maximum(speed, max_speed))  # 1 where |v| <= v_max: no division by a small speed


def tied_velocity(w, y, A, speed_A=None, xp=np, w_speed=None, max_speed=None):
    """A policy's velocity ``sum_k w_k A_k y`` at ``y = x - x_g`` (N, d), from its weights ``w`` (N, K), -> (N, d).

    ``A`` (K, d, d) or (N, K, d, d), as in :func:`affine_mix`.  With
    ``speed_A = S`` (K_s, d, d), at the speed of ``sum_k w_speed,k S_k y``
    (:func:`keep_speed`; docs/method.md, section 3.10), ``S`` evaluated in
    the same order as ``A``; ``w_speed`` (N, K_s) are the weights of the
    first ``K_s`` components alone (:func:`first_weights`; default ``w``,
    for ``K_s = K``).  ``max_speed``: the speed limit of :func:`limit_speed`, applied last.
    """
    v = affine_mix(w, y, A, xp=xp)
    if speed_A is not None:
        S = speed_A if A.ndim == 3 else speed_A[None]
        v = keep_speed(v, affine_mix(w if w_speed is None else w_speed, y, S, xp=xp), xp)
    return limit_speed(v, max_speed, xp)


def field(x, wp, A, b=None, xp=np, speed=None, max_speed=None):
    """The velocity field ``f(x) = sum_k w_k(x) (A_k x + b_k)``, (N, d) -> (N, d).

    ``A`` (K, d, d) or (N, K, d, d); ``b`` (K, d), (N, K, d) or None (zeros).
    ``speed``: None, or ``(S, x_g)`` with ``S`` (K_s, d, d), ``K_s <= K``, and
    ``x_g`` (d,): then the field moves at the speed of
    ``f_s(x) = sum_{k < K_s} w'_k(x) S_k (x - x_g)``, ``|f_s(x)| f(x) / |f(x)|``
    (:func:`keep_speed`), with ``w'`` the weights of the first ``K_s``
    components alone (:func:`first_weights`; ``w`` itself for ``K_s = K``).
    ``max_speed``: None, or the speed limit of :func:`limit_speed` (after the
    speed law; docs/method.md, section 2.8).
    """
    logw = log_weights(x, wp, xp)
    w = xp.exp(logw)
    v = affine_mix(w, x, A, b, xp)
    if speed is not None:
        S, goal = speed
        w_s = speed_weights(logw, w, S.shape[0], xp)
        v = keep_speed(v, affine_mix(w_s, x - goal, S, xp=xp), xp)
    return limit_speed(v, max_speed, xp)
