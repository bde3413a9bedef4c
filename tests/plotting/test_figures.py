"""Whole figures of a DS (dspolicy.plotting.figures): ds_figure, save_ds_figure, the LASA grid, time series.

The figures are read back: their axes and lines (against the data drawn
and the reproductions computed here), and the written PNGs (size in pixels
= size in inches x dpi, and real content).
"""

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse
from plotting_helpers import assert_png_with_content

from dspolicy.data import make_synthetic
from dspolicy.plotting import (
    default_bounds,
    ds_figure,
    plot_lasa_grid,
    save_ds_figure,
    save_time_series_figure,
)


@pytest.fixture(scope="module")
def repro2(stable_lasa, lasa_demos):
    # the n_steps of reproductions="auto" (twice the demos' length): one JAX compile for both
    return stable_lasa.simulate(lasa_demos.positions[:, 0], dt=lasa_demos.dt, n_steps=2 * lasa_demos.n_steps)


@pytest.fixture(scope="module")
def repro3(stable_synth3, synth3_demos):
    return stable_synth3.simulate(synth3_demos.positions[:, 0], dt=synth3_demos.dt, n_steps=80)


def solid_lines(ax):
    """The reproductions drawn into ``ax`` (the only solid Line2D objects of a DS figure)."""
    return [ln for ln in ax.lines if ln.get_linestyle() == "-"]


def ellipses(ax):
    return [p for p in ax.patches if isinstance(p, Ellipse)]  # the other patches are streamline arrows


def legend_texts(fig):
    return {t.get_text() for t in fig.legends[0].get_texts()}


# --------------------------------------------------------------------------
# ds_figure
# --------------------------------------------------------------------------


def test_ds_figure_2d(stable_lasa, lasa_demos, repro2):
    fig = ds_figure(stable_lasa, lasa_demos, repro2, title="Sine test", resolution=40, density=0.5)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert ax.get_title() == "Sine test"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x1", "x2")
    assert ax.get_aspect() == 1.0
    assert len(fig.legends) == 1
    assert {"demonstrations", "reproductions", "attractor", "Gaussian components"} <= legend_texts(fig)
    np.testing.assert_allclose(ax.get_xlim(), default_bounds(stable_lasa, lasa_demos)[:2])
    np.testing.assert_allclose(ax.get_ylim(), default_bounds(stable_lasa, lasa_demos)[2:])
    lines = solid_lines(ax)
    assert len(lines) == len(repro2)
    for line, r in zip(lines, repro2):
        np.testing.assert_allclose(line.get_xydata(), r)
    assert len(ellipses(ax)) == stable_lasa.n_components_
    bare = ds_figure(stable_lasa, lasa_demos, repro2, components=False, resolution=20, density=0.3)
    assert ellipses(bare.axes[0]) == []


def test_ds_figure_model_only_and_auto(stable_lasa, lasa_demos, repro2):
    fig = ds_figure(stable_lasa, resolution=20, density=0.3)
    assert fig.axes[0].get_title() == f"StableDS (K={stable_lasa.n_components_})"
    assert solid_lines(fig.axes[0]) == []
    fig = ds_figure(stable_lasa, lasa_demos, "auto", resolution=20, density=0.3)
    assert fig.axes[0].get_title() == f"{lasa_demos.name}: StableDS (K={stable_lasa.n_components_})"
    assert "reproductions" in legend_texts(fig)
    # "auto": from the demos' starts, with their time step, twice their length
    for line, r in zip(solid_lines(fig.axes[0]), repro2, strict=True):
        np.testing.assert_allclose(line.get_xydata(), r)
    with pytest.raises(ValueError, match="auto"):
        ds_figure(stable_lasa, None, "auto")
    with pytest.raises(ValueError, match="auto"):
        ds_figure(stable_lasa, lasa_demos, "all")


def test_ds_figure_3d(stable_synth3, synth3_demos, repro3):
    fig = ds_figure(stable_synth3, synth3_demos, repro3)
    ax = fig.axes[0]
    assert ax.name == "3d"
    assert {"demonstrations", "reproductions", "attractor"} <= legend_texts(fig)
    drawn = [np.array(ln.get_data_3d()).T for ln in solid_lines(ax)]
    assert len(drawn) == len(repro3)
    for d, r in zip(drawn, repro3):
        np.testing.assert_allclose(d, r)


def test_ds_figure_dimension_mismatch(stable_lasa, synth3_demos):
    with pytest.raises(ValueError, match="dimension"):
        ds_figure(stable_lasa, synth3_demos)
    with pytest.raises(ValueError, match="2-D and 3-D"):
        ds_figure(SimpleNamespace(n_dims_=4))


# --------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------


def test_save_ds_figure_2d(tmp_path, stable_lasa, lasa_demos, repro2):
    path = tmp_path / "new" / "dir" / "fig.png"
    out = save_ds_figure(path, stable_lasa, lasa_demos, repro2, resolution=40, density=0.8)
    assert out == path
    assert_png_with_content(path, shape=(720, 720))  # 6 x 6 inches at dpi 120
    save_ds_figure(path, stable_lasa, lasa_demos, repro2, resolution=20, density=0.3, dpi=50)  # overwrites
    assert_png_with_content(path, shape=(300, 300))


def test_save_ds_figure_3d(tmp_path, stable_synth3, synth3_demos, repro3):
    path = tmp_path / "fig3.png"
    save_ds_figure(path, stable_synth3, synth3_demos, repro3)
    assert_png_with_content(path, shape=(720, 780))  # 6.5 x 6 inches


def test_blank_figure_fails_content_check(tmp_path):
    fig = Figure()
    FigureCanvasAgg(fig)
    fig.savefig(tmp_path / "blank.png")
    with pytest.raises(AssertionError):
        assert_png_with_content(tmp_path / "blank.png")


def test_plot_lasa_grid(tmp_path, stable_lasa, lasa_demos, repro2, stable_synth3, synth3_demos, repro3):
    train, test = lasa_demos.select([0, 1, 2]), lasa_demos.select([3])
    results = [
        ("Sine", stable_lasa, train, test, repro2[:3], repro2[3:]),
        ("Sine (no test)", stable_lasa, lasa_demos, None, repro2, None),
        ("synthetic 3-D", stable_synth3, synth3_demos, None, repro3, None),
    ]
    path = tmp_path / "grid" / "lasa.png"
    out = plot_lasa_grid(results, path, resolution=20, density=0.4, title="benchmark")
    assert out == path
    # ceil(sqrt(3)) = 2 columns, 2 rows of 2.4-inch panels and 0.5 inch for the legend, at 120 dpi
    assert_png_with_content(path, shape=(round((2 * 2.4 + 0.5) * 120), round(2 * 2.4 * 120)))
    plot_lasa_grid(results, path, ncols=3, resolution=20, density=0.3)
    assert_png_with_content(path, shape=(round((2.4 + 0.5) * 120), round(3 * 2.4 * 120)))


def test_plot_lasa_grid_errors(tmp_path, stable_lasa):
    with pytest.raises(ValueError, match="at least one"):
        plot_lasa_grid([], tmp_path / "x.png")
    with pytest.raises(ValueError, match="results\\[0\\]"):
        plot_lasa_grid([("Sine", stable_lasa)], tmp_path / "x.png")
    with pytest.raises(ValueError, match="ncols"):
        plot_lasa_grid([("Sine", stable_lasa, None, None, None, None)], tmp_path / "x.png", ncols=-1)
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("d", [1, 4])
def test_save_time_series_figure_one_panel_per_dimension(tmp_path, d):
    demos = make_synthetic(n_demos=2, n_steps=30, d=d, seed=0)
    repro = np.asarray(demos.positions)[:, ::-1]  # any (n, T, d) array
    path = save_time_series_figure(tmp_path / "ts.png", demos, repro, title="t")
    assert path == tmp_path / "ts.png"
    # 6 inches wide, 1.8 + 1.6 d high, at 120 dpi
    assert_png_with_content(path, shape=(round((1.8 + 1.6 * d) * 120), 720))
