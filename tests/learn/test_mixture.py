"""dspolicy.learn.mixture: MixtureDS (arrays, predict, simulate, the joint GMM) and the EM baseline GMRDS.

docs/method.md, sections 2.1-2.2: GMR (7)-(8), the joint GMM over ``[x; xdot]``
and its Schur complement ``Q_k``.  Hand-built models go through ``from_arrays``.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.special import logsumexp
from scipy.stats import multivariate_normal
from sklearn.base import clone

from dspolicy import GMRDS, NotFittedError, StableDS
from dspolicy.evaluate.metrics import rmse
from dspolicy.learn import mixture
from dspolicy.learn.fitdata import rms_radius
from dspolicy.learn.gmm import GMM
from dspolicy.learn.mixture import MixtureDS, conditional_of_joint, joint_gmm
from dspolicy.learn.modelio import model_classes

FITTED = {"priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_", "velocity_covariances_", "speed_A_",
          "lyapunov_matrix_"}


def hand_model(priors, means_x, covariances_x, A, b, attractor=None, **kwargs):
    """A GMRDS from its arrays (attractor at the origin unless given)."""
    d = np.shape(means_x)[1]
    return GMRDS.from_arrays(priors, means_x, covariances_x, A, np.zeros(d) if attractor is None else attractor,
                             b=b, **kwargs)


def numpy_gmr(X, priors, means, covs):
    """Reference GMR from a joint GMM over [x; xdot]: weights and conditional mean (explicit inverses)."""
    d = means.shape[1] // 2
    K = len(priors)
    logp = np.stack([np.log(priors[k]) + multivariate_normal(means[k, :d], covs[k, :d, :d]).logpdf(X)
                     for k in range(K)], axis=1).reshape(X.shape[0], K)
    w = np.exp(logp - logsumexp(logp, axis=1, keepdims=True))
    f = np.zeros_like(X)
    for k in range(K):
        Ak = covs[k, d:, :d] @ np.linalg.inv(covs[k, :d, :d])
        f += w[:, k:k + 1] * (means[k, d:] + (X - means[k, :d]) @ Ak.T)
    return w, f


def spd(rng, K, d, jitter=0.1):
    M = rng.normal(size=(K, d, d))
    return M @ np.swapaxes(M, 1, 2) + jitter * np.eye(d)


# A fixed two-component model used by several tests (2-D).
A1 = np.array([[-1.0, 0.5], [-0.5, -2.0]])
A2 = np.array([[-3.0, 0.0], [1.0, -1.0]])
B1 = np.array([0.25, -1.0])
B2 = np.array([2.0, 0.5])
X0 = np.array([[0.3, 1.0], [-2.0, 4.0], [5.0, 5.0]])


@pytest.fixture(scope="module")
def two_equal():
    """Two components, equal priors and identity covariances, at (-1, 2) and (1, 2)."""
    return hand_model([0.5, 0.5], [[-1.0, 2.0], [1.0, 2.0]], [np.eye(2), np.eye(2)], [A1, A2], [B1, B2])


@pytest.fixture(scope="module")
def random_arrays():
    rng = np.random.default_rng(20)
    K, d = 3, 2
    return {"priors": rng.dirichlet(np.ones(K)), "means_x": rng.normal(size=(K, d)),
            "covariances_x": spd(rng, K, d), "A": rng.normal(size=(K, d, d)), "b": rng.normal(size=(K, d)),
            "attractor": rng.normal(size=d), "velocity_covariances": spd(rng, K, d, 0.5)}


# --------------------------------------------------------------------------
# the joint GMM: joint_gmm and conditional_of_joint (GMR (7)-(8), the Schur complement)
# --------------------------------------------------------------------------


def test_joint_gmm_closed_form(random_arrays):
    r = random_arrays
    means, covs = joint_gmm(r["means_x"], r["covariances_x"], r["A"], r["b"], r["velocity_covariances"])
    for k in range(3):
        S, A, Q = r["covariances_x"][k], r["A"][k], r["velocity_covariances"][k]
        np.testing.assert_allclose(means[k], np.concatenate([r["means_x"][k], A @ r["means_x"][k] + r["b"][k]]),
                                   rtol=1e-14)
        expected = np.block([[S, S @ A.T], [A @ S, A @ S @ A.T + Q]])
        np.testing.assert_allclose(covs[k], expected, rtol=1e-13, atol=1e-14)
        assert np.linalg.eigvalsh(covs[k])[0] > 0  # positive definite: its Schur complement is Q


def test_conditional_of_joint_is_textbook_gmr():
    rng = np.random.default_rng(21)
    K, d = 4, 3
    means = rng.normal(size=(K, 2 * d))
    C = spd(rng, K, 2 * d)
    A, b, Q = conditional_of_joint(means, C)
    for k in range(K):
        Sxx, Svx, Sxv, Svv = C[k, :d, :d], C[k, d:, :d], C[k, :d, d:], C[k, d:, d:]
        Ak = Svx @ np.linalg.inv(Sxx)                                          # (7)
        np.testing.assert_allclose(A[k], Ak, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(b[k], means[k, d:] - Ak @ means[k, :d], rtol=1e-10, atol=1e-12)  # (8)
        np.testing.assert_allclose(Q[k], Svv - Svx @ np.linalg.inv(Sxx) @ Sxv, rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(Q, np.swapaxes(Q, 1, 2))  # symmetrised exactly


def test_conditional_of_joint_inverts_joint_gmm(random_arrays):
    r = random_arrays
    A, b, Q = conditional_of_joint(*joint_gmm(r["means_x"], r["covariances_x"], r["A"], r["b"],
                                              r["velocity_covariances"]))
    np.testing.assert_allclose(A, r["A"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b, r["b"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Q, r["velocity_covariances"], rtol=1e-10, atol=1e-12)


def test_conditional_of_joint_refuses_bad_shapes():
    with pytest.raises(ValueError, match="joint GMM"):
        conditional_of_joint(np.zeros((2, 4)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="joint GMM"):
        conditional_of_joint(np.zeros((2, 4)), np.zeros((3, 4, 4)))


# --------------------------------------------------------------------------
# from_arrays, with_arrays, the derived joint GMM
# --------------------------------------------------------------------------


def test_from_arrays_sets_exactly_the_fitted_arrays(random_arrays):
    r = dict(random_arrays)
    m = GMRDS.from_arrays(r["priors"], r["means_x"], r["covariances_x"], r["A"], r["attractor"], b=r["b"],
                          velocity_covariances=r["velocity_covariances"], fit_info={"source": "test"},
                          random_state=5)
    assert set(vars(m)) - set(m.get_params()) == FITTED | {"fit_info_"}
    assert m.n_components == 3 and m.random_state == 5  # n_components from the priors
    assert (m.n_components_, m.n_dims_) == (3, 2)
    assert m.fit_info_ == {"source": "test"}
    for name in ("priors", "means_x", "covariances_x", "A", "b", "attractor", "velocity_covariances"):
        np.testing.assert_array_equal(getattr(m, name + "_"), r[name], err_msg=name)
    # copies: editing the inputs afterwards does not reach the model
    A_before = r["A"].copy()
    r["A"][0, 0, 0] += 100.0
    np.testing.assert_array_equal(m.A_, A_before)
    r["A"][0, 0, 0] -= 100.0


def test_from_arrays_accepts_lists_and_makes_floats():
    m = hand_model([1], [[0, 1]], [[[2, 0], [0, 1]]], [[[-1, 0], [0, -1]]], [[1, 1]])
    optional = {"speed_A_", "lyapunov_matrix_"}
    assert all(getattr(m, a).dtype == np.float64 for a in FITTED - optional)
    assert m.speed_A_ is None and m.lyapunov_matrix_ is None
    np.testing.assert_array_equal(m.predict([[1.0, 1.0]]), [[0.0, 0.0]])


def test_default_velocity_covariance_is_negligible_and_isotropic():
    covs = np.array([np.diag([1.0, 3.0]), np.diag([4.0, 8.0])])  # mean trace / d = (4 + 12) / 2 / 2 = 4
    m = hand_model([0.5, 0.5], [[0.0, 0.0], [1.0, 1.0]], covs, [A1, A2], [B1, B2])
    np.testing.assert_allclose(m.velocity_covariances_, [4e-8 * np.eye(2)] * 2, rtol=1e-15)


def test_gmrds_from_arrays_needs_b():
    with pytest.raises(ValueError, match="needs b"):
        GMRDS.from_arrays([1.0], [[0.0, 0.0]], [np.eye(2)], [-np.eye(2)], [0.0, 0.0])


@pytest.mark.parametrize("name, bad", [
    ("priors", [0.5, 0.3, 0.2]),
    ("covariances_x", np.ones((2, 3, 3))),
    ("A", np.ones((2, 2, 3))),
    ("b", np.ones((2, 3))),
    ("attractor", np.ones(3)),
    ("velocity_covariances", np.ones((1, 2, 2))),
])
def test_from_arrays_refuses_inconsistent_shapes(name, bad):
    arrays = {"priors": [0.5, 0.5], "means_x": np.zeros((2, 2)), "covariances_x": [np.eye(2)] * 2,
              "A": [A1, A2], "attractor": np.zeros(2), "b": [B1, B2], "velocity_covariances": None}
    arrays[name] = bad
    with pytest.raises(ValueError, match=f"inconsistent shapes: {name} "):
        GMRDS.from_arrays(arrays.pop("priors"), arrays.pop("means_x"), arrays.pop("covariances_x"),
                          arrays.pop("A"), arrays.pop("attractor"), **arrays)


def test_every_constructor_goes_through_set_fitted(monkeypatch, tmp_path, random_arrays, two_equal):
    calls = []
    original = MixtureDS._set_fitted

    def spy(self, *args, **kwargs):
        calls.append(type(self).__name__)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(MixtureDS, "_set_fitted", spy)
    r = random_arrays
    GMRDS.from_arrays(r["priors"], r["means_x"], r["covariances_x"], r["A"], r["attractor"], b=r["b"])
    two_equal.with_arrays(A=[A2, A1])
    two_equal.save(tmp_path / "m.json")
    GMRDS.load(tmp_path / "m.json")
    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 2))
    GMRDS(1).fit(X, -X)
    assert calls == ["GMRDS"] * 4


def test_means_and_covariances_are_derived(random_arrays):
    r = random_arrays
    m = GMRDS.from_arrays(r["priors"], r["means_x"], r["covariances_x"], r["A"], r["attractor"], b=r["b"],
                          velocity_covariances=r["velocity_covariances"])
    means, covs = joint_gmm(r["means_x"], r["covariances_x"], r["A"], r["b"], r["velocity_covariances"])
    np.testing.assert_array_equal(m.means_, means)
    np.testing.assert_array_equal(m.covariances_, covs)
    # and they follow any change of the arrays
    m2 = m.with_arrays(A=2 * r["A"])
    np.testing.assert_allclose(m2.means_[:, 2:], np.einsum("kij,kj->ki", 2 * r["A"], r["means_x"]) + r["b"],
                               rtol=1e-14)
    np.testing.assert_allclose(m2.covariances_[:, 2:, :2], 2 * r["A"] @ r["covariances_x"], rtol=1e-14)
    with pytest.raises(AttributeError):
        m.means_ = means  # a read-only property, not a stored array


def test_with_arrays_is_a_copy():
    m0 = GMRDS.from_arrays([0.5, 0.5], [[-1.0, 2.0], [1.0, 2.0]], [np.eye(2), np.eye(2)], [A1, A2], [0.0, 0.0],
                           b=[B1, B2], fit_info={"tag": [1]})
    m = m0.with_arrays(A=[A2, A1], b=[B2, B1])
    np.testing.assert_array_equal(m.A_, [A2, A1])
    np.testing.assert_array_equal(m0.A_, [A1, A2])  # the original is untouched
    np.testing.assert_array_equal(m.means_x_, m0.means_x_)
    assert m.fit_info_ == {"tag": [1]}
    m.fit_info_["tag"].append(2)
    assert m0.fit_info_ == {"tag": [1]}  # a deep copy
    x = np.array([[0.0, 2.0]])
    np.testing.assert_allclose(m.predict(x), m0.predict(x), rtol=1e-14)  # midpoint: symmetric
    with pytest.raises(TypeError, match="unknown array"):
        m0.with_arrays(means=np.zeros((2, 4)))
    with pytest.raises(RuntimeError, match="not fitted"):
        GMRDS().with_arrays(A=[A1, A2])


# --------------------------------------------------------------------------
# weights and predict: closed forms
# --------------------------------------------------------------------------


def test_single_component_hand_built_is_exactly_linear():
    A = np.array([[-1.0, 2.0], [-0.5, -0.3]])
    b = np.array([0.7, -1.1])
    m = hand_model([1.0], [[3.0, -2.0]], [np.diag([2.0, 0.5])], [A], [b])
    X = np.random.default_rng(2).normal(size=(25, 2)) * [10, 1000]
    np.testing.assert_allclose(m.predict(X), X @ A.T + b, rtol=1e-13, atol=1e-10)
    np.testing.assert_array_equal(m.weights(X), 1.0)


def test_midpoint_weights_are_half_and_f_is_average(two_equal):
    x = np.array([[0.0, 2.0]])
    np.testing.assert_allclose(two_equal.weights(x), [[0.5, 0.5]], rtol=0, atol=1e-15)
    expected = 0.5 * (A1 @ x[0] + B1) + 0.5 * (A2 @ x[0] + B2)
    np.testing.assert_allclose(two_equal.predict(x)[0], expected, rtol=1e-14, atol=1e-14)


def test_midplane_weights_are_half_everywhere_on_it(two_equal):
    x = np.stack([np.zeros(7), np.linspace(-50, 50, 7)], axis=1)
    np.testing.assert_allclose(two_equal.weights(x), 0.5, atol=1e-12)


def test_far_away_picks_nearer_of_equal_components(two_equal):
    x = np.array([[1e6, 3.0], [-1e6, 3.0]])
    np.testing.assert_allclose(two_equal.weights(x), [[0.0, 1.0], [1.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(two_equal.predict(x), [A2 @ x[0] + B2, A1 @ x[1] + B1], rtol=1e-12)


def test_far_away_weights_pick_smallest_mahalanobis():
    # component 0 is narrow and close, component 1 is wide and (Euclidean) farther away
    m = hand_model([0.5, 0.5], [[1.0, 0.0], [-1.0, 0.0]], [np.eye(2), 4.0 * np.eye(2)], [A1, A2], [B1, B2])
    X = np.array([[1e6, 0.0], [0.0, -1e6], [-1e6, 1e6], [7e5, 7e5]])
    np.testing.assert_allclose(m.weights(X), [[0.0, 1.0]] * 4, atol=1e-15)
    np.testing.assert_allclose(m.predict(X), X @ A2.T + B2, rtol=1e-12)


def test_predict_and_weights_match_the_reference_at_every_scale():
    rng = np.random.default_rng(5)
    K, d = 4, 3
    priors, means_x, covs = rng.dirichlet(np.ones(K)), rng.normal(size=(K, d)), spd(rng, K, d)
    A, b = rng.normal(size=(K, d, d)), rng.normal(size=(K, d))
    m = hand_model(priors, means_x, covs, A, b)
    means, joint = joint_gmm(means_x, covs, A, b, np.broadcast_to(np.eye(d), (K, d, d)))
    for s in (1e-3, 1.0, 1e3, 1e6):
        X = rng.normal(size=(9, d)) * s
        w_ref, f_ref = numpy_gmr(X, priors, means, joint)
        np.testing.assert_allclose(m.weights(X), w_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(m.predict(X), f_ref, rtol=1e-8, atol=1e-10 * (1 + np.abs(f_ref).max()))


def test_predict_bad_points(two_equal):
    with pytest.raises(ValueError, match="shape"):
        two_equal.predict(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        two_equal.predict(np.array([[np.nan, 0.0]]))


def test_unfitted_model_raises():
    for call in (lambda m: m.check_stability(), lambda m: m.means_, lambda m: m.covariances_,
                 lambda m: m.kernel_params()):
        with pytest.raises(NotFittedError, match="not fitted"):
            call(GMRDS())
    # an AttributeError too, so hasattr tells fitted from unfitted models (as scikit-learn checks)
    assert not hasattr(GMRDS(), "means_") and not hasattr(StableDS(), "covariances_")
    fitted = GMRDS.from_arrays([1.0], [[0.0, 0.0]], [np.eye(2)], [-np.eye(2)], [0.0, 0.0], b=[[0.0, 0.0]])
    assert hasattr(fitted, "means_")


@pytest.mark.parametrize("method", ["predict", "weights", "simulate"])
def test_unfitted_model_evaluation_raises_not_fitted(method):
    with pytest.raises(RuntimeError, match="not fitted"):
        getattr(GMRDS(), method)(np.zeros((1, 2)))


# --------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------


def test_simulate_shape_and_first_row(two_equal):
    X = two_equal.simulate(X0, dt=0.01, n_steps=7)
    assert X.shape == (3, 8, 2)
    np.testing.assert_array_equal(X[:, 0], X0)
    X1 = two_equal.simulate(X0[0], dt=0.01, n_steps=7)  # one start, as a 1-D array
    np.testing.assert_allclose(X1, X[:1], rtol=1e-14, atol=1e-14, strict=True)
    np.testing.assert_array_equal(two_equal.simulate(X0, dt=0.01, n_steps=0), X0[:, None])


def test_simulate_one_euler_step_is_x_plus_dt_f(two_equal):
    dt = 0.037
    X = two_equal.simulate(X0, dt=dt, n_steps=1, method="euler")
    np.testing.assert_allclose(X[:, 1], X0 + dt * two_equal.predict(X0), rtol=1e-15, atol=1e-15)


def test_simulate_euler_many_steps(two_equal):
    x = X0
    dt = 0.01
    X = two_equal.simulate(x, dt=dt, n_steps=7)
    for t in range(7):
        x = x + dt * two_equal.predict(x)
        np.testing.assert_allclose(X[:, t + 1], x, rtol=1e-13, atol=1e-13)


def test_simulate_rk4_one_step(two_equal):
    dt = 0.05
    f = two_equal.predict
    k1 = f(X0)
    k2 = f(X0 + 0.5 * dt * k1)
    k3 = f(X0 + 0.5 * dt * k2)
    k4 = f(X0 + dt * k3)
    X = two_equal.simulate(X0, dt=dt, n_steps=1, method="rk4")
    np.testing.assert_allclose(X[:, 1], X0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), rtol=1e-13, atol=1e-13)


def test_simulate_rk4_matches_linear_solution():
    A = np.array([[-1.0, 2.0], [-2.0, -1.0]])
    xg = np.array([1.0, -1.0])
    m = hand_model([1.0], [[0.0, 0.0]], [np.eye(2)], [A], [-A @ xg], attractor=xg)
    x0 = np.array([[3.0, 2.0]])
    dt, n = 0.01, 100
    X = m.simulate(x0, dt=dt, n_steps=n, method="rk4")
    exact = xg + expm(A * dt * n) @ (x0[0] - xg)
    # RK4 global error ~ n (dt |lambda|)^5 / 120 ~ 5e-9 here
    np.testing.assert_allclose(X[0, -1], exact, rtol=0, atol=3e-8)
    Xe = m.simulate(x0, dt=dt, n_steps=n, method="euler")
    assert np.linalg.norm(Xe[0, -1] - exact) > 10 * np.linalg.norm(X[0, -1] - exact)


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "midpoint"}, "method"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -1.0}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"n_steps": -1}, "n_steps"),
])
def test_simulate_bad_arguments(two_equal, kwargs, match):
    with pytest.raises(ValueError, match=match):
        two_equal.simulate(np.zeros((1, 2)), **kwargs)


# --------------------------------------------------------------------------
# scikit-learn conventions: get_params, set_params, clone
# --------------------------------------------------------------------------


def test_get_params_and_repr():
    m = GMRDS(3, reg_covar=1e-3)
    expected = {"n_components": 3, "max_components": 15, "reg_covar": 1e-3, "n_init": 1, "random_state": 0,
                "max_speed": None}
    assert m.get_params() == expected
    assert m.get_params(deep=False) == expected
    assert repr(m) == ("GMRDS(n_components=3, max_components=15, reg_covar=0.001, n_init=1, random_state=0, "
                       "max_speed=None)")


def test_set_params():
    m = StableDS()
    assert m.set_params(eps=0.1, n_components="bic") is m
    assert (m.eps, m.n_components) == (0.1, "bic")
    with pytest.raises(ValueError, match="invalid parameter 'learning_rate'"):
        m.set_params(learning_rate=0.1)


@pytest.mark.parametrize("make", [
    lambda: GMRDS(4, reg_covar=1e-3, random_state=7),
    lambda: StableDS(2, objective="likelihood", eps=0.05, convergence={"dt": 0.01, "n_steps": 10}),
    lambda: hand_model([0.5, 0.5], [[-1.0, 2.0], [1.0, 2.0]], [np.eye(2)] * 2, [A1, A2], [B1, B2],
                       random_state=3),
    lambda: StableDS.from_arrays([1.0], [[0.0, 0.0]], [np.eye(2)], [-np.eye(2)], [1.0, 1.0], eps=0.5),
], ids=["GMRDS", "StableDS", "fitted-GMRDS", "fitted-StableDS"])
def test_sklearn_clone_gives_an_unfitted_copy_with_equal_params(make):
    model = make()
    c = clone(model)
    assert type(c) is type(model) and c is not model
    assert c.get_params() == model.get_params()
    assert not (set(vars(c)) & (FITTED | {"eps_", "fit_info_"}))
    with pytest.raises(RuntimeError, match="not fitted"):
        c.check_stability()


# --------------------------------------------------------------------------
# GMRDS fitted by EM
# --------------------------------------------------------------------------


def test_single_component_fit_gives_regression_line():
    rng = np.random.default_rng(3)
    n, d = 300, 2
    A_true = np.array([[-1.0, 0.8], [-0.4, -2.0]])
    b_true = np.array([0.5, -0.3])
    X = rng.normal(size=(n, d)) * [2.0, 1.0] + [1.0, -1.0]
    Xdot = X @ A_true.T + b_true + 0.05 * rng.normal(size=(n, d))
    m = GMRDS(n_components=1, random_state=0).fit(X, Xdot)
    # expected: the regularised sample covariance of [x; xdot] (EM with K=1 is exact)
    Z = np.hstack([X, Xdot])
    scale = np.sqrt(np.mean(np.sum((X - m.attractor_) ** 2, axis=1)))
    S = np.cov(Z.T, bias=True) + m.reg_covar * scale**2 * np.eye(2 * d)
    mu = Z.mean(axis=0)
    A = S[d:, :d] @ np.linalg.inv(S[:d, :d])
    b = mu[d:] - A @ mu[:d]
    np.testing.assert_allclose(m.means_[0], mu, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(m.covariances_[0], S, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(m.A_[0], A, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(m.b_[0], b, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(m.velocity_covariances_[0], S[d:, d:] - A @ S[:d, d:], rtol=1e-9, atol=1e-12)
    Xq = rng.normal(size=(40, d)) * 50
    np.testing.assert_allclose(m.predict(Xq), Xq @ A.T + b, rtol=1e-9, atol=1e-8)
    # and the regression recovers the true system (noise and a tiny regulariser)
    np.testing.assert_allclose(m.A_[0], A_true, atol=0.02)
    np.testing.assert_allclose(m.b_[0], b_true, atol=0.02)


def test_single_component_fit_noise_free_recovers_system_exactly():
    rng = np.random.default_rng(4)
    A_true = np.array([[-1.0, 0.8, 0.0], [-0.4, -2.0, 0.3], [0.1, 0.0, -0.5]])
    b_true = np.array([0.5, -0.3, 2.0])
    X = rng.normal(size=(200, 3))
    m = GMRDS(n_components=1, reg_covar=1e-14, random_state=0).fit(X, X @ A_true.T + b_true)
    np.testing.assert_allclose(m.A_[0], A_true, atol=1e-9)
    np.testing.assert_allclose(m.b_[0], b_true, atol=1e-9)


def test_gmrds_joint_gmm_is_em_in_scaled_coordinates(gmr_lasa, lasa_demos):
    # section 2.1: EM on [(x - x_g)/s; xdot/s], mapped back with [x_g; 0] + s mu, s^2 S
    m = gmr_lasa
    X, Xdot = lasa_demos.stacked()
    xg = lasa_demos.goal
    s = np.sqrt(np.mean(np.sum((X - xg) ** 2, axis=1)))
    assert rms_radius(X, xg) == pytest.approx(s, rel=1e-14)
    em = GMM(n_components=m.n_components, reg_covar=m.reg_covar, n_init=m.n_init,
             random_state=m.random_state).fit(np.hstack([(X - xg) / s, Xdot / s]))
    means = np.concatenate([xg, np.zeros(2)]) + s * em.means_
    covs = s**2 * em.covariances_
    np.testing.assert_array_equal(m.attractor_, xg)
    np.testing.assert_allclose(m.priors_, em.priors_, rtol=1e-12)
    np.testing.assert_allclose(m.means_, means, rtol=1e-9, atol=1e-9 * np.abs(means).max())
    np.testing.assert_allclose(m.covariances_, covs, rtol=1e-8, atol=1e-9 * np.abs(covs).max())
    assert m.log_likelihood_ == pytest.approx(em.log_likelihood_, rel=1e-12)
    for k in range(m.n_components_):
        A = covs[k, 2:, :2] @ np.linalg.inv(covs[k, :2, :2])
        np.testing.assert_allclose(m.A_[k], A, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(m.b_[k], means[k, 2:] - A @ means[k, :2], rtol=1e-8, atol=1e-7)


def test_gmrds_predict_matches_numpy_gmr(gmr_lasa, lasa_demos):
    m = gmr_lasa
    X, _ = lasa_demos.stacked()
    rng = np.random.default_rng(7)
    Xq = np.concatenate([X, X[:50] + rng.normal(size=(50, 2)) * 20])
    w_ref, f_ref = numpy_gmr(Xq, m.priors_, m.means_, m.covariances_)
    np.testing.assert_allclose(m.weights(Xq), w_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(m.predict(Xq), f_ref, rtol=1e-8, atol=1e-8 * np.abs(f_ref).max())


def test_gmrds_fits_demonstrations_velocity(gmr_lasa, lasa_demos):
    X, Xdot = lasa_demos.stacked()
    speed = np.mean(np.linalg.norm(Xdot, axis=1))
    assert rmse(gmr_lasa.predict(X), Xdot) < 0.25 * speed


def test_gmrds_baseline_violates_condition_41(gmr_lasa):
    # what the Sine baseline does, judged here: b_k != -A_k x_g by far (and the report agrees)
    A, b, xg = gmr_lasa.A_, gmr_lasa.b_, gmr_lasa.attractor_
    lam = np.max(np.linalg.eigvalsh(A + np.swapaxes(A, 1, 2)))
    residual = np.max(np.linalg.norm(b + np.einsum("kij,j->ki", A, xg), axis=1))
    assert residual > 1.0
    rep = gmr_lasa.check_stability()
    assert rep.stable is False
    assert rep.max_sym_eig == pytest.approx(lam, abs=1e-12 * (1 + np.abs(A).max()))
    assert rep.max_bias_residual == pytest.approx(residual, rel=1e-12)
    assert rep.eps == 0.0  # GMRDS reports without a margin by default


def test_mixture_classes_register_for_loading():
    classes = model_classes()
    assert classes["GMRDS"] is GMRDS and classes["StableDS"] is StableDS
    assert mixture.MixtureDS not in classes.values()  # the base class itself is not a file type
