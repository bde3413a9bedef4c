"""The ``stds`` option: per-coordinate initial standard deviations, for every optimizer."""

import numpy as np
import pytest

from dspolicy.optim import make_optimizer

STDS = np.array([1.0, 1.0, 10.0, 0.1])


@pytest.mark.parametrize("name", ["xnes", "cmaes", "pibb"])
def test_initial_samples_have_the_requested_spread(name):
    opt = make_optimizer(name, np.zeros(4), 0.5, popsize=4000, seed=1, stds=STDS)
    X = opt.ask()
    np.testing.assert_allclose(X.std(axis=0), 0.5 * STDS, rtol=0.06)
    # the coordinates stay uncorrelated at the start
    C = np.corrcoef(X.T)
    assert np.max(np.abs(C - np.eye(4))) < 0.06


def test_xnes_keeps_det_B_one_and_scales_sigma_by_the_geometric_mean():
    opt = make_optimizer("xnes", np.zeros(4), 0.5, seed=0, stds=STDS)
    g = float(np.exp(np.mean(np.log(STDS))))
    assert opt.sigma == pytest.approx(0.5 * g)
    assert np.linalg.det(opt.get_state().B) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["xnes", "cmaes", "pibb"])
def test_stds_survive_save_and_resume(name, tmp_path):
    def f(X):
        return np.sum((X * [1, 1, 0.1, 10]) ** 2, axis=1)

    a = make_optimizer(name, np.ones(4), 0.3, popsize=6, seed=3, stds=STDS)
    for _ in range(3):
        X = a.ask()
        a.tell(X, f(X))
    a.save(tmp_path / "s.json")
    b = type(a).load(tmp_path / "s.json")
    for _ in range(3):
        Xa, Xb = a.ask(), b.ask()
        np.testing.assert_array_equal(Xa, Xb)
        a.tell(Xa, f(Xa))
        b.tell(Xb, f(Xb))
    np.testing.assert_array_equal(a.mean, b.mean)


@pytest.mark.parametrize("bad", [[1.0, 0.0, 1.0, 1.0], [1.0, -1.0, 1.0, 1.0], [1.0, np.nan, 1.0, 1.0], [[1.0]]])
def test_bad_stds_are_refused(bad):
    with pytest.raises(ValueError, match="stds"):
        make_optimizer("xnes", np.zeros(4), 0.5, seed=0, stds=bad)


def test_stds_of_the_wrong_length_are_refused():
    with pytest.raises(ValueError, match="shape"):
        make_optimizer("pibb", np.zeros(4), 0.5, seed=0, stds=[1.0, 2.0])


def test_pibb_keeps_the_scale_split_after_updates():
    """The eigenvalue floor acts in the stds-scaled coordinates: small-scale coordinates stay small."""
    stds = np.array([1.0] * 4 + [100.0] * 6)
    opt = make_optimizer("pibb", np.zeros(10), 0.01, popsize=5, seed=0, stds=stds)

    def f(X):
        return np.sum((X / stds) ** 2, axis=1)

    for _ in range(3):
        X = opt.ask()
        opt.tell(X, f(X))
    sd = np.sqrt(np.diag(opt.covariance))
    assert np.max(sd[:4]) < 0.1 * np.min(sd[4:])


def test_stds_in_a_restored_state_must_fit_the_dimension():
    from dspolicy.optim import OptimizerStateError

    opt = make_optimizer("xnes", np.zeros(4), 0.5, seed=0, stds=STDS)
    st = opt.get_state()
    st.options["stds"] = [1.0, 2.0]
    with pytest.raises(OptimizerStateError, match="stds"):
        type(opt).from_state(st)


def test_cmaes_refuses_stds_twice():
    with pytest.raises(ValueError, match="stds"):
        make_optimizer("cmaes", np.zeros(4), 0.5, seed=0, stds=STDS, cma_options={"CMA_stds": [1.0] * 4})
