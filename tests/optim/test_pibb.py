"""PI^BB (``dspolicy.optim.pibb``), docs/method.md, section 3.6.

The probability weights against hand values, one update computed by hand
(weighted mean, weighted covariance about the old mean, the eigenvalue floor),
the covariance options (fixed, decay, learning rate, diagonal, absolute
floor, the floor in ``stds``-scaled coordinates), sampling from
``N(mu, Sigma)``, convergence, and the convex mean under repairs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from optim_helpers import BOX, box_repair, run, shifted_sphere, sphere

from dspolicy.optim import PIBB, pibb_weights

# --- weights -------------------------------------------------------------------------------------------

def test_weights_by_hand():
    # lo = 1, hi = 3: exp(-10 (S - 1) / 2) = (e^-10, 1, e^-5); +inf and NaN get 0
    w = pibb_weights(np.array([3.0, 1.0, 2.0, np.inf, np.nan]), h=10.0)
    e = np.array([math.exp(-10), 1.0, math.exp(-5), 0.0, 0.0])
    np.testing.assert_allclose(w, e / e.sum(), rtol=1e-15, atol=0)
    w = pibb_weights(np.array([0.0, 4.0, 2.0]), h=2.0)
    e = np.array([1.0, math.exp(-2), math.exp(-1)])
    np.testing.assert_allclose(w, e / e.sum(), rtol=1e-15, atol=0)
    assert pibb_weights(np.array([5.0, 1.0]), h=10.0)[1] == pytest.approx(1 / (1 + math.exp(-10)), rel=1e-15)


def test_weights_of_ties_and_non_finite_costs():
    np.testing.assert_array_equal(pibb_weights(np.array([2.0, 2.0])), [0.5, 0.5])
    np.testing.assert_array_equal(pibb_weights(np.array([2.0, np.inf, 2.0, np.nan])), [0.5, 0, 0.5, 0])
    np.testing.assert_array_equal(pibb_weights(np.array([-np.inf, 0.0, -np.inf, np.inf])), [0.5, 0, 0.5, 0])
    np.testing.assert_array_equal(pibb_weights(np.array([np.inf, np.nan])), [0.0, 0.0])


# --- one update, by hand ----------------------------------------------------------------------------------

def _floored(C, rel=0.01, absolute=0.0):
    """Raise every eigenvalue of C to at least max(rel lambda_max, absolute)."""
    w, V = np.linalg.eigh(C)
    return (V * np.maximum(w, max(rel * w[-1], absolute))) @ V.T


def test_update_by_hand_without_the_floor():
    opt = PIBB(np.zeros(2), 1.0, seed=3, popsize=12)
    X = box_repair(opt.ask())
    f = shifted_sphere(X)
    opt.tell(X, f)
    P = pibb_weights(f)
    np.testing.assert_allclose(opt.mean, P @ X, rtol=0, atol=1e-15)
    C = (X.T * P) @ X                                       # about the old mean 0
    w = np.linalg.eigvalsh(C)
    assert w[0] > 0.01 * w[-1]                              # the floor does not bind here
    np.testing.assert_allclose(opt.covariance, C, rtol=1e-13, atol=0)
    assert opt.sigma == pytest.approx(math.sqrt(w[-1]), rel=1e-14)


def test_update_by_hand_with_the_floor():
    """Four samples in 3-D: the weighted covariance has rank <= 3, one sample dominates; the floor binds."""
    x0 = np.array([0.5, -0.5, 0.2])
    opt = PIBB(x0, 0.5, seed=0, popsize=4)
    X = opt.ask()
    f = sphere(X)
    opt.tell(X, f)
    P = pibb_weights(f)
    D = X - x0
    C = (D.T * P) @ D
    w = np.linalg.eigvalsh(C)
    assert w[0] < 0.01 * w[-1]
    np.testing.assert_allclose(opt.covariance, _floored(C), rtol=0, atol=1e-14 * w[-1])
    w_new = np.linalg.eigvalsh(opt.covariance)
    assert w_new[0] == pytest.approx(0.01 * w_new[-1], rel=1e-10)
    np.testing.assert_allclose(opt.mean, P @ X, rtol=0, atol=1e-15)


def _one_update(**kw):
    opt = PIBB(np.ones(3), 0.5, seed=2, popsize=10, **kw)
    run(opt, sphere, iterations=2)
    C_old, mean_old = opt.covariance, opt.mean
    X = opt.ask()
    f = sphere(X)
    opt.tell(X, f)
    P = pibb_weights(f)
    D = X - mean_old
    return opt, C_old, (D.T * P) @ D, P @ X


def test_covar_update_fixed_keeps_sigma():
    opt, C_old, _, mean = _one_update(covar_update="fixed")
    np.testing.assert_array_equal(opt.covariance, 0.25 * np.eye(3))
    np.testing.assert_array_equal(C_old, 0.25 * np.eye(3))
    np.testing.assert_allclose(opt.mean, mean, rtol=0, atol=1e-15)


def test_covar_update_decay_multiplies_by_decay_squared():
    opt, C_old, _, _ = _one_update(covar_update="decay", covar_decay=0.9)
    np.testing.assert_allclose(C_old, 0.25 * 0.81 ** 2 * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(opt.covariance, 0.25 * 0.81 ** 3 * np.eye(3), rtol=1e-15)
    assert opt.sigma == pytest.approx(0.5 * 0.9 ** 3, rel=1e-15)


def test_covar_learning_rate_is_a_low_pass_filter():
    opt, C_old, C_new, _ = _one_update(covar_learning_rate=0.3, covar_min_relative=0.0)
    np.testing.assert_allclose(opt.covariance, 0.7 * C_old + 0.3 * C_new, rtol=1e-13)


def test_decay_after_the_adaptation():
    opt, _, C_new, _ = _one_update(covar_decay=0.5, covar_min_relative=0.0)
    np.testing.assert_allclose(opt.covariance, 0.25 * C_new, rtol=1e-13)


def test_diag_only_keeps_the_diagonal():
    opt, _, C_new, _ = _one_update(diag_only=True, covar_min_relative=0.0)
    np.testing.assert_allclose(opt.covariance, np.diag(np.diag(C_new)), rtol=1e-13, atol=0)


def test_sigma_min_is_a_floor_on_every_standard_deviation():
    opt = run(PIBB(np.ones(3), 0.5, seed=0, sigma_min=0.05, max_evals=1000), sphere)
    w = np.linalg.eigvalsh(opt.covariance)
    assert w[0] == pytest.approx(0.05 ** 2, rel=1e-9)      # reached and held on the sphere
    without = run(PIBB(np.ones(3), 0.5, seed=0, max_evals=1000), sphere)
    assert np.linalg.eigvalsh(without.covariance)[-1] < 1e-4


@pytest.mark.parametrize("option, value", [("h", 0.0), ("h", math.inf), ("covar_update", "nope"),
                                           ("covar_learning_rate", 0.0), ("covar_learning_rate", 1.5),
                                           ("covar_decay", 0.0), ("covar_min_relative", 1.0),
                                           ("sigma_min", -1.0)])
def test_bad_pibb_options_are_refused(option, value):
    with pytest.raises(ValueError, match=option):
        PIBB(np.zeros(3), 1.0, **{option: value})


def test_the_floor_acts_in_the_stds_scaled_coordinates():
    """Small-scale coordinates stay small: the relative floor applies to diag(stds)^-1 Sigma diag(stds)^-1."""
    stds = np.array([1.0] * 4 + [100.0] * 6)
    opt = PIBB(np.zeros(10), 0.01, popsize=5, seed=0, stds=stds)

    def f(X):
        return np.sum((X / stds) ** 2, axis=1)

    run(opt, f, iterations=3)
    sd = np.sqrt(np.diag(opt.covariance))
    assert np.max(sd[:4]) < 0.1 * np.min(sd[4:])
    w = np.linalg.eigvalsh(opt.covariance / np.outer(stds, stds))
    assert w[0] >= 0.01 * w[-1] * (1 - 1e-9)


# --- sampling and convergence ---------------------------------------------------------------------------------

def test_samples_follow_the_covariance():
    opt = PIBB(np.zeros(3), 1.0, seed=0, popsize=20000)
    s = opt.get_state()
    A = np.array([[1.0, 0.0, 0.0], [0.8, 0.5, 0.0], [-0.3, 0.2, 0.1]])
    s.covariance = A @ A.T
    opt.set_state(s)
    X = opt.ask()
    L = np.linalg.cholesky(s.covariance)
    W = np.linalg.solve(L, np.linalg.solve(L, np.cov(X, rowvar=False)).T)    # ~ I, entries ~ 0.007
    assert np.abs(W - np.eye(3)).max() < 0.04
    assert np.abs(np.linalg.solve(L, X.mean(axis=0))).max() < 4 / math.sqrt(20000)


def test_decreases_the_sphere():
    for seed in range(3):
        x0 = np.ones(5)
        opt = run(PIBB(x0, 0.5, seed=seed, max_evals=2000), sphere)
        assert sphere(opt.mean)[0] < 1e-3 * sphere(x0)[0]
        assert opt.sigma == math.sqrt(np.linalg.eigvalsh(opt.covariance)[-1])


def test_the_mean_stays_in_the_box_under_repairs():
    pb = PIBB(np.zeros(3), 0.5, seed=1)
    for _ in range(150):
        X = box_repair(pb.ask())
        pb.tell(X, shifted_sphere(X))
        # the new mean is a convex combination of told (feasible) solutions
        assert np.all(pb.mean >= BOX[0] - 1e-12) and np.all(pb.mean <= BOX[1] + 1e-12)
    assert np.abs(pb.mean - BOX[1]).max() < 0.05                 # the corner (1, 1, 1)
