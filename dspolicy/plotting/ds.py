"""Drawing learned dynamical systems into an ``ax``: streamlines, demonstrations, reproductions.

This module imports matplotlib, so ``import dspolicy`` does not import it:
import ``dspolicy.plotting`` explicitly.  Nothing here imports
:mod:`matplotlib.pyplot` or selects a backend; files are written through
:class:`matplotlib.figure.Figure` and the Agg canvas, so saving works on a
headless machine and leaves any backend the user chose untouched.

Every ``plot_*`` function draws into an ``ax`` that the caller owns (as in
gmr and the SEDS/LASA figures) and returns what it drew:

==========================  ===================================================
:func:`plot_streamlines`    streamlines of ``f`` on a 2-D grid, speed
                            background, the attractor as a star
:func:`plot_demonstrations` demonstrations as red dots, with start markers
:func:`plot_reproductions`  reproductions (simulated rollouts) as solid lines
:func:`plot_components`     ellipses of the Gaussians' position marginals
:func:`plot_trajectories_3d` demos, reproductions and attractor on 3-D axes
==========================  ===================================================

and :mod:`dspolicy.plotting.figures` composes them into whole figures.

Units are the data's own (unknown here), so the axes are labelled ``x1``,
``x2`` (, ``x3``).

Example
-------
>>> import os, tempfile
>>> from matplotlib.figure import Figure
>>> from dspolicy import GMRDS, load_lasa
>>> from dspolicy.plotting import plot_demonstrations, plot_streamlines, save_ds_figure
>>> demos = load_lasa("Angle").subsample(4)
>>> model = GMRDS(4, random_state=0).fit(demos)
>>> ax = Figure().add_subplot()
>>> drawn = plot_streamlines(ax, model, demos=demos, resolution=30)
>>> lines = plot_demonstrations(ax, demos)
>>> path = save_ds_figure(os.path.join(tempfile.mkdtemp(), "angle.png"), model, demos, resolution=30)
>>> path.stat().st_size > 0
True
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import NamedTuple

import matplotlib
import matplotlib.cbook
import matplotlib.colors
import matplotlib.lines
import matplotlib.patches
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg

from .._io import atomic_write
from ..evaluate.metrics import trim_at_arrival
from ..exceptions import DataError

__all__ = [
    "StreamlineArtists",
    "default_bounds",
    "plot_components",
    "plot_demonstrations",
    "plot_reproductions",
    "plot_streamlines",
    "plot_trajectories_3d",
    "save_png",
]

#: resolution (dots per inch) of the PNG files written here
DPI = 120

#: fraction of the data's extent added on every side by :func:`default_bounds`
PAD = 0.15

DEMO_COLOR = "tab:red"
TEST_DEMO_COLOR = "tab:purple"
REPRO_COLOR = "k"
COMPONENT_COLOR = "tab:green"


class StreamlineArtists(NamedTuple):
    """What :func:`plot_streamlines` drew.

    Attributes
    ----------
    streamlines : matplotlib.streamplot.StreamplotSet
        ``.lines`` (a LineCollection) and ``.arrows``.
    background : matplotlib.collections.QuadMesh or None
        The speed image, or None when ``background=False``.
    attractor : matplotlib.lines.Line2D or None
        The star at ``x_g``, or None when ``attractor=False``.
    """

    streamlines: object
    background: object
    attractor: object


# --------------------------------------------------------------------------
# input helpers
# --------------------------------------------------------------------------


def _is_demonstrations(obj) -> bool:
    return hasattr(obj, "positions") and hasattr(obj, "lengths") and hasattr(obj, "trajectory")


def _demo_paths(demos) -> list[np.ndarray]:
    """Valid parts of demonstrations as a list of (n_i, d) float arrays.

    ``demos`` is a :class:`~dspolicy.data.Demonstrations`, an array (n_demos,
    n_steps, d) or (n_steps, d), or a sequence of (n_i, d) arrays.
    """
    if _is_demonstrations(demos):
        return [np.asarray(demos.positions[i, : int(n)], float) for i, n in enumerate(demos.lengths)]
    return _paths(demos, "demonstrations")


def _paths(trajs, what: str) -> list[np.ndarray]:
    """Trajectories as a list of (n_i, d) float arrays (inf -> NaN, so a gap)."""
    if isinstance(trajs, np.ndarray) or not isinstance(trajs, (list, tuple)):
        try:
            arr = np.asarray(trajs, dtype=float)
        except (TypeError, ValueError) as e:
            raise DataError(f"{what} could not be read as a float array: {e}") from None
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3:
            raise DataError(f"{what} must have shape (n, n_steps, d) or (n_steps, d), got {arr.shape}")
        out = list(arr)
    else:
        out = []
        for i, t in enumerate(trajs):
            a = np.asarray(t, dtype=float)
            if a.ndim != 2:
                raise DataError(f"{what}[{i}] must have shape (n_steps, d), got {a.shape}")
            out.append(a)
    if not out:
        return out
    d = out[0].shape[1]
    for i, a in enumerate(out):
        if a.shape[1] != d:
            raise DataError(f"{what}[{i}] has dimension {a.shape[1]}, {what}[0] has {d}")
    return [np.where(np.isinf(a), np.nan, a) for a in out]


def _is_3d(ax) -> bool:
    return getattr(ax, "name", "") == "3d"


def _check_ax_dims(ax, d: int, what: str) -> None:
    want = 3 if _is_3d(ax) else 2
    if d != want:
        kind = "3-D axes (projection='3d')" if want == 3 else "2-D axes"
        hint = (
            " use a 3-D axes, e.g. fig.add_subplot(projection='3d')"
            if d == 3
            else " use a 2-D axes"
            if d == 2
            else " only 2-D and 3-D data can be drawn"
        )
        raise DataError(f"{what} have dimension {d} but {kind} need {want}-D data;{hint}")


def _check_model_2d(model, what: str) -> None:
    d = int(model.n_dims_)
    if d != 2:
        raise DataError(
            f"{what} needs a 2-D model (streamlines are drawn in the plane), this one has "
            f"d = {d}; draw 3-D models with plot_trajectories_3d (or ds_figure)"
        )


def _line_style(style: dict, defaults: dict) -> dict:
    """``defaults`` updated by ``style``, with matplotlib aliases (c, lw, ...) resolved."""
    out = matplotlib.cbook.normalize_kwargs(defaults, matplotlib.lines.Line2D)
    out.update(matplotlib.cbook.normalize_kwargs(style, matplotlib.lines.Line2D))
    return out


def _plot_path(ax, p: np.ndarray, **kw):
    if _is_3d(ax):
        return ax.plot(p[:, 0], p[:, 1], p[:, 2], **kw)[0]
    return ax.plot(p[:, 0], p[:, 1], **kw)[0]


def _check_bounds(bounds) -> tuple[float, float, float, float]:
    try:
        b = tuple(float(v) for v in bounds)
    except (TypeError, ValueError):
        raise DataError(f"bounds must be 4 numbers (xmin, xmax, ymin, ymax), got {bounds!r}") from None
    if len(b) != 4 or not all(math.isfinite(v) for v in b):
        raise DataError(f"bounds must be 4 finite numbers (xmin, xmax, ymin, ymax), got {bounds!r}")
    if not (b[0] < b[1] and b[2] < b[3]):
        raise DataError(f"bounds need xmin < xmax and ymin < ymax, got {b}")
    return b


def _is_source_list(obj) -> bool:
    """Whether ``obj`` is a list of demo sets (not one ragged set of (n_i, d) arrays)."""
    return isinstance(obj, (list, tuple)) and any(
        o is None or _is_demonstrations(o) or np.ndim(o) == 3 for o in obj)


def default_bounds(model=None, demos=None, pad=PAD):
    """A 2-D workspace around the data: ``(xmin, xmax, ymin, ymax)``.

    Parameters
    ----------
    model : MixtureDS or None
        Its attractor is always included; without ``demos`` its components'
        means +- 1 standard deviation (position marginal) are used.
    demos : Demonstrations, array (n_demos, n_steps, d), list of those, or None
        When given, the box covers their valid samples (NaN ignored); a list
        of several sets (e.g. ``[train, test]``, None entries skipped) is
        covered together.
    pad : float
        Fraction of the extent added on each side (0.15 = 15 %).

    Returns
    -------
    tuple of 4 floats
        ``(xmin, xmax, ymin, ymax)`` of the first two coordinates.
    """
    pts = []
    if demos is not None:
        sources = demos if _is_source_list(demos) else [demos]
        for src in sources:
            if src is None:
                continue
            pts.extend(p[:, :2] for p in _demo_paths(src) if p.size)
    if model is not None:
        pts.append(np.asarray(model.attractor_, float)[None, :2])
        if demos is None:
            mu = np.asarray(model.means_x_, float)[:, :2]
            var = np.diagonal(np.asarray(model.covariances_x_, float), axis1=1, axis2=2)[:, :2]
            sd = np.sqrt(np.maximum(var, 0.0))
            pts.extend([mu - sd, mu + sd])
    if not pts:
        raise DataError("default_bounds needs a model or demonstrations")
    P = np.concatenate(pts)
    P = P[np.all(np.isfinite(P), axis=1)]
    if P.shape[0] == 0:
        raise DataError("no finite points to choose plot bounds from")
    lo, hi = P.min(axis=0), P.max(axis=0)
    span = hi - lo
    ref = float(span.max())
    if ref <= 0:
        ref = max(1.0, float(np.abs(P).max()))
    span = np.where(span > 1e-6 * ref, span, ref)  # a flat direction gets the other's extent
    mid = 0.5 * (lo + hi)
    half = 0.5 * span * (1 + 2 * float(pad))
    return (float(mid[0] - half[0]), float(mid[0] + half[0]),
            float(mid[1] - half[1]), float(mid[1] + half[1]))


# --------------------------------------------------------------------------
# the plot functions
# --------------------------------------------------------------------------


def plot_streamlines(ax, model, *, bounds=None, demos=None, density=1.5, resolution=100,
                     color="speed", cmap="Blues", background=True, linewidth=0.8,
                     arrowsize=1.0, attractor=True):
    """Streamlines of ``xdot = f(x)`` over a 2-D workspace.

    ``f`` is evaluated on a ``resolution x resolution`` grid with one batched
    ``model.predict`` call.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        2-D axes to draw into.
    model : MixtureDS
        A fitted model with ``n_dims_ == 2``.
    bounds : (xmin, xmax, ymin, ymax) or None
        The workspace.  Default: :func:`default_bounds` of ``demos`` (if
        given) or of the model's components, padded by 15 %.
    demos : Demonstrations or array (n_demos, n_steps, 2), optional
        Only used for the default ``bounds``; they are not drawn (see
        :func:`plot_demonstrations`).
    density : float
        ``ax.streamplot``'s density.
    resolution : int
        Grid points per axis, ``>= 2``.
    color : "speed" or a matplotlib color
        ``"speed"`` colours the lines by ``|f(x)|`` through the dark half of
        ``cmap``; otherwise one colour for all lines.
    cmap : str or Colormap
        Colormap of the speed (lines and background).
    background : bool
        Draw ``|f(x)|`` as a light image beneath the lines (the lightest
        40 % of ``cmap``).
    linewidth, arrowsize : float
        Passed to ``ax.streamplot``.
    attractor : bool
        Mark ``model.attractor_`` with a black star (legend label
        ``"attractor"``).

    Returns
    -------
    StreamlineArtists
        ``(streamlines, background, attractor)``.

    Raises
    ------
    DataError (a ValueError)
        If the model is not 2-D (3-D models: :func:`plot_trajectories_3d`),
        or for bad ``bounds`` / ``resolution``.
    """
    _check_model_2d(model, "plot_streamlines")
    if _is_3d(ax):
        raise DataError("plot_streamlines draws on 2-D axes, not a 3-D one")
    xmin, xmax, ymin, ymax = _check_bounds(default_bounds(model, demos) if bounds is None else bounds)
    n = int(resolution)
    if n < 2:
        raise DataError(f"resolution must be >= 2, got {resolution}")
    xs = np.linspace(xmin, xmax, n)
    ys = np.linspace(ymin, ymax, n)
    XX, YY = np.meshgrid(xs, ys)  # (n, n): rows are y, columns x, as streamplot wants
    V = np.asarray(model.predict(np.column_stack([XX.ravel(), YY.ravel()])), float).reshape(n, n, 2)
    finite = np.all(np.isfinite(V), axis=-1)
    U = np.where(finite, V[..., 0], 0.0)
    W = np.where(finite, V[..., 1], 0.0)
    speed = np.ma.array(np.hypot(U, W), mask=~finite)
    if not finite.all():  # masked arrays make streamplot several times slower: only when needed
        U = np.ma.array(U, mask=~finite)
        W = np.ma.array(W, mask=~finite)
    smax = float(np.percentile(speed.compressed(), 99)) if finite.any() else 0.0
    if not (math.isfinite(smax) and smax > 0):
        smax = 1.0
    cmap = matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap

    bg = None
    if background:
        bg = ax.pcolormesh(XX, YY, speed, cmap=cmap, shading="gouraud", zorder=0, rasterized=True,
                           norm=matplotlib.colors.Normalize(0.0, 2.5 * smax))
    kw = dict(density=density, linewidth=linewidth, arrowsize=arrowsize, zorder=1)
    if isinstance(color, str) and color == "speed":
        kw.update(color=speed.filled(0.0), cmap=cmap, norm=matplotlib.colors.Normalize(-smax, smax))
    else:
        kw.update(color=color)
    sp = ax.streamplot(xs, ys, U, W, **kw)
    sp.lines.set_label("streamlines of f")
    star = None
    if attractor:
        g = np.asarray(model.attractor_, float)
        star = ax.plot(g[0], g[1], ls="none", marker="*", ms=15, color="k", mec="w", mew=0.8,
                       zorder=6, label="attractor")[0]
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    return StreamlineArtists(sp, bg, star)


def plot_demonstrations(ax, demos, *, label="demonstrations", start_marker="o", **style):
    """Demonstrations' valid parts as dots, as in the SEDS / LASA figures.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        2-D axes for 2-D data, 3-D axes (``projection="3d"``) for 3-D data.
    demos : Demonstrations, array (n_demos, n_steps, d) or (n_steps, d), or list of (n_i, d)
        For a :class:`~dspolicy.data.Demonstrations` only the valid part of
        each demo (``lengths``) is drawn, not the padding.
    label : str or None
        Legend label, given to the first demo only.
    start_marker : str or None
        Marker (hollow, same colour) at each demo's first sample; None for none.
    **style
        ``ax.plot`` keyword arguments; defaults ``color="tab:red",
        marker=".", markersize=3, linestyle="none"`` (dots).  Pass
        ``linestyle="-", marker=""`` for thin lines.

    Returns
    -------
    list of matplotlib.lines.Line2D
        The demos' lines, then the start markers (if any).

    Raises
    ------
    DataError (a ValueError)
        If the data's dimension does not fit the axes.
    """
    paths = [p for p in _demo_paths(demos) if p.shape[0]]
    if not paths:
        return []
    _check_ax_dims(ax, paths[0].shape[1], "demonstrations")
    kw = _line_style(style, dict(color=DEMO_COLOR, marker=".", markersize=3, linestyle="none", zorder=3))
    lines = []
    for i, p in enumerate(paths):
        lines.append(_plot_path(ax, p, label=label if (i == 0 and label) else "_nolegend_", **kw))
    if start_marker:
        color = lines[0].get_color()
        starts = np.array([p[0] for p in paths])
        lines.append(_plot_path(ax, starts, linestyle="none", marker=start_marker, markersize=6,
                                markerfacecolor="none", markeredgecolor=color, markeredgewidth=1.2,
                                zorder=kw.get("zorder", 3), label="_nolegend_"))
    return lines


def plot_reproductions(ax, trajectories, *, label="reproductions", goal=None, tol=None, **style):
    """Reproductions (rollouts of the DS) as solid lines.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        2-D axes for 2-D data, 3-D axes (``projection="3d"``) for 3-D data.
    trajectories : array (n, T, d) or (T, d), or list of (T_i, d)
        E.g. the output of ``model.simulate``.  Infinite values (a diverged
        rollout) are left out of the line.
    label : str or None
        Legend label, given to the first trajectory only.
    goal : array (d,), optional
    tol : float, optional
        With both, each trajectory is cut after it first comes within
        ``tol`` of ``goal`` (:func:`dspolicy.evaluate.metrics.trim_at_arrival`).
    **style
        ``ax.plot`` keyword arguments; defaults ``color="k", linewidth=1.5``.

    Returns
    -------
    list of matplotlib.lines.Line2D

    Raises
    ------
    DataError (a ValueError)
        If the data's dimension does not fit the axes.
    """
    paths = [p for p in _paths(trajectories, "reproductions") if p.shape[0]]
    if not paths:
        return []
    _check_ax_dims(ax, paths[0].shape[1], "reproductions")
    if goal is not None and tol is not None:
        paths = [trim_at_arrival(np.where(np.isnan(p), np.inf, p), goal, tol) for p in paths]
        paths = [np.where(np.isinf(p), np.nan, p) for p in paths]
    kw = _line_style(style, dict(color=REPRO_COLOR, linewidth=1.5, linestyle="-", zorder=4))
    return [_plot_path(ax, p, label=label if (i == 0 and label) else "_nolegend_", **kw)
            for i, p in enumerate(paths)]


def plot_components(ax, model, n_std=1.0, *, label="Gaussian components", centers=True, **style):
    """Ellipses of the position marginal ``N(mu_k^x, S_k^xx)`` of each Gaussian.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        2-D axes.
    model : MixtureDS
        A fitted 2-D model (``means_x_`` (K, 2), ``covariances_x_`` (K, 2, 2)).
    n_std : float
        Ellipse half-axes in standard deviations along the principal axes.
    label : str or None
        Legend label, given to the first ellipse only.
    centers : bool
        Mark each mean with a small ``+``.
    **style
        :class:`matplotlib.patches.Ellipse` keyword arguments; defaults
        ``facecolor="tab:green", edgecolor="darkgreen", alpha=0.2``.

    Returns
    -------
    list of matplotlib.patches.Ellipse
        One per component, in component order.

    Raises
    ------
    DataError (a ValueError)
        For a model that is not 2-D, or a non-positive ``n_std``.
    """
    _check_model_2d(model, "plot_components")
    n_std = float(n_std)
    if not (math.isfinite(n_std) and n_std > 0):
        raise DataError(f"n_std must be a positive number, got {n_std}")
    means = np.asarray(model.means_x_, float)
    covs = np.asarray(model.covariances_x_, float)
    Patch = matplotlib.patches.Patch
    kw = matplotlib.cbook.normalize_kwargs(
        dict(facecolor=COMPONENT_COLOR, edgecolor="darkgreen", alpha=0.2, linewidth=1.0, zorder=2), Patch)
    kw.update(matplotlib.cbook.normalize_kwargs(style, Patch))
    patches = []
    for k in range(means.shape[0]):
        evals, evecs = np.linalg.eigh(0.5 * (covs[k] + covs[k].T))
        evals = np.maximum(evals, 0.0)
        angle = math.degrees(math.atan2(evecs[1, 1], evecs[0, 1]))  # major axis (largest eigenvalue)
        e = matplotlib.patches.Ellipse(
            tuple(means[k]), width=2 * n_std * math.sqrt(evals[1]), height=2 * n_std * math.sqrt(evals[0]),
            angle=angle, label=label if (k == 0 and label) else "_nolegend_", **kw)
        ax.add_patch(e)
        patches.append(e)
    if centers:
        ax.plot(means[:, 0], means[:, 1], ls="none", marker="+", ms=6,
                color=kw.get("edgecolor", "darkgreen"), zorder=kw.get("zorder", 2), label="_nolegend_")
    ax.autoscale_view()
    return patches


def plot_trajectories_3d(ax, demos=None, reproductions=None, attractor=None, *,
                         demo_style=None, repro_style=None):
    """Demonstrations, reproductions and the attractor of 3-D data.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.axes3d.Axes3D
        Axes made with ``projection="3d"``.
    demos : Demonstrations, array (n_demos, n_steps, 3) or list of (n_i, 3), optional
        Drawn with :func:`plot_demonstrations`.
    reproductions : array (n, T, 3) or list of (T_i, 3), optional
        Drawn with :func:`plot_reproductions`.
    attractor : array (3,), optional
        Marked with a black star.
    demo_style, repro_style : dict, optional
        Extra keyword arguments of the two functions.

    Returns
    -------
    ax
        The same axes, labelled ``x1``, ``x2``, ``x3``, with equal aspect.

    Raises
    ------
    DataError (a ValueError)
        If ``ax`` is not 3-D or the data are not 3-D.
    """
    if not _is_3d(ax):
        raise DataError("plot_trajectories_3d needs a 3-D axes: fig.add_subplot(projection='3d')")
    if demos is not None:
        plot_demonstrations(ax, demos, **(demo_style or {}))
    if reproductions is not None:
        plot_reproductions(ax, reproductions, **(repro_style or {}))
    if attractor is not None:
        g = np.asarray(attractor, float).reshape(-1)
        if g.shape != (3,):
            raise DataError(f"attractor must have 3 coordinates, got {g.shape[0]}")
        ax.plot([g[0]], [g[1]], [g[2]], ls="none", marker="*", ms=15, color="k", mec="w",
                mew=0.8, zorder=6, label="attractor")
    ax.set_xlabel("x1")
    ax.set_ylabel("x2")
    ax.set_zlabel("x3")
    ax.set_aspect("equal")
    return ax


def save_png(fig, path, dpi=DPI):
    """Write ``fig`` as a PNG file at ``path`` (atomically; missing folders are created).

    No pyplot and no global backend: the Agg canvas attaches itself to
    ``fig``.  Returns the ``pathlib.Path`` written.
    """
    path = Path(path)
    FigureCanvasAgg(fig)  # attaches itself as fig.canvas
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format="png")
    atomic_write(path, buf.getvalue())
    return path
