"""Default cost weights and search settings compared on the task suite: success and imitation ratio.

How the normalised defaults of ``dspolicy.improve.costs.NORMALIZED_WEIGHTS`` and the default
``optimizer.obstacle_growth`` were chosen (docs/improvement.md).  Each task of ``benchmarks/tasks`` is
fitted once; every variant is then run with xNES (the default exploration) over the seeds.

    python benchmarks/suite_weights.py --seeds 2 --tasks via --json runs/weights.json

prints one line per task and weight set (success, median imitation ratio, and the median ratio of
the result's peak speed to the imitated DS's from the training starts,
:func:`dspolicy.evaluate.imitation.peak_speed`), and a summary per weight set.  Slow: some 10 s per run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

from dspolicy.evaluate.imitation import peak_speed
from dspolicy.improve.config import build_task, load_config
from dspolicy.improve.costs import CostWeights
from dspolicy.improve.run import ImprovementRun

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: the variants compared, as changes of CostWeights.normalized() and (key "optimizer") of the
#: optimizer settings
VARIANTS = {
    "default": {},
    "task x0.1": {"terminal": 1e4, "via_point": 1e4, "collision": 1e4},
    "imitation x0.1": {"imitation": 1e2},
    "imitation x10": {"imitation": 1e4},
    "no imitation": {"imitation": 0.0},
    "no growth": {"optimizer": {"obstacle_growth": 0.0}},
    "growth 0.2": {"optimizer": {"obstacle_growth": 0.2}},
    # a kinetic-energy penalty against the speed-up of the improved policies (docs/improvement.md)
    "control 10": {"control": 10.0},
    "control 100": {"control": 100.0},
    # the field's own speed (the paper's policy) against the imitated DS's speed, the default
    "speed free": {"optimizer": {"speed": "free"}},
}


def variant(task, changes):
    """``task`` with the weights and optimizer settings of one variant."""
    changes = dict(changes)
    optimizer = changes.pop("optimizer", {})
    config = {**task.config, "optimizer": {**task.config["optimizer"], **optimizer}}
    return dataclasses.replace(task, weights=CostWeights.normalized(**changes), config=config)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--tasks", default="", help="only the tasks whose name starts with this")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names of VARIANTS")
    p.add_argument("--json", default=None, help="write the records here")
    args = p.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",")]
    folder = os.path.join(ROOT, "benchmarks", "tasks")
    os.chdir(ROOT)  # the 3-D tasks name their data relative to the repository root
    records = []
    for fname in sorted(f for f in os.listdir(folder) if f.endswith(".toml") and f.startswith(args.tasks)):
        task = build_task(load_config(os.path.join(folder, fname))).fit()
        for v in names:
            t2 = variant(task, VARIANTS[v])
            rs, speeds = [], []
            for s in range(args.seeds):
                run = ImprovementRun(t2, None, seed=s)
                rs.append(run.run())
                X = run.rollouts.trajectories(np.array([run.policy.theta0, run.final_theta]))
                v0, v1 = peak_speed(X, run.rollouts.dt)
                speeds.append(float(v1 / v0))
            for s, (r, speed) in enumerate(zip(rs, speeds)):
                records.append({"task": fname[:-5], "variant": v, "seed": s, "success": r["success"],
                                "imitation_ratio": r["imitation_ratio"], "restarts": r["restarts"],
                                "peak_speed_ratio": speed})
            ratio = np.median([r["imitation_ratio"] for r in rs if r["imitation_ratio"] is not None] or [np.nan])
            print(f"{fname[:-5]:22s} {v:14s} success {sum(r['success'] for r in rs)}/{len(rs)}  "
                  f"imitation x{ratio:.2f}  peak speed x{np.median(speeds):.2f}", flush=True)
    for v in names:
        rs = [r for r in records if r["variant"] == v]
        ratios = [r["imitation_ratio"] for r in rs if r["imitation_ratio"] is not None]
        print(f"{v:14s} success {sum(r['success'] for r in rs)}/{len(rs)}, median imitation ratio "
              f"{np.median(ratios) if ratios else float('nan'):.2f}")
    if args.json:
        with open(args.json, "x") as fh:  # never overwrite
            json.dump(records, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
