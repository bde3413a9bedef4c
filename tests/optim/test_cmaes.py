"""The pycma adapter ``dspolicy.optim.cmaes`` (docs/method.md, section 3.6).

Convergence on the sphere, isolation from NumPy's global generator and
silence (no output, no files), the ``cma_options`` checks, pycma's own stop
criteria, the mapping of non-finite costs to finite ones, repaired
solutions, and the replay check of ``set_state``.
"""

from __future__ import annotations

import logging

import cma
import numpy as np
import pytest
from optim_helpers import BOX, box_repair, ellipsoid_hessian, history_run, quadratic, run, shifted_sphere, sphere

from dspolicy.optim import CMAES


def test_solves_the_sphere_5d():
    for seed in range(3):
        opt = run(CMAES(np.ones(5), 0.5, seed=seed, ftarget=1e-8, max_evals=3000), sphere)
        assert opt.result.fbest <= 1e-8 and opt.evals < 3000
        assert opt.stop().get("ftarget") == 1e-8
        assert not any(k.startswith("cma_") and k[4:] in ("ftarget", "tolx", "tolfun", "maxfevals")
                       for k in opt.stop())          # the common criteria are not reported twice


def test_is_isolated_from_the_global_numpy_generator():
    a = CMAES(np.ones(3), 0.5, seed=1)
    b = CMAES(np.ones(3), 0.5, seed=1)
    for _ in range(5):
        np.random.seed(12345)
        np.random.standard_normal(17)        # other users of the global generator
        Xa = a.ask()
        Xb = b.ask()
        np.testing.assert_array_equal(Xa, Xb)
        a.tell(Xa, sphere(Xa))
        b.tell(Xb, sphere(Xb))
    # and it leaves the global generator alone
    np.random.seed(7)
    expected = np.random.random(3)
    np.random.seed(7)
    run(CMAES(np.ones(3), 0.5, seed=2), sphere, iterations=5)
    np.testing.assert_array_equal(np.random.random(3), expected)


def test_pycma_is_silent_and_writes_no_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    opt = run(CMAES(np.ones(3), 0.5, seed=0, max_evals=300), sphere)
    opt.stop()
    assert list(tmp_path.iterdir()) == []
    out, err = capsys.readouterr()
    assert out == "" and err == ""


def test_attributes_come_from_pycma():
    opt = run(CMAES(np.ones(3), 0.5, seed=0), sphere, iterations=5)
    np.testing.assert_array_equal(opt.mean, opt.es.mean)
    assert opt.sigma == opt.es.sigma
    np.testing.assert_allclose(opt.covariance, opt.es.sigma ** 2 * np.asarray(opt.es.sm.covariance_matrix),
                               rtol=1e-15)
    assert opt.state.cma_version == cma.__version__


@pytest.mark.parametrize("cma_options, match", [
    ({"popsize": 10}, "may not set"),
    ({"seed": 1}, "may not set"),
    ({"verb_log": 1}, "may not set"),
    ([("CMA_diagonal", True)], "must be a dict"),
    ({"CMA_diagonal": object()}, "JSON"),
])
def test_bad_cma_options_are_refused(cma_options, match):
    with pytest.raises(ValueError, match=match):
        CMAES(np.zeros(3), 0.5, cma_options=cma_options)


def test_refuses_stds_twice():
    with pytest.raises(ValueError, match="stds"):
        CMAES(np.zeros(4), 0.5, seed=0, stds=[1.0, 1.0, 10.0, 0.1], cma_options={"CMA_stds": [1.0] * 4})


def _correlations_after(opt, f, iterations=30, n_draws=3500):
    for _ in range(iterations):
        X = opt.ask()
        opt.tell(X, f(X))
    X = np.concatenate([opt.ask() for _ in range(n_draws // opt.popsize)])
    return np.corrcoef(X.T)[~np.eye(opt.dimension, dtype=bool)]


def test_cma_options_reach_pycma():
    f = quadratic(ellipsoid_hessian(4, 100.0, rotated=True))
    opt = CMAES(np.ones(4), 0.5, seed=0, cma_options={"CMA_diagonal": True})
    assert opt.options["cma_options"] == {"CMA_diagonal": True} and opt.es.opts["CMA_diagonal"] is True
    # on a rotated problem the full CMA-ES learns correlations, the diagonal one cannot
    assert np.abs(_correlations_after(opt, f)).max() < 0.1
    assert np.abs(_correlations_after(CMAES(np.ones(4), 0.5, seed=0), f)).max() > 0.3


def test_cma_diagonal_covariance_and_stop():
    # with CMA_diagonal pycma's sampler holds no matrix; the covariance is (sigma sigma_vec)^2 on the diagonal
    opt = CMAES(np.ones(4), 0.5, seed=0, cma_options={"CMA_diagonal": True})
    run(opt, sphere, iterations=20)
    assert opt.stop() == {}
    es = opt.es
    np.testing.assert_allclose(opt.covariance, np.diag((es.sigma * es.sigma_vec.scaling) ** 2), rtol=1e-12)


def test_pycma_stop_criteria_are_reported_with_a_prefix():
    # pycma counts flat generations in its stop(), so the loop must call stop() as usual
    opt = run(CMAES(np.ones(3), 0.5, seed=0, tolfun=None), lambda X: np.ones(len(X)), iterations=6)
    assert opt.iterations == 2                                # stopped early by pycma's criterion
    assert opt.stop() == {"cma_tolflatfitness": 1}


def _told(costs_mod):
    opt = run(CMAES(np.ones(4), 0.5, seed=3), sphere, iterations=3)
    X = opt.ask()
    opt.tell(X, costs_mod(sphere(X)))
    return opt


def test_non_finite_costs_are_told_to_pycma_as_finite_ones():
    """``+inf`` and NaN as ``top + max(1, |top|)``: pycma's update uses the ranks only, so they rank last."""
    def with_values(values):
        def mod(f):
            f = f.copy()
            f[[1, 4]] = values
            return f
        return mod

    def finite_equivalent(f):
        f = f.copy()
        top = np.delete(f, [1, 4]).max()
        f[[1, 4]] = top + max(1.0, abs(top))
        return f

    a = _told(with_values([np.nan, np.inf]))
    b = _told(finite_equivalent)
    np.testing.assert_array_equal(a.mean, b.mean)
    assert a.sigma == b.sigma
    np.testing.assert_array_equal(a.covariance, b.covariance)
    assert a.result.fbest == np.delete(a.state.hist_f[-1], [1, 4]).min()


def test_minus_inf_of_an_older_history_is_replayed_below_every_finite_cost():
    """``tell`` refuses ``-inf``; a history saved before may hold it: it is replayed as ``low - max(1, |low|)``."""
    a, b = (run(CMAES(np.ones(4), 0.5, seed=3), sphere, iterations=3) for _ in range(2))
    X, Xb = a.ask(), b.ask()
    np.testing.assert_array_equal(X, Xb)
    f = sphere(X)
    fa, fb = f.copy(), f.copy()
    fa[4] = -np.inf
    low = np.delete(f, 4).min()
    fb[4] = low - max(1.0, abs(low))
    CMAES._tell_es(a.es, X, fa)
    CMAES._tell_es(b.es, X, fb)
    np.testing.assert_array_equal(a.es.mean, b.es.mean)
    assert a.es.sigma == b.es.sigma
    with pytest.raises(ValueError, match=r"costs\[4\] is -inf"):
        a.tell(X, fa)


def test_an_all_inf_generation_is_not_told_to_pycma():
    opt = run(CMAES(np.ones(3), 0.5, seed=0), sphere, iterations=2)
    countiter = opt.es.countiter
    X = opt.ask()
    opt.tell(X, np.full(len(X), np.inf))
    assert opt.es.countiter == countiter and opt.iterations == 3
    np.testing.assert_array_equal(opt.state.hist_f[-1], np.inf)            # but it is in the history


def test_repaired_solutions_find_the_box_corner():
    # pycma with repaired solutions finds the corner (then stops on its own flat-fitness
    # criterion: the repaired costs tie at the corner)
    corner = np.full(3, BOX[1])
    cm = run(CMAES(np.zeros(3), 0.5, seed=1, max_evals=1500), shifted_sphere, repair=box_repair)
    assert cm.result.fbest == pytest.approx(3.0)
    np.testing.assert_allclose(cm.result.xbest, corner)


def test_replay_reproduces_the_state_or_warns(caplog):
    opt = CMAES(np.ones(3), 0.5, seed=4)
    history_run(opt, 5)
    s = opt.get_state()
    with caplog.at_level(logging.WARNING, logger="dspolicy.optim.cmaes"):
        CMAES.from_state(s)
    assert caplog.text == ""
    s.mean = s.mean + 1e-9                                 # a snapshot the replay does not reproduce
    with caplog.at_level(logging.WARNING, logger="dspolicy.optim.cmaes"):
        b = CMAES.from_state(s)
    assert "did not reproduce the saved state" in caplog.text
    np.testing.assert_array_equal(b.mean, opt.mean)        # the replayed mean, not the snapshot
