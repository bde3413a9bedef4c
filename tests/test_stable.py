"""Tests of dspolicy.stable: the stable chart, StableDS fits, and their stability (41)."""

import functools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dspolicy import GMRDS, StableDS
from dspolicy._jax import jax, jnp
from dspolicy.data import Demonstrations
from dspolicy.exceptions import DataError
from dspolicy.evaluate.metrics import rmse
from dspolicy.learn.stability import A_from_chart, chart_from_A
from dspolicy.learn.stability import project as project_stable
from dspolicy.learn.stable import unpack

from conftest import SMALL_EPS, SMALL_K

# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def max_sym_eig(A):
    A = np.asarray(A, float)
    return float(np.max(np.linalg.eigvalsh(A + np.swapaxes(A, -1, -2))))


def assert_condition_41(model, eps):
    """(41) with margin, checked independently of check_stability."""
    A, b, xg = model.A_, model.b_, model.attractor_
    scale = 1.0 + np.abs(A).max()
    assert max_sym_eig(A) <= -eps + 1e-10 * scale
    np.testing.assert_allclose(b, -np.einsum("kij,j->ki", A, xg), rtol=0,
                               atol=1e-12 * scale * (1 + np.abs(xg).max()))
    rep = model.check_stability()
    assert rep.stable
    assert rep.eps == eps
    assert rep.max_sym_eig <= -eps + 1e-10 * scale
    assert rep.max_bias_residual <= 1e-12 * scale * (1 + np.abs(xg).max())


# jitted once per shape: eager JAX would compile every operation separately
_unpack = jax.jit(unpack, static_argnames=("d",))
_A_from_chart = jax.jit(functools.partial(A_from_chart, xp=jnp))

floats50 = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def chart_trees(draw, p_range=50.0):
    """Random chart parameter trees; ``p_range`` bounds the entries of ``P``."""
    K = draw(st.integers(1, 4))
    d = draw(st.integers(1, 3))
    m, m1 = d * (d + 1) // 2, d * (d - 1) // 2
    params = {
        "logits": draw(hnp.arrays(np.float64, (K,), elements=floats50)),
        "mu": draw(hnp.arrays(np.float64, (K, d), elements=floats50)),
        "P": draw(hnp.arrays(np.float64, (K, m), elements=st.floats(-p_range, p_range))),
        "L": draw(hnp.arrays(np.float64, (K, m), elements=floats50)),
        "N": draw(hnp.arrays(np.float64, (K, m1), elements=floats50)),
    }
    attractor = draw(hnp.arrays(np.float64, (d,), elements=floats50))
    scale = draw(st.floats(1e-2, 1e2))
    eps = draw(st.floats(1e-4, 1.0))
    return params, attractor, scale, eps


# --------------------------------------------------------------------------
# the chart: stable by construction
# --------------------------------------------------------------------------


def _check_from_chart(tree):
    params, attractor, scale, eps = tree
    model = StableDS.from_chart(params, attractor, scale, eps)
    K, d = params["mu"].shape
    assert model.A_.shape == (K, d, d)
    assert np.all(np.isfinite(model.A_))
    assert_condition_41(model, eps)
    np.testing.assert_allclose(model.priors_.sum(), 1.0, atol=1e-12)
    np.testing.assert_array_equal(model.attractor_, attractor)
    return model


@settings(max_examples=60, deadline=None)
@given(chart_trees())
def test_from_chart_is_stable_for_any_finite_parameters(tree):
    # from_chart promises "any finite params gives a model satisfying (41)"
    _check_from_chart(tree)


@settings(max_examples=30, deadline=None)
@given(chart_trees(p_range=5.0))
def test_from_chart_is_stable_with_moderate_precision_parameters(tree):
    # the same property where the position covariances stay well conditioned
    model = _check_from_chart(tree)
    # and the model can be evaluated: predict() takes the Cholesky factors of these
    assert np.all(np.isfinite(model.covariances_x_))
    np.linalg.cholesky(model.covariances_x_)


@settings(max_examples=30, deadline=None)
@given(chart_trees())
def test_unpack_A_has_margin(tree):
    params, _, _, eps = tree
    d = params["mu"].shape[1]
    _, _, prec, A, prec_Q = _unpack(params, d, eps, 0.05)
    assert prec_Q is None
    A = np.asarray(A)
    assert max_sym_eig(A) <= -eps + 1e-10 * (1 + np.abs(A).max())
    # precision factors: lower triangular with a positive diagonal
    prec = np.asarray(prec)
    np.testing.assert_array_equal(np.triu(prec, 1), 0)
    assert np.all(np.diagonal(prec, axis1=1, axis2=2) > 0)


def test_A_from_chart_closed_form():
    # d = 2: L = [[1, 0], [2, 3]], N = [[0, 4], [0, 0]]
    A = np.asarray(A_from_chart(np.array([[1.0, 2.0, 3.0]]), np.array([[4.0]]), 0.5))
    LLt = np.array([[1.0, 2.0], [2.0, 13.0]])
    expected = -(LLt + 0.25 * np.eye(2)) + np.array([[0.0, 4.0], [-4.0, 0.0]])
    np.testing.assert_allclose(A[0], expected, rtol=1e-15)
    np.testing.assert_allclose(A[0] + A[0].T, -2 * LLt - 0.5 * np.eye(2), rtol=1e-15)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_chart_round_trip_on_stable_matrices(d):
    rng = np.random.default_rng(d)
    K, eps = 4, 0.1
    m, m1 = d * (d + 1) // 2, d * (d - 1) // 2
    L = rng.normal(size=(K, m))
    diag = [i * (i + 1) // 2 + i for i in range(d)]  # packed positions of L_ii
    L[:, diag] = np.abs(L[:, diag]) + 0.3  # positive diagonal, away from 0
    N = rng.normal(size=(K, m1)) * 3
    A = np.asarray(_A_from_chart(L, N, eps))
    L2, N2 = chart_from_A(A, eps)
    np.testing.assert_allclose(L2, L, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(N2, N, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(_A_from_chart(L2, N2, eps)), A, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_chart_from_A_then_A_from_chart_is_identity_on_stable(d):
    # any matrix whose symmetric part is <= -(eps/2 + margin) I, skew part arbitrary
    rng = np.random.default_rng(10 + d)
    eps = 0.02
    M = rng.normal(size=(5, d, d))
    S = -(M @ np.swapaxes(M, 1, 2) + (0.5 * eps + 0.1) * np.eye(d))
    W = rng.normal(size=(5, d, d)) * 5
    A = S + (W - np.swapaxes(W, 1, 2))
    L, N = chart_from_A(A, eps)
    np.testing.assert_allclose(np.asarray(_A_from_chart(L, N, eps)), A, rtol=1e-11, atol=1e-11)


@settings(max_examples=25, deadline=None)
@given(d=st.integers(1, 4), seed=st.integers(0, 2**32 - 1), eps=st.floats(1e-4, 1.0),
       size=st.floats(1e-3, 1e3))
def test_project_stable_satisfies_margin(d, seed, eps, size):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, d, d)) * size
    slack = 1e-9
    P = project_stable(A, eps, slack)
    tol = 1e-12 * (1 + np.abs(A).max())
    assert max_sym_eig(P) <= -(eps + 2 * slack) + tol
    # the skew-symmetric part is kept
    np.testing.assert_allclose(P - np.swapaxes(P, 1, 2), A - np.swapaxes(A, 1, 2), rtol=0, atol=tol)
    # idempotent
    np.testing.assert_allclose(project_stable(P, eps, slack), P, rtol=0, atol=10 * tol)
    # and the chart of the projection reproduces it
    L, N = chart_from_A(A, eps, slack)
    np.testing.assert_allclose(np.asarray(_A_from_chart(L, N, eps)), P, rtol=0, atol=1e-9 * (1 + np.abs(A).max()))


def test_project_stable_leaves_stable_matrices_unchanged():
    rng = np.random.default_rng(0)
    eps = 0.05
    M = rng.normal(size=(6, 3, 3))
    S = -(M @ np.swapaxes(M, 1, 2) + (0.5 * eps + 1e-3) * np.eye(3))
    W = rng.normal(size=(6, 3, 3))
    A = S + W - np.swapaxes(W, 1, 2)
    np.testing.assert_allclose(project_stable(A, eps), A, rtol=0, atol=1e-13)


def test_project_stable_is_nearest_in_frobenius():
    rng = np.random.default_rng(1)
    eps, slack = 0.1, 1e-9
    A = rng.normal(size=(1, 3, 3)) * 2
    P = project_stable(A, eps, slack)
    best = np.linalg.norm(P - A)
    for _ in range(300):
        B = project_stable(P + rng.normal(size=P.shape) * 0.3, eps, slack)  # random feasible
        assert max_sym_eig(B) <= -eps
        assert np.linalg.norm(B - A) >= best - 1e-12


# --------------------------------------------------------------------------
# fitted models satisfy (41)
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d", [pytest.param(1, marks=pytest.mark.slow),
                               pytest.param(2, marks=pytest.mark.slow), 3])
@pytest.mark.parametrize("objective", ["mse", "likelihood"])
@pytest.mark.parametrize("n_components", [SMALL_K, "bic"])
def test_fitted_models_satisfy_condition_41(small_stable_fit, d, objective, n_components):
    model = small_stable_fit(d, objective, n_components)
    assert model.A_.shape[1:] == (d, d)
    assert model.fit_info_["K"] == model.n_components_
    if n_components == "bic":
        assert 1 <= model.n_components_ <= SMALL_K
    else:
        assert model.n_components_ == n_components
    assert_condition_41(model, SMALL_EPS)
    assert np.isfinite(model.objective_value_)
    # the joint covariances are symmetric positive definite
    S = model.covariances_
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), rtol=1e-10, atol=1e-12 * np.abs(S).max())
    assert np.all(np.linalg.eigvalsh(S) > 0)


def test_lasa_fit_satisfies_condition_41(stable_lasa):
    assert_condition_41(stable_lasa, stable_lasa.eps)
    assert stable_lasa.eps == 1e-3


def test_rmse_objective_fit_satisfies_condition_41(small_stable_fit):
    model = small_stable_fit(2, "rmse", SMALL_K)
    assert_condition_41(model, SMALL_EPS)


# --------------------------------------------------------------------------
# simulations converge
# --------------------------------------------------------------------------

N_STARTS = 16
N_STEPS = 2000
#: observed (25 seeds x 16 starts, up to 100x the data's extent): |x - x_g|
#: strictly decreases; after 100 steps it has shrunk by a factor >= 400 (Sine)
#: and >= 1e9 (synthetic 3-D), after 500 steps by >= 1e47, and at N_STEPS it is
#: exactly 0.
SHRINK = 10.0


def _rk4_dt(model):
    return 0.5 / float(np.max(np.abs(np.linalg.eigvals(model.A_))))


def _extent(model, demos):
    X, _ = demos.stacked()
    return float(np.max(np.linalg.norm(X - model.attractor_, axis=1)))


def _check_converging(model, trajs):
    xg = model.attractor_
    assert np.all(np.isfinite(trajs))
    dist = np.linalg.norm(trajs - xg, axis=2)
    # V = |x - x_g|^2 / 2 never increases: 1e-9 relative slack, plus round-off at x ~ x_g
    floor = 1e-12 * (1.0 + np.abs(xg).max())
    inc = dist[:, 1:] - dist[:, :-1] * (1 + 1e-9) - floor
    assert np.all(inc <= 0), f"max increase {np.max(dist[:, 1:] - dist[:, :-1])}"
    assert np.all(dist[:, -1] <= dist[:, 0] / SHRINK)
    return dist


@pytest.mark.parametrize("which", ["synth3", "lasa"])
@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), max_factor=st.floats(1.0, 100.0))
def test_simulation_from_random_starts_converges(request, which, seed, max_factor):
    if which == "synth3":
        model = request.getfixturevalue("stable_synth3")
        demos = request.getfixturevalue("synth3_demos")
    else:
        model = request.getfixturevalue("stable_lasa")
        demos = request.getfixturevalue("lasa_demos")
    d = model.n_dims_
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(N_STARTS, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # radii log-uniform in [0.01, max_factor] x extent, the largest exactly max_factor x extent
    r = np.exp(rng.uniform(np.log(0.01), np.log(max_factor), size=N_STARTS))
    r[0] = max_factor
    x0 = model.attractor_ + u * (r * _extent(model, demos))[:, None]
    trajs = model.simulate(x0, dt=_rk4_dt(model), n_steps=N_STEPS, method="rk4")
    assert trajs.shape == (N_STARTS, N_STEPS + 1, d)
    _check_converging(model, trajs)


def test_reproductions_from_demo_starts_reach_goal(stable_lasa, lasa_demos):
    x0 = lasa_demos.positions[:, 0]
    # the LASA protocol: forward Euler at the demos' time step, 3x the demos' duration
    trajs = stable_lasa.simulate(x0, dt=lasa_demos.dt, n_steps=3 * lasa_demos.n_steps)
    assert np.all(np.isfinite(trajs))
    end = np.linalg.norm(trajs[:, -1] - stable_lasa.attractor_, axis=1)
    assert np.all(end < 1.0), end


def test_gmrds_baseline_violates_condition_41(gmr_lasa):
    rep = gmr_lasa.check_stability()
    assert (not rep.stable) or rep.max_bias_residual > 0
    assert not rep.stable  # what the Sine baseline does: an unstable A_k and b_k != -A_k x_g
    assert rep.max_bias_residual > 1.0


# --------------------------------------------------------------------------
# the fit API
# --------------------------------------------------------------------------

SMALL_MAX_ITER_API = 10

LEARNED = {"priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_", "velocity_covariances_",
           "objective_value_", "fit_info_"}


def test_fit_api_with_arrays(synth3_demos):
    X = np.array(synth3_demos.positions)
    Xdot = np.array(synth3_demos.velocities)
    est = StableDS(SMALL_K, eps=SMALL_EPS, n_restarts=1, max_iter=SMALL_MAX_ITER_API, random_state=0)
    params_before = est.get_params()
    assert not any(k.endswith("_") for k in vars(est))
    assert est.fit(X, Xdot) is est
    assert est.get_params() == params_before
    new = set(vars(est)) - set(params_before)
    assert new, "fit set no attributes"
    assert all(k.endswith("_") for k in new), new
    assert LEARNED <= new
    # attractor: mean of the demos' end points (not the Demonstrations goal, which is 0)
    np.testing.assert_allclose(est.attractor_, X[:, -1].mean(axis=0), rtol=1e-14, atol=1e-15)
    assert_condition_41(est, SMALL_EPS)
    # predict shape
    assert est.predict(X[0, :7]).shape == (7, 3)
    assert est.predict(X[0, 0]).shape == (1, 3)
    assert est.weights(X[0, :7]).shape == (7, SMALL_K)
    assert est.predict(est.attractor_).shape == (1, 3)
    np.testing.assert_allclose(est.predict(est.attractor_), 0.0, atol=1e-12)



def test_fit_with_explicit_attractor(synth3_demos):
    X = np.array(synth3_demos.positions)
    Xdot = np.array(synth3_demos.velocities)
    goal = np.array([0.01, -0.02, 0.03])
    est = StableDS(SMALL_K, eps=SMALL_EPS, n_restarts=1, max_iter=SMALL_MAX_ITER_API,
                   random_state=0).fit(X, Xdot, attractor=goal)
    np.testing.assert_array_equal(est.attractor_, goal)
    assert_condition_41(est, SMALL_EPS)
    np.testing.assert_allclose(est.predict(goal), 0.0, atol=1e-12)


def test_fit_demonstrations_uses_goal(stable_synth3, synth3_demos):
    assert isinstance(synth3_demos, Demonstrations)
    np.testing.assert_array_equal(stable_synth3.attractor_, synth3_demos.goal)
    X, Xdot = synth3_demos.stacked()
    pred = stable_synth3.predict(X)
    assert pred.shape == X.shape
    # synthetic demos come from a stable system: the fit is good
    assert rmse(pred, Xdot) < 0.2 * np.mean(np.linalg.norm(Xdot, axis=1))


#: measured (Sine, subsample 2, demos 0-3, K=5, max_iter=60, 2 restarts): rmse 2.60 mm/s
#: (2.72 before min_std existed; mean speed 15.9 mm/s; the unconstrained GMRDS gets 2.52);
#: bound = 1.5 x measured
LASA_RMSE_BOUND = 1.5 * 2.7


def test_lasa_fit_accuracy(stable_lasa, lasa_demos):
    X, Xdot = lasa_demos.stacked()
    err = rmse(stable_lasa.predict(X), Xdot)
    assert err < LASA_RMSE_BOUND, err
    assert stable_lasa.fit_info_["K"] == 5
    assert len(stable_lasa.fit_info_["restarts"]) == 2
    assert stable_lasa.objective_value_ == min(stable_lasa.fit_info_["restarts"])


# --------------------------------------------------------------------------
# bad inputs
# --------------------------------------------------------------------------


def _good(n_demos=2, n=20, d=2):
    rng = np.random.default_rng(0)
    X = np.cumsum(rng.normal(size=(n_demos, n, d)), axis=1)
    return X, np.gradient(X, axis=1)


def _bad_inputs():
    X, V = _good()
    Xn = X.copy()
    Xn[1, 5, 0] = np.nan
    Vi = V.copy()
    Vi[0, 3, 1] = np.inf
    return [
        ("nan-in-X", (Xn, V), {}, "NaN"),
        ("inf-in-Xdot", (X, Vi), {}, "inf"),
        ("fewer-than-3", (X[0, :2], V[0, :2]), {}, "at least 3 samples"),
        ("fewer-than-3-demos", (X[:1, :2], V[:1, :2]), {}, "at least 3 samples"),
        ("shape-mismatch", (X, V[:, :-1]), {}, "different shapes"),
        ("zero-velocities", (X, np.zeros_like(V)), {}, "velocities are zero"),
        ("no-Xdot", (X,), {}, "Xdot is required"),
        ("bad-rank", (X[0, :, 0], V[0, :, 0]), {}, "shape"),
        ("attractor-dim", (X, V), {"attractor": np.zeros(3)}, "attractor"),
        ("attractor-nan", (X, V), {"attractor": np.array([np.nan, 0.0])}, "attractor"),
    ]


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
@pytest.mark.parametrize("case", _bad_inputs(), ids=lambda c: c[0])
def test_bad_data_raises_value_error(cls, case):
    _, args, kwargs, match = case
    with pytest.raises(ValueError, match=match) as info:
        cls(2).fit(*args, **kwargs)
    assert isinstance(info.value, DataError)


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
def test_more_components_than_samples_raises(cls):
    X, V = _good(n_demos=1, n=5)
    with pytest.raises(ValueError, match="more components"):
        cls(6).fit(X, V)


@pytest.mark.parametrize("cls", [StableDS, GMRDS])
def test_bad_n_components_raises(cls):
    X, V = _good()
    with pytest.raises(ValueError, match="n_components"):
        cls(0).fit(X, V)
    with pytest.raises(ValueError, match="n_components"):
        cls("aic").fit(X, V)


@pytest.mark.parametrize("objective", ["mle", "", "MSE "])
def test_bad_objective_raises(objective):
    X, V = _good()
    with pytest.raises(ValueError, match="objective"):
        StableDS(2, objective=objective).fit(X, V)


@pytest.mark.parametrize("eps", [0.0, -1e-3, float("nan"), float("inf")])
def test_bad_eps_raises(eps):
    X, V = _good()
    with pytest.raises(ValueError, match="eps"):
        StableDS(2, eps=eps).fit(X, V)


@pytest.mark.parametrize("kwargs, match", [
    ({"min_std": 0.0}, "min_std"),
    ({"min_std": -1.0}, "min_std"),
    ({"max_iter": 0}, "max_iter"),
    ({"convergence": {"dt": 0.01, "horizon": 3}}, "convergence"),
])
def test_bad_settings_raise(kwargs, match):
    X, V = _good()
    with pytest.raises(ValueError, match=match):
        StableDS(2, **kwargs).fit(X, V)
