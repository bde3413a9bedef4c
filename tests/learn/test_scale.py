"""Fits of long demonstrations (issue 13): the batched objective, ``max_samples``; docs/method.md, section 2.5.

The oracle of the batched objective is today's all-at-once objective
(``objective.value_and_grad``); the oracle of a fitted model's objective is
the mean squared velocity error computed here from ``predict``; stability is
judged with ``eigvalsh``; memory is read off XLA's compiled buffers, not timed.
"""

import time

import numpy as np
import pytest

from dspolicy import StableDS
from dspolicy._jax import jnp
from dspolicy.learn import objective as obj
from dspolicy.learn import stable

D = 2


def spiral(n, seed=0):
    """Samples of a noisy stable spiral towards 0: positions and velocities (n, 2)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 6.0, n)
    x = np.stack([np.exp(-0.4 * t) * np.cos(2 * t), np.exp(-0.4 * t) * np.sin(2 * t)], axis=1)
    v = np.gradient(x, t, axis=0)
    return x + 0.01 * rng.normal(size=x.shape), v + 0.01 * rng.normal(size=v.shape)


def random_params(objective, K, seed):
    """A random parameter vector (around an initialisation) and its layout."""
    z, zdot = spiral(400, seed)
    init = stable._initial_params(z, zdot, K, 1e-3, 0.05, objective, seed)
    layout = obj.layout(init)
    theta = obj.flatten(init)
    return theta + 0.3 * np.random.default_rng(seed).normal(size=theta.size), layout


@pytest.mark.parametrize("objective", ["mse", "rmse", "likelihood"])
def test_batched_value_and_gradient_match_todays_path(objective):
    K, n, batch = 4, 1000, 96  # 11 batches, the last one padded
    theta, layout = random_params(objective, K, seed=3)
    rng = np.random.default_rng(7)
    z = rng.normal(size=(n, D))
    zdot = -0.8 * z + 0.3 * rng.normal(size=(n, D))
    v_ref, g_ref = obj.value_and_grad(jnp.asarray(theta), jnp.asarray(z), jnp.asarray(zdot), 1e-3, 0.05,
                                      objective, D, layout)
    g_ref = np.asarray(g_ref)
    assert np.max(np.abs(g_ref)) > 0
    # in 11 batches, and in a buffer of 15 batches of which the first 11 are used (the shared shape of max_samples)
    for evaluate in (stable._evaluator(z, zdot, batch=batch, above=batch),
                     stable._evaluator(z, zdot, batch=batch, n_batches=15)):
        v, g = evaluate(jnp.asarray(theta), 1e-3, 0.05, objective, D, layout)
        assert abs(float(v) - float(v_ref)) <= 1e-9 * abs(float(v_ref))
        np.testing.assert_allclose(np.asarray(g), g_ref, rtol=0, atol=1e-9 * np.max(np.abs(g_ref)))


def test_padding_contributes_nothing():
    theta, layout = random_params("mse", 3, seed=1)
    z, zdot = spiral(250, seed=2)
    zb, mask = obj.batches(z, 64)
    zdb, _ = obj.batches(zdot, 64)
    assert zb.shape == (4, 64, D) and mask.sum() == 250 and mask[-1, -6:].sum() == 0
    np.testing.assert_array_equal(zb.reshape(-1, D)[:250], z)
    speed2 = float(np.mean(np.sum(zdot**2, axis=1)))
    args = (jnp.asarray(theta),)
    v1, g1 = obj.value_and_grad_batched(*args, zb, zdb, mask, 4, speed2, 1e-3, 0.05, "mse", D, layout)
    zb2, zdb2 = zb.copy(), zdb.copy()
    zb2[-1, -6:] = 5.0  # other (finite) padding: the same value and gradient
    zdb2[-1, -6:] = -3.0
    v2, g2 = obj.value_and_grad_batched(*args, zb2, zdb2, mask, 4, speed2, 1e-3, 0.05, "mse", D, layout)
    assert float(v1) == float(v2)
    np.testing.assert_array_equal(np.asarray(g1), np.asarray(g2))


def test_batched_memory_is_flat_in_the_number_of_samples():
    theta, layout = random_params("mse", 5, seed=0)
    th = jnp.asarray(theta)
    plain, batched = [], []
    for n_batches in (2, 8, 32):
        n = 256 * n_batches
        Z = jnp.zeros((n, D))
        plain.append(obj.value_and_grad.lower(th, Z, Z, 1e-3, 0.05, "mse", D, layout).compile()
                     .memory_analysis().temp_size_in_bytes)
        zb, m = jnp.zeros((n_batches, 256, D)), jnp.ones((n_batches, 256))
        lowered = obj.value_and_grad_batched.lower(th, zb, zb, m, n_batches, 1.0, 1e-3, 0.05, "mse", D, layout)
        batched.append(lowered.compile().memory_analysis().temp_size_in_bytes)
    assert batched[0] == batched[1] == batched[2]  # flat: the scan holds one batch
    assert plain[2] > 8 * plain[0]  # today's path grows with N (the oracle that the measure sees N at all)


def test_residual_covariances_in_batches_match_the_formula():
    rng = np.random.default_rng(4)
    n, K = 1000, 3
    z, zdot = rng.normal(size=(n, D)), rng.normal(size=(n, D))
    w = rng.dirichlet(np.ones(K), size=n)
    A = rng.normal(size=(K, D, D))
    expected = np.stack([sum(w[i, k] * np.outer(zdot[i] - A[k] @ z[i], zdot[i] - A[k] @ z[i]) for i in range(n))
                         / w[:, k].sum() for k in range(K)])
    np.testing.assert_allclose(stable._residual_covariances(w, A, z, zdot, batch=77), expected, rtol=1e-10)


def long_demos():
    """Three demonstrations of 3000 samples (9000 in all, above BATCH_ABOVE)."""
    parts = [spiral(3000, seed) for seed in range(3)]
    return np.stack([p[0] for p in parts]), np.stack([p[1] for p in parts])


def test_max_samples_fit_is_stable_and_reports_the_objective_on_all_samples():
    X, Xdot = long_demos()
    kw = dict(n_components=4, n_restarts=1, max_iter=60, max_samples=900, random_state=0)
    coarse = StableDS(polish_iter=0, **kw).fit(X, Xdot)
    polished = StableDS(polish_iter=20, **kw).fit(X, Xdot)
    Xs, Vs = X.reshape(-1, D), Xdot.reshape(-1, D)
    for m in (coarse, polished):
        assert m.fit_info_["stride"] == 10 and m.fit_info_["n_samples"] == 9000
        lam = np.max(np.linalg.eigvalsh(m.A_ + np.swapaxes(m.A_, 1, 2)))
        assert lam <= -1e-3 + 1e-10 * (1 + np.abs(m.A_).max())
        np.testing.assert_allclose(m.b_, -np.einsum("kij,j->ki", m.A_, m.attractor_), atol=1e-12)
        # the objective (mse) on all 9000 samples, from predict: scaling cancels in the ratio
        mse = np.mean(np.sum((m.predict(Xs) - Vs) ** 2, axis=1)) / np.mean(np.sum(Vs**2, axis=1))
        assert m.objective_value_ == pytest.approx(mse, rel=1e-9)
    assert polished.fit_info_["n_polish"] == 20
    assert polished.objective_value_ <= coarse.objective_value_  # the refinement starts from the coarse fit


def test_max_samples_at_or_above_n_is_todays_fit():
    X, Xdot = spiral(600)
    kw = dict(n_components=3, n_restarts=1, max_iter=40, random_state=0)
    a = StableDS(**kw).fit(X, Xdot)
    b = StableDS(max_samples=600, **kw).fit(X, Xdot)
    assert b.fit_info_["stride"] == 1 and b.fit_info_["n_polish"] == 0
    assert a.objective_value_ == b.objective_value_
    np.testing.assert_array_equal(a.A_, b.A_)


@pytest.mark.parametrize("field,value", [("max_samples", 5), ("max_samples", 2.5), ("max_samples", True),
                                         ("max_samples", float("inf")), ("max_samples", float("nan")),
                                         ("max_samples", "abc"), ("polish_iter", float("inf")),
                                         ("polish_iter", -1), ("polish_iter", 1.5)])
def test_bad_settings_are_refused_by_name(field, value):
    X, Xdot = spiral(50)
    with pytest.raises(ValueError, match=field):
        StableDS(**{field: value}).fit(X, Xdot)


def test_restart_threads_follow_the_cpus_and_scipy(monkeypatch):
    monkeypatch.setattr(stable, "_SCIPY_VERSION", (1, 17))
    monkeypatch.setattr(stable.os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False)
    assert [stable.restart_threads(n) for n in (1, 2, 3, 8)] == [1, 2, 3, 3]
    monkeypatch.setattr(stable, "_SCIPY_VERSION", (1, 14))  # Fortran L-BFGS-B: one thread
    assert stable.restart_threads(8) == 1


def test_map_restarts_runs_on_threads_and_keeps_the_order(monkeypatch):
    import threading

    monkeypatch.setattr(stable, "restart_threads", lambda n: 3)
    started, names = threading.Barrier(3, timeout=10), []

    def fn(seed):
        started.wait()  # returns only when three calls run at once: a sequential map would time out here
        names.append(threading.current_thread().name)
        return seed * 10

    assert stable.map_restarts(fn, [4, 1, 7]) == [40, 10, 70]
    assert len(set(names)) == 3


def test_restarts_on_threads_give_the_sequential_fit_bit_for_bit(monkeypatch):
    X, Xdot = spiral(500)
    kw = dict(n_components=3, n_restarts=3, max_iter=30, random_state=2)
    monkeypatch.setattr(stable, "restart_threads", lambda n: 1)
    seq = StableDS(**kw).fit(X, Xdot)
    monkeypatch.setattr(stable, "restart_threads", lambda n: n)
    par = StableDS(**kw).fit(X, Xdot)
    assert par.fit_info_["restarts"] == seq.fit_info_["restarts"] and len(seq.fit_info_["restarts"]) == 3
    assert len(set(seq.fit_info_["restarts"])) == 3  # three different restarts, so an order mix-up would show
    for name in ("priors_", "means_x_", "covariances_x_", "A_", "b_", "velocity_covariances_"):
        assert getattr(par, name).tobytes() == getattr(seq, name).tobytes(), name


def test_a_restart_that_fails_stops_the_others_on_threads(monkeypatch):
    """A restart's error (or Ctrl-C in the caller) stops the restarts still running on the other threads at their
    next objective evaluation, rather than waiting for their L-BFGS to end (which a long fit makes minutes)."""
    import threading

    X, Xdot = spiral(2000)
    monkeypatch.setattr(stable, "restart_threads", lambda n: n)
    from dspolicy.learn.fitdata import resolve_seed

    real_init, real_min, done, minimizing = stable._initial_params, StableDS._minimize, [], threading.Event()

    def init(*args):
        if args[6] == resolve_seed(0):  # the first restart's seed: it fails once the other one minimizes
            assert minimizing.wait(30)
            time.sleep(0.2)
            raise RuntimeError("restart 0 failed")
        return real_init(*args)

    def minimize(self, *args):
        minimizing.set()
        out = real_min(self, *args)
        done.append(1)
        return out

    monkeypatch.setattr(stable, "_initial_params", init)
    monkeypatch.setattr(StableDS, "_minimize", minimize)
    with pytest.raises(RuntimeError, match="restart 0 failed"):
        StableDS(n_components=6, n_restarts=2, max_iter=5000, random_state=0).fit(X, Xdot)
    assert done == []  # the other restart was stopped, not run to its end


def test_a_long_fit_on_all_samples_warns_and_names_max_samples():
    import warnings

    from dspolicy.exceptions import LongDemonstrationWarning

    X, Xdot = spiral(stable.LONG_FIT + 1)
    kw = dict(n_components=1, n_restarts=1, max_iter=1, polish_iter=0)
    with pytest.warns(LongDemonstrationWarning, match=f"all {stable.LONG_FIT + 1} samples.*max_samples=2000 fits 1 "
                      "sample in 5, .*--max-samples 2000") as record:
        StableDS(**kw).fit(X, Xdot)
    ours = [w for w in record if issubclass(w.category, LongDemonstrationWarning)]
    assert len(ours) == 1 and ours[0].filename == __file__  # points at the caller's fit, not into the library
    with warnings.catch_warnings():
        warnings.simplefilter("error", LongDemonstrationWarning)
        StableDS(max_samples=2000, **kw).fit(X, Xdot)  # subsampled: no warning
        StableDS(**kw).fit(X[:stable.LONG_FIT], Xdot[:stable.LONG_FIT])  # not long


_ONE_COMPILATION = """
import json, sys
sys.path.insert(0, {here!r})
from conftest import _compile_events
from test_scale import spiral
from dspolicy.learn.stable import StableDS
X, Xdot = spiral(613)
counts = []
for K, kw in ((4, {{}}), (5, {{"objective": "likelihood"}}), (6, {{"lyapunov": "learned"}}), (7, {{"max_samples": 300}})):
    events = _compile_events(lambda: StableDS(n_components=K, n_restarts=2, max_iter=3, **kw).fit(X, Xdot))
    counts.append(events.count("/jax/core/compile/backend_compile_duration"))
print(json.dumps(counts))
"""


def test_a_fit_compiles_its_objective_and_nothing_else():
    """A fit (without the convergence check, whose reproductions compile the rollout) pays one XLA compilation
    per new shape: the objective's (kept on disk, dspolicy._jax).  The data go to JAX without a program
    (to_device), and the fitted model's arrays come from NumPy (unpack(xp=np)).  In a fresh process, so that no
    other test has compiled these shapes; each fit has a K of its own, so a program that depends on (K, d) only
    (as a jitted unpack would) is new for each."""
    import json
    import os
    import subprocess
    import sys

    here = os.path.dirname(os.path.abspath(__file__))
    code = _ONE_COMPILATION.format(here=here)
    env = {**os.environ, "DSPOLICY_JAX_CACHE": "off",
           "PYTHONPATH": os.path.dirname(here) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [1, 1, 1, 1]


def test_the_models_velocity_covariances_take_the_weights_batch_by_batch():
    """``Q_k`` of an mse fit (the weighted residual covariances) from the weights' parameters, batch by batch:
    the same as from the (n, K) weights computed at once, and NumPy's peak far below the (n, K, d) arrays that
    computing all weights at once builds."""
    import tracemalloc

    from dspolicy.learn import field

    rng = np.random.default_rng(3)
    n, K, d = 80_000, 6, 2
    z, zdot = rng.normal(size=(n, d)), rng.normal(size=(n, d))
    wp = field.WeightParams(np.log(np.full(K, 1.0 / K)), rng.normal(size=(K, d)),
                            np.tile(np.eye(d), (K, 1, 1)) * rng.uniform(0.5, 2.0, size=(K, 1, 1)))
    A = -np.tile(np.eye(d), (K, 1, 1))
    ref = stable._residual_covariances(field.weights(z, wp, np), A, z, zdot)
    tracemalloc.start()
    out = stable._residual_covariances(wp, A, z, zdot, batch=2048)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-14)
    assert peak < n * K * d * 8 / 4, peak  # a quarter of one (n, K, d) float array, whatever n
