"""Experiment B (paper Fig. 8-11): learning motion and stiffness together under an external force.

    /tmp/v/bin/python benchmarks/bench_stiffness.py            # writes benchmarks/results/stiffness.json
                                                               # and docs/stiffness/*.png

A StableDS (K = 5) is fitted on LASA "Sine" (every 2nd sample, demos 0-3),
in mm, and converted to metres (means / 1000, covariances / 1e6, the A_k
unchanged: the DS is invariant under the change of units).  A 1 kg point
mass tracks it under F_ext = [0, 8] N (constant), with K_D = 2 sqrt(K_P)
(the paper's "unit" damping; identical for m = 1), dt = 1e-3 s.  Four
via-points lie on the mean demonstration (at 20/40/60/80 % of its length),
plus the goal.  Cost (63): alpha = (1e-3, 2e-4, 1e-6); the squared position
errors (terminal, via-points) are in mm^2 (weight 1e6 on m^2, see
docs/stiffness.md for why).  xNES, "paper" exploration (repair + mean
projection), sigma0 = 0.1 x RMS(theta0), popsize 10, 100 updates.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FIGDIR = os.path.join(ROOT, "docs", "stiffness")
RESULT = os.path.join(HERE, "results", "stiffness.json")


def setup(k_bounds=(100.0, 20000.0), k0=None, pos_weight=1e6, n_steps=7000, dt=1e-3, force=(0.0, 8.0),
          scale=1e-3, damping="unit"):
    from dspolicy import StableDS
    from dspolicy.costs import CostWeights
    from dspolicy.data import load_lasa
    from dspolicy.impedance import ImpedanceRollouts, check_k_bounds, constant_stiffness_extra
    from dspolicy.policy import DSPolicy

    demos = load_lasa("Sine").subsample(2).select([0, 1, 2, 3])
    model = StableDS(5, random_state=0).fit(demos)
    K, d = model.means_x_.shape
    kb = check_k_bounds(k_bounds)
    extra0 = constant_stiffness_extra(K, d, kb, k0)
    policy = DSPolicy(model.priors_, model.means_x_ * scale, model.covariances_x_ * scale**2, model.A_,
                      model.attractor_ * scale, mode="paper", eps=model.eps_, n_extra=extra0.size, extra0=extra0)
    policy.k_bounds = kb
    P = np.stack([demos.trajectory(i)[0] for i in range(demos.n_demos)]) * scale  # (n, T, d), equal lengths
    mean_demo = P.mean(axis=0)
    start = mean_demo[0]
    idx = [int(f * (len(mean_demo) - 1)) for f in (0.2, 0.4, 0.6, 0.8)]
    via = mean_demo[idx]
    pts = np.vstack([P.reshape(-1, d), start[None], policy.attractor[None]])
    diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    weights = CostWeights.via_point_task(terminal=pos_weight, via_point=pos_weight)
    ro = ImpedanceRollouts(policy, start, dt=dt, n_steps=n_steps, force=list(force), k_bounds=kb, mass=1.0,
                           damping=damping, via_points=via, weights=weights, stiffness_weight=2e-4)
    return {"policy": policy, "rollouts": ro, "demos": P, "via": via, "diag": diag, "model": model}


def _summary(res, i, tol, ro, theta):
    k = ro.stiffness_profiles(theta[None])[0, 0]
    return {"cost": float(res.total[i]), "components": {c: float(v[i]) for c, v in res.components.items()},
            "via_point_errors_mm": [1e3 * float(e) for e in res.via_point_errors[i]],
            "goal_error_mm": 1e3 * float(res.goal_error[i, 0]),
            "max_via_error_rel": float(np.max(res.via_point_errors[i]) / (tol / 0.01)),
            "goal_error_rel": float(res.goal_error[i, 0] / (tol / 0.01)),
            "success": bool(np.all(res.via_point_errors[i] <= tol) and res.goal_error[i, 0] <= tol),
            "mean_stiffness": float(np.mean(np.linalg.norm(k, axis=1))),
            "mean_stiffness_axes": [float(v) for v in k.mean(axis=0)]}


def run(updates=100, popsize=10, seed=0, sigma0=0.1, figures=True, **setup_kw):
    from dspolicy.impedance import constant_stiffness_extra
    from dspolicy.optim import make_optimizer

    t_start = time.perf_counter()
    S = setup(**setup_kw)
    pol, ro, diag = S["policy"], S["rollouts"], S["diag"]
    tol = 0.01 * diag
    theta0 = pol.theta0
    scale = float(np.sqrt(np.mean(theta0**2))) or 1.0
    opt = make_optimizer("xnes", theta0, sigma0 * scale, popsize=popsize, seed=seed)
    history, n_unstable, n_rollouts, first_success = [], 0, 0, None
    snapshots = {0: theta0.copy()}
    for u in range(1, updates + 1):
        X = opt.ask()
        X, _ = pol.repair(opt.mean, X)
        res = ro.evaluate(X)
        n_rollouts += X.shape[0]
        n_unstable += res.n_unstable
        opt.tell(X, res.total)
        opt.mean = pol.project_mean(opt.mean)
        mres = ro.evaluate(opt.mean[None])
        n_unstable += mres.n_unstable
        ok = bool(np.all(mres.via_point_errors[0] <= tol) and mres.goal_error[0, 0] <= tol)
        if ok and first_success is None:
            first_success = n_rollouts
        row = {"update": u, "rollouts": n_rollouts, "cost_mean": float(mres.total[0]), "sigma": float(opt.sigma),
               **{c: float(v[0]) for c, v in mres.components.items()},
               "max_via_error_mm": 1e3 * float(np.max(mres.via_point_errors[0])),
               "goal_error_mm": 1e3 * float(mres.goal_error[0, 0]), "success": ok}
        history.append(row)
        if u == max(1, updates // 2):
            snapshots[u] = opt.mean.copy()
    final = opt.mean.copy()
    snapshots[updates] = final
    seconds = time.perf_counter() - t_start

    # --- comparisons: constant stiffness ------------------------------------------------------
    kmin, kmax = pol.k_bounds
    K, d = pol.K, pol.d
    eps_k = 1e-6 * (kmax - kmin)
    grid = np.geomspace(kmin + eps_k, kmax - eps_k, 41)

    def with_k(theta, k):
        th = theta.copy()
        th[pol.n_motion:] = constant_stiffness_extra(K, d, pol.k_bounds, k)
        return th

    out = {"settings": {"updates": updates, "popsize": popsize, "seed": seed, "sigma0_rel": sigma0,
                        "k_bounds": list(pol.k_bounds), "dt": ro.dt, "n_steps": ro.n_steps, "mass": ro.mass,
                        "damping": ro.damping, "force": [0.0, 8.0], "alpha": [1e-3, 2e-4, 1e-6],
                        "position_weight": float(ro.weights.terminal), "units": "m, N, N/m, s",
                        "workspace_diagonal_m": diag, "tolerance_mm": 1e3 * tol,
                        "via_points_m": S["via"].tolist(), "n_params": int(pol.n_params)},
           "rollouts": n_rollouts, "unstable": n_unstable, "rollouts_to_success": first_success,
           "seconds": seconds}
    r_fin = ro.evaluate(final[None])
    out["learned"] = _summary(r_fin, 0, tol, ro, final)
    r0 = ro.evaluate(theta0[None])
    out["initial"] = _summary(r0, 0, tol, ro, theta0)
    for label, base in (("initial_motion", theta0), ("learned_motion", final)):
        Xg = np.stack([with_k(base, k) for k in grid])
        rg = ro.evaluate(Xg)
        ib = int(np.argmin(rg.total))
        comp = {"best_constant_k": float(grid[ib]), "best_constant": _summary(rg, ib, tol, ro, Xg[ib]),
                "k_min": _summary(rg, 0, tol, ro, Xg[0]), "k_max": _summary(rg, len(grid) - 1, tol, ro, Xg[-1])}
        # the smallest constant stiffness that meets the 1 % target, if any
        okk = [j for j in range(len(grid)) if np.all(rg.via_point_errors[j] <= tol) and rg.goal_error[j, 0] <= tol]
        comp["smallest_successful_constant_k"] = float(grid[okk[0]]) if okk else None
        out[f"constant_{label}"] = comp
    # does stiffness rise early and fall near the goal?
    kprof = np.linalg.norm(ro.stiffness_profiles(final[None])[0, 0], axis=1)
    T = len(kprof)
    thirds = [float(np.mean(kprof[i * T // 3:(i + 1) * T // 3])) for i in range(3)]
    out["learned_stiffness_thirds"] = thirds
    out["learned_stiffness_first_last"] = [float(kprof[0]), float(kprof[-1])]
    out["history"] = history
    if figures:
        out["figures"] = make_figures(S, history, snapshots, final, grid)
    return out


def make_figures(S, history, snapshots, final, grid):
    from matplotlib.figure import Figure

    from dspolicy.plotting import _save_png
    from dspolicy.plotting_improve import plot_cost_curves, plot_sigma

    os.makedirs(FIGDIR, exist_ok=True)
    ro, via, demos = S["rollouts"], S["via"], S["demos"]
    paths = []
    keys = sorted(snapshots)
    thetas = np.stack([snapshots[k] for k in keys])
    xs, vs, xds = ro.trajectories(thetas, return_velocities=True, return_desired=True)
    ks = ro.stiffness_profiles(thetas)
    t = np.arange(ro.n_steps + 1) * ro.dt

    fig = Figure(figsize=(4 * len(keys), 3.6))
    for j, k in enumerate(keys):
        ax = fig.add_subplot(1, len(keys), j + 1)
        for p in demos:
            ax.plot(1e3 * p[:, 0], 1e3 * p[:, 1], color="0.75", lw=1)
        ax.plot(1e3 * xds[j, 0, :, 0], 1e3 * xds[j, 0, :, 1], "b--", lw=1, label="x_d (DS)")
        ax.plot(1e3 * xs[j, 0, :, 0], 1e3 * xs[j, 0, :, 1], "k-", lw=1.5, label="x (mass)")
        ax.plot(1e3 * via[:, 0], 1e3 * via[:, 1], "rx", ms=8, mew=2, label="via-points")
        ax.plot(*(1e3 * ro.goal), "g*", ms=12, label="goal")
        ax.set_title(f"update {k}")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_aspect("equal", adjustable="datalim")
        if j == 0:
            ax.legend(fontsize=7)
    fig.suptitle("F_ext = [0, 8] N; start / middle / end of learning")
    fig.tight_layout()
    paths.append(str(_save_png(fig, os.path.join(FIGDIR, "trajectories.png"), 110)))

    fig = Figure(figsize=(10, 3.8))
    plot_cost_curves(fig.add_subplot(1, 2, 1), history,
                     components=["terminal", "via_point", "acceleration", "control", "stiffness"])
    plot_sigma(fig.add_subplot(1, 2, 2), history)
    fig.tight_layout()
    paths.append(str(_save_png(fig, os.path.join(FIGDIR, "costs_sigma.png"), 110)))

    fig = Figure(figsize=(10, 3.8))
    ax = fig.add_subplot(1, 2, 1)
    for j, k in enumerate(keys):
        ax.plot(t, np.linalg.norm(vs[j, 0], axis=1), label=f"update {k}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed |xdot| [m/s]")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    ax = fig.add_subplot(1, 2, 2)
    tk = t[:-1]
    for j, k in enumerate(keys):
        for a, ls in zip(range(ks.shape[-1]), ("-", "--", ":")):
            ax.plot(tk, ks[j, 0, :, a], ls, color=f"C{j}", label=f"update {k}, K_{'xyz'[a]}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("K_P [N/m]")
    ax.set_yscale("log")
    ax.legend(fontsize=6)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    paths.append(str(_save_png(fig, os.path.join(FIGDIR, "speed_stiffness.png"), 110)))

    fig = Figure(figsize=(5, 3.8))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(1e3 * demos.mean(0)[:, 0], 1e3 * demos.mean(0)[:, 1], color="0.7", lw=6, alpha=0.5)
    sc = ax.scatter(1e3 * xs[-1, 0, :-1:20, 0], 1e3 * xs[-1, 0, :-1:20, 1], c=ks[-1, 0, ::20, 1], s=6,
                    cmap="viridis")
    fig.colorbar(sc, ax=ax, label="learned K_P,y [N/m]")
    ax.plot(1e3 * via[:, 0], 1e3 * via[:, 1], "rx", ms=8, mew=2)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_title("final policy: stiffness along the path")
    fig.tight_layout()
    paths.append(str(_save_png(fig, os.path.join(FIGDIR, "stiffness_path.png"), 110)))
    return [os.path.relpath(p, ROOT) for p in paths]


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def main(argv=None):
    out = run()
    os.makedirs(os.path.dirname(RESULT), exist_ok=True)
    with open(RESULT, "w", encoding="utf-8") as fh:
        json.dump(_jsonable(out), fh, indent=1)
    brief = {k: v for k, v in out.items() if k != "history"}
    print(json.dumps(_jsonable(brief), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
