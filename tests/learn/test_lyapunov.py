"""The learned quadratic Lyapunov function (P-QLF), docs/method.md, section 2.11.

The oracles are independent of dspolicy.learn.stability: ``dV/dt`` is
computed from ``model.predict`` and ``P`` at random points, and the condition
``A_k^T P + P A_k <= -eps P`` from SciPy's generalised symmetric eigenvalues
of ``(A^T P + P A, P)``.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import scipy.io
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy.exceptions import ModelFileError
from dspolicy.improve.policy import DSPolicy
from dspolicy.learn import StableDS, stability
from dspolicy.learn.export import ds_opt_mat, lpvds_yaml
from dspolicy.learn.modelio import model_from_dict, model_to_dict
from dspolicy.learn.transforms import scaled, with_goal


def gen_eig_max(A, P):
    """Largest generalised eigenvalue of (A_k^T P + P A_k, P) per component (SciPy), (K, d, d) -> (K,)."""
    return np.array([scipy.linalg.eigh(a.T @ P + P @ a, P, eigvals_only=True)[-1] for a in np.asarray(A)])


def vdot(model, X):
    """dV/dt = 2 (x - x_g)^T P f(x) at points X (n, d), with f from the model's own predict."""
    e = X - model.attractor_
    return 2.0 * np.einsum("ni,ij,nj->n", e, model.lyapunov_matrix_, model.predict(X))


def random_chart(rng, K, d, scale=2.0):
    n_L, n_N = stability.n_chart_params(d)
    m = d * (d + 1) // 2
    return {"logits": rng.normal(size=K), "mu": rng.normal(size=(K, d)),
            "P": 0.3 * rng.normal(size=(K, m)), "L": rng.normal(size=(K, n_L)),
            "N": rng.normal(size=(K, n_N)), "U": scale * rng.normal(size=m)}


def linear_data(A, starts, dt=0.01, n=300):
    """Demonstrations of xdot = A x from ``starts`` (n_demos, d), forward Euler: X, Xdot (n_demos, n, d)."""
    X = np.zeros((len(starts), n, A.shape[0]))
    X[:, 0] = starts
    for t in range(n - 1):
        X[:, t + 1] = X[:, t] + dt * X[:, t] @ A.T
    return X, X @ A.T


#: stable (eigenvalues -1, -1) but A + A^T is indefinite: (41) with V = |x|^2 cannot fit it, a P-QLF can
A_SKEWED = np.array([[-1.0, 4.0], [0.0, -1.0]])


# --- the chart: any parameters give a model that is stable under its own P ------------------------

@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), K=st.integers(1, 4), d=st.integers(1, 3),
       eps=st.sampled_from([1e-3, 0.1, 1.0]))
def test_any_chart_parameters_give_vdot_below_minus_eps_v(seed, K, d, eps):
    rng = np.random.default_rng(seed)
    model = StableDS.from_chart(random_chart(rng, K, d), attractor=rng.normal(size=d), eps=eps)
    P = model.lyapunov_matrix_
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P)[0] > 0
    assert np.linalg.det(P) == pytest.approx(1.0, rel=1e-9)
    assert np.all(gen_eig_max(model.A_, P) <= -eps + 1e-9 * (1 + np.abs(model.A_).max() * np.linalg.cond(P)))
    X = model.attractor_ + 3.0 * rng.normal(size=(200, d))
    V = np.einsum("ni,ij,nj->n", X - model.attractor_, P, X - model.attractor_)
    assert np.all(vdot(model, X) <= -eps * V * (1 - 1e-6) + 1e-12)
    assert model.check_stability().stable and model.check_stability().lyapunov == "learned"


def test_u_zero_is_the_identity_chart():
    rng = np.random.default_rng(3)
    params = random_chart(rng, 3, 2)
    params["U"] = np.zeros(3)
    learned = StableDS.from_chart(params, attractor=[1.0, 2.0])
    plain = StableDS.from_chart({k: v for k, v in params.items() if k != "U"}, attractor=[1.0, 2.0])
    assert np.allclose(learned.lyapunov_matrix_, np.eye(2), atol=1e-15)
    assert np.allclose(learned.A_, plain.A_, atol=1e-14) and plain.lyapunov_matrix_ is None


def test_lyapunov_coordinates_round_trip_and_do_not_depend_on_the_factor():
    rng = np.random.default_rng(0)
    R = stability.lyapunov_from_packed(rng.normal(size=6), 3)
    P = R.T @ R
    A = rng.normal(size=(4, 3, 3))
    At = stability.to_lyapunov(A, P)
    assert np.allclose(stability.from_lyapunov(At, P), A, atol=1e-12)
    # the fit's lower-triangular R and the Cholesky factor give the same symmetric eigenvalues
    At_fit = R @ A @ np.linalg.inv(R)
    assert np.allclose(np.linalg.eigvalsh(At_fit + np.swapaxes(At_fit, 1, 2)),
                       np.linalg.eigvalsh(At + np.swapaxes(At, 1, 2)), atol=1e-10)
    assert np.allclose(stability.sym_eig_max(A, P), gen_eig_max(A, P) * 1.0, atol=1e-9)


def test_a_matrix_outside_41_passes_under_a_p_that_proves_it_stable():
    A = A_SKEWED[None]
    assert not stability.holds(A, 1e-3)  # A + A^T has a positive eigenvalue
    P = scipy.linalg.solve_continuous_lyapunov(A_SKEWED.T, -np.eye(2))  # A^T P + P A = -I
    assert stability.holds(A, 1e-3, P)
    rep = stability.report(A, -A @ np.ones(2), np.ones(2), 1e-3, P)
    assert rep.stable and rep.lyapunov == "learned" and rep.max_sym_eig == pytest.approx(gen_eig_max(A, P)[0])


@pytest.mark.parametrize("P, match", [(np.array([[1.0, 0.5], [0.0, 1.0]]), "symmetric"),
                                      (np.array([[1.0, 0.0], [0.0, -1.0]]), "positive definite"),
                                      (np.eye(3), r"\(2, 2\)")])
def test_bad_lyapunov_matrix_matrices_are_refused_naming_the_field(P, match):
    with pytest.raises(ValueError, match=match):
        stability.check_lyapunov(P, 2, "lyapunov")


# --- the fit ---------------------------------------------------------------------------------------

def test_learned_fit_recovers_a_field_that_41_cannot_fit():
    starts = np.array([[1.0, 1.0], [-1.0, 0.5], [0.5, -1.0]])
    X, Xdot = linear_data(A_SKEWED, starts)
    kw = dict(n_components=1, objective="mse", n_restarts=1, max_iter=300)
    plain = StableDS(**kw).fit(X, Xdot, attractor=np.zeros(2))
    learned = StableDS(lyapunov="learned", **kw).fit(X, Xdot, attractor=np.zeros(2))
    assert plain.objective_value_ > 0.05  # the part of xdot away from the goal is out of (41)'s reach
    assert learned.objective_value_ < 0.1 * plain.objective_value_
    assert gen_eig_max(learned.A_, learned.lyapunov_matrix_).max() <= -learned.eps_ + 1e-9
    assert learned.lyapunov_matrix_ is not None and plain.lyapunov_matrix_ is None
    # the reproductions move away from the goal in the Euclidean sense, and dV/dt < 0 all along them
    traj = learned.simulate(starts, 0.01, 300)
    assert np.any(np.diff(np.linalg.norm(traj, axis=2), axis=1) > 0)
    pts = traj[:, :-1].reshape(-1, 2)
    assert np.all(vdot(learned, pts[np.linalg.norm(pts, axis=1) > 1e-9]) < 0)


def test_learned_fit_refuses_an_unknown_lyapunov():
    with pytest.raises(ValueError, match="lyapunov must be one of"):
        StableDS(lyapunov="sos").fit(*linear_data(A_SKEWED, np.ones((1, 2))))


# --- files, exports, transforms ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def learned_model():
    rng = np.random.default_rng(7)
    return StableDS.from_chart(random_chart(rng, 3, 2), attractor=[0.5, -0.2], eps=1e-2)


def test_model_file_keeps_p_in_format_version_3(learned_model):
    doc = json.loads(json.dumps(model_to_dict(learned_model)))
    assert doc["format_version"] == 3 and np.allclose(doc["lyapunov_matrix"], learned_model.lyapunov_matrix_)
    back = model_from_dict(doc)
    assert np.array_equal(back.lyapunov_matrix_, learned_model.lyapunov_matrix_) and back.check_stability().stable
    plain = StableDS.from_arrays(learned_model.priors_, learned_model.means_x_, learned_model.covariances_x_,
                                 -np.eye(2)[None].repeat(3, 0), learned_model.attractor_)
    assert model_to_dict(plain)["format_version"] == 1 and "lyapunov_matrix" not in model_to_dict(plain)


def test_model_file_refuses_bad_lyapunov_matrix_fields(learned_model):
    doc = model_to_dict(learned_model)
    with pytest.raises(ModelFileError, match="'lyapunov_matrix' needs format_version 3"):
        model_from_dict({**doc, "format_version": 2})
    with pytest.raises(ModelFileError, match="field 'lyapunov_matrix' must be positive definite"):
        model_from_dict({**doc, "lyapunov_matrix": [[1.0, 0.0], [0.0, -2.0]]})
    with pytest.raises(ModelFileError, match="field 'lyapunov_matrix' has shape"):
        model_from_dict({**doc, "lyapunov_matrix": [1.0, 0.0]})
    # the A_k hold under their own P, not under another one
    with pytest.raises(ModelFileError, match="violates the stability condition"):
        model_from_dict({**doc, "lyapunov_matrix": np.diag([1e3, 1e-3]).tolist()})


def test_exports_carry_p(learned_model):
    mat = scipy.io.loadmat(io.BytesIO(ds_opt_mat(learned_model)))
    assert np.allclose(mat["P_est"], learned_model.lyapunov_matrix_) and float(mat["constr_type"].squeeze()) == 2.0
    assert np.allclose(mat["P_opt"], learned_model.lyapunov_matrix_)
    line = [ln for ln in lpvds_yaml(learned_model).splitlines() if ln.startswith("P: ")]
    assert len(line) == 1
    P = np.array(json.loads(line[0][3:])).reshape(2, 2, order="F")
    assert np.array_equal(P, learned_model.lyapunov_matrix_)


def test_moving_and_scaling_keep_p(learned_model):
    for out in (with_goal(learned_model, [3.0, 4.0]), with_goal(learned_model, [3.0, 4.0], "attractor"),
                scaled(learned_model, 1e-3)):
        assert np.array_equal(out.lyapunov_matrix_, learned_model.lyapunov_matrix_) and out.check_stability().stable


# --- the high level: every explored policy is stable under the model's own V -----------------------

@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), mode=st.sampled_from(["paper", "chart"]), sigma=st.sampled_from([0.1, 1.0, 5.0]))
def test_every_explored_sample_decreases_the_models_v(seed, mode, sigma):
    rng = np.random.default_rng(seed)
    model = StableDS.from_chart(random_chart(rng, 3, 2), attractor=rng.normal(size=2), eps=1e-2)
    policy = DSPolicy.from_model(model, mode=mode)
    P = model.lyapunov_matrix_
    assert np.allclose(policy.to_A(policy.theta0)[0], model.A_, atol=1e-9 * (1 + np.abs(model.A_).max()))
    samples = policy.theta0 + sigma * rng.normal(size=(16, policy.n_params))
    repaired, _ = policy.repair(policy.theta0, samples)
    A = policy.to_A(repaired)
    X = model.attractor_ + 2.0 * rng.normal(size=(50, 2))
    for i in range(len(A)):
        assert gen_eig_max(A[i], P).max() <= -policy.eps + 1e-8 * (1 + np.abs(A[i]).max())
        v = policy.velocity(repaired[i], X)
        assert np.all(np.einsum("ni,ij,nj->n", X - model.attractor_, P, v) < 0)
    improved = policy.with_theta(repaired[0])
    assert np.array_equal(improved.lyapunov_matrix_, P) and improved.check_stability().stable


@pytest.mark.parametrize("d", [3, 5, 7])
def test_the_factor_stays_conditioned_and_stable_samples_pass_in_every_dimension(d):
    """At the bounds of the factor (saturated parameters) cond(P) stays bounded, and the library's own test,
    with its round-off tolerance, accepts every chart policy and every model made from one."""
    rng = np.random.default_rng(d)
    for _ in range(5):
        R = stability.lyapunov_from_packed(30.0 * rng.normal(size=d * (d + 1) // 2), d)
        assert np.linalg.cond(R.T @ R) < 1e9  # (e^6)^2 from D, times (I + M)'s own, bounded by e^3 per side
    params = random_chart(rng, 3, d, scale=30.0)
    model = StableDS.from_chart(params, attractor=np.zeros(d), eps=1e-2)
    assert model.check_stability().stable
    policy = DSPolicy.from_model(model, mode="chart")
    theta = policy.theta0 + 3.0 * rng.normal(size=(50, policy.n_params))
    assert policy.is_stable(theta).all()
    assert model.with_arrays(A=policy.to_A(theta[0])[0]).check_stability().stable


def test_a_loaded_model_keeps_its_own_lyapunov_function_in_a_task_config(tmp_path, learned_model):
    from dspolicy.improve.config import resolve_config

    learned_model.save(tmp_path / "m.json")
    with pytest.raises(ValueError, match="model.lyapunov = 'learned' is a setting of the fit"):
        resolve_config({"model": {"path": str(tmp_path / "m.json"), "lyapunov": "learned"},
                        "task": {"starts": [[1.0, 1.0]], "via_points": [[0.5, 0.5]]}})
