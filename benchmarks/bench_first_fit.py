"""The first fit of K = 40 on 7000 samples (issue 13's 4-s target) against the code the issue measured, in one run.

The issue measured 20.3 s for ``StableDS(40)`` on LASA GShape's 7 demonstrations at full length (7000 samples),
with the code of its day, and asked for 4 s: a factor of 20.3 / 4 = 5.1.  The machine is shared and its speed
drifts by 2x within minutes (docs/benchmarks.md, "Long demonstrations"), so this benchmark measures that factor
in one run: pairs of fresh processes, one with the code of ``BASELINE_REV`` (the commit before ``f6a57c8``, the
first of issue 13; its ``StableDS(40)`` on all samples, as the issue ran it) and one with this checkout
(``StableDS(40, max_samples=2000)``, the fit of the ``scaled`` rows of bench_scale, with an empty JAX
compilation cache: the first fit of this size on a machine), alternating, so that both see the same minutes of
the machine.  Each process times ``fit`` alone (imports and data loading are outside).  The baseline's code is
read from git (``git archive``) into a temporary folder, which is removed after the run; nothing else is
written but the results file.

Reported: every pair's seconds and ratio, their medians, and the pairs within the targets (ratio >= 5.1, today's
fit <= 4 s).

    python benchmarks/bench_first_fit.py          # prints, writes benchmarks/results/first_fit.json
    python benchmarks/run.py first_fit            # the same, through make bench
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

#: the code when issue 13 was filed: the parent of its first commit
BASELINE_REV = "f6a57c8^"
PAIRS = 8
ISSUE_SECONDS, TARGET_SECONDS = 20.3, 4.0

_CHILD = """
import sys, time, json
import numpy as np
from dspolicy.data import load_lasa
from dspolicy.learn.stable import StableDS
d = load_lasa("GShape")
X, V = np.asarray(d.positions, float), np.asarray(d.velocities, float)
kw = json.loads(sys.argv[1])
t = time.perf_counter(); m = StableDS(40, **kw).fit(X, V); s = time.perf_counter() - t
print(json.dumps({"seconds": s, "objective": float(m.objective_value_)}))
"""


def _fit(code_root, kwargs, cache):
    from dspolicy._jax import CACHE_ENV

    env = {**os.environ, "PYTHONPATH": code_root, CACHE_ENV: cache}
    p = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(kwargs)], capture_output=True, text=True,
                       cwd=code_root, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"the fit with the code in {code_root} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _baseline_code(rev, into):
    """The ``dspolicy`` package of git revision ``rev`` of this repository, unpacked into the folder ``into``."""
    os.makedirs(into)
    archive = os.path.join(into, "code.tar")
    subprocess.run(["git", "-C", ROOT, "archive", "--format=tar", "-o", archive, rev, "dspolicy"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    os.remove(archive)
    return into


def run(pairs=PAIRS, rev=BASELINE_REV):
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-first-fit-") as tmp:
        base = _baseline_code(rev, os.path.join(tmp, "baseline"))
        for i in range(pairs):
            old = _fit(base, {}, "off")  # the baseline had no compilation cache
            new = _fit(ROOT, {"max_samples": 2000}, os.path.join(tmp, f"cache-{i}"))
            rows.append({"baseline_seconds": old["seconds"], "seconds": new["seconds"],
                         "ratio": old["seconds"] / new["seconds"], "baseline_objective": old["objective"],
                         "objective": new["objective"], "load": os.getloadavg()[0]})
            print(f"  pair {i + 1}/{pairs}: baseline {old['seconds']:6.2f} s, today {new['seconds']:5.2f} s, "
                  f"x{rows[-1]['ratio']:.1f}  (load {rows[-1]['load']:.1f})", flush=True)
    ratio = ISSUE_SECONDS / TARGET_SECONDS
    return {"baseline_rev": rev, "baseline_commit": subprocess.run(
                ["git", "-C", ROOT, "rev-parse", "--short", rev], capture_output=True, text=True).stdout.strip(),
            "target_ratio": ratio, "target_seconds": TARGET_SECONDS, "pairs": rows,
            "median_ratio": float(np.median([r["ratio"] for r in rows])),
            "median_seconds": float(np.median([r["seconds"] for r in rows])),
            "median_baseline_seconds": float(np.median([r["baseline_seconds"] for r in rows])),
            "pairs_at_target_ratio": sum(r["ratio"] >= ratio for r in rows),
            "pairs_within_target_seconds": sum(r["seconds"] <= TARGET_SECONDS for r in rows)}


def summary(doc):
    """The line of docs/benchmarks.md from a result document."""
    n = len(doc["pairs"])
    return (f"first fit of K = 40 on 7000 samples, {n} alternating pairs: the code of {doc['baseline_rev']} "
            f"median {doc['median_baseline_seconds']:.1f} s, today (empty cache) median {doc['median_seconds']:.2f} s; "
            f"ratio median x{doc['median_ratio']:.1f} (target x{doc['target_ratio']:.1f}: {doc['pairs_at_target_ratio']} "
            f"of {n} pairs), today within {doc['target_seconds']:g} s in {doc['pairs_within_target_seconds']} of {n}")


if __name__ == "__main__":
    sys.path.insert(0, ROOT)
    from dspolicy._io import write_json

    doc = {"benchmark": "first_fit", **run()}
    write_json(os.path.join(HERE, "results", "first_fit.json"), doc)
    print(summary(doc))
