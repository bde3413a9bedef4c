"""The container of demonstrated trajectories, :class:`Demonstrations`.

Notation: ``n_demos`` demonstrations of ``n_i`` samples each (the *valid* part of demo ``i``), in ``d``
dimensions; ``n_steps = max_i n_i``.  Arrays are padded to ``n_steps`` by holding the end point with velocity 0,
and the padded times continue with the demo's median step.  Every constructor goes through one path,
:meth:`Demonstrations._build`, which takes the valid parts as lists, checks them and pads them once.

Units are whatever the user's data uses (LASA: millimetres, mm/s, seconds).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..exceptions import DataError, OutlierDemoWarning

__all__ = ["Demonstrations", "MIN_SAMPLES", "OUTLIER_FRACTION", "MAX_ABS_VALUE", "size_text"]

logger = logging.getLogger(__name__)

#: Fewest samples a demonstration may have.
MIN_SAMPLES = 3

#: A demo whose end point is farther than this fraction of the bounding-box
#: diagonal from the median end point triggers :class:`OutlierDemoWarning`.
OUTLIER_FRACTION = 0.1

#: The largest magnitude of a position, velocity, time or goal coordinate
#: (docs/data_format.md, "Validation").  Up to it, every quantity computed
#: from the data stays far from float64 overflow (1.8e308): differences,
#: squares and covariances, summed over a billion samples, stay below 1e34,
#: and a difference of two values is still resolved to about 1e-4.  A cell
#: of 1e308 instead overflows in its first difference or square, and would
#: surface later as "all velocities are zero", NaN or a failed fit.  Larger
#: values nearly always mean a unit mistake or a corrupt value: rescale the
#: data (:meth:`Demonstrations.scaled`), or subtract an offset (the start
#: time from time stamps).
MAX_ABS_VALUE = 1e12

#: Velocities are "all zero" when every speed is below this fraction of the
#: data's position scale divided by its duration.
_ZERO_VELOCITY_RTOL = 1e-10


def _readonly(a):
    a.setflags(write=False)
    return a


def as_float_array(a, what):
    """``a`` as a new float64 array; DataError naming ``what`` if it cannot be read."""
    try:
        return np.array(a, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as e:
        raise DataError(f"{what} could not be read as a float array: {e}") from None


def finite_difference(pos, t):
    """Velocities of one demo, (n, d) positions and (n,) times -> (n, d): second-order central differences
    inside, second-order one-sided differences at both ends (``np.gradient(..., edge_order=2)``)."""
    return np.gradient(pos, t, axis=0, edge_order=2 if pos.shape[0] >= 3 else 1)


def size_text(demos) -> str:
    """``"7 demos x 1000 samples, 2-D"``; uneven: ``"6 demos of 6000-10000 samples (48000 in all), 3-D"``."""
    lo, hi = int(demos.lengths.min()), int(demos.lengths.max())
    n = f"x {hi} samples" if lo == hi else f"of {lo}-{hi} samples ({int(demos.lengths.sum())} in all)"
    return f"{demos.n_demos} demos {n}, {demos.n_dims}-D"


def _times_from_dt(dt, n):
    try:
        dt_f = float(dt)
    except (TypeError, ValueError):
        raise DataError(f"dt must be a number, got {dt!r}") from None
    if not (math.isfinite(dt_f) and 0 < dt_f <= MAX_ABS_VALUE):
        raise DataError(f"dt must be a positive finite number of at most {MAX_ABS_VALUE:g}, got {dt!r}")
    return np.arange(n, dtype=np.float64) * dt_f


def _pad(parts, n_steps, fill):
    """Stack per-demo arrays (n_i, ...) into (n_demos, n_steps, ...), padding with ``fill(part, n_pad)``."""
    out = np.empty((len(parts), n_steps) + parts[0].shape[1:])
    for i, p in enumerate(parts):
        out[i, : len(p)] = p
        out[i, len(p):] = fill(p, n_steps - len(p))
    return out


def check_bounded(a, what):
    """DataError naming the first entry of ``a`` above :data:`MAX_ABS_VALUE` in magnitude (``a`` finite).

    ``what`` describes the array, e.g. ``"demo 2 positions"``; for a 2-D
    array the message names the sample and the coordinate.
    """
    big = np.abs(a) > MAX_ABS_VALUE
    if np.any(big):
        idx = np.unravel_index(int(np.argmax(big)), a.shape)
        one = (f" at sample {idx[0]}" if what.endswith("times") else f" in coordinate {idx[0] + 1}") if len(idx) == 1 else ""
        at = f" at sample {idx[0]}, coordinate {idx[1] + 1}" if len(idx) == 2 else one
        raise DataError(f"{what}: value {float(a[idx])!r}{at} is too large; values must be at most "
                        f"{MAX_ABS_VALUE:g} in magnitude (rescale the data, or subtract an offset)")


def _check_demo(i, p, t):
    if p.shape[0] < MIN_SAMPLES:
        raise DataError(f"demo {i} has only {p.shape[0]} samples; at least {MIN_SAMPLES} are needed")
    if not np.all(np.isfinite(p)):
        raise DataError(f"demo {i} contains NaN or inf in its positions")
    if not np.all(np.isfinite(t)):
        raise DataError(f"demo {i} contains NaN or inf in its times")
    check_bounded(p, f"demo {i} positions")
    check_bounded(t, f"demo {i} times")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise DataError(f"demo {i}: times must be strictly increasing, but t[{k}]={t[k]:g} "
                        f"<= t[{k - 1}]={t[k - 1]:g}")


def _check_time_args(dt, times):
    if (dt is None) == (times is None):
        raise DataError("give either dt (a constant time step) or times" if dt is None else "give dt or times, not both")


def _lengths(lengths, n_demos, n_steps):
    if lengths is None:
        return np.full(n_demos, n_steps, dtype=np.int64)
    raw = np.asarray(lengths)
    if raw.shape != (n_demos,):
        raise DataError(f"lengths must have shape ({n_demos},), got {raw.shape}")
    if raw.dtype.kind not in "iu":
        if not (raw.dtype.kind == "f" and np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))):
            raise DataError(f"lengths must be integers, got dtype {raw.dtype}")
    lens = raw.astype(np.int64)
    for i, n in enumerate(lens):
        if n > n_steps:
            raise DataError(f"demo {i} has length {n} but positions have only {n_steps} steps")
        if n < MIN_SAMPLES:
            raise DataError(f"demo {i} has only {n} samples; at least {MIN_SAMPLES} are needed")
    return lens


def _parts_of_arrays(positions, velocities, dt, times, lengths):
    """The valid parts ``(P, V, T)`` of padded arrays (the arguments of ``Demonstrations``)."""
    pos = as_float_array(positions, "positions")
    if pos.ndim != 3:
        raise DataError(
            f"positions must be a 3-D array (n_demos, n_steps, d), got shape {pos.shape}; "
            "for one demo of shape (n, d) pass positions[None], for ragged demos "
            "use Demonstrations.from_list")
    n_demos, n_steps, d = pos.shape
    if n_demos == 0:
        raise DataError("no demonstrations (n_demos is 0)")
    if d == 0:
        raise DataError("positions have 0 dimensions; need d >= 1")
    lens = _lengths(lengths, n_demos, n_steps)
    _check_time_args(dt, times)
    if dt is not None:
        tt = np.broadcast_to(_times_from_dt(dt, n_steps), (n_demos, n_steps))
    else:
        tt = as_float_array(times, "times")
        if tt.ndim == 1 and tt.shape[0] != n_steps:
            raise DataError(f"times has {tt.shape[0]} samples but positions have {n_steps} steps")
        if tt.ndim == 1:
            tt = np.broadcast_to(tt, (n_demos, n_steps))
        elif tt.shape != (n_demos, n_steps):
            raise DataError(f"times must have shape ({n_demos}, {n_steps}) or ({n_steps},), got {tt.shape}")
    vel = None
    if velocities is not None:
        vel = as_float_array(velocities, "velocities")
        if vel.shape != pos.shape:
            raise DataError(f"velocities have shape {vel.shape} but positions have shape {pos.shape}")
    P = [pos[i, :n] for i, n in enumerate(lens)]
    V = None if vel is None else [vel[i, :n] for i, n in enumerate(lens)]
    return P, V, [tt[i, :n] for i, n in enumerate(lens)]


def _per_demo(items, P, what):
    """One velocity (n_i, d) or time (n_i,) array per demo of ``P``, checked against it."""
    items = list(items)
    if len(items) != len(P):
        raise DataError(f"got {len(items)} {what} arrays for {len(P)} demos")
    out = []
    for i, item in enumerate(items):
        a = as_float_array(item, f"demo {i} {what}s")
        if what == "velocity" and a.shape != P[i].shape:
            raise DataError(f"demo {i}: velocities have shape {a.shape} but positions have shape {P[i].shape}")
        if what == "time" and a.shape != (len(P[i]),):
            raise DataError(f"demo {i}: times must have shape ({len(P[i])},), got {a.shape}")
        out.append(a)
    return out


def _parts_of_lists(positions, velocities, dt, times):
    """The parts ``(P, V, T)`` of ragged lists (the arguments of ``Demonstrations.from_list``)."""
    if isinstance(positions, np.ndarray) and positions.ndim == 3:
        positions = list(positions)
    try:
        items = list(positions)
    except TypeError:
        raise DataError("positions must be a list of (n_i, d) arrays") from None
    if not items:
        raise DataError("no demonstrations (empty list)")
    P = []
    for i, p in enumerate(items):
        a = as_float_array(p, f"demo {i} positions")
        if a.ndim != 2:
            raise DataError(f"demo {i}: positions must be a 2-D array (n_i, d), got shape {a.shape}"
                            + ("; use a.reshape(-1, 1) for 1-D data" if a.ndim == 1 else ""))
        if a.shape[0] < MIN_SAMPLES:
            raise DataError(f"demo {i} has only {a.shape[0]} samples; at least {MIN_SAMPLES} are needed")
        if P and a.shape[1] != P[0].shape[1]:
            raise DataError(f"demo {i} has {a.shape[1]} dimensions but demo 0 has {P[0].shape[1]}")
        P.append(a)
    V = None if velocities is None else _per_demo(velocities, P, "velocity")
    _check_time_args(dt, times)
    T = [_times_from_dt(dt, len(p)) for p in P] if dt is not None else _per_demo(times, P, "time")
    return P, V, T


def _checked_fields(P, V, T, goal):
    """Check the valid parts (V: a list with None entries for finite differences, or None) and pad them once.

    Returns the padded ``positions``, ``velocities``, ``times``, and
    ``lengths`` and ``goal``, as a dict of new arrays.
    """
    P = [np.asarray(p, np.float64) for p in P]
    T = [np.asarray(t, np.float64) for t in T]
    for i, (p, t) in enumerate(zip(P, T, strict=True)):
        _check_demo(i, p, t)
    V = [None] * len(P) if V is None else list(V)
    for i, v in enumerate(V):
        if v is None:
            with np.errstate(all="ignore"):  # steps too small overflow: refused below
                v = V[i] = finite_difference(P[i], T[i])
            if not (np.all(np.isfinite(v)) and np.all(np.abs(v) <= MAX_ABS_VALUE)):
                raise DataError(f"demo {i}: the velocities computed from its positions and times exceed "
                                f"{MAX_ABS_VALUE:g} in magnitude; the time steps are too small for the positions "
                                "(check the units of t)")
        elif not np.all(np.isfinite(v)):
            raise DataError(f"demo {i} contains NaN or inf in its velocities")
        else:
            check_bounded(v, f"demo {i} velocities")
    vmax = max(float(np.max(np.abs(v))) for v in V)
    xmax = max(float(np.max(np.abs(p))) for p in P)
    duration = max(float(t[-1] - t[0]) for t in T)
    # speeds below RTOL x (position scale / duration), written without a division (all factors are bounded)
    if vmax == 0.0 or vmax * duration <= _ZERO_VELOCITY_RTOL * xmax:
        raise DataError("all velocities are zero: there is no motion to learn")
    d = P[0].shape[1]
    if goal is None:
        g = np.array([p[-1] for p in P]).mean(axis=0)
    else:
        g = as_float_array(goal, "goal")
        if g.shape != (d,):
            raise DataError(f"goal must have shape ({d},) to match the data's {d} dimensions, "
                            f"got shape {np.shape(goal)}")
        if not np.all(np.isfinite(g)):
            raise DataError("goal contains NaN or inf")
        check_bounded(g, "goal")
    n_steps = max(len(p) for p in P)
    return {
        "positions": _pad(P, n_steps, lambda p, k: p[-1]),
        "velocities": _pad(V, n_steps, lambda v, k: 0.0),
        "times": _pad(T, n_steps, lambda t, k: t[-1] + float(np.median(np.diff(t))) * np.arange(1, k + 1)),
        "lengths": np.array([len(p) for p in P], dtype=np.int64),
        "goal": g,
    }


@dataclass(frozen=True, init=False, eq=False, repr=False)
class Demonstrations:
    """A set of demonstrated trajectories converging to a goal.

    Ragged demonstrations are padded to the longest one by repeating their
    last sample (with velocity 0); ``lengths`` records the true lengths, and
    every method looks only at the valid part.  All arrays are read-only and
    all methods return new objects.

    Parameters
    ----------
    positions : array_like (n_demos, n_steps, d)
        Positions.  For one demonstration of shape (n, d) pass
        ``positions[None]``; for ragged data use :meth:`from_list`.
    velocities : array_like (n_demos, n_steps, d), optional
        Velocities.  If None they are computed from the positions by finite
        differences (second order, using each demo's times).
    dt : float, optional
        Constant time step in seconds.  Give exactly one of ``dt`` and
        ``times``.
    times : array_like (n_demos, n_steps) or (n_steps,), optional
        Sample times of each demo (strictly increasing within a demo); a 1-D
        array is shared by all demos.
    goal : array_like (d,), optional
        The attractor.  Defaults to the mean of the demos' end points (the
        last valid sample of each).
    name : str
        A label, e.g. the LASA shape name.
    lengths : array_like of int (n_demos,), optional
        True length of each demo (default: ``n_steps`` for all).  Samples
        past a demo's length are ignored and replaced by padding.

    Attributes
    ----------
    positions : ndarray (n_demos, n_steps, d)
    velocities : ndarray (n_demos, n_steps, d)
    times : ndarray (n_demos, n_steps)
        The padded part continues with the demo's median time step.
    lengths : ndarray of int (n_demos,)
    goal : ndarray (d,)
    name : str

    Raises
    ------
    DataError
        NaN or inf in the valid data, a value above :data:`MAX_ABS_VALUE`
        (1e12) in magnitude, a demo with fewer than 3 samples,
        wrong array ranks or shapes, non-increasing times, all velocities
        zero, a goal of the wrong dimension, or neither/both of ``dt`` and
        ``times``.

    Warns
    -----
    OutlierDemoWarning
        If a demo ends farther than 0.1 x the bounding-box diagonal of the
        data from the median end point (only when there are 2 or more demos).
    """

    positions: np.ndarray
    velocities: np.ndarray
    times: np.ndarray
    lengths: np.ndarray
    goal: np.ndarray
    name: str

    def __init__(self, positions, velocities=None, *, dt=None, times=None, goal=None, name="demonstrations",
                 lengths=None):
        self._build(*_parts_of_arrays(positions, velocities, dt, times, lengths), goal, name, warn=True)

    # -- the one construction path -------------------------------------------------

    def _build(self, P, V, T, goal, name, warn):
        """Check the valid parts, pad them once, set the attributes.

        ``P`` and ``T`` are lists of (n_i, d) and (n_i,) arrays; ``V`` a list
        of (n_i, d) arrays or None entries (finite differences), or None.
        """
        for key, value in _checked_fields(P, V, T, goal).items():
            object.__setattr__(self, key, _readonly(value))
        if not isinstance(name, str):
            raise DataError(f"name must be a string, got {type(name).__name__}")
        object.__setattr__(self, "name", name)
        if warn:
            self._warn_outliers()

    @classmethod
    def _from_parts(cls, P, V, T, goal, name):
        """A new object from per-demo valid parts (the methods' path; no outlier warning)."""
        obj = cls.__new__(cls)
        obj._build(P, V, T, goal, name, warn=False)
        return obj

    def _warn_outliers(self):
        if self.n_demos < 2:
            return
        ends = self.end_points
        X, _ = self.stacked()
        diag = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
        threshold = OUTLIER_FRACTION * diag
        dist = np.linalg.norm(ends - np.median(ends, axis=0), axis=1)
        for i in np.nonzero(dist > threshold)[0]:
            msg = (f"demo {i} ends {dist[i]:.3g} from the median end point of {self.name!r} (threshold "
                   f"{threshold:.3g} = {OUTLIER_FRACTION} x the bounding-box diagonal); check it, or drop it "
                   "with select()")
            logger.debug(msg)
            warnings.warn(msg, OutlierDemoWarning, stacklevel=4)

    @classmethod
    def from_list(cls, positions: Sequence, velocities: Sequence | None = None, dt=None, times=None, goal=None,
                  name="demonstrations"):
        """Build from ragged demonstrations.

        Parameters
        ----------
        positions : sequence of array_like (n_i, d)
            One 2-D array per demo; lengths may differ, dimensions may not.
        velocities : sequence of array_like (n_i, d), optional
            Matching velocities; finite differences if None.
        dt : float, optional
            Constant time step (give exactly one of ``dt`` and ``times``).
        times : sequence of array_like (n_i,), optional
            Per-demo strictly increasing times.
        goal : array_like (d,), optional
            Defaults to the mean of the end points.
        name : str

        Returns
        -------
        Demonstrations
            Padded to the longest demo, with ``lengths`` set.
        """
        obj = cls.__new__(cls)
        obj._build(*_parts_of_lists(positions, velocities, dt, times), goal, name, warn=True)
        return obj

    # -- properties ----------------------------------------------------

    @property
    def n_demos(self) -> int:
        """Number of demonstrations."""
        return int(self.positions.shape[0])

    @property
    def n_steps(self) -> int:
        """Padded length (the longest demo's length)."""
        return int(self.positions.shape[1])

    @property
    def n_dims(self) -> int:
        """Dimension ``d`` of the state."""
        return int(self.positions.shape[2])

    @property
    def dt(self) -> float:
        """Median time step over the valid samples of all demos (seconds)."""
        return float(np.median(np.concatenate([np.diff(t) for t in self._parts()[2]])))

    @property
    def end_points(self) -> np.ndarray:
        """Last valid sample of each demo, ndarray (n_demos, d)."""
        return self.positions[np.arange(self.n_demos), self.lengths - 1].copy()

    def __len__(self) -> int:
        return self.n_demos

    def __repr__(self) -> str:
        return (f"Demonstrations(name={self.name!r}, n_demos={self.n_demos}, n_steps={self.n_steps}, "
                f"n_dims={self.n_dims}, lengths={self.lengths.min()}..{self.lengths.max()}, dt={self.dt:.4g})")

    # -- access --------------------------------------------------------

    def _parts(self, idx=None):
        """The valid parts ``(positions, velocities, times)`` as lists, of all demos or of ``idx``."""
        idx = range(self.n_demos) if idx is None else idx
        return tuple([a[i, : self.lengths[i]] for i in idx] for a in (self.positions, self.velocities, self.times))

    def trajectory(self, i):
        """The valid part of demo ``i`` (negative indices count from the end).

        Returns
        -------
        positions : ndarray (n_i, d)
        velocities : ndarray (n_i, d)
        times : ndarray (n_i,)
            Writable copies.
        """
        if not isinstance(i, (int, np.integer)) or isinstance(i, bool):
            raise DataError(f"demo index must be an integer, got {i!r}")
        if not -self.n_demos <= i < self.n_demos:
            raise DataError(f"demo index {i} out of range for {self.n_demos} demos")
        return tuple(a[0].copy() for a in self._parts([int(i) % self.n_demos]))

    def stacked(self):
        """All valid samples of all demos, concatenated in demo order.

        Returns
        -------
        X : ndarray (N, d)
            Positions, ``N = lengths.sum()``.
        Xdot : ndarray (N, d)
            Velocities.
        """
        P, V, _ = self._parts()
        return np.concatenate(P), np.concatenate(V)

    # -- transformations ----------------------------------------------

    def shift_to_goal(self):
        """Translate so that the goal is the origin (velocities and times unchanged)."""
        P, V, T = self._parts()
        return self._from_parts([p - self.goal for p in P], V, T, np.zeros(self.n_dims), self.name)

    def scaled(self, s):
        """Positions, velocities and the goal multiplied by ``s`` (e.g. 1e-3 for mm -> m); times unchanged."""
        s = float(s)
        if not (math.isfinite(s) and s > 0):
            raise DataError(f"the scale must be a positive number, got {s}")
        P, V, T = self._parts()
        return self._from_parts([p * s for p in P], [v * s for v in V], T, self.goal * s, self.name)

    def with_finite_difference_velocities(self):
        """The same positions and times, velocities recomputed by second-order finite differences."""
        P, _, T = self._parts()
        return self._from_parts(P, None, T, self.goal, self.name)

    def smooth(self, window=11, polyorder=3):
        """Savitzky-Golay smoothing of the positions, then finite differences.

        Parameters
        ----------
        window : int
            Odd window length in samples, ``> polyorder``.  Shrunk (to the
            largest odd number that fits) for demos shorter than it.
        polyorder : int
            Polynomial order; lowered to ``window - 1`` where the window was
            shrunk below it.
        """
        if not isinstance(window, (int, np.integer)) or window < 1 or window % 2 == 0:
            raise DataError(f"window must be an odd positive integer, got {window!r}")
        if not isinstance(polyorder, (int, np.integer)) or polyorder < 0:
            raise DataError(f"polyorder must be a non-negative integer, got {polyorder!r}")
        if window <= polyorder:
            raise DataError(f"window ({window}) must be larger than polyorder ({polyorder})")
        import scipy.signal  # deferred: 1 s to import, and only smoothing needs it

        P, _, T = self._parts()
        out = []
        for p in P:
            n = p.shape[0]
            w = min(int(window), n if n % 2 == 1 else n - 1)
            out.append(scipy.signal.savgol_filter(p, w, min(int(polyorder), w - 1), axis=0) if w > 1 else p.copy())
        return self._from_parts(out, None, T, self.goal, self.name)

    def subsample(self, step):
        """Keep every ``step``-th sample of each demo, starting with sample 0.

        The final sample is kept only if it falls on the grid; the goal is
        kept.  DataError if a demo would keep fewer than 3 samples.
        """
        if not isinstance(step, (int, np.integer)) or isinstance(step, bool) or step < 1:
            raise DataError(f"step must be an integer >= 1, got {step!r}")
        s = int(step)
        P, V, T = self._parts()
        for i, p in enumerate(P):
            m = -(-p.shape[0] // s)
            if m < MIN_SAMPLES:  # the largest step that keeps MIN_SAMPLES of the shortest demo
                raise DataError(f"a step of {step} leaves demo {i} ({p.shape[0]} samples) with only {m}; at least {MIN_SAMPLES} "
                                f"are needed: use a step of at most {(min(len(q) for q in P) - 1) // (MIN_SAMPLES - 1)}")
        return self._from_parts([p[::s] for p in P], [v[::s] for v in V], [t[::s] for t in T], self.goal, self.name)

    def trim_rest(self, speed_tol=None):
        """Remove the resting tail of each demo.

        Trailing samples whose speed is below ``speed_tol`` (data units per
        second; default 1% of each demo's maximum speed) are dropped, but the
        final sample (the end point) is always kept, with its original time
        and velocity, and at least 3 samples remain.
        """
        if speed_tol is not None:
            try:
                tol_f = float(speed_tol)
            except (TypeError, ValueError):
                raise DataError(f"speed_tol must be a number, got {speed_tol!r}") from None
            if not (math.isfinite(tol_f) and tol_f >= 0):
                raise DataError(f"speed_tol must be a non-negative number, got {speed_tol!r}")
        parts = ([], [], [])
        for i, (p, v, t) in enumerate(zip(*self._parts(), strict=True)):
            n = p.shape[0]
            speed = np.linalg.norm(v, axis=1)
            tol = 0.01 * float(speed.max()) if speed_tol is None else tol_f
            moving = np.nonzero(speed[: n - 1] >= tol)[0]
            k = max(int(moving[-1]) if moving.size else -1, MIN_SAMPLES - 2)
            keep = np.r_[np.arange(k + 1), n - 1]
            if keep.size < n:
                logger.debug("trim_rest: demo %d: %d -> %d samples", i, n, keep.size)
            for out, a in zip(parts, (p, v, t), strict=True):
                out.append(a[keep])
        return self._from_parts(*parts, self.goal, self.name)

    def select(self, indices):
        """A subset of the demos (e.g. a train/test split), in the given order; goal kept.

        ``indices``: an int, a sequence of ints, or a boolean mask (n_demos,).
        """
        idx = np.atleast_1d(np.asarray(indices))
        if idx.dtype == bool:
            if idx.shape != (self.n_demos,):
                raise DataError(f"a boolean mask must have shape ({self.n_demos},), got {idx.shape}")
            idx = np.nonzero(idx)[0]
        elif idx.size and idx.dtype.kind not in "iu":
            raise DataError(f"indices must be integers, got {indices!r}")
        if idx.ndim != 1:
            raise DataError(f"indices must be 1-D, got shape {idx.shape}")
        if idx.size == 0:
            raise DataError("select() needs at least one demo")
        bad = idx[(idx < -self.n_demos) | (idx >= self.n_demos)]
        if bad.size:
            raise DataError(f"demo index {int(bad[0])} out of range for {self.n_demos} demos")
        return self._from_parts(*self._parts((idx.astype(np.int64) % self.n_demos).tolist()), self.goal,
                                self.name)
