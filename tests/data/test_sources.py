"""Tests of dspolicy.data.sources: ``load_demonstrations`` from a source string, and the shipped examples."""

from pathlib import Path

import numpy as np
import pytest

from dspolicy.data import load_csv, load_demonstrations, load_lasa, load_npz, make_synthetic, save_csv, save_npz
from dspolicy.exceptions import DataError

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _same(a, b):
    for key in ("positions", "velocities", "times", "lengths", "goal"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_load_demonstrations_dispatch(tmp_path):
    assert load_demonstrations("lasa:Angle") is load_lasa("Angle")
    assert load_demonstrations("  LASA: angle ") is load_lasa("Angle")
    _same(load_demonstrations("synthetic"), make_synthetic(d=3))
    _same(load_demonstrations("synthetic:2d"), make_synthetic(d=2))
    _same(load_demonstrations("Synthetic:5D"), make_synthetic(d=5))
    assert load_demonstrations("synthetic:3d").n_dims == 3
    demos = make_synthetic(n_demos=2, n_steps=30, d=2)
    save_csv(demos, tmp_path / "a.csv")
    save_npz(demos, tmp_path / "a.npz")
    save_csv(demos, tmp_path / "upper.CSV")
    from_csv = load_demonstrations(str(tmp_path / "a.csv"))
    _same(from_csv, load_csv(tmp_path / "a.csv"))
    assert from_csv.name == "a" and from_csv.n_demos == 2
    from_npz = load_demonstrations(tmp_path / "a.npz")
    _same(from_npz, demos)
    assert from_npz.name == "synthetic-2d"  # the .npz stores the name
    assert load_demonstrations(tmp_path / "upper.CSV").n_demos == 2
    assert load_demonstrations(demos) is demos


def test_load_demonstrations_errors(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_demonstrations(str(tmp_path / "missing.csv"))
    with pytest.raises(DataError, match="no such file"):
        load_demonstrations(tmp_path / "missing.npz")
    with pytest.raises(DataError, match="unknown data source 'banana'"):
        load_demonstrations("banana")
    (tmp_path / "a.txt").write_text("demo,t,x1\n")
    with pytest.raises(DataError, match="unknown data source"):
        load_demonstrations(str(tmp_path / "a.txt"))
    for bad in ("synthetic:0d", "synthetic:2", "synthetic:d", "synthetic2d"):
        with pytest.raises(DataError, match="unknown data source"):
            load_demonstrations(bad)
    with pytest.raises(DataError, match="Nope"):
        load_demonstrations("lasa:Nope")
    with pytest.raises(DataError, match="must be a string or a path, got int"):
        load_demonstrations(3)


def test_example_files_load():
    demos = load_demonstrations(str(EXAMPLES / "demos_3d.csv"))
    assert demos.positions.shape == (3, 100, 3)
    assert demos.name == "demos_3d"
    assert np.linalg.norm(demos.goal) < 1e-3
    d2 = load_npz(EXAMPLES / "demos_3d.npz")
    np.testing.assert_allclose(d2.positions, demos.positions, atol=1e-6)
    _same(load_demonstrations(EXAMPLES / "demos_3d.npz"), d2)
