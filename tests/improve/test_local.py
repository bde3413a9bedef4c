"""Local components, shut at ``theta0`` (docs/method.md, section 3.11).

Oracles computed here: the mixture weights from scipy's densities (``mixture_weights``), the
fields as sums over components written out, the stability margin from ``np.linalg.eigvalsh``, and
the rollouts as an Euler loop in NumPy.
"""

import numpy as np
import pytest
from improve_support import hand_model, lam_max, mixture_weights, small_config

from dspolicy.improve import DSPolicy, Rollouts
from dspolicy.improve.config import build_task
from dspolicy.improve.local import feature_centres
from dspolicy.improve.policy import repair_samples
from dspolicy.learn import load_model

CENTRES = np.array([[0.6, 0.5], [0.9, 0.8]])
SIGMA = 0.08
SCALE = 0.05


def local_policy(model, mode="chart", speed="imitated", scale=SCALE):
    return DSPolicy.from_model(model, mode=mode, speed=speed, local_means=CENTRES,
                               local_covariances=np.stack([SIGMA**2 * np.eye(2)] * 2), local_scale=scale)


def oracle(model, policy, theta, X):
    """The policy's velocity written out: weights with the gated priors, then the speed of theta0's field."""
    K0 = model.n_components_
    A = policy.to_A(theta)[0]
    gates = theta[policy.n_A: policy.n_motion]
    covs = [SIGMA**2 * np.eye(2)] * 2
    # the reference prior: half the weight at the centre at the gate scale
    dens_mix = np.array([np.sum([p * _pdf(c, m, S) for p, m, S in zip(model.priors_, model.means_x_,
                                                                      model.covariances_x_)]) for c in CENTRES])
    pi_ref = dens_mix / np.array([_pdf(c, c, S) for c, S in zip(CENTRES, covs)])
    priors = np.concatenate([model.priors_, pi_ref * (gates / SCALE) ** 2])
    means = np.concatenate([model.means_x_, CENTRES])
    cov_all = np.concatenate([model.covariances_x_, covs])
    w = mixture_weights(X, priors, means, cov_all)
    y = X - model.attractor_
    v = np.einsum("nk,kij,nj->ni", w, A, y)
    # the speed: the imitated DS's field, its own components with their own weights
    v0 = np.einsum("nk,kij,nj->ni", mixture_weights(X, model.priors_, model.means_x_, model.covariances_x_),
                   policy.A0[:K0], y)
    return v * (np.linalg.norm(v0, axis=1) / np.linalg.norm(v, axis=1))[:, None]


def _pdf(x, m, S):
    from scipy.stats import multivariate_normal

    return float(multivariate_normal(m, S).pdf(x))


@pytest.fixture
def model():
    return hand_model(d=2, K=3, seed=1)


def test_theta0_is_the_fitted_field_exactly(model):
    plain = DSPolicy.from_model(model, mode="chart", speed="imitated")
    pol = local_policy(model)
    assert (pol.K, pol.n_local, pol.n_A, pol.n_motion) == (5, 2, 20, 22)
    np.testing.assert_array_equal(pol.theta0[pol.n_A:], 0.0)
    X = np.random.default_rng(0).uniform(-1.0, 2.0, (300, 2))
    np.testing.assert_array_equal(pol.velocity(pol.theta0, X), plain.velocity(plain.theta0, X))
    starts = [[1.0, 0.9], [0.9, -0.5]]
    a = Rollouts(plain, starts, dt=0.02, n_steps=120).trajectories(plain.theta0)
    b = Rollouts(pol, starts, dt=0.02, n_steps=120).trajectories(pol.theta0)
    np.testing.assert_array_equal(a, b)


def test_a_gate_at_the_scale_gives_half_the_weight_at_the_centre(model):
    pol = local_policy(model)
    theta = pol.theta0.copy()
    theta[pol.n_A] = -SCALE  # the sign does not matter
    w = pol.weights(CENTRES[:1], theta)
    assert w[0, 3] == pytest.approx(0.5, rel=1e-9)
    assert w[0, 4] == 0.0  # the other gate is shut
    theta[pol.n_A] = 3 * SCALE  # prior x 9: weight 9 / 10
    assert pol.weights(CENTRES[:1], theta)[0, 3] == pytest.approx(0.9, rel=1e-9)


@pytest.mark.parametrize("mode", ["chart", "paper"])
def test_the_velocity_matches_the_written_out_field(model, mode):
    pol = local_policy(model, mode=mode)
    rng = np.random.default_rng(3)
    theta = pol.theta0 + 0.1 * rng.standard_normal(pol.n_params)
    theta = repair_samples(pol, pol.theta0, theta[None])[0][0]
    X = rng.uniform(-1.0, 2.0, (200, 2))
    np.testing.assert_allclose(pol.velocity(theta, X), oracle(model, pol, theta, X), rtol=1e-8, atol=1e-12)


def test_the_local_matrices_start_at_the_mixture_and_every_gate_is_stable(model):
    pol = local_policy(model)
    w0 = mixture_weights(CENTRES, model.priors_, model.means_x_, model.covariances_x_)
    np.testing.assert_allclose(pol.A0[3:], np.einsum("jk,kab->jab", w0, pol.A0[:3]), rtol=1e-9, atol=1e-12)
    rng = np.random.default_rng(4)
    thetas = pol.theta0 + rng.standard_normal((50, pol.n_params))  # far steps, large gates
    X = rng.uniform(-3.0, 4.0, (400, 2))
    y = X - model.attractor_
    for theta in thetas:
        A = pol.to_A(theta)[0]
        assert np.all(lam_max(A) <= -pol.eps * (1 - 1e-9))
        v = pol.velocity(theta, X)
        assert np.all(np.sum(y * v, axis=1) < 0)  # |x - x_g|^2 decreases along the field


def test_paper_repair_shapes_the_matrices_and_keeps_the_gates(model):
    pol = local_policy(model, mode="paper")
    rng = np.random.default_rng(5)
    X = pol.theta0 + 3.0 * rng.standard_normal((20, pol.n_params))
    rep, info = repair_samples(pol, pol.theta0, X)
    assert info["shaped_fraction"] > 0.5
    np.testing.assert_array_equal(rep[:, pol.n_A:], X[:, pol.n_A:])
    A = pol.to_A(rep)
    assert np.all(lam_max(A) <= -pol.eps * (1 - 1e-9))


def test_rollouts_match_an_euler_loop(model):
    pol = local_policy(model)
    theta = pol.theta0.copy()
    theta[pol.n_A: pol.n_motion] = [0.04, -0.07]
    theta[: pol.n_A] += 0.05 * np.random.default_rng(6).standard_normal(pol.n_A)
    x = np.array([[1.0, 0.9]])
    path = [x[0]]
    for _ in range(60):
        x = x + 0.02 * oracle(model, pol, theta, x)
        path.append(x[0])
    traj = Rollouts(pol, [[1.0, 0.9]], dt=0.02, n_steps=60).trajectories(theta)[0, 0]
    np.testing.assert_allclose(traj, np.array(path), rtol=1e-9, atol=1e-12)


def test_the_saved_model_draws_the_policy_and_drops_shut_components(model, tmp_path):
    pol = local_policy(model)
    assert pol.with_theta(pol.theta0).n_components_ == 3
    theta = pol.theta0.copy()
    theta[pol.n_A] = 0.03  # the first local component opens, the second stays shut
    theta[3 * 4: 4 * 4] += 0.1  # and its matrix moves
    m = pol.with_theta(theta)
    assert m.n_components_ == 4
    assert m.priors_.sum() == pytest.approx(1.0)
    path = tmp_path / "model.json"
    m.save(path)
    X = np.random.default_rng(7).uniform(-1.0, 2.0, (100, 2))
    np.testing.assert_allclose(load_model(path).predict(X), oracle(model, pol, theta, X), rtol=1e-8, atol=1e-12)


def test_bad_local_arguments_are_refused(model):
    with pytest.raises(ValueError, match="local_covariances has shape"):
        DSPolicy.from_model(model, local_means=CENTRES, local_covariances=np.eye(2)[None])
    with pytest.raises(ValueError, match="local_scale must be positive, got 0.0"):
        DSPolicy.from_model(model, local_means=CENTRES, local_covariances=np.stack([np.eye(2)] * 2),
                            local_scale=0.0)
    with pytest.raises(ValueError, match="without local_means"):
        DSPolicy.from_model(model, local_covariances=np.stack([np.eye(2)] * 2))


def test_the_task_puts_a_component_at_each_via_point_and_obstacle_on_the_path(tmp_path):
    from improve_support import saved_hand_model

    path = saved_hand_model(tmp_path)
    doc = small_config(path, via_points=[[0.7, 0.6]])
    task = build_task(doc).fit()
    plain = task.make_policy("chart", "imitated", 0.0)
    paths = Rollouts(plain, task.starts, dt=0.02, n_steps=task.n_steps).initial_paths
    X = paths.reshape(-1, 2)
    # an obstacle on the first start's path, and one far from every path
    on = paths[0, 20]
    task.obstacles = list(build_task({**doc, "task": {**doc["task"], "obstacles": [
        {"type": "sphere", "center": on.tolist(), "radius": 0.03},
        {"type": "sphere", "center": [5.0, 5.0], "radius": 0.1}]}}).obstacles)
    centres = feature_centres(paths, task.via_points, task.obstacles, task.tool_spheres, within=0.05)
    assert centres.shape == (2, 2)
    nearest = X[np.argmin(np.linalg.norm(X - [0.7, 0.6], axis=1))]
    np.testing.assert_array_equal(centres[0], nearest)
    assert np.linalg.norm(centres[1] - on) <= np.max(np.linalg.norm(np.diff(paths[0], axis=0), axis=1))
    pol = task.make_policy("chart", "imitated", 0.05)
    assert pol.n_local == 2
    np.testing.assert_allclose(pol.covariances_x[-1], (0.05 * task.workspace_diagonal) ** 2 * np.eye(2))
    assert task.make_policy("chart", "imitated", 0.0).n_local == 0


def test_an_improved_model_improves_again_from_its_own_field(model, tmp_path):
    pol = local_policy(model)
    theta = pol.theta0.copy()
    theta[pol.n_A] = 0.04
    theta[3 * 4: 4 * 4] += 0.1
    path = tmp_path / "improved.json"
    pol.with_theta(theta).save(path)
    improved = load_model(path)
    assert improved.n_components_ == 4 and improved.speed_A_.shape == (3, 2, 2)
    again = DSPolicy.from_model(improved, mode="chart", local_means=[[0.3, 0.2]],
                                local_covariances=[SIGMA**2 * np.eye(2)], local_scale=SCALE)
    assert (again.K_model, again.n_local, again.speed_A.shape) == (4, 1, (3, 2, 2))
    X = np.random.default_rng(8).uniform(-1.0, 2.0, (100, 2))
    np.testing.assert_allclose(again.velocity(again.theta0, X), improved.predict(X), rtol=1e-8, atol=1e-12)
    traj = Rollouts(again, [[1.0, 0.9]], dt=0.02, n_steps=50).trajectories(again.theta0)[0, 0]
    np.testing.assert_allclose(traj, improved.simulate([[1.0, 0.9]], dt=0.02, n_steps=50)[0], rtol=1e-8, atol=1e-12)


def test_theta0_is_exact_for_a_component_on_its_margin():
    m = hand_model(d=2, K=3, seed=2)
    A = m.A_.copy()
    S = 0.5 * (A[1] + A[1].T)
    A[1] = A[1] - (np.linalg.eigvalsh(S).max() + 0.5 * m.eps_) * np.eye(2)  # lambda_max(A + A^T) = -eps exactly
    edge = m.with_arrays(A=A, b=-np.einsum("kij,j->ki", A, m.attractor_))
    assert lam_max(A[1]) == pytest.approx(-m.eps_, rel=1e-9)
    X = np.random.default_rng(9).uniform(-1.0, 2.0, (100, 2))
    plain = DSPolicy.from_model(edge, mode="chart", speed="imitated")
    pol = local_policy(edge)
    np.testing.assert_array_equal(pol.theta0[: plain.n_A], plain.theta0)
    np.testing.assert_array_equal(pol.velocity(pol.theta0, X), plain.velocity(plain.theta0, X))


def test_a_huge_gate_is_a_finite_policy(model):
    pol = local_policy(model)
    theta = pol.theta0.copy()
    theta[pol.n_A] = 1e200  # (zeta / zeta_s)^2 overflows; its logarithm does not
    w = pol.weights(CENTRES, theta)
    assert np.all(np.isfinite(w)) and w[0, 3] == pytest.approx(1.0)
    traj = Rollouts(pol, [[1.0, 0.9]], dt=0.02, n_steps=30).trajectories(theta)
    assert np.all(np.isfinite(traj))


def test_paper_repair_gives_a_nonfinite_sample_the_means_gates(model):
    pol = local_policy(model, mode="paper")
    mean = pol.theta0.copy()
    mean[pol.n_A:] = [0.01, 0.02]
    X = np.tile(mean, (3, 1))
    X[1, pol.n_A] = np.nan
    X[2, 0] = np.inf
    rep, info = repair_samples(pol, mean, X)
    assert info["n_nonfinite"] == 2
    np.testing.assert_array_equal(rep[1:, pol.n_A:], [[0.01, 0.02], [0.01, 0.02]])
    assert np.all(np.isfinite(rep))


def test_impedance_rollouts_refuse_local_components(model):
    from dspolicy.improve.impedance import ImpedanceRollouts, n_stiffness_params

    pol = DSPolicy.from_model(model, local_means=CENTRES, local_covariances=np.stack([SIGMA**2 * np.eye(2)] * 2),
                              n_extra=n_stiffness_params(5, 2))
    with pytest.raises(ValueError, match="2 local components has no stiffness"):
        ImpedanceRollouts(pol, [[1.0, 0.9]], k_bounds=(100.0, 1000.0))


def test_the_run_reports_its_local_components(tmp_path):
    from improve_support import saved_hand_model

    from dspolicy.improve.run import ImprovementRun

    doc = small_config(saved_hand_model(tmp_path), via_points=[[0.7, 0.6]])
    doc["optimizer"].update(updates=3, local_width=0.05)
    run = ImprovementRun(build_task(doc).fit(), str(tmp_path / "run"))
    res = run.run()
    run.close()
    (local,) = res["local_components"]
    pol = run.policy
    assert local["std"] == pytest.approx(0.05 * run.task.workspace_diagonal)
    theta = run.final_theta
    z2 = (theta[pol.n_A] / pol.local_scale) ** 2
    # the weight at the centre, from the gate: z^2 pi_ref N_j(c) / (z^2 pi_ref N_j(c) + sum_k pi_k N_k(c)), with
    # pi_ref N_j(c) = sum_k pi_k N_k(c) (the model's mixture at the centre)
    assert local["weight_at_centre"] == pytest.approx(z2 / (z2 + 1.0), rel=1e-9)
    shut = ImprovementRun(build_task({**doc, "optimizer": {**doc["optimizer"], "local_width": 0.0}}).fit(), None)
    assert shut.policy.n_local == 0
