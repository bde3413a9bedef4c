"""Figures (imports matplotlib, so ``import dspolicy`` does not import it).

==========================  ================================================
``ds``                      drawing a DS into an ``ax``: streamlines, demos,
                            reproductions, components, 3-D paths
``figures``                 whole figures of a DS; the LASA grid; time series
``runs``                    policy-improvement runs: cost curves, step size,
                            rollout snapshots, speed, optimizer comparisons
==========================  ================================================

No function here uses :mod:`matplotlib.pyplot` or selects a backend: files
are written through :class:`matplotlib.figure.Figure` and the Agg canvas,
atomically.
"""

from .ds import (
    StreamlineArtists,
    default_bounds,
    plot_components,
    plot_demonstrations,
    plot_reproductions,
    plot_streamlines,
    plot_trajectories_3d,
    save_png,
)
from .figures import ds_figure, plot_lasa_grid, save_ds_figure, save_time_series_figure
from .runs import (
    plot_compare,
    plot_cost_curves,
    plot_obstacles,
    plot_rollout_snapshots,
    plot_sigma,
    plot_speed_profiles,
    plot_suite,
    run_figures,
)

__all__ = ["StreamlineArtists", "default_bounds", "ds_figure", "plot_compare", "plot_components",
           "plot_cost_curves", "plot_demonstrations", "plot_lasa_grid", "plot_obstacles", "plot_reproductions",
           "plot_rollout_snapshots", "plot_sigma", "plot_speed_profiles", "plot_suite", "plot_streamlines",
           "plot_trajectories_3d", "run_figures", "save_ds_figure", "save_png", "save_time_series_figure"]
