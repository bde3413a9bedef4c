"""Check the task suite: each task is valid, and the imitated (unimproved) DS does not already solve it.

Run from the repository root (the 3-D tasks' data paths are relative to it)::

    .venv/bin/python benchmarks/tasks/check_tasks.py            # every task
    .venv/bin/python benchmarks/tasks/check_tasks.py via-angle  # some of them

For each task: :func:`prepare_task` (validation without the fit), then
:func:`build_task` (the fit), and a rollout of the unimproved policy from
every start on the default horizon.  One line per task:

- ``hit``: the collisions per start (``X`` collided, ``.`` free; random
  starts after ``|``);
- ``via``: each via-point's error from the worst start, and the tolerance,
  as % of the extent E (the workspace diagonal); ``n/S`` starts miss it;
- ``goal``: the largest goal error of the starts that did not collide, and,
  with the obstacles and via-points removed, of every start (the imitated
  DS must reach the goal when nothing is in the way), against the tolerance;
- a verdict: ``task`` if the DS collides from some start or misses a
  via-point by more than the tolerance (at most ``VIA_MAX`` of E), else a
  note.

Exit status 1 if a task is invalid, already solved, or its DS misses the goal.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(ROOT))

from dspolicy.improve.config import build_task, load_config, prepare_task  # noqa: E402
from dspolicy.improve.rollout import Rollouts  # noqa: E402
from dspolicy.improve.run import ImprovementRun  # noqa: E402

#: a via-point missed by more than this fraction of the extent is a harder task than the suite means
VIA_MAX = 0.06


def check(path):
    t0 = time.time()
    prepare_task(load_config(path))  # validates everything but the fit
    task = build_task(load_config(path))
    run = ImprovementRun(task, None, updates=1)
    theta0 = run.policy.theta0
    res = run.rollouts.evaluate(theta0)
    E = task.workspace_diagonal
    S = len(task.starts)
    hit = res.collided[0]
    nd = task.demos.n_demos if task.config["task"]["starts"] != "demos" else S
    marks = "".join("X" if h else "." for h in hit)
    if nd < S:
        marks = marks[:nd] + "|" + marks[nd:]
    problems = []
    parts = [f"hit {marks} ({int(hit.sum())}/{S})" if task.obstacles else "no obstacles"]
    if len(task.via_points):
        traj = run.rollouts.trajectories(theta0)[0]  # (S, T+1, d), frozen after a collision
        per_start = np.min(np.linalg.norm(traj[:, :, None] - task.via_points[None, None], axis=-1), axis=1)
        worst = res.via_point_errors[0]
        miss = (per_start > run.via_tol).sum(axis=0)
        parts.append("via " + ", ".join(f"{100 * w / E:.1f}%" for w in worst)
                     + f" (tol {100 * run.via_tol / E:.1f}%; misses " + ", ".join(f"{m}/{S}" for m in miss) + ")")
        if np.any(worst > VIA_MAX * E):
            problems.append(f"a via-point is missed by more than {VIA_MAX:.0%} of E")
    free = ~hit
    goal_err = float(res.goal_error[0][free].max()) if free.any() else float("nan")
    ro = run.rollouts  # the task's step and horizon (the horizon may be derived from the imitated DS)
    plain = Rollouts(run.policy, task.starts, dt=ro.dt, n_steps=ro.n_steps).evaluate(theta0)
    plain_err = float(plain.goal_error[0].max())
    parts.append(f"goal {'-' if np.isnan(goal_err) else f'{goal_err:.3g}'} free / {plain_err:.3g} unobstructed "
                 f"(tol {run.goal_tol:.3g})")
    if plain_err > run.goal_tol:
        problems.append("the imitated DS misses the goal within the horizon")
    solved = not hit.any() and not np.any(res.via_point_errors[0] > run.via_tol)
    if solved:
        problems.append("already solved by the imitated DS")
    verdict = "task" if not problems else "; ".join(problems)
    parts.append(f"T={ro.n_steps}x{ro.dt:g}s")
    print(f"{path.stem:20s} E={E:<7.4g} {' | '.join(parts)}  [{verdict}] ({time.time() - t0:.0f} s)", flush=True)
    return not problems


def main(names):
    os.chdir(ROOT)
    paths = [HERE / f"{n}.toml" for n in names] if names else sorted(HERE.glob("*.toml"))
    ok = True
    for p in paths:
        try:
            ok &= check(p.relative_to(ROOT))
        except Exception as exc:  # report and go on with the next task
            print(f"{p.stem:20s} FAILED: {type(exc).__name__}: {exc}", flush=True)
            ok = False
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main(sys.argv[1:])
