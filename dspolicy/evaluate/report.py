"""How well a fitted model reproduces its demonstrations: the report of ``dspolicy fit`` (``metrics.json``)."""

from __future__ import annotations

import numpy as np

from . import metrics

__all__ = ["reproduction_settings", "fit_report", "DTW_MAX_CELLS", "dtw_stride", "bounded_dtw"]

#: DTW of a reproduction against its demonstration is exact up to this many cells (n m, about 0.3 s);
#: longer pairs are compared on every s-th sample of both (:func:`dtw_stride`)
DTW_MAX_CELLS = 10_000_000


def dtw_stride(n, m, max_cells=DTW_MAX_CELLS):
    """The stride ``s`` that brings a DTW of ``n`` against ``m`` samples to at most ``max_cells`` cells.

    ``s = 1`` (exact) when ``n m <= max_cells``, else ``ceil(sqrt(n m / max_cells))``; the distance is then
    ``s`` times the DTW of every ``s``-th sample of both (their last samples kept), an approximation of the
    sum over all samples (each kept sample stands for ``s`` of them): a long recording (1 kHz) is scored in
    a fraction of a second instead of minutes, as the cost of an exact DTW grows as ``n m``.
    """
    return 1 if n * m <= max_cells else int(np.ceil(np.sqrt(n * m / max_cells)))


def _strided(a, s):
    """Every ``s``-th row of ``a`` (n, d), and its last row."""
    if s == 1:
        return a
    return a[::s] if (len(a) - 1) % s == 0 else np.vstack([a[::s], a[-1:]])


def bounded_dtw(a, b, max_cells=DTW_MAX_CELLS):
    """DTW distance of ``a`` (n, d) and ``b`` (m, d): exact up to ``max_cells`` cells, else ``s`` times that of
    every ``s``-th sample of both (``s``: :func:`dtw_stride`)."""
    s = dtw_stride(len(a), len(b), max_cells)
    return s * metrics.dtw_distance(_strided(a, s), _strided(b, s))


def reproduction_settings(demos):
    """Integration step, horizon and arrival tolerance for reproducing ``demos``.

    ``dt`` is the demonstrations' median step, the horizon three times their
    length, and the tolerance 1% of the diagonal of their bounding box.

    Returns
    -------
    dt : float
    n_steps : int
    tol : float
    """
    X, _ = demos.stacked()
    extent = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0))) or 1.0
    return float(demos.dt), int(3 * demos.n_steps), 0.01 * extent


def fit_report(model, demos):
    """Training metrics, and reproductions from every demonstration's start.

    Parameters
    ----------
    model : MixtureDS
        Fitted.
    demos : Demonstrations
        The data it was fitted on (or any data of the same dimension).

    Returns
    -------
    report : dict
        ``rmse``, ``edot`` (velocities at the demonstration points),
        ``dtwd_mean`` (exact up to :data:`DTW_MAX_CELLS`, then on every
        ``dtw_stride``-th sample, :func:`dtw_stride`) and, for ``d >= 2``, ``sea_mean``
        (reproductions, cut at their arrival), ``converged_fraction``, ``final_distance_max``,
        the ``stability`` report (41), the ``reproduction`` settings and the data's ``outward_fraction``
        (:func:`~dspolicy.evaluate.metrics.outward_fraction`, at the model's attractor).
    traj : ndarray (n_demos, n_steps + 1, d)
        The reproductions.
    """
    X, Xdot = demos.stacked()
    pred = model.predict(X)
    dt, n_steps, tol = reproduction_settings(demos)
    traj = model.simulate(demos.positions[:, 0], dt, n_steps)
    goal = model.attractor_
    trimmed = [metrics.trim_at_arrival(t, goal, tol) for t in traj]
    refs = [demos.trajectory(i)[0] for i in range(demos.n_demos)]
    result = {
        "model": type(model).__name__,
        "n_components": model.n_components_,
        "n_dims": model.n_dims_,
        "n_demos": demos.n_demos,
        "rmse": metrics.rmse(pred, Xdot),
        "edot": metrics.edot(pred, Xdot),
        "dtwd_mean": float(np.mean([bounded_dtw(r, g) for r, g in zip(trimmed, refs)])),
        "dtw_stride": max(dtw_stride(len(r), len(g)) for r, g in zip(trimmed, refs)),
        "converged_fraction": metrics.converged_fraction(traj, goal, tol),
        "reproduction": {"dt": dt, "n_steps": n_steps, "tol": tol},
        "final_distance_max": float(np.max(np.linalg.norm(traj[:, -1] - goal, axis=1))),
        "stability": model.check_stability().as_dict(),
        "outward_fraction": metrics.outward_fraction(X, Xdot, goal),
    }
    if demos.n_dims >= 2:
        result["sea_mean"] = float(np.mean([metrics.swept_error_area(r, g) for r, g in zip(trimmed, refs)]))
    if hasattr(model, "fit_info_"):
        result["fit_seconds"] = model.fit_info_["seconds"]
    return result, traj
