"""The speed-keeping policy, ``|f_0(x)| f(x) / |f(x)|`` (docs/method.md, section 3.10).

Oracles computed here: the mixture weights from scipy's densities (``mixture_weights``), the
fields as sums over components written out, the stability margin from ``np.linalg.eigvalsh``.
"""

import json

import numpy as np
import pytest
from improve_support import hand_model, lam_max, mixture_weights, random_stable_A, small_config

from dspolicy import StableDS
from dspolicy.evaluate.imitation import peak_speed
from dspolicy.exceptions import ModelFileError
from dspolicy.improve import DSPolicy, Rollouts
from dspolicy.improve.config import ConfigError, build_task
from dspolicy.improve.impedance import ImpedanceRollouts, stiffness_policy
from dspolicy.improve.run import ImprovementRun, policy_hash
from dspolicy.learn import field, load_model, scaled, with_goal


def oracle_field(model_arrays, A, X):
    """``sum_k w_k(x) A_k (x - x_g)`` with scipy's weights, (n, d)."""
    priors, means, covs, goal = model_arrays
    w = mixture_weights(X, priors, means, covs)
    return np.einsum("nk,kij,nj->ni", w, A, X - goal)


def oracle_kept(model_arrays, A, S, X):
    """The direction of ``A``'s field at the speed of ``S``'s, row by row."""
    v, v0 = oracle_field(model_arrays, A, X), oracle_field(model_arrays, S, X)
    return v * (np.linalg.norm(v0, axis=1) / np.linalg.norm(v, axis=1))[:, None]


def arrays_of(model):
    return model.priors_, model.means_x_, model.covariances_x_, model.attractor_


@pytest.fixture
def pair():
    """A hand model (the imitated DS) and other stable matrices on the same weights (a searched policy)."""
    model = hand_model(d=2, K=3, seed=1)
    A = random_stable_A(np.random.default_rng(5), 3, 2, model.eps_, margin=0.2, scale=1.5)
    return model, A


def test_keep_speed_rows():
    v = np.array([[3.0, 4.0], [0.0, 0.0], [-1.0, 0.0], [1e-300, 0.0]])
    s = np.array([[0.0, 10.0], [1.0, 1.0], [0.0, 0.5], [2.0, 0.0]])
    out = field.keep_speed(v, s)
    np.testing.assert_allclose(out, [[6.0, 8.0], [0.0, 0.0], [-0.5, 0.0], [2.0, 0.0]], rtol=1e-14)


def test_model_with_speed_predicts_the_kept_field(pair):
    model, A = pair
    kept = model.with_arrays(A=A, speed_A=model.A_)
    X = np.random.default_rng(0).uniform(-1.5, 2.0, (200, 2))
    np.testing.assert_allclose(kept.predict(X), oracle_kept(arrays_of(model), A, model.A_, X),
                               rtol=1e-9, atol=1e-12)
    # the same paths as A's own field (a positive multiple of it), at the imitated DS's speed
    v, v_free = kept.predict(X), oracle_field(arrays_of(model), A, X)
    cos = np.sum(v * v_free, axis=1) / (np.linalg.norm(v, axis=1) * np.linalg.norm(v_free, axis=1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), np.linalg.norm(model.predict(X), axis=1), rtol=1e-9)
    assert np.all(kept.predict(model.attractor_) == 0.0)


def test_kept_field_decreases_the_lyapunov_function(pair):
    # V = |x - x_g|^2: dV/dt = 2 (x - x_g)^T f <= -eps' |x - x_g|^2 with the margin computed here
    model, A = pair
    kept = model.with_arrays(A=A, speed_A=model.A_)
    X = np.random.default_rng(1).uniform(-50.0, 50.0, (2000, 2))
    y = X - model.attractor_
    decay = np.sum(y * kept.predict(X), axis=1) / np.sum(y * y, axis=1)
    margin = -0.5 * max(lam_max(A).max(), lam_max(model.A_).max())  # sym(A_k) <= -margin I
    bound = margin * margin / max(np.linalg.norm(A, 2, axis=(1, 2)).max(), 1e-300)  # |f_0| >= m|y|, |f| <= ||A|| |y|
    assert np.all(decay <= -bound * (1 - 1e-9))


def test_speed_survives_save_load_goal_and_units(pair, tmp_path):
    model, A = pair
    kept = model.with_arrays(A=A, speed_A=model.A_)
    kept.save(tmp_path / "m.json")
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["format_version"] == 2 and np.array_equal(doc["speed_A"], model.A_)
    loaded = load_model(tmp_path / "m.json")
    X = np.random.default_rng(2).uniform(-1.0, 2.0, (50, 2))
    np.testing.assert_array_equal(loaded.predict(X), kept.predict(X))
    np.testing.assert_array_equal(loaded.simulate(X[:3], n_steps=20), kept.simulate(X[:3], n_steps=20))
    # moved and rescaled models keep the law: f'(x + delta) = f(x), f_s(s x) = s f(x)
    delta = np.array([0.3, -0.7])
    np.testing.assert_allclose(with_goal(kept, kept.attractor_ + delta).predict(X + delta), kept.predict(X),
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(scaled(kept, 1e3).predict(1e3 * X), 1e3 * kept.predict(X), rtol=1e-9)


def test_speed_in_a_file_is_checked(pair, tmp_path):
    model, A = pair
    doc = json.loads(json.dumps(model_doc(model.with_arrays(A=A, speed_A=model.A_), tmp_path)))
    bad = dict(doc, speed_A=(-np.asarray(doc["speed_A"])).tolist())  # unstable speed matrices
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(ModelFileError, match="stability"):
        load_model(tmp_path / "bad.json")
    old = dict(doc, format_version=1)
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(ModelFileError, match="speed_A.*format_version 2"):
        load_model(tmp_path / "old.json")
    narrow = dict(doc, speed_A=[[row[:1] for row in S] for S in doc["speed_A"]])
    (tmp_path / "narrow.json").write_text(json.dumps(narrow))
    with pytest.raises(ModelFileError, match="speed_A.*shape"):
        load_model(tmp_path / "narrow.json")
    long = dict(doc, speed_A=doc["speed_A"] + doc["speed_A"][:1])  # more speed matrices than components
    (tmp_path / "long.json").write_text(json.dumps(long))
    with pytest.raises(ModelFileError, match="speed_A.*4 matrices; expected 1 to 3"):
        load_model(tmp_path / "long.json")
    ragged = dict(doc, speed_A=[doc["speed_A"][0], [[1.0]]])
    (tmp_path / "ragged.json").write_text(json.dumps(ragged))
    with pytest.raises(ModelFileError, match="speed_A' is not a numeric array"):
        load_model(tmp_path / "ragged.json")
    # fewer: the first components alone set the speed (local components, docs/method.md, section 3.11)
    short = dict(doc, speed_A=doc["speed_A"][:2])
    (tmp_path / "short.json").write_text(json.dumps(short))
    X = np.random.default_rng(2).uniform(-1.0, 2.0, (50, 2))
    w = mixture_weights(X, model.priors_[:2], model.means_x_[:2], model.covariances_x_[:2])
    v, v0 = oracle_field(arrays_of(model), A, X), np.einsum("nk,kij,nj->ni", w, model.A_[:2], X - model.attractor_)
    np.testing.assert_allclose(load_model(tmp_path / "short.json").predict(X),
                               v * (np.linalg.norm(v0, axis=1) / np.linalg.norm(v, axis=1))[:, None], rtol=1e-9)
    with pytest.raises(ValueError, match="stability"):
        model.with_arrays(speed_A=-model.A_)


def model_doc(model, tmp_path):
    model.save(tmp_path / "doc.json")
    return json.loads((tmp_path / "doc.json").read_text())


@pytest.mark.parametrize("mode", ["paper", "chart"])
def test_policy_rollouts_move_at_the_imitated_speed(pair, mode):
    model, A = pair
    policy = DSPolicy.from_model(model, mode=mode, speed="imitated")
    free = DSPolicy.from_model(model, mode=mode)
    theta = policy.from_A(A)[0]
    ro = Rollouts(policy, [[1.0, 0.9], [0.9, -0.5]], dt=0.01, n_steps=150)
    X, V = ro.trajectories(theta, return_velocities=True)
    x, v = X[0, :, :-1].reshape(-1, 2), V[0, :, :-1].reshape(-1, 2)
    A_theta = policy.to_A(theta)[0]
    np.testing.assert_allclose(v, oracle_kept(arrays_of(model), A_theta, model.A_, x), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(policy.velocity(theta, x), v, rtol=1e-9, atol=1e-12)
    # the saved policy is the same field
    np.testing.assert_allclose(policy.with_theta(theta).predict(x), v, rtol=1e-9, atol=1e-12)
    # theta0 is the imitated DS either way
    X0 = ro.trajectories(policy.theta0)
    np.testing.assert_allclose(X0, Rollouts(free, ro.starts, dt=0.01, n_steps=150).trajectories(free.theta0),
                               rtol=1e-9, atol=1e-12)
    # the costs see the same field
    res = ro.evaluate(theta)
    np.testing.assert_allclose(res.final[0], X[0, :, -1], rtol=1e-12, atol=1e-14)


def test_policy_speed_arguments(pair):
    model, A = pair
    with pytest.raises(ValueError, match="speed must be one of"):
        DSPolicy.from_model(model, speed="fast")
    kept = DSPolicy.from_model(model, speed="imitated").with_theta(DSPolicy.from_model(model).from_A(A)[0])
    assert kept.fit_info_["policy_speed"] == "imitated"
    # an improved model keeps its speed when improved again, and refuses to lose it
    again = DSPolicy.from_model(kept)
    assert again.speed == "imitated" and np.array_equal(again.speed_A, model.A_)
    with pytest.raises(ValueError, match="keeps the speed"):
        DSPolicy.from_model(kept, speed="free")
    with pytest.raises(ValueError, match="speed_A is given"):
        DSPolicy(model.priors_, model.means_x_, model.covariances_x_, A, model.attractor_, speed_A=A)


def test_run_reports_the_speed_ratio(tmp_path):
    model = hand_model(d=2, K=3, seed=1)
    model.save(tmp_path / "hand.json")
    results = {}
    for speed in ("imitated", "free"):
        doc = small_config(tmp_path / "hand.json")
        doc["optimizer"].update({"speed": speed, "sigma0": 1.0, "updates": 10})
        run = ImprovementRun(build_task(doc), None)
        r = run.run()
        X = run.rollouts.trajectories(np.array([run.policy.theta0, run.final_theta]))
        assert r["speed_ratio"] == pytest.approx(float(peak_speed(X[1], run.rollouts.dt) /
                                                       peak_speed(X[0], run.rollouts.dt)), rel=1e-12)
        # the direct oracle of the peak speed
        v = np.linalg.norm(np.diff(X[1], axis=1), axis=2) / run.rollouts.dt
        assert peak_speed(X[1], run.rollouts.dt) == pytest.approx(float(np.mean(v.max(axis=1))), rel=1e-12)
        results[speed] = r
        saved = StableDS.load(run_model(run, tmp_path / speed))
        assert (saved.speed_A_ is not None) == (speed == "imitated")
    # the search speeds the free policy up; the kept one stays near the imitated DS's speed
    assert results["free"]["speed_ratio"] > 1.5
    assert results["imitated"]["speed_ratio"] < 1.2


def run_model(run, folder):
    folder.mkdir()
    path = folder / "model.json"
    run.policy.with_theta(run.final_theta).save(path)
    return path


def test_impedance_desired_motion_keeps_the_speed(pair):
    model, A = pair
    policy = stiffness_policy(model, (10.0, 100.0), speed="imitated")
    theta = policy.from_A(A, extra=policy.theta0[policy.n_motion:])[0]
    ro = ImpedanceRollouts(policy, [[1.0, 0.9]], dt=0.01, n_steps=60)
    _, xd = ro.trajectories(theta, return_desired=True)
    xd = xd[0, 0]  # (T+1, d)
    vd = np.diff(xd, axis=0) / ro.dt  # x_d follows the policy by Euler steps
    np.testing.assert_allclose(vd[:-1], oracle_kept(arrays_of(model), A, model.A_, xd[:-2]), rtol=1e-7, atol=1e-10)


def test_attractor_move_and_hash_and_overflow(pair):
    model, A = pair
    kept = model.with_arrays(A=A, speed_A=model.A_)
    goal = model.attractor_ + np.array([0.2, 0.1])
    moved = with_goal(kept, goal, mode="attractor")  # the mixture stays, the goal moves: b_k = -A_k x_g'
    X = np.random.default_rng(3).uniform(-1.0, 2.0, (40, 2))
    arrays = (model.priors_, model.means_x_, model.covariances_x_, goal)
    np.testing.assert_allclose(moved.predict(X), oracle_kept(arrays, A, model.A_, X), rtol=1e-9, atol=1e-12)
    # the run identity sees the speed's matrices
    free = DSPolicy.from_model(model)
    assert policy_hash(DSPolicy.from_model(model, speed="imitated")) != policy_hash(free)
    assert policy_hash(DSPolicy.from_model(kept)) != policy_hash(DSPolicy.from_model(model.with_arrays(A=A)))
    # no overflow in the norms
    out = field.keep_speed(np.array([[3e300, 4e300]]), np.array([[0.0, 1e300]]))
    np.testing.assert_allclose(out, [[6e299, 8e299]], rtol=1e-14)


def test_an_improved_model_is_not_run_at_free_speed(pair, tmp_path):
    model, A = pair
    model.with_arrays(A=A, speed_A=model.A_).save(tmp_path / "improved.json")
    doc = small_config(tmp_path / "improved.json")
    doc["optimizer"]["speed"] = "free"
    with pytest.raises(ConfigError, match="optimizer.speed: 'free', but model.path .* keeps the imitated DS's speed"):
        build_task(doc)
    doc["optimizer"]["speed"] = "imitated"  # improving it again keeps its speed matrices
    run = ImprovementRun(build_task(doc), None)
    np.testing.assert_array_equal(run.policy.speed_A, model.A_)
