"""Experiment B (paper Fig. 8-11): learning motion and stiffness together under an external force.

    python benchmarks/bench_stiffness.py            # writes benchmarks/results/stiffness.json
                                                    # and docs/stiffness/*.png

The task is the built-in preset ``stiffness`` (``examples/stiffness.toml``,
the same as ``dspolicy improve --preset stiffness``): a StableDS (K = 5)
fitted on LASA "Sine" (every 2nd sample, demos 0-3) and laid out at robot
scale (``model.scale = 1e-2``: LASA units -> metres with a 0.57 m workspace
diagonal; the A_k are unchanged).  A 1 kg point mass tracks it under
F_ext = [0, 8] N (constant), with K_D = 2 sqrt(K_P) (the paper's "unit"
damping; identical for m = 1), dt = 1e-3 s, K_P in [100, 3000] N/m.  Four
via-points lie on the mean demonstration (at 20/40/60/80 % of its length),
plus the goal.  Cost (63): alpha = (1e-3, 2e-4, 1e-6); the squared position
errors (terminal, via-points) are in mm^2 (weight 1e6 on m^2, see
docs/stiffness.md for why).  xNES, "paper" exploration (repair + mean
projection), popsize 10, 100 updates; initial step sizes 0.005 x RMS(A_k)
for the motion and 0.5 (logit units) for the stiffness parameters
(:func:`dspolicy.improve.initial_step_sizes`).
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FIGDIR = os.path.join(ROOT, "docs", "stiffness")
RESULT = os.path.join(HERE, "results", "stiffness.json")


def setup(k_bounds=None, n_steps=None, force=None, damping=None, **optimizer):
    """The preset task, optionally with other stiffness bounds, duration, force, damping or
    optimizer settings (``updates``, ``popsize``, ``seed``, ``sigma0``, ``sigma0_stiffness``)."""
    from dspolicy.improve import build_task, preset

    cfg = copy.deepcopy(preset("stiffness"))
    imp = cfg["task"]["impedance"]
    if k_bounds is not None:
        imp["k_bounds"] = list(k_bounds)
    if force is not None:
        imp["force"] = force
    if damping is not None:
        imp["damping"] = damping
    if n_steps is not None:
        cfg["task"]["n_steps"] = int(n_steps)
    cfg["optimizer"].update({k: v for k, v in optimizer.items() if v is not None})
    task = build_task(cfg)
    P = np.stack([task.demos.trajectory(i)[0] for i in range(task.demos.n_demos)])  # (n, T, d), equal lengths
    return {"task": task, "demos": P, "via": task.via_points, "diag": task.workspace_diagonal, "config": cfg}


def constant_k_grid(policy, n=41):
    """``n`` constant stiffnesses, log-spaced just inside ``policy.k_bounds`` (N/m)."""
    kmin, kmax = policy.k_bounds
    eps_k = 1e-6 * (kmax - kmin)
    return np.geomspace(kmin + eps_k, kmax - eps_k, n)


def with_constant_k(policy, theta, k):
    """``theta`` with its stiffness part replaced by the constant stiffness ``k`` on every axis."""
    from dspolicy.improve.impedance import constant_stiffness_extra

    th = np.array(theta, dtype=float)
    th[policy.n_motion:] = constant_stiffness_extra(policy.K, policy.d, policy.k_bounds, k)
    return th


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


def run(updates=None, popsize=None, seed=0, sigma0=None, sigma0_stiffness=None, figures=True, **setup_kw):
    """One learning run (the loop of :class:`dspolicy.improve.ImprovementRun`) and the comparisons."""
    from dspolicy.improve import ImprovementRun

    t_start = time.perf_counter()
    S = setup(**setup_kw, updates=updates, popsize=popsize, seed=seed, sigma0=sigma0,
              sigma0_stiffness=sigma0_stiffness)
    learning = ImprovementRun(S["task"], None)
    learning.run()
    pol, ro, diag = learning.policy, learning.rollouts, S["diag"]
    o = learning.settings
    updates, popsize, seed = o["updates"], o["popsize"], o["seed"]
    sigma0, sigma0_stiffness = o["sigma0"], o["sigma0_stiffness"]
    tol = learning.via_tol  # 1 % of the workspace diagonal, for the via-points and the goal
    theta0, final = pol.theta0, learning.optimizer.mean.copy()
    history = learning.history
    n_rollouts, n_unstable, first_success = learning.n_rollouts, learning.n_unstable, learning.first_success
    snapshots = {int(k): np.asarray(v) for k, v in learning.snapshots.items()}
    snapshots[updates] = final
    seconds = time.perf_counter() - t_start

    # --- comparisons: constant stiffness ------------------------------------------------------
    grid = constant_k_grid(pol)

    out = {"settings": {"updates": updates, "popsize": popsize, "seed": seed, "sigma0_rel": sigma0,
                        "sigma0_stiffness": sigma0_stiffness, "model_scale": S["config"]["model"]["scale"],
                        "k_bounds": list(pol.k_bounds), "dt": ro.dt, "n_steps": ro.n_steps, "mass": ro.mass,
                        "damping": ro.damping, "force": S["config"]["task"]["impedance"]["force"], "alpha": [1e-3, 2e-4, 1e-6],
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
        Xg = np.stack([with_constant_k(pol, base, k) for k in grid])
        rg = ro.evaluate(Xg)
        ib = int(np.argmin(rg.total))
        comp = {"best_constant_k": float(grid[ib]), "best_constant": _summary(rg, ib, tol, ro, Xg[ib]),
                "k_min": _summary(rg, 0, tol, ro, Xg[0]), "k_max": _summary(rg, len(grid) - 1, tol, ro, Xg[-1])}
        # the smallest constant stiffness that meets the 1 % target, if any
        okk = [j for j in range(len(grid)) if np.all(rg.via_point_errors[j] <= tol) and rg.goal_error[j, 0] <= tol]
        comp["smallest_successful_constant_k"] = float(grid[okk[0]]) if okk else None
        comp["smallest_successful_constant"] = _summary(rg, okk[0], tol, ro, Xg[okk[0]]) if okk else None
        comp["successful_constant_k"] = [float(grid[j]) for j in okk]
        out[f"constant_{label}"] = comp
    # how far the DS's own path x_d (independent of the stiffness) passes from each via-point
    xds = ro.trajectories(np.stack([theta0, final]), return_desired=True)[1][:, 0]
    out["desired_path_via_distance_mm"] = {
        label: [1e3 * float(np.min(np.linalg.norm(xd - v, axis=1))) for v in S["via"]]
        for label, xd in (("initial", xds[0]), ("learned", xds[1]))}
    # does stiffness rise early and fall near the goal?
    kprof = np.linalg.norm(ro.stiffness_profiles(final[None])[0, 0], axis=1)
    T = len(kprof)
    thirds = [float(np.mean(kprof[i * T // 3:(i + 1) * T // 3])) for i in range(3)]
    out["learned_stiffness_thirds"] = thirds
    out["learned_stiffness_first_last"] = [float(kprof[0]), float(kprof[-1])]
    ky = ro.stiffness_profiles(final[None])[0, 0, :, -1]
    out["stiffness_profile_y_every_500ms"] = [float(v) for v in ky[:: max(1, round(0.5 / ro.dt))]]
    out["stiffness_profile_y_min"] = {"k": float(ky.min()), "t": float(np.argmin(ky) * ro.dt)}
    out["history"] = history
    if figures:
        out["figures"] = make_figures({**S, "ro": ro}, history, snapshots, final, grid)
    return out


def make_figures(S, history, snapshots, final, grid):
    from matplotlib.figure import Figure

    from dspolicy.plotting import plot_cost_curves, plot_sigma, save_png

    os.makedirs(FIGDIR, exist_ok=True)
    ro, via, demos = S["ro"], S["via"], S["demos"]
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
    paths.append(str(save_png(fig, os.path.join(FIGDIR, "trajectories.png"), 110)))

    fig = Figure(figsize=(10, 3.8))
    plot_cost_curves(fig.add_subplot(1, 2, 1), history,
                     components=["terminal", "via_point", "acceleration", "control", "stiffness"])
    plot_sigma(fig.add_subplot(1, 2, 2), history)
    fig.tight_layout()
    paths.append(str(save_png(fig, os.path.join(FIGDIR, "costs_sigma.png"), 110)))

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
    paths.append(str(save_png(fig, os.path.join(FIGDIR, "speed_stiffness.png"), 110)))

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
    paths.append(str(save_png(fig, os.path.join(FIGDIR, "stiffness_path.png"), 110)))
    return [os.path.relpath(p, ROOT) for p in paths]


def full():
    """Seed 0 with figures, seeds 1-4, and the force-window variant (what ``make bench`` reports)."""
    out = run()
    # the same experiment over more seeds (no figures): is seed 0 typical?
    seeds = []
    for seed in range(1, 5):
        r = run(seed=seed, figures=False)
        seeds.append({"seed": seed, "success": r["learned"]["success"], "rollouts_to_success": r["rollouts_to_success"],
                      "max_via_error_mm": max(r["learned"]["via_point_errors_mm"]),
                      "goal_error_mm": r["learned"]["goal_error_mm"], "mean_stiffness": r["learned"]["mean_stiffness"],
                      "stiffness_thirds": r["learned_stiffness_thirds"], "unstable": r["unstable"]})
    out["other_seeds"] = seeds
    # the same force, but only while the motion is under way (t < 3 s): does K then fall near the goal?
    w = run(seed=0, figures=False, force={"type": "window", "force": [0.0, 8.0], "t_start": 0.0, "t_end": 3.0})
    out["force_window_0_3s"] = {k: w[k] for k in ("learned", "rollouts_to_success", "unstable",
                                                 "learned_stiffness_thirds", "learned_stiffness_first_last")}
    for k in ("stiffness_profile_y_every_500ms", "stiffness_profile_y_min"):
        out["force_window_0_3s"][k] = w[k]
    return out


def main(argv=None):
    from dspolicy._io import to_json, write_json

    out = to_json(full())
    write_json(RESULT, out)
    brief = {k: v for k, v in out.items() if k != "history"}
    print(json.dumps(brief, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
