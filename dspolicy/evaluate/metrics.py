"""Metrics for learned dynamical systems ``xdot = f(x)``.

The definitions follow the ones behind the published LASA comparisons (the
``ds-opt`` evaluation scripts of Figueroa & Billard):

* :func:`rmse` and :func:`edot` compare predicted and reference
  *velocities* at the demonstration points;
* :func:`dtw_distance` (alias :func:`dtwd`) and :func:`swept_error_area`
  (alias :func:`sea`) compare reproduced and demonstrated *trajectories*;
* :func:`reached_goal`, :func:`first_arrival`, :func:`trim_at_arrival` and
  :func:`converged_fraction` check whether rollouts reach the attractor.

Every function takes NumPy arrays (anything :func:`numpy.asarray` accepts)
and returns Python scalars, except where a 3-D batch of trajectories gives
one result per trajectory.  Input problems (wrong shapes, shape mismatches,
NaN values, empty inputs) raise :class:`dspolicy.exceptions.DataError`,
which is a :class:`ValueError`.
"""

from __future__ import annotations

import numpy as np

from ..exceptions import DataError

__all__ = [
    "rmse",
    "edot",
    "dtw_distance",
    "dtwd",
    "swept_error_area",
    "sea",
    "reached_goal",
    "first_arrival",
    "trim_at_arrival",
    "converged_fraction",
    "outward_fraction",
    "OUTWARD_HINT",
]

#: Added to ``|pred| * |ref|`` in :func:`edot` so that zero vectors give
#: ``cos = 0`` (an error of 1) instead of a division by zero.
EDOT_EPS = 1e-12

#: an :func:`outward_fraction` from which a learned Lyapunov function is worth trying (docs/benchmarks.md,
#: "A learned Lyapunov function": on each of the 18 LASA shapes at or above it, it lowered the training rmse)
OUTWARD_HINT = 0.1

# Upper bound on the number of cost-matrix cells held at once by
# :func:`dtw_distance` (256 KiB of float64 per buffer: cache-sized).
_DTW_CHUNK_CELLS = 1 << 15


# --------------------------------------------------------------------------
# input validation
# --------------------------------------------------------------------------


def _as_float_array(x, name: str, ndim: int | tuple[int, ...], *, finite: bool) -> np.ndarray:
    """Convert ``x`` to a float64 array and check its rank and values.

    Parameters
    ----------
    x : array_like
        The input.
    name : str
        Its name, for error messages.
    ndim : int or tuple of int
        Allowed number(s) of dimensions.
    finite : bool
        If True, reject NaN and +-inf; otherwise reject NaN only.

    Returns
    -------
    numpy.ndarray
        ``x`` as float64.
    """
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name} must be a numeric array: {exc}") from None
    allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if arr.ndim not in allowed:
        want = " or ".join(f"{k}-D" for k in allowed)
        raise DataError(f"{name} must be {want}, got an array of shape {arr.shape}")
    if finite:
        if not np.all(np.isfinite(arr)):
            raise DataError(f"{name} contains NaN or infinite values")
    elif np.isnan(arr).any():
        raise DataError(f"{name} contains NaN values")
    return arr


def _velocity_pair(pred, ref) -> tuple[np.ndarray, np.ndarray]:
    """``pred`` and ``ref`` as finite float arrays of the same shape (n, d), n, d >= 1."""
    p = _as_float_array(pred, "pred", 2, finite=True)
    r = _as_float_array(ref, "ref", 2, finite=True)
    _check_same_shape(p, r, "pred", "ref")
    _check_nonempty(p, "pred")
    return p, r


def _check_same_shape(a: np.ndarray, b: np.ndarray, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise DataError(f"{na} and {nb} must have the same shape, got {a.shape} and {b.shape}")


def _check_nonempty(a: np.ndarray, name: str) -> None:
    if a.shape[0] == 0:
        raise DataError(f"{name} has no samples (shape {a.shape})")
    if a.shape[-1] == 0:
        raise DataError(f"{name} has zero dimensions (shape {a.shape})")


# --------------------------------------------------------------------------
# velocity metrics
# --------------------------------------------------------------------------


def rmse(pred, ref) -> float:
    """Root-mean-square velocity error, averaged over points.

    ``mean_i sqrt(mean_k (pred[i, k] - ref[i, k])**2)``: the RMS over the
    dimensions at each point, then the mean over points (as in ``ds-opt``;
    this is *not* the square root of the global mean).

    Parameters
    ----------
    pred : array_like, shape (n, d)
        Predicted velocities ``f(x_i)``.
    ref : array_like, shape (n, d)
        Reference (demonstrated) velocities.

    Returns
    -------
    float
        The error, in the units of the velocities.

    Raises
    ------
    ValueError
        If the shapes differ or are not 2-D, if ``n == 0`` or ``d == 0``, or
        if an input holds NaN or infinite values.
    """
    p, r = _velocity_pair(pred, ref)
    diff = p - r
    return float(np.mean(np.sqrt(np.mean(diff * diff, axis=1))))


def edot(pred, ref) -> float:
    """Mean direction error ``mean_i |1 - cos(angle(pred_i, ref_i))|``.

    ``cos = pred_i . ref_i / (|pred_i| |ref_i| + eps)`` with
    ``eps = 1e-12`` (:data:`EDOT_EPS`).  The epsilon is a deliberate choice
    for zero vectors: when either vector is zero the cosine is 0 and the
    point contributes an error of 1 (as for orthogonal vectors), instead of
    a NaN.  For non-zero vectors the epsilon changes the cosine by a
    relative ``eps / (|pred_i| |ref_i|)``, negligible at ordinary speeds.

    Parameters
    ----------
    pred : array_like, shape (n, d)
        Predicted velocities.
    ref : array_like, shape (n, d)
        Reference velocities.

    Returns
    -------
    float
        In ``[0, 2]``: 0 for parallel, 1 for orthogonal, 2 for opposite
        velocities.

    Raises
    ------
    ValueError
        If the shapes differ or are not 2-D, if ``n == 0`` or ``d == 0``, or
        if an input holds NaN or infinite values.
    """
    p, r = _velocity_pair(pred, ref)
    dot = np.einsum("ij,ij->i", p, r)
    norms = np.linalg.norm(p, axis=1) * np.linalg.norm(r, axis=1)
    cos = dot / (norms + EDOT_EPS)
    return float(np.mean(np.abs(1.0 - cos)))


def outward_fraction(X, Xdot, goal) -> float:
    """The share of the demonstrated speed that points away from the goal, ``sqrt(mean u_n^2 / mean |xdot_n|^2)``.

    ``u_n = max(0, (x_n - x_g) . xdot_n / |x_n - x_g|)`` is the outward radial speed at sample ``n``.  A field
    that satisfies (41) with ``V = 1/2 |x - x_g|^2`` never moves away from the goal, so at every sample the
    norm of its error is at least ``u_n``, and the RMS of its error norms at least this fraction of the RMS
    speed: the part of the data that no such model can follow (docs/method.md, sections 2.3 and 2.11; not
    directly a bound on :func:`rmse`, a mean of per-point RMS over coordinates).  0 for motions that only
    approach the goal; samples at the goal count ``u_n = 0``.

    Parameters
    ----------
    X, Xdot : array_like, shape (n, d)
        Positions and velocities.
    goal : array_like, shape (d,)

    Returns
    -------
    float
        In ``[0, 1]``; 0 if every velocity is zero.
    """
    x, v = _as_float_array(X, "X", 2, finite=True), _as_float_array(Xdot, "Xdot", 2, finite=True)
    _check_same_shape(x, v, "X", "Xdot")
    _check_nonempty(x, "X")
    g = np.asarray(goal, float)
    if g.shape != (x.shape[1],) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal must be a finite array of shape ({x.shape[1]},), got shape {g.shape}")
    r = x - g
    dist = np.linalg.norm(r, axis=1)
    u = np.maximum(np.einsum("ij,ij->i", r, v), 0.0) / np.where(dist > 0, dist, 1.0)
    ms = float(np.mean(np.sum(v * v, axis=1)))
    return float(np.sqrt(np.mean(u * u) / ms)) if ms > 0 else 0.0


# --------------------------------------------------------------------------
# trajectory metrics
# --------------------------------------------------------------------------


def _check_trajectory_pair(a, b, na: str, nb: str) -> tuple[np.ndarray, np.ndarray]:
    x = _as_float_array(a, na, 2, finite=True)
    y = _as_float_array(b, nb, 2, finite=True)
    _check_nonempty(x, na)
    _check_nonempty(y, nb)
    if x.shape[1] != y.shape[1]:
        raise DataError(
            f"{na} and {nb} must have the same dimension d, got shapes {x.shape} and {y.shape}"
        )
    return x, y


def dtw_distance(a, b) -> float:
    """Dynamic time warping distance between two trajectories.

    Classic unnormalized DTW with Euclidean point cost
    ``c[i, j] = |a_i - b_j|`` and steps ``(i-1, j)``, ``(i, j-1)``,
    ``(i-1, j-1)``::

        D[0, 0] = c[0, 0]
        D[i, j] = c[i, j] + min(D[i-1, j], D[i, j-1], D[i-1, j-1])

    and the result is ``D[n-1, m-1]``, the summed cost along the cheapest
    monotone alignment of all samples of both trajectories.

    Each row is computed at once with a min-plus prefix identity.  With
    ``p_j = min(D[i-1, j], D[i-1, j-1])`` (``D[i-1, -1] = inf``), the row
    recurrence ``D[i, j] = c[i, j] + min(p_j, D[i, j-1])`` unrolls to
    ``D[i, :] = C + minimum.accumulate(p - C_prev)``, where ``C`` is the
    cumulative sum of ``c[i, :]`` and ``C_prev = C - c[i, :]`` its
    exclusive version.  This needs ``min(n, m)`` vectorized row updates of
    length ``max(n, m)`` (DTW is symmetric, so the shorter trajectory
    indexes the rows); the cost matrix is built in chunks of rows, so
    memory stays at ``O((n + m) * d + 2**16)`` floats.  The rounding
    error is absolute, of order ``1e-16`` times a row's total cost.

    Parameters
    ----------
    a : array_like, shape (n, d)
        First trajectory.
    b : array_like, shape (m, d)
        Second trajectory (any number of samples, same ``d``).

    Returns
    -------
    float
        The DTW distance (0 when one trajectory is a time-warped copy of the
        other, e.g. the other with some samples repeated).

    Raises
    ------
    ValueError
        If an input is not 2-D, is empty, the dimensions ``d`` differ, or an
        input holds NaN or infinite values.
    """
    x, y = _check_trajectory_pair(a, b, "a", "b")
    if x.shape[0] > y.shape[0]:
        x, y = y, x  # loop over the shorter trajectory
    n, m = x.shape[0], y.shape[0]
    d = x.shape[1]
    chunk = max(1, min(n, _DTW_CHUNK_CELLS // m))

    prev = np.empty(m)  # D[i-1, :]
    row = np.empty(m)
    first = True
    for start in range(0, n, chunk):
        xs = x[start : start + chunk]
        # c[i, j]^2 coordinate by coordinate: exact (no Gram-expansion
        # cancellation) and without a (chunk, m, d) temporary
        cum = np.subtract.outer(xs[:, 0], y[:, 0])
        cum *= cum
        for k in range(1, d):
            t = np.subtract.outer(xs[:, k], y[:, k])
            t *= t
            cum += t
        np.sqrt(cum, out=cum)
        # C = cumsum(c[i, :]); the exclusive cumsum C_prev is C shifted right
        # by one (C_prev[0] = 0), so c itself is not needed any more
        np.cumsum(cum, axis=1, out=cum)
        for k in range(xs.shape[0]):
            ck = cum[k]
            if first:
                # row 0: D[0, j] = sum_{l <= j} c[0, l]
                row[:] = ck
                first = False
            else:
                # row <- p - C_prev with p_j = min(D[i-1, j], D[i-1, j-1])
                row[0] = prev[0]
                np.minimum(prev[1:], prev[:-1], out=row[1:])
                row[1:] -= ck[:-1]
                np.minimum.accumulate(row, out=row)
                row += ck
            prev, row = row, prev
    return float(prev[m - 1])


#: Alias of :func:`dtw_distance`.
dtwd = dtw_distance


def _resample(traj: np.ndarray, n_out: int) -> np.ndarray:
    """Linearly resample ``traj`` (n, d) to ``n_out`` samples over time [0, 1]."""
    n_in = traj.shape[0]
    if n_in == n_out:
        return traj.copy()
    if n_in == 1:
        return np.repeat(traj, n_out, axis=0)
    t_in = np.linspace(0.0, 1.0, n_in)
    t_out = np.linspace(0.0, 1.0, n_out)
    return np.stack([np.interp(t_out, t_in, traj[:, k]) for k in range(traj.shape[1])], axis=1)


def _triangle_areas(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Areas of the triangles spanned by the rows of ``u`` and ``v`` (any d)."""
    uu = np.einsum("ij,ij->i", u, u)
    vv = np.einsum("ij,ij->i", v, v)
    uv = np.einsum("ij,ij->i", u, v)
    return 0.5 * np.sqrt(np.maximum(uu * vv - uv * uv, 0.0))


def swept_error_area(repro, demo) -> float:
    """Swept error area between a reproduction and its demonstration.

    The reproduction is first time-aligned to the demonstration: both are
    taken to be sampled from start to end, so ``repro`` is linearly
    interpolated over normalized time ``[0, 1]`` to the demo's ``n_d``
    samples, giving ``r_0 .. r_{n_d-1}`` against the demo's ``g_t``.  The
    result is the sum over ``t`` of the area of the quadrilateral
    ``(r_t, r_{t+1}, g_{t+1}, g_t)``, each split into the triangles
    ``(r_t, r_{t+1}, g_{t+1})`` and ``(r_t, g_{t+1}, g_t)`` whose areas
    ``0.5 * sqrt(max(|u|^2 |v|^2 - (u.v)^2, 0))`` are valid in any
    dimension ``d >= 2`` (for a quadrilateral that crosses itself, the two
    triangle areas add; they do not cancel).

    For ``d == 1`` every quadrilateral is degenerate, so the area is
    defined instead as the integral of ``|r - g|`` over normalized time,
    by the trapezoid rule with step ``1 / (n_d - 1)``; this has units of
    length (times unit time), not length squared.

    Parameters
    ----------
    repro : array_like, shape (n_r, d)
        Reproduced trajectory (e.g. a rollout of the learned system from the
        demo's initial point), ``n_r >= 1``.
    demo : array_like, shape (n_d, d)
        Demonstrated trajectory, ``n_d >= 2``.

    Returns
    -------
    float
        The swept area (0 for identical paths with the same timing).

    Raises
    ------
    ValueError
        If an input is not 2-D or is empty, the dimensions ``d`` differ,
        ``n_d < 2``, or an input holds NaN or infinite values.
    """
    r, g = _check_trajectory_pair(repro, demo, "repro", "demo")
    n_d = g.shape[0]
    if n_d < 2:
        raise DataError(f"demo must have at least 2 samples, got shape {g.shape}")
    r = _resample(r, n_d)
    if g.shape[1] == 1:
        err = np.abs(r[:, 0] - g[:, 0])
        return float(np.sum(0.5 * (err[1:] + err[:-1])) / (n_d - 1))
    r0, r1 = r[:-1], r[1:]
    g0, g1 = g[:-1], g[1:]
    a1 = _triangle_areas(r1 - r0, g1 - r0)
    a2 = _triangle_areas(g1 - r0, g0 - r0)
    return float(np.sum(a1) + np.sum(a2))


#: Alias of :func:`swept_error_area`.
sea = swept_error_area


# --------------------------------------------------------------------------
# convergence checks
# --------------------------------------------------------------------------


def _check_goal_problem(traj, goal, tol, ndim) -> tuple[np.ndarray, np.ndarray, float]:
    """Validate a (trajectory, goal, tol) triple; return the distances' inputs.

    NaN in ``traj`` is an error, +-inf is allowed (a diverged rollout simply
    never reaches the goal).
    """
    x = _as_float_array(traj, "traj", ndim, finite=False)
    if x.shape[-1] == 0:
        raise DataError(f"traj has zero dimensions (shape {x.shape})")
    if x.shape[-2] == 0:
        raise DataError(f"traj has no samples (shape {x.shape})")
    gl = _as_float_array(goal, "goal", 1, finite=True)
    if gl.shape[0] != x.shape[-1]:
        raise DataError(
            f"goal must have shape ({x.shape[-1]},) to match traj of shape {x.shape}, "
            f"got {gl.shape}"
        )
    try:
        t = float(tol)
    except (TypeError, ValueError):
        raise DataError(f"tol must be a number, got {tol!r}") from None
    if not np.isfinite(t) or t < 0:
        raise DataError(f"tol must be a finite number >= 0, got {tol!r}")
    return x, gl, t


def _within(x: np.ndarray, goal: np.ndarray, tol: float) -> np.ndarray:
    """Boolean mask ``|x - goal| <= tol`` over the last axis."""
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.linalg.norm(x - goal, axis=-1)
    return d <= tol  # inf (diverged) compares False


def reached_goal(traj, goal, tol):
    """Whether a trajectory comes within ``tol`` of the goal.

    Parameters
    ----------
    traj : array_like, shape (n_steps, d) or (n_traj, n_steps, d)
        One trajectory or a batch.  Infinite values are allowed (they never
        count as arrived); NaN is an error.
    goal : array_like, shape (d,)
        The attractor.
    tol : float
        Euclidean tolerance, ``>= 0`` (``|x_t - goal| <= tol`` counts).

    Returns
    -------
    bool or numpy.ndarray of bool, shape (n_traj,)
        True where any sample is within ``tol`` of ``goal``.

    Raises
    ------
    ValueError
        On a bad rank, a goal of the wrong length, an empty trajectory, NaN,
        or a negative / non-finite ``tol``.
    """
    x, gl, t = _check_goal_problem(traj, goal, tol, (2, 3))
    hit = _within(x, gl, t).any(axis=-1)
    return bool(hit) if x.ndim == 2 else hit


def first_arrival(traj, goal, tol):
    """Index of the first sample within ``tol`` of the goal, or -1.

    Parameters
    ----------
    traj : array_like, shape (n_steps, d) or (n_traj, n_steps, d)
        One trajectory or a batch.  Infinite values are allowed; NaN is an
        error.
    goal : array_like, shape (d,)
        The attractor.
    tol : float
        Euclidean tolerance, ``>= 0``.

    Returns
    -------
    int or numpy.ndarray of int, shape (n_traj,)
        The first index ``t`` with ``|x_t - goal| <= tol``; -1 where the
        trajectory never arrives.

    Raises
    ------
    ValueError
        As for :func:`reached_goal`.
    """
    x, gl, t = _check_goal_problem(traj, goal, tol, (2, 3))
    mask = _within(x, gl, t)
    idx = np.argmax(mask, axis=-1)
    idx = np.where(mask.any(axis=-1), idx, -1).astype(np.int64)
    return int(idx) if x.ndim == 2 else idx


def trim_at_arrival(traj, goal, tol) -> np.ndarray:
    """Cut a trajectory after its first sample within ``tol`` of the goal.

    Parameters
    ----------
    traj : array_like, shape (n_steps, d)
        One trajectory.
    goal : array_like, shape (d,)
        The attractor.
    tol : float
        Euclidean tolerance, ``>= 0``.

    Returns
    -------
    numpy.ndarray, shape (k, d)
        ``traj[:first_arrival + 1]`` (float64), or all of ``traj`` when it
        never arrives.

    Raises
    ------
    ValueError
        As for :func:`reached_goal`, and if ``traj`` is not 2-D.
    """
    x, gl, t = _check_goal_problem(traj, goal, tol, 2)
    k = first_arrival(x, gl, t)
    return x.copy() if k < 0 else x[: k + 1].copy()


def converged_fraction(trajs, goal, tol) -> float:
    """Fraction of trajectories that reach the goal within ``tol``.

    Parameters
    ----------
    trajs : array_like, shape (n_traj, n_steps, d)
        A batch of rollouts, ``n_traj >= 1``.  Infinite values are allowed
        (a diverged rollout has not converged); NaN is an error.
    goal : array_like, shape (d,)
        The attractor.
    tol : float
        Euclidean tolerance, ``>= 0``.

    Returns
    -------
    float
        In ``[0, 1]``.

    Raises
    ------
    ValueError
        As for :func:`reached_goal`, if ``trajs`` is not 3-D, or if
        ``n_traj == 0``.
    """
    x, gl, t = _check_goal_problem(trajs, goal, tol, 3)
    if x.shape[0] == 0:
        raise DataError(f"trajs holds no trajectories (shape {x.shape})")
    return float(np.mean(reached_goal(x, gl, t)))
