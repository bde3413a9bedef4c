"""How low the imitation ratio could go on the suite's obstacle tasks: a geometric floor.

For each task of ``benchmarks/tasks`` with obstacles, the imitated DS is fitted as the suite fits it,
and its paths from the demonstrations' starts (without obstacles, as ``imitation_error`` measures
them) are *pushed out*: every point inside an obstacle moves to the nearest point of its surface.
The result is the imitated DS exactly where the task asks for no change, and the smallest move out
of the obstacle where it does.  Its imitation ratio (``imitation_error`` of the pushed-out paths over
that of the imitated DS, :func:`dspolicy.evaluate.imitation.imitation_error`) is what a policy that
changed the path only inside the obstacles would score (docs/improvement.md, "Imitation").  It is
not a strict lower bound (a DS whose path differs elsewhere could come closer to the
demonstrations than the imitated DS does), but no DS path that avoids the obstacle is
*required* to score more.  The demonstrations pushed out the same way give the floor of the
error itself, in the data's units.

    python benchmarks/imitation_floor.py --json runs/imitation_floor.json

prints one line per task; some 10 s per task (the fit).  Spheres and axis-aligned boxes only.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys

import numpy as np

from dspolicy.evaluate.imitation import imitation_error
from dspolicy.exceptions import DSPolicyError
from dspolicy.improve.config import load_config, prepare_task
from dspolicy.improve.obstacles import Box, Sphere
from dspolicy.improve.run import ImprovementRun

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def push_out(X, obstacles):
    """``X`` (n, d) with every point inside a sphere or box moved to the nearest point of its surface."""
    X = np.array(X, float)
    for o in obstacles:
        c = np.asarray(o.center, float)
        q = X - c
        if isinstance(o, Sphere):
            r = float(o.radius)
            n = np.linalg.norm(q, axis=1)
            inside = n < r
            X[inside] = c + q[inside] / np.maximum(n[inside, None], 1e-300) * r
        elif isinstance(o, Box):
            h = np.asarray(o.half_sizes, float)
            for i in np.flatnonzero(np.all(np.abs(q) < h, axis=1)):
                a = int(np.argmin(h - np.abs(q[i])))  # the face nearest to the point
                q[i, a] = (1.0 if q[i, a] >= 0 else -1.0) * h[a]
            X = c + q
        else:
            raise ValueError(f"imitation_floor: obstacles of type {type(o).__name__} are not handled")
    return X


def floor(task):
    """``{"initial", "pushed_out", "ratio", "demos_pushed_out"}`` for a prepared task (module docstring)."""
    task.fit(lambda *a: None)
    policy = ImprovementRun(task, None, seed=0).policy
    demos = task.demos
    ref = [demos.trajectory(i)[0] for i in range(demos.n_demos)]
    X0 = task.make_rollouts(policy, np.asarray(demos.positions[:, 0], float), obstacles=False).trajectories(
        policy.theta0[None])[0]
    goal, tol = np.asarray(policy.attractor, float), task.tolerances()[1]
    e0 = imitation_error(X0, ref, goal, tol)
    ep = imitation_error([push_out(x, task.obstacles) for x in X0], ref, goal, tol)
    ed = float(np.mean([imitation_error([push_out(r, task.obstacles)], [r], goal, tol) for r in ref]))
    return {"initial": e0, "pushed_out": ep, "ratio": ep / e0, "demos_pushed_out": ed}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=os.path.join(ROOT, "benchmarks", "tasks"), help="folder of task configs")
    p.add_argument("--json", default=None, help="write the results to this file (JSON)")
    args = p.parse_args(argv)
    if args.json and os.path.exists(args.json):  # never overwrite a file this run did not write
        p.error(f"--json: {args.json} exists; give a new file")
    out, failed = {}, 0
    paths = sorted(glob.glob(os.path.join(args.tasks, "*.toml")))
    if not paths:
        p.error(f"--tasks: no task configs (*.toml) in {args.tasks}")
    for path in paths:
        name = os.path.basename(path)[: -len(".toml")]
        try:
            task = prepare_task(load_config(path))
            if not task.obstacles:
                continue
            out[name] = r = floor(task)
        except (DSPolicyError, ValueError) as exc:  # a bad config or an obstacle type it cannot push out of
            print(f"{name}: {str(exc).splitlines()[0]}", file=sys.stderr)
            failed += 1
            continue
        print(f"{name:20s} floor x{r['ratio']:.2f} (pushed out {r['pushed_out']:.3g}, "
              f"imitated DS {r['initial']:.3g})", flush=True)
    if args.json:
        with open(args.json, "x") as fh:
            json.dump({"version": 1, "tasks": out}, fh, indent=1)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
