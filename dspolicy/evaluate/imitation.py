"""How well a policy keeps a demonstrated skill: the imitation error (docs/method.md, section 3.9).

For demonstration ``i`` (positions ``xi_i``, (n_i, d)) and the policy's
rollout ``r_i`` from the same start, both are

1. cut after their first sample within ``tol`` of the goal (the rest sits at
   the goal and says nothing about the skill);
2. resampled to :data:`N_POINTS` points equally spaced in arc length, so that
   neither the sampling rate nor the speed along the path counts, only the
   path's shape;

and the error is their DTW distance (:func:`dspolicy.evaluate.metrics.dtw_distance`)
divided by :data:`N_POINTS`: a mean distance per point, in the data's
units.  :func:`imitation_error` is its mean over the demonstrations.  A
rollout that stopped at an obstacle is compared as it is: the part of the
demonstration it never drew is matched to its last point.

The imitation error cannot see speed.  :func:`peak_speed` can: the mean
over the rollouts of their largest speed, ``max_t |x_{t+1} - x_t| / dt``;
the runs report its ratio, improved policy over imitated DS (docs/method.md,
section 3.10).
"""

from __future__ import annotations

import numpy as np

from .metrics import dtw_distance

__all__ = ["N_POINTS", "arc_length_resample", "path_error", "imitation_error", "peak_speed"]

#: points of the arc-length resampling
N_POINTS = 100


def arc_length_resample(path, n_points=N_POINTS):
    """``path`` (n, d) resampled to ``n_points`` points equally spaced in arc length, (n_points, d).

    A path of zero length (every point the same) gives ``n_points`` copies
    of its first point.
    """
    path = np.asarray(path, float)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(path[:1], n_points, axis=0)
    keep = np.concatenate([[True], seg > 0])  # np.interp needs increasing abscissae
    u = np.linspace(0.0, s[-1], n_points)
    return np.stack([np.interp(u, s[keep], path[keep, k]) for k in range(path.shape[1])], axis=1)


def _cut(path, goal, tol):
    inside = np.linalg.norm(path - goal, axis=1) <= tol
    return path[: int(np.argmax(inside)) + 1] if inside.any() else path


def path_error(rollout, demo, goal, tol, n_points=N_POINTS):
    """The imitation error of one rollout (T+1, d) against one demonstration (n, d) (module docstring)."""
    goal = np.asarray(goal, float)
    a = arc_length_resample(_cut(np.asarray(rollout, float), goal, tol), n_points)
    b = arc_length_resample(_cut(np.asarray(demo, float), goal, tol), n_points)
    return dtw_distance(a, b) / n_points


def imitation_error(rollouts, demos, goal, tol, n_points=N_POINTS):
    """Mean imitation error of rollouts from the demonstrations' starts.

    Parameters
    ----------
    rollouts : array (S, T+1, d)
        ``rollouts[i]`` starts where ``demos[i]`` starts.
    demos : sequence of arrays (n_i, d)
    goal : array (d,)
    tol : float
        Arrival tolerance (absolute).

    Returns
    -------
    float
        In the data's units; NaN or inf in a rollout gives inf.
    """
    if len(rollouts) != len(demos):
        raise ValueError(f"imitation_error: {len(rollouts)} rollouts for {len(demos)} demonstrations")
    errors = []
    for r, d in zip(rollouts, demos):
        r = np.asarray(r, float)
        errors.append(path_error(r, d, goal, tol, n_points) if np.all(np.isfinite(r)) else np.inf)
    return float(np.mean(errors))


def peak_speed(rollouts, dt):
    """The mean over rollouts of their peak speed ``max_t |x_{t+1} - x_t| / dt``.

    Parameters
    ----------
    rollouts : array (..., S, T+1, d)
    dt : float

    Returns
    -------
    float or array (...)
        In the data's units per second; NaN where a rollout is not finite.
    """
    X = np.asarray(rollouts, float)
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.linalg.norm(np.diff(X, axis=-2), axis=-1) / float(dt)  # (..., S, T)
    return np.mean(np.max(v, axis=-1), axis=-1)
