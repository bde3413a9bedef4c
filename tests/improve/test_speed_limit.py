"""The speed limit ``f(x) min(1, v_max / |f(x)|)`` of a model's field (docs/method.md, section 2.8).

Oracles computed here: norms with ``np.linalg.norm``, the limit as a clip of
the norm written out (:func:`clip`), the unlimited fields as sums over
components with scipy's weights (``oracle_field`` of test_speed), the
Lyapunov derivative ``(x - x_g)^T f(x)`` and hand-written Euler loops.
"""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from improve_support import hand_model, random_stable_A, small_config
from test_speed import arrays_of, oracle_field, oracle_kept

from dspolicy import GMRDS, StableDS
from dspolicy._jax import jax, jnp
from dspolicy.exceptions import ModelFileError
from dspolicy.improve import DSPolicy, Rollouts
from dspolicy.improve.config import ConfigError, build_task
from dspolicy.improve.impedance import ImpedanceRollouts, stiffness_policy
from dspolicy.learn import field, load_model, scaled, with_goal

_limit_j = jax.jit(lambda v, m: field.limit_speed(v, m, jnp))

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
speeds = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)
vectors = arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 4)), elements=finite)


def clip(v, v_max):
    """The oracle: every row scaled to the norm ``min(|v|, v_max)``, direction kept."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > v_max, v * (v_max / n), v)


@given(vectors, speeds)
def test_limit_speed_caps_the_norm_and_keeps_the_direction(v, v_max):
    out = field.limit_speed(v, v_max)
    n, n_out = np.linalg.norm(v, axis=1), np.linalg.norm(out, axis=1)
    assert np.all(n_out <= v_max * (1 + 1e-12))
    np.testing.assert_allclose(n_out, np.minimum(n, v_max), rtol=1e-12, atol=1e-300)
    # the same direction: a non-negative multiple, with cosine 1 where v != 0
    dots = np.sum(out * v, axis=1)
    assert np.all(dots >= 0)
    moving = n > 0
    np.testing.assert_allclose(dots[moving], (n * n_out)[moving], rtol=1e-9)
    # the identity where the speed is within the limit, bit for bit
    inside = n <= v_max
    assert np.array_equal(out[inside], v[inside])
    np.testing.assert_allclose(out, clip(v, v_max), rtol=1e-12, atol=1e-300)


@given(vectors, vectors, speeds)
def test_limit_speed_is_non_expansive(u, v, v_max):
    """The projection onto the ball of radius v_max is 1-Lipschitz: the limited field is Lipschitz where f is."""
    if u.shape != v.shape:
        v = np.resize(v, u.shape)
    gap = np.linalg.norm(field.limit_speed(u, v_max) - field.limit_speed(v, v_max), axis=1)
    assert np.all(gap <= np.linalg.norm(u - v, axis=1) * (1 + 1e-9) + 1e-9 * v_max)


def test_limit_speed_rows_numpy_jax_and_none():
    v = np.array([[3.0, 4.0], [0.0, 0.0], [0.3, -0.4], [1e300, 1e300], [1e-300, 0.0]])
    out = field.limit_speed(v, 1.0)
    np.testing.assert_allclose(out, [[0.6, 0.8], [0.0, 0.0], [0.3, -0.4], [np.sqrt(0.5), np.sqrt(0.5)],
                                     [1e-300, 0.0]], rtol=1e-14)
    np.testing.assert_allclose(np.asarray(_limit_j(jnp.asarray(v), 1.0)), out, rtol=1e-14)
    assert field.limit_speed(v, None) is v


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "fast", True, [1.0]])
def test_bad_max_speed_is_refused_naming_the_field(bad):
    model = hand_model()
    with pytest.raises(ValueError, match="max_speed must be a positive number"):
        model.with_max_speed(bad)
    with pytest.raises(ValueError, match="max_speed"):
        model.set_params(max_speed=bad)
    with pytest.raises(ValueError, match="max_speed"):
        DSPolicy.from_model(model, max_speed=bad)
    # given to the constructor, it is refused by fit, before the work
    X = np.random.default_rng(0).normal(size=(2, 20, 2))
    for cls in (GMRDS, StableDS):
        with pytest.raises(ValueError, match="max_speed must be a positive number"):
            cls(2, max_speed=bad).fit(X, -X)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.floats(0.05, 2.0), st.booleans())
def test_limited_model_is_the_clipped_field_and_its_lyapunov_derivative_is_negative(seed, v_max, keep):
    """predict = the clip of the unlimited field (with or without the speed law, limited after it), and
    (x - x_g)^T f(x) < 0 off the goal, from the oracle's field."""
    model = hand_model(d=2, K=3, seed=seed % 7)
    rng = np.random.default_rng(seed)
    A = random_stable_A(rng, 3, 2, model.eps_, margin=0.2, scale=1.5)
    base = model.with_arrays(A=A, speed_A=model.A_) if keep else model.with_arrays(A=A)
    limited = base.with_max_speed(v_max)
    X = rng.uniform(-3.0, 3.0, (64, 2))
    f = oracle_kept(arrays_of(model), A, model.A_, X) if keep else oracle_field(arrays_of(model), A, X)
    np.testing.assert_allclose(limited.predict(X), clip(f, v_max), rtol=1e-8, atol=1e-12)
    e = X - model.attractor_
    vdot = np.sum(e * limited.predict(X), axis=1)
    assert np.all(vdot[np.linalg.norm(e, axis=1) > 1e-9] < 0)
    assert np.all(np.linalg.norm(limited.predict(X), axis=1) <= v_max * (1 + 1e-12))
    np.testing.assert_allclose(limited.predict(model.attractor_), np.zeros((1, 2)), atol=1e-14)  # the equilibrium


def test_simulate_is_euler_on_the_limited_field_and_reaches_the_goal():
    model = hand_model(d=2, K=3, seed=2).with_max_speed(0.3)
    x0 = np.array([[1.5, 1.2], [-1.0, 2.0]])
    dt, n = 0.01, 400
    X = model.simulate(x0, dt=dt, n_steps=n)
    x, ref = x0.copy(), [x0.copy()]
    unlimited = model.with_max_speed(None)
    for _ in range(n):
        x = x + dt * clip(unlimited.predict(x), 0.3)
        ref.append(x)
    np.testing.assert_allclose(X, np.stack(ref, axis=1), rtol=1e-9, atol=1e-12)
    assert np.max(np.linalg.norm(np.diff(X, axis=1), axis=2)) <= 0.3 * dt * (1 + 1e-12)
    assert np.max(np.linalg.norm(np.diff(unlimited.simulate(x0, dt=dt, n_steps=n), axis=1), axis=2)) > 0.3 * dt
    far = model.simulate(x0, dt=dt, n_steps=20_000)[:, -1]
    assert np.all(np.linalg.norm(far - model.attractor_, axis=1) < 1e-2)


def test_model_file_round_trip_old_files_and_bad_values(tmp_path):
    model = hand_model(d=3, K=2).with_max_speed(0.4)
    path = tmp_path / "m.json"
    model.save(path)
    back = load_model(path)
    assert back.max_speed == 0.4 and back.get_params() == model.get_params()
    X = np.random.default_rng(0).uniform(-1, 2, (20, 3))
    np.testing.assert_array_equal(back.predict(X), model.predict(X))
    doc = json.loads(path.read_text())
    del doc["params"]["max_speed"]  # a file from before the speed limit
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert load_model(tmp_path / "old.json").max_speed is None
    for bad in (-1.0, 0, "fast", True, [0.4]):
        doc["params"]["max_speed"] = bad
        (tmp_path / "bad.json").write_text(json.dumps(doc))
        with pytest.raises(ModelFileError, match=r"params\.max_speed"):
            load_model(tmp_path / "bad.json")


def test_max_speed_is_a_parameter_that_the_fit_ignores():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 40)[:, None]
    X = np.concatenate([(1 - t) * [1.0, 0.5] + 0.01 * rng.standard_normal((40, 2)) for _ in range(2)])
    Xdot = np.gradient(X[:40], 1 / 39, axis=0)
    Xdot = np.concatenate([Xdot, Xdot])
    plain = StableDS(2, max_iter=30, n_restarts=1, random_state=0).fit(X, Xdot, [0.0, 0.0])
    capped = StableDS(2, max_iter=30, n_restarts=1, random_state=0, max_speed=0.01).fit(X, Xdot, [0.0, 0.0])
    np.testing.assert_array_equal(capped.A_, plain.A_)
    assert capped.max_speed == 0.01 and capped.get_params()["max_speed"] == 0.01
    assert "max_speed=None" in repr(GMRDS())
    assert np.max(np.linalg.norm(capped.predict(X), axis=1)) <= 0.01 * (1 + 1e-12)


def test_transforms_keep_or_scale_the_limit():
    model = hand_model(d=2).with_max_speed(0.5)
    assert with_goal(model, [0.4, 0.4]).max_speed == 0.5
    s = scaled(model, 1e-3)
    assert s.max_speed == pytest.approx(5e-4)
    X = np.random.default_rng(1).uniform(-1, 2, (30, 2))
    np.testing.assert_allclose(s.predict(1e-3 * X), 1e-3 * model.predict(X), rtol=1e-8, atol=1e-15)


def hand_euler(policy_free, theta, x0, dt, n, v_max):
    """Euler on the clip of the unlimited policy's velocity, (S, n+1, d)."""
    x, out = np.array(x0, float), [np.array(x0, float)]
    for _ in range(n):
        x = x + dt * clip(policy_free.velocity(theta, x), v_max)
        out.append(x)
    return np.stack(out, axis=1)


@pytest.mark.parametrize("speed", ["free", "imitated"])
def test_rollouts_see_the_limited_field(speed):
    model = hand_model(d=2, K=3, seed=3)
    v_max = 0.2
    policy = DSPolicy.from_model(model.with_max_speed(v_max), speed=speed)
    free = DSPolicy.from_model(model, speed=speed)
    assert policy.max_speed == v_max and free.max_speed is None
    rng = np.random.default_rng(4)
    theta = policy.theta0 + 0.05 * rng.standard_normal(policy.n_params) * (speed == "imitated")
    starts = np.array([[1.5, 1.0], [0.9, -0.6]])
    dt, n = 0.02, 120
    X = Rollouts(policy, starts, dt=dt, n_steps=n).trajectories(theta[None])[0]
    np.testing.assert_allclose(X, hand_euler(free, theta, starts, dt, n, v_max), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(policy.velocity(theta, starts), clip(free.velocity(theta, starts), v_max),
                               rtol=1e-12)
    # the costs see it too: the limited policy's mean speed is lower
    lim = Rollouts(policy, starts, dt=dt, n_steps=n).evaluate(theta[None]).components["velocity"]
    unl = Rollouts(free, starts, dt=dt, n_steps=n).evaluate(theta[None]).components["velocity"]
    assert lim[0] < unl[0]


def test_impedance_rollouts_track_the_limited_field():
    model = hand_model(d=2, K=3, seed=3)
    v_max = 0.1
    policy = stiffness_policy(model.with_max_speed(v_max), (100.0, 1000.0))
    assert policy.max_speed == v_max
    lim = ImpedanceRollouts(policy, [[1.5, 1.0]], dt=0.01, n_steps=50, force=[0.0, 0.0])
    xd = np.asarray(lim.trajectories(policy.theta0[None], return_desired=True)[1])[0, 0]
    assert np.max(np.linalg.norm(np.diff(xd, axis=0), axis=1)) <= v_max * 0.01 * (1 + 1e-9)


def test_an_improved_model_keeps_its_source_limit():
    model = hand_model(d=2, K=3, seed=3)
    for src in (model.with_max_speed(0.3), GMRDS.from_arrays(model.priors_, model.means_x_, model.covariances_x_,
                                                                model.A_, model.attractor_, b=model.b_,
                                                                max_speed=0.3)):
        policy = DSPolicy.from_model(src)
        assert policy.with_theta(policy.theta0).max_speed == 0.3
    assert DSPolicy.from_model(model.with_max_speed(0.3), max_speed=0.1).with_theta(
        DSPolicy.from_model(model).theta0).max_speed == 0.1


def test_config_sets_the_limit(tmp_path):
    model = hand_model()
    model.save(tmp_path / "m.json")
    doc = small_config(tmp_path / "m.json")
    assert build_task(doc).model.max_speed is None
    doc["model"]["max_speed"] = 0.25
    task = build_task(doc)
    assert task.model.max_speed == 0.25
    model.with_max_speed(0.7).save(tmp_path / "m2.json")
    assert build_task(small_config(tmp_path / "m2.json")).model.max_speed == 0.7  # the file's own
    for bad in (0.0, -1.0, "fast", True):
        doc["model"]["max_speed"] = bad
        with pytest.raises(ConfigError, match="model.max_speed"):
            build_task(doc)
