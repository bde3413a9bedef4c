"""The bucket reach on the simulated Panda: the learned DS before and after improvement, at time scale 1.

The DS of the ``bucket`` preset, imitated (``build_task(preset("bucket")).model``,
fitted here) and improved (``docs/bucket/model.json``, collision-free for the
tool point in the kinematic simulation), drives the target ``x_d`` of the
1 kHz impedance controller (:func:`dspolicy.robot.run_ds`) from the 5 demo
starts and 6 random starts of the test box (seed 0).  The robot base is moved
to ``BASE`` so that all starts and the goal are reachable with the tool
(fingertip centre) pointing down; the task geometry (bucket at (0.5, 0, 0),
goal (0.5, 0, 0.03)) is unchanged.  Both models carry the preset's tool speed
limit (``model.max_speed = PANDA_TOOL_SPEED``, docs/method.md, section 2.8),
which the improvement saw in its rollouts, and run at their own speed
(``TIME_SCALE = 1``), starting from rest with the target's speed growing at
most at Franka's Cartesian acceleration (``max_acceleration``).  The
improved DS with its limit removed (``model.with_max_speed(None)``) is run
the same way, as the baseline that shows what the limit does.

Reported per start: robot-bucket contact pairs (summed over 1 ms steps), the
steps with contact and the robot bodies involved, the final tool distance to
the goal, the RMS tracking error |x - x_d|, the peak joint speed over its
limit, the tool's peak speed and acceleration (differences of its 1 ms
samples), the real-time factor, and whether the run stayed within the limits
(``stable``).

    python benchmarks/bench_panda_bucket.py           # writes benchmarks/results/panda_bucket.json, docs/panda/*.gif
    python benchmarks/bench_panda_bucket.py --table   # the table of docs/robot.md, from that JSON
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
TIME_SCALE = 1.0
K_P = 1000.0
DURATION = 5.0
N_RANDOM, SEED = 6, 0
BOX_LOW, BOX_HIGH = (0.0, -0.25, 0.22), (0.3, 0.25, 0.35)
GOAL_TOL = 0.01
MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")
#: Fig. 13, a new goal: the bucket moved here on the table; the improved DS is
#: translated with it (dspolicy.learn.with_goal), the starts stay where they were.
NEW_BUCKET = (0.45, 0.12, 0.0)
GIF_DIR = os.path.join(ROOT, "docs", "panda")
GIF_SECONDS, GIF_EVERY, GIF_FPS = 4.0, 0.1, 10   # one frame per 0.1 s simulated, played at 10 fps (real time)


def starts():
    from dspolicy.scenes import make_bucket_demos

    demo = np.array([p[0] for p in make_bucket_demos().positions])
    rnd = np.random.default_rng(SEED).uniform(BOX_LOW, BOX_HIGH, (N_RANDOM, 3))
    return demo, rnd


def _write_gif(sim, res, path):
    from dspolicy.robot.render import write_gif

    return write_gif(sim, res, path, fps=1.0 / GIF_EVERY, speedup=GIF_FPS * GIF_EVERY, seconds=GIF_SECONDS)


def tool_peaks(x, dt):
    """The peak speed (m/s) and acceleration (m/s^2) of a tool path (T, 3) sampled every ``dt``, by differences."""
    v = np.diff(x, axis=0) / dt
    return float(np.max(np.linalg.norm(v, axis=1))), float(np.max(np.linalg.norm(np.diff(v, axis=0) / dt, axis=1)))


def run(gifs=True):
    from dspolicy.improve import build_task, preset
    from dspolicy.learn import load_model
    from dspolicy.robot import PandaSim, run_ds
    from dspolicy.robot.controller import QDOT_MAX
    from dspolicy.scenes import PANDA_CARTESIAN_ACCELERATION, PANDA_CARTESIAN_SPEED, PANDA_TOOL_SPEED

    t0 = time.perf_counter()
    improved = load_model(MODEL)
    imitated = build_task(preset("bucket")).model
    fit_s = time.perf_counter() - t0
    demo, rnd = starts()
    sim = PandaSim("bucket", base=BASE)
    a_max = PANDA_CARTESIAN_ACCELERATION
    out = {"base": list(BASE), "time_scale": TIME_SCALE, "k_p": K_P, "duration_s": DURATION,
           "max_speed": {"improved": improved.max_speed, "imitated": imitated.max_speed,
                         "preset": PANDA_TOOL_SPEED, "franka_cartesian": PANDA_CARTESIAN_SPEED},
           "max_acceleration": a_max, "joint_speed_limits": QDOT_MAX.tolist(),
           "tool": sim.tool, "goal": list(map(float, improved.attractor_)), "goal_tol": GOAL_TOL,
           "random_starts": {"n": N_RANDOM, "low": BOX_LOW, "high": BOX_HIGH, "seed": SEED},
           "fit_imitated_s": fit_s, "models": {}}
    for name, model in (("improved", improved), ("imitated", imitated),
                        ("improved, no limit", improved.with_max_speed(None))):
        rows = []
        for kind, xs in (("demo", demo), ("random", rnd)):
            for i, x0 in enumerate(xs):
                res = run_ds(sim, model, x0=x0, duration=DURATION, k_p=K_P, time_scale=TIME_SCALE,
                             max_acceleration=a_max, record_every=100)
                v_peak, a_peak = tool_peaks(res["x"], sim.dt)
                rows.append({
                    "start": kind, "index": i, "x0": [round(float(v), 4) for v in x0],
                    "stable": res["stable"], "unstable_reason": res["unstable_reason"],
                    "contacts": res["contacts"], "contact_steps": res["contact_steps"],
                    "contact_bodies": res["contact_bodies"],
                    "goal_error": res["goal_error"], "tracking_error_rms": res["tracking_error_rms"],
                    "real_time_factor": res["real_time_factor"],
                    "joint_speed_ratio": res["joint_speed_ratio"],
                    "joint_speed_peak": np.asarray(res["joint_speed_peak"]).tolist(),
                    "tool_speed_peak": v_peak, "tool_acceleration_peak": a_peak,
                })
                if gifs and kind == "demo" and i == 0 and name != "improved, no limit":
                    out.setdefault("gifs", {})[name] = os.path.relpath(
                        _write_gif(sim, res, os.path.join(GIF_DIR, f"bucket_{name}.gif")), ROOT)
                print(f"{name:9s} {kind:6s} {i}: contacts {res['contacts']:6d} ({res['contact_steps']} steps) "
                      f"goal {1000 * res['goal_error']:7.2f} mm  rms {1000 * res['tracking_error_rms']:6.2f} mm "
                      f"rtf {res['real_time_factor']:5.1f} qd/max {res['joint_speed_ratio']:.2f} "
                      f"v {v_peak:.2f} m/s a {a_peak:.1f} m/s^2 {res['contact_bodies']} "
                      f"{'' if res['stable'] else res['unstable_reason']}", flush=True)
        out["models"][name] = {
            "runs": rows,
            "n": len(rows),
            "n_contact_free": sum(r["contacts"] == 0 for r in rows),
            "n_within_goal_tol": sum(r["goal_error"] < GOAL_TOL for r in rows),
            "n_stable": sum(r["stable"] for r in rows),
            "joint_speed_ratio_max": max(r["joint_speed_ratio"] for r in rows),
            "tool_speed_peak_max": max(r["tool_speed_peak"] for r in rows),
            "tool_acceleration_peak_max": max(r["tool_acceleration_peak"] for r in rows),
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
        res = run_ds(sim_b1, moved, x0=x0, duration=DURATION, k_p=K_P, time_scale=TIME_SCALE,
                     max_acceleration=a_max, record_every=100)
        rows.append({"start": "demo" if i < len(demo) else "random", "x0": [round(float(v), 4) for v in x0],
                     "kinematic_collision": bool(kin.collided[0, i]), "contacts": res["contacts"],
                     "contact_bodies": res["contact_bodies"], "goal_error": res["goal_error"],
                     "tracking_error_rms": res["tracking_error_rms"], "stable": res["stable"],
                     "joint_speed_ratio": res["joint_speed_ratio"], "unstable_reason": res["unstable_reason"]})
        if gifs and i == 0:
            out.setdefault("gifs", {})["new_goal"] = os.path.relpath(
                _write_gif(sim_b1, res, os.path.join(GIF_DIR, "bucket_new_goal.gif")), ROOT)
        j = i if i < len(demo) else i - len(demo)
        print(f"new goal  {rows[-1]['start']:6s} {j}: contacts {res['contacts']:6d} goal {1000 * res['goal_error']:7.2f} mm"
              f"  (kinematic collision: {rows[-1]['kinematic_collision']})", flush=True)
    out["new_goal"] = {"bucket_center": list(NEW_BUCKET), "goal": [float(v) for v in moved.attractor_],
                       "runs": rows, "n": len(rows), "n_contact_free": sum(r["contacts"] == 0 for r in rows),
                       "n_within_goal_tol": sum(r["goal_error"] < GOAL_TOL for r in rows),
                       "n_stable": sum(r["stable"] for r in rows),
                       "joint_speed_ratio_max": max(r["joint_speed_ratio"] for r in rows),
                       "n_kinematic_collision_free": sum(not r["kinematic_collision"] for r in rows)}
    out["seconds"] = time.perf_counter() - t0
    out["machine"] = {"python": platform.python_version(), "platform": platform.platform(),
                      "cpus": os.cpu_count()}
    return out


def table(res):
    """The Markdown table of docs/robot.md from a result of :func:`run`, one row per model and start."""
    lines = ["| DS | start | x0 | contacts | fingers / hand | goal error (mm) | tracking rms (mm) | qdot / limit "
             "| peak tool speed (m/s) | peak tool acc. (m/s^2) | completed |", "|" + "---|" * 11]
    for name, m in res["models"].items():
        for r in m["runs"]:
            b = r["contact_bodies"]
            hand = sum(v for k, v in b.items() if "link7" in k)
            fingers = sum(v for k, v in b.items() if "finger" in k)
            done = "yes" if r["stable"] else f"stopped: {r['unstable_reason']}"
            lines.append(f"| {name} | {r['start']} {r['index']} | ({', '.join(f'{v:.3f}' for v in r['x0'])}) "
                         f"| {r['contacts']} | {fingers} / {hand} | {1000 * r['goal_error']:.1f} "
                         f"| {1000 * r['tracking_error_rms']:.1f} | {r['joint_speed_ratio']:.2f} "
                         f"| {r['tool_speed_peak']:.2f} | {r['tool_acceleration_peak']:.1f} | {done} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from dspolicy._io import read_json, write_json

    if "--table" in sys.argv:  # the table of docs/robot.md from the last run's JSON
        print(table(read_json(os.path.join(HERE, "results", "panda_bucket.json"))))
        sys.exit(0)
    res = run(gifs="--no-gifs" not in sys.argv)

    write_json(os.path.join(HERE, "results", "panda_bucket.json"), res)
    for k, v in res["models"].items():
        print(k, {kk: vv for kk, vv in v.items() if kk != "runs"})
    print("new goal", {kk: vv for kk, vv in res["new_goal"].items() if kk != "runs"})
