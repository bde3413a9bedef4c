"""scikit-learn's conventions: the seed rule, ``score``, and ``GridSearchCV`` over K with folds by demonstration."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.metrics import r2_score
from sklearn.model_selection import GridSearchCV, GroupKFold

from dspolicy import GMRDS, StableDS, load_lasa
from dspolicy.exceptions import DataError
from dspolicy.learn.fitdata import resolve_seed

RNG = np.random.default_rng(11)


def _curve_demos(n_demos=3, n=60):
    """Three noisy arcs into the origin: positions and finite-difference velocities, (n_demos, n, 2)."""
    t = np.linspace(0.0, 1.0, n)
    X = np.stack([np.c_[(1 + 0.2 * i) * np.cos(2 * t) * (1 - t), (1 + 0.1 * i) * np.sin(3 * t) * (1 - t)]
                  for i in range(n_demos)])
    Xdot = np.gradient(X, t[1] - t[0], axis=1)
    return X, Xdot


@pytest.mark.parametrize("cls", [GMRDS, StableDS])
def test_the_default_seed_is_0_and_none_draws_a_fresh_recorded_one(cls):
    X, Xdot = _curve_demos()
    kw = dict(n_restarts=1, max_iter=30) if cls is StableDS else {}
    assert cls().random_state == 0
    a = cls(2, **kw).fit(X, Xdot)
    b = cls(2, random_state=0, **kw).fit(X, Xdot)
    assert a.seed_ == b.seed_ == 0
    np.testing.assert_array_equal(a.A_, b.A_)
    fresh = [cls(2, random_state=None, **kw).fit(X, Xdot) for _ in range(2)]
    assert fresh[0].seed_ != fresh[1].seed_  # two draws of 2**32 coincide with probability 2**-32
    again = cls(2, random_state=fresh[0].seed_, **kw).fit(X, Xdot)  # the recorded seed repeats the fit
    np.testing.assert_array_equal(again.A_, fresh[0].A_)
    if cls is StableDS:
        assert again.fit_info_["seed"] == fresh[0].seed_


@pytest.mark.parametrize("bad", [-1, 1.5, "0", True, np.random.default_rng(0)])
def test_a_bad_random_state_names_the_field(bad):
    with pytest.raises(ValueError, match="random_state must be an integer >= 0 or None"):
        resolve_seed(bad)
    X, Xdot = _curve_demos()
    with pytest.raises(ValueError, match="random_state"):
        GMRDS(2, random_state=bad).fit(X, Xdot)


def test_resolve_seed_accepts_numpy_integers():
    assert resolve_seed(np.int64(42)) == 42 and isinstance(resolve_seed(np.uint8(3)), int)


def test_score_is_sklearn_r2_of_the_velocities():
    X, Xdot = _curve_demos()
    model = GMRDS(3).fit(X, Xdot)
    P, V = X.reshape(-1, 2), Xdot.reshape(-1, 2) + 0.05 * RNG.standard_normal((X.shape[0] * X.shape[1], 2))
    assert model.score(P, V) == pytest.approx(r2_score(V, model.predict(P)), rel=1e-12)
    # a perfect prediction scores 1, a constant output of zero variance counts as 1 when matched, else 0
    assert model.score(P, model.predict(P)) == pytest.approx(1.0)
    lin = GMRDS.from_arrays([1.0], [[0.0, 0.0]], [np.eye(2)], [np.diag([0.0, -1.0])], [0.0, 0.0], b=[[2.0, 0.0]])
    P2 = RNG.standard_normal((20, 2))
    V2 = lin.predict(P2).copy()
    assert lin.score(P2, V2) == pytest.approx(1.0)  # output 0 is the constant 2: matched exactly
    V2[:, 0] = 3.0  # constant but mismatched: that output scores 0, the other 1
    assert lin.score(P2, V2) == pytest.approx(0.5)
    with pytest.raises(DataError, match="Xdot must be finite and have the shape of X"):
        model.score(P, V[:-1])
    with pytest.raises(DataError, match="Xdot must be finite and have the shape of X"):
        model.score(P[:3], V[:3].T)  # the same size, transposed


@pytest.mark.slow
def test_grid_search_over_n_components_with_folds_by_demonstration():
    demos = load_lasa("Angle").subsample(20)
    P, V = demos.stacked()
    groups = np.repeat(np.arange(demos.n_demos), [len(p) for p in demos.positions])
    assert len(groups) == len(P)
    est = StableDS(n_restarts=1, max_iter=60)
    cv = GroupKFold(n_splits=3)
    grid = GridSearchCV(est, {"n_components": [1, 3]}, cv=cv).fit(P, V, groups=groups, attractor=demos.goal)
    # the same scores by hand: clone, fit on the training demonstrations, score on the held-out ones
    for i, K in enumerate(grid.cv_results_["param_n_components"]):
        by_hand = []
        for train, test in cv.split(P, V, groups):
            assert not set(groups[train]) & set(groups[test])  # whole demonstrations are held out
            m = clone(est).set_params(n_components=K).fit(P[train], V[train], attractor=demos.goal)
            by_hand.append(r2_score(V[test], m.predict(P[test])))
        assert grid.cv_results_["mean_test_score"][i] == pytest.approx(np.mean(by_hand), rel=1e-9)
    best = grid.best_estimator_
    assert best.n_components == grid.best_params_["n_components"] and best.n_components_ == best.n_components
    # the refitted best model is stable: eigenvalues of A_k + A_k^T computed here
    assert max(np.linalg.eigvalsh(A + A.T).max() for A in best.A_) < 0
