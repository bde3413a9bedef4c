"""Batched rollouts: dspolicy's compiled JAX scan vs. a plain numpy time loop.

Paper size (Section VI-A): a population of 10 policies, 1000 Euler steps,
K = 5 components in d = 3, one start state, one spherical obstacle on the
nominal path.  The baseline, measured in the same run, is what one writes
without JAX: a Python loop over the 1000 steps, vectorized over the
population with numpy, computing the same log-sum-exp weights, velocity,
collision check and cost accumulators.  Both give the same costs (checked).

Also reported: compile time, scaling in n_steps, population and K, the cost
of keeping the imitated DS's speed (``speed = "imitated"`` against
``"free"``, the same population, timed alternately) and of a speed limit
(``max_speed``, docs/method.md, section 2.8, timed with them), and
``paper_run_seconds``, a complete learning run (200 updates x 10 rollouts,
xNES with stability-preserving repair) timed end to end, JIT compile included.

    python benchmarks/bench_rollouts.py     # prints, writes benchmarks/results/rollouts.json
"""

from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from dspolicy._io import write_json  # noqa: E402
from dspolicy._jax import jax  # noqa: E402
from dspolicy.data import make_synthetic  # noqa: E402
from dspolicy.improve.obstacles import Sphere  # noqa: E402
from dspolicy.improve.policy import DSPolicy  # noqa: E402
from dspolicy.improve.rollout import DEFAULT_UNROLL, Rollouts  # noqa: E402
from dspolicy.learn.stability import project as project_stable  # noqa: E402

DT = 0.01
EPS = 1e-3


# --- a StableDS-like policy on synthetic 3-D data -----------------------------------

def make_policy(K=5, d=3, seed=0):
    """Weights at K points along the synthetic demos, ``A_k`` by least squares, projected onto (41)."""
    demos = make_synthetic(n_demos=5, n_steps=200, d=d, seed=seed)
    X, Xd = demos.stacked()
    xg = demos.goal
    scale = float(np.sqrt(np.mean(np.sum((X - xg) ** 2, axis=1))))
    idx = np.linspace(0, demos.positions.shape[1] - 1, K + 1).astype(int)[:-1]
    means = demos.positions[:, idx].mean(axis=0)
    covs = np.stack([(0.3 * scale) ** 2 * np.eye(d)] * K)
    pol = DSPolicy(np.full(K, 1.0 / K), means, covs, -np.stack([np.eye(d)] * K), xg, eps=EPS)
    W = pol.weights(X)
    Phi = (W[:, :, None] * (X - xg)[:, None, :]).reshape(len(X), K * d)
    # ridge least squares, shrunk toward -I: A_k stays moderate where a component has few samples
    lam = 1e-2 * np.trace(Phi.T @ Phi) / (K * d)
    prior = np.tile(-np.eye(d), (K, 1))  # (K d, d), coefficient layout of Phi
    coef = np.linalg.solve(Phi.T @ Phi + lam * np.eye(K * d), Phi.T @ Xd + lam * prior)
    A = project_stable(coef.reshape(K, d, d).transpose(0, 2, 1), EPS, 0.05)
    pol = DSPolicy(np.full(K, 1.0 / K), means, covs, A, xg, eps=EPS)
    return pol, demos.positions[0, 0]


def make_task(pol, x0, n_steps=1000):
    """One start, a sphere on the nominal path (at a third of it), the cost (62)."""
    ro = Rollouts(pol, x0[None], dt=DT, n_steps=n_steps)
    path = ro.trajectories(pol.theta0)[0, 0]
    centre = path[min(len(path) - 1, 60)]
    radius = 0.15 * float(np.linalg.norm(x0 - pol.attractor))
    return [Sphere(centre, radius)]


# --- the numpy baseline --------------------------------------------------------------

def numpy_rollouts(pol, theta, x0, obstacles, n_steps, weights, penalty):
    """Same rollouts and cost accumulators as dspolicy, in a numpy loop over time.

    Returns the total cost per population member (P,) and the final states (P, d).
    """
    A = pol.to_A(theta)  # (P, K, d, d)
    L = np.linalg.cholesky(pol.covariances_x)
    prec = np.linalg.inv(L)  # S_k^-1 = P_k^T P_k
    c = np.log(pol.priors) + np.sum(np.log(np.diagonal(prec, axis1=1, axis2=2)), axis=1)
    pmu = np.einsum("kij,kj->ki", prec, pol.means_x)
    xg = pol.attractor
    P = A.shape[0]
    x = np.tile(x0, (P, 1))
    centres = np.stack([o.center for o in obstacles])
    radii = np.array([o.radius for o in obstacles])

    def field(x):
        z = np.einsum("kij,nj->nki", prec, x) - pmu
        logp = c - 0.5 * np.einsum("nki,nki->nk", z, z)
        logp -= logp.max(axis=1, keepdims=True)
        w = np.exp(logp)
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("nk,nkij,nj->ni", w, A, x - xg)

    def hit(x):
        return np.any(np.linalg.norm(x[:, None, :] - centres, axis=2) - radii < 0, axis=1)

    alive = ~hit(x)
    vprev = field(x)
    acc = np.zeros(P)
    vel = np.zeros(P)
    ctrl = np.zeros(P)
    steps = np.zeros(P)
    for _ in range(n_steps):
        v = field(x)
        dv = v - vprev
        s2 = np.einsum("ni,ni->n", v, v)
        acc += np.where(alive, np.sqrt(np.einsum("ni,ni->n", dv, dv)), 0.0)
        vel += np.where(alive, np.sqrt(s2), 0.0)
        ctrl += np.where(alive, 0.5 * s2, 0.0)
        steps += alive
        x = np.where(alive[:, None], x + DT * v, x)
        alive &= ~hit(x)
        vprev = v
    collided = ~alive
    coll = np.where(collided, penalty * (1.0 + (n_steps - steps) / n_steps), 0.0)
    w = weights
    total = (w.terminal * np.sum((xg - x) ** 2, axis=1) + w.acceleration * acc * DT + w.velocity * vel * DT
             + w.control * ctrl * DT + w.collision * coll)
    return total, x


# --- timing helpers ------------------------------------------------------------------

def _times_ms(fn, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * np.array(ts)


def _median_ms(fn, n):
    return float(np.median(_times_ms(fn, n)))


def _population(pol, P, seed=0, sigma=0.3):
    rng = np.random.default_rng(seed)
    X, _ = pol.repair(pol.theta0, pol.theta0 + sigma * rng.standard_normal((P, pol.n_params)))
    return X


def time_both(pol, x0, obstacles, P, n_steps, n_numpy=3, n_jax=30, unroll=DEFAULT_UNROLL, cold=False):
    """(numpy_ms, dspolicy_ms, compile_s, max relative difference of the totals).

    ``cold``: clear JAX's caches first, so that ``compile_s`` is a real compile.
    """
    if cold:
        jax.clear_caches()
    ro = Rollouts(pol, x0[None], dt=DT, n_steps=n_steps, obstacles=obstacles, unroll=unroll)
    X = _population(pol, P)
    t0 = time.perf_counter()
    res = ro.evaluate(X)
    first = time.perf_counter() - t0
    jax_ms = _median_ms(lambda: ro.evaluate(X), n_jax)
    ref_total, ref_final = numpy_rollouts(pol, X, x0, obstacles, n_steps, ro.weights, ro.collision_penalty)
    np_ms = _median_ms(lambda: numpy_rollouts(pol, X, x0, obstacles, n_steps, ro.weights, ro.collision_penalty),
                       n_numpy)
    diff = float(np.max(np.abs(res.total - ref_total) / np.maximum(1e-12, np.abs(ref_total))))
    if diff > 1e-8:
        print(f"warning: numpy baseline and dspolicy differ by {diff:.2g} (relative) on some cost", file=sys.stderr)
    return np_ms, jax_ms, first - jax_ms / 1e3, diff


def speed_overhead(pol, x0, obstacles, n=30, P=10, n_steps=1000):
    """Rollouts of a speed-keeping policy (docs/method.md, section 3.10) and of a speed-limited one (section
    2.8) against the same policy of free speed.

    The two are timed alternately (medians of ``n`` each), so that a load change hits both.
    """
    kept = DSPolicy(pol.priors, pol.means_x, pol.covariances_x, pol.A0, pol.attractor, eps=EPS, speed="imitated")
    # the speed limit of section 2.8, at half the policy's initial speed at the start (so that it binds)
    v_max = 0.5 * float(np.linalg.norm(pol.velocity(pol.theta0, x0[None])))
    limited = DSPolicy(pol.priors, pol.means_x, pol.covariances_x, pol.A0, pol.attractor, eps=EPS, max_speed=v_max)
    X = _population(pol, P)
    ros = [Rollouts(p, x0[None], dt=DT, n_steps=n_steps, obstacles=obstacles) for p in (pol, kept, limited)]
    for ro in ros:
        ro.evaluate(X)  # compile
    times = [[], [], []]
    for _ in range(n):
        for i, ro in enumerate(ros):
            t0 = time.perf_counter()
            ro.evaluate(X)
            times[i].append(1e3 * (time.perf_counter() - t0))
    free_ms, kept_ms, lim_ms = (float(np.median(t)) for t in times)
    return {"speed_free_ms": free_ms, "speed_imitated_ms": kept_ms, "speed_overhead_ratio": kept_ms / free_ms,
            "speed_limited_ms": lim_ms, "speed_limit_overhead_ratio": lim_ms / free_ms}


def _minima(pol, x0, obstacles, n):
    """Best-of-n times (robust to a loaded machine), and the compiled kernel alone.

    ``kernel_ms`` calls the jitted function directly (a private name, for
    this benchmark only): the rest of ``dspolicy_ms`` is the Python around it
    (parameter maps, the stability check (41), the result's dicts).
    """
    ro = Rollouts(pol, x0[None], dt=DT, n_steps=1000, obstacles=obstacles)
    X = _population(pol, 10)
    ro.evaluate(X)
    args = ro._thetas(X)  # the parameter maps, outside the kernel's timing
    np_t, ev_t, k_t = [], [], []
    for _ in range(n):  # interleaved, so that both see the same load
        np_t.append(_times_ms(lambda: numpy_rollouts(pol, X, x0, obstacles, 1000, ro.weights,
                                                     ro.collision_penalty), 1)[0])
        ev_t.append(_times_ms(lambda: ro.evaluate(X), 10).min())
        k_t.append(_times_ms(lambda: jax.block_until_ready(ro._kernel(*args, 1.0)), 10).min())
    return {"numpy_loop_ms_min": min(np_t), "dspolicy_ms_min": min(ev_t), "kernel_ms_min": min(k_t),
            "ratio_of_minima": min(np_t) / min(ev_t)}


# --- the full learning run -----------------------------------------------------------

class _InlineXNES:
    """Minimal xNES (docs/method.md, section 3.5) with repaired-noise updates; used only if dspolicy.optim is absent."""

    def __init__(self, x0, sigma0, popsize, seed=0):
        self.m = len(x0)
        self.mean = np.array(x0, float)
        self.sigma = float(sigma0)
        self.B = np.eye(self.m)
        self.l = popsize
        self.rng = np.random.default_rng(seed)
        self.eta = (9 + 3 * np.log(self.m)) / (5 * self.m * np.sqrt(self.m))
        w = np.maximum(0.0, np.log(popsize / 2 + 1) - np.log(np.arange(1, popsize + 1)))
        self.u = w / w.sum() - 1.0 / popsize

    def ask(self):
        s = self.rng.standard_normal((self.l, self.m))
        return self.mean + self.sigma * s @ self.B.T

    def tell(self, X, f):
        s = np.linalg.solve(self.sigma * self.B, (np.asarray(X) - self.mean).T).T  # the applied noise
        order = np.argsort(f, kind="stable")
        s = s[order]
        G_d = self.u @ s
        G_M = np.einsum("i,ij,ik->jk", self.u, s, s) - self.u.sum() * np.eye(self.m)
        G_s = np.trace(G_M) / self.m
        G_B = G_M - G_s * np.eye(self.m)
        self.mean = self.mean + self.sigma * self.B @ G_d
        self.sigma *= np.exp(0.5 * self.eta * G_s)
        w, V = np.linalg.eigh(0.5 * self.eta * G_B)
        self.B = self.B @ (V * np.exp(w)) @ V.T


def paper_run(pol, x0, obstacles, n_updates=200, popsize=10, sigma0=0.3, seed=0):
    """200 updates x 10 rollouts of 1000 steps, compile included. Returns a dict."""
    try:
        from dspolicy.optim import XNES

        opt = XNES(pol.theta0, sigma0, popsize=popsize, seed=seed)
        which = "dspolicy.optim.XNES"
    except Exception:  # noqa: BLE001 - the optimizer package may not exist yet
        opt = _InlineXNES(pol.theta0, sigma0, popsize, seed)
        which = "inline xNES"
    jax.clear_caches()
    t0 = time.perf_counter()
    ro = Rollouts(pol, x0[None], dt=DT, n_steps=1000, obstacles=obstacles)
    first = ro.evaluate(np.tile(pol.theta0, (popsize, 1)))  # same shape as the loop: one compile
    t_first = time.perf_counter() - t0
    n_unstable = n_shaped = 0
    best = float(first.total[0])
    t_eval = t_repair = t_opt = 0.0
    for _ in range(n_updates):
        t1 = time.perf_counter()
        X = opt.ask()
        t2 = time.perf_counter()
        X, info = pol.repair(opt.mean, X)
        t3 = time.perf_counter()
        res = ro.evaluate(X)
        t4 = time.perf_counter()
        n_unstable += res.n_unstable
        n_shaped += int(round(info["shaped_fraction"] * len(X)))
        best = min(best, float(np.min(res.total)))
        opt.tell(X, res.total)
        opt.mean = pol.project_mean(opt.mean)
        t5 = time.perf_counter()
        t_opt += (t2 - t1) + (t5 - t4)
        t_repair += t3 - t2
        t_eval += t4 - t3
    final = ro.evaluate(np.tile(opt.mean, (popsize, 1)))
    seconds = time.perf_counter() - t0
    return {"paper_run_seconds": seconds, "paper_run_breakdown": {
                "first_evaluate_with_compile": t_first, "evaluate": t_eval, "repair": t_repair,
                "optimizer_and_projection": t_opt},
            "optimizer": which, "updates": n_updates, "popsize": popsize,
            "initial_cost": float(first.total[0]), "initial_collided": bool(first.collided[0, 0]),
            "final_mean_cost": float(final.total[0]), "final_mean_collided": bool(final.collided[0, 0]),
            "best_cost": best, "unstable_evaluated": n_unstable, "shaped_samples": n_shaped}


# --- main ----------------------------------------------------------------------------

def run(quick=False):
    """Run the benchmark and return its results as a dict (see the module docstring).

    numpy's BLAS is limited to one thread (threadpoolctl, where installed): the
    matrices here are tiny, and on a loaded machine a multithreaded OpenBLAS
    can turn a 45 x 45 SVD from 0.5 ms into 40 ms.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        return _run(quick)
    with threadpool_limits(1):
        return _run(quick)


def _run(quick):
    pol, x0 = make_policy(5, 3)
    obstacles = make_task(pol, x0)
    doc = {"paper_size": {"population": 10, "n_steps": 1000, "K": 5, "d": 3, "starts": 1,
                          "obstacles": len(obstacles), "dt": DT, "unroll": DEFAULT_UNROLL}}
    # the full learning run first, from cold caches
    doc.update(paper_run(pol, x0, obstacles, n_updates=20 if quick else 200))
    chart = DSPolicy(pol.priors, pol.means_x, pol.covariances_x, pol.A0, pol.attractor, mode="chart", eps=EPS)
    doc["chart_mode_run"] = paper_run(chart, x0, obstacles, n_updates=20 if quick else 200)
    np_ms, jax_ms, comp, diff = time_both(pol, x0, obstacles, 10, 1000, n_numpy=2 if quick else 5,
                                          cold=True)
    doc.update({"numpy_loop_ms": np_ms, "dspolicy_ms": jax_ms, "ratio": np_ms / jax_ms, "compile_seconds": comp,
                "max_relative_cost_difference": diff})
    doc.update(_minima(pol, x0, obstacles, n=3 if quick else 10))
    doc.update(speed_overhead(pol, x0, obstacles, n=5 if quick else 30))
    reps = 1 if quick else 3
    doc["scaling_n_steps"] = []
    for T in (250, 500, 1000, 2000):
        a, b, _, _ = time_both(pol, x0, obstacles, 10, T, n_numpy=reps)
        doc["scaling_n_steps"].append({"n_steps": T, "numpy_loop_ms": a, "dspolicy_ms": b, "ratio": a / b})
    doc["scaling_population"] = []
    for P in (5, 10, 20, 50):
        a, b, _, _ = time_both(pol, x0, obstacles, P, 1000, n_numpy=reps)
        doc["scaling_population"].append({"population": P, "numpy_loop_ms": a, "dspolicy_ms": b, "ratio": a / b})
    doc["scaling_K"] = []
    for K in (2, 5, 10):
        polK, x0K = make_policy(K, 3)
        a, b, _, _ = time_both(polK, x0K, make_task(polK, x0K), 10, 1000, n_numpy=reps)
        doc["scaling_K"].append({"K": K, "numpy_loop_ms": a, "dspolicy_ms": b, "ratio": a / b})
    doc["scaling_unroll"] = []
    for u in (1, 4, 8, 16):
        _, b, c, _ = time_both(pol, x0, obstacles, 10, 1000, n_numpy=1, unroll=u, cold=True)
        doc["scaling_unroll"].append({"unroll": u, "dspolicy_ms": b, "compile_seconds": c})
    doc["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform(),
                      "jax": jax.__version__, "load_average": list(os.getloadavg())}
    return doc


def _print(doc):
    print(f"rollouts (P=10, T=1000, K=5, d=3): numpy loop {doc['numpy_loop_ms']:.1f} ms, "
          f"dspolicy {doc['dspolicy_ms']:.2f} ms -> {doc['ratio']:.0f}x (compile {doc['compile_seconds']:.2f} s)")
    print(f"  best of n: numpy {doc['numpy_loop_ms_min']:.1f} ms, dspolicy {doc['dspolicy_ms_min']:.2f} ms "
          f"(kernel {doc['kernel_ms_min']:.2f} ms) -> {doc['ratio_of_minima']:.0f}x")
    print(f"  speed kept (docs/method.md 3.10): {doc['speed_imitated_ms']:.2f} ms against "
          f"{doc['speed_free_ms']:.2f} ms free -> x{doc['speed_overhead_ratio']:.2f}")
    print(f"  speed limit (docs/method.md 2.8): {doc['speed_limited_ms']:.2f} ms -> "
          f"x{doc['speed_limit_overhead_ratio']:.2f}")
    print(f"paper run ({doc['updates']} x {doc['popsize']} rollouts, {doc['optimizer']}): "
          f"{doc['paper_run_seconds']:.2f} s, cost {doc['initial_cost']:.4g} -> {doc['final_mean_cost']:.4g}, "
          f"unstable evaluated {doc['unstable_evaluated']}")
    print("  breakdown: " + ", ".join(f"{k} {v:.2f} s" for k, v in doc["paper_run_breakdown"].items()))
    c = doc["chart_mode_run"]
    print(f"  same run in chart mode: {c['paper_run_seconds']:.2f} s, cost {c['initial_cost']:.4g} -> "
          f"{c['final_mean_cost']:.4g}, unstable evaluated {c['unstable_evaluated']}")
    for key, col in (("scaling_n_steps", "n_steps"), ("scaling_population", "population"), ("scaling_K", "K")):
        row = ", ".join(f"{r[col]}: {r['dspolicy_ms']:.2f}/{r['numpy_loop_ms']:.0f} ms" for r in doc[key])
        print(f"  {col:10s} (dspolicy/numpy) {row}")
    row = ", ".join(f"{r['unroll']}: {r['dspolicy_ms']:.2f} ms ({r['compile_seconds']:.2f} s)"
                    for r in doc["scaling_unroll"])
    print(f"  unroll     {row}")


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    result = run(quick="--quick" in sys.argv)
    _print(result)
    path = write_json(os.path.join(HERE, "results", "rollouts.json"), {"benchmark": "rollouts", **result})
    print(f"wrote {os.path.relpath(path)}")
