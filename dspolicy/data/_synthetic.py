"""Synthetic demonstrations: curved reaching motions in any dimension, with exact velocities."""

from __future__ import annotations

import math

import numpy as np

from ..exceptions import DataError
from .demonstrations import MIN_SAMPLES, Demonstrations, as_float_array

__all__ = ["make_synthetic"]


def make_synthetic(
    n_demos: int = 5,
    n_steps: int = 200,
    d: int = 3,
    dt: float = 0.01,
    noise: float = 0.0,
    seed: int = 0,
    goal=None,
) -> Demonstrations:
    """Curved reaching motions toward a goal, in any dimension.

    The demos follow the globally stable nonlinear system::

        e = x - goal
        edot = -k e + w0 |e| J e

    where ``J`` rotates the first two coordinates (``J e = (-e2, e1, 0,
    ...)``; nothing for ``d = 1``).  The rotation is orthogonal to ``e``, so
    ``|e(t)| = |e(0)| exp(-k t)`` exactly (``V = |e|^2`` is a Lyapunov
    function), and it fades near the goal; the paths are arcs that turn by
    about ``w0 |e(0)| / k`` = 2 rad.  The system is solved in closed form,
    so the velocities are exact.  ``k = 8 / ((n_steps - 1) dt)``, so the last
    sample is within ``exp(-8)`` (3.4e-4) of the start distance from the
    goal.

    Starts lie at distance 0.85..1.15 from the goal, in directions spread
    over a cap of half-angle about 35 degrees around a common direction.

    Parameters
    ----------
    n_demos : int
        ``>= 1``.
    n_steps : int
        ``>= 3``.
    d : int
        Dimension, ``>= 1``.
    dt : float
        Time step (s), ``> 0``.
    noise : float
        Standard deviation of Gaussian noise added to the positions (data
        units); when ``> 0`` the velocities are finite differences of the
        noisy positions.
    seed : int
        Seed for ``np.random.default_rng``; the output is deterministic.
    goal : array_like (d,), optional
        Defaults to the origin.

    Returns
    -------
    Demonstrations
        positions (n_demos, n_steps, d), name ``"synthetic-<d>d"``, goal set
        to ``goal`` (not the mean of the end points).
    """
    for label, v, lo in (("n_demos", n_demos, 1), ("n_steps", n_steps, MIN_SAMPLES), ("d", d, 1)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
            raise DataError(f"{label} must be an integer >= {lo}, got {v!r}")
    number = (int, float, np.floating, np.integer)
    if isinstance(dt, bool) or not (isinstance(dt, number) and math.isfinite(dt) and dt > 0):
        raise DataError(f"dt must be a positive number, got {dt!r}")
    if isinstance(noise, bool) or not (
        isinstance(noise, number) and math.isfinite(noise) and noise >= 0
    ):
        raise DataError(f"noise must be a non-negative number, got {noise!r}")
    g = np.zeros(d) if goal is None else as_float_array(goal, "goal").reshape(-1)
    if g.shape != (d,) or not np.all(np.isfinite(g)):
        raise DataError(f"goal must be a finite array of shape ({d},), got {np.shape(goal)}")

    rng = np.random.default_rng(seed)
    n_steps, d, n_demos = int(n_steps), int(d), int(n_demos)
    T = (n_steps - 1) * float(dt)
    k = 8.0 / T
    w0 = 2.0 * k
    t = np.arange(n_steps) * float(dt)

    # common start direction: mostly along +x1, a little along the others
    u0 = np.ones(d)
    u0[0] = 2.0
    u0 /= np.linalg.norm(u0)
    max_angle = np.deg2rad(35.0)

    pos = np.empty((n_demos, n_steps, d))
    vel = np.empty((n_demos, n_steps, d))
    decay = np.exp(-k * t)  # (n_steps,)
    for i in range(n_demos):
        r0 = rng.uniform(0.85, 1.15)
        if d == 1:
            u = u0
        else:
            z = rng.normal(size=d)
            z -= (z @ u0) * u0
            nz = np.linalg.norm(z)
            z = z / nz if nz > 1e-12 else np.roll(u0, 1)
            ang = max_angle * np.sqrt(rng.uniform())  # uniform-ish over the cap
            u = np.cos(ang) * u0 + np.sin(ang) * z
        e0 = r0 * u
        theta = (w0 * r0 / k) * (1.0 - decay)  # (n_steps,)
        e = np.repeat(e0[None, :], n_steps, axis=0) * decay[:, None]
        if d >= 2:
            c, s = np.cos(theta), np.sin(theta)
            a, b = e0[0], e0[1]
            e[:, 0] = decay * (c * a - s * b)
            e[:, 1] = decay * (s * a + c * b)
        edot = -k * e
        if d >= 2:
            speed_rot = w0 * np.linalg.norm(e, axis=1)
            edot[:, 0] += -speed_rot * e[:, 1]
            edot[:, 1] += speed_rot * e[:, 0]
        pos[i] = g + e
        vel[i] = edot

    velocities = vel
    if noise > 0:
        pos = pos + rng.normal(scale=float(noise), size=pos.shape)
        velocities = None  # finite differences of the noisy positions
    return Demonstrations(pos, velocities, dt=float(dt), goal=g, name=f"synthetic-{d}d")

