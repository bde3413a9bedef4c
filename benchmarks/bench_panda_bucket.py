"""The bucket reach on the simulated Panda: the learned DS before and after improvement.

The DS of the ``bucket`` preset, imitated (``build_task(preset("bucket")).model``,
fitted here) and improved (``docs/bucket/model.json``, collision-free for the
tool point in the kinematic simulation), drives the target ``x_d`` of the
1 kHz impedance controller (:func:`dspolicy.robot.run_ds`) from the 5 demo
starts and 6 random starts of the test box (seed 0).  The robot base is moved
to ``BASE`` so that all starts and the goal are reachable with the tool
(fingertip centre) pointing down; the task geometry (bucket at (0.5, 0, 0),
goal (0.5, 0, 0.03)) is unchanged.  The DS is slowed down by ``TIME_SCALE``
(same path) to keep the joint speeds within the Panda's limits.

Reported per start: robot-bucket contact pairs (summed over 1 ms steps), the
steps with contact and the robot bodies involved, the final tool distance to
the goal, the RMS tracking error |x - x_d|, the real-time factor, and whether
the run stayed within the limits (``stable``).

    python benchmarks/bench_panda_bucket.py   # writes benchmarks/results/panda_bucket.json, docs/panda/*.gif
"""

from __future__ import annotations

import os
import platform
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

BASE = (-0.25, 0.0, 0.0)
TIME_SCALE = 0.2
K_P = 1000.0
DURATION = 25.0
N_RANDOM, SEED = 6, 0
BOX_LOW, BOX_HIGH = (0.0, -0.25, 0.22), (0.3, 0.25, 0.35)
GOAL_TOL = 0.01
MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")
#: Fig. 13, a new goal: the bucket moved here on the table; the improved DS is
#: translated with it (dspolicy.learn.with_goal), the starts stay where they were.
NEW_BUCKET = (0.45, 0.12, 0.0)
GIF_DIR = os.path.join(ROOT, "docs", "panda")
GIF_SECONDS, GIF_EVERY, GIF_FPS = 20.0, 0.5, 10   # one frame per 0.5 s simulated, played at 10 fps (5x)


def starts():
    from dspolicy.scenes import make_bucket_demos

    demo = np.array([p[0] for p in make_bucket_demos().positions])
    rnd = np.random.default_rng(SEED).uniform(BOX_LOW, BOX_HIGH, (N_RANDOM, 3))
    return demo, rnd


def _write_gif(sim, res, path):
    from dspolicy.robot.render import write_gif

    return write_gif(sim, res, path, fps=1.0 / GIF_EVERY, speedup=GIF_FPS * GIF_EVERY, seconds=GIF_SECONDS)


def run(gifs=True):
    from dspolicy.improve import build_task, preset
    from dspolicy.learn import load_model
    from dspolicy.robot import PandaSim, run_ds

    t0 = time.perf_counter()
    improved = load_model(MODEL)
    imitated = build_task(preset("bucket")).model
    fit_s = time.perf_counter() - t0
    demo, rnd = starts()
    sim = PandaSim("bucket", base=BASE)
    out = {"base": list(BASE), "time_scale": TIME_SCALE, "k_p": K_P, "duration_s": DURATION,
           "tool": sim.tool, "goal": list(map(float, improved.attractor_)), "goal_tol": GOAL_TOL,
           "random_starts": {"n": N_RANDOM, "low": BOX_LOW, "high": BOX_HIGH, "seed": SEED},
           "fit_imitated_s": fit_s, "models": {}}
    for name, model in (("improved", improved), ("imitated", imitated)):
        rows = []
        for kind, xs in (("demo", demo), ("random", rnd)):
            for i, x0 in enumerate(xs):
                res = run_ds(sim, model, x0=x0, duration=DURATION, k_p=K_P, time_scale=TIME_SCALE,
                             record_every=100)
                rows.append({
                    "start": kind, "index": i, "x0": [round(float(v), 4) for v in x0],
                    "stable": res["stable"], "unstable_reason": res["unstable_reason"],
                    "contacts": res["contacts"], "contact_steps": res["contact_steps"],
                    "contact_bodies": res["contact_bodies"],
                    "goal_error": res["goal_error"], "tracking_error_rms": res["tracking_error_rms"],
                    "real_time_factor": res["real_time_factor"],
                    "joint_speed_ratio": res["joint_speed_ratio"],
                })
                if gifs and kind == "demo" and i == 0:
                    out.setdefault("gifs", {})[name] = os.path.relpath(
                        _write_gif(sim, res, os.path.join(GIF_DIR, f"bucket_{name}.gif")), ROOT)
                print(f"{name:9s} {kind:6s} {i}: contacts {res['contacts']:6d} ({res['contact_steps']} steps) "
                      f"goal {1000 * res['goal_error']:7.2f} mm  rms {1000 * res['tracking_error_rms']:6.2f} mm "
                      f"rtf {res['real_time_factor']:5.1f} qd/max {res['joint_speed_ratio']:.2f} {res['contact_bodies']} "
                      f"{'' if res['stable'] else res['unstable_reason']}", flush=True)
        out["models"][name] = {
            "runs": rows,
            "n": len(rows),
            "n_contact_free": sum(r["contacts"] == 0 for r in rows),
            "n_within_goal_tol": sum(r["goal_error"] < GOAL_TOL for r in rows),
            "n_stable": sum(r["stable"] for r in rows),
        }
    # --- a new goal (Fig. 13): the bucket moved to NEW_BUCKET, the improved DS translated with it
    from dspolicy.improve.policy import DSPolicy
    from dspolicy.improve.rollout import Rollouts
    from dspolicy.learn import with_goal
    from dspolicy.scenes import BUCKET, PANDA_HAND_SPHERES

    delta = np.asarray(NEW_BUCKET) - np.asarray(BUCKET["center"])
    moved = with_goal(improved, np.asarray(improved.attractor_) + delta)
    sim_b1 = PandaSim("bucket", base=BASE, bucket_center=NEW_BUCKET)
    all_starts = np.vstack([demo, rnd])
    pol = DSPolicy.from_model(moved, mode="paper")
    kin = Rollouts(pol, all_starts, dt=0.01, n_steps=500, obstacles=[{**BUCKET, "center": list(NEW_BUCKET)}],
                   tool_spheres=PANDA_HAND_SPHERES).evaluate(pol.theta0[None])
    rows = []
    for i, x0 in enumerate(all_starts):
        res = run_ds(sim_b1, moved, x0=x0, duration=DURATION, k_p=K_P, time_scale=TIME_SCALE, record_every=100)
        rows.append({"start": "demo" if i < len(demo) else "random", "x0": [round(float(v), 4) for v in x0],
                     "kinematic_collision": bool(kin.collided[0, i]), "contacts": res["contacts"],
                     "contact_bodies": res["contact_bodies"], "goal_error": res["goal_error"],
                     "tracking_error_rms": res["tracking_error_rms"], "stable": res["stable"],
                     "unstable_reason": res["unstable_reason"]})
        if gifs and i == 0:
            out.setdefault("gifs", {})["new_goal"] = os.path.relpath(
                _write_gif(sim_b1, res, os.path.join(GIF_DIR, "bucket_new_goal.gif")), ROOT)
        j = i if i < len(demo) else i - len(demo)
        print(f"new goal  {rows[-1]['start']:6s} {j}: contacts {res['contacts']:6d} goal {1000 * res['goal_error']:7.2f} mm"
              f"  (kinematic collision: {rows[-1]['kinematic_collision']})", flush=True)
    out["new_goal"] = {"bucket_center": list(NEW_BUCKET), "goal": [float(v) for v in moved.attractor_],
                       "runs": rows, "n": len(rows), "n_contact_free": sum(r["contacts"] == 0 for r in rows),
                       "n_within_goal_tol": sum(r["goal_error"] < GOAL_TOL for r in rows),
                       "n_kinematic_collision_free": sum(not r["kinematic_collision"] for r in rows)}
    out["seconds"] = time.perf_counter() - t0
    out["machine"] = {"python": platform.python_version(), "platform": platform.platform(),
                      "cpus": os.cpu_count()}
    return out


if __name__ == "__main__":
    res = run(gifs="--no-gifs" not in sys.argv)
    from dspolicy._io import write_json

    write_json(os.path.join(HERE, "results", "panda_bucket.json"), res)
    for k, v in res["models"].items():
        print(k, {kk: vv for kk, vv in v.items() if kk != "runs"})
    print("new goal", {kk: vv for kk, vv in res["new_goal"].items() if kk != "runs"})
