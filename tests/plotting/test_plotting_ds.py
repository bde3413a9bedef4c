"""Drawing a DS into an ``ax`` (dspolicy.plotting.ds): bounds, streamlines, demos, reproductions, components.

Drawn with ``Figure`` + Agg only (no pyplot); what was drawn is read back
from the returned artists and compared with the data and with values
computed here (the speed ``|f(x)|`` on the grid, the ellipses' axes from the
eigen-decomposition of the covariances).
"""

import subprocess
import sys
from pathlib import Path

import mpl_toolkits.mplot3d  # noqa: F401  (registers the "3d" projection)
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import imread

from dspolicy.data import Demonstrations
from dspolicy.plotting import (
    StreamlineArtists,
    default_bounds,
    plot_components,
    plot_demonstrations,
    plot_reproductions,
    plot_streamlines,
    plot_trajectories_3d,
    save_png,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def repro2(stable_lasa, lasa_demos):
    # the n_steps of reproductions="auto" (twice the demos' length): one JAX compile for both
    return stable_lasa.simulate(lasa_demos.positions[:, 0], dt=lasa_demos.dt, n_steps=2 * lasa_demos.n_steps)


@pytest.fixture(scope="module")
def repro3(stable_synth3, synth3_demos):
    return stable_synth3.simulate(synth3_demos.positions[:, 0], dt=synth3_demos.dt, n_steps=80)


def ax2():
    return Figure().add_subplot()


def ax3():
    return Figure().add_subplot(projection="3d")


def padded(lo, hi, pad=0.15):
    """The box [lo, hi] grown by ``pad`` of its extent on every side, as (xmin, xmax, ymin, ymax)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    span = hi - lo
    return (lo[0] - pad * span[0], hi[0] + pad * span[0], lo[1] - pad * span[1], hi[1] + pad * span[1])


# --------------------------------------------------------------------------
# imports
# --------------------------------------------------------------------------


@pytest.mark.slow  # a fresh interpreter importing JAX and matplotlib: 2-3 s
def test_import_dspolicy_does_not_import_matplotlib_and_plotting_not_pyplot(tmp_path):
    code = (
        "import sys\n"
        "import dspolicy, dspolicy.data, dspolicy.evaluate, dspolicy.improve, dspolicy.learn\n"
        "assert 'matplotlib' not in sys.modules, 'import dspolicy imported matplotlib'\n"
        "import numpy as np\n"
        "import dspolicy.plotting as P\n"
        "assert 'matplotlib' in sys.modules\n"
        "from matplotlib.figure import Figure\n"
        "ax = Figure().add_subplot()\n"
        "P.plot_reproductions(ax, np.zeros((1, 3, 2)))\n"
        "P.save_png(ax.figure, sys.argv[1])\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'dspolicy.plotting imported pyplot'\n"
    )
    png = tmp_path / "f.png"
    res = subprocess.run([sys.executable, "-c", code, str(png)], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------------
# default_bounds
# --------------------------------------------------------------------------


def test_default_bounds_cover_demos_with_padding(lasa_demos, stable_lasa):
    X, _ = lasa_demos.stacked()
    np.testing.assert_allclose(default_bounds(stable_lasa, lasa_demos), padded(X.min(0), X.max(0)))
    np.testing.assert_allclose(default_bounds(stable_lasa, lasa_demos, pad=0.0), padded(X.min(0), X.max(0), 0.0))


def test_default_bounds_of_several_demo_sets_cover_them_together(lasa_demos):
    a, b = lasa_demos.select([0]), lasa_demos.select([1, 2, 3])
    np.testing.assert_allclose(default_bounds(demos=[a, None, b]), default_bounds(demos=lasa_demos))


def test_default_bounds_from_model_only_are_the_components_and_attractor(stable_lasa):
    mu = stable_lasa.means_x_
    sd = np.sqrt(np.diagonal(stable_lasa.covariances_x_, axis1=1, axis2=2))
    P = np.vstack([mu - sd, mu + sd, stable_lasa.attractor_[None]])
    np.testing.assert_allclose(default_bounds(stable_lasa), padded(P.min(0), P.max(0)))


def test_default_bounds_flat_direction_gets_extent():
    d = Demonstrations(np.stack([np.linspace(0, 1, 5), np.zeros(5)], 1)[None], dt=0.1)
    # x spans [0, 1]; the flat y gets the same extent, centred on 0
    np.testing.assert_allclose(default_bounds(demos=d), (-0.15, 1.15, -0.65, 0.65))


def test_default_bounds_needs_something():
    with pytest.raises(ValueError, match="model or demonstrations"):
        default_bounds()


# --------------------------------------------------------------------------
# plot_streamlines
# --------------------------------------------------------------------------


def test_streamlines_2d(stable_lasa, lasa_demos):
    ax = ax2()
    art = plot_streamlines(ax, stable_lasa, demos=lasa_demos, resolution=40, density=0.8)
    assert isinstance(art, StreamlineArtists)
    segs = art.streamlines.lines.get_segments()
    assert len(segs) > 10
    b = default_bounds(stable_lasa, lasa_demos)
    np.testing.assert_allclose(ax.get_xlim(), b[:2])
    np.testing.assert_allclose(ax.get_ylim(), b[2:])
    P = np.concatenate(segs)
    assert P[:, 0].min() >= b[0] - 1e-9 and P[:, 0].max() <= b[1] + 1e-9
    assert P[:, 1].min() >= b[2] - 1e-9 and P[:, 1].max() <= b[3] + 1e-9
    # the background is the speed |f(x)| on the 40 x 40 grid
    XX, YY = np.meshgrid(np.linspace(b[0], b[1], 40), np.linspace(b[2], b[3], 40))
    speed = np.linalg.norm(stable_lasa.predict(np.column_stack([XX.ravel(), YY.ravel()])), axis=1)
    np.testing.assert_allclose(np.ravel(art.background.get_array()), speed, rtol=1e-9)
    np.testing.assert_allclose(np.ravel(art.attractor.get_xydata()), stable_lasa.attractor_)
    assert art.attractor.get_marker() == "*"


def test_streamlines_one_batched_predict(stable_lasa):
    calls = []

    class Counting:
        n_dims_ = stable_lasa.n_dims_
        attractor_ = stable_lasa.attractor_
        means_x_ = stable_lasa.means_x_
        covariances_x_ = stable_lasa.covariances_x_

        def predict(self, X):
            calls.append(np.shape(X))
            return stable_lasa.predict(X)

    plot_streamlines(ax2(), Counting(), bounds=(-55, 5, -10, 25), resolution=30, density=0.3)
    assert calls == [(900, 2)]


def test_streamlines_options(stable_lasa):
    ax = ax2()
    art = plot_streamlines(ax, stable_lasa, bounds=(-55, 5, -10, 25), resolution=20, density=0.3, color="0.3",
                           background=False, attractor=False)
    assert art.background is None and art.attractor is None
    np.testing.assert_allclose(ax.get_xlim(), (-55, 5))
    np.testing.assert_allclose(ax.get_ylim(), (-10, 25))
    np.testing.assert_allclose(art.streamlines.lines.get_colors()[0][:3], [0.3, 0.3, 0.3])


def test_streamlines_non_finite_velocities_are_masked(stable_lasa):
    class Partial:  # f is NaN / inf on the left half of the workspace
        n_dims_ = 2
        attractor_ = stable_lasa.attractor_

        def predict(self, X):
            V = np.array(stable_lasa.predict(X))
            V[X[:, 0] < -25] = np.nan
            V[X[:, 0] < -40] = np.inf
            return V

    art = plot_streamlines(ax2(), Partial(), bounds=(-55, 5, -10, 25), resolution=30, density=0.8)
    segs = np.concatenate(art.streamlines.lines.get_segments())
    assert len(segs) and np.all(np.isfinite(segs))
    assert segs[:, 0].min() > -27  # no streamline enters the masked half (one grid cell is 2 wide)
    assert np.ma.count_masked(art.background.get_array()) > 0


def test_streamlines_3d_model_raises(stable_synth3):
    with pytest.raises(ValueError, match="2-D"):
        plot_streamlines(ax2(), stable_synth3)


def test_streamlines_3d_axes_raises(stable_lasa):
    with pytest.raises(ValueError, match="2-D axes"):
        plot_streamlines(ax3(), stable_lasa)


@pytest.mark.parametrize("bounds", [(1, 0, 0, 1), (0, 1, 0), (0, 1, 0, np.nan), "abcd"])
def test_streamlines_bad_bounds(stable_lasa, bounds):
    with pytest.raises(ValueError, match="bounds"):
        plot_streamlines(ax2(), stable_lasa, bounds=bounds)


def test_streamlines_bad_resolution(stable_lasa):
    with pytest.raises(ValueError, match="resolution"):
        plot_streamlines(ax2(), stable_lasa, resolution=1)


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
    for i, p in enumerate(paths):
        np.testing.assert_allclose(lines[i].get_xydata(), p)  # not the padding
    np.testing.assert_allclose(lines[-1].get_xydata(), [p[0] for p in paths])
    assert lines[-1].get_markerfacecolor() == "none"
    assert ax.get_legend_handles_labels()[1] == ["demonstrations"]


def test_demonstrations_style_and_arrays(lasa_demos):
    ax = ax2()
    lines = plot_demonstrations(ax, np.asarray(lasa_demos.positions), c="b", ls="-", marker="",
                                start_marker=None, label=None)
    assert len(lines) == lasa_demos.n_demos
    np.testing.assert_allclose(lines[1].get_xydata(), lasa_demos.positions[1])
    assert lines[0].get_color() == "b" and lines[0].get_linestyle() == "-"
    assert ax.get_legend_handles_labels()[1] == []
    assert plot_demonstrations(ax2(), []) == []


def test_demonstrations_3d(synth3_demos):
    ax = ax3()
    lines = plot_demonstrations(ax, synth3_demos)
    assert len(lines) == synth3_demos.n_demos + 1
    np.testing.assert_allclose(np.array(lines[0].get_data_3d()).T, synth3_demos.positions[0])


def test_demonstrations_dimension_mismatch(lasa_demos, synth3_demos):
    with pytest.raises(ValueError, match="3-D"):
        plot_demonstrations(ax2(), synth3_demos)
    with pytest.raises(ValueError, match="2-D"):
        plot_demonstrations(ax3(), lasa_demos)


def test_reproductions_2d_and_3d(repro2, repro3):
    lines = plot_reproductions(ax2(), repro2)
    assert len(lines) == repro2.shape[0]
    for line, r in zip(lines, repro2):
        np.testing.assert_allclose(line.get_xydata(), r)
    assert lines[0].get_linestyle() == "-" and lines[0].get_label() == "reproductions"
    assert lines[1].get_label() == "_nolegend_"
    lines3 = plot_reproductions(ax3(), repro3, color="b")
    assert len(lines3) == repro3.shape[0]
    np.testing.assert_allclose(np.array(lines3[2].get_data_3d()).T, repro3[2])
    assert lines3[0].get_color() == "b"


def test_reproductions_single_ragged_and_diverged():
    ax = ax2()
    t = np.linspace(0, 1, 20)
    one = np.stack([t, t**2], 1)
    (line,) = plot_reproductions(ax, one)
    np.testing.assert_allclose(line.get_xydata(), one)
    bad = one.copy()
    bad[10:] = np.inf
    lines = plot_reproductions(ax, [one, bad[:15]])
    assert len(lines) == 2
    assert len(lines[1].get_xydata()) == 15
    np.testing.assert_allclose(lines[1].get_xydata()[:10], one[:10])
    assert np.isnan(lines[1].get_xydata()[10:]).all()  # a gap, not a line to infinity


def test_reproductions_trimmed_at_arrival():
    t = np.linspace(1, 0, 50)
    traj = np.stack([t, 0 * t], 1)
    (line,) = plot_reproductions(ax2(), traj[None], goal=np.zeros(2), tol=0.5)
    x = line.get_xdata()
    first_in = int(np.argmax(t <= 0.5))  # the first sample within tol of the goal is the last one drawn
    np.testing.assert_allclose(x, t[: first_in + 1])


def test_components_2d(stable_lasa):
    ax = ax2()
    patches = plot_components(ax, stable_lasa, n_std=2.0, ec="k")
    assert len(patches) == stable_lasa.n_components_
    for k, e in enumerate(patches):
        np.testing.assert_allclose(e.get_center(), stable_lasa.means_x_[k])
        assert e.get_edgecolor()[:3] == (0.0, 0.0, 0.0)
        ev = np.linalg.eigvalsh(stable_lasa.covariances_x_[k])
        np.testing.assert_allclose(sorted([e.width, e.height]), 2 * 2.0 * np.sqrt(ev), rtol=1e-9)
    assert ax.get_legend_handles_labels()[1] == ["Gaussian components"]


@pytest.mark.parametrize("degrees", [0.0, 30.0, 120.0])
def test_components_orientation(degrees):
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    class M:
        n_dims_ = 2
        means_x_ = np.array([[1.0, -2.0]])
        covariances_x_ = (R @ np.diag([4.0, 1.0]) @ R.T)[None]  # long along the rotated x1 axis

    (e,) = plot_components(ax2(), M(), n_std=1.0)
    assert e.width == pytest.approx(4.0) and e.height == pytest.approx(2.0)
    assert np.sin(np.radians(e.angle - degrees)) == pytest.approx(0.0, abs=1e-9)  # modulo 180 degrees


def test_components_errors(stable_lasa, stable_synth3):
    with pytest.raises(ValueError, match="2-D"):
        plot_components(ax2(), stable_synth3)
    with pytest.raises(ValueError, match="n_std"):
        plot_components(ax2(), stable_lasa, n_std=0)


def test_trajectories_3d(synth3_demos, repro3, stable_synth3):
    ax = ax3()
    out = plot_trajectories_3d(ax, synth3_demos, repro3, stable_synth3.attractor_)
    assert out is ax
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x1", "x2", "x3")
    handles, labels = ax.get_legend_handles_labels()
    assert labels == ["demonstrations", "reproductions", "attractor"]
    star = handles[2]
    np.testing.assert_allclose(np.ravel(star.get_data_3d()), stable_synth3.attractor_)
    np.testing.assert_allclose(np.array(handles[1].get_data_3d()).T, repro3[0])
    with pytest.raises(ValueError, match="3 coordinates"):
        plot_trajectories_3d(ax3(), attractor=[0.0, 1.0])


def test_trajectories_3d_needs_3d_axes(synth3_demos):
    with pytest.raises(ValueError, match="3-D axes"):
        plot_trajectories_3d(ax2(), synth3_demos)


# --------------------------------------------------------------------------
# save_png
# --------------------------------------------------------------------------


def test_save_png_writes_the_figure_at_its_size(tmp_path):
    fig = Figure(figsize=(3.0, 2.0))
    fig.add_subplot().plot([0, 1], [0, 1])
    path = tmp_path / "new" / "dir" / "f.png"
    out = save_png(fig, path, dpi=50)
    assert out == path
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert imread(path).shape[:2] == (100, 150)  # 2 x 3 inches at 50 dpi
    assert sorted(p.name for p in path.parent.iterdir()) == ["f.png"]  # no temporary file left


def test_save_png_failure_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "f.png"
    path.write_bytes(b"old")
    fig = Figure()

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(fig, "savefig", broken)
    with pytest.raises(RuntimeError):
        save_png(fig, path)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
