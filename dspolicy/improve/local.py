"""Local components, shut at ``theta0``: docs/method.md, section 3.11.

A task's via-point or obstacle often lies inside one wide Gaussian of the
fitted mixture, where changing that component's ``A_k`` bends the whole path.
A local component ``j`` adds a small Gaussian ``N(c_j, S_j)`` at the feature,
with its own searched ``A_j`` and a searched gate ``zeta_j``:

    pi_j = pi_ref,j (zeta_j / zeta_s)^2,
    pi_ref,j N(c_j; c_j, S_j) = sum_k pi_k N(c_j; mu_k, S_k),

so that ``zeta_j = 0`` (``theta0``) gives it no weight anywhere (the policy is
the fitted model exactly), and ``|zeta_j| = zeta_s`` gives it half the weight
at its centre.  ``A_j`` starts at the mixed ``sum_k w_k(c_j) A_k``.

:func:`feature_centres` finds the ``c_j`` on the imitated paths;
:func:`local_arrays` builds the components' arrays for
:class:`~dspolicy.improve.policy.DSPolicy`.
"""

from __future__ import annotations

import numpy as np
import scipy.special

from ..learn import field
from .obstacles import as_tool_spheres, pair_clearance

__all__ = ["feature_centres", "local_arrays"]


def feature_centres(paths, via_points, obstacles, tool_spheres, within):
    """Where a task asks the imitated paths to change, (J, d).

    For each via-point, the point of the paths nearest to it; for each
    obstacle that comes within ``within`` of the paths (of any tool sphere),
    the point of the paths where its clearance is smallest (the deepest in it
    for an obstacle on the path).

    Parameters
    ----------
    paths : array (S, T+1, d)
        The imitated DS's rollouts, without obstacles.
    via_points : array (n_via, d)
    obstacles : sequence of Obstacle
    tool_spheres : array (n_sph, d + 1) or None
        See :func:`dspolicy.improve.obstacles.as_tool_spheres`.
    within : float
        Distance (the data's unit).

    Returns
    -------
    ndarray (J, d)
        Via-points first, in order, then the obstacles that are near.
    """
    paths = np.asarray(paths, float)
    d = paths.shape[-1]
    X = paths.reshape(-1, d)
    centres = [X[np.argmin(np.sum((X - v) ** 2, axis=1))] for v in np.asarray(via_points, float).reshape(-1, d)]
    spheres = as_tool_spheres(tool_spheres, d)
    for obstacle in obstacles:
        c = np.min([pair_clearance(obstacle.kind, np.concatenate([np.asarray(obstacle.params(), float), sph]), X, np)
                    for sph in spheres], axis=0)
        i = int(np.argmin(c))
        if c[i] < within:
            centres.append(X[i])
    return np.array(centres, float).reshape(-1, d)


def local_arrays(priors, means_x, covariances_x, A, means, covariances):
    """The local components' arrays for a fitted mixture, docs/method.md, section 3.11.

    Parameters
    ----------
    priors, means_x, covariances_x : arrays (K,), (K, d), (K, d, d)
        The model's position marginal.
    A : array (K, d, d)
        The model's matrices, each satisfying (41) (the mixture of them does too: the condition is
        convex).
    means : array (J, d)
        Centres ``c_j``.
    covariances : array (J, d, d)
        ``S_j``.

    Returns
    -------
    dict
        ``priors`` (J,) the reference priors ``pi_ref,j``, ``A`` (J, d, d) the mixed matrices,
        ``w0`` (J, K) the model's weights at the centres, and ``means``, ``covariances``.
    """
    K, d = np.shape(means_x)
    means = np.asarray(means, float).reshape(-1, d)
    covariances = np.asarray(covariances, float)
    J = means.shape[0]
    if covariances.shape != (J, d, d):
        raise ValueError(f"local_covariances has shape {covariances.shape}, expected ({J}, {d}, {d})")
    if not np.all(np.isfinite(means)):
        raise ValueError("local_means must be finite")
    wp0 = field.weight_params(priors, means_x, covariances_x)
    w0 = field.weights(means, wp0)  # (J, K)
    log_mix = scipy.special.logsumexp(field.component_log_density(means, wp0), axis=1)  # log sum_k pi_k N_k(c_j)
    log_peak = np.array([field.component_log_density(c[None], field.weight_params([1.0], c[None], S[None]))[0, 0]
                         for c, S in zip(means, covariances)]).reshape(J)  # log N(c_j; c_j, S_j)
    return {"means": means, "covariances": covariances, "priors": np.exp(log_mix - log_peak),
            "A": np.einsum("jk,kab->jab", w0, np.asarray(A, float)), "w0": w0}
