"""dspolicy.learn.field: the GMR weights and velocity field, paper (4)-(8); docs/method.md, section 2.2.

Every function is checked with ``xp = numpy`` against closed forms and SciPy
references, and with ``xp = jax.numpy`` (jitted) against the NumPy path.
"""

import numpy as np
import pytest
from scipy.special import softmax
from scipy.stats import multivariate_normal

from dspolicy._jax import jax, jnp
from dspolicy.learn import field
from dspolicy.learn.field import WeightParams

# jitted once per shape: eager JAX compiles every operation separately, which is slow
_log_density_j = jax.jit(lambda x, wp: field.component_log_density(x, wp, jnp))
_log_weights_j = jax.jit(lambda x, wp: field.log_weights(x, wp, jnp))
_weights_j = jax.jit(lambda x, wp: field.weights(x, wp, jnp))
_field_j = jax.jit(lambda x, wp, A, b: field.field(x, wp, A, b, jnp))
_field_nob_j = jax.jit(lambda x, wp, A: field.field(x, wp, A, None, jnp))
_mix_j = jax.jit(lambda w, y, M, c: field.affine_mix(w, y, M, c, jnp))
_mix_noc_j = jax.jit(lambda w, y, M: field.affine_mix(w, y, M, None, jnp))
_matvec_j = jax.jit(field.stacked_matvec)
_fused_weights_j = jax.jit(lambda x, wp: field.weights(x, wp, jnp, fused=True))

#: the sizes shared by most tests (one compile per function)
K, D, N = 3, 2, 12


def spd(rng, K, d, jitter=0.1):
    M = rng.normal(size=(K, d, d))
    return M @ np.swapaxes(M, 1, 2) + jitter * np.eye(d)


def random_model(seed, K=K, d=D):
    """priors, means, covariances, A, b of a random K-component model in d dimensions."""
    rng = np.random.default_rng(seed)
    return (rng.dirichlet(np.ones(K)), rng.normal(size=(K, d)) * 2, spd(rng, K, d), rng.normal(size=(K, d, d)),
            rng.normal(size=(K, d)))


def as_jax(wp):
    return WeightParams(*(jnp.asarray(a) for a in wp))


def scipy_log_density(x, priors, means, covs):
    """``log pi_k + log N(x; mu_k, S_k)`` from scipy, (N, K)."""
    return np.stack([np.log(priors[k]) + multivariate_normal(means[k], covs[k]).logpdf(x)
                     for k in range(len(priors))], axis=1).reshape(x.shape[0], len(priors))


def loop_field(x, w, A, b):
    """``sum_k w_k(x) (A_k x + b_k)``, point by point."""
    return np.array([sum(w[n, k] * (A[k] @ x[n] + b[k]) for k in range(A.shape[0])) for n in range(len(x))])


@pytest.fixture(scope="module")
def model():
    priors, means, covs, A, b = random_model(1)
    x = np.random.default_rng(2).normal(size=(N, D)) * 3
    return {"priors": priors, "means": means, "covs": covs, "A": A, "b": b, "x": x,
            "wp": field.weight_params(priors, means, covs)}


# --------------------------------------------------------------------------
# the position marginal
# --------------------------------------------------------------------------


def test_log_2pi():
    assert field.LOG_2PI == pytest.approx(np.log(2 * np.pi), rel=1e-16)


def test_precision_factors():
    rng = np.random.default_rng(0)
    S = spd(rng, 3, 3)
    P = field.precision_factors(S)
    np.testing.assert_allclose(np.swapaxes(P, 1, 2) @ P, np.linalg.inv(S), rtol=1e-10, atol=1e-10)
    # lower triangular (to round-off: the factors come from a triangular solve)
    np.testing.assert_allclose(np.triu(P, 1), 0, atol=1e-14 * np.abs(P).max())
    assert np.all(np.diagonal(P, axis1=1, axis2=2) > 0)
    # so log|det P_k| is the sum of the log-diagonal, as component_log_density assumes
    np.testing.assert_allclose(np.sum(np.log(np.diagonal(P, axis1=1, axis2=2)), axis=1),
                               -0.5 * np.linalg.slogdet(S)[1], rtol=1e-12, atol=1e-12)


def test_precision_factors_refuse_indefinite_covariances():
    with pytest.raises(np.linalg.LinAlgError):
        field.precision_factors(np.array([[[1.0, 2.0], [2.0, 1.0]]]))


def test_weight_params(model):
    wp = model["wp"]
    np.testing.assert_allclose(wp.log_priors, np.log(model["priors"]), rtol=1e-15)
    np.testing.assert_array_equal(wp.means, model["means"])
    np.testing.assert_allclose(wp.prec, field.precision_factors(model["covs"]), rtol=1e-15)
    with np.errstate(divide="raise"):  # a zero prior is -inf, without a warning
        lp = field.weight_params([0.0, 1.0], np.zeros((2, 1)), np.ones((2, 1, 1))).log_priors
    np.testing.assert_array_equal(lp, [-np.inf, 0.0])


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_component_log_density_matches_scipy(model, xp):
    expected = scipy_log_density(model["x"], model["priors"], model["means"], model["covs"])
    if xp == "numpy":
        out = field.component_log_density(model["x"], model["wp"])
    else:
        out = np.asarray(_log_density_j(jnp.asarray(model["x"]), as_jax(model["wp"])))
    np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------
# the weights (6)
# --------------------------------------------------------------------------


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_weights_match_scipy_at_every_scale(xp):
    # far away the densities underflow to 0 (a direct ratio is 0/0); the log-space weights
    # stay the softmax of the log densities, a partition of unity
    priors, means, covs, _, _ = random_model(5, K=4, d=3)
    wp = field.weight_params(priors, means, covs)
    rng = np.random.default_rng(5)
    for s in (1e-3, 1.0, 1e3, 1e6, 1e8):
        x = rng.normal(size=(9, 3)) * s
        expected = softmax(scipy_log_density(x, priors, means, covs), axis=1)
        if xp == "numpy":
            w, lw = field.weights(x, wp), field.log_weights(x, wp)
        else:
            w = np.asarray(_weights_j(jnp.asarray(x), as_jax(wp)))
            lw = np.asarray(_log_weights_j(jnp.asarray(x), as_jax(wp)))
        np.testing.assert_allclose(w, expected, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.exp(lw), w, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_far_away_weights_pick_smallest_mahalanobis(xp):
    # component 0 is narrow and close, component 1 is wide and (Euclidean) farther away
    means = np.array([[1.0, 0.0], [-1.0, 0.0]])
    covs = np.array([np.eye(2), 4.0 * np.eye(2)])
    A = np.array([[[-1.0, 0.5], [-0.5, -2.0]], [[-3.0, 0.0], [1.0, -1.0]]])
    b = np.array([[0.25, -1.0], [2.0, 0.5]])
    wp = field.weight_params([0.5, 0.5], means, covs)
    x = np.array([[1e6, 0.0], [0.0, -1e6], [-1e6, 1e6], [7e5, 7e5]])
    for k in range(2):
        assert np.all(multivariate_normal(means[k], covs[k]).pdf(x) == 0.0)
    maha = np.stack([np.einsum("ni,ij,nj->n", x - means[k], np.linalg.inv(covs[k]), x - means[k])
                     for k in range(2)], axis=1)
    np.testing.assert_array_equal(np.argmin(maha, axis=1), 1)
    if xp == "numpy":
        w, f = field.weights(x, wp), field.field(x, wp, A, b)
    else:
        w = np.asarray(_weights_j(jnp.asarray(x), as_jax(wp)))
        f = np.asarray(_field_j(jnp.asarray(x), as_jax(wp), jnp.asarray(A), jnp.asarray(b)))
    np.testing.assert_allclose(w, [[0.0, 1.0]] * 4, rtol=0, atol=1e-15)
    np.testing.assert_allclose(f, x @ A[1].T + b[1], rtol=1e-12)


def test_one_component_has_weight_one_everywhere():
    wp = field.weight_params([1.0], [[3.0, -2.0]], [np.diag([2.0, 0.5])])
    x = np.array([[0.0, 0.0], [1e9, -1e9]])
    np.testing.assert_array_equal(field.weights(x, wp), [[1.0], [1.0]])
    np.testing.assert_array_equal(np.asarray(_weights_j(jnp.asarray(x), as_jax(wp))), [[1.0], [1.0]])


def test_zero_prior_component_never_has_weight(model):
    priors = np.array([0.0, 0.4, 0.6])
    wp = field.weight_params(priors, model["means"], model["covs"])
    w = field.weights(model["x"], wp)
    np.testing.assert_array_equal(w[:, 0], 0.0)
    expected = softmax(scipy_log_density(model["x"], priors[1:], model["means"][1:], model["covs"][1:]), axis=1)
    np.testing.assert_allclose(w[:, 1:], expected, rtol=1e-10)


# --------------------------------------------------------------------------
# stacked_matvec, affine_mix and the field (5), (7), (8)
# --------------------------------------------------------------------------


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_stacked_matvec(xp):
    rng = np.random.default_rng(3)
    M = rng.normal(size=(K, 4, D))  # not square: (K, n, m) with n = 4, m = 2
    y = rng.normal(size=(N, D))
    out = field.stacked_matvec(M, y) if xp == "numpy" else np.asarray(_matvec_j(jnp.asarray(M), jnp.asarray(y)))
    ref = np.array([[M[k] @ y[n] for k in range(K)] for n in range(N)])
    np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-14, strict=True)


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_fused_weights_agree_with_the_log_sum_exp_ones_and_scipy(model, xp):
    # fused=True (the rollouts' loop kernel: precomputed c_k, P_k mu_k, max-normalised) against the
    # log-sum-exp weights, and both against scipy's densities
    x, wp = model["x"], model["wp"]
    if xp == "numpy":
        fused, plain = field.weights(x, wp, fused=True), field.weights(x, wp)
    else:
        xj, wpj = jnp.asarray(x), as_jax(wp)
        fused, plain = np.asarray(_fused_weights_j(xj, wpj)), np.asarray(_weights_j(xj, wpj))
    logp = scipy_log_density(x, model["priors"], model["means"], model["covs"])
    ref = np.exp(logp - logp.max(axis=1, keepdims=True))
    ref /= ref.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(fused, plain, rtol=1e-13, atol=1e-15, strict=True)
    np.testing.assert_allclose(fused, ref, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_affine_mix_is_the_weighted_sum(xp):
    rng = np.random.default_rng(4)
    w = rng.dirichlet(np.ones(K), size=N)
    y = rng.normal(size=(N, D))
    M, c = rng.normal(size=(K, D, D)), rng.normal(size=(K, D))
    Mp, cp = rng.normal(size=(N, K, D, D)), rng.normal(size=(N, K, D))
    cases = {"shared": (M, c), "per-point": (Mp, cp), "shared-M-per-point-c": (M, cp), "per-point-M": (Mp, c)}
    for name, (Mi, ci) in cases.items():
        ref = np.array([sum(w[n, k] * ((Mi[k] if Mi.ndim == 3 else Mi[n, k]) @ y[n]
                                       + (ci[k] if ci.ndim == 2 else ci[n, k])) for k in range(K))
                        for n in range(N)])
        ref0 = np.array([sum(w[n, k] * ((Mi[k] if Mi.ndim == 3 else Mi[n, k]) @ y[n]) for k in range(K))
                         for n in range(N)])
        if xp == "numpy":
            out, out0 = field.affine_mix(w, y, Mi, ci), field.affine_mix(w, y, Mi)
        else:
            args = [jnp.asarray(a) for a in (w, y, Mi)]
            out, out0 = np.asarray(_mix_j(*args, jnp.asarray(ci))), np.asarray(_mix_noc_j(*args))
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-13, err_msg=name)
        np.testing.assert_allclose(out0, ref0, rtol=1e-12, atol=1e-13, err_msg=name)


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_field_is_the_gmr_sum(model, xp):
    x, A, b = model["x"], model["A"], model["b"]
    w_ref = softmax(scipy_log_density(x, model["priors"], model["means"], model["covs"]), axis=1)
    if xp == "numpy":
        f, f0 = field.field(x, model["wp"], A, b), field.field(x, model["wp"], A)
    else:
        wpj, xj, Aj = as_jax(model["wp"]), jnp.asarray(x), jnp.asarray(A)
        f, f0 = np.asarray(_field_j(xj, wpj, Aj, jnp.asarray(b))), np.asarray(_field_nob_j(xj, wpj, Aj))
    np.testing.assert_allclose(f, loop_field(x, w_ref, A, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(f0, loop_field(x, w_ref, A, 0 * b), rtol=1e-9, atol=1e-12)


def test_field_from_a_joint_gmm_matches_textbook_gmr():
    # (7)-(8) by explicit inverses, and the conditional mean of each joint Gaussian
    rng = np.random.default_rng(6)
    priors = rng.dirichlet(np.ones(K))
    means = rng.normal(size=(K, 2 * D))
    S = spd(rng, K, 2 * D)
    x = rng.normal(size=(N, D))
    A = np.stack([S[k, D:, :D] @ np.linalg.inv(S[k, :D, :D]) for k in range(K)])
    b = means[:, D:] - np.einsum("kij,kj->ki", A, means[:, :D])
    wp = field.weight_params(priors, means[:, :D], S[:, :D, :D])
    w = softmax(scipy_log_density(x, priors, means[:, :D], S[:, :D, :D]), axis=1)
    cond = sum(w[:, k:k + 1] * (means[k, D:] + (x - means[k, :D]) @ A[k].T) for k in range(K))
    np.testing.assert_allclose(field.field(x, wp, A, b), cond, rtol=1e-10, atol=1e-12)


def test_single_component_field_is_exactly_linear():
    Am = np.array([[-1.0, 2.0], [-0.5, -0.3]])
    bm = np.array([0.7, -1.1])
    wp = field.weight_params([1.0], [[3.0, -2.0]], [np.diag([2.0, 0.5])])
    x = np.random.default_rng(2).normal(size=(25, 2)) * [10, 1000]
    np.testing.assert_allclose(field.field(x, wp, Am[None], bm[None]), x @ Am.T + bm, rtol=1e-13, atol=1e-10)


# --------------------------------------------------------------------------
# NumPy and JAX, shared and per-point matrices, the shifted origin
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_numpy_and_jax_paths_agree(seed):
    priors, means, covs, A, b = random_model(seed)
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(N, D)) * 3
    Ap = rng.normal(size=(N, K, D, D))
    wp = field.weight_params(priors, means, covs)
    wpj, xj = as_jax(wp), jnp.asarray(x)
    pairs = [
        (field.component_log_density(x, wp), _log_density_j(xj, wpj)),
        (field.log_weights(x, wp), _log_weights_j(xj, wpj)),
        (field.weights(x, wp), _weights_j(xj, wpj)),
        (field.field(x, wp, A, b), _field_j(xj, wpj, jnp.asarray(A), jnp.asarray(b))),
        (field.field(x, wp, Ap, b), _field_j(xj, wpj, jnp.asarray(Ap), jnp.asarray(b))),
        (field.affine_mix(field.weights(x, wp), x, Ap),
         _mix_noc_j(jnp.asarray(field.weights(x, wp)), xj, jnp.asarray(Ap))),
    ]
    for i, (ref, out) in enumerate(pairs):
        np.testing.assert_allclose(np.asarray(out), ref, rtol=1e-12, atol=1e-12, err_msg=str(i))


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_shared_and_per_point_matrices_give_the_same_field(model, xp):
    x, A, b = model["x"], model["A"], model["b"]
    Ap = np.broadcast_to(A, (N,) + A.shape).copy()
    bp = np.broadcast_to(b, (N,) + b.shape).copy()
    if xp == "numpy":
        shared, per_point = field.field(x, model["wp"], A, b), field.field(x, model["wp"], Ap, bp)
    else:
        wpj, xj = as_jax(model["wp"]), jnp.asarray(x)
        shared = np.asarray(_field_j(xj, wpj, jnp.asarray(A), jnp.asarray(b)))
        per_point = np.asarray(_field_j(xj, wpj, jnp.asarray(Ap), jnp.asarray(bp)))
    np.testing.assert_allclose(per_point, shared, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("xp", ["numpy", "jax"])
def test_affine_mix_in_the_goal_origin_is_the_field(model, xp):
    # b_k = -A_k x_g: sum_k w_k A_k (x - x_g) (no c) is f(x) with (y, c) = (x, b)
    x, A, wp = model["x"], model["A"], model["wp"]
    xg = np.array([0.7, -1.3])
    b = -np.einsum("kij,j->ki", A, xg)
    w = field.weights(x, wp)
    if xp == "numpy":
        shifted, direct, f = field.affine_mix(w, x - xg, A), field.affine_mix(w, x, A, b), field.field(x, wp, A, b)
    else:
        wj, Aj = jnp.asarray(w), jnp.asarray(A)
        shifted = np.asarray(_mix_noc_j(wj, jnp.asarray(x - xg), Aj))
        direct = np.asarray(_mix_j(wj, jnp.asarray(x), Aj, jnp.asarray(b)))
        f = np.asarray(_field_j(jnp.asarray(x), as_jax(wp), Aj, jnp.asarray(b)))
    np.testing.assert_allclose(shifted, direct, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f, direct, rtol=1e-12, atol=1e-12)


def test_speed_weights_are_the_first_components_renormalised_or_the_weights_themselves():
    p = np.array([[0.2, 0.3, 0.5], [0.6, 0.0, 0.4]])
    logp = np.log(p) + np.array([[3.0], [-7.0]])  # densities up to a constant per point
    w = p.copy()
    np.testing.assert_allclose(field.speed_weights(logp, w, 2), [[0.4, 0.6], [1.0, 0.0]], rtol=1e-14)
    assert field.speed_weights(logp, w, 3) is w  # a speed matrix for every component: the weights (6)
