"""The stiffness task learned with rollouts on the simulated Panda (``task.rollouts = "panda"``, docs/robot.md).

The ``stiffness`` preset (LASA Sine at robot scale, 4 via-points and the goal within 1 % = 5.67 mm, F = [0, 8] N)
with every rollout of the improvement run executed on the arm: each sample's target x_d(t) and stiffness K_P(t)
(60) are the point-mass rollout's, laid on ``task.arm.plane`` (the defaults: 0.25 m above the table, 0.40 m in
front of the base at (-0.25, 0, 0); task u -> world y, v -> world x, the normal held at 1000 N/m), tracked by the
1 kHz Cartesian impedance controller with the 8 N force on the tool; the costs are those of the point-mass task,
computed on the tool trajectory the arm produced.  The preset's settings, but ``optimizer.updates`` (the budget)
and ``optimizer.result = "best"`` (as benchmarks/bench_arm_bucket.py).

- ``imitated``: the imitated DS with the constant K = 1550 N/m (the cold run's update 0), on the arm;
- ``transferred``: the policy learned on the point mass (the preset, seed 0, 1000 rollouts) run on the arm as it is;
- ``cold``: an arm run from the imitated DS, ``--updates`` updates of 10 samples;
- ``warm``: an arm run whose search starts at the point-mass result (``--warm-updates`` updates).

Evaluated on the arm: the via-point and goal errors in the task's plane (what the costs and the success criterion
use) and in 3-D (the tool's distance to the points on the plane, as benchmarks/bench_panda_stiffness.py reports).

    python benchmarks/bench_arm_stiffness.py [--updates 30] [--warm-updates 3]   # benchmarks/results/arm_stiffness.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

UPDATES, WARM_UPDATES = 30, 3


def task_doc(updates):
    from dspolicy.improve import preset

    doc = preset("stiffness")
    doc["task"]["rollouts"] = "panda"
    doc["optimizer"].update(updates=updates, result="best")
    return doc


def on_arm(task, ro, theta):
    """One execution of ``theta`` on the arm: errors in the plane and in 3-D (mm), the cost, the mean K."""
    from dspolicy.robot.tracking import to_world

    via_tol, goal_tol = task.tolerances()
    _, _, outcomes = ro.execute(theta[None])
    o = outcomes[0][0]
    X, XW = o["x"], o["x_world"]
    ex = task.executor
    via_w, goal_w = to_world(task.via_points, ex.origin, ex.E), to_world(task.goal, ex.origin, ex.E)
    via = [float(np.min(np.linalg.norm(X - v, axis=1))) for v in task.via_points]
    via3 = [float(np.min(np.linalg.norm(XW - v, axis=1))) for v in via_w]
    goal, goal3 = float(np.linalg.norm(X[-1] - task.goal)), float(np.linalg.norm(XW[-1] - goal_w))
    res = ro.evaluate(theta[None])
    return {"via_point_errors_mm": [1e3 * e for e in via], "goal_error_mm": 1e3 * goal,
            "via_point_errors_3d_mm": [1e3 * e for e in via3], "goal_error_3d_mm": 1e3 * goal3,
            "success": bool(max(via) <= via_tol and goal <= goal_tol and o["stop_step"] < 0),
            "success_3d": bool(max(via3) <= via_tol and goal3 <= goal_tol and o["stop_step"] < 0),
            "cost": float(res.total[0]), "stop_reason": o["stop_reason"],
            "mean_stiffness": [float(v) for v in np.mean(o["k_p"], axis=0)],
            "components": {k: float(v[0]) for k, v in res.components.items()}}


def show(name, r):
    print(f"{name:12s} via {np.round(r['via_point_errors_mm'], 2)} mm (3-D {np.round(r['via_point_errors_3d_mm'], 2)}),"
          f" goal {r['goal_error_mm']:.2f} mm (3-D {r['goal_error_3d_mm']:.2f}), cost {r['cost']:.4g}, "
          f"K {np.round(r['mean_stiffness'])}, success {r['success']}", flush=True)


def learn(name, task, run, t0):
    def progress(update, total, row):
        print(f"{name} update {update}/{total}: cost {row['cost_mean']:.4g} goal {1e3 * row['goal_error']:.2f} mm "
              f"success {row['success']} ({run.n_rollouts} rollouts, {time.perf_counter() - t0:.0f} s)", flush=True)

    n0, w0 = task.executor.n_rollouts, task.executor.wall
    result = run.run(progress)
    out = on_arm(task, run.rollouts, run.final_theta)
    show(name, out)
    out.update(rollouts=result["rollouts"], rollouts_to_success=result["rollouts_to_success"],
               updates=result["updates"], result_update=result["result_update"], unstable=result["unstable"],
               success_in_run=result["success"], wall_seconds=time.perf_counter() - t0,
               arm_rollouts_executed=task.executor.n_rollouts - n0, arm_seconds=task.executor.wall - w0)
    return out


def run(updates=UPDATES, warm_updates=WARM_UPDATES):
    from bench_panda_stiffness import learn as learn_point_mass

    from dspolicy._cliutil import attach_arm
    from dspolicy.improve import ImprovementRun, build_task
    from dspolicy.optim import make_optimizer

    t0 = time.perf_counter()
    _, pm_run, pm = learn_point_mass()
    doc = {"point_mass": {"seconds": time.perf_counter() - t0, "rollouts": pm["rollouts"], "success": pm["success"],
                          "via_point_errors_mm": [1e3 * e for e in pm["via_point_errors"]],
                          "goal_error_mm": 1e3 * pm["goal_error"]}}
    theta_pm = np.asarray(pm_run.final_theta, float)
    print(f"point mass: {doc['point_mass']}", flush=True)

    t0 = time.perf_counter()
    task = attach_arm(build_task(task_doc(updates)))
    cold = ImprovementRun(task)
    assert np.array_equal(cold.policy.theta0, pm_run.policy.theta0)  # the same fit, the same search space
    doc["tolerance_mm"] = 1e3 * task.tolerances()[0]
    doc["plane"], doc["base"] = task.config["task"]["arm"]["plane"], task.config["task"]["arm"]["base"]
    doc["tool_mass_kg"] = float(task.executor.sim.controller.mass)
    doc["imitated"] = on_arm(task, cold.rollouts, cold.policy.theta0)
    show("imitated", doc["imitated"])
    doc["transferred"] = on_arm(task, cold.rollouts, theta_pm)
    show("transferred", doc["transferred"])
    doc["cold"] = learn("cold", task, cold, t0)

    if warm_updates:
        t0 = time.perf_counter()
        wtask = attach_arm(build_task(task_doc(warm_updates)))
        warm = ImprovementRun(wtask)
        o = warm.settings  # the run's own optimizer, its mean at the point-mass result
        warm.optimizer = make_optimizer(o["name"], theta_pm, warm.sigma0, popsize=int(o["popsize"]),
                                        seed=int(o["seed"]), stds=warm._stds)
        doc["warm"] = learn("warm", wtask, warm, t0)
    return doc


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=UPDATES)
    ap.add_argument("--warm-updates", type=int, default=WARM_UPDATES)
    a = ap.parse_args()
    from run import _write  # noqa: E402  (benchmarks/run.py)

    _write("arm_stiffness", run(a.updates, a.warm_updates))
