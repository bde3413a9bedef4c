"""Tests of dspolicy.plotting (drawn with Figure + Agg; no pyplot)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
from matplotlib.image import imread

from dspolicy import GMRDS, StableDS
from dspolicy.data import Demonstrations, load_lasa, make_synthetic
from dspolicy.plotting import (
    StreamlineArtists,
    default_bounds,
    ds_figure,
    plot_components,
    plot_demonstrations,
    plot_lasa_grid,
    plot_reproductions,
    plot_streamlines,
    plot_trajectories_3d,
    save_ds_figure,
)

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------
# fixtures: small, quick fits
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demos2():
    return load_lasa("Angle").subsample(5)


@pytest.fixture(scope="module")
def model2(demos2):
    return StableDS(3, max_iter=30, n_restarts=1, random_state=0).fit(demos2)


@pytest.fixture(scope="module")
def demos3():
    return make_synthetic(n_demos=3, n_steps=60, d=3)


@pytest.fixture(scope="module")
def model3(demos3):
    # plotting only needs a fitted MixtureDS; EM alone skips a second JAX compile of the stable fit
    return GMRDS(2, random_state=0).fit(demos3)


@pytest.fixture(scope="module")
def repro2(model2, demos2):
    # the same n_steps as reproductions="auto" (twice the demos' length): one JAX compile for both
    return model2.simulate(demos2.positions[:, 0], dt=demos2.dt, n_steps=2 * demos2.n_steps)


@pytest.fixture(scope="module")
def repro3(model3, demos3):
    return model3.simulate(demos3.positions[:, 0], dt=demos3.dt, n_steps=80)


def ax2():
    return Figure().add_subplot()


def ax3():
    return Figure().add_subplot(projection="3d")


def assert_png_with_content(path):
    path = Path(path)
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    rgb = img[..., :3]
    # a blank (or single-colour) figure fails: real content has many colours and contrast
    assert rgb.std() > 0.05
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50


# --------------------------------------------------------------------------
# imports
# --------------------------------------------------------------------------


def test_import_dspolicy_does_not_import_matplotlib_and_plotting_not_pyplot():
    # one subprocess for both checks: importing dspolicy (JAX) takes seconds
    code = (
        "import sys\n"
        "import dspolicy, dspolicy.data, dspolicy.evaluate, dspolicy.improve\n"
        "assert 'matplotlib' not in sys.modules, 'import dspolicy imported matplotlib'\n"
        "import numpy as np\n"
        "import dspolicy.plotting as P\n"
        "from matplotlib.figure import Figure\n"
        "ax = Figure().add_subplot()\n"
        "P.plot_reproductions(ax, np.zeros((1, 3, 2)))\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'dspolicy.plotting imported pyplot'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


# --------------------------------------------------------------------------
# default_bounds
# --------------------------------------------------------------------------


def test_default_bounds_cover_demos_with_padding(demos2, model2):
    xmin, xmax, ymin, ymax = default_bounds(model2, demos2)
    X, _ = demos2.stacked()
    lo, hi = X.min(0), X.max(0)
    span = hi - lo
    np.testing.assert_allclose([xmin, xmax], [lo[0] - 0.15 * span[0], hi[0] + 0.15 * span[0]])
    np.testing.assert_allclose([ymin, ymax], [lo[1] - 0.15 * span[1], hi[1] + 0.15 * span[1]])


def test_default_bounds_from_model_only_contains_means_and_attractor(model2):
    xmin, xmax, ymin, ymax = default_bounds(model2)
    for p in np.vstack([model2.means_x_, model2.attractor_[None]]):
        assert xmin < p[0] < xmax and ymin < p[1] < ymax


def test_default_bounds_flat_direction_gets_extent():
    d = Demonstrations(np.stack([np.linspace(0, 1, 5), np.zeros(5)], 1)[None], dt=0.1)
    xmin, xmax, ymin, ymax = default_bounds(demos=d)
    assert ymax - ymin > 0.5


# --------------------------------------------------------------------------
# plot_streamlines
# --------------------------------------------------------------------------


def test_streamlines_2d(model2, demos2):
    ax = ax2()
    art = plot_streamlines(ax, model2, demos=demos2, resolution=40, density=0.8)
    assert isinstance(art, StreamlineArtists)
    assert len(art.streamlines.lines.get_segments()) > 10
    assert art.background is not None
    np.testing.assert_allclose(np.ravel(art.attractor.get_xydata()), model2.attractor_)
    assert art.attractor.get_marker() == "*"
    b = default_bounds(model2, demos2)
    np.testing.assert_allclose(ax.get_xlim(), b[:2])
    np.testing.assert_allclose(ax.get_ylim(), b[2:])


def test_streamlines_one_batched_predict(model2):
    calls = []

    class Counting:
        n_dims_ = model2.n_dims_
        attractor_ = model2.attractor_
        means_x_ = model2.means_x_
        covariances_x_ = model2.covariances_x_

        def predict(self, X):
            calls.append(np.shape(X))
            return model2.predict(X)

    plot_streamlines(ax2(), Counting(), bounds=(-60, 10, -10, 50), resolution=30)
    assert calls == [(900, 2)]


def test_streamlines_options(model2):
    ax = ax2()
    art = plot_streamlines(ax, model2, bounds=(-60, 10, -10, 50), resolution=20, color="0.3",
                           background=False, attractor=False)
    assert art.background is None and art.attractor is None
    np.testing.assert_allclose(ax.get_xlim(), (-60, 10))


def test_streamlines_non_finite_velocities_are_masked(model2):
    class Partial:  # f is NaN / inf on the left half of the workspace
        n_dims_ = 2
        attractor_ = model2.attractor_

        def predict(self, X):
            V = np.array(model2.predict(X))
            V[X[:, 0] < -30] = np.nan
            V[X[:, 0] < -45] = np.inf
            return V

    art = plot_streamlines(ax2(), Partial(), bounds=(-60, 10, -10, 50), resolution=30)
    segs = np.concatenate(art.streamlines.lines.get_segments())
    assert len(segs) and np.all(np.isfinite(segs))
    assert segs[:, 0].min() > -31  # no streamline enters the masked half


def test_streamlines_3d_model_raises(model3):
    with pytest.raises(ValueError, match="2-D"):
        plot_streamlines(ax2(), model3)


@pytest.mark.parametrize("bounds", [(1, 0, 0, 1), (0, 1, 0), (0, 1, 0, np.nan), "abcd"])
def test_streamlines_bad_bounds(model2, bounds):
    with pytest.raises(ValueError):
        plot_streamlines(ax2(), model2, bounds=bounds)


def test_streamlines_bad_resolution(model2):
    with pytest.raises(ValueError, match="resolution"):
        plot_streamlines(ax2(), model2, resolution=1)


# --------------------------------------------------------------------------
# demonstrations, reproductions, components
# --------------------------------------------------------------------------


def test_demonstrations_2d_valid_parts_only():
    rng = np.random.default_rng(0)
    paths = [np.vstack([rng.normal(size=(n - 1, 2)), np.zeros((1, 2))]) for n in (10, 6, 8)]
    d = Demonstrations.from_list(paths, dt=0.1)  # ragged, all ending at the origin
    ax = ax2()
    lines = plot_demonstrations(ax, d)
    assert len(lines) == 3 + 1  # demos, then the start markers
    for i, n in enumerate(d.lengths):
        np.testing.assert_allclose(lines[i].get_xydata(), d.trajectory(i)[0])
    np.testing.assert_allclose(lines[-1].get_xydata(), d.positions[:, 0])
    labels = ax.get_legend_handles_labels()[1]
    assert labels == ["demonstrations"]


def test_demonstrations_style_and_arrays(demos2):
    ax = ax2()
    lines = plot_demonstrations(ax, np.asarray(demos2.positions), c="b", ls="-", marker="",
                                start_marker=None, label=None)
    assert len(lines) == demos2.n_demos
    assert lines[0].get_color() == "b" and lines[0].get_linestyle() == "-"
    assert ax.get_legend_handles_labels()[1] == []


def test_demonstrations_3d(demos3):
    ax = ax3()
    lines = plot_demonstrations(ax, demos3)
    assert len(lines) == demos3.n_demos + 1


def test_demonstrations_dimension_mismatch(demos2, demos3):
    with pytest.raises(ValueError, match="3-D"):
        plot_demonstrations(ax2(), demos3)
    with pytest.raises(ValueError):
        plot_demonstrations(ax3(), demos2)


def test_reproductions_2d_and_3d(repro2, repro3):
    lines = plot_reproductions(ax2(), repro2)
    assert len(lines) == repro2.shape[0]
    np.testing.assert_allclose(lines[0].get_xydata(), repro2[0])
    assert lines[0].get_linestyle() == "-"
    lines3 = plot_reproductions(ax3(), repro3, color="b")
    assert len(lines3) == repro3.shape[0]


def test_reproductions_single_ragged_and_diverged():
    ax = ax2()
    t = np.linspace(0, 1, 20)
    one = np.stack([t, t**2], 1)
    assert len(plot_reproductions(ax, one)) == 1
    bad = one.copy()
    bad[10:] = np.inf
    lines = plot_reproductions(ax, [one, bad[:15]])
    assert len(lines) == 2
    assert np.isnan(lines[1].get_xydata()[10:]).all()


def test_reproductions_trimmed_at_arrival():
    t = np.linspace(1, 0, 50)
    traj = np.stack([t, 0 * t], 1)
    (line,) = plot_reproductions(ax2(), traj[None], goal=np.zeros(2), tol=0.5)
    n = len(line.get_xdata())
    assert n < 50 and line.get_xdata()[-1] <= 0.5 < line.get_xdata()[-2]


def test_components_2d(model2):
    ax = ax2()
    patches = plot_components(ax, model2, n_std=2.0, ec="k")
    assert len(patches) == model2.n_components_
    for k, e in enumerate(patches):
        np.testing.assert_allclose(e.get_center(), model2.means_x_[k])
        assert e.get_edgecolor()[:3] == (0.0, 0.0, 0.0)
        ev = np.linalg.eigvalsh(model2.covariances_x_[k])
        np.testing.assert_allclose(sorted([e.width, e.height]), 2 * 2.0 * np.sqrt(ev), rtol=1e-9)
    assert ax.get_legend_handles_labels()[1] == ["Gaussian components"]


def test_components_orientation():
    class M:
        n_dims_ = 2
        means_x_ = np.zeros((1, 2))
        covariances_x_ = np.array([[[4.0, 0.0], [0.0, 1.0]]])  # long along x1

    (e,) = plot_components(ax2(), M(), n_std=1.0)
    assert np.isclose(e.width, 4.0) and np.isclose(e.height, 2.0)
    assert np.isclose(np.cos(np.radians(e.angle)) ** 2, 1.0)


def test_components_errors(model2, model3):
    with pytest.raises(ValueError, match="2-D"):
        plot_components(ax2(), model3)
    with pytest.raises(ValueError, match="n_std"):
        plot_components(ax2(), model2, n_std=0)


def test_trajectories_3d(demos3, repro3, model3):
    ax = ax3()
    out = plot_trajectories_3d(ax, demos3, repro3, model3.attractor_)
    assert out is ax
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x1", "x2", "x3")
    labels = ax.get_legend_handles_labels()[1]
    assert {"demonstrations", "reproductions", "attractor"} <= set(labels)


def test_trajectories_3d_needs_3d_axes(demos3):
    with pytest.raises(ValueError, match="3-D axes"):
        plot_trajectories_3d(ax2(), demos3)


# --------------------------------------------------------------------------
# composed figures and files
# --------------------------------------------------------------------------


def test_ds_figure_2d(model2, demos2, repro2):
    fig = ds_figure(model2, demos2, repro2, title="Angle test", resolution=40)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.get_title() == "Angle test"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x1", "x2")
    assert ax.get_aspect() == 1.0
    assert len(fig.legends) == 1
    texts = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"demonstrations", "reproductions", "attractor", "Gaussian components"} <= texts
    np.testing.assert_allclose(ax.get_xlim(), default_bounds(model2, demos2)[:2])


def test_ds_figure_model_only_and_auto(model2, demos2):
    fig = ds_figure(model2, resolution=30)
    assert "StableDS" in fig.axes[0].get_title()
    fig = ds_figure(model2, demos2, "auto", resolution=30)
    assert "reproductions" in {t.get_text() for t in fig.legends[0].get_texts()}
    with pytest.raises(ValueError, match="auto"):
        ds_figure(model2, None, "auto")


def test_ds_figure_3d(model3, demos3, repro3):
    fig = ds_figure(model3, demos3, repro3)
    assert fig.axes[0].name == "3d"


def test_ds_figure_dimension_mismatch(model2, demos3):
    with pytest.raises(ValueError, match="dimension"):
        ds_figure(model2, demos3)


def test_save_ds_figure_2d(tmp_path, model2, demos2, repro2):
    path = tmp_path / "new" / "dir" / "fig.png"
    out = save_ds_figure(path, model2, demos2, repro2, resolution=40, density=1.0)
    assert Path(out) == path
    assert_png_with_content(path)
    img = imread(path)
    assert img.shape[:2] == (720, 720)  # 6 x 6 inches at dpi 120


def test_save_ds_figure_3d(tmp_path, model3, demos3, repro3):
    path = tmp_path / "fig3.png"
    save_ds_figure(path, model3, demos3, repro3)
    assert_png_with_content(path)


def test_blank_figure_fails_content_check(tmp_path):
    fig = Figure()
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(tmp_path / "blank.png")
    with pytest.raises(AssertionError):
        assert_png_with_content(tmp_path / "blank.png")


def test_plot_lasa_grid(tmp_path, model2, demos2, repro2, model3, demos3, repro3):
    train, test = demos2.select([0, 1, 2, 3]), demos2.select([4, 5, 6])
    results = [
        ("Angle", model2, train, test, repro2[:4], repro2[4:]),
        ("Angle (no test)", model2, demos2, None, repro2, None),
        ("synthetic 3-D", model3, demos3, None, repro3, None),
    ]
    path = tmp_path / "grid" / "lasa.png"
    out = plot_lasa_grid(results, path, resolution=30, density=0.6, title="benchmark")
    assert Path(out) == path
    assert_png_with_content(path)
    img = imread(path)
    assert img.shape[1] == int(2 * 2.4 * 120)  # ceil(sqrt(3)) = 2 columns


def test_plot_lasa_grid_errors(tmp_path, model2):
    with pytest.raises(ValueError, match="at least one"):
        plot_lasa_grid([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="results\\[0\\]"):
        plot_lasa_grid([("Angle", model2)], tmp_path / "x.png")
