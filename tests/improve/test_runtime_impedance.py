"""The variable-impedance runtime (dspolicy/improve/runtime.py): f(x_d) and the stiffness (60) for one state.

Oracles: the stiffness written out here from the weights of ``model.weights`` and the logistic
function ``1 / (1 + exp(-raw))``; and the stiffness profiles and desired paths of
``ImpedanceRollouts`` (the compiled JAX rollouts), evaluated along a rollout.
"""

import numpy as np
import pytest

from dspolicy.exceptions import DataError
from dspolicy.improve.impedance import ImpedanceRollouts, stiffness_policy
from dspolicy.improve.runtime import ImpedanceRuntime
from dspolicy.learn import StableDS

KB = (200.0, 2000.0)


def model_of(d, K=4, seed=0, speed=False):
    rng = np.random.default_rng(seed)
    B, N, C = rng.normal(size=(3, K, d, d))
    A = -(B @ np.swapaxes(B, 1, 2)) - 0.5 * np.eye(d) + 0.5 * (N - np.swapaxes(N, 1, 2))
    L = 0.3 * rng.normal(size=(K, d, d))
    return StableDS.from_arrays(rng.dirichlet(np.ones(K)), rng.normal(size=(K, d)),
                                L @ np.swapaxes(L, 1, 2) + 0.1 * np.eye(d), A, rng.normal(size=d),
                                speed_A=(-(C @ np.swapaxes(C, 1, 2)) - np.eye(d)) if speed else None)


def oracle_stiffness(model, th, X, kb, damping="unit", mass=1.0):
    w = model.weights(X)  # (n, K)
    X1 = np.hstack([X, np.ones((len(X), 1))])
    raw = np.einsum("nk,kjc,nc->nj", w, th, X1)
    k = kb[0] + (kb[1] - kb[0]) / (1.0 + np.exp(-raw))
    return k, 2.0 * np.sqrt(k * (mass if damping == "mass" else 1.0))


@pytest.mark.parametrize("d,damping,speed", [(2, "unit", False), (3, "mass", True), (1, "unit", False)])
def test_matches_the_written_out_stiffness_and_predict(d, damping, speed):
    model = model_of(d, seed=d, speed=speed)
    rng = np.random.default_rng(d)
    th = rng.normal(size=(4, d, d + 1))
    rt = ImpedanceRuntime(model, th.reshape(-1), KB, damping=damping, mass=3.0)
    X = model.means_x_[rng.integers(4, size=100)] + 0.5 * rng.normal(size=(100, d))
    got = [tuple(a.copy() for a in rt(x)) for x in X]
    v, k, kd = (np.array([g[i] for g in got]) for i in range(3))
    k_ref, kd_ref = oracle_stiffness(model, th, X, KB, damping, 3.0)
    np.testing.assert_allclose(k, k_ref, rtol=1e-12)
    np.testing.assert_allclose(kd, kd_ref, rtol=1e-12)
    np.testing.assert_allclose(v, model.predict(X), rtol=1e-12, atol=1e-12)
    assert np.all((k > KB[0]) & (k < KB[1]))


def test_matches_the_impedance_rollouts():
    model = model_of(2, seed=7)
    pol = stiffness_policy(model, KB, k0=600.0)
    rng = np.random.default_rng(7)
    theta = pol.theta0.copy()
    theta[: pol.n_motion] += 0.05 * rng.normal(size=pol.n_motion)
    theta[pol.n_motion:] += rng.normal(size=pol.n_extra)
    starts = model.means_x_[:2] + 0.2
    ro = ImpedanceRollouts(pol, starts, dt=1e-3, n_steps=40)
    _, xd = ro.trajectories(theta[None], return_desired=True)  # (1, S, T+1, d)
    prof = ro.stiffness_profiles(theta[None])  # (1, S, T, d)
    rt = ImpedanceRuntime(pol.with_theta(theta), theta[pol.n_motion:], KB)
    for s in range(len(starts)):
        for t in range(40):
            v, k, _ = rt(xd[0, s, t])
            np.testing.assert_allclose(k, prof[0, s, t], rtol=1e-11)
            np.testing.assert_allclose(v, (xd[0, s, t + 1] - xd[0, s, t]) / 1e-3, rtol=1e-8, atol=1e-10)


def test_bad_arguments():
    model = model_of(2)
    with pytest.raises(ValueError, match=r"K d \(d\+1\) = 24"):
        ImpedanceRuntime(model, np.zeros(23), KB)
    with pytest.raises(ValueError, match="finite"):
        ImpedanceRuntime(model, np.full(24, np.nan), KB)
    with pytest.raises(ValueError, match="damping"):
        ImpedanceRuntime(model, np.zeros(24), KB, damping="critical")
    with pytest.raises(ValueError, match="K_min"):
        ImpedanceRuntime(model, np.zeros(24), (0.0, 10.0))
    with pytest.raises(DataError, match="shape"):
        ImpedanceRuntime(model, np.zeros(24), KB)(np.zeros(3))
