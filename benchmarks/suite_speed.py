"""How fast the improved policies of a suite run move, against the imitated DS (docs/improvement.md).

The imitation error compares paths only (arc-length resampling, docs/method.md section 3.9), so it
cannot see a policy that draws the same path faster.  This script reads a ``suite.json`` written by
``dspolicy suite``, refits each task's model, rolls out the imitated DS (``theta0``) and every
recorded result (``theta``) from the task's training starts, and prints per task the ratio of the
peak speeds (the mean over the starts of ``max_t |x_{t+1} - x_t| / dt``), result over imitated DS.

    python benchmarks/suite_speed.py docs/suite/suite.json --optimizer xnes-chart [--json FILE]

Some 5 s per task on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from dspolicy.evaluate.imitation import peak_speed
from dspolicy.improve.config import build_task, load_config
from dspolicy.improve.run import ImprovementRun

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def peak_speeds(run, thetas):
    """Mean over the training starts of each policy's peak speed, (len(thetas),)."""
    return peak_speed(run.rollouts.trajectories(np.asarray(thetas, float)), run.rollouts.dt)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("suite", help="a suite.json written by 'dspolicy suite'")
    p.add_argument("--optimizer", default="xnes-chart", help="the suite entry to measure (default xnes-chart)")
    p.add_argument("--tasks", default=os.path.join(ROOT, "benchmarks", "tasks"), help="the suite's task folder")
    p.add_argument("--json", help="also write the ratios per task to this file")
    args = p.parse_args(argv)
    with open(args.suite) as fh:
        records = [r for r in json.load(fh)["records"] if r["optimizer"] == args.optimizer]
    if not records:
        sys.exit(f"{args.suite}: no records of optimizer {args.optimizer!r}")
    ratios = {}
    for name in sorted({r["task"] for r in records}):
        task = build_task(load_config(os.path.join(args.tasks, f"{name}.toml")))
        task.fit()
        run = ImprovementRun(task, None)
        thetas = [run.policy.theta0] + [r["theta"] for r in records if r["task"] == name]
        v = peak_speeds(run, thetas)
        ratios[name] = (v[1:] / v[0]).tolist()
        r = np.array(ratios[name])
        print(f"{name:22s} peak speed x{np.median(r):.2f} (median; {r.min():.2f}-{r.max():.2f})", flush=True)
    every = np.concatenate([np.array(v) for v in ratios.values()])
    q1, q3 = np.percentile(every, [25, 75])
    print(f"all {every.size} runs: median x{np.median(every):.2f} (quartiles {q1:.2f}-{q3:.2f}), max "
          f"x{every.max():.2f}, more than twice as fast: {np.mean(every > 2):.0%}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"suite": args.suite, "optimizer": args.optimizer, "peak_speed_ratio": ratios}, fh, indent=1)


if __name__ == "__main__":
    main()
