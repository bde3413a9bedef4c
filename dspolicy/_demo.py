"""``dspolicy demo``: the main job on built-in data (a fit, two improvement runs, the Panda).

The last part (the bucket reach, improved and run on the Panda) needs the
``robot`` extra; without it, or with ``--no-robot``, the demo skips that part
(and says why when the extra is missing).

The demo starts afresh each time, but replaces only what an earlier demo
wrote: each of its four folders is a :class:`dspolicy._rundir.RunDir`
owned by ``"demo"``, and every folder is checked before any work.
"""

from __future__ import annotations

import logging
import os
import time

from . import scenes
from ._cliutil import (
    FIT_FILES,
    ROBOT_INSTALL,
    SIM_FILES,
    Progress,
    check_number,
    fit_to_dir,
    missing_robot_package,
    summary_line,
)
from ._io import write_json
from ._rundir import RunDir
from .data import load_lasa, size_text
from .improve import ImprovementRun, preset
from .improve.config import prepare_task
from .improve.run import RUN_FILES
from .learn import StableDS

__all__ = ["cmd_demo"]

logger = logging.getLogger("dspolicy.cli")


def cmd_demo(args):
    t0 = time.perf_counter()
    check_number("--updates", args.updates, low=1, integer=True)
    check_number("--bucket-updates", args.bucket_updates, low=1, integer=True)
    missing = None if args.no_robot else missing_robot_package()
    robot = not args.no_robot and missing is None
    if missing:
        print(f"dspolicy demo: skipping the robot part, the bucket reach on the simulated Panda ({missing} is "
              f"not installed; {ROBOT_INSTALL} adds it)")
    parts = _demo_parts(args, robot)
    for rd, _ in parts:  # every folder is checked before any work: the demo replaces only what it wrote
        rd.check(fresh=True)
    demos = load_lasa(args.shape).subsample(2)
    print(f"dspolicy demo: learning a stable DS from the LASA '{args.shape}' shape "
          f"({size_text(demos)})")
    model = StableDS(10, objective="rmse", n_restarts=1, random_state=0,
                     convergence={"dt": 0.01, "n_steps": 3000, "tol": 0.1})
    with parts[0][0].open(fresh=True) as rd:
        m = fit_to_dir(demos, model, rd, f"StableDS on LASA {args.shape}")
    print(summary_line(m, hint=False))  # the demo has no --lyapunov
    print(f"wrote {args.out}/model.json, {args.out}/metrics.json, {args.out}/figure.png")

    out = parts[1][1]
    print(f"policy improvement: two via-points off the demonstrated '{preset('viapoint')['model']['source']}' "
          f"path,\n  xNES with stability-preserving exploration, {args.updates} updates x 10 rollouts")
    run, result = _demo_improvement("viapoint", args.updates, out)
    first = ("not reached" if result["rollouts_to_success"] is None
             else f"after {result['rollouts_to_success']} rollouts")
    print(f"  {'success' if result['success'] else 'no success yet'}: via-point errors "
          f"{[round(e, 3) for e in result['via_point_errors']]} (tolerance {run.via_tol:.3g}),\n  first success "
          f"{first}, unstable policies {result['unstable']}")
    print(f"wrote {out}/result.json, history.csv, model.json, costs.png, rollouts.png")
    if robot:
        _demo_bucket_on_panda(args, parts[2][1], parts[3][0])
    print(f"done ({time.perf_counter() - t0:.1f} s in all)")
    return 0


def _demo_parts(args, robot):
    """``[(RunDir, folder), ...]`` of the demo's parts: the fit, the via-point run, and with ``robot`` the
    bucket run and the Panda."""
    via, bucket = os.path.join(args.out, "viapoint"), os.path.join(args.out, "bucket")
    panda = os.path.join(bucket, "panda")
    parts = [(RunDir(args.out, "fit", FIT_FILES, owner="demo"), args.out),
             (RunDir(via, "improve", RUN_FILES, owner="demo"), via),
             (RunDir(bucket, "improve", RUN_FILES, owner="demo"), bucket),
             (RunDir(panda, "simulate", SIM_FILES + ("reach.gif",), owner="demo"), panda)]
    return parts if robot else parts[:2]


def _demo_improvement(preset_name, updates, out):
    """One improvement run of the demo, from scratch in ``out``, with figures; returns ``(run, result)``."""
    from .plotting import run_figures

    doc = preset(preset_name)
    doc["optimizer"]["updates"] = updates
    task = prepare_task(doc).fit(logger.info)
    with ImprovementRun(task, out).open(fresh=True, owner="demo") as run:
        result = run.run(Progress(updates))
        run_figures(out, run, run.snapshot_list())
    return run, result


def _demo_bucket_on_panda(args, out, panda_rd):
    """The demo's last part: improve the bucket reach (3-D, hand model) and run it on the simulated Panda."""
    print(f"obstacle avoidance: reach into a bucket that the 5 demonstrations pass through,\n  "
          f"xNES, {args.bucket_updates} updates x 10 rollouts (the Panda's hand modelled as spheres)")
    run, result = _demo_improvement("bucket", args.bucket_updates, out)
    test = result.get("test_starts", {})
    print(f"  {'success' if result['success'] else 'no success'}: collisions {result['collisions']} of "
          f"{run.rollouts.n_starts} training starts, {test.get('collisions', '-')} of {test.get('n', 0)} held-out "
          f"starts;\n  goal error {result['goal_error']:.2g} m; unstable policies {result['unstable']}")
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; before MuJoCo loads
    from .robot import PandaSim, run_ds, run_summary

    sim = PandaSim("bucket", base=(-0.25, 0.0, 0.0))
    x0 = scenes.make_bucket_demos().positions[0, 0]
    model = run.mean_model()
    limited = model.max_speed is not None  # the preset's tool speed limit: its own speed (docs/robot.md)
    time_scale, max_acceleration = scenes.arm_timing(model.max_speed, "bucket")
    res = run_ds(sim, model, x0, duration=5.0 / time_scale, k_p=1000.0, time_scale=time_scale, record_every=100,
                 max_acceleration=max_acceleration)
    sim_result = {**run_summary(res, x0), "k_p": 1000.0}
    del sim_result["via_point_errors"]
    speed = f"at most {model.max_speed:g} m/s" if limited else "DS slowed to 0.2x"
    print(f"  on the simulated Panda (1 kHz impedance control, K_P = 1000 N/m, {speed}):\n  "
          f"robot-bucket contacts {res['contacts']}, fingertip {1000 * res['goal_error']:.1f} mm from the goal, "
          f"tracking rms {1000 * res['tracking_error_rms']:.1f} mm,\n  {res['real_time_factor']:.0f}x real time")
    with panda_rd.open(fresh=True) as rd:
        try:
            from .robot.render import render_run

            paths = render_run(sim, res, rd.root, fps=5 * time_scale, speedup=1 / time_scale, png=False, name="reach")
            sim_result["render"] = paths["gif"]
            print(f"wrote {paths['gif']}")
        except Exception as exc:  # noqa: BLE001 - rendering needs OpenGL (EGL); the run itself is done
            sim_result["render_error"] = f"{type(exc).__name__}: {exc}"
            print(f"  (no render: {type(exc).__name__}; set MUJOCO_GL=egl or osmesa)")
        write_json(rd.path("result.json"), sim_result)
    print(f"wrote {out}/result.json, model.json, rollouts.png, {rd.root}/result.json")
