"""Tests of dspolicy.data._csv: long-format CSV files ``demo, t, x1..xd[, dx1..dxd]`` (docs/data_format.md)."""

import os
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dspolicy.data import Demonstrations, load_csv, make_synthetic, save_csv
from dspolicy.exceptions import DataError, OutlierDemoWarning


def line_demo(n=50, d=2):
    """One straight demo from (1, ..., 1) to the origin."""
    s = np.linspace(1.0, 0.0, n)
    return np.repeat(s[:, None], d, axis=1)


def _write(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD_ROWS = "0,0,1,1\n0,1,0.5,0.5\n0,2,0,0\n"


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------


def test_save_csv_text_by_hand(tmp_path):
    demos = Demonstrations.from_list(
        [np.array([[1.0, 2.0], [0.5, 1.0], [0.0, 0.0]]), np.array([[3.0, -1.0], [2.0, -0.5], [0.0, 0.0],
                                                                 [0.0, 0.0]])],
        velocities=[np.array([[-1.0, -2.0], [-1.0, -2.0], [-1.0, -2.0]]), np.array([[-2.0, 1.0], [-3.0, 1.0],
                                                                                   [-1.0, 0.25], [0.0, 0.0]])],
        times=[np.array([0.0, 0.5, 1.0]), np.array([0.0, 1.0, 2.0, 2.5])],
    )
    path = tmp_path / "hand.csv"
    assert save_csv(demos, path) is None
    # only valid samples are written (demo 0 has no padded row)
    assert path.read_text() == (
        "demo,t,x1,x2,dx1,dx2\n"
        "0,0.0,1.0,2.0,-1.0,-2.0\n"
        "0,0.5,0.5,1.0,-1.0,-2.0\n"
        "0,1.0,0.0,0.0,-1.0,-2.0\n"
        "1,0.0,3.0,-1.0,-2.0,1.0\n"
        "1,1.0,2.0,-0.5,-3.0,1.0\n"
        "1,2.0,0.0,0.0,-1.0,0.25\n"
        "1,2.5,0.0,0.0,0.0,0.0\n"
    )
    assert os.listdir(tmp_path) == ["hand.csv"]


def test_save_csv_decimals(tmp_path):
    p = np.array([[1.23456, -0.0004], [0.5, 0.33333], [0.0, 0.0]])
    demos = Demonstrations.from_list([p], velocities=[-p], times=[np.array([0.0, 0.123456, 0.3])])
    path = tmp_path / "round.csv"
    save_csv(demos, path, decimals=2)
    lines = path.read_text().splitlines()
    # rounded to 2 decimals, and -0.0004 -> 0.0 (never "-0.0")
    assert lines[1] == "0,0.0,1.23,0.0,-1.23,0.0"
    assert lines[2] == "0,0.12,0.5,0.33,-0.5,-0.33"
    assert "-0.0" not in path.read_text()
    back = load_csv(path)
    np.testing.assert_allclose(back.positions, demos.positions, atol=0.005)


def test_save_csv_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "demos.csv"
    path.write_text("old")

    def boom(src, dst):
        raise OSError("no space left")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="no space"):
        save_csv(make_synthetic(n_demos=2, n_steps=10, d=2), path)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["demos.csv"]


def test_save_csv_needs_demonstrations(tmp_path):
    with pytest.raises(DataError, match="Demonstrations"):
        save_csv(np.zeros((1, 3, 2)), tmp_path / "x.csv")
    assert os.listdir(tmp_path) == []


# --------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3])
def test_csv_round_trip(tmp_path, d):
    demos = make_synthetic(n_demos=3, n_steps=40, d=d, noise=0.01, seed=d)
    path = tmp_path / f"demos{d}.csv"
    save_csv(demos, path)
    back = load_csv(path)
    assert back.name == f"demos{d}"
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.velocities, demos.velocities)
    np.testing.assert_array_equal(back.times, demos.times)
    np.testing.assert_array_equal(back.lengths, demos.lengths)


def test_csv_ragged_round_trip_and_no_velocity_columns(tmp_path):
    demos = Demonstrations.from_list([line_demo(5), line_demo(9) * 1.1], dt=0.5)
    path = tmp_path / "r.csv"
    save_csv(demos, path)
    back = load_csv(path, name="r2")
    assert back.name == "r2"
    np.testing.assert_array_equal(back.lengths, [5, 9])
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.velocities, demos.velocities)
    np.testing.assert_array_equal(back.times, demos.times)  # the padding is rebuilt the same way
    # without dx columns: finite differences; ids need not start at 0
    path2 = tmp_path / "nov.csv"
    path2.write_text(
        "# units: m, s\ndemo,t,x1\n7,0,1.0\n7,0.5,0.5\n\n7,1.0,0.0\n3,0,2\n3,1,1\n3,2,0\n"
    )
    d2 = load_csv(path2)
    assert d2.lengths.tolist() == [3, 3]
    np.testing.assert_allclose(d2.velocities[0, :, 0], -1.0)
    np.testing.assert_allclose(d2.positions[0, :, 0], [1, 0.5, 0])  # demos in order of first appearance
    np.testing.assert_allclose(d2.positions[1, :, 0], [2, 1, 0])
    np.testing.assert_allclose(d2.times[1], [0, 1, 2])


def test_csv_column_order_case_bom_and_goal(tmp_path):
    p = tmp_path / "free.csv"
    # columns in any order, upper case, a UTF-8 byte-order mark, spaces around cells
    p.write_bytes("\ufeffX2, T ,dx2,x1,Demo,DX1\n 0.5,0,-1,1,0,-2\n0,1,-1,0,0,-2\n-0.5,2,-1,-1,0,-2\n".encode())
    demos = load_csv(p, goal=[-1.0, -0.5])
    np.testing.assert_array_equal(demos.positions[0], [[1, 0.5], [0, 0], [-1, -0.5]])
    np.testing.assert_array_equal(demos.velocities[0], [[-2, -1], [-2, -1], [-2, -1]])
    np.testing.assert_array_equal(demos.times[0], [0, 1, 2])
    np.testing.assert_array_equal(demos.goal, [-1.0, -0.5])
    assert demos.name == "free"


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n_demos=st.integers(1, 3),
    d=st.integers(1, 3),
    data=st.data(),
)
def test_csv_round_trip_property(tmp_path, n_demos, d, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    P, V, T = [], [], []
    for _ in range(n_demos):
        n = data.draw(st.integers(3, 6))
        scale = data.draw(st.sampled_from([1e-6, 1.0, 1e4]))
        P.append(rng.normal(size=(n, d)) * scale)
        V.append(rng.normal(size=(n, d)) * scale + 1.0)
        T.append(np.cumsum(rng.uniform(1e-3, 1.0, n)) + data.draw(st.floats(-10, 10)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OutlierDemoWarning)
        demos = Demonstrations.from_list(P, velocities=V, times=T)
        path = tmp_path / "prop.csv"
        save_csv(demos, path)
        back = load_csv(path)
    np.testing.assert_array_equal(back.positions, demos.positions)
    np.testing.assert_array_equal(back.velocities, demos.velocities)
    np.testing.assert_array_equal(back.times, demos.times)
    np.testing.assert_array_equal(back.lengths, demos.lengths)
    np.testing.assert_array_equal(back.goal, demos.goal)
    assert os.listdir(tmp_path).count("prop.csv") == 1
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


# --------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------


def test_csv_bad_number_names_line(tmp_path):
    p = _write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,1,abc,0.5\n0,2,0,0\n")
    with pytest.raises(DataError, match="line 3: could not parse 'abc' as a number .column 'x1'."):
        load_csv(p)


def test_csv_missing_column(tmp_path):
    with pytest.raises(DataError, match="missing column.*'t'"):
        load_csv(_write(tmp_path, "demo,x1,x2\n0,1,1\n0,2,2\n0,3,3\n"))
    with pytest.raises(DataError, match="'demo'"):
        load_csv(_write(tmp_path, "t,x1,x2\n0,1,1\n1,2,2\n2,3,3\n"))
    with pytest.raises(DataError, match="x1"):
        load_csv(_write(tmp_path, "demo,t,x2\n" + "0,0,1\n0,1,0.5\n0,2,0\n"))
    with pytest.raises(DataError, match="missing position column.s. x2"):
        load_csv(_write(tmp_path, "demo,t,x1,x3\n0,0,1,1\n0,1,0.5,0.5\n0,2,0,0\n"))


def test_csv_velocity_columns_must_match(tmp_path):
    with pytest.raises(DataError, match="velocity columns must be dx1..dx2: missing dx2"):
        load_csv(_write(tmp_path, "demo,t,x1,x2,dx1\n0,0,1,1,1\n0,1,0.5,0.5,1\n0,2,0,0,1\n"))
    with pytest.raises(DataError, match="no position column for dx2"):
        load_csv(_write(tmp_path, "demo,t,x1,dx1,dx2\n0,0,1,1,1\n0,1,0.5,1,1\n0,2,0,1,1\n"))


def test_csv_unknown_and_duplicate_columns(tmp_path):
    with pytest.raises(DataError, match="unknown column.*'speed'"):
        load_csv(_write(tmp_path, "demo,t,x1,x2,speed\n0,0,1,1,3\n0,1,0.5,0.5,2\n0,2,0,0,1\n"))
    with pytest.raises(DataError, match="unknown column.*'x0'"):
        load_csv(_write(tmp_path, "demo,t,x0\n0,0,1\n0,1,0.5\n0,2,0\n"))
    with pytest.raises(DataError, match="line 1: duplicate column.s. 'x1'"):
        load_csv(_write(tmp_path, "demo,t,x1,X1\n0,0,1,1\n0,1,0.5,0.5\n0,2,0,0\n"))


def test_csv_other_errors(tmp_path):
    with pytest.raises(DataError, match="line 3: expected 4 fields"):
        load_csv(_write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,1,0.5\n0,2,0,0\n"))
    with pytest.raises(DataError, match="line 1: a header row is required"):
        load_csv(_write(tmp_path, GOOD_ROWS))
    with pytest.raises(DataError, match="line 3: t=0"):
        load_csv(_write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,0,0.5,0.5\n0,2,0,0\n"))
    with pytest.raises(DataError, match="line 8: demo 0 appears again.*contiguous"):
        load_csv(
            _write(tmp_path, "demo,t,x1\n0,0,1\n0,1,0.5\n0,2,0\n1,0,1\n1,1,.5\n1,2,0\n0,3,0\n")
        )
    with pytest.raises(DataError, match="line 2: demo 0 has only 2 samples"):
        load_csv(_write(tmp_path, "demo,t,x1\n0,0,1\n0,1,0\n"))
    with pytest.raises(DataError, match="line 2: NaN or inf"):
        load_csv(_write(tmp_path, "demo,t,x1\n0,0,nan\n0,1,0\n0,2,1\n"))
    with pytest.raises(DataError, match="line 3: demo id '1.5' is not an integer"):
        load_csv(_write(tmp_path, "demo,t,x1\n0,0,1\n1.5,1,0\n0,2,1\n"))
    with pytest.raises(DataError, match="empty CSV"):
        load_csv(_write(tmp_path, "# only a comment\n\n"))
    with pytest.raises(DataError, match="no data rows"):
        load_csv(_write(tmp_path, "demo,t,x1\n"))
    (tmp_path / "latin1.csv").write_bytes("demo,t,x1\n0,0,1\xe9\n".encode("latin-1"))
    with pytest.raises(DataError, match="not a UTF-8"):
        load_csv(tmp_path / "latin1.csv")
    with pytest.raises(DataError, match="no such file"):
        load_csv(tmp_path / "nope.csv")
    with pytest.raises(DataError, match="no such file"):
        load_csv(tmp_path)  # a folder is not a file


@pytest.mark.parametrize("cell, col", [("1e308", "x2"), ("-1e308", "x1"), ("2e12", "t"), ("1e13", "dx1")])
def test_csv_huge_value_is_refused_naming_file_line_column_and_value(tmp_path, cell, col):
    # 1e308 used to overflow in the finite differences and be reported as "all velocities are zero"
    rows = [["0", "0", "1", "1", "1", "1"], ["0", "1", "0.5", "0.5", "1", "1"], ["0", "2", "0", "0", "1", "1"]]
    names = ["demo", "t", "x1", "x2", "dx1", "dx2"]
    rows[1][names.index(col)] = cell
    p = _write(tmp_path, ",".join(names) + "\n" + "".join(",".join(r) + "\n" for r in rows), "huge.csv")
    with pytest.raises(DataError) as err:
        load_csv(p)
    msg = str(err.value)
    assert msg.startswith(f"{p}: line 3: {cell} in column '{col}' is too large")
    assert "at most 1e+12 in magnitude" in msg and "\n" not in msg


def test_csv_bound_is_inclusive_and_applies_to_computed_velocities(tmp_path):
    # 1e12 itself is accepted; velocities from steps too small for the positions are refused
    ok = load_csv(_write(tmp_path, "demo,t,x1\n0,0,1e12\n0,1,0\n0,2,-1e12\n", "edge.csv"))
    assert ok.positions.max() == 1e12
    p = _write(tmp_path, "demo,t,x1\n0,0,1e12\n0,1e-300,0\n0,2e-300,-1e12\n", "steps.csv")
    with pytest.raises(DataError, match=r"steps.csv: demo 0: the velocities computed .* exceed 1e\+12"):
        load_csv(p)


def test_csv_errors_name_the_file(tmp_path):
    p = _write(tmp_path, "demo,t,x1,x2\n0,0,1,1\n0,1,abc,0.5\n0,2,0,0\n", "named.csv")
    with pytest.raises(DataError, match=f"^{p}: line 3: could not parse 'abc'"):
        load_csv(p)
    p = _write(tmp_path, "demo,t,x1\n0,0,1\n0,1,1\n0,2,1\n", "still.csv")  # a Demonstrations error
    with pytest.raises(DataError, match=f"^{p}: all velocities are zero"):
        load_csv(p)
    (tmp_path / "latin1.csv").write_bytes("demo,t,x1\n0,0,1\xe9\n".encode("latin-1"))
    with pytest.raises(DataError) as err:
        load_csv(tmp_path / "latin1.csv")
    assert str(err.value).count(str(tmp_path / "latin1.csv")) == 1  # named once
