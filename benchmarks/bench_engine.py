"""The engine's parallel speed-up: ``compare`` with 2 local Dask workers against 1, in the same run.

The sweep of ``dspolicy compare --preset viapoint --optimizers xnes,cmaes
--seeds SEEDS --updates UPDATES``: the viapoint preset is fitted once, then
its (optimizer, seed) jobs run in per-job run folders (checkpoints after
every update, as the command writes them), once on an inline engine
(``--jobs 1``, the baseline) and once on a LocalCluster of 2 workers
(``--jobs 2``).  Each timing counts everything the command would wait for:
the cluster's start, sending the fitted task, every worker's JIT compile.
The two documents must be identical (checked); the ratio is
``seconds(jobs 1) / seconds(jobs 2)`` (target: at least 1.7 on 2 cores).  Also reported: the seconds the
LocalCluster took to start, and the machine's load (the machine is shared:
a load above its cores makes the ratio meaningless).

    python benchmarks/bench_engine.py     # prints, writes benchmarks/results/engine.json
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from dspolicy._engine import Engine  # noqa: E402
from dspolicy._io import write_json  # noqa: E402
from dspolicy.improve import parse_entries, preset  # noqa: E402
from dspolicy.improve.compare import compare  # noqa: E402
from dspolicy.improve.config import prepare_task  # noqa: E402

SEEDS = 4
UPDATES = 100
ENTRIES = "xnes,cmaes"


def _sweep(task, entries, jobs, root):
    out = os.path.join(root, f"jobs{jobs}")
    t0 = time.perf_counter()
    with Engine(jobs) as engine:
        started = time.perf_counter() - t0
        doc = compare(task, entries, SEEDS, updates=UPDATES, out=out, engine=engine)
    return time.perf_counter() - t0, started, doc


def run(seeds=SEEDS, updates=UPDATES):
    global SEEDS, UPDATES
    SEEDS, UPDATES = seeds, updates
    task = prepare_task(preset("viapoint"))
    task.fit(lambda *a: None)
    entries = parse_entries(ENTRIES)
    with tempfile.TemporaryDirectory() as root:
        t2, start2, doc2 = _sweep(task, entries, 2, root)  # first: the parent has compiled nothing yet either way
        t1, _, doc1 = _sweep(task, entries, 1, root)
    assert doc1 == doc2, "jobs 1 and jobs 2 gave different comparisons"
    return {"task": "viapoint", "optimizers": ENTRIES, "seeds": SEEDS, "updates": UPDATES,
            "jobs": len(entries) * SEEDS, "seconds_jobs1": t1, "seconds_jobs2": t2, "speedup_2_workers": t1 / t2,
            "cluster_start_seconds": start2,
            "target_speedup": 1.7, "identical": True, "cpus": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0]}


if __name__ == "__main__":
    doc = run()
    doc = {"benchmark": "engine", "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                              "platform": platform.platform()}, **doc}
    print(f"compare {doc['jobs']} jobs: jobs 1 {doc['seconds_jobs1']:.1f} s, jobs 2 {doc['seconds_jobs2']:.1f} s, "
          f"speed-up x{doc['speedup_2_workers']:.2f} (load {doc['load_average_1min']:.1f})")
    write_json(os.path.join(HERE, "results", "engine.json"), doc)
