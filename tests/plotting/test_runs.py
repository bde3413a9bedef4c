"""Figures of policy-improvement runs (dspolicy.plotting.runs); docs/method.md, section 3 (the paper's Fig. 5-7).

The run, its rollouts and its policy are small stand-ins here, so that what
each figure draws can be compared with numbers computed in the test: cost
curves, step sizes, speeds ``|x_{t+1} - x_t| / dt``, the median and
quartiles over seeds of :func:`plot_compare`, and obstacles drawn where their
signed distance is negative.  A real run is drawn by the ``dspolicy
improve`` test (tests/test_cli.py).
"""

from pathlib import Path
from types import SimpleNamespace

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from plotting_helpers import assert_png_with_content

import dspolicy.plotting.runs as runs
from dspolicy.improve.obstacles import Box, Bucket, Cylinder, Sphere
from dspolicy.plotting import (
    plot_compare,
    plot_cost_curves,
    plot_obstacles,
    plot_rollout_snapshots,
    plot_sigma,
    plot_speed_profiles,
    run_figures,
)

HISTORY = [
    {"update": 1, "rollouts": 10, "cost_mean": 4.0, "cost_best": 3.0, "sigma": 0.5,
     "terminal": 1.0, "via_point": 3.0, "acceleration": 0.0, "collision": 0.0},
    {"update": 2, "rollouts": 20, "cost_mean": 2.0, "cost_best": 1.5, "sigma": 0.4,
     "terminal": 0.5, "via_point": 0.0, "acceleration": 0.0, "collision": 0.0},
    {"update": 3, "rollouts": 30, "cost_mean": 0.0, "cost_best": 0.0, "sigma": 0.3,
     "terminal": 0.25, "via_point": 0.0, "acceleration": 0.0, "collision": 0.0},
]


class FakeRollouts:
    """Two straight paths from the origin, scaled by theta[:2]; 10 steps of dt = 0.1."""

    dt = 0.1

    def __init__(self, d=2):
        self.d = d

    def trajectories(self, theta_batch):
        theta = np.asarray(theta_batch)[0]
        t = np.linspace(0.0, 1.0, 11)[:, None]
        a = np.resize(theta, self.d)
        return np.stack([t**2 * a, t * a[::-1]])[None]  # (1, S=2, T+1, d)


class LinearModel:
    """xdot = -x in d dimensions, one unit Gaussian (numpy only: no JAX compile for the streamline grid)."""

    def __init__(self, d):
        self.n_dims_ = d
        self.attractor_ = np.zeros(d)
        self.means_x_ = np.zeros((1, d))
        self.covariances_x_ = np.eye(d)[None]

    def predict(self, X):
        return -np.asarray(X)


class FakePolicy:
    def __init__(self, model):
        self.d = model.n_dims_
        self.model = model

    def with_theta(self, theta):
        return self.model


@pytest.fixture
def captured(monkeypatch):
    """The figures that dspolicy.plotting.runs saves, by file name (still written)."""
    figs = {}
    real = runs.save_png

    def save(fig, path, dpi):
        figs[Path(path).name] = fig
        return real(fig, path, dpi)

    monkeypatch.setattr(runs, "save_png", save)
    return figs


def ax2():
    return Figure().add_subplot()


# --------------------------------------------------------------------------
# cost curves, step size, speeds
# --------------------------------------------------------------------------


def test_cost_curves_show_the_total_and_the_non_zero_components():
    ax = plot_cost_curves(ax2(), HISTORY)
    lines = {ln.get_label(): ln for ln in ax.lines}
    assert list(lines) == ["total", "terminal", "via_point"]  # components that are 0 throughout are left out
    np.testing.assert_array_equal(lines["total"].get_xdata(), [1, 2, 3])
    np.testing.assert_array_equal(lines["total"].get_ydata(), [4.0, 2.0, 1e-300])  # 0 drawn on the log scale
    np.testing.assert_array_equal(lines["terminal"].get_ydata(), [1.0, 0.5, 0.25])
    np.testing.assert_array_equal(lines["via_point"].get_ydata(), [3.0, np.nan, np.nan])  # zeros are gaps
    assert ax.get_yscale() == "log"
    # a component that is all of the total (the via-point cost before it is met) is not hidden under it
    assert all(lines[c].get_zorder() > lines["total"].get_zorder() for c in ("terminal", "via_point"))
    assert lines["via_point"].get_linewidth() < lines["total"].get_linewidth()
    only = plot_cost_curves(ax2(), HISTORY, components=["terminal"])
    assert [ln.get_label() for ln in only.lines] == ["total", "terminal"]


def test_cost_axis_stops_eight_decades_below_the_largest_total():
    hist = [{"update": u, "cost_mean": c, "terminal": t} for u, c, t in ((1, 100.0, 1e-40), (2, 50.0, 1e-60))]
    ax = plot_cost_curves(ax2(), hist)
    assert ax.get_ylim()[0] == pytest.approx(100.0 * 1e-8)
    wide = plot_cost_curves(ax2(), [{"update": 1, "cost_mean": 10.0, "terminal": 1.0},
                                    {"update": 2, "cost_mean": 5.0, "terminal": 0.5}])
    assert wide.get_ylim()[0] < 0.5  # no clipping where the components fit


def test_sigma_is_the_step_size_over_updates():
    (line,) = plot_sigma(ax2(), HISTORY).lines
    np.testing.assert_array_equal(line.get_xydata(), [[1, 0.5], [2, 0.4], [3, 0.3]])


def test_speed_profiles_are_the_finite_difference_speeds():
    rollouts = FakeRollouts()
    theta = np.array([3.0, 4.0])
    ax = plot_speed_profiles(ax2(), rollouts, theta)
    traj = rollouts.trajectories(theta[None])[0]
    assert len(ax.lines) == 2
    for line, x in zip(ax.lines, traj):
        np.testing.assert_allclose(line.get_xdata(), np.arange(10) * 0.1)
        np.testing.assert_allclose(line.get_ydata(), np.linalg.norm(np.diff(x, axis=0), axis=1) / 0.1)
    # the second path is a straight line at constant speed |theta| = 5
    np.testing.assert_allclose(ax.lines[1].get_ydata(), 5.0)


# --------------------------------------------------------------------------
# obstacles
# --------------------------------------------------------------------------


def _covered(patches, p):
    return any(pa.get_path().contains_point(p, transform=pa.get_patch_transform()) for pa in patches)


OBSTACLES_2D = [
    pytest.param(Sphere([0.0, 0.0], 0.5), id="sphere"),
    pytest.param(Box([0.2, -0.1], [0.4, 0.2]), id="box"),
    pytest.param(Cylinder([0.1, 0.1], 0.3, 1.0), id="cylinder"),
    pytest.param(Bucket([0.0, -0.5], 0.4, 0.6, wall=0.1, bottom=0.1), id="bucket"),
]


@pytest.mark.parametrize("obstacle", OBSTACLES_2D)
def test_obstacles_2d_are_drawn_where_the_sdf_is_negative(obstacle):
    ax = plot_obstacles(ax2(), [obstacle])
    assert len(ax.patches) >= 1
    grid = np.stack(np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41)), -1).reshape(-1, 2)
    sdf = np.asarray(obstacle.sdf(grid))
    for p, s in zip(grid, sdf):
        if abs(s) > 0.03:  # away from the boundary
            assert _covered(ax.patches, p) == (s < 0), (p, s)


def test_obstacles_2d_patch_types_and_sizes():
    ax = plot_obstacles(ax2(), [Sphere([1.0, 2.0], 0.5), Box([0.0, 0.0], [0.3, 0.1])], color="r", alpha=0.5)
    circle, rect = ax.patches
    assert isinstance(circle, Circle) and isinstance(rect, Rectangle)
    np.testing.assert_allclose(circle.center, [1.0, 2.0])
    assert circle.radius == 0.5
    np.testing.assert_allclose([*rect.get_xy(), rect.get_width(), rect.get_height()], [-0.3, -0.1, 0.6, 0.2])
    assert circle.get_alpha() == 0.5 and circle.get_facecolor()[:3] == (1.0, 0.0, 0.0)


def test_obstacles_3d_wireframes_span_the_obstacle():
    ax = Figure().add_subplot(projection="3d")
    bucket = Bucket([0.5, 0.0, 0.0], 0.15, 0.15)
    plot_obstacles(ax, [bucket])
    pts = np.concatenate([np.array(ln.get_data_3d()).T for ln in ax.lines])
    assert len(ax.lines) == 2 + 12  # bottom and top circles, 12 vertical lines
    np.testing.assert_allclose(np.linalg.norm(pts[:, :2] - [0.5, 0.0], axis=1), 0.15)
    np.testing.assert_allclose([pts[:, 2].min(), pts[:, 2].max()], [0.0, 0.15])
    ax = Figure().add_subplot(projection="3d")
    plot_obstacles(ax, [Sphere([0.0, 0.0, 1.0], 0.2), Box([0.0, 0.0, 0.0], [0.1, 0.2, 0.3])])
    assert len(ax.collections) == 1 and len(ax.lines) == 4  # the sphere's wireframe, the box's 4 edges
    edges = np.concatenate([np.array(ln.get_data_3d()).T for ln in ax.lines])
    np.testing.assert_allclose(np.abs(edges), np.tile([0.1, 0.2, 0.3], (8, 1)))


# --------------------------------------------------------------------------
# rollout snapshots and the figures of a run
# --------------------------------------------------------------------------


def test_rollout_snapshots_2d(tmp_path, captured):
    rollouts = FakeRollouts()
    snaps = [("update 0", np.array([1.0, 2.0])), ("update 5", np.array([-1.0, 0.5]))]
    vias = np.array([[0.5, 0.5], [-0.5, 1.0]])
    path = tmp_path / "r.png"
    assert plot_rollout_snapshots(path, FakePolicy(LinearModel(2)), rollouts, snaps, via_points=vias,
                                  obstacles=[Sphere([0.0, 0.0], 0.2)]) == path
    assert_png_with_content(path, shape=(round(4.4 * 120), round(2 * 4.2 * 120)))
    fig = captured["r.png"]
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["rollouts of the mean policy", "via-points", "obstacles",
                                                          "goal"]
    assert [ax.get_title() for ax in fig.axes] == ["update 0", "update 5"]
    for ax, (_, theta) in zip(fig.axes, snaps):
        drawn = [ln.get_xydata() for ln in ax.lines if ln.get_linestyle() == "-"]
        for d, t in zip(drawn, rollouts.trajectories(theta[None])[0], strict=True):
            np.testing.assert_allclose(d, t)
        (via,) = [ln for ln in ax.lines if ln.get_label() == "via-points"]
        np.testing.assert_allclose(via.get_xydata(), vias)
        assert len([p for p in ax.patches if isinstance(p, Circle)]) == 1


def test_rollout_snapshots_3d(tmp_path, captured):
    rollouts = FakeRollouts(d=3)
    snaps = [("start", np.array([1.0, 2.0, 3.0]))]
    plot_rollout_snapshots(tmp_path / "r3.png", FakePolicy(LinearModel(3)), rollouts, snaps,
                           via_points=np.array([[0.1, 0.2, 0.3]]))
    assert_png_with_content(tmp_path / "r3.png", shape=(round(4.4 * 120), round(4.2 * 120)))
    (ax,) = captured["r3.png"].axes
    assert ax.name == "3d" and ax.get_title() == "start"
    drawn = [np.array(ln.get_data_3d()).T for ln in ax.lines if ln.get_label() in ("reproductions", "_nolegend_")]
    for d, t in zip(drawn, rollouts.trajectories(snaps[0][1][None])[0], strict=True):
        np.testing.assert_allclose(d, t)


@pytest.mark.slow  # two large PNG files, streamlines of two snapshots: 2-3 s
def test_run_figures_write_costs_and_rollouts(tmp_path, captured):
    run = SimpleNamespace(
        history=HISTORY, rollouts=FakeRollouts(), optimizer=SimpleNamespace(mean=np.array([3.0, 4.0])),
        final_theta=np.array([3.0, 4.0]), policy=FakePolicy(LinearModel(2)),
        task=SimpleNamespace(via_points=np.array([[0.5, 0.5]]), obstacles=[], demos=None))
    snaps = [("update 0", np.array([1.0, 1.0])), ("update 3 (final)", run.optimizer.mean)]
    run_figures(str(tmp_path), run, snaps)
    assert_png_with_content(tmp_path / "costs.png", shape=(456, 1440))  # 12 x 3.8 inches at 120 dpi
    assert_png_with_content(tmp_path / "rollouts.png", shape=(528, 1008))  # 4.4 inches: the legend below
    costs, sigma, speed = captured["costs.png"].axes
    np.testing.assert_array_equal(costs.lines[0].get_ydata(), [4.0, 2.0, 1e-300])
    np.testing.assert_array_equal(sigma.lines[0].get_ydata(), [0.5, 0.4, 0.3])
    np.testing.assert_allclose(speed.lines[1].get_ydata(), 5.0)  # the speeds of the final mean
    assert [ax.get_title() for ax in captured["rollouts.png"].axes] == ["update 0", "update 3 (final)"]
    # with an earlier best mean as the result, the speed panel shows the best mean's rollouts
    best = np.array([0.6, 0.8])
    run.final_theta = best
    run_figures(str(tmp_path), run, [("update 0", np.array([1.0, 1.0])), ("update 2 (best)", best),
                                     ("update 3 (final)", run.optimizer.mean)])
    speed = captured["costs.png"].axes[2]
    np.testing.assert_allclose(speed.lines[1].get_ydata(), 1.0)  # |(0.6, 0.8)| = 1
    assert speed.get_title() == "the result's rollouts"


# --------------------------------------------------------------------------
# plot_compare
# --------------------------------------------------------------------------


def test_compare_draws_median_and_interquartile_band(tmp_path, captured):
    curves = {
        "xnes": [{"rollouts": [10, 20, 30], "cost": [4.0, 2.0, 1.0]},
                 {"rollouts": [10, 20, 30], "cost": [8.0, 1.0, 0.5]},
                 {"rollouts": [10, 20, 30, 40], "cost": [6.0, 3.0, np.inf, 0.1]}],  # longer: cut to 3
        "cmaes": [{"rollouts": [12, 24], "cost": [5.0, 4.0]}],
    }
    path = tmp_path / "c" / "compare.png"
    assert plot_compare(path, curves) == path
    assert_png_with_content(path)
    (ax,) = captured["compare.png"].axes
    lines = {ln.get_label(): ln for ln in ax.lines}
    assert set(lines) == {"xnes (n=3)", "cmaes (n=1)"}
    np.testing.assert_array_equal(lines["xnes (n=3)"].get_xdata(), [10, 20, 30])
    # medians over seeds, the infinite cost left out
    np.testing.assert_allclose(lines["xnes (n=3)"].get_ydata(), [6.0, 2.0, 0.75])
    np.testing.assert_allclose(lines["cmaes (n=1)"].get_ydata(), [5.0, 4.0])
    assert lines["xnes (n=3)"].get_color() == runs.COLORS["xnes"]
    band = [c for c in ax.collections if isinstance(c, PolyCollection)][0]
    ys = band.get_paths()[0].vertices[:, 1]
    q = np.nanpercentile([[4.0, 2.0, 1.0], [8.0, 1.0, 0.5], [6.0, 3.0, np.nan]], [25, 75], axis=0)
    np.testing.assert_allclose([ys.min(), ys.max()], [q[0].min(), q[1].max()])
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "rollouts"


@pytest.mark.parametrize("d", [2, 3])
def test_rollout_snapshots_draw_the_demonstrations(tmp_path, captured, d):
    rollouts = FakeRollouts(d=d)
    demos = [np.linspace(np.full(d, 1.0), np.zeros(d), 30), np.linspace(np.full(d, -1.0), np.zeros(d), 20)]
    plot_rollout_snapshots(tmp_path / "r.png", FakePolicy(LinearModel(d)), rollouts,
                           [("start", np.arange(1.0, d + 1.0))], demos=demos)
    fig = captured["r.png"]
    (ax,) = fig.axes
    lines = [ln for ln in ax.lines if ln.get_color() == "tab:red" and ln.get_linestyle() == "-"]
    data = [np.array(ln.get_data_3d()).T if d == 3 else ln.get_xydata() for ln in lines]
    assert len(data) == 2
    for got, want in zip(data, demos, strict=True):
        np.testing.assert_allclose(got, want)
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["rollouts of the mean policy", "demonstrations", "goal"]
