"""The NumPy runtime of the field (dspolicy/learn/runtime.py; docs/method.md, section 2.9).

The oracle is ``predict`` (the JAX reference, dspolicy/learn/field.py): the runtime is a second
implementation on purpose and must agree with it to 1e-12 of the size of the terms the field sums
(``term_scale``), near the data, far from it (log-sum-exp) and next to the goal.  The cap
``max_speed`` is checked against its formula, ``f(x) min(1, max_speed / |f(x)|)``, written here.
"""

import warnings

import numpy as np
import pytest
from ds_models_support import KINDS, random_model, sample_points, term_scale

from dspolicy.exceptions import DataError
from dspolicy.learn import StableDS
from dspolicy.learn.runtime import FieldRuntime

TOL = 1e-12


def runtime_all(rt, X):
    return np.array([rt(x).copy() for x in X])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_runtime_matches_predict(kind, seed):
    model = random_model(kind, seed)
    X = sample_points(model, seed)
    err = np.linalg.norm(runtime_all(model.runtime(), X) - model.predict(X), axis=1)
    assert np.all(err <= TOL * term_scale(model, X)), err.max()


@pytest.mark.parametrize("K,d", [(1, 2), (2, 1), (5, 3), (10, 7)])
def test_runtime_matches_predict_for_other_sizes(K, d):
    for kind in ("stable", "speed", "gmr"):
        model = random_model(kind, seed=K + d, K=K, d=d)
        X = sample_points(model, K, n=50)
        err = np.linalg.norm(runtime_all(model.runtime(), X) - model.predict(X), axis=1)
        assert np.all(err <= TOL * term_scale(model, X)), (kind, err.max())


def test_far_from_the_data_every_density_underflows_but_the_field_is_finite():
    model = random_model("stable", 3)
    x = np.full(3, 1e4)  # the log densities are about -1e8: exp() of every one is 0
    v = model.runtime()(x)
    assert np.all(np.isfinite(v))
    np.testing.assert_allclose(v, model.predict(x)[0], rtol=TOL, atol=TOL * term_scale(model, x[None])[0])


@pytest.mark.parametrize("kind,K_s", [("stable", None), ("speed", 4), ("speed", 2)])
def test_a_component_with_prior_zero_has_no_weight(kind, K_s):
    model = random_model(kind, 9, K=4)
    priors = model.priors_.copy()
    priors[1], priors[0] = 0.0, priors[0] + priors[1]
    model = model.with_arrays(priors=priors, **({} if K_s is None else {"speed_A": model.speed_A_[:K_s]}))
    X = sample_points(model, 9, n=50)
    err = np.linalg.norm(runtime_all(model.runtime(), X) - model.predict(X), axis=1)
    assert np.all(err <= TOL * term_scale(model, X)), err.max()


@pytest.mark.parametrize("kind", ["stable", "speed", "local"])
def test_max_speed_caps_the_speed(kind):
    model = random_model(kind, 4)
    X = sample_points(model, 4)
    f = model.predict(X)
    speed = np.linalg.norm(f, axis=1)
    cap = float(np.median(speed))
    expected = f * np.minimum(1.0, cap / np.where(speed > 0, speed, 1.0))[:, None]
    capped = model.with_max_speed(cap)
    got = runtime_all(capped.runtime(), X)
    assert capped.runtime().max_speed == cap
    assert np.all(np.linalg.norm(got - expected, axis=1) <= TOL * term_scale(model, X))
    assert np.all(np.linalg.norm(got - capped.predict(X), axis=1) <= TOL * term_scale(model, X))
    assert np.all(np.linalg.norm(got, axis=1) <= cap * (1 + 1e-12))
    assert np.sum(speed > cap) > 10  # the cap is active on a good part of the points


def test_zero_velocity_at_the_goal_of_a_speed_law_model():
    model = random_model("speed", 5)
    np.testing.assert_array_equal(model.runtime()(model.attractor_), np.zeros(3))


def test_out_and_buffers():
    model = random_model("speed", 6)
    rt = model.runtime()
    x = sample_points(model, 6)[:2]
    out = np.empty(3)
    assert rt.velocity(x[0], out=out) is out
    np.testing.assert_allclose(out, model.predict(x[0])[0], rtol=1e-12, atol=1e-14)
    first = rt(x[0])
    again = rt(x[1])
    assert first is again  # one buffer, overwritten by the next call
    with pytest.raises(ValueError):
        first[0] = 1.0  # read-only: copy it to keep it
    np.testing.assert_allclose(again, model.predict(x[1])[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rt(list(x[0])), out, rtol=0, atol=0)  # a list works, and is the same state


def test_the_runtime_does_not_follow_later_changes_of_the_model():
    model = random_model("stable", 7)
    rt = model.runtime()
    x = sample_points(model, 7)[0]
    before = rt(x).copy()
    model.A_[...] = 0.0
    np.testing.assert_array_equal(rt(x), before)


def test_bad_states_are_refused():
    model = random_model("stable", 8)
    rt = model.runtime()
    for bad in (np.zeros(2), np.zeros((1, 3)), np.zeros(4), 1.0):
        with pytest.raises(DataError, match=r"shape \(3,\)"):
            rt(bad)
    for bad in ([np.nan, 0, 0], [np.inf, 0, 0]):
        with pytest.raises(DataError, match="x must be finite"), warnings.catch_warnings():
            warnings.simplefilter("error")  # refused before any arithmetic: no RuntimeWarning
            rt(np.array(bad))
    with pytest.raises(DataError, match="no finite weights"), np.errstate(all="ignore"):
        rt(np.array([1e200, 0, 0]))


def test_an_unfitted_model_has_no_runtime():
    from dspolicy.exceptions import NotFittedError

    with pytest.raises(NotFittedError):
        StableDS().runtime()
    with pytest.raises(NotFittedError):
        FieldRuntime(StableDS())


def test_fitted_models(stable_synth3, synth3_demos):
    from dspolicy.learn import GMRDS

    X = synth3_demos.stacked()[0]
    for model in (stable_synth3, GMRDS(3, random_state=0).fit(synth3_demos)):
        err = np.linalg.norm(runtime_all(model.runtime(), X) - model.predict(X), axis=1)
        assert np.all(err <= TOL * term_scale(model, X)), err.max()


@pytest.mark.parametrize("kind,max_speed", [("stable", None), ("speed", 0.1), ("local", None)])
def test_mix_is_mixed_with_the_fields_weights(kind, max_speed):
    model = random_model(kind, 11)
    K, d = model.n_components_, model.n_dims_
    M = np.random.default_rng(11).normal(size=(K, 4, d + 1))
    rt = FieldRuntime(model.with_max_speed(max_speed), mix=M)
    X = sample_points(model, 11, n=50)[:60]
    got = np.array([(rt(x), rt.mixed.copy())[1] for x in X])
    w = model.weights(X)
    expected = np.einsum("nk,kjc,nc->nj", w, M, np.hstack([X, np.ones((len(X), 1))]))
    scale = np.abs(M).max() * (1 + np.abs(X).sum(axis=1))
    assert np.all(np.abs(got - expected).max(axis=1) <= TOL * scale)
    with pytest.raises(ValueError, match=r"mix must be finite, of shape"):
        FieldRuntime(model, mix=M[:, :, :d])
