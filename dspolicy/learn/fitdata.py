"""The inputs of ``fit``: demonstrations or arrays, validated and stacked into samples.

Shared by :class:`~dspolicy.learn.mixture.GMRDS` and
:class:`~dspolicy.learn.stable.StableDS`.
"""

from __future__ import annotations

import logging
import numbers

import numpy as np

from ..data import Demonstrations
from ..exceptions import DataError
from .gmm import select_n_components_bic

__all__ = ["as_fit_data", "demo_positions", "resolve_n_components", "resolve_seed", "rms_radius"]

logger = logging.getLogger(__name__)


def demo_positions(X):
    """Positions per demonstration, (n_demos, n_steps, d), from any fit input.

    A 2-D array is one demonstration.  Ragged Demonstrations are padded by
    holding the end point.
    """
    if isinstance(X, Demonstrations):
        return np.asarray(X.positions, float)
    X = np.asarray(X, float)
    return X if X.ndim == 3 else X[None]


def as_fit_data(X, Xdot=None, attractor=None):
    """Validate fit inputs and stack them into samples.

    Parameters
    ----------
    X : Demonstrations, or array (n_demos, n_steps, d), or array (n, d)
        Positions.  A 2-D array is read as one demonstration in time order,
        so its last row is the end point.
    Xdot : array, same shape as ``X``, or None for Demonstrations
    attractor : array (d,) or None
        Defaults to the mean of the demonstrations' end points.

    Returns
    -------
    X : array (n, d)
    Xdot : array (n, d)
    attractor : array (d,)
    """
    if isinstance(X, Demonstrations):
        demos = X
        X, Xdot = demos.stacked()
        ends = demos.end_points
        if attractor is None:
            attractor = demos.goal
    else:
        if Xdot is None:
            raise DataError("Xdot is required unless X is a Demonstrations object")
        X = np.asarray(X, dtype=float)
        Xdot = np.asarray(Xdot, dtype=float)
        if X.shape != Xdot.shape:
            raise DataError(f"X and Xdot have different shapes: {X.shape} and {Xdot.shape}")
        if X.ndim == 3:
            ends = X[:, -1, :]
            X = X.reshape(-1, X.shape[-1])
            Xdot = Xdot.reshape(-1, Xdot.shape[-1])
        elif X.ndim == 2:
            ends = X[-1:, :]
        else:
            raise DataError(f"X must have shape (n, d) or (n_demos, n_steps, d), got {X.shape}")
    if X.shape[0] < 3:
        raise DataError(f"need at least 3 samples, got {X.shape[0]}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Xdot))):
        raise DataError("positions or velocities contain NaN or inf")
    if not np.any(np.abs(Xdot) > 1e-12 * max(1.0, float(np.max(np.abs(X))))):
        raise DataError("all velocities are zero: there is no motion to learn")
    if attractor is None:
        attractor = np.mean(ends, axis=0)
    attractor = np.asarray(attractor, dtype=float).reshape(-1)
    if attractor.shape != (X.shape[1],):
        raise DataError(f"attractor has dimension {attractor.size}, data has {X.shape[1]}")
    if not np.all(np.isfinite(attractor)):
        raise DataError("attractor contains NaN or inf")
    return X, Xdot, attractor


def rms_radius(X, attractor):
    """The data's RMS distance to the attractor (1 if it is 0): the unit of the fits' scaled coordinates."""
    return float(np.sqrt(np.mean(np.sum((X - attractor) ** 2, axis=1)))) or 1.0


def resolve_seed(random_state):
    """The integer seed of a fit, from a model's ``random_state``.

    An integer ``>= 0`` is its own seed (the fit is reproducible).  ``None``
    means what it means in scikit-learn: a fresh seed, drawn from the
    operating system's entropy, so two fits differ.  Both models record the
    seed they used (``seed_``), so such a fit can still be repeated.

    Raises ``ValueError`` naming ``random_state`` for anything else (a
    ``numpy`` Generator or RandomState is not accepted: the seed must be
    recordable in the model file).
    """
    if random_state is None:
        return int(np.random.SeedSequence().generate_state(1)[0])
    if isinstance(random_state, bool) or not isinstance(random_state, numbers.Integral) or random_state < 0:
        raise ValueError(f"random_state must be an integer >= 0 or None, got {random_state!r}")
    return int(random_state)


def resolve_n_components(n_components, Z, max_components, random_state, sampled=None):
    """An int K, or ``"bic"``: K chosen by the BIC of EM on samples ``Z``; ``sampled = (max_samples, stride, n)``:
    ``Z`` is every ``stride``-th of ``n`` samples, by ``max_samples`` (named in the error of a K above their number).

    Logs the K that BIC chose, and when it is ``max_components`` itself (fewer than the samples), that BIC
    stopped at its cap: on densely sampled trajectories a common case (docs/method.md, section 2.1).
    """
    n = Z.shape[0]
    if isinstance(n_components, str):
        if n_components.lower() != "bic":
            raise ValueError(f"n_components must be an int or 'bic', got {n_components!r}")
        if isinstance(max_components, bool) or not (isinstance(max_components, numbers.Integral) and max_components >= 1):
            raise ValueError(f"max_components must be an integer >= 1, got {max_components!r}")
        K, bics = select_n_components_bic(Z, max_components, random_state=random_state)  # K = 1..len(bics) tried
        if K == len(bics) < n:  # a notice, not a warning: on trajectories it is common (docs/method.md, 2.1)
            logger.info("K = %d by BIC, the most it tries (max_components = %d). On densely sampled trajectories "
                        "BIC often stops at the cap (neighbouring samples are not independent), so this K may not "
                        "be the data's choice, and more Gaussians need not fit better: compare a few K (dspolicy "
                        "fit -K N, model.n_components in a task) by the rmse and DTW of the fit's metrics, or "
                        "cross-validate them (README, GridSearchCV)", K, K)
        else:
            logger.info("K = %d by BIC (of 1..%d)", K, len(bics))
        return K
    K = int(n_components)
    if K < 1:
        raise ValueError(f"n_components must be >= 1, got {K}")
    if K > n:
        why = "" if sampled is None else (f": max_samples={sampled[0]} keeps every {sampled[1]}-th of the "
                                          f"{sampled[2]}; raise it or lower n_components")
        raise DataError(f"more components ({K}) than samples ({n}{why})")
    return K
