"""The arm's rollouts on the engine: 1 worker against 2, and ``improve --jobs 1`` against ``--jobs 2``, in one run.

The bucket on the arm as ``benchmarks/bench_arm_bucket.py`` sets it up (the sphere model's policy, the 5 demo
starts and 3 random ones, 8 samples an update; base (-0.25, 0, 0), K_P = 1000 N/m, the start ramp):

- ``population``: the rollouts of one population, P samples x S starts (the policy's exploration,
  seed 0), on the executor alone (``ArmExecutor``): inline (this process, the ``--jobs 1`` path), on a
  LocalCluster of 1 worker and on one of 2 workers.  Each engine evaluates the population twice: the
  first time counts the simulator's build and the JIT compiles of the worker (or of this process), the
  second is the steady state of a run's later updates.  The outputs must be the same, bit for bit (checked).
- ``learning``: ``dspolicy improve`` of that task for ``UPDATES`` updates with ``--jobs 1`` and ``--jobs 2``
  (the whole command: the fit's read, the cluster's start, the held-out evaluation; no figures);
  their history and model must be the same (checked).

Each timing is recorded with the machine's load average (1 min) when it ended, and with the CPU time the
processes that did the work spent (this process inline; the workers otherwise), so that a shared machine
shows in the numbers.  The ratios: ``speedup_2_vs_1_worker`` (the same engine, 1 worker against 2) and
``speedup_2_workers_vs_inline`` (``--jobs 2`` against ``--jobs 1``, the honest one for a user).

    python benchmarks/bench_arm_engine.py            # writes benchmarks/results/arm_engine.json
    python benchmarks/run.py arm_engine
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

UPDATES = 2


def _proc_stats():
    """(pid, CPU seconds of this process, its threads) -- run on each worker (``client.run``) or here."""
    return os.getpid(), time.process_time(), len(os.listdir("/proc/self/task"))


def _cpu(engine):
    """The CPU seconds of the processes that run the rollouts: this process inline, else the workers' sum."""
    if engine is None or engine.inline:
        return time.process_time(), None
    stats = engine.client.run(_proc_stats)
    return sum(s[1] for s in stats.values()), sorted(s[2] for s in stats.values())


def _population(task):
    """The first population of the task's run, as the run draws it (``optimizer.ask``, ``policy.repair``):
    the models of its stable samples (P) and the starts (S, 3)."""
    from dspolicy.improve import ImprovementRun

    run = ImprovementRun(task)
    pol, opt = run.policy, run.optimizer
    thetas = pol.repair(opt.mean, opt.ask())[0]
    models = [pol.with_theta(t) for t in thetas[pol.is_stable(thetas)]]
    ro = task.make_rollouts(pol, task.starts)
    return models, ro.starts, int(ro.n_steps), float(ro.dt)


def _time_population(name, jobs, task, models, starts, n_steps, dt):
    from dspolicy._engine import Engine
    from dspolicy.robot import ArmExecutor

    t0 = time.perf_counter()
    engine = None if jobs == 0 else Engine(jobs, cluster=True).start()
    row = {"engine": name, "workers": jobs, "start_seconds": time.perf_counter() - t0}
    try:
        arm = ArmExecutor.from_config(task.config["task"])
        arm.engine = engine
        outs = []
        for which in ("first", "second"):
            c0, _ = _cpu(engine)
            t0 = time.perf_counter()
            outs.append(arm(models, starts, n_steps, dt))
            row[f"{which}_seconds"] = time.perf_counter() - t0
            c1, threads = _cpu(engine)
            row[f"{which}_cpu_seconds"] = c1 - c0
            row[f"{which}_load_1min"] = os.getloadavg()[0]
            if threads is not None:
                row["worker_threads"] = threads
    finally:
        if engine is not None:
            engine.close()
    print(f"  population on {name}: start {row['start_seconds']:.1f} s, first {row['first_seconds']:.1f} s, "
          f"then {row['second_seconds']:.1f} s (CPU {row['second_cpu_seconds']:.1f} s, load "
          f"{row['second_load_1min']:.1f})", flush=True)
    return row, outs[1]


def _same(a, b):
    return all(oa["x"].tobytes() == ob["x"].tobytes() and oa["stop_step"] == ob["stop_step"]
               for ra, rb in zip(a, b) for oa, ob in zip(ra, rb)) and len(a) == len(b)


def population():
    from bench_arm_bucket import task_doc

    from dspolicy._cliutil import attach_arm
    from dspolicy.improve import build_task

    task = attach_arm(build_task(task_doc(True, UPDATES)))
    models, starts, n_steps, dt = _population(task)
    rows, outs = [], []
    for name, jobs in (("inline", 0), ("1 worker", 1), ("2 workers", 2)):
        row, out = _time_population(name, jobs, task, models, starts, n_steps, dt)
        rows.append(row)
        outs.append(out)
    assert _same(outs[0], outs[1]) and _same(outs[0], outs[2]), "the engines gave different rollouts"
    by = {r["engine"]: r for r in rows}
    return {"P": len(models), "S": int(len(starts)), "rollouts": len(models) * int(len(starts)),
            "n_steps": n_steps, "dt": dt, "identical": True, "engines": rows,
            "speedup_2_vs_1_worker": by["1 worker"]["second_seconds"] / by["2 workers"]["second_seconds"],
            "speedup_2_workers_vs_inline": by["inline"]["second_seconds"] / by["2 workers"]["second_seconds"],
            "speedup_2_vs_1_worker_first": by["1 worker"]["first_seconds"] / by["2 workers"]["first_seconds"],
            "speedup_2_workers_vs_inline_first": by["inline"]["first_seconds"] / by["2 workers"]["first_seconds"]}


def _improve(config, out, jobs):
    from dspolicy.cli import main

    t0 = time.perf_counter()
    assert main(["improve", config, "--out", out, "--no-figures", "--jobs", str(jobs)]) == 0
    seconds = time.perf_counter() - t0
    with open(os.path.join(out, "history.csv")) as fh:
        history = [ln.split(",") for ln in fh.read().splitlines()]
    with open(os.path.join(out, "result.json")) as fh:
        result = json.load(fh)
    with open(os.path.join(out, "model.json")) as fh:
        model = fh.read()
    return seconds, history, result, model


def learning(updates=UPDATES):
    from bench_arm_bucket import N_RANDOM, task_doc

    from dspolicy.scenes import make_bucket_demos

    n_starts = len(make_bucket_demos().positions) + N_RANDOM

    with tempfile.TemporaryDirectory() as root:
        config = os.path.join(root, "arm_bucket.json")
        with open(config, "w") as fh:
            json.dump(task_doc(True, updates), fh)
        t2, h2, r2, m2 = _improve(config, os.path.join(root, "jobs2"), 2)
        load2 = os.getloadavg()[0]
        t1, h1, r1, m1 = _improve(config, os.path.join(root, "jobs1"), 1)
        load1 = os.getloadavg()[0]
    head = h1[0]
    keep = [i for i, k in enumerate(head) if "second" not in k and "time" not in k]
    assert [[r[i] for i in keep] for r in h1] == [[r[i] for i in keep] for r in h2] and m1 == m2, \
        "--jobs 1 and --jobs 2 learned different policies"
    print(f"  improve, {r1['rollouts']} samples x {n_starts} starts: --jobs 1 {t1:.1f} s (load {load1:.1f}), --jobs 2 {t2:.1f} s "
          f"(load {load2:.1f}): x{t1 / t2:.2f}", flush=True)
    return {"updates": updates, "samples": r1["rollouts"], "starts": n_starts, "identical": True,
            "seconds_jobs1": t1, "load_1min_jobs1": load1, "seconds_jobs2": t2, "load_1min_jobs2": load2,
            "speedup_jobs2_vs_jobs1": t1 / t2}


def run(updates=UPDATES):
    load0 = os.getloadavg()[0]
    return {"task": "bucket on the arm (benchmarks/bench_arm_bucket.py, warm)", "population": population(),
            "learning": learning(updates), "target_speedup": 1.7, "cpus": os.cpu_count(),
            "load_1min_before": load0}


def summary(doc):
    p, lr = doc["population"], doc["learning"]
    return (f"arm_engine: {p['rollouts']} rollouts, 2 workers x{p['speedup_2_vs_1_worker']:.2f} against 1 worker, "
            f"x{p['speedup_2_workers_vs_inline']:.2f} against inline; improve --jobs 2 x"
            f"{lr['speedup_jobs2_vs_jobs1']:.2f} against --jobs 1 (load {lr['load_1min_jobs1']:.1f})")


if __name__ == "__main__":
    from run import _write  # noqa: E402  (benchmarks/run.py)

    doc = _write("arm_engine", run())
    print(summary(doc))
