"""dspolicy.learn.stable: the constrained fit (44) and its guarantee (41); docs/method.md, sections 2.3-2.5.

Stability is judged here, with ``eigvalsh(A + A^T)`` and ``b + A x_g``, never by
``check_stability``.  The fits come from the session fixtures of
``tests/conftest.py``; the one not marked slow is ``stable_synth3`` (d = 3,
``"mse"``), whose data shapes the other quick fits reuse, so JAX compiles once.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.special import softmax
from scipy.stats import multivariate_normal

from dspolicy import StableDS
from dspolicy._jax import jax
from dspolicy.data import Demonstrations
from dspolicy.evaluate.metrics import rmse
from dspolicy.learn.fitdata import rms_radius
from dspolicy.learn.stable import CHOL_FLOOR, unpack

# --------------------------------------------------------------------------
# the oracle
# --------------------------------------------------------------------------


def max_sym_eig(A):
    A = np.asarray(A, float)
    return float(np.max(np.linalg.eigvalsh(A + np.swapaxes(A, -1, -2))))


def assert_condition_41(model, eps):
    """(41) with margin ``eps``, computed here; the model's own report must agree."""
    A, b, xg = model.A_, model.b_, model.attractor_
    scale = 1.0 + np.abs(A).max()
    lam = max_sym_eig(A)
    residual = np.max(np.linalg.norm(b + np.einsum("kij,j->ki", A, xg), axis=1))
    assert lam <= -eps + 1e-10 * scale
    assert residual <= 1e-12 * scale * (1 + np.abs(xg).max())
    rep = model.check_stability()
    assert rep.eps == eps
    assert rep.max_sym_eig == pytest.approx(lam, abs=1e-12 * scale)
    assert rep.max_bias_residual == pytest.approx(residual, abs=1e-14 * scale * (1 + np.abs(xg).max()))
    assert rep.stable


def reference_field(model, X):
    """Weights and field from the model's arrays, with scipy densities (an independent GMR)."""
    logp = np.stack([np.log(model.priors_[k]) + multivariate_normal(model.means_x_[k],
                                                                    model.covariances_x_[k]).logpdf(X)
                     for k in range(model.n_components_)], axis=1).reshape(len(X), -1)
    w = softmax(logp, axis=1)
    return w, np.einsum("nk,kij,nj->ni", w, model.A_, X) + w @ model.b_


def lam_diag(lams, other=-3.0):
    """Diagonal (K, 2, 2) matrices with ``lambda_max(A + A^T) = lams[k]`` exactly."""
    return np.array([np.diag([0.5 * lam, other]) for lam in lams])


# jitted once per shape: eager JAX would compile every operation separately
_unpack = jax.jit(unpack, static_argnames=("d",))

floats50 = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@st.composite
def chart_trees(draw, K=None, d=None, p_range=50.0):
    """Random chart parameter trees; ``p_range`` bounds the entries of ``P``; K, d drawn unless given."""
    K = draw(st.integers(1, 4)) if K is None else K
    d = draw(st.integers(1, 3)) if d is None else d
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
# from_chart: stable by construction
# --------------------------------------------------------------------------


def _check_from_chart(tree):
    params, attractor, scale, eps = tree
    model = StableDS.from_chart(params, attractor, scale, eps)
    assert np.all(np.isfinite(model.A_))
    assert_condition_41(model, eps)
    np.testing.assert_allclose(model.priors_, softmax(params["logits"]), rtol=1e-12, atol=1e-300)
    size = 1.0 + np.abs(attractor).max() + scale * np.abs(params["mu"]).max()
    np.testing.assert_allclose(model.means_x_, attractor + scale * params["mu"], rtol=0, atol=1e-14 * size)
    np.testing.assert_array_equal(model.attractor_, attractor)
    return model


@settings(max_examples=20, deadline=None)
@given(chart_trees(K=2, d=2))
def test_from_chart_is_stable_for_any_finite_parameters(tree):
    # from_chart promises "any finite params gives a model satisfying (41)"; one shape (one compile)
    _check_from_chart(tree)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(chart_trees())
def test_from_chart_is_stable_for_any_shape(tree):
    _check_from_chart(tree)


@settings(max_examples=20, deadline=None)
@given(chart_trees(K=2, d=2, p_range=5.0))
def test_from_chart_with_moderate_precision_parameters_can_be_evaluated(tree):
    # where the position covariances stay well conditioned, the model has Cholesky factors
    model = _check_from_chart(tree)
    assert np.all(np.isfinite(model.covariances_x_))
    np.linalg.cholesky(model.covariances_x_)


def _check_unpack(tree):
    params, _, _, eps = tree
    _, _, prec, A, prec_Q = _unpack(params, params["mu"].shape[1], eps, 0.05)
    assert prec_Q is None
    A = np.asarray(A)
    assert max_sym_eig(A) <= -eps + 1e-10 * (1 + np.abs(A).max())
    # precision factors: lower triangular, the conditional standard deviations 1 / P_ii in
    # (min_std, min_std + e^5] (section 2.4; the lower end is reached in float64 when exp(raw) underflows)
    prec = np.asarray(prec)
    np.testing.assert_array_equal(np.triu(prec, 1), 0)
    std = 1.0 / np.diagonal(prec, axis1=1, axis2=2)
    assert np.all(std >= 0.05 * (1 - 1e-15)) and np.all(std <= (0.05 + np.exp(5.0)) * (1 + 1e-15))


@settings(max_examples=30, deadline=None)
@given(chart_trees(K=2, d=2))
def test_unpack_A_has_margin(tree):
    _check_unpack(tree)


@pytest.mark.slow
@settings(max_examples=40, deadline=None)
@given(chart_trees())
def test_unpack_A_has_margin_for_any_shape(tree):
    _check_unpack(tree)


@settings(max_examples=25, deadline=None)
@given(chart_trees(p_range=5.0), st.integers(0, 2**31 - 1))
def test_unpack_in_numpy_gives_the_traced_unpack(tree, seed):
    """The fitted model's arrays come from ``unpack(..., xp=np)``, the objective's from the traced one:
    the same model to round-off, with a learned Lyapunov factor and velocity noise factors too."""
    params, _, _, eps = tree
    K, d = params["mu"].shape
    rng = np.random.default_rng(seed)
    params = {**params, "U": rng.normal(size=d * (d + 1) // 2), "R": rng.normal(size=(K, d * (d + 1) // 2))}
    ours = unpack({k: np.asarray(v, float) for k, v in params.items()}, d, eps, 0.05, np)
    traced = _unpack(params, d, eps, 0.05)
    assert all(isinstance(a, np.ndarray) for a in ours)
    for name, a, b in zip(("log_priors", "mu", "prec_S", "A", "prec_Q"), ours, traced):
        b = np.asarray(b)
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12 * (1 + np.abs(b).max()), err_msg=name)


# --------------------------------------------------------------------------
# from_arrays and with_arrays refuse what breaks (41)
# --------------------------------------------------------------------------


def _arrays(A, xg=(1.0, -2.0)):
    K = len(A)
    return (np.full(K, 1.0 / K), np.arange(2.0 * K).reshape(K, 2), [np.eye(2)] * K, A, np.asarray(xg))


def test_from_arrays_derives_b_and_keeps_the_margin():
    A = lam_diag([-0.2, -0.1])
    m = StableDS.from_arrays(*_arrays(A), eps=0.1)  # on the boundary lambda_max = -eps: accepted
    np.testing.assert_allclose(m.b_, -np.einsum("kij,j->ki", A, [1.0, -2.0]), rtol=1e-15)
    assert m.eps_ == 0.1
    assert_condition_41(m, 0.1)


@pytest.mark.parametrize("case", ["unstable", "margin-lost", "bias-untied"])
def test_from_arrays_refuses_arrays_that_violate_41(case):
    eps = 0.1
    A = {"unstable": lam_diag([-0.2, 0.3]), "margin-lost": lam_diag([-0.2, -0.05])}.get(case, lam_diag([-0.2, -0.3]))
    kwargs = {}
    if case == "bias-untied":
        kwargs["b"] = -np.einsum("kij,j->ki", A, [1.0, -2.0]) + [[0.0, 0.0], [1e-3, 0.0]]
    # the oracle agrees that each case breaks (41)
    lam = max_sym_eig(A)
    assert lam > -eps or case == "bias-untied"
    with pytest.raises(ValueError, match="stability condition"):
        StableDS.from_arrays(*_arrays(A), eps=eps, **kwargs)


def test_with_arrays_refuses_an_unstable_A_and_rederives_b():
    m = StableDS.from_arrays(*_arrays(lam_diag([-0.2, -0.4])), eps=0.1)
    with pytest.raises(ValueError, match="stability condition"):
        m.with_arrays(A=lam_diag([-0.2, 0.4]))
    goal = np.array([3.0, 3.0])
    moved = m.with_arrays(attractor=goal)  # b_k follows the attractor
    assert_condition_41(moved, 0.1)
    np.testing.assert_allclose(moved.predict(goal), 0.0, atol=1e-14)


def test_check_stability_uses_the_model_margin_unless_given():
    m = StableDS.from_arrays(*_arrays(lam_diag([-0.2, -0.4])), eps=0.1)
    assert m.check_stability().eps == 0.1
    rep = m.check_stability(eps=0.5)  # -0.2 > -0.5: not with that margin
    assert (rep.eps, rep.stable) == (0.5, False)


# --------------------------------------------------------------------------
# fitted models satisfy (41)
# --------------------------------------------------------------------------


def _fit_cases():
    cases = []
    for d in (1, 2, 3):
        for objective in ("mse", "likelihood"):
            for K in (3, "bic"):
                quick = (d, objective, K) == (3, "mse", 3)  # stable_synth3
                cases.append(pytest.param(d, objective, K, marks=() if quick else pytest.mark.slow,
                                          id=f"d{d}-{objective}-K{K}"))
    return cases


@pytest.mark.parametrize("d, objective, n_components", _fit_cases())
def test_fitted_models_satisfy_condition_41(small_stable_fit, d, objective, n_components):
    model = small_stable_fit(d, objective, n_components)
    assert model.A_.shape[1:] == (d, d)
    assert model.fit_info_["K"] == model.n_components_
    if n_components == "bic":
        assert 1 <= model.n_components_ <= model.max_components
    else:
        assert model.n_components_ == n_components
    assert model.eps_ == model.eps
    assert_condition_41(model, model.eps)
    assert np.isfinite(model.objective_value_)
    # the joint covariances are symmetric positive definite (their Schur complements are Q_k)
    S = model.covariances_
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), rtol=1e-10, atol=1e-12 * np.abs(S).max())
    assert np.all(np.linalg.eigvalsh(S) > 0)


@pytest.mark.slow
def test_lasa_fit_satisfies_condition_41(stable_lasa):
    assert stable_lasa.eps == 1e-3  # the default margin
    assert_condition_41(stable_lasa, 1e-3)


@pytest.mark.slow
def test_rmse_objective_fit_satisfies_condition_41(small_stable_fit):
    model = small_stable_fit(2, "rmse", 3)
    assert_condition_41(model, model.eps)


def test_fit_ends_by_checking_condition_41(monkeypatch, synth3_demos, stable_synth3):
    # if the arrays that the chart produced broke (41), fit must say so instead of returning them
    original = StableDS._set_from_params

    def corrupt(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self._set_fitted(self.priors_, self.means_x_, self.covariances_x_, -self.A_, self.attractor_)

    monkeypatch.setattr(StableDS, "_set_from_params", corrupt)
    est = StableDS(3, eps=stable_synth3.eps, n_restarts=1, max_iter=2, random_state=0)
    with pytest.raises(ValueError, match="stability condition"):
        est.fit(synth3_demos)


# --------------------------------------------------------------------------
# what the fit returns (section 2.5)
# --------------------------------------------------------------------------


def test_fit_information(stable_synth3, synth3_demos):
    m = stable_synth3
    X, _ = synth3_demos.stacked()
    info = m.fit_info_
    assert info["K"] == m.n_components_ == 3
    assert info["eps"] == [m.eps]  # no convergence check: the margin is never raised
    assert len(info["restarts"]) == m.n_restarts == 1
    assert m.objective_value_ == min(info["restarts"])
    assert 1 <= info["n_iter"] <= m.max_iter
    assert info["scale"] == pytest.approx(rms_radius(X, synth3_demos.goal), rel=1e-14)


def test_mse_fit_velocity_covariance_is_the_weighted_residual_covariance(stable_synth3, synth3_demos):
    # "mse" does not estimate Q_k: the plug-in is the w-weighted residual covariance + (1e-3)^2 I, scaled units
    m = stable_synth3
    X, Xdot = synth3_demos.stacked()
    s = m.fit_info_["scale"]
    z, zdot = (X - m.attractor_) / s, Xdot / s
    w, _ = reference_field(m, X)
    resid = zdot[:, None, :] - np.einsum("kij,nj->nki", m.A_, z)
    Q = np.einsum("nk,nki,nkj->kij", w, resid, resid) / w.sum(0)[:, None, None] + CHOL_FLOOR**2 * np.eye(3)
    np.testing.assert_allclose(m.velocity_covariances_, s**2 * Q, rtol=1e-6, atol=1e-12 * s**2)


def test_fit_api_with_arrays(synth3_demos, stable_synth3):
    X = np.array(synth3_demos.positions)
    Xdot = np.array(synth3_demos.velocities)
    est = StableDS(3, eps=stable_synth3.eps, n_restarts=1, max_iter=10, random_state=0)
    params_before = est.get_params()
    assert not any(k.endswith("_") for k in vars(est))
    assert est.fit(X, Xdot) is est
    assert est.get_params() == params_before
    new = set(vars(est)) - set(params_before)
    assert new == {"priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_", "velocity_covariances_", "speed_A_",
                   "lyapunov_matrix_", "eps_", "objective_value_", "fit_info_", "seed_"}
    # attractor: mean of the demos' end points (not the Demonstrations goal, which is 0)
    np.testing.assert_allclose(est.attractor_, X[:, -1].mean(axis=0), rtol=1e-14, atol=1e-15)
    assert_condition_41(est, est.eps)
    # predict and weights against an independent GMR of the fitted arrays
    w_ref, f_ref = reference_field(est, X[0, :7])
    np.testing.assert_allclose(est.weights(X[0, :7]), w_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.predict(X[0, :7]), f_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.predict(X[0, 0]), f_ref[:1], rtol=1e-9, atol=1e-12)  # one point, 1-D
    np.testing.assert_allclose(est.predict(est.attractor_), 0.0, atol=1e-12)


def test_fit_with_explicit_attractor(synth3_demos, stable_synth3):
    X = np.array(synth3_demos.positions)
    Xdot = np.array(synth3_demos.velocities)
    goal = np.array([0.01, -0.02, 0.03])
    est = StableDS(3, eps=stable_synth3.eps, n_restarts=1, max_iter=10, random_state=0).fit(X, Xdot,
                                                                                           attractor=goal)
    np.testing.assert_array_equal(est.attractor_, goal)
    assert_condition_41(est, est.eps)
    np.testing.assert_allclose(est.predict(goal), 0.0, atol=1e-12)


def test_fit_demonstrations_uses_goal(stable_synth3, synth3_demos):
    assert isinstance(synth3_demos, Demonstrations)
    np.testing.assert_array_equal(stable_synth3.attractor_, synth3_demos.goal)
    X, Xdot = synth3_demos.stacked()
    # synthetic demos come from a stable system: the fit is good
    assert rmse(stable_synth3.predict(X), Xdot) < 0.2 * np.mean(np.linalg.norm(Xdot, axis=1))


def test_convergence_check_raises_the_margin(synth3_demos, stable_synth3):
    # a tolerance no reproduction can meet in 5 steps: the margin is raised x4, five times
    eps = stable_synth3.eps
    est = StableDS(3, eps=eps, n_restarts=1, max_iter=3, random_state=0,
                   convergence={"dt": 0.01, "n_steps": 5, "tol": 1e-9})
    est.fit(synth3_demos)
    tried = [eps * 4.0**i for i in range(6)]
    np.testing.assert_allclose(est.fit_info_["eps"], tried, rtol=1e-15)
    assert est.eps_ == pytest.approx(tried[-1], rel=1e-15)
    assert_condition_41(est, est.eps_)


#: measured (Sine, subsample 2, demos 0-3, K=5, max_iter=60, 2 restarts): rmse 2.60 mm/s
#: (2.72 before min_std existed; mean speed 15.9 mm/s; the unconstrained GMRDS gets 2.52);
#: bound = 1.5 x measured
LASA_RMSE_BOUND = 1.5 * 2.7


@pytest.mark.slow
def test_lasa_fit_accuracy(stable_lasa, lasa_demos):
    X, Xdot = lasa_demos.stacked()
    err = rmse(stable_lasa.predict(X), Xdot)
    assert err < LASA_RMSE_BOUND, err
    assert stable_lasa.fit_info_["K"] == 5
    assert len(stable_lasa.fit_info_["restarts"]) == 2
    assert stable_lasa.objective_value_ == min(stable_lasa.fit_info_["restarts"])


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


def _random_starts(model, demos, seed, max_factor):
    """Radii log-uniform in [0.01, max_factor] x the data's extent, the largest exactly max_factor x extent."""
    d = model.n_dims_
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(N_STARTS, d))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = np.exp(rng.uniform(np.log(0.01), np.log(max_factor), size=N_STARTS))
    r[0] = max_factor
    return model.attractor_ + u * (r * _extent(model, demos))[:, None]


def _check_converging(model, trajs):
    xg = model.attractor_
    assert np.all(np.isfinite(trajs))
    dist = np.linalg.norm(trajs - xg, axis=2)
    # V = |x - x_g|^2 / 2 never increases: 1e-9 relative slack, plus round-off at x ~ x_g
    floor = 1e-12 * (1.0 + np.abs(xg).max())
    inc = dist[:, 1:] - dist[:, :-1] * (1 + 1e-9) - floor
    assert np.all(inc <= 0), f"max increase {np.max(dist[:, 1:] - dist[:, :-1])}"
    assert np.all(dist[:, -1] <= dist[:, 0] / SHRINK)


def test_simulation_from_far_starts_converges(stable_synth3, synth3_demos):
    x0 = _random_starts(stable_synth3, synth3_demos, seed=0, max_factor=100.0)
    trajs = stable_synth3.simulate(x0, dt=_rk4_dt(stable_synth3), n_steps=N_STEPS, method="rk4")
    assert trajs.shape == (N_STARTS, N_STEPS + 1, 3)
    _check_converging(stable_synth3, trajs)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["synth3", "lasa"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), max_factor=st.floats(1.0, 100.0))
def test_simulation_from_random_starts_converges(request, which, seed, max_factor):
    model = request.getfixturevalue("stable_synth3" if which == "synth3" else "stable_lasa")
    demos = request.getfixturevalue("synth3_demos" if which == "synth3" else "lasa_demos")
    trajs = model.simulate(_random_starts(model, demos, seed, max_factor), dt=_rk4_dt(model), n_steps=N_STEPS,
                           method="rk4")
    _check_converging(model, trajs)


@pytest.mark.slow
def test_reproductions_from_demo_starts_reach_goal(stable_lasa, lasa_demos):
    x0 = lasa_demos.positions[:, 0]
    # the LASA protocol: forward Euler at the demos' time step, 3x the demos' duration
    trajs = stable_lasa.simulate(x0, dt=lasa_demos.dt, n_steps=3 * lasa_demos.n_steps)
    end = np.linalg.norm(trajs[:, -1] - stable_lasa.attractor_, axis=1)
    assert np.all(end < 1.0), end


# --------------------------------------------------------------------------
# bad settings
# --------------------------------------------------------------------------


def _good(n_demos=2, n=20, d=2):
    rng = np.random.default_rng(0)
    X = np.cumsum(rng.normal(size=(n_demos, n, d)), axis=1)
    return X, np.gradient(X, axis=1)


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
