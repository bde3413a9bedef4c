"""Checks of demonstrations that are not errors: velocities that are mostly noise.

Velocities taken by finite differences of recorded positions amplify the
recording's noise by ``1 / dt``: at 1 kHz, 0.2 mm of position noise is a
velocity noise of some 0.2 m/s, larger than the motion's own speed.  A fit of
such velocities is stable (the stability condition holds whatever the data),
but it reproduces the noise's mean, not the motion.

The measure is the size of a demonstration's velocity changes from one sample
to the next against the velocities themselves,

    r = rms_n |v_{n+1} - v_n| / rms_n |v_n|,

about ``dt |vdot| / |v|`` for a smooth motion (0.01-0.1 for the LASA shapes,
0.2 for a motion sampled 100 times), and ``sqrt(2)`` for white noise through
central differences.  A motion sampled coarsely is rough too (0.77 with 20
samples a demonstration), but its changes go on in the same direction, where
noise's alternate: the correlation of consecutive changes,

    c = sum_n (v_{n+1} - v_n) . (v_{n+2} - v_{n+1}) / (norms),

is near 1 for a motion and -1/4 for white noise.  Where ``r`` is above
:data:`NOISY_VELOCITY_RATIO` (velocity noise about 35% of the speed) and ``c``
below :data:`NOISE_CORRELATION`, :func:`warn_noisy_velocities` warns, and
names the smoothing that removes it (``Demonstrations.smooth``, ``dspolicy fit
--smooth``).
"""

from __future__ import annotations

import logging
import warnings

import numpy as np

from ..exceptions import NoisyVelocityWarning

__all__ = ["NOISY_VELOCITY_RATIO", "NOISE_CORRELATION", "velocity_roughness", "warn_noisy_velocities",
           "smoothing_window"]

logger = logging.getLogger(__name__)

#: the roughness above which the velocities are called noisy (white noise gives sqrt(2))
NOISY_VELOCITY_RATIO = 0.5
#: ... when their consecutive changes are less correlated than this (white noise: -1/4; a motion: near 1)
NOISE_CORRELATION = 0.5


def velocity_roughness(demos, correlation=False):
    """``r`` of each demonstration (see the module's docstring), shape (n_demos,); 0 for a demo at rest.

    Parameters
    ----------
    demos : Demonstrations
    correlation : bool
        Also return ``c``, the correlation of consecutive velocity changes, shape (n_demos,) (1 where
        there are fewer than 4 samples or no change).
    """
    r, c = np.zeros(demos.n_demos), np.ones(demos.n_demos)
    for i in range(demos.n_demos):
        v = np.asarray(demos.trajectory(i)[1], float)  # (n_i, d)
        if len(v) < 3:
            continue
        size = float(np.sqrt(np.mean(np.sum(v**2, axis=1))))
        dv = np.diff(v, axis=0)
        if size > 0:
            r[i] = float(np.sqrt(np.mean(np.sum(dv**2, axis=1)))) / size
        a, b = dv[:-1], dv[1:]
        norm = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        if norm > 0:
            c[i] = float(np.sum(a * b)) / norm
    return (r, c) if correlation else r


def smoothing_window(dt, seconds=0.1):
    """An odd Savitzky-Golay window of about ``seconds`` at the step ``dt``, at least 7 samples."""
    n = max(7, int(round(seconds / float(dt))))
    return n + 1 - n % 2


def warn_noisy_velocities(demos):
    """Warn (:class:`~dspolicy.exceptions.NoisyVelocityWarning`) when the velocities of ``demos`` look like noise
    (roughness above :data:`NOISY_VELOCITY_RATIO`, consecutive changes correlated below :data:`NOISE_CORRELATION`);
    returns the roughness of each demonstration."""
    r, c = velocity_roughness(demos, correlation=True)
    noisy = np.nonzero((r > NOISY_VELOCITY_RATIO) & (c < NOISE_CORRELATION))[0]
    if len(noisy):
        w = smoothing_window(demos.dt)
        msg = (f"{demos.name!r}: the velocities of {len(noisy)} of {demos.n_demos} demonstrations look like noise "
               f"(sample to sample they change by {np.max(r[noisy]):.2g} of their size, a smooth motion by under 0.2); "
               f"smooth the positions first: dspolicy fit --smooth {w}, or Demonstrations.smooth({w}) (a window of 0.1 s)")
        logger.debug(msg)
        warnings.warn(msg, NoisyVelocityWarning, stacklevel=2)
    return r
