"""The bucket learned with rollouts on the simulated Panda (``task.rollouts = "panda"``, docs/robot.md).

The bucket preset with every rollout of the improvement run executed on the arm (base (-0.25, 0, 0),
K_P = 1000 N/m, the start ramp at Franka's Cartesian acceleration; a rollout stops at the first contact of a
robot geom with the scene, or at a joint-speed or torque-limit violation).  A bounded budget, so that a run
takes minutes on one core: the 5 demo starts and ``N_RANDOM`` random starts of the preset's box (seed 1),
``POPSIZE`` samples an update, at most ``UPDATES`` updates; evaluated on the arm from the preset's 10 held-out
random starts (seed 0).

- ``transferred``: the policy learned on the sphere model (``docs/bucket/model.json``) run on the arm as it
  is, from the training and the held-out starts (no arm rollouts spent on learning);
- ``warm``: an arm run warm-started from that policy;
- ``cold`` (``--cold``): an arm run from the imitated DS (the preset's fit), with the same budget.

    python benchmarks/bench_arm_bucket.py [--cold] [--updates N]   # writes benchmarks/results/arm_bucket.json
    python benchmarks/bench_arm_bucket.py --cold-only --updates 15  # benchmarks/results/arm_bucket_cold.json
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

MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")
N_RANDOM, POPSIZE, UPDATES = 3, 8, 3


def task_doc(warm, updates=UPDATES):
    from dspolicy.improve import preset
    from dspolicy.scenes import make_bucket_demos

    doc = preset("bucket")
    box = doc["task"]["starts"][1]
    demo = [[float(v) for v in p[0]] for p in make_bucket_demos().positions]
    doc["task"]["starts"] = [*demo, {**box, "random": N_RANDOM}]
    doc["task"]["rollouts"] = "panda"
    if warm:
        doc["model"] = {"path": MODEL}
    doc["optimizer"].update(popsize=POPSIZE, updates=updates, result="best")
    return doc


def held_out(task, policy, theta, starts):
    """The arm's outcome of ``theta`` from ``starts``: contacts, limit stops, the worst goal error."""
    res = task.make_rollouts(policy, starts).evaluate(theta[None])
    return {"n": int(len(starts)), "contacts": int(np.sum(res.contact[0])),
            "limit_stops": int(np.sum(res.violation[0])), "goal_error_max": float(np.max(res.goal_error[0])),
            "within_1cm": int(np.sum(res.goal_error[0] <= 0.01)),
            "success": bool(not np.any(res.collided[0]) and np.all(res.goal_error[0] <= 0.01))}


def learn(name, warm, updates):
    from dspolicy._cliutil import attach_arm
    from dspolicy.improve import ImprovementRun, build_task

    t0 = time.perf_counter()
    task = attach_arm(build_task(task_doc(warm, updates)))
    run = ImprovementRun(task)

    def progress(update, total, row):
        print(f"{name} update {update}/{total}: cost {row['cost_mean']:.4g} collisions {row['collisions']} "
              f"goal {1000 * row['goal_error']:.2f} mm success {row['success']} "
              f"({run.n_rollouts} rollouts, {time.perf_counter() - t0:.0f} s)", flush=True)

    before_train = held_out(task, run.policy, run.policy.theta0, task.starts)
    before_test = held_out(task, run.policy, run.policy.theta0, task.test_starts)
    print(f"{name} at update 0: train {before_train}, held out {before_test}", flush=True)
    result = run.run(progress)
    theta = run.final_theta
    out = {"initial": {"train": before_train, "held_out": before_test},
           "final": {"train": held_out(task, run.policy, theta, task.starts),
                     "held_out": held_out(task, run.policy, theta, task.test_starts)},
           "rollouts": result["rollouts"], "rollouts_to_success": result["rollouts_to_success"],
           "updates": result["updates"], "unstable": result["unstable"], "success": result["success"],
           "learning_seconds": result["seconds"], "wall_seconds": time.perf_counter() - t0,
           "arm_rollouts_executed": task.executor.n_rollouts, "arm_seconds": task.executor.wall,
           "n_train_starts": int(len(task.starts)), "n_held_out": int(len(task.test_starts)),
           "popsize": POPSIZE}
    print(f"{name}: {out}", flush=True)
    return out


def run(cold=False, updates=UPDATES, warm=True):
    doc = {"n_random": N_RANDOM, "popsize": POPSIZE, "updates": updates}
    if warm:
        doc["warm"] = learn("warm", True, updates)
        doc["transferred"] = doc["warm"]["initial"]  # the warm run's update 0: the sphere model's policy as it is
    if cold:
        doc["cold"] = learn("cold", False, updates)
    return doc


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true")
    ap.add_argument("--cold-only", action="store_true", help="the cold run alone (arm_bucket_cold.json)")
    ap.add_argument("--updates", type=int, default=UPDATES)
    a = ap.parse_args()
    from run import _write  # noqa: E402  (benchmarks/run.py)

    if a.cold_only:
        _write("arm_bucket_cold", run(True, a.updates, warm=False))
    else:
        _write("arm_bucket", run(a.cold, a.updates))
