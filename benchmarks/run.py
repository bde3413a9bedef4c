"""dspolicy benchmarks: ``make bench`` runs them all and writes JSON to benchmarks/results/.

Each benchmark measures a baseline in the same run and reports the ratio, so
that numbers from a shared, noisy machine stay comparable.

    python benchmarks/run.py            # everything
    python benchmarks/run.py gradient   # one of: gradient, rollouts, runtime, lasa, coco, robot,
                                        # stiffness, panda_bucket, panda_stiffness, arm_bucket, engine,
                                        # arm_stiffness, arm_engine, scale, scale_ways, bic,
                                        # first_fit
"""

from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering, before anything imports MuJoCo

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")


def _write(name, doc):
    from dspolicy._io import write_json

    doc = {"benchmark": name, "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                          "platform": platform.platform()}, **doc}
    path = write_json(os.path.join(RESULTS, f"{name}.json"), doc)
    print(f"wrote {os.path.relpath(path)}")
    return doc


def bench_gradient():
    """Exact JAX gradient of the stable fit's objective vs. a finite-difference numpy gradient.

    The baseline is what one assembles by hand without autodiff: the same
    objective in numpy, differentiated by scipy's forward differences.
    """
    import scipy.optimize
    import scipy.special

    from dspolicy._jax import jnp
    from dspolicy.evaluate.lasa_benchmark import split_shape
    from dspolicy.learn import objective, stable

    train, _ = split_shape("Sine")
    X, Xdot = train.stacked()
    scale = float(np.sqrt(np.mean(np.sum(X**2, axis=1))))
    z, zdot = X / scale, Xdot / scale
    K, d, eps, min_std = 10, 2, 1e-3, 0.05
    init = stable._initial_params(z, zdot, K, eps, min_std, "mse", 0)
    layout = objective.layout(init)
    theta = objective.flatten(init)
    zj, zdj = jnp.asarray(z), jnp.asarray(zdot)

    def exact(t):
        v, g = objective.value_and_grad(t, zj, zdj, eps, min_std, "mse", d, layout)
        return float(v), np.asarray(g)

    def numpy_objective(t):
        p = {k: np.asarray(v) for k, v in objective.unflatten(t, layout).items()}
        log_priors, mu, prec, A, _ = objective.unpack(p, d, eps, min_std, np)
        y = np.einsum("kij,nkj->nki", prec, z[:, None, :] - mu[None])
        logp = (log_priors - 0.5 * np.sum(y * y, axis=-1)
                + np.sum(np.log(np.diagonal(prec, axis1=1, axis2=2)), axis=1))
        w = np.exp(logp - scipy.special.logsumexp(logp, axis=1, keepdims=True))
        v = np.einsum("nk,kij,nj->ni", w, A, z)
        return float(np.mean(np.sum((v - zdot) ** 2, axis=1)) / np.mean(np.sum(zdot**2, axis=1)))

    exact(theta)  # compile
    n = 50
    t0 = time.perf_counter()
    for _ in range(n):
        exact(theta)
    t_exact = (time.perf_counter() - t0) / n
    n_fd = 3
    t0 = time.perf_counter()
    for _ in range(n_fd):
        scipy.optimize.approx_fprime(theta, numpy_objective, 1e-7)
    t_fd = (time.perf_counter() - t0) / n_fd
    doc = {"n_parameters": int(theta.size), "n_samples": int(z.shape[0]), "K": K,
           "exact_gradient_ms": 1e3 * t_exact, "finite_difference_ms": 1e3 * t_fd,
           "ratio": t_fd / t_exact}
    print(f"gradient: exact {doc['exact_gradient_ms']:.2f} ms, finite differences "
          f"{doc['finite_difference_ms']:.1f} ms -> {doc['ratio']:.0f}x")
    return _write("gradient", doc)


def bench_lasa():
    """The full LASA protocol (26 shapes), as ``dspolicy benchmark lasa``."""
    from dspolicy.evaluate import lasa_benchmark as lb

    def progress(i, n, name, row):
        print(f"  [{i + 1:2d}/{n}] {name:18s} rmse {row['rmse_train']:.2f}/{row['rmse_test']:.2f} "
              f"conv {row['converged_fraction']:.2f} {row['fit_seconds']:.2f} s", flush=True)

    t0 = time.perf_counter()
    doc = lb.run(progress=progress)
    doc["wall_seconds"] = time.perf_counter() - t0
    s = doc["summary"]
    print(f"lasa: rmse {s['rmse_train_mean']:.2f}/{s['rmse_test_mean']:.2f} (published SEDS 3.58/6.34), "
          f"median fit {s['fit_seconds_median']:.2f} s")
    return _write("lasa", doc)


def bench_rollouts():
    """Batched JAX rollouts vs a numpy time loop, and a full paper-sized learning run."""
    sys.path.insert(0, HERE)
    import bench_rollouts

    doc = bench_rollouts.run()
    print(f"rollouts: numpy loop {doc['numpy_loop_ms']:.1f} ms, dspolicy {doc['dspolicy_ms']:.2f} ms -> "
          f"{doc['ratio']:.0f}x; paper-sized run {doc['paper_run_seconds']:.2f} s")
    return _write("rollouts", doc)


def bench_runtime():
    """The NumPy runtime of the field (one state, K = 10, d = 3) against ``predict``, for 1 kHz control."""
    sys.path.insert(0, HERE)
    import bench_runtime

    doc = bench_runtime.run()
    print(bench_runtime.summary(doc))
    return _write("runtime", doc)


def _script(name, module, func="run"):
    """Run ``func()`` of the benchmark script ``benchmarks/<module>.py`` and write its JSON as ``name``."""
    import importlib

    sys.path.insert(0, HERE)
    return _write(name, getattr(importlib.import_module(module), func)())


def _engine_summary(doc):
    small = doc.get("small")
    if small and doc.get("large"):
        print(f"compare, {small['jobs']} jobs: --jobs 1 {small['seconds_jobs1']:.1f} s, 1 worker "
              f"{small['seconds_1_worker']:.1f} s, --jobs 2 {small['seconds_jobs2']:.1f} s: "
              f"x{small['speedup_2_workers_vs_inline']:.2f} against --jobs 1, x{small['speedup_2_vs_1_worker']:.2f} "
              f"against 1 worker")
    print(f"compare, {doc['jobs']} jobs: --jobs 1 {doc['seconds_jobs1']:.1f} s, 1 worker {doc['seconds_1_worker']:.1f} s, "
          f"--jobs 2 {doc['seconds_jobs2']:.1f} s (cluster start {doc['cluster_start_seconds']:.1f} s): "
          f"x{doc['speedup_2_workers_vs_inline']:.2f} against --jobs 1, x{doc['speedup_2_vs_1_worker']:.2f} against "
          f"1 worker, load {doc['load_average_1min']:.1f} on {doc['cpus']} cores")
    if doc.get("command"):
        c = doc["command"]
        print(f"dspolicy compare, {doc['jobs']} jobs, the whole command: --jobs 1 {c['seconds_jobs1']:.1f} s, "
              f"--jobs 2 {c['seconds_jobs2']:.1f} s: x{c['speedup_jobs2_vs_jobs1']:.2f}")
    return doc


def bench_arm_engine():
    """The arm's rollouts on 1 worker against 2, and improve --jobs 1 against --jobs 2 (docs/cluster.md)."""
    sys.path.insert(0, HERE)
    import bench_arm_engine

    doc = _write("arm_engine", bench_arm_engine.run())
    print(bench_arm_engine.summary(doc))
    return doc


BENCHMARKS = {
    "gradient": bench_gradient,
    "rollouts": bench_rollouts,
    # f(x) for one state in a control loop: model.runtime() against predict (target <= 20 us per call)
    "runtime": bench_runtime,
    "lasa": bench_lasa,
    # XNES against pycma on COCO/BBOB (ERT table, docs/benchmarks.md)
    "coco": lambda: _script("coco", "bench_coco"),
    # real-time factor of the simulated Panda with the 1 kHz impedance controller (one core)
    "robot": lambda: _script("robot", "bench_robot"),
    # the stiffness-learning experiment on the point mass (docs/stiffness.md)
    "stiffness": lambda: _script("stiffness", "bench_stiffness", "full"),
    # the bucket reach (imitated, improved, new goal) on the simulated Panda (docs/robot.md)
    "panda_bucket": lambda: _script("panda_bucket", "bench_panda_bucket"),
    # the bucket learned with rollouts on the simulated Panda, warm-started from the sphere model (docs/robot.md)
    "arm_bucket": lambda: _script("arm_bucket", "bench_arm_bucket"),
    # compare's jobs on 2 local Dask workers against 1 and against inline, in the same run (docs/cluster.md; x1.7)
    "engine": lambda: _engine_summary(_script("engine", "bench_engine")),
    # the arm's rollouts and a short arm learning run on 2 workers against 1 and inline (docs/cluster.md; x1.7)
    "arm_engine": bench_arm_engine,
    # StableDS on long demonstrations (7000 and 100,000 samples) against today's path (issue 13, docs/benchmarks.md)
    "scale": lambda: print(__import__("bench_scale").markdown(_script("scale", "bench_scale"))),
    # the untried ways in to a faster StableDS fit: fixed-weights statistics, a convex warm start of the A_k,
    # other initial weights, against today's initialisation (issue 13, docs/benchmarks.md, "Long demonstrations")
    "scale_ways": lambda: print(__import__("bench_ways").markdown(_script("scale_ways", "bench_ways"))),
    # the first fit of K = 40 on 7000 samples against the code when issue 13 was filed, in alternating pairs
    # (issue 13's target: x5.1; docs/benchmarks.md, "Long demonstrations")
    "first_fit": lambda: print(__import__("bench_first_fit").summary(_script("first_fit", "bench_first_fit"))),
    # the K that n_components="bic" picks on each LASA shape, against its cap (docs/benchmarks.md, "BIC on
    # trajectories")
    "bic": lambda: print(__import__("bench_bic").markdown(_script("bic", "bench_bic"))),
    # the learned stiffness policy on the simulated Panda against fixed stiffness (docs/stiffness.md)
    "panda_stiffness": lambda: _script("panda_stiffness", "bench_panda_stiffness"),
    # the stiffness task learned with rollouts on the simulated Panda, cold and warm (docs/robot.md)
    "arm_stiffness": lambda: _script("arm_stiffness", "bench_arm_stiffness"),
}

if __name__ == "__main__":
    names = sys.argv[1:] or list(BENCHMARKS)
    for name in names:
        if name not in BENCHMARKS:
            sys.exit(f"unknown benchmark {name!r}; choose from {sorted(BENCHMARKS)}")
        BENCHMARKS[name]()
