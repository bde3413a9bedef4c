"""The stiffness experiment (B) executed on the simulated Panda.

The policy learned by ``dspolicy improve --preset stiffness`` (motion and
stiffness (60) together, on the 1 kg point mass; here re-learned, seed 0,
about 5 s) is laid on a horizontal plane in front of the arm:

    world = ORIGIN + u * E_U + v * E_V       (u, v) the task's 2-D coordinates (m)

with ``E_U`` = world y and ``E_V`` = world x, so the task's force [0, 8] N
pushes the tool along world +x (away from the base), through
``xfrc_applied``.  The target ``x_d(t)`` and the stiffness ``K_P(t)`` (per
axis, diagonal) are the point-mass rollout's, at the same 1 kHz; the normal
axis (world z) is held at ``K_Z``.  The 1 kHz Cartesian impedance
controller of :mod:`dspolicy.robot` tracks them with
``K_D = 2 sqrt(K_P m)`` per axis, ``m`` the arm's effective tool mass, so
the arm is not the 1 kg unit-damped point mass the policy was learned on:
that gap is part of what is measured.

Compared (the same force, the same via-points):
  learned         learned motion + learned variable stiffness
  initial         imitated motion, constant K = (K_min + K_max) / 2
  imitated K_max  imitated motion, constant K_max
  learned K const learned motion, the smallest constant K that met the
                  1 % targets on the point mass (none: the best constant)

Reported per policy: via-point errors of the tool (3-D distance to the
via-points on the plane), goal error, the mean stiffness per axis, the
tracking RMS, contacts (none in the empty scene), the real-time factor.

    python benchmarks/bench_panda_stiffness.py   # writes benchmarks/results/panda_stiffness.json,
                                                 # docs/panda/stiffness_arm.png and stiffness_learned.gif
"""

from __future__ import annotations

import os
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

ORIGIN = np.array([0.40, 0.235, 0.25])
E_U = np.array([0.0, 1.0, 0.0])
E_V = np.array([1.0, 0.0, 0.0])
K_Z = 1000.0
RESULT = os.path.join(HERE, "results", "panda_stiffness.json")
FIG = os.path.join(ROOT, "docs", "panda", "stiffness_arm.png")
GIF = os.path.join(ROOT, "docs", "panda", "stiffness_learned.gif")


def to_world(p):
    """(..., 2) task coordinates -> (..., 3) world."""
    p = np.asarray(p, float)
    return ORIGIN + p[..., :1] * E_U + p[..., 1:2] * E_V


def learn(seed=0):
    from dspolicy.improve import ImprovementRun, build_task, preset

    task = build_task(preset("stiffness"))
    run = ImprovementRun(task, None, seed=seed)
    res = run.run()
    return task, run, res


def policies(run):
    """name -> theta (the learned one and the fixed-stiffness comparisons)."""
    from bench_stiffness import constant_k_grid, with_constant_k

    pol, ro = run.policy, run.rollouts
    theta0, final = pol.theta0, run.optimizer.mean.copy()
    grid = constant_k_grid(pol)
    Xg = np.stack([with_constant_k(pol, final, k) for k in grid])
    rg = ro.evaluate(Xg)
    ok = [j for j in range(len(grid)) if np.all(rg.via_point_errors[j] <= run.via_tol)
          and rg.goal_error[j, 0] <= run.goal_tol]
    j = ok[0] if ok else int(np.argmin(rg.total))
    return {
        "learned": final,
        "initial": theta0,
        "imitated_k_max": with_constant_k(pol, theta0, grid[-1]),
        "learned_motion_const_k": Xg[j],
    }, {"learned_motion_const_k": float(grid[j]), "met_targets_on_point_mass": bool(ok)}


def run_on_arm(sim, ro, theta, force_task):
    xs, xds = ro.trajectories(theta[None], return_desired=True)
    kp = ro.stiffness_profiles(theta[None])[0, 0]          # (T, 2)
    x_d = to_world(xds[0, 0])                               # (T+1, 3)
    T = kp.shape[0]
    k3 = np.empty((T, 3))
    k3[:, 0] = kp[:, 1]   # world x = task v
    k3[:, 1] = kp[:, 0]   # world y = task u
    k3[:, 2] = K_Z
    f = np.asarray(force_task, float)
    force = f[0] * E_U + f[1] * E_V
    sim.reset(x0=x_d[0])
    res = sim.run(x_d[:T], k_p=k3, force=force, record_every=100)
    via_w = to_world(ro.via_points)
    via_err = [float(np.min(np.linalg.norm(res["x"] - v, axis=1))) for v in via_w]
    pm_via = [float(np.min(np.linalg.norm(xs[0, 0] - v, axis=1))) for v in ro.via_points]
    return {
        "via_point_errors_mm": [1e3 * e for e in via_err],
        "goal_error_mm": 1e3 * float(np.linalg.norm(res["x"][-1] - to_world(ro.goal))),
        "point_mass_via_point_errors_mm": [1e3 * e for e in pm_via],
        "mean_stiffness_axes": [float(v) for v in kp.mean(axis=0)],
        "tracking_error_rms_mm": 1e3 * res["tracking_error_rms"],
        "contacts": res["contacts"], "stable": res["stable"], "unstable_reason": res["unstable_reason"],
        "real_time_factor": res["real_time_factor"],
    }, res


def figure(ro, runs, out, tol_mm):
    from matplotlib.figure import Figure

    from dspolicy.plotting import save_png

    fig = Figure(figsize=(11, 4.2))
    ax = fig.add_subplot(1, 2, 1)
    via, goal = to_world(ro.via_points), to_world(ro.goal)
    labels = {"learned": "learned motion + stiffness", "initial": "imitated, K = 1550",
              "imitated_k_max": "imitated, K_max", "learned_motion_const_k": "learned motion, const K"}
    for j, (name, res) in enumerate(runs.items()):
        ax.plot(res["x"][:, 1], res["x"][:, 0], color=f"C{j}", lw=1.3, label=f"{labels[name]}: max via "
                f"{max(out['policies'][name]['via_point_errors_mm']):.1f} mm")
    ax.plot(runs["learned"]["x_d"][:, 1], runs["learned"]["x_d"][:, 0], "k--", lw=0.8, label="x_d (learned)")
    ax.plot(via[:, 1], via[:, 0], "rx", ms=9, mew=2, label=f"via-points (tol {tol_mm:.1f} mm)")
    ax.plot(goal[1], goal[0], "g*", ms=12)
    ax.annotate("", xy=(0.0, 0.62), xytext=(0.0, 0.57), arrowprops={"arrowstyle": "->", "color": "m", "lw": 2})
    ax.text(0.01, 0.585, "8 N", color="m")
    ax.set_xlabel("world y [m]")
    ax.set_ylabel("world x [m]")
    ax.set_title("Panda tool paths under F = 8 N (+x), top view")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=6, loc="lower left")
    ax = fig.add_subplot(1, 2, 2)
    k = runs["learned"]["k_p"]
    t = runs["learned"]["t"]
    ax.plot(t, k[:, 0], label="K_x (along the force)")
    ax.plot(t, k[:, 1], label="K_y")
    ax.axhline(out["learned_motion_const_k"], color="0.5", ls=":", label="const K (comparison)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("K_P [N/m]")
    ax.set_title("learned stiffness commanded to the arm")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return os.path.relpath(str(save_png(fig, FIG, 110)), ROOT)


def gif(sim, res, every=0.5, fps=4):
    """One frame per ``every`` simulated seconds, played at ``fps``."""
    from dspolicy.robot.render import write_gif

    write_gif(sim, res, GIF, fps=1.0 / every, speedup=fps * every)
    return os.path.relpath(GIF, ROOT)


def run(figures=True):
    from dspolicy.robot import PandaSim

    t0 = time.perf_counter()
    task, run, learned = learn()
    t_learn = time.perf_counter() - t0
    thetas, info = policies(run)
    sim = PandaSim("empty")
    force = task.config["task"]["impedance"]["force"]
    tol_mm = 1e3 * run.via_tol
    out = {"plane": {"origin": ORIGIN.tolist(), "e_u": E_U.tolist(), "e_v": E_V.tolist(), "k_z": K_Z},
           "force_task": force, "tolerance_mm": tol_mm, "tool_mass_kg": float(sim.controller.mass),
           "learn_seconds": t_learn, "learned_on_point_mass": {k: learned[k] for k in ("success", "via_point_errors",
                                                                                      "goal_error", "unstable")},
           **info, "policies": {}}
    runs = {}
    for name, th in thetas.items():
        r, runs[name] = run_on_arm(sim, run.rollouts, th, force)
        r["success_on_arm"] = bool(max(r["via_point_errors_mm"]) <= tol_mm and r["goal_error_mm"] <= tol_mm)
        out["policies"][name] = r
        print(f"{name:24s} via {np.round(r['via_point_errors_mm'], 2)} mm (point mass "
              f"{np.round(r['point_mass_via_point_errors_mm'], 2)}), goal {r['goal_error_mm']:.2f} mm, "
              f"K mean {np.round(r['mean_stiffness_axes'])}, rms {r['tracking_error_rms_mm']:.1f} mm, "
              f"rtf {r['real_time_factor']:.1f}{'' if r['stable'] else ' UNSTABLE ' + str(r['unstable_reason'])}",
              flush=True)
    if figures:
        out["figures"] = [figure(run.rollouts, runs, out, tol_mm), gif(sim, runs["learned"])]
    out["seconds"] = time.perf_counter() - t0
    print(f"tolerance {tol_mm:.2f} mm; tool mass {out['tool_mass_kg']:.2f} kg")
    return out


def main():
    out = run(figures="--no-figures" not in sys.argv)
    from dspolicy._io import write_json

    write_json(RESULT, out)
    print(f"wrote {os.path.relpath(RESULT, ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
