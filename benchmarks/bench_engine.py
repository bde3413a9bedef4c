"""The engine's parallel speed-up: ``compare`` inline, on 1 local Dask worker and on 2, in the same run.

The sweep of ``dspolicy compare --preset viapoint --optimizers xnes,cmaes
--seeds SEEDS --updates UPDATES``: the viapoint preset is fitted, then
its (optimizer, seed) jobs run in per-job run folders (checkpoints after
every update, as the command writes them), on three engines:

- ``inline``: ``--jobs 1``, in this process, whose XLA uses every core;
- ``1 worker``: a LocalCluster of one worker process (``Engine(1, cluster=True)``), held to one thread
  (``THREAD_ENV``) -- the baseline of the same engine;
- ``2 workers``: ``--jobs 2``.

Two sweeps, each on the three engines: that one (``SEEDS`` seeds of two optimizers, 8 jobs), and a larger
one (:data:`LARGE`, 3 optimizers x 10 seeds, 30 jobs), where the engine's fixed cost weighs less.  The
top-level ratios are the larger sweep's; ``small`` and ``large`` hold both.

Each engine's row does what the command does after its imports, and pays what a fresh command pays:
JAX's caches are cleared first (``jax.clear_caches()``: each engine compiles its kernels, the inline run
too), the local cluster starts in the background (``Engine.start(wait=False)``; its workers forked from a new
fork server, which imports Dask, dspolicy and pycma, as a fresh command's first cluster) while the task is fitted
(``fit_seconds``), then the row waits for the cluster (``start_seconds``: what of its start the fit did not
hide), the workers import JAX and dspolicy (``import_seconds``, run on every worker before the sweep; the
command pays it inside its first jobs), and the sweep runs (``sweep_seconds``: sending the fitted task,
the jobs, every JIT compile).  Also per engine: the CPU seconds of the processes that ran the jobs (this
process inline, else each worker: a worker held to one CPU spends at most its wall time), and the
seconds XLA spent compiling in them (JAX's compile-time events).  The documents must be identical
(checked).  Two ratios, not to be confused:

- ``speedup_2_vs_1_worker``: 2 workers against 1 worker, the same engine;
- ``speedup_2_workers_vs_inline``: ``--jobs 2`` against ``--jobs 1`` (target: at least 1.7 on 2 cores).

``command`` times the whole command as a user runs it, ``dspolicy compare`` in a fresh process for
``--jobs 1`` and ``--jobs 2`` (the larger sweep; Python's start and imports, the fit, the plot included),
and its ratio ``speedup_jobs2_vs_jobs1``, with an empty persistent compilation cache (dspolicy._jax: the
first command on a machine); ``command_cached`` runs each of the two again with the cache its first run
filled (every later command: the workers read the programs instead of compiling them).  The rows in this
process run with the persistent cache off (``DSPOLICY_JAX_CACHE=off``, set before dspolicy is imported),
so that their compiles are counted.

``ceiling`` is what this machine allows any engine, with no engine: the larger sweep's jobs, compiled first
(a warm-up job, not timed), run in one plain process pinned to one CPU and held to one thread
(:data:`dspolicy._engine.THREAD_ENV`), against the same jobs cut in two halves (every other job) run by two
such processes at once, one on each CPU, with no Dask between them.  ``speedup`` is the one process's time over
the slower half's, and ``cpu_inflation`` the CPU seconds the two halves took together over the one process's:
above 1, the two CPUs slow each other down (shared caches and memory, or a host that shares the cores), a cost
that no engine can avoid.

The machine's load average is recorded with each timing (a shared machine makes the ratios noisy).

    python benchmarks/bench_engine.py     # prints, writes benchmarks/results/engine.json
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
os.environ["DSPOLICY_JAX_CACHE"] = "off"  # this process and its workers compile what they run (see above)

import jax  # noqa: E402

from dspolicy._engine import Engine  # noqa: E402
from dspolicy._io import write_json  # noqa: E402
from dspolicy.improve import parse_entries, preset  # noqa: E402
from dspolicy.improve.compare import compare  # noqa: E402
from dspolicy.improve.config import prepare_task  # noqa: E402

SEEDS = 4
UPDATES = 100
ENTRIES = "xnes,cmaes"
#: the second, larger sweep of the same run: the issue's "20-seed comparison" scale, where the engine's fixed
#: cost (the cluster's start, each worker's imports and compiles, some 4-5 s) is a smaller part
LARGE = {"entries": "xnes,cmaes,pibb", "seeds": 10}

_COMPILE = {"seconds": 0.0, "n": 0}


def _on_duration(event, seconds, **_):
    if event.endswith("backend_compile_duration"):
        _COMPILE["seconds"] += seconds
        _COMPILE["n"] += 1


def _prepare():
    """On a worker (or here): import what the jobs import, listen to XLA's compile times; (pid, seconds)."""
    t0 = time.perf_counter()
    if not _COMPILE.get("listening"):
        import jax.monitoring

        import dspolicy.improve  # noqa: F401

        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _COMPILE["listening"] = True
    return os.getpid(), time.perf_counter() - t0


def _stats():
    """(pid, CPU seconds of this process, XLA compile seconds, compiles) so far."""
    return os.getpid(), time.process_time(), _COMPILE["seconds"], _COMPILE["n"]


def _all_stats(engine):
    if engine.inline:
        s = _stats()
        return {s[0]: s}
    return engine.client.run(_stats)


def _stop_fork_server():
    """Stop this process's multiprocessing fork server, if one runs (dspolicy._engine forks local workers from it):
    the next local cluster starts a new one, with its imports, as the first cluster of a command does."""
    import multiprocessing.forkserver

    stop = getattr(multiprocessing.forkserver._forkserver, "_stop", None)  # private, Python 3.8+
    if stop is not None:
        stop()


def _sweep(entries, name, jobs, root, cluster=False, seeds=None):
    seeds = SEEDS if seeds is None else seeds
    out = os.path.join(root, f"{name.replace(' ', '_')}-{len(entries)}x{seeds}")
    jax.clear_caches()  # this engine compiles what it runs, as a fresh command does (the inline run too)
    t0 = time.perf_counter()
    _stop_fork_server()  # each row's cluster forks its workers from a server of its own, as a fresh command's
    preload = ("cma",) if any(opt == "cmaes" for _, opt, _ in entries) else ()  # as make_engine
    # as the command: the cluster starts while the task is fitted
    with Engine(jobs, cluster=cluster, preload=preload).start(wait=False) as engine:
        task = prepare_task(preset("viapoint"))                       # while the task is fitted
        task.fit(lambda *a: None)
        fitted = time.perf_counter() - t0
        t1 = time.perf_counter()
        engine.start()  # waits for the cluster: what of its start the fit did not hide
        started = time.perf_counter() - t1
        t1 = time.perf_counter()
        if engine.inline:
            _prepare()
        else:
            engine.client.run(_prepare)
        imported = time.perf_counter() - t1
        before = _all_stats(engine)
        t2 = time.perf_counter()
        doc = compare(task, entries, seeds, updates=UPDATES, out=out, engine=engine)
        swept = time.perf_counter() - t2
        after = _all_stats(engine)
    total = time.perf_counter() - t0
    procs = [{"cpu_seconds": after[p][1] - before[p][1], "compile_seconds": after[p][2] - before[p][2],
              "compiles": after[p][3] - before[p][3], "cpu_per_wall": (after[p][1] - before[p][1]) / swept}
             for p in sorted(after) if p in before]
    row = {"engine": name, "workers": 0 if engine.inline else jobs, "seconds": total, "fit_seconds": fitted,
           "start_seconds": started, "import_seconds": imported, "sweep_seconds": swept, "processes": procs,
           "load_1min": os.getloadavg()[0]}
    print(f"  {name}: {total:.1f} s = fit {fitted:.1f} + start {started:.1f} + imports {imported:.1f} + sweep "
          f"{swept:.1f} s; "
          + "; ".join(f"CPU {p['cpu_seconds']:.1f} s (x{p['cpu_per_wall']:.2f} wall), compiles "
                      f"{p['compile_seconds']:.1f} s" for p in procs)
          + f"; load {row['load_1min']:.1f}", flush=True)
    return row, doc


def _command(entries_text, seeds, root, tag="cold"):
    """``dspolicy compare`` run as a user runs it, in a fresh process, with ``--jobs 1`` then ``--jobs 2``:
    the wall time of each and their ratio; the two compare.json files must be identical (checked).  Each
    command has a persistent compilation cache of its own under ``root``, empty for the first ``tag``."""
    rows, files = [], []
    for jobs in (1, 2):
        out = os.path.join(root, f"command-jobs{jobs}-{tag}")
        cmd = [sys.executable, "-m", "dspolicy", "compare", "--preset", "viapoint", "--optimizers", entries_text,
               "--seeds", str(seeds), "--updates", str(UPDATES), "--out", out, "--jobs", str(jobs)]
        env = {**os.environ, "DSPOLICY_JAX_CACHE": os.path.join(root, f"jax-cache-jobs{jobs}")}
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        rows.append({"jobs": jobs, "seconds": time.perf_counter() - t0, "load_1min": os.getloadavg()[0]})
        print(f"  dspolicy compare --jobs {jobs} ({tag} cache): {rows[-1]['seconds']:.1f} s (load "
              f"{rows[-1]['load_1min']:.1f})", flush=True)
        with open(os.path.join(out, "compare.json"), "rb") as fh:
            files.append(fh.read())
    assert files[0] == files[1], "--jobs 1 and --jobs 2 wrote different compare.json files"
    return {"optimizers": entries_text, "seeds": seeds, "runs": rows, "seconds_jobs1": rows[0]["seconds"],
            "seconds_jobs2": rows[1]["seconds"], "speedup_jobs2_vs_jobs1": rows[0]["seconds"] / rows[1]["seconds"],
            "identical": True}


def _ceiling_part(entries_text, seeds, index, parts, root):
    """In a plain process (``--ceiling-part``), pinned to the ``index``-th CPU: the task fitted, one job compiled
    (not timed), then every ``parts``-th job from ``index`` of the sweep run inline, timed; prints
    ``{"seconds", "cpu_seconds", "jobs"}``."""
    from dspolicy._pinning import pin_to_one_cpu
    from dspolicy.improve.compare import job_folder, run_job

    pin_to_one_cpu(index)  # before XLA starts: its threads are made on this CPU
    task = prepare_task(preset("viapoint"))
    task.fit(lambda *a: None)
    entries = parse_entries(entries_text)
    run_job(task, job_folder(root, f"warmup{index}", 0), entries[0][1], entries[0][2], 10**6, UPDATES)
    jobs = [(label, opt, mode, seed) for label, opt, mode in entries for seed in range(seeds)][index::parts]
    t0, c0 = time.perf_counter(), time.process_time()
    for label, opt, mode, seed in jobs:
        run_job(task, job_folder(root, f"{label}-part{index}", seed), opt, mode, seed, UPDATES)
    print(json.dumps({"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                      "jobs": len(jobs)}))


def _ceiling(entries_text, seeds, root):
    """The machine's own limit (see the module's docstring): one pinned process against two at once, no engine."""
    from dspolicy._engine import THREAD_ENV

    def start(index, parts):
        cmd = [sys.executable, os.path.abspath(__file__), "--ceiling-part", entries_text, str(seeds), str(index),
               str(parts), os.path.join(root, f"ceiling-{parts}")]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                env={**os.environ, **THREAD_ENV})

    def result(proc):
        out, _ = proc.communicate()
        if proc.returncode:
            raise RuntimeError(f"a ceiling process failed (exit {proc.returncode})")
        return json.loads(out.strip().splitlines()[-1])

    one = result(start(0, 1))
    pair = [result(p) for p in [start(0, 2), start(1, 2)]]
    slower = max(p["seconds"] for p in pair)
    doc = {"one_process": one, "two_processes": pair, "speedup": one["seconds"] / slower,
           "cpu_inflation": sum(p["cpu_seconds"] for p in pair) / one["cpu_seconds"], "load_1min": os.getloadavg()[0]}
    print(f"  no engine: 1 process {one['seconds']:.1f} s, 2 at once {slower:.1f} s: x{doc['speedup']:.2f} (CPU "
          f"x{doc['cpu_inflation']:.2f}); load {doc['load_1min']:.1f}", flush=True)
    return doc


def _measure(entries_text, seeds, root):
    """The sweep of ``entries_text`` x ``seeds`` on the three engines: its rows and ratios (a dict)."""
    entries = parse_entries(entries_text)
    rows, docs = [], []
    # the workers first: the parent has compiled nothing of the jobs yet either way
    for name, jobs, cluster in (("2 workers", 2, False), ("1 worker", 1, True), ("inline", 1, False)):
        row, doc = _sweep(entries, name, jobs, root, cluster, seeds)
        rows.append(row)
        docs.append(doc)
    assert docs[0] == docs[1] == docs[2], "the engines gave different comparisons"
    by = {r["engine"]: r for r in rows}
    t1, t2, tw = by["inline"]["seconds"], by["2 workers"]["seconds"], by["1 worker"]["seconds"]
    return {"optimizers": entries_text, "seeds": seeds, "jobs": len(entries) * seeds, "engines": rows,
            "seconds_jobs1": t1, "seconds_jobs2": t2, "seconds_1_worker": tw,
            "speedup_2_workers_vs_inline": t1 / t2, "speedup_2_vs_1_worker": tw / t2,
            "cluster_start_seconds": by["2 workers"]["start_seconds"],
            "fit_seconds": {r["engine"]: r["fit_seconds"] for r in rows}, "identical": True}


def run(seeds=SEEDS, updates=UPDATES, large=True, command=True):
    """Both sweeps (the small one, and :data:`LARGE` unless ``large`` is False), and the whole command on the
    larger one (unless ``command`` is False); the top-level ratios are the large sweep's when it ran."""
    global SEEDS, UPDATES
    SEEDS, UPDATES = seeds, updates
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as root:
        small = _measure(ENTRIES, SEEDS, root)
        big = _measure(LARGE["entries"], LARGE["seeds"], root) if large else None
        ceiling = _ceiling(*((LARGE["entries"], LARGE["seeds"]) if large else (ENTRIES, SEEDS)), root)
        whole = cached = None
        if command:
            spec = LARGE if large else {"entries": ENTRIES, "seeds": SEEDS}
            whole = _command(spec["entries"], spec["seeds"], root)
            cached = _command(spec["entries"], spec["seeds"], root, "cached")
    head = big or small
    return {"task": "viapoint", "updates": UPDATES, **head, "small": small, "large": big, "ceiling": ceiling,
            "command": whole, "command_cached": cached,
            "speedup_2_workers": head["speedup_2_workers_vs_inline"],  # the name of earlier results
            "target_speedup": 1.7, "cpus": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0], "load_1min_before": load0}


if __name__ == "__main__" and sys.argv[1:2] == ["--ceiling-part"]:
    _ceiling_part(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), sys.argv[6])
elif __name__ == "__main__":
    sys.path.insert(0, HERE)
    import bench_engine  # by name: the workers then import its compile listener, rather than get copies of it

    doc = bench_engine.run()
    doc = {"benchmark": "engine", "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                              "platform": platform.platform()}, **doc}
    print(f"compare {doc['small']['jobs']} jobs: x{doc['small']['speedup_2_workers_vs_inline']:.2f} against inline")
    print(f"compare {doc['jobs']} jobs: jobs 1 {doc['seconds_jobs1']:.1f} s, 1 worker {doc['seconds_1_worker']:.1f} s, "
          f"jobs 2 {doc['seconds_jobs2']:.1f} s: x{doc['speedup_2_workers_vs_inline']:.2f} against inline, "
          f"x{doc['speedup_2_vs_1_worker']:.2f} against 1 worker (load {doc['load_average_1min']:.1f})")
    print(f"no engine, the same jobs in 2 plain processes at once: x{doc['ceiling']['speedup']:.2f} (CPU "
          f"x{doc['ceiling']['cpu_inflation']:.2f})")
    if doc["command"] is not None:
        c = doc["command"]
        for label, c in (("empty cache", doc["command"]), ("cached", doc["command_cached"])):
            print(f"dspolicy compare, {doc['jobs']} jobs, {label}: --jobs 1 {c['seconds_jobs1']:.1f} s, --jobs 2 "
                  f"{c['seconds_jobs2']:.1f} s: x{c['speedup_jobs2_vs_jobs1']:.2f}")
    write_json(os.path.join(HERE, "results", "engine.json"), doc)
