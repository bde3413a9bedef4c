"""Moving and rescaling a fitted model; docs/method.md, section 2.6.

Both keep every ``A_k``, so a model that satisfies (41) at its attractor
satisfies it, with the same margin, at the new one.
"""

from __future__ import annotations

import numpy as np

from . import stability

__all__ = ["with_goal", "scaled", "GOAL_MODES"]

GOAL_MODES = ("translate", "attractor")


def with_goal(model, goal, mode="translate"):
    """A copy of ``model`` that converges to a new goal (paper Fig. 13).

    Parameters
    ----------
    model : MixtureDS
        A fitted model (``StableDS`` or ``GMRDS``).
    goal : array (d,)
        The new attractor ``x_g'``.
    mode : {"translate", "attractor"}
        ``"translate"`` (default): move the whole system by
        ``delta = x_g' - x_g``, ``f'(x) = f(x - delta)``: the Gaussians'
        means shift by ``delta`` and ``b_k' = b_k - A_k delta``, so every
        learned path is carried along rigidly (the shape is kept; with an
        obstacle, move the obstacle by ``delta`` too).
        ``"attractor"``: keep the mixture where it was learned and only
        move the attractor, ``b_k' = -A_k x_g'``; the motion near the demos
        keeps its local directions and bends towards the new goal.  Only for
        models with ``b_k = -A_k x_g`` (a :class:`~dspolicy.learn.stable.StableDS`).

    Returns
    -------
    MixtureDS
        Same type.  The ``A_k`` are unchanged, so (41) and its margin hold
        and the copy is globally asymptotically stable at ``goal`` whenever
        ``model`` was stable at its own attractor.

    Raises
    ------
    ValueError
        For a goal of the wrong shape or not finite, an unknown mode, or
        ``"attractor"`` on a model whose ``b_k`` are not tied to its goal.
    """
    goal = np.asarray(goal, dtype=float).reshape(-1)
    d = model.n_dims_
    if goal.shape != (d,) or not np.all(np.isfinite(goal)):
        raise ValueError(f"goal must be {d} finite numbers, got {goal.tolist()}")
    if mode not in GOAL_MODES:
        raise ValueError(f"mode must be one of {GOAL_MODES}, got {mode!r}")
    A = np.asarray(model.A_, float)
    if mode == "translate":
        delta = goal - np.asarray(model.attractor_, float)
        return model.with_arrays(means_x=model.means_x_ + delta, b=model.b_ - A @ delta, attractor=goal)
    if not stability.bias_tied(A, model.b_, model.attractor_):
        raise ValueError("mode='attractor' needs b_k = -A_k x_g (a StableDS); use mode='translate'")
    return model.with_arrays(b=-np.einsum("kij,j->ki", A, goal), attractor=goal)


def scaled(model, s):
    """A copy of ``model`` in units scaled by ``s`` (e.g. 1e-3 for mm -> m).

    Positions and velocities scale by ``s``: the means, ``b_k`` and the
    attractor by ``s``, the covariances by ``s^2``.  Every ``A_k`` is
    unchanged (``d(s x)/dt = A (s x) + s b``), so (41) and the margin are
    preserved.  A speed limit ``max_speed`` (section 2.8) scales by ``s``;
    :func:`with_goal` keeps it as it is.

    Raises
    ------
    ValueError
        Unless ``s`` is a positive finite number.
    """
    s = float(s)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"the scale must be a positive number, got {s}")
    out = model.with_arrays(means_x=model.means_x_ * s, covariances_x=model.covariances_x_ * s**2,
                            b=model.b_ * s, attractor=model.attractor_ * s,
                            velocity_covariances=model.velocity_covariances_ * s**2)
    v_max = model.max_speed
    return out if v_max is None else out.set_params(max_speed=v_max * s)  # a speed limit is a velocity
