"""Whole figures of learned dynamical systems, composed of the ``ax`` functions of :mod:`dspolicy.plotting.ds`.

:func:`ds_figure` / :func:`save_ds_figure` draw one model with its
demonstrations and reproductions; :func:`plot_lasa_grid` one small panel per
shape of a benchmark; :func:`save_time_series_figure` a model of any
dimension against time.
"""

from __future__ import annotations

import math

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
from matplotlib.figure import Figure

from ..exceptions import DataError
from .ds import (
    DPI,
    TEST_DEMO_COLOR,
    _check_bounds,
    _demo_paths,
    _is_demonstrations,
    default_bounds,
    plot_components,
    plot_demonstrations,
    plot_reproductions,
    plot_streamlines,
    plot_trajectories_3d,
    save_png,
)

__all__ = ["ds_figure", "save_ds_figure", "plot_lasa_grid", "save_time_series_figure"]


def _auto_reproductions(model, demos):
    """Rollouts from the demos' starts, ``dt = demos.dt``, twice the longest demo's length."""
    if demos is None:
        raise DataError("reproductions='auto' needs demos (their starts and time step)")
    paths = _demo_paths(demos)
    x0 = np.array([p[0] for p in paths])
    dt = float(demos.dt) if _is_demonstrations(demos) else 0.01
    n_steps = 2 * max(p.shape[0] for p in paths)
    return model.simulate(x0, dt=dt, n_steps=n_steps)


def _demo_dims(demos):
    paths = _demo_paths(demos)
    return paths[0].shape[1] if paths else None


def _draw_ds(ax, model, demos, reproductions, *, bounds, components, resolution, density,
             test_demos=None, test_reproductions=None, small=False):
    """Streamlines, components, demos and reproductions of a 2-D model into ``ax``."""
    sources = [s for s in (demos, test_demos) if s is not None]
    b = _check_bounds(bounds) if bounds is not None else default_bounds(model, sources or None)
    plot_streamlines(ax, model, bounds=b, resolution=resolution, density=density,
                     linewidth=0.5 if small else 0.8, arrowsize=0.6 if small else 1.0)
    if components:
        plot_components(ax, model)
    ms = 1.5 if small else 3
    if demos is not None:
        plot_demonstrations(ax, demos, markersize=ms,
                            label="training demos" if test_demos is not None else "demonstrations")
    if test_demos is not None:
        plot_demonstrations(ax, test_demos, color=TEST_DEMO_COLOR, markersize=ms, label="test demos")
    lw = 1.0 if small else 1.5
    if reproductions is not None:
        plot_reproductions(ax, reproductions, linewidth=lw)
    if test_reproductions is not None:
        plot_reproductions(ax, test_reproductions, linewidth=lw, linestyle="--",
                           label="test reproductions")
    ax.set_xlim(b[0], b[1])
    ax.set_ylim(b[2], b[3])
    ax.set_aspect("equal", adjustable="box")


def _figure_legend(fig, ax, markerscale=1.0):
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncols=min(len(handles), 3),
                   fontsize="small", frameon=False, markerscale=markerscale)


def ds_figure(model, demos=None, reproductions=None, *, title=None, bounds=None, components=True,
              resolution=100, density=1.5, figsize=None):
    """One figure of a fitted DS with its demonstrations and reproductions.

    2-D models: streamlines of ``f`` on a speed background, the Gaussians'
    ellipses, demos (red dots), reproductions (black lines), the attractor
    (star).  3-D models: a 3-D axes with demos, reproductions and attractor.

    Parameters
    ----------
    model : MixtureDS
        A fitted model, ``d`` = 2 or 3.
    demos : Demonstrations or array (n_demos, n_steps, d), optional
    reproductions : array (n, T, d), list of (T_i, d), "auto", or None
        ``"auto"`` simulates from the demos' starts with their time step
        (0.01 for plain arrays) for twice the longest demo's length (Euler).
    title : str, optional
        Default: ``"<demos name>: <model class> (K=<K>)"``.
    bounds : (xmin, xmax, ymin, ymax), optional
        2-D workspace; default :func:`default_bounds` (demos padded by 15 %).
    components : bool
        Draw the component ellipses (2-D).
    resolution, density
        Of the streamlines (see :func:`plot_streamlines`).
    figsize : (width, height) in inches, optional

    Returns
    -------
    matplotlib.figure.Figure
        A figure not managed by pyplot (display it in a notebook, or save it
        with :func:`save_ds_figure` / ``fig.savefig``).  Its axes is
        ``fig.axes[0]``.

    Raises
    ------
    DataError (a ValueError)
        For ``d`` other than 2 and 3, or demos of another dimension than the
        model.
    """
    d = int(model.n_dims_)
    if d not in (2, 3):
        raise DataError(f"ds_figure draws 2-D and 3-D models, this one has d = {d}")
    if demos is not None:
        dd = _demo_dims(demos)
        if dd is not None and dd != d:
            raise DataError(f"demos have dimension {dd}, the model has {d}")
    if isinstance(reproductions, str):
        if reproductions != "auto":
            raise DataError(f"reproductions must be an array, None or 'auto', got {reproductions!r}")
        reproductions = _auto_reproductions(model, demos)
    if title is None:
        K = getattr(model, "n_components_", None)
        title = type(model).__name__ + (f" (K={K})" if K is not None else "")
        if _is_demonstrations(demos) and demos.name:
            title = f"{demos.name}: {title}"
    fig = Figure(figsize=figsize or ((6.0, 6.0) if d == 2 else (6.5, 6.0)), layout="constrained")
    if d == 2:
        ax = fig.add_subplot()
        _draw_ds(ax, model, demos, reproductions, bounds=bounds, components=components,
                 resolution=resolution, density=density)
        ax.set_xlabel("x1")
        ax.set_ylabel("x2")
    else:
        ax = fig.add_subplot(projection="3d")
        plot_trajectories_3d(ax, demos, reproductions, model.attractor_)
    ax.set_title(title)
    _figure_legend(fig, ax)
    return fig


def save_ds_figure(path, model, demos=None, reproductions=None, *, dpi=DPI, **kw):
    """Write :func:`ds_figure` as a PNG file.

    Parameters
    ----------
    path : str or Path
        Output file; written as PNG whatever its suffix.  Missing parent
        directories are created.
    model, demos, reproductions
        As for :func:`ds_figure`.
    dpi : int
        Resolution (default 120).
    **kw
        Keyword arguments of :func:`ds_figure` (``title``, ``bounds``, ...).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    fig = ds_figure(model, demos, reproductions, **kw)
    return save_png(fig, path, dpi)


def plot_lasa_grid(results, path, *, ncols=None, panel_size=2.4, resolution=50, density=1.0,
                   components=False, title=None, dpi=DPI):
    """A grid of small panels, one per shape of a benchmark, written as PNG.

    Parameters
    ----------
    results : sequence of tuples
        ``(name, model, demos_train, demos_test, repro_train, repro_test)``
        per shape: ``name`` str, a fitted ``model``, demonstrations
        (Demonstrations or arrays (n_demos, n_steps, d)), reproductions
        arrays (n, T, d).  ``demos_test`` / ``repro_test`` (and the others
        except name and model) may be None.  Training demos are red dots,
        test demos purple; training reproductions solid black, test ones
        dashed.  2-D shapes show streamlines; 3-D ones get a 3-D panel.
    path : str or Path
        The PNG to write (parent directories are created).
    ncols : int, optional
        Panels per row; default ``ceil(sqrt(n))`` (6 for the 30 LASA shapes).
    panel_size : float
        Width and height of a panel in inches.
    resolution, density
        Of each panel's streamlines.
    components : bool
        Also draw the component ellipses.
    title : str, optional
        Figure title.
    dpi : int

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    DataError (a ValueError)
        For an empty ``results`` or a malformed entry.
    """
    results = list(results)
    if not results:
        raise DataError("plot_lasa_grid needs at least one result")
    for i, r in enumerate(results):
        if not isinstance(r, (tuple, list)) or len(r) != 6:
            raise DataError(
                f"results[{i}] must be (name, model, demos_train, demos_test, repro_train, "
                f"repro_test), got {type(r).__name__} of length {len(r) if hasattr(r, '__len__') else '?'}"
            )
    n = len(results)
    ncols = int(ncols) if ncols else math.ceil(math.sqrt(n))
    if ncols < 1:
        raise DataError(f"ncols must be >= 1, got {ncols}")
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(ncols * panel_size, nrows * panel_size + 0.5), layout="constrained")
    legend_ax = None
    for i, (name, model, dtr, dte, rtr, rte) in enumerate(results):
        d = int(model.n_dims_)
        if d == 2:
            ax = fig.add_subplot(nrows, ncols, i + 1)
            _draw_ds(ax, model, dtr, rtr, bounds=None, components=components, resolution=resolution,
                     density=density, test_demos=dte, test_reproductions=rte, small=True)
            ax.set_xticks([])
            ax.set_yticks([])
        elif d == 3:
            ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d")
            plot_trajectories_3d(ax, dtr, rtr, model.attractor_,
                                 demo_style=dict(markersize=1.5, label="training demos"
                                                 if dte is not None else "demonstrations"),
                                 repro_style=dict(linewidth=1.0))
            if dte is not None:
                plot_demonstrations(ax, dte, color=TEST_DEMO_COLOR, markersize=1.5, label="test demos")
            if rte is not None:
                plot_reproductions(ax, rte, linewidth=1.0, linestyle="--", label="test reproductions")
            ax.tick_params(labelsize=5)
        else:
            raise DataError(f"results[{i}] ({name}): only 2-D and 3-D models can be drawn, d = {d}")
        ax.set_title(str(name), fontsize=9)
        if legend_ax is None or len(ax.get_legend_handles_labels()[0]) > len(
                legend_ax.get_legend_handles_labels()[0]):
            legend_ax = ax
    if title:
        fig.suptitle(title)
    _figure_legend(fig, legend_ax, markerscale=2.5)
    return save_png(fig, path, dpi)


def save_time_series_figure(path, demos, reproductions=None, *, dt=None, title=None, dpi=DPI):
    """Positions over time, one panel per dimension, for data of any ``d``.

    Used where streamlines are not possible (``d = 1`` or ``d > 3``).
    ``reproductions`` is an array (n, T, d) sampled every ``dt`` seconds.
    """
    d = demos.n_dims
    fig = Figure(figsize=(6.0, 1.8 + 1.6 * d))
    for j in range(d):
        ax = fig.add_subplot(d, 1, j + 1)
        for i in range(demos.n_demos):
            x, _, t = demos.trajectory(i)
            ax.plot(t - t[0], x[:, j], ".", color="tab:red", ms=2, label="demonstrations" if i == 0 else None)
        if reproductions is not None:
            step = demos.dt if dt is None else dt
            for i, r in enumerate(np.asarray(reproductions)):
                ax.plot(np.arange(len(r)) * step, r[:, j], "k-", lw=1, label="reproductions" if i == 0 else None)
        ax.set_ylabel(f"x{j + 1}")
        ax.grid(True, alpha=0.3)
    ax.set_xlabel("time (s)")
    fig.axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_png(fig, path, dpi)
