"""Tests of dspolicy.improve.policy: parameter maps, stability-preserving exploration, chart mode.

docs/method.md, sections 3.1 (the policy and its parameters) and 3.2 (shaping (45)-(49)
corrected, mean projection, chart exploration).  Stability is judged by the oracle of
``improve_support``: ``np.linalg.eigvalsh(A_k + A_k^T)`` computed here, and the largest
admissible ``eta`` by scipy's generalised eigenvalues of the pencil ``E v = lambda M v``.
"""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from improve_support import (
    bias_residual,
    hand_model,
    lam_max,
    mixture_weights,
    oracle_stable,
    paper_A,
    random_stable_A,
    skew,
    sym,
)

from dspolicy import GMRDS, StableDS
from dspolicy.improve.policy import ETA_SAFETY, DSPolicy, shape_noise
from dspolicy.learn.modelio import load_model


def make_policy(A, mode="paper", eps=1e-2, seed=0, attractor=None, **kw):
    """A DSPolicy with random fixed weights around ``A`` (K, d, d)."""
    rng = np.random.default_rng(seed)
    K, d = A.shape[:2]
    means = rng.standard_normal((K, d))
    covs = np.stack([0.3 * np.eye(d) + 0.05 * np.diag(rng.random(d)) for _ in range(K)])
    attractor = np.zeros(d) if attractor is None else attractor
    return DSPolicy(np.full(K, 1.0 / K), means, covs, A, attractor, mode=mode, eps=eps, **kw)


def eta_oracle(A_base, D, eps):
    """``eta_k* = min(1, 1 / lambda_max(E_k, M_k))`` from scipy's generalised eigenvalues, (P, K)."""
    d = A_base.shape[-1]
    M = -(sym(A_base) + 0.5 * eps * np.eye(d))
    E = sym(D)
    out = np.ones(D.shape[:2])
    for p in range(D.shape[0]):
        for k in range(D.shape[1]):
            lam = scipy.linalg.eigh(E[p, k], M[k], eigvals_only=True)[-1]
            if lam > 1.0:
                out[p, k] = 1.0 / lam
    return out


# --------------------------------------------------------------------------
# parameter maps
# --------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["paper", "chart"])
def test_theta0_reproduces_the_model(mode):
    rng = np.random.default_rng(1)
    A = random_stable_A(rng, 3, 2, 1e-2, margin=0.1)
    pol = make_policy(A, mode)
    assert pol.n_params == 3 * 2 * 2 == pol.theta0.shape[0] == pol.n_motion
    np.testing.assert_allclose(pol.to_A(pol.theta0)[0], A, atol=1e-12)
    np.testing.assert_allclose(pol.A0, A, atol=1e-12)
    if mode == "paper":
        np.testing.assert_array_equal(pol.theta0, A.reshape(-1))
    assert oracle_stable(pol.to_A(pol.theta0), pol.eps).tolist() == [True]


def test_to_A_is_row_major_and_from_A_inverts_it():
    rng = np.random.default_rng(2)
    pol = make_policy(random_stable_A(rng, 2, 3, 1e-2))
    theta = rng.standard_normal((4, pol.n_params))
    A = pol.to_A(theta)
    np.testing.assert_array_equal(A, theta.reshape(4, 2, 3, 3))
    assert A[1, 1, 0, 2] == theta[1, 9 + 2]  # component 1, row 0, column 2
    np.testing.assert_array_equal(pol.from_A(A), theta)
    np.testing.assert_array_equal(pol.to_A(theta[0]), A[:1])  # (m,) is a batch of one


def test_chart_from_A_inverts_to_A_for_stable_matrices():
    rng = np.random.default_rng(3)
    A = random_stable_A(rng, 3, 3, 2e-2, margin=0.05)
    pol = make_policy(A, mode="chart", eps=2e-2)
    theta = pol.from_A(A)
    np.testing.assert_allclose(pol.to_A(theta)[0], A, atol=1e-10)


def test_from_model_uses_the_model_eps_and_projects_onto_a_larger_one():
    rng = np.random.default_rng(3)
    K, d = 2, 2
    A = random_stable_A(rng, K, d, 0.05, margin=0.05, scale=0.1)  # lambda_max(A + A^T) near -0.15
    model = StableDS.from_arrays(np.full(K, 0.5), rng.standard_normal((K, d)), np.stack([np.eye(d)] * K), A,
                                 np.ones(d), eps=0.05)
    pol = DSPolicy.from_model(model)
    assert pol.eps == 0.05
    np.testing.assert_array_equal(pol.A0, A)  # feasible: kept bit for bit
    # a larger margin than the model's: every component is moved onto it
    assert np.all(lam_max(A) > -0.2)
    strict = DSPolicy.from_model(model, eps=0.2)
    assert strict.eps == 0.2
    assert oracle_stable(strict.to_A(strict.theta0), 0.2)[0]
    np.testing.assert_allclose(skew(strict.A0), skew(A), atol=1e-15)


def test_from_model_of_a_gmrds_projects_it_and_defaults_eps():
    rng = np.random.default_rng(13)
    A = np.stack([random_stable_A(rng, 1, 2, 1e-3, margin=0.2)[0], np.array([[0.5, 1.0], [0.0, -1.0]])])
    gmr = GMRDS.from_arrays(np.full(2, 0.5), rng.standard_normal((2, 2)), np.stack([np.eye(2)] * 2), A,
                            np.zeros(2), b=rng.standard_normal((2, 2)))
    pol = DSPolicy.from_model(gmr)
    assert pol.eps == 1e-3  # a GMRDS has no eps_
    assert oracle_stable(pol.to_A(pol.theta0), 1e-3)[0]
    # the feasible component is kept bit for bit, the other one is moved
    np.testing.assert_array_equal(pol.A0[0], A[0])
    assert lam_max(A[1]) > 0 and lam_max(pol.A0[1]) <= -1.2e-3 + 1e-12
    np.testing.assert_allclose(skew(pol.A0[1]), skew(A[1]), atol=1e-15)


def test_extra_parameters_pass_through():
    rng = np.random.default_rng(4)
    pol = make_policy(random_stable_A(rng, 2, 2, 1e-2), n_extra=3, extra0=[1.0, 2.0, 3.0])
    assert pol.n_params == 8 + 3
    motion, extra = pol.split(pol.theta0)
    np.testing.assert_array_equal(motion, pol.A0.reshape(-1))
    assert extra.tolist() == [1.0, 2.0, 3.0]
    X = pol.theta0 + 50.0 * rng.standard_normal((6, pol.n_params))
    R, _ = pol.repair(pol.theta0, X)
    np.testing.assert_array_equal(pol.split(R)[1], pol.split(X)[1])
    assert oracle_stable(paper_A(R, 2, 2), pol.eps).all()
    np.testing.assert_array_equal(pol.project_mean(X[0])[8:], X[0, 8:])
    np.testing.assert_array_equal(pol.from_A(pol.A0, extra=[7.0, 8.0, 9.0])[0, 8:], [7.0, 8.0, 9.0])


def test_bad_arguments():
    A = random_stable_A(np.random.default_rng(5), 1, 2, 1e-2)
    with pytest.raises(ValueError, match="mode"):
        make_policy(A, mode="nope")
    with pytest.raises(ValueError, match="eps"):
        make_policy(A, eps=-1.0)
    with pytest.raises(ValueError, match="eps"):
        make_policy(A, eps=np.nan)
    with pytest.raises(ValueError, match="n_extra"):
        make_policy(A, n_extra=-1)
    with pytest.raises(ValueError, match="extra0"):
        make_policy(A, n_extra=2, extra0=[1.0])
    with pytest.raises(ValueError, match="inconsistent shapes"):
        DSPolicy(np.ones(2), np.zeros((1, 2)), np.eye(2)[None], A, np.zeros(2))
    with pytest.raises(ValueError, match="attractor"):
        DSPolicy(np.ones(1), np.zeros((1, 2)), np.eye(2)[None], A, np.zeros(3))
    pol = make_policy(A)
    with pytest.raises(ValueError, match="theta"):
        pol.to_A(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        pol.project_mean(np.full(4, np.nan))
    with pytest.raises(ValueError, match="mean"):
        pol.project_mean(np.zeros(5))
    with pytest.raises(ValueError, match="mean"):
        pol.repair(np.zeros(5), np.zeros((2, 4)))


def test_is_stable_flags_unstable_and_nonfinite():
    pol = make_policy(-np.eye(2)[None])
    theta = np.array([[-1.0, 0, 0, -1.0], [1.0, 0, 0, -1.0], [np.nan, 0, 0, -1.0], [-1.0, 5.0, -5.0, -1.0]])
    assert pol.is_stable(theta).tolist() == [True, False, False, True]
    # the margin: sym eigenvalue -eps/2 is the boundary
    e = pol.eps
    assert pol.is_stable(np.array([-e / 2, 0, 0, -1.0]))[0]
    assert not pol.is_stable(np.array([-e / 2 + 1e-6, 0, 0, -1.0]))[0]


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1), st.floats(-2, 1))
def test_is_stable_and_max_sym_eig_agree_with_the_oracle(K, d, seed, log_scale):
    rng = np.random.default_rng(seed)
    pol = make_policy(random_stable_A(rng, K, d, 1e-2, margin=0.01))
    X = pol.theta0 + 10.0**log_scale * rng.standard_normal((8, pol.n_params))
    lam = lam_max(pol.to_A(X)).max(axis=1)
    np.testing.assert_allclose(pol.max_sym_eig(X), lam, rtol=1e-12, atol=1e-12)
    clear = np.abs(lam + pol.eps) > 1e-6  # away from the boundary, where round-off cannot decide
    np.testing.assert_array_equal(pol.is_stable(X)[clear], oracle_stable(pol.to_A(X), pol.eps)[clear])


def test_velocity_is_the_weighted_sum_of_linear_systems():
    rng = np.random.default_rng(6)
    pol = make_policy(random_stable_A(rng, 3, 2, 1e-2), attractor=np.array([0.3, -0.2]))
    X = rng.standard_normal((5, 2))
    w = mixture_weights(X, pol.priors, pol.means_x, pol.covariances_x)
    np.testing.assert_allclose(pol.weights(X), w, rtol=1e-10)
    theta = pol.theta0 + 0.1 * rng.standard_normal(pol.n_params)
    A = theta.reshape(3, 2, 2)
    expect = np.einsum("nk,kij,nj->ni", w, A, X - pol.attractor)
    np.testing.assert_allclose(pol.velocity(theta, X), expect, rtol=1e-10, atol=1e-14)


# --------------------------------------------------------------------------
# shape_noise, (45)-(49) corrected
# --------------------------------------------------------------------------

@st.composite
def noise_cases(draw):
    K = draw(st.integers(1, 3))
    d = draw(st.integers(1, 3))
    P = draw(st.integers(1, 5))
    seed = draw(st.integers(0, 2**31 - 1))
    eps = draw(st.sampled_from([1e-4, 1e-2, 0.5]))
    margin = draw(st.sampled_from([1e-3, 0.1, 1.0]))
    log_noise = draw(st.floats(-3.0, 4.0))
    return K, d, P, seed, eps, margin, 10.0**log_noise


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(noise_cases())
def test_shape_noise_keeps_the_skew_part_and_scales_the_symmetric_part_by_the_largest_eta(case):
    K, d, P, seed, eps, margin, noise = case
    rng = np.random.default_rng(seed)
    A_base = random_stable_A(rng, K, d, eps, margin)
    D = noise * rng.standard_normal((P, K, d, d))
    A, eta = shape_noise(A_base, D, eps, np.ones(P, dtype=bool))
    scale = 1.0 + np.abs(A_base).max() + np.abs(D).max()
    # every shaped sample satisfies (41), by the oracle
    assert oracle_stable(A, eps).all()
    # the skew part of the noise is kept, the symmetric part scaled by eta
    np.testing.assert_allclose(skew(A - A_base), skew(D), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(sym(A - A_base), eta[..., None, None] * sym(D), rtol=0, atol=1e-12 * scale)
    # eta is the boundary value of the generalised eigenproblem, less the safety factor
    star = eta_oracle(A_base, D, eps)
    np.testing.assert_allclose(eta, np.where(star < 1.0, (1.0 - ETA_SAFETY) * star, 1.0), rtol=1e-7)
    # ... and the largest such: a slightly larger eta breaks (41) in every shaped component
    shaped = eta < 1.0
    if np.any(shaped):
        A_up = A_base + skew(D) + (1.0 + 1e-3) * eta[..., None, None] * sym(D)
        assert np.all(lam_max(A_up)[shaped] > -eps)
    # unshaped components are the sample itself, and were feasible
    np.testing.assert_allclose(A[~shaped], (A_base + D)[~shaped], rtol=0, atol=1e-14 * scale)
    assert np.all(lam_max(A_base + D)[~shaped] <= -eps + 1e-9 * scale)


def test_shape_noise_inactive_rows_get_eta_zero():
    rng = np.random.default_rng(7)
    A_base = random_stable_A(rng, 2, 3, 1e-2, margin=0.1)
    D = 5.0 * rng.standard_normal((3, 2, 3, 3))
    A, eta = shape_noise(A_base, D, 1e-2, np.array([True, False, True]))
    np.testing.assert_array_equal(eta[1], 0.0)
    np.testing.assert_allclose(A[1], A_base + skew(D[1]), atol=1e-14)  # the rotation only
    assert np.all(eta[[0, 2]] > 0)
    assert oracle_stable(A, 1e-2).all()


def test_shape_noise_closed_form_1d():
    """d = 1: ``M = -(a + eps/2)``, ``E = D``; ``eta* = M / D`` where ``a + D > -eps/2``."""
    eps, a = 0.2, -1.1  # M = 1.0
    A_base = np.array([[[a]]])
    D = np.array([[[[0.5]]], [[[4.0]]], [[[-3.0]]]])
    A, eta = shape_noise(A_base, D, eps, np.ones(3, dtype=bool))
    np.testing.assert_allclose(eta[:, 0], [1.0, (1 - ETA_SAFETY) * 0.25, 1.0], rtol=1e-12)
    np.testing.assert_allclose(A[:, 0, 0, 0], [a + 0.5, a + (1 - ETA_SAFETY) * 1.0, a - 3.0], rtol=1e-12)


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
    assert oracle_stable(paper_A(R, K, d), eps).all()
    assert not info["mean_projected"]
    eta = info["eta"]
    assert eta.shape == (P, K) and np.all((eta > 0) & (eta <= 1))
    D = paper_A(X, K, d) - A_mean
    D_rep = paper_A(R, K, d) - A_mean
    scale = 1.0 + np.abs(X).max()
    # the skew-symmetric part of the noise is untouched
    np.testing.assert_allclose(skew(D_rep), skew(D), rtol=0, atol=1e-12 * scale)
    # the symmetric part is scaled by eta
    np.testing.assert_allclose(sym(D_rep), eta[..., None, None] * sym(D), rtol=0, atol=1e-12 * scale)
    # eta is the largest feasible one: a component left alone (eta = 1) was stable as sampled,
    # and a shaped component sits on the boundary
    shaped = eta < 1
    lam_sampled = lam_max(paper_A(X, K, d))
    assert np.all(lam_sampled[~shaped] <= -eps + 1e-9 * scale)
    assert np.all(lam_sampled[shaped] > -eps)
    if np.any(shaped):
        lam = lam_max(paper_A(R, K, d))[shaped]
        M = -(sym(A_mean) + 0.5 * eps * np.eye(d))
        gap = np.linalg.eigvalsh(M)[:, -1]  # how far the mean is from the boundary, at most
        np.testing.assert_array_less(-eps - 1e-6 * np.broadcast_to(gap, eta.shape)[shaped] - 1e-9 * scale, lam)
    # the told noise is never longer than the sampled one (docs/method.md 3.2, remark)
    assert np.all(np.linalg.norm(R - mean, axis=1) <= np.linalg.norm(X - mean, axis=1) * (1 + 1e-12))
    # the statistics are those of eta
    assert info["shaped_fraction"] == np.mean(np.any(shaped, axis=1))
    assert info["shaped_component_fraction"] == np.mean(shaped)
    assert info["eta_min"] == eta.min() and info["eta_mean"] == pytest.approx(eta.mean(), rel=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1))
def test_repair_leaves_feasible_samples_alone(K, d, seed):
    rng = np.random.default_rng(seed)
    eps = 1e-2
    A_mean = random_stable_A(rng, K, d, eps, margin=0.1)
    pol = make_policy(A_mean, eps=eps)
    # samples stable with margin: shift only in stable directions plus any skew part
    samples = np.stack([random_stable_A(rng, K, d, eps, margin=0.05).reshape(-1) for _ in range(5)])
    assert oracle_stable(paper_A(samples, K, d), eps).all()
    R, info = pol.repair(A_mean.reshape(-1), samples)
    np.testing.assert_array_equal(R, samples)
    assert np.all(info["eta"] == 1.0)
    assert info["shaped_fraction"] == 0.0 and info["eta_mean"] == 1.0


def test_repair_reports_shaping_statistics():
    rng = np.random.default_rng(7)
    A_mean = random_stable_A(rng, 4, 3, 1e-2, margin=0.01)
    pol = make_policy(A_mean)
    mean = A_mean.reshape(-1)
    X = mean + 3.0 * rng.standard_normal((50, pol.n_params))
    R, info = pol.repair(mean, X)
    assert oracle_stable(paper_A(R, 4, 3), pol.eps).all()
    # the shaped set and eta, from the generalised eigenvalues
    star = eta_oracle(A_mean, paper_A(X, 4, 3) - A_mean, pol.eps)
    shaped = star < 1.0
    assert 0 < shaped.sum() < shaped.size  # the case exercises both kinds
    np.testing.assert_array_equal(info["eta"] < 1.0, shaped)
    assert info["shaped_fraction"] == pytest.approx(np.mean(np.any(shaped, axis=1)))
    assert info["shaped_component_fraction"] == pytest.approx(np.mean(shaped))
    assert info["shaped_component_fraction"] <= info["shaped_fraction"]
    np.testing.assert_allclose(info["eta_min"], (1 - ETA_SAFETY) * star.min(), rtol=1e-7)
    np.testing.assert_allclose(info["eta_mean"], np.mean(np.where(shaped, (1 - ETA_SAFETY) * star, 1.0)), rtol=1e-7)
    assert info["n_nonfinite"] == 0
    # unshaped samples come back bit for bit
    untouched = ~np.any(shaped, axis=1)
    np.testing.assert_array_equal(R[untouched], X[untouched])


def test_repair_nonfinite_samples_become_the_mean():
    A_mean = random_stable_A(np.random.default_rng(8), 2, 2, 1e-2, margin=0.1)
    pol = make_policy(A_mean)
    X = np.tile(A_mean.reshape(-1), (3, 1))
    X[1, 2] = np.nan
    X[2, 0] = np.inf
    R, info = pol.repair(A_mean.reshape(-1), X)
    assert info["n_nonfinite"] == 2
    assert oracle_stable(paper_A(R, 2, 2), pol.eps).all()
    np.testing.assert_array_equal(R[1], A_mean.reshape(-1))
    np.testing.assert_array_equal(R[2], A_mean.reshape(-1))


def test_repair_with_an_infeasible_mean_projects_it_first():
    rng = np.random.default_rng(9)
    pol = make_policy(random_stable_A(rng, 2, 2, 1e-2))
    bad_mean = pol.theta0.copy()
    bad_mean[0] += 10.0  # A_0[0, 0] large positive
    assert not oracle_stable(paper_A(bad_mean, 2, 2), pol.eps)[0]
    X = bad_mean + 0.1 * rng.standard_normal((8, pol.n_params))
    R, info = pol.repair(bad_mean, X)
    assert info["mean_projected"]
    assert oracle_stable(paper_A(R, 2, 2), pol.eps).all()
    # the noise (relative to the unprojected mean) is applied to the projected mean
    base = paper_A(pol.project_mean(bad_mean), 2, 2)[0]
    A_exp, _ = shape_noise(base, paper_A(X, 2, 2) - paper_A(bad_mean, 2, 2)[0], pol.eps, np.ones(8, dtype=bool))
    np.testing.assert_allclose(paper_A(R, 2, 2), A_exp, rtol=1e-12, atol=1e-14)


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
    A, Ap = paper_A(mean, K, d)[0], paper_A(proj, K, d)[0]
    scale = 1 + np.abs(A).max()
    assert oracle_stable(Ap[None], pol.eps)[0]
    np.testing.assert_allclose(skew(Ap), skew(A), atol=1e-12 * scale)
    ok = lam_max(A) < -pol.eps - 1e-9
    np.testing.assert_array_equal(Ap[ok], A[ok])  # feasible components untouched
    # projected components keep the slack
    assert np.all(lam_max(Ap[~ok]) <= -pol.eps - 2 * pol.mean_slack + 1e-9 * scale)
    # ... and are Frobenius-nearest: no matrix with that slack is closer (random competitors)
    c = 0.5 * pol.eps + pol.mean_slack
    for k in np.flatnonzero(~ok):
        for _ in range(20):
            X = random_stable_A(rng, 1, d, 2 * c, scale=rng.uniform(0.01, 2.0))[0] + skew(A[k])
            assert np.linalg.norm(A[k] - Ap[k]) <= np.linalg.norm(A[k] - X) * (1 + 1e-12) + 1e-12 * scale


def test_project_mean_keeps_a_stable_mean_bit_for_bit():
    pol = make_policy(random_stable_A(np.random.default_rng(10), 3, 3, 1e-2, margin=0.01))
    np.testing.assert_array_equal(pol.project_mean(pol.theta0), pol.theta0)


def test_project_mean_closed_form():
    """sym(A) = diag(1, -2), skew part [[0, 3], [-3, 0]]: the eigenvalue 1 is clipped to -(eps/2 + slack)."""
    pol = make_policy(-np.eye(2)[None], eps=0.1, mean_slack=0.05)
    proj = pol.project_mean(np.array([1.0, 3.0, -3.0, -2.0]))
    np.testing.assert_allclose(proj, [-0.1, 3.0, -3.0, -2.0], atol=1e-14)


# --------------------------------------------------------------------------
# chart mode
# --------------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(0, 2**31 - 1), st.floats(-3, 3))
def test_chart_mode_every_theta_is_stable(K, d, seed, log_scale):
    rng = np.random.default_rng(seed)
    pol = make_policy(random_stable_A(rng, K, d, 1e-2), mode="chart")
    X = pol.theta0 + 10.0**log_scale * rng.standard_normal((5, pol.n_params))
    assert oracle_stable(pol.to_A(X), pol.eps).all()
    R, info = pol.repair(pol.theta0, X)
    np.testing.assert_array_equal(R, X)
    assert info["shaped_fraction"] == 0.0
    np.testing.assert_array_equal(pol.project_mean(X[0]), X[0])


def test_chart_mode_nonfinite_sample_becomes_the_mean():
    pol = make_policy(random_stable_A(np.random.default_rng(12), 2, 2, 1e-2), mode="chart")
    X = np.tile(pol.theta0 + 0.3, (2, 1))
    X[1, 0] = np.nan
    R, info = pol.repair(pol.theta0, X)
    assert info["n_nonfinite"] == 1
    np.testing.assert_array_equal(R[0], X[0])
    np.testing.assert_array_equal(R[1], pol.theta0)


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
def test_with_theta_gives_a_saveable_stable_model(tmp_path, mode):
    model = hand_model(d=3, K=3)
    pol = DSPolicy.from_model(model, mode=mode)
    assert pol.eps == model.eps_
    rng = np.random.default_rng(12)
    X = pol.theta0 + 0.3 * rng.standard_normal((4, pol.n_params))
    R, _ = pol.repair(pol.theta0, X)
    new = pol.with_theta(R[2])
    assert isinstance(new, StableDS)
    assert oracle_stable(new.A_[None], new.eps_)[0]
    assert bias_residual(new) <= 1e-12
    np.testing.assert_array_equal(new.A_, pol.to_A(R[2])[0])
    assert new.fit_info_["policy_mode"] == mode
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
