"""The three untried ways in to a faster ``StableDS`` fit (issue 13), measured: docs/benchmarks.md, "Long demonstrations".

1. **Per-component sufficient statistics.**  With the weights ``W`` (n, K) fixed, the mse objective is a
   quadratic in the ``A_k``.  With ``Phi_n = [W_n1 z_n; ...; W_nK z_n]`` (K d) and ``coef`` (K d, d) the
   stacked ``A_k^T``::

       sum_n |zdot_n - sum_k W_nk A_k z_n|^2 = S - 2 <coef, B> + <coef, G coef>
       S = sum_n |zdot_n|^2,  B = sum_n Phi_n zdot_n^T  (block k: C_k^T, C_k = sum_n W_nk zdot_n z_n^T),
       G = sum_n Phi_n Phi_n^T  (block (k, l): G_kl = sum_n W_nk W_nl z_n z_n^T)

   (the same normal equations as ``stable._least_squares_A``).  Measured: value and gradient through the
   statistics against the per-point sum (relative error), the compiled JAX time of each (interleaved
   repetitions, ratio), the one-off cost of building ``G, B``, and the real objective's evaluation for scale.
2. **A convex warm start.**  With ``W`` fixed, ``min_A`` of the same quadratic (plus the initialisation's
   ridge) subject to ``A_k + A_k^T <= -(eps + 2 slack) I`` is convex; solved by accelerated projected gradient
   (FISTA with adaptive restart; ``stability.project`` is the exact projection, block by block) and checked
   against L-BFGS in the stable chart.  It replaces today's least squares then projection as the initial
   ``A_k`` (same weights, same ``slack``); ``today+qp/250`` is the same with ``max_iter=250`` (the iterations
   it saves, spent).  After every GShape fit (mse), the "fixed-W gap at the end": how much the exact A-step
   with the final model's weights (the QP on all samples, margin ``eps_``) would still lower the objective,
   relative: what an alternating step could add at the end.
3. **Other initial weights**: EM on positions only; ``K`` equal segments of each demonstration (restart 0:
   equal arc length, restart 1: equal time; means and covariances of the pooled segments, as SEDS-style
   initialisations do); the same segments refined by EM on ``[z; zdot]`` (instead of k-means++).

Every variant replaces ``stable._initial_params`` inside this script only (monkeypatched, restored after);
the rest is the library's fit as it is.  A traced ``scipy.optimize.minimize`` records each L-BFGS run's
initial value and its value after every iteration.  Cases: GShape 7000 samples at K = 40 and its 100,002-sample
resampling (``bench_scale.data``) at K = 20, both with ``max_samples=2000`` (2 restarts x 400 iterations on the
subsample, then 50 on all samples), seeds 0-4; and LASA shapes under the ds-opt protocol
(``lasa_benchmark.default_model``: objective ``"rmse"``, K = 10, 1 restart, the convergence check), seeds 0-3.
The segment variants are deterministic and run once (seed 0).  ``--quick``: seed 0 and two LASA shapes, nothing written.
"Iterations to today's" is the first iteration at which a variant's restart (on the subsample; for LASA its
first L-BFGS run) reaches the best final restart value of today's fit with the same seed.

    python benchmarks/bench_ways.py [--quick]     # prints, writes benchmarks/results/scale_ways.json
    python benchmarks/run.py scale_ways           # the same
"""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for p in (ROOT, HERE):
    if p not in sys.path:
        sys.path.insert(0, p)

import scipy.optimize  # noqa: E402

from dspolicy._jax import jax, jnp, to_device  # noqa: E402
from dspolicy.learn import objective as obj  # noqa: E402
from dspolicy.learn import stability, stable  # noqa: E402
from dspolicy.learn.gmm import GMM, _m_step  # noqa: E402
from dspolicy.learn.objective import packed_from_cov  # noqa: E402

MAX_SAMPLES = 2000
RIDGE = 1e-6  # stable._least_squares_A's
VARIANTS = ("today", "today+qp", "today+qp/250", "em_pos", "em_pos+qp", "segments", "segments+qp", "segments>em+qp")
LASA_SHAPES = ("Sharpc", "NShape", "heee", "Snake", "Sshape")

# --- 1. the statistics ---------------------------------------------------------------------------------------


def statistics(W, z, zdot):
    """``G`` (K d, K d), ``B`` (K d, d), ``S`` of the fixed-weights quadratic (module docstring)."""
    n, K = W.shape
    Phi = (W[:, :, None] * z[:, None, :]).reshape(n, K * z.shape[1])
    return Phi.T @ Phi, Phi.T @ zdot, float(np.sum(zdot**2))


def coef_of(A):
    return np.swapaxes(A, 1, 2).reshape(-1, A.shape[1])


def A_of(coef, d):
    return np.swapaxes(coef.reshape(-1, d, d), 1, 2)


def _pointwise_loss(A, W, z, zdot):
    return jnp.sum((zdot - jnp.einsum("nk,kij,nj->ni", W, A, z)) ** 2)


def _stats_loss(A, G, B, S):
    c = jnp.swapaxes(A, 1, 2).reshape(-1, A.shape[1])
    return S - 2.0 * jnp.sum(c * B) + jnp.sum(c * (G @ c))


pointwise_vg = jax.jit(jax.value_and_grad(_pointwise_loss))
stats_vg = jax.jit(jax.value_and_grad(_stats_loss))


def _timed(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        jax.block_until_ready(fn())
    return (time.perf_counter() - t0) / n


def measure_statistics(name, K, W, z, zdot, A, full_eval, reps):
    """Part 1 on one case: agreement, and interleaved compiled timings (median over ``reps`` rounds)."""
    Wj, zj, zdj, Aj = (to_device(a) for a in (W, z, zdot, A))
    builds = []
    for _ in range(3):
        t0 = time.perf_counter()
        G, B, S = statistics(W, z, zdot)
        builds.append(time.perf_counter() - t0)
    Gj, Bj = to_device(G), to_device(B)
    (v1, g1), (v2, g2) = pointwise_vg(Aj, Wj, zj, zdj), stats_vg(Aj, Gj, Bj, S)  # compiles both
    g1, g2 = np.asarray(g1), np.asarray(g2)
    t_pp, t_st, t_full = [], [], []
    n_pp = max(3, int(2e6 // z.shape[0]))
    for _ in range(reps):
        t_pp.append(_timed(lambda: pointwise_vg(Aj, Wj, zj, zdj), n_pp))
        t_st.append(_timed(lambda: stats_vg(Aj, Gj, Bj, S), 200))
        t_full.append(_timed(full_eval, max(3, n_pp // 4)))
    med = {k: float(np.median(v)) for k, v in (("pp", t_pp), ("st", t_st), ("full", t_full))}
    return {"case": name, "K": K, "n_samples": int(z.shape[0]),
            "value_rel_err": float(abs(float(v1) - float(v2)) / abs(float(v1))),
            "grad_rel_err": float(np.max(np.abs(g1 - g2)) / np.max(np.abs(g1))),
            "pointwise_ms": 1e3 * med["pp"], "statistics_ms": 1e3 * med["st"], "ratio": med["pp"] / med["st"],
            "build_ms": 1e3 * float(np.median(builds)), "full_objective_ms": 1e3 * med["full"],
            "load": os.getloadavg()[0]}


# --- 2. the convex warm start --------------------------------------------------------------------------------


def _ridged(G):
    G = G.copy()
    G.flat[:: G.shape[0] + 1] += RIDGE * (np.trace(G) / G.shape[0] + 1e-12)
    return G


def solve_qp(G, B, A0, margin, max_iter=5000, tol=1e-10):
    """``min <c, G c> - 2 <c, B>`` over ``A_k + A_k^T <= -margin I`` (G ridged), FISTA from ``A0``.

    In the variables ``Y_k = sqrt(D_k) A_k`` (``D_k`` the largest eigenvalue of the block ``G_kk``): a scalar
    per block keeps the projection exact (``sqrt(D_k)`` times ``stability.project`` of ``A_k``) and
    removes the spread of the components' masses from the conditioning.  Adaptive restart (O'Donoghue and
    Candes) when the objective goes up; stops when a step moves the iterate by less than ``tol`` relative,
    or when a step without momentum goes up (round-off).
    Returns ``(A, iterations)``.
    """
    d = A0.shape[1]
    K = A0.shape[0]
    D = np.sqrt(np.array([np.linalg.eigvalsh(G[k * d:(k + 1) * d, k * d:(k + 1) * d])[-1] for k in range(K)]))
    s = np.repeat(1.0 / D, d)[:, None]  # coef = s * y
    Gs, Bs = s * G * s.T, s * B
    Lip = 2.0 * float(np.linalg.eigvalsh(Gs)[-1])
    f = lambda c: float(np.sum(c * (Gs @ c)) - 2.0 * np.sum(c * Bs))  # noqa: E731
    proj = lambda c: coef_of(stability.project(A_of(c * s, d), margin, 0.0)) / s  # the set is a cone: exact  # noqa: E731
    x = proj(coef_of(A0) / s)
    y, t, fx = x.copy(), 1.0, f(x)
    for it in range(1, max_iter + 1):
        x_new = proj(y - (2.0 * (Gs @ y) - 2.0 * Bs) / Lip)
        f_new = f(x_new)
        if f_new > fx:  # restart the momentum; a plain projected gradient step that goes up: converged (round-off)
            if t == 1.0:
                break
            y, t = x.copy(), 1.0
            continue
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        moved = np.linalg.norm(x_new - x) / (np.linalg.norm(x) + 1e-300)
        y, x, t, fx = x_new + ((t - 1.0) / t_new) * (x_new - x), x_new, t_new, f_new
        if moved < tol:
            break
    return A_of(s * x, d), it


def qp_value(A, G, B, S):
    c = coef_of(A)
    return float(S + np.sum(c * (G @ c)) - 2.0 * np.sum(c * B)) / S


def solve_qp_chart(G, B, S, A0, margin):
    """The same problem by L-BFGS in the stable chart (the check): ``A = -(L L^T + margin/2 I) + (N - N^T)``."""
    L0, N0 = stability.chart_from_A(A0, margin, slack=1e-6 * margin)
    Gj, Bj = to_device(G), to_device(B)

    def loss(theta):
        A = stability.A_from_chart(theta[: L0.size].reshape(L0.shape), theta[L0.size:].reshape(N0.shape), margin, jnp)
        c = jnp.swapaxes(A, 1, 2).reshape(-1, A.shape[1])
        return (S + jnp.sum(c * (Gj @ c)) - 2.0 * jnp.sum(c * Bj)) / S

    vg = jax.jit(jax.value_and_grad(loss))
    res = scipy.optimize.minimize(lambda t: tuple(np.asarray(a, float) for a in vg(t)), np.concatenate(
        [L0.ravel(), N0.ravel()]), jac=True, method="L-BFGS-B", options={"maxiter": 20000, "gtol": 1e-14,
                                                                        "ftol": 1e-16})
    return float(res.fun), int(res.nit)


# --- 3. the initial weights, and the initialisation of each variant ------------------------------------------


def _segment_labels(n, demo_shape):
    """Demonstration and time step of each of the fit's ``n`` samples (every stride-th of the stacked demos)."""
    n_demos, T = demo_shape
    N = n_demos * T
    stride = next(s for s in range(1, N + 1) if -(-N // s) == n)
    idx = np.arange(n) * stride
    return idx // T, idx % T


def segment_weights(z, demo_shape, K, how):
    """Hard responsibilities (n, K): K equal pieces of each demonstration, by arc length or by time."""
    demo, t = _segment_labels(z.shape[0], demo_shape)
    frac = np.zeros(z.shape[0])
    for j in np.unique(demo):
        sel = np.flatnonzero(demo == j)
        if how == "time":
            s = t[sel].astype(float)
        else:
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(z[sel], axis=0), axis=1))])
        frac[sel] = (s - s[0]) / max(s[-1] - s[0], 1e-300)
    lab = np.minimum((frac * K).astype(int), K - 1)
    resp = np.zeros((z.shape[0], K))
    resp[np.arange(z.shape[0]), lab] = 1.0
    return resp


def _mixture(variant, z, zdot, K, seed, restart, demo_shape):
    """``priors, means, covariances`` (of the joint or of positions) before the floor of ``min_std``."""
    d = z.shape[1]
    if variant.startswith("today"):
        g = GMM(n_components=K, reg_covar=1e-4, random_state=seed).fit(np.hstack([z, zdot]))
        return g.priors_, g.means_[:, :d], g.covariances_[:, :d, :d]
    if variant.startswith("em_pos"):
        g = GMM(n_components=K, reg_covar=1e-4, random_state=seed).fit(z)
        return g.priors_, g.means_, g.covariances_
    resp = segment_weights(z, demo_shape, K, "arc" if restart == 0 else "time")
    if variant.startswith("segments>em"):
        pri, mu, cov = GMM(n_components=K, reg_covar=1e-4)._em(np.hstack([z, zdot]), resp)[:3]
        return pri, mu[:, :d], cov[:, :d, :d]
    return _m_step(z, resp, 1e-4)


def initial_params(variant, z, zdot, K, eps, min_std, seed, restart, demo_shape, info):
    """``stable._initial_params`` for ``variant`` (objectives "mse" and "rmse"); records timings in ``info``."""
    d = z.shape[1]
    t0 = time.perf_counter()
    priors, mu, S = _mixture(variant, z, zdot, K, seed, restart, demo_shape)
    S = S + min_std**2 * np.eye(d)
    Wn = GMM.from_params(priors, mu, S).predict_proba(z)
    A = stable._least_squares_A(Wn, z, zdot)
    slack = 1e-3 * np.median(np.abs(np.linalg.eigvals(A))) + 1e-9  # today's
    info["weights_s"] = time.perf_counter() - t0
    G, B, Ssum = statistics(Wn, z, zdot)
    Gr = _ridged(G)
    info["ls_project_qp"] = qp_value(stability.project(A, eps, slack), G, B, Ssum)
    if variant.endswith("+qp"):
        t1 = time.perf_counter()
        A, info["qp_iter"] = solve_qp(Gr, B, A, eps + 2 * slack)
        info["qp_s"] = time.perf_counter() - t1
        info["qp"] = qp_value(A, G, B, Ssum)
        info["qp_margin_check"] = float(np.max(stability.sym_eig_max(A)) + eps + 2 * slack)
    L, N = stability.chart_from_A(A, eps, slack=slack)
    info["init_s"] = time.perf_counter() - t0
    return {k: np.asarray(v, float) for k, v in
            {"logits": np.log(priors), "mu": mu, "P": packed_from_cov(S, min_std), "L": L, "N": N}.items()}


# --- tracing the fit -----------------------------------------------------------------------------------------

_TL = threading.local()


class Traced:
    """``stable._initial_params`` replaced by a variant's, and every L-BFGS run traced, inside a ``with``."""

    def __init__(self, variant, seed0, demo_shape):
        self.variant, self.seed0, self.demo_shape = variant, seed0, demo_shape
        self.runs, self.inits = [], {}

    def _init(self, z, zdot, K, eps, min_std, objective, seed, lyapunov="identity"):
        assert objective in ("mse", "rmse") and lyapunov == "identity", (objective, lyapunov)
        r = (seed - self.seed0) // 7919
        info = self.inits.setdefault(r, {})
        if self.variant == "today":  # the library's own, timed
            t0 = time.perf_counter()
            out = self._orig_init(z, zdot, K, eps, min_std, objective, seed, lyapunov)
            info["init_s"] = time.perf_counter() - t0
        else:
            out = initial_params(self.variant, z, zdot, K, eps, min_std, seed, r, self.demo_shape, info)
        _TL.tag = r
        return out

    def _minimize(self, fun, x0, *args, **kwargs):
        tag, _TL.tag = getattr(_TL, "tag", None), None
        values = []
        kwargs["callback"] = lambda intermediate_result: values.append(float(intermediate_result.fun))
        f0 = float(fun(x0)[0])
        res = self._orig_min(fun, x0, *args, **kwargs)
        self.runs.append({"restart": tag, "initial": f0, "final": float(res.fun), "nit": int(res.nit),
                          "values": values})
        return res

    def __enter__(self):
        self._orig_init, self._orig_min = stable._initial_params, scipy.optimize.minimize
        stable._initial_params, scipy.optimize.minimize = self._init, self._minimize
        return self

    def __exit__(self, *exc):
        stable._initial_params, scipy.optimize.minimize = self._orig_init, self._orig_min

    def restarts(self):
        return sorted((r for r in self.runs if r["restart"] is not None), key=lambda r: r["restart"])


def iterations_to(restarts, target):
    """First iteration (1-based, over the restarts) whose value is <= ``target``; None if never."""
    hits = [next((i + 1 for i, v in enumerate(r["values"]) if v <= target * (1 + 1e-12)), None) for r in restarts]
    hits = [h for h in hits if h is not None]
    return min(hits) if hits else None


def end_gap(model, z, zdot, goal, scale):
    """The fixed-weights step at the end of an mse fit: its objective through the statistics, and what the exact
    A-step (the QP with the model's weights and margin) would take off it, relative."""
    W = GMM.from_params(model.priors_, (model.means_x_ - goal) / scale, model.covariances_x_ / scale**2
                        ).predict_proba(z)
    G, B, S = statistics(W, z, zdot)
    A_qp, it = solve_qp(_ridged(G), B, model.A_, model.eps_)
    v_model = qp_value(model.A_, G, B, S)
    return {"end_objective_statistics": v_model, "end_gap": 1.0 - qp_value(A_qp, G, B, S) / v_model,
            "end_qp_iter": it}


def one_fit(variant, seed, make_model, X, Xdot, demo_shape, rmse_of):
    """One fit of ``variant`` ("init" or "init/max_iter") with seed ``seed``, traced."""
    base, _, max_iter = variant.partition("/")
    with Traced(base, seed, demo_shape) as tr:
        model = make_model(seed, **({"max_iter": int(max_iter)} if max_iter else {}))
        t0 = time.perf_counter()
        model.fit(X, Xdot)
        seconds = time.perf_counter() - t0
    rs = tr.restarts()
    return {"variant": variant, "seed": seed, "seconds": seconds, "objective": float(model.objective_value_),
            "restart_initial": [r["initial"] for r in rs], "restart_final": [r["final"] for r in rs],
            "restart_nit": [r["nit"] for r in rs], "restart_values": [r["values"] for r in rs],
            "n_iter": int(model.fit_info_["n_iter"]), "eps": model.fit_info_["eps"],
            "inits": [tr.inits[k] for k in sorted(tr.inits)], "stable": bool(model.check_stability().stable),
            **rmse_of(model)}


def run_case(case, K, X, Xdot, make_model, rmse_of, seeds, variants):
    demo_shape = X.positions.shape[:2] if hasattr(X, "positions") else X.shape[:2]
    rows = []
    for seed in seeds:
        for v in variants:
            if seed != seeds[0] and v.startswith("segments"):
                continue  # deterministic: the same fit for every seed
            r = one_fit(v, seed, make_model, X, Xdot, demo_shape, rmse_of)
            r["case"], r["K"] = case, K
            rows.append(r)
            today = next(t for t in rows if t["variant"] == "today" and t["seed"] == r["seed"])
            r["target"] = min(today["restart_final"])
            r["iterations_to_today"] = iterations_to([{"values": v} for v in r["restart_values"]], r["target"])
            print(f"  {case:10s} K={K:2d} {r['variant']:15s} seed {r['seed']} init {min(r['restart_initial']):.5f} "
                  f"restarts {' '.join(f'{v:.5f}' for v in r['restart_final'])} final {r['objective']:.5f} "
                  f"rmse {r['rmse_train']:.3f} to-today {r['iterations_to_today']} eps {r['eps'][-1]:g} "
                  f"gap {r.get('end_gap', float('nan')):.1e} {r['seconds']:.2f} s", flush=True)
    return rows


# --- the run -------------------------------------------------------------------------------------------------


def run(quick=False):
    import bench_scale

    from dspolicy.evaluate import lasa_benchmark as lb
    from dspolicy.evaluate.metrics import rmse

    seeds = (0,) if quick else tuple(range(5))
    load0, t0 = os.getloadavg(), time.perf_counter()
    doc = {"max_samples": MAX_SAMPLES, "seeds": seeds, "quick": quick, "variants": VARIANTS, "cpus": os.cpu_count(),
           "statistics": [], "qp_check": [], "fits": []}
    for case, K in (("gshape7000", 40), ("gshape100k", 20)):
        P, V = bench_scale.data(case)
        Xs, Vs = P.reshape(-1, P.shape[-1]), V.reshape(-1, V.shape[-1])
        goal = P[:, -1].mean(axis=0)
        scale = stable.rms_radius(Xs, goal)
        z, zdot = (Xs - goal) / scale, Vs / scale
        stride = -(-z.shape[0] // MAX_SAMPLES)
        info = {}
        init = initial_params("today", z[::stride], zdot[::stride], K, 1e-3, 0.05, 0, 0, P.shape[:2], info)
        ref = stable._initial_params(z[::stride], zdot[::stride], K, 1e-3, 0.05, "mse", 0)
        assert all(np.array_equal(init[k], ref[k]) for k in ref), "the script's today differs from the library's"
        # part 1: all samples, the weights of the initial model
        lp, mu, prec, A, _ = obj.unpack(init, 2, 1e-3, 0.05, np)
        W = stable.field.weights(z, stable.field.WeightParams(lp, mu, prec), np)
        ev = stable._evaluator(z, zdot, batch=-(-z.shape[0] // stride), n_batches=stride)
        theta, lay = obj.flatten(init), obj.layout(init)
        doc["statistics"].append(measure_statistics(case, K, W, z, zdot, A,
                                                    lambda: ev(theta, 1e-3, 0.05, "mse", 2, lay), 3 if quick else 7))
        print("  statistics", {k: v for k, v in doc["statistics"][-1].items() if k != "case"}, flush=True)
        # part 2's check: FISTA against L-BFGS in the chart, on the subsample's initial weights (seed 0)
        zs, zds = z[::stride], zdot[::stride]
        Ws = GMM.from_params(np.exp(lp), mu, np.linalg.inv(np.swapaxes(prec, 1, 2) @ prec)).predict_proba(zs)
        A_ls = stable._least_squares_A(Ws, zs, zds)
        slack = 1e-3 * np.median(np.abs(np.linalg.eigvals(A_ls))) + 1e-9
        G, B, S = statistics(Ws, zs, zds)
        t0 = time.perf_counter()
        A_qp, it = solve_qp(_ridged(G), B, A_ls, 1e-3 + 2 * slack)
        t_qp = time.perf_counter() - t0
        t0 = time.perf_counter()
        Gr = _ridged(G)
        v_chart, it_chart = solve_qp_chart(Gr, B, S, A_ls, 1e-3 + 2 * slack)
        ridge_term = lambda A: float(np.sum(coef_of(A) * ((Gr - G) @ coef_of(A)))) / S  # noqa: E731
        doc["qp_check"].append({"case": case, "K": K, "ls_project": qp_value(stability.project(A_ls, 1e-3, slack), G,
                                                                               B, S),
                                "fista": qp_value(A_qp, G, B, S) + ridge_term(A_qp), "fista_iter": it,
                                "fista_s": t_qp, "chart": v_chart, "chart_iter": it_chart,
                                "chart_s": time.perf_counter() - t0, "unconstrained_ls": qp_value(A_ls, G, B, S)})
        print("  qp check", doc["qp_check"][-1], flush=True)
        stable.StableDS(K, max_samples=MAX_SAMPLES, max_iter=2, n_restarts=1, polish_iter=1).fit(P, V)  # compiles

        def rmse_of(model, Xs=Xs, Vs=Vs, z=z, zdot=zdot, goal=goal, scale=scale):
            return {"rmse_train": float(rmse(model.predict(Xs), Vs)), **end_gap(model, z, zdot, goal, scale)}

        doc["fits"] += run_case(case, K, P, V, lambda s, K=K, **kw: stable.StableDS(K, max_samples=MAX_SAMPLES,
                                                                                   random_state=s, **kw),
                                rmse_of, seeds, VARIANTS)
    for shape in LASA_SHAPES[:2] if quick else LASA_SHAPES:
        train, test = lb.split_shape(shape)

        def rmse_of(model, train=train, test=test):
            return {f"rmse_{k}": float(rmse(model.predict(s.stacked()[0]), s.stacked()[1]))
                    for k, s in (("train", train), ("test", test))}

        class Fit:  # the protocol's model on Demonstrations (fit(X, Xdot) with Xdot None)
            def __init__(self, seed, **kw):
                self.m = lb.default_model(random_state=seed, **kw)

            def fit(self, X, Xdot):
                return self.m.fit(X)

            def __getattr__(self, k):
                return getattr(self.m, k)

        doc["fits"] += run_case(shape, 10, train, None, Fit, rmse_of, seeds[:1] if quick else seeds[:4], VARIANTS)
    doc["load"], doc["wall_seconds"] = [load0[0], os.getloadavg()[0]], time.perf_counter() - t0
    doc["summary"] = summary(doc)
    return thin(doc)


def thin(doc):
    """The document without the full L-BFGS traces (1.7 MB): each restart's value every 50 iterations."""
    for r in doc["fits"]:
        r["restart_values_every_50"] = [v[49::50] for v in r.pop("restart_values")]
    return doc


def _aggregate(rows, today):
    """Means of ``rows`` (fits of one variant); ``today(r)``: today's fit that ``r`` is compared with (same case
    and seed; for a deterministic variant, today's mean over the seeds)."""
    its = [r["iterations_to_today"] for r in rows]
    hit = [i for i in its if i is not None]
    rel = [r["objective"] / today(r) - 1.0 for r in rows]
    return {"fits": len(rows), "initial": float(np.mean([min(r["restart_initial"]) for r in rows])),
            "restart_final": float(np.mean([min(r["restart_final"]) for r in rows])),
            "objective": float(np.mean([r["objective"] for r in rows])),
            "vs_today": float(np.mean(rel)), "better_than_today": int(sum(x < 0 for x in rel)),
            "rmse_train": float(np.mean([r["rmse_train"] for r in rows])),
            "rmse_test": float(np.mean([r["rmse_test"] for r in rows])) if "rmse_test" in rows[0] else None,
            "reached": len(hit), "iterations_to_today": its,
            "median_iterations_to_today": float(np.median(hit)) if hit else None,
            "eps_raised": int(sum(len(r["eps"]) > 1 for r in rows)),
            "seconds": float(np.mean([r["seconds"] for r in rows])),
            "init_seconds": float(np.mean([sum(i.get("init_s", 0.0) for i in r["inits"]) for r in rows])),
            "end_gap": float(np.mean([r["end_gap"] for r in rows])) if "end_gap" in rows[0] else None}


def summary(doc):
    """Per (case, variant), and per variant over the LASA shapes; the spread of today's fits over the seeds."""
    out, lasa = [], []
    fits = doc["fits"]
    cases = list(dict.fromkeys(r["case"] for r in fits))
    for case in cases:
        rows = [r for r in fits if r["case"] == case]
        today = {r["seed"]: r["objective"] for r in rows if r["variant"] == "today"}
        ref = lambda r: today.get(r["seed"]) if r["variant"] != "segments" and not r["variant"].startswith(  # noqa: E731
            "segments") else float(np.mean(list(today.values())))
        vals = np.array(list(today.values()))
        for v in VARIANTS:
            rr = [r for r in rows if r["variant"] == v]
            out.append({"case": case, "K": rr[0]["K"], "variant": v, **_aggregate(rr, ref),
                        "today_seed_spread": float(np.ptp(vals) / np.mean(vals)),
                        "today_seed_std": float(np.std(vals, ddof=1) / np.mean(vals)) if len(vals) > 1 else None})
    shapes = [c for c in cases if not c.startswith("gshape")]
    if shapes:
        for v in VARIANTS:
            rr = [r for r in fits if r["case"] in shapes and r["variant"] == v]
            today = {(r["case"], r["seed"]): r["objective"] for r in fits if r["case"] in shapes and r["variant"] == "today"}
            mean_today = {c: np.mean([x for (cc, _), x in today.items() if cc == c]) for c in shapes}
            ref = lambda r: mean_today[r["case"]] if r["variant"].startswith("segments") else today[  # noqa: E731
                (r["case"], r["seed"])]
            lasa.append({"variant": v, "shapes": shapes, **_aggregate(rr, ref)})
    return {"cases": out, "lasa": lasa}


def markdown(doc, per_shape=False):
    """The tables of docs/benchmarks.md from a result document (``per_shape``: also each LASA shape's rows)."""
    lines = ["| data | N | K | value rel. error | gradient rel. error | per-point ms | statistics ms | ratio | "
             "building G, B ms | the fit's objective ms | load |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in doc["statistics"]:
        lines.append(f"| {r['case']} | {r['n_samples']} | {r['K']} | {r['value_rel_err']:.1e} | {r['grad_rel_err']:.1e} | "
                     f"{r['pointwise_ms']:.3f} | {r['statistics_ms']:.4f} | x{r['ratio']:.0f} | {r['build_ms']:.2f} | "
                     f"{r['full_objective_ms']:.2f} | {r['load']:.1f} |")
    lines += ["", "| data | K | LS then project | QP, FISTA (iterations, s) | QP, L-BFGS in the chart (iterations, s) | "
              "unconstrained LS |", "|---|---:|---:|---:|---:|---:|"]
    for r in doc["qp_check"]:
        lines.append(f"| {r['case']} | {r['K']} | {r['ls_project']:.5f} | {r['fista']:.6f} ({r['fista_iter']}, "
                     f"{r['fista_s']:.2f}) | {r['chart']:.6f} ({r['chart_iter']}, {r['chart_s']:.2f}) | "
                     f"{r['unconstrained_ls']:.5f} |")
    head = ("initialisation | fits | initial objective | best restart | final objective | vs today (better) | "
            "rmse train | rmse test | reached today's (median iterations) | eps raised | fit s | init s")
    row = lambda r: (f"{r['variant']} | {r['fits']} | {r['initial']:.5f} | {r['restart_final']:.5f} | "  # noqa: E731
                     f"{r['objective']:.5f} | {100 * r['vs_today']:+.1f}% ({r['better_than_today']}) | "
                     f"{r['rmse_train']:.3f} | {'' if r['rmse_test'] is None else format(r['rmse_test'], '.3f')} | "
                     f"{r['reached']}/{r['fits']} ({'-' if r['median_iterations_to_today'] is None else int(r['median_iterations_to_today'])}) | "
                     f"{r['eps_raised']} | {r['seconds']:.2f} | {r['init_seconds']:.2f}")
    for title, rows in (("gshape", [r for r in doc["summary"]["cases"] if r["case"].startswith("gshape")]),
                        ("shape", [r for r in doc["summary"]["cases"] if not r["case"].startswith("gshape")]
                         if per_shape else [])):
        if rows:
            lines += ["", f"| data | K | {head} | today's spread over seeds | fixed-W gap at the end |",
                      "|---|---:|---|" + "---:|" * 13]
            lines += [f"| {r['case']} | {r['K']} | {row(r)} | {100 * r['today_seed_spread']:.1f}% | "
                      f"{'' if r['end_gap'] is None else format(r['end_gap'], '.1e')} |" for r in rows]
    if doc["summary"]["lasa"]:
        lines += ["", f"| LASA, {len(doc['summary']['lasa'][0]['shapes'])} shapes | {head} |", "|---|" + "---:|" * 12]
        lines += [f"| | {row(r)} |" for r in doc["summary"]["lasa"]]
    return "\n".join(lines)


if __name__ == "__main__":
    from dspolicy._io import write_json

    quick = "--quick" in sys.argv[1:]
    doc = {"benchmark": "scale_ways", **run(quick)}
    if not quick:
        write_json(os.path.join(HERE, "results", "scale_ways.json"), doc)
    print(markdown(doc, per_shape=True))
    print(f"wall {doc['wall_seconds']:.0f} s, load {doc['load'][0]:.1f}-{doc['load'][1]:.1f}")
