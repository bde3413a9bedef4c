"""Tests of dspolicy.policy: parameter maps, stability-preserving exploration (45)-(49), chart mode."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dspolicy import StableDS
from dspolicy.learn.modelio import load_model
from dspolicy.improve.policy import DSPolicy


def max_sym_eig(A):
    A = np.asarray(A, float)
    return np.max(np.linalg.eigvalsh(A + np.swapaxes(A, -1, -2)), axis=-1)


def sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A):
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def random_stable_A(rng, K, d, eps, margin=0.0, scale=1.0):
    """Random ``A_k`` with ``sym(A_k) <= -(eps/2 + margin) I``."""
    L = scale * rng.standard_normal((K, d, d))
    W = scale * rng.standard_normal((K, d, d))
    return -(L @ np.swapaxes(L, 1, 2) + (0.5 * eps + margin) * np.eye(d)) + (W - np.swapaxes(W, 1, 2))


def make_policy(A, mode="paper", eps=1e-2, seed=0, **kw):
    """A DSPolicy with random fixed weights around ``A`` (K, d, d)."""
    rng = np.random.default_rng(seed)
    K, d = A.shape[:2]
    means = rng.standard_normal((K, d))
    covs = np.stack([0.3 * np.eye(d) + 0.05 * np.diag(rng.random(d)) for _ in range(K)])
    return DSPolicy(np.full(K, 1.0 / K), means, covs, A, np.zeros(d), mode=mode, eps=eps, **kw)


# --------------------------------------------------------------------------
# parameter maps
# --------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["paper", "chart"])
def test_theta0_reproduces_the_model(mode):
    rng = np.random.default_rng(1)
    A = random_stable_A(rng, 3, 2, 1e-2, margin=0.1)
    pol = make_policy(A, mode)
    assert pol.n_params == 3 * 2 * 2 == pol.theta0.shape[0]
    np.testing.assert_allclose(pol.to_A(pol.theta0)[0], A, atol=1e-12)
    if mode == "paper":
        np.testing.assert_array_equal(pol.theta0, A.reshape(-1))
    assert pol.is_stable(pol.theta0).tolist() == [True]


def test_to_A_batch_shapes_and_row_major():
    rng = np.random.default_rng(2)
    pol = make_policy(random_stable_A(rng, 2, 3, 1e-2))
    theta = rng.standard_normal((4, pol.n_params))
    A = pol.to_A(theta)
    assert A.shape == (4, 2, 3, 3)
    assert A[1, 1, 0, 2] == theta[1, 9 + 2]  # component 1, row 0, column 2
    np.testing.assert_array_equal(pol.from_A(A), theta)


def test_from_model_uses_model_eps_and_projects_unstable_A():
    rng = np.random.default_rng(3)
    K, d = 2, 2
    A = rng.standard_normal((K, d, d)) + 0.5 * np.eye(d)  # unstable
    model = StableDS(K, eps=0.05)
    model.priors_ = np.full(K, 0.5)
    model.means_x_ = rng.standard_normal((K, d))
    model.covariances_x_ = np.stack([np.eye(d)] * K)
    model.A_, model.attractor_ = A, np.ones(d)
    model.b_ = -A @ np.ones(d)
    model.eps_ = 0.05
    pol = DSPolicy.from_model(model)
    assert pol.eps == 0.05
    assert pol.is_stable(pol.theta0)[0]
    assert DSPolicy.from_model(model, eps=0.2).eps == 0.2


def test_extra_parameters_pass_through():
    rng = np.random.default_rng(4)
    pol = make_policy(random_stable_A(rng, 2, 2, 1e-2), n_extra=3, extra0=[1.0, 2.0, 3.0])
    assert pol.n_params == 8 + 3
    motion, extra = pol.split(pol.theta0)
    assert motion.shape == (8,) and extra.tolist() == [1.0, 2.0, 3.0]
    X = pol.theta0 + 50.0 * rng.standard_normal((6, pol.n_params))
    R, _ = pol.repair(pol.theta0, X)
    np.testing.assert_array_equal(pol.split(R)[1], pol.split(X)[1])
    assert pol.is_stable(R).all()
    np.testing.assert_array_equal(pol.project_mean(X[0])[8:], X[0, 8:])


def test_bad_arguments():
    A = random_stable_A(np.random.default_rng(5), 1, 2, 1e-2)
    with pytest.raises(ValueError, match="mode"):
        make_policy(A, mode="nope")
    with pytest.raises(ValueError, match="eps"):
        make_policy(A, eps=-1.0)
    pol = make_policy(A)
    with pytest.raises(ValueError, match="theta"):
        pol.to_A(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        pol.project_mean(np.full(4, np.nan))


def test_is_stable_flags_unstable_and_nonfinite():
    pol = make_policy(-np.eye(2)[None])
    theta = np.array([[-1.0, 0, 0, -1.0], [1.0, 0, 0, -1.0], [np.nan, 0, 0, -1.0], [-1.0, 5.0, -5.0, -1.0]])
    assert pol.is_stable(theta).tolist() == [True, False, False, True]
    # the margin: sym eigenvalue -eps/2 is the boundary
    e = pol.eps
    assert pol.is_stable(np.array([-e / 2, 0, 0, -1.0]))[0]
    assert not pol.is_stable(np.array([-e / 2 + 1e-6, 0, 0, -1.0]))[0]


# --------------------------------------------------------------------------
# exploration repair, paper mode
# --------------------------------------------------------------------------

@st.composite
def repair_cases(draw):
    K = draw(st.integers(1, 3))
    d = draw(st.integers(1, 3))
    P = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**31 - 1))
    eps = draw(st.sampled_from([1e-4, 1e-2, 0.5]))
    margin = draw(st.sampled_from([0.0, 1e-8, 1e-3, 1.0]))
    log_noise = draw(st.floats(-4.0, 4.0))
    return K, d, P, seed, eps, margin, 10.0**log_noise


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(repair_cases())
def test_repair_keeps_every_sample_stable(case):
    K, d, P, seed, eps, margin, noise = case
    rng = np.random.default_rng(seed)
    A_mean = random_stable_A(rng, K, d, eps, margin)
    pol = make_policy(A_mean, eps=eps, seed=seed)
    mean = A_mean.reshape(-1)
    X = mean + noise * rng.standard_normal((P, pol.n_params))
    R, info = pol.repair(mean, X)
    assert R.shape == X.shape
    assert pol.is_stable(R).all()
    assert not info["mean_projected"]
    eta = info["eta"]
    assert eta.shape == (P, K) and np.all((eta > 0) & (eta <= 1))
    D = pol.to_A(X) - A_mean
    D_rep = pol.to_A(R) - A_mean
    scale = 1.0 + np.abs(X).max()
    # the skew-symmetric part of the noise is untouched
    np.testing.assert_allclose(skew(D_rep), skew(D), rtol=0, atol=1e-12 * scale)
    # the symmetric part is scaled by eta
    np.testing.assert_allclose(sym(D_rep), eta[..., None, None] * sym(D), rtol=0, atol=1e-12 * scale)
    # eta is the largest feasible one: a shaped component sits on the boundary
    shaped = eta < 1
    if np.any(shaped):
        lam = max_sym_eig(pol.to_A(R))[shaped]
        M = -(sym(A_mean) + 0.5 * eps * np.eye(d))
        gap = np.linalg.eigvalsh(M)[:, -1]  # how far the mean is from the boundary, at most
        np.testing.assert_array_less(-eps - 1e-6 * np.broadcast_to(gap, eta.shape)[shaped] - 1e-9 * scale, lam)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_repair_leaves_feasible_samples_alone(K, d, seed):
    rng = np.random.default_rng(seed)
    eps = 1e-2
    A_mean = random_stable_A(rng, K, d, eps, margin=0.1)
    pol = make_policy(A_mean, eps=eps)
    # samples stable with margin: shift only in stable directions plus any skew part
    samples = np.stack([random_stable_A(rng, K, d, eps, margin=0.05).reshape(-1) for _ in range(5)])
    R, info = pol.repair(A_mean.reshape(-1), samples)
    np.testing.assert_array_equal(R, samples)
    assert np.all(info["eta"] == 1.0)
    assert info["shaped_fraction"] == 0.0 and info["eta_mean"] == 1.0


def test_repair_reports_shaping_statistics():
    rng = np.random.default_rng(7)
    A_mean = random_stable_A(rng, 4, 3, 1e-2, margin=0.01)
    pol = make_policy(A_mean)
    X = A_mean.reshape(-1) + 3.0 * rng.standard_normal((50, pol.n_params))
    R, info = pol.repair(A_mean.reshape(-1), X)
    assert pol.is_stable(R).all()
    assert 0 < info["shaped_fraction"] <= 1
    assert 0 < info["shaped_component_fraction"] <= info["shaped_fraction"]
    assert 0 < info["eta_min"] <= info["eta_mean"] < 1
    assert info["n_nonfinite"] == 0


def test_repair_nonfinite_samples_become_the_mean():
    A_mean = random_stable_A(np.random.default_rng(8), 2, 2, 1e-2, margin=0.1)
    pol = make_policy(A_mean)
    X = np.tile(A_mean.reshape(-1), (3, 1))
    X[1, 2] = np.nan
    X[2, 0] = np.inf
    R, info = pol.repair(A_mean.reshape(-1), X)
    assert info["n_nonfinite"] == 2
    assert pol.is_stable(R).all()
    np.testing.assert_array_equal(R[1], A_mean.reshape(-1))


def test_repair_with_an_infeasible_mean_projects_it_first():
    rng = np.random.default_rng(9)
    pol = make_policy(random_stable_A(rng, 2, 2, 1e-2))
    bad_mean = pol.theta0.copy()
    bad_mean[0] += 10.0  # A_0[0, 0] large positive
    assert not pol.is_stable(bad_mean)[0]
    X = bad_mean + 0.1 * rng.standard_normal((8, pol.n_params))
    R, info = pol.repair(bad_mean, X)
    assert info["mean_projected"]
    assert pol.is_stable(R).all()


# --------------------------------------------------------------------------
# the mean
# --------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1), st.floats(-3, 3))
def test_project_mean_restores_condition_41(K, d, seed, log_scale):
    rng = np.random.default_rng(seed)
    pol = make_policy(random_stable_A(rng, K, d, 1e-2))
    mean = 10.0**log_scale * rng.standard_normal(pol.n_params)
    proj = pol.project_mean(mean)
    assert pol.is_stable(proj)[0]
    A, Ap = pol.to_A(mean)[0], pol.to_A(proj)[0]
    np.testing.assert_allclose(skew(Ap), skew(A), atol=1e-12 * (1 + np.abs(A).max()))
    ok = max_sym_eig(A) < -pol.eps - 1e-9
    np.testing.assert_array_equal(Ap[ok], A[ok])  # feasible components untouched
    # projected components keep the slack
    assert np.all(max_sym_eig(Ap[~ok]) <= -pol.eps - 2 * pol.mean_slack + 1e-9 * (1 + np.abs(A).max()))


def test_project_mean_keeps_a_stable_mean_bit_for_bit():
    pol = make_policy(random_stable_A(np.random.default_rng(10), 3, 3, 1e-2, margin=0.01))
    np.testing.assert_array_equal(pol.project_mean(pol.theta0), pol.theta0)


# --------------------------------------------------------------------------
# chart mode
# --------------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1), st.floats(-3, 3))
def test_chart_mode_every_theta_is_stable(K, d, seed, log_scale):
    rng = np.random.default_rng(seed)
    pol = make_policy(random_stable_A(rng, K, d, 1e-2), mode="chart")
    X = pol.theta0 + 10.0**log_scale * rng.standard_normal((5, pol.n_params))
    assert pol.is_stable(X).all()
    R, info = pol.repair(pol.theta0, X)
    np.testing.assert_array_equal(R, X)
    assert info["shaped_fraction"] == 0.0
    np.testing.assert_array_equal(pol.project_mean(X[0]), X[0])


def test_chart_layout_is_L_then_N_per_component():
    pol = make_policy(random_stable_A(np.random.default_rng(11), 2, 2, 1e-2), mode="chart", eps=0.02)
    theta = np.zeros(pol.n_params)
    theta[4:8] = [2.0, 0.0, 1.0, 3.0]  # component 1: L = [[2, 0], [0, 1]], N_01 = 3
    A = pol.to_A(theta)[0]
    np.testing.assert_allclose(A[0], -0.01 * np.eye(2))
    np.testing.assert_allclose(A[1], [[-4.01, 3.0], [-3.0, -1.01]])


# --------------------------------------------------------------------------
# writing the improved model
# --------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["paper", "chart"])
def test_with_theta_gives_a_saveable_stable_model(stable_synth3, tmp_path, mode):
    model = stable_synth3
    pol = DSPolicy.from_model(model, mode=mode)
    assert pol.eps == model.eps_
    rng = np.random.default_rng(12)
    X = pol.theta0 + 0.3 * rng.standard_normal((4, pol.n_params))
    R, _ = pol.repair(pol.theta0, X)
    new = pol.with_theta(R[2])
    assert isinstance(new, StableDS)
    assert new.check_stability().stable
    np.testing.assert_allclose(new.b_, -new.A_ @ model.attractor_, atol=1e-12)
    pts = model.means_x_ + 0.1
    np.testing.assert_allclose(new.predict(pts), pol.velocity(R[2], pts), atol=1e-10)
    path = tmp_path / "improved.json"
    new.save(path)
    back = load_model(path)
    assert isinstance(back, StableDS)
    np.testing.assert_array_equal(back.A_, new.A_)
    np.testing.assert_allclose(back.predict(pts), new.predict(pts), atol=1e-12)
    # the unchanged policy reproduces the source model
    np.testing.assert_allclose(pol.with_theta(pol.theta0).predict(pts), model.predict(pts), atol=1e-9)


def test_with_theta_refuses_an_unstable_theta():
    pol = make_policy(-np.eye(2)[None])
    with pytest.raises(ValueError, match="stability"):
        pol.with_theta(np.array([1.0, 0, 0, -1.0]))
