"""Figures of policy-improvement runs (imports matplotlib; not imported by ``dspolicy``).

docs/method.md, section 3; the figures correspond to the paper's Fig. 5-7.

- :func:`plot_cost_curves` -- cost of the mean policy and its named
  components over the updates (like the paper's Fig. 6 / Fig. 9);
- :func:`plot_sigma` -- the exploration step size (Fig. 7, left);
- :func:`plot_obstacles` -- spheres, boxes, cylinders and buckets in 2-D or 3-D;
- :func:`plot_rollout_snapshots` -- rollouts at the start, middle and end of
  learning (Fig. 5);
- :func:`plot_speed_profiles` -- speed over time of the final rollouts (Fig. 7, right);
- :func:`plot_suite` -- a task suite, before and after improvement;
- :func:`plot_compare` -- cost curves of several optimizers, median and
  interquartile band over seeds.

All functions take an ``ax`` (or a path for the composite figures).
"""

from __future__ import annotations

import os

import matplotlib.patches as mpatches
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..improve.costs import COMPONENTS
from .ds import plot_demonstrations, plot_streamlines, plot_trajectories_3d, save_png

#: decades of the cost axis below the largest total (plot_cost_curves)
COST_DECADES = 8
#: the demonstrations on the rollout figures: thin red lines under the rollouts
DEMO_LINES = {"linestyle": "-", "marker": "", "linewidth": 0.8, "alpha": 0.7, "zorder": 2}
COLORS = {"xnes": "tab:blue", "xnes-paper": "tab:blue", "xnes-chart": "tab:cyan", "cmaes": "tab:red",
          "pibb": "tab:green"}


def plot_cost_curves(ax, history, components=None):
    """Mean-policy cost and its non-zero components (log scale) over updates.

    The axis shows at most :data:`COST_DECADES` decades below the largest finite total, so that a
    component that falls to round-off (a terminal error of 1e-40) does not squash the others.
    """
    x = [r["update"] for r in history]
    total = np.array([r["cost_mean"] for r in history], float)
    # the total is a wide pale band under the components: a component that is most of the total
    # (a via-point cost before the via-point is met) stays visible on top of it
    ax.semilogy(x, np.maximum(total, 1e-300), "k-", lw=4, alpha=0.3, label="total", zorder=1)
    names = components or [c for c in COMPONENTS if c in history[0]]
    for c in names:
        y = np.array([r[c] for r in history], float)
        if np.any(y > 0):
            ax.semilogy(x, np.where(y > 0, y, np.nan), lw=1.2, label=c, zorder=3)
    finite = total[np.isfinite(total) & (total > 0)]
    if finite.size:
        ax.set_ylim(bottom=max(ax.get_ylim()[0], float(finite.max()) * 10.0 ** -COST_DECADES))
    ax.set_xlabel("update")
    ax.set_ylabel("cost of the mean policy")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    return ax


def plot_sigma(ax, history):
    """The optimizer's step size over updates."""
    ax.plot([r["update"] for r in history], [r["sigma"] for r in history], "k-")
    ax.set_xlabel("update")
    ax.set_ylabel("sigma (step size)")
    ax.grid(True, alpha=0.3)
    return ax


def plot_obstacles(ax, obstacles, color="0.4", alpha=0.35):
    """Draw obstacles (2-D patches, or 3-D wireframes on a ``projection='3d'`` axes)."""
    is3d = hasattr(ax, "get_zlim")
    for ob in obstacles:
        doc = ob.to_dict()
        kind = doc["type"]
        c = np.asarray(doc["center"], float)
        if not is3d:
            if kind == "box":
                h = np.asarray(doc["half_sizes"], float)
                ax.add_patch(mpatches.Rectangle(c[:2] - h[:2], 2 * h[0], 2 * h[1], color=color, alpha=alpha))
            elif kind == "bucket":  # the "U" cross-section: two walls and the bottom plate, the cup free
                r, h, w, b = doc["radius"], doc["height"], doc["wall"], doc["bottom"]
                for x0, width, height in ((c[0] - r - w, w, h), (c[0] + r, w, h), (c[0] - r - w, 2 * (r + w), b)):
                    ax.add_patch(mpatches.Rectangle((x0, c[1]), width, height, color=color, alpha=alpha))
            else:
                ax.add_patch(mpatches.Circle(c[:2], doc["radius"], color=color, alpha=alpha))
            continue
        if kind == "sphere":
            u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
            r = doc["radius"]
            ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                              c[2] + r * np.cos(v), color=color, lw=0.4)
        elif kind == "box":
            h = np.asarray(doc["half_sizes"], float)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    ax.plot([c[0] + sx * h[0]] * 2, [c[1] + sy * h[1]] * 2, [c[2] - h[2], c[2] + h[2]],
                            color=color, lw=0.8)
        else:  # cylinder, bucket: circles at the bottom and top, and vertical lines
            r, height = doc["radius"], doc["height"]
            a = np.linspace(0, 2 * np.pi, 48)
            for z in (c[2], c[2] + height):
                ax.plot(c[0] + r * np.cos(a), c[1] + r * np.sin(a), np.full_like(a, z), color=color, lw=0.8)
            for ang in np.linspace(0, 2 * np.pi, 12, endpoint=False):
                ax.plot([c[0] + r * np.cos(ang)] * 2, [c[1] + r * np.sin(ang)] * 2, [c[2], c[2] + height],
                        color=color, lw=0.5)
    return ax


def _snapshot_axes(fig, n, d):
    kw = {"projection": "3d"} if d == 3 else {}
    return [fig.add_subplot(1, n, i + 1, **kw) for i in range(n)]


def plot_rollout_snapshots(path, policy, rollouts, snapshots, *, via_points=None, obstacles=(), demos=None):
    """Rollouts of the mean policy at several updates (the paper's Fig. 5), with a legend below.

    ``snapshots`` is a list of ``(label, theta)``; ``demos`` (drawn in red),
    ``via_points`` (orange) and ``obstacles`` (grey) are drawn on every panel.
    """
    d = policy.d
    # constrained layout clips the titles of 3-D axes: those get fixed margins
    fig = Figure(figsize=(4.2 * len(snapshots), 4.4), layout="constrained" if d == 2 else None)
    if d == 3:
        fig.subplots_adjust(left=0.02, right=0.95, bottom=0.1, top=0.92, wspace=0.15)
    axes = _snapshot_axes(fig, len(snapshots), d)
    has_via = via_points is not None and len(via_points) > 0
    for ax, (label, theta) in zip(axes, snapshots):
        traj = rollouts.trajectories(np.asarray(theta)[None])[0]  # (S, T+1, d)
        model = policy.with_theta(theta)
        if d == 2:
            plot_streamlines(ax, model, demos=demos, resolution=60, density=1.0)
            if demos is not None:
                plot_demonstrations(ax, demos, **DEMO_LINES)
            for t in traj:
                ax.plot(t[:, 0], t[:, 1], "k-", lw=1.2)
            plot_obstacles(ax, obstacles)
            if has_via:
                ax.plot(via_points[:, 0], via_points[:, 1], "o", mfc="none", mec="tab:orange", ms=9, mew=2,
                        zorder=6, label="via-points")
            ax.set_aspect("equal")
        elif d == 3:
            plot_trajectories_3d(ax, demos=demos, reproductions=traj, attractor=model.attractor_,
                                 demo_style=DEMO_LINES)
            plot_obstacles(ax, obstacles)
            if has_via:
                ax.scatter(*via_points.T, color="tab:orange", s=30, zorder=6)
            ax.locator_params(nbins=4)  # 3-D tick labels overlap otherwise
        ax.set_title(label)
    handles = [Line2D([], [], color="k", lw=1.2, label="rollouts of the mean policy")]
    if demos is not None:
        handles.append(Line2D([], [], color="tab:red", lw=DEMO_LINES["linewidth"], label="demonstrations"))
    if has_via:
        handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="tab:orange", mew=2,
                              label="via-points"))
    if len(obstacles):
        handles.append(mpatches.Patch(color="0.4", alpha=0.35, label="obstacles"))
    handles.append(Line2D([], [], ls="none", marker="*", color="k", ms=10, label="goal"))
    fig.legend(handles=handles, loc="outside lower center" if d == 2 else "lower center", ncol=len(handles),
               fontsize=8, frameon=False)
    save_png(fig, path, 120)
    return path


def plot_speed_profiles(ax, rollouts, theta):
    """Speed ``|xdot_t|`` over time of the rollouts of ``theta``."""
    traj = rollouts.trajectories(np.asarray(theta)[None])[0]
    t = np.arange(traj.shape[1] - 1) * rollouts.dt
    for x in traj:
        ax.plot(t, np.linalg.norm(np.diff(x, axis=0), axis=1) / rollouts.dt, lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (data units / s)")
    ax.grid(True, alpha=0.3)
    return ax


def run_figures(out, run, snapshots):
    """The figures of one finished run (its result is ``run.final_theta``): ``costs.png``, ``rollouts.png``
    (and nothing else needs matplotlib)."""
    fig = Figure(figsize=(12, 3.8), layout="constrained")
    plot_cost_curves(fig.add_subplot(1, 3, 1), run.history)
    plot_sigma(fig.add_subplot(1, 3, 2), run.history)
    plot_speed_profiles(fig.add_subplot(1, 3, 3), run.rollouts, run.final_theta).set_title(
        "the result's rollouts", fontsize=9)
    save_png(fig, os.path.join(out, "costs.png"), 120)
    plot_rollout_snapshots(os.path.join(out, "rollouts.png"), run.policy, run.rollouts, snapshots,
                           via_points=run.task.via_points, obstacles=run.task.obstacles, demos=run.task.demos)


def plot_compare(path, curves):
    """Cost curves per optimizer: median and interquartile band over seeds.

    ``curves`` maps a name to a list (one per seed) of ``{"rollouts": [...], "cost": [...]}``
    (the ``curves`` of :func:`dspolicy.improve.compare.compare`).
    """
    fig = Figure(figsize=(6.5, 4.2))
    ax = fig.add_subplot(1, 1, 1)
    for name, runs in curves.items():
        n = min(len(r["rollouts"]) for r in runs)
        x = np.asarray(runs[0]["rollouts"][:n], float)
        Y = np.array([np.asarray(r["cost"][:n], float) for r in runs])
        Y = np.where(np.isfinite(Y), Y, np.nan)
        q1, med, q3 = np.nanpercentile(Y, [25, 50, 75], axis=0)
        color = COLORS.get(name)
        ax.semilogy(x, med, color=color, lw=2, label=f"{name} (n={len(runs)})")
        ax.fill_between(x, q1, q3, color=color, alpha=0.2)
    ax.set_xlabel("rollouts")
    ax.set_ylabel("cost of the mean policy")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    save_png(fig, path, 120)
    return path


def plot_suite(path, figures, *, ncols=4, panel_size=3.0):
    """One panel per task of a suite: demonstrations, the imitated DS and the improved policy (before / after).

    ``figures`` maps a task name to the dict of
    :func:`dspolicy.improve.suite.run_suite` (``d``, ``demos``, ``before``,
    ``after``, ``via_points``, ``obstacles``, ``label``), or None (skipped).
    2-D tasks are drawn in the plane, 3-D tasks on 3-D axes.
    """
    items = [(name, f) for name, f in figures.items() if f is not None]
    n = max(len(items), 1)
    ncols = min(ncols, n)
    nrows = -(-n // ncols)
    fig = Figure(figsize=(panel_size * ncols, panel_size * nrows + 0.4))
    for i, (name, f) in enumerate(items):
        is3d = f["d"] == 3
        ax = fig.add_subplot(nrows, ncols, i + 1, **({"projection": "3d"} if is3d else {}))
        for j, demo in enumerate(f["demos"] or []):
            ax.plot(*demo[:, :3].T, color="0.7", lw=2.5, label="demonstrations" if j == 0 else None)
        for key, style, label in (("before", dict(color="tab:blue", ls="--", lw=1.0), "imitated DS"),
                                  ("after", dict(color="tab:red", lw=1.3), f"improved ({f['label']}, seed 0)")):
            for j, x in enumerate(f[key]):
                ax.plot(*x[:, :3].T, label=label if j == 0 else None, **style)
        plot_obstacles(ax, f["obstacles"], color="tab:purple", alpha=0.4)  # apart from the grey demonstrations
        via = np.asarray(f["via_points"])
        if via.size:
            ax.plot(*via[:, :3].T, "o", mfc="none", mec="tab:orange", ms=8, mew=2, ls="none", label="via-points")
        if not is3d:
            ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=6)
        if i == 0:
            handles, labels = ax.get_legend_handles_labels()
    if items:
        fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_png(fig, path, 110)
    return path
