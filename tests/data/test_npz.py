"""Tests of dspolicy.data._npz: demonstrations in NumPy ``.npz`` archives (docs/data_format.md)."""

import logging
import os
from pathlib import Path

import numpy as np
import pytest

from dspolicy.data import NPZ_FORMAT_VERSION, Demonstrations, load_csv, load_npz, save_npz
from dspolicy.exceptions import DataError, OutlierDemoWarning

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def circle_demos(n_demos=3, n=200, dt=0.01):
    """Demos x(t) = (cos(t + phi), sin(t + phi)) with closed-form velocities."""
    t = np.arange(n) * dt
    ph = 0.02 * np.arange(n_demos)[:, None]
    P = np.stack([np.cos(t + ph), np.sin(t + ph)], axis=-1)
    V = np.stack([-np.sin(t + ph), np.cos(t + ph)], axis=-1)
    return P, V, t


def line_demo(n=50, d=2):
    """One straight demo from (1, ..., 1) to the origin."""
    s = np.linspace(1.0, 0.0, n)
    return np.repeat(s[:, None], d, axis=1)


def test_npz_round_trip(tmp_path):
    demos = Demonstrations.from_list(
        [line_demo(10), line_demo(20) * 1.2], dt=0.05, goal=[0.01, 0.02], name="ragged"
    )
    path = tmp_path / "d.npz"
    assert save_npz(demos, path) is None
    back = load_npz(path)
    assert back.name == "ragged"
    for key in ("positions", "velocities", "times", "lengths", "goal"):
        np.testing.assert_array_equal(getattr(back, key), getattr(demos, key))
    with np.load(path, allow_pickle=False) as f:
        assert set(f.files) == {"positions", "velocities", "times", "lengths", "goal", "name",
                                "format_version"}
        assert int(f["format_version"]) == NPZ_FORMAT_VERSION == 1
        assert f["name"].shape == () and f["name"].dtype.kind == "U" and str(f["name"]) == "ragged"
        # the padded arrays are stored as they are, with the lengths
        np.testing.assert_array_equal(f["positions"], demos.positions)
        np.testing.assert_array_equal(f["lengths"], [10, 20])
    assert os.listdir(tmp_path) == ["d.npz"]


def test_save_npz_is_a_function_not_a_method():
    assert not hasattr(Demonstrations, "save_npz")


def test_save_npz_writes_the_path_as_given(tmp_path):
    demos = Demonstrations(line_demo(10)[None], dt=0.1)
    save_npz(demos, tmp_path / "demos.data")
    assert os.listdir(tmp_path) == ["demos.data"]  # no ".npz" appended
    assert load_npz(tmp_path / "demos.data").name == "demonstrations"  # the stored name, not the stem


def test_save_npz_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "d.npz"
    path.write_bytes(b"old")

    def boom(src, dst):
        raise OSError("no space left")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="no space"):
        save_npz(Demonstrations(line_demo(10)[None], dt=0.1), path)
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["d.npz"]


def test_save_npz_needs_demonstrations(tmp_path):
    with pytest.raises(DataError, match="Demonstrations"):
        save_npz({"positions": np.zeros((1, 3, 2))}, tmp_path / "x.npz")
    assert os.listdir(tmp_path) == []


def test_npz_minimal(tmp_path):
    P, V, _ = circle_demos()
    p = tmp_path / "min.npz"
    np.savez(p, positions=P, dt=0.01)
    d = load_npz(p)
    assert d.name == "min" and d.dt == pytest.approx(0.01)
    np.testing.assert_allclose(d.velocities, V, atol=1e-3)  # finite differences
    np.testing.assert_allclose(d.goal, P[:, -1].mean(axis=0))
    np.testing.assert_array_equal(d.lengths, [200] * 3)


def test_npz_times_and_lengths_are_used(tmp_path):
    P, V, t = circle_demos()
    tt = np.tile(2 * t, (3, 1))
    P[0, 150:] = 7.0  # past the length: ignored
    np.savez(tmp_path / "times.npz", positions=P, velocities=V, times=tt, lengths=[150, 200, 200],
             goal=[1.0, 0.0], name=np.array("circle"))
    with pytest.warns(OutlierDemoWarning, match="demo 0"):  # it ends early, away from the others
        d = load_npz(tmp_path / "times.npz")
    assert d.name == "circle"
    np.testing.assert_array_equal(d.times[0, :150], tt[0, :150])
    np.testing.assert_array_equal(d.lengths, [150, 200, 200])
    np.testing.assert_array_equal(d.positions[0, 150:], np.repeat(P[0, 149:150], 50, axis=0))
    np.testing.assert_array_equal(d.goal, [1.0, 0.0])
    assert d.dt == pytest.approx(0.02)


def test_npz_with_both_dt_and_times_is_refused(tmp_path):
    # which one would be meant is not clear (they may disagree), so the file is refused, naming both keys
    P, V, t = circle_demos()
    path = tmp_path / "both.npz"
    np.savez(path, positions=P, velocities=V, times=np.tile(t, (3, 1)), dt=0.01)  # even when they agree
    with pytest.raises(DataError) as err:
        load_npz(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and "both 'dt' and 'times'" in msg and "give one of them" in msg
    assert "\n" not in msg
    np.savez(path, positions=P, velocities=V, dt=0.01)  # one of them: fine
    assert load_npz(path).dt == pytest.approx(0.01)


def test_npz_values_must_be_bounded(tmp_path):
    P, V, _ = circle_demos()
    P[1, 5, 0] = 1e308
    path = tmp_path / "huge.npz"
    np.savez(path, positions=P, dt=0.01)
    with pytest.raises(DataError) as err:
        load_npz(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: demo 1 positions: value 1e+308 at sample 5, coordinate 1 is too large")
    assert "at most 1e+12 in magnitude" in msg
    np.savez(path, positions=P[[0, 2]], velocities=V[[0, 2]] * 1e13, dt=0.01)
    with pytest.raises(DataError, match=r"huge.npz: demo 0 velocities: value .* is too large"):
        load_npz(path)


def test_npz_validation_errors_name_the_file(tmp_path):
    P, _, _ = circle_demos()
    P[2, 7, 1] = np.nan
    path = tmp_path / "nan.npz"
    np.savez(path, positions=P, dt=0.01)
    with pytest.raises(DataError, match=f"^{path}: demo 2 contains NaN or inf"):
        load_npz(path)


def test_npz_unknown_key_is_logged_and_ignored(tmp_path, caplog):
    P, V, _ = circle_demos()
    np.savez(tmp_path / "extra.npz", positions=P, velocities=V, dt=0.01, comment=np.array([1, 2]))
    with caplog.at_level(logging.WARNING, logger="dspolicy.data._npz"):
        d = load_npz(tmp_path / "extra.npz")
    assert "ignoring unknown key(s) comment" in caplog.text
    np.testing.assert_array_equal(d.velocities, V)


def test_npz_errors(tmp_path):
    P, V, _ = circle_demos()

    np.savez(tmp_path / "nopos.npz", velocities=V, dt=0.01)
    with pytest.raises(DataError, match="missing key 'positions'"):
        load_npz(tmp_path / "nopos.npz")

    np.savez(tmp_path / "notime.npz", positions=P)
    with pytest.raises(DataError, match="notime.npz: has neither 'dt' nor 'times'"):
        load_npz(tmp_path / "notime.npz")

    np.savez(tmp_path / "shape.npz", positions=P[0], dt=0.01)
    with pytest.raises(DataError, match="3-D"):
        load_npz(tmp_path / "shape.npz")

    np.savez(tmp_path / "obj.npz", positions=np.array([P, "x"], dtype=object), dt=0.01)
    with pytest.raises(DataError, match="not a dspolicy demonstrations file"):
        load_npz(tmp_path / "obj.npz")

    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(DataError, match="not a dspolicy demonstrations file"):
        load_npz(tmp_path / "junk.npz")

    np.save(tmp_path / "single.npy", P)
    with pytest.raises(DataError, match="single .npy array"):
        load_npz(tmp_path / "single.npy")

    np.savez(tmp_path / "v2.npz", positions=P, dt=0.01, format_version=2)
    with pytest.raises(DataError, match="unsupported format_version 2"):
        load_npz(tmp_path / "v2.npz")

    np.savez(tmp_path / "v0.npz", positions=P, dt=0.01, format_version=0)
    with pytest.raises(DataError, match="unsupported format_version 0"):
        load_npz(tmp_path / "v0.npz")

    np.savez(tmp_path / "vf.npz", positions=P, dt=0.01, format_version=1.0)
    with pytest.raises(DataError, match="format_version must be a 0-d integer"):
        load_npz(tmp_path / "vf.npz")

    np.savez(tmp_path / "str.npz", positions=P.astype(str), dt=0.01)
    with pytest.raises(DataError, match="non-numeric dtype"):
        load_npz(tmp_path / "str.npz")

    np.savez(tmp_path / "dt2.npz", positions=P, dt=[0.01, 0.02])
    with pytest.raises(DataError, match="'dt' must be a scalar"):
        load_npz(tmp_path / "dt2.npz")

    np.savez(tmp_path / "name.npz", positions=P, dt=0.01, name=np.array(["a", "b"]))
    with pytest.raises(DataError, match="'name' must be a 0-d string"):
        load_npz(tmp_path / "name.npz")

    with pytest.raises(DataError, match="no such file"):
        load_npz(tmp_path / "missing.npz")


def test_example_npz_matches_example_csv():
    npz = EXAMPLES / "demos_3d.npz"
    d = load_npz(npz)
    c = load_csv(EXAMPLES / "demos_3d.csv")
    assert d.positions.shape == (3, 100, 3)
    np.testing.assert_allclose(d.positions, c.positions, atol=1e-6)
