"""dspolicy.learn.fitdata: the inputs of ``fit`` (docs/method.md, sections 2.1 and 2.5).

``as_fit_data`` validates and stacks the samples, ``demo_positions`` reads the
starts, ``rms_radius`` is the unit ``s`` of the fits' scaled coordinates, and
``resolve_n_components`` reads ``n_components``.  The bad-input cases are also
run through ``StableDS.fit`` and ``GMRDS.fit``, which must refuse them before
any fitting.
"""

import logging

import numpy as np
import pytest

from dspolicy import GMRDS, StableDS
from dspolicy.data import Demonstrations
from dspolicy.exceptions import DataError
from dspolicy.learn.fitdata import as_fit_data, demo_positions, resolve_n_components, rms_radius
from dspolicy.learn.gmm import select_n_components_bic


def _good(n_demos=2, n=20, d=2):
    rng = np.random.default_rng(0)
    X = np.cumsum(rng.normal(size=(n_demos, n, d)), axis=1)
    return X, np.gradient(X, axis=1)


def _bad_inputs():
    X, V = _good()
    Xn = X.copy()
    Xn[1, 5, 0] = np.nan
    Vi = V.copy()
    Vi[0, 3, 1] = np.inf
    return [
        ("nan-in-X", (Xn, V), {}, "NaN"),
        ("inf-in-Xdot", (X, Vi), {}, "inf"),
        ("fewer-than-3", (X[0, :2], V[0, :2]), {}, "at least 3 samples"),
        ("fewer-than-3-demos", (X[:1, :2], V[:1, :2]), {}, "at least 3 samples"),
        ("shape-mismatch", (X, V[:, :-1]), {}, "different shapes"),
        ("zero-velocities", (X, np.zeros_like(V)), {}, "velocities are zero"),
        ("no-Xdot", (X,), {}, "Xdot is required"),
        ("bad-rank", (X[0, :, 0], V[0, :, 0]), {}, "shape"),
        ("attractor-dim", (X, V), {"attractor": np.zeros(3)}, "attractor"),
        ("attractor-nan", (X, V), {"attractor": np.array([np.nan, 0.0])}, "attractor"),
    ]


# --------------------------------------------------------------------------
# as_fit_data
# --------------------------------------------------------------------------


def test_three_dimensional_arrays_are_stacked_in_demo_order():
    X, V = _good(n_demos=3, n=7)
    Xs, Vs, xg = as_fit_data(X, V)
    np.testing.assert_array_equal(Xs, np.concatenate(list(X)))
    np.testing.assert_array_equal(Vs, np.concatenate(list(V)))
    # the default attractor is the mean of the demos' end points
    np.testing.assert_allclose(xg, X[:, -1].mean(axis=0), rtol=1e-15)


def test_a_two_dimensional_array_is_one_demonstration():
    X, V = _good(n_demos=1, n=9)
    Xs, Vs, xg = as_fit_data(X[0], V[0])
    np.testing.assert_array_equal(Xs, X[0])
    np.testing.assert_array_equal(Vs, V[0])
    np.testing.assert_array_equal(xg, X[0, -1])  # its last row is the end point


def test_explicit_attractor_is_kept():
    X, V = _good()
    _, _, xg = as_fit_data(X, V, attractor=[[0.5, -2.0]])  # any shape with d entries
    np.testing.assert_array_equal(xg, [0.5, -2.0])


def test_demonstrations_use_their_goal_and_valid_samples():
    rng = np.random.default_rng(1)
    P = [np.cumsum(rng.normal(size=(n, 2)), axis=0) for n in (6, 9)]
    P = [p - p[-1] for p in P]  # a common end point (no outlier warning)
    demos = Demonstrations.from_list(P, dt=0.1, goal=[1.0, 2.0])
    X, Xdot, xg = as_fit_data(demos)
    np.testing.assert_array_equal(X, np.concatenate(P))  # the padding of the short demo is left out
    np.testing.assert_array_equal(Xdot, demos.stacked()[1])
    np.testing.assert_array_equal(xg, [1.0, 2.0])
    _, _, xg2 = as_fit_data(demos, attractor=[0.0, 0.0])
    np.testing.assert_array_equal(xg2, [0.0, 0.0])


@pytest.mark.parametrize("case", _bad_inputs(), ids=lambda c: c[0])
def test_as_fit_data_refuses_bad_inputs(case):
    _, args, kwargs, match = case
    with pytest.raises(DataError, match=match):
        as_fit_data(*args, **kwargs)


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
@pytest.mark.parametrize("case", _bad_inputs(), ids=lambda c: c[0])
def test_fit_refuses_bad_inputs_with_a_value_error(cls, case):
    _, args, kwargs, match = case
    with pytest.raises(ValueError, match=match) as info:
        cls(2).fit(*args, **kwargs)
    assert isinstance(info.value, DataError)


def test_data_error_is_a_value_error():
    assert issubclass(DataError, ValueError)


# --------------------------------------------------------------------------
# demo_positions, rms_radius
# --------------------------------------------------------------------------


def test_demo_positions():
    X, _ = _good(n_demos=3, n=5)
    np.testing.assert_array_equal(demo_positions(X), X)
    np.testing.assert_array_equal(demo_positions(X[1]), X[1][None])
    rng = np.random.default_rng(2)
    P = [rng.normal(size=(n, 2)) for n in (4, 6)]
    P = [p - p[-1] for p in P]
    demos = Demonstrations.from_list(P, dt=0.1)
    out = demo_positions(demos)
    np.testing.assert_array_equal(out[0, :4], P[0])
    np.testing.assert_array_equal(out[0, 4:], [P[0][-1]] * 2)  # ragged: padded by holding the end point
    np.testing.assert_array_equal(out[1], P[1])


def test_rms_radius():
    X = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 1.0]])
    xg = np.array([0.0, 0.0])
    assert rms_radius(X, xg) == pytest.approx(np.sqrt((25.0 + 0.0 + 2.0) / 3.0), rel=1e-15)
    assert rms_radius(X + 10.0, xg + 10.0) == pytest.approx(np.sqrt(9.0), rel=1e-15)
    assert rms_radius(np.ones((4, 2)), np.ones(2)) == 1.0  # all samples at the attractor


# --------------------------------------------------------------------------
# resolve_n_components
# --------------------------------------------------------------------------


def test_resolve_n_components_int():
    Z = np.zeros((10, 2))
    assert resolve_n_components(3, Z, 5, 0) == 3
    assert resolve_n_components(np.int64(10), Z, 5, 0) == 10
    assert isinstance(resolve_n_components(np.int64(2), Z, 5, 0), int)


def test_resolve_n_components_bic_is_the_bic_choice():
    rng = np.random.default_rng(4)
    Z = np.concatenate([rng.normal(size=(60, 2)) + c for c in ([-8, 0], [8, 0], [0, 8])])
    K, _ = select_n_components_bic(Z, 5, random_state=3)
    assert K == 3
    assert resolve_n_components("bic", Z, 5, 3) == K
    assert resolve_n_components("BIC", Z, 5, 3) == K


def _blobs(n_blobs, n=60, seed=4):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(size=(n, 2)) + [12.0 * i, 0.0] for i in range(n_blobs)])


def test_bic_at_its_cap_says_so(caplog):
    """Five separated blobs, BIC up to 3: it picks 3, the cap, where BIC is still falling, and the log says that
    K is in effect max_components; up to 8 it picks 5 (an independent count: the blobs), below its cap."""
    Z = _blobs(5)
    with caplog.at_level(logging.INFO, logger="dspolicy.learn.fitdata"):
        assert resolve_n_components("bic", Z, 3, 0) == 3
        assert resolve_n_components("bic", Z, 8, 0) == 5
        assert resolve_n_components("bic", Z[:3], 5, 0) <= 3  # a cap above the samples is not BIC's choice
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 3
    assert msgs[0].startswith("K = 3 by BIC, the most it tries (max_components = 3)")
    assert "may not be the data's choice" in msgs[0] and "dspolicy fit -K N" in msgs[0]
    assert msgs[1] == "K = 5 by BIC (of 1..8)"
    assert "the most it tries" not in msgs[2]


def test_bic_at_its_cap_is_said_by_dspolicy_fit(tmp_path, capsys):
    """The notice on the command line, on the lines of an 80-column terminal, and --max-components reaches
    the fit: 5 blobs in [x; xdot], BIC up to 3."""
    from dspolicy.cli import main

    Z = _blobs(5, n=40)
    V = np.concatenate([np.random.default_rng(i).normal(size=(40, 2)) + [-3.0, 3.0 * (i % 2)] for i in range(5)])
    path = tmp_path / "blobs.npz"
    np.savez(path, positions=Z[None], velocities=V[None], dt=0.01)
    assert main(["fit", "--data", str(path), "--max-components", "3", "--max-iter", "2", "--out",
                 str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    assert "K = 3 by BIC, the most it tries (max_components = 3)" in err
    lines = err[err.index("K = 3 by BIC"):].splitlines()
    notice = lines[:1] + [line for line in lines[1:1 + 6] if line.startswith("  ")]
    assert len(notice) >= 3 and max(len(line) for line in notice) <= 79  # the 'loaded PATH' line is kept whole
    code = main(["fit", "--data", str(path), "-K", "3", "--max-components", "5", "--out", str(tmp_path / "r2")])
    assert code == 2 and "--max-components: the cap of -K bic; with -K 3 it has nothing to do" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [0, 2.5, "10", None])
def test_bic_refuses_a_bad_max_components(bad):
    with pytest.raises(ValueError, match="max_components must be an integer >= 1"):
        resolve_n_components("bic", np.zeros((10, 2)), bad, 0)


@pytest.mark.parametrize("bad, error, match", [
    (0, ValueError, "n_components must be >= 1"),
    (-2, ValueError, "n_components must be >= 1"),
    ("aic", ValueError, "n_components must be an int or 'bic'"),
    (11, DataError, "more components"),
])
def test_resolve_n_components_refuses(bad, error, match):
    with pytest.raises(error, match=match):
        resolve_n_components(bad, np.zeros((10, 2)), 5, 0)


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
def test_fit_refuses_more_components_than_samples(cls):
    X, V = _good(n_demos=1, n=5)
    with pytest.raises(ValueError, match="more components"):
        cls(6).fit(X, V)


def test_more_components_than_max_samples_keeps_names_max_samples():
    X, V = _good(n_demos=2, n=100)
    with pytest.raises(ValueError, match=r"more components \(30\) than samples \(20: max_samples=20 keeps every "
                                         r"10-th of the 200; raise it or lower n_components\)"):
        StableDS(30, max_samples=20).fit(X, V)


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
def test_fit_refuses_bad_n_components(cls):
    X, V = _good()
    with pytest.raises(ValueError, match="n_components"):
        cls(0).fit(X, V)
    with pytest.raises(ValueError, match="n_components"):
        cls("aic").fit(X, V)


def test_bic_on_a_dense_trajectory_stops_at_its_cap():
    """docs/method.md, section 2.1: on LASA's 7 x 1000 samples BIC is still falling at K = 10 (here: Sine, the
    data of the README's dspolicy fit): the samples of a trajectory are not independent."""
    from dspolicy.data import load_lasa
    from dspolicy.learn.gmm import select_n_components_bic

    X, Xdot, goal = as_fit_data(load_lasa("Sine"), None, None)
    s = rms_radius(X, goal)
    K, bics = select_n_components_bic(np.hstack([(X - goal) / s, Xdot / s]), 10, random_state=0)
    assert K == 10 and bics[-1] < bics[-2]
