"""Fits that scale to long demonstrations (issue 13): time, memory and accuracy of ``StableDS`` against N.

Data:

- ``gshape7000``: LASA GShape, all 7 demonstrations at full length (7 x 1000 = 7000 samples).
- ``gshape100k``: the same 7 demonstrations resampled by linear interpolation (positions and velocities,
  ``np.interp`` on each coordinate) onto a time grid 14.3x finer, 14286 samples per demonstration,
  100,002 in all: the density of a 2.4 kHz recording of the same motions (a 1 kHz recording of motions
  2.4x slower).  Nothing is invented between the samples but straight lines.

Rows, each fit in a fresh subprocess (so that its compilation is counted and its peak memory is its own):

- ``baseline``: today's default path (all samples at every stage) with the BLAS thread pool as the machine
  gives it (the process's ``threadpool_limits`` is replaced by a no-op for this row only).  It is not the
  code before issue 13: it already has the faster E-step, and above 8192 samples the batched objective;
- ``default``: the default path as it is now (one BLAS thread inside the fit; same iterates);
- ``subsampled``: ``max_samples=M, polish_iter=0``: the fit of every ``ceil(N / M)``-th sample alone,
  evaluated on all samples (the "subsampled fit" of the issue);
- ``scaled``: ``max_samples=M`` with the default ``polish_iter = 50`` on all samples;
- ``scaled, cached``: the same fit in another fresh process, which finds the programs that the ``scaled``
  row's process compiled in JAX's persistent compilation cache (dspolicy._jax): a fit of a size that this
  machine has fitted before, in a new process (a new ``dspolicy fit`` command, say).

Every other row starts with an empty cache of its own, so that its compilation is counted.  After the rows,
the ``scaled`` fit of K = 40 on 7000 samples runs ``FIRST_FIT_REPEATS`` more times, each in a fresh process
with an empty cache (``first_fit_repeats``): the first fit of that size on a machine, the 4-s target.

For ``subsampled`` and ``scaled`` the same fit runs a second time in the same process (``warm_seconds``):
JAX has compiled the objective for these shapes by then, as in a session that fits many models of one size.

Reported per row: fit seconds, L-BFGS iterations, the objective on all samples, the train rmse (the LASA
metric, ``dspolicy.evaluate.metrics.rmse``, on all samples, in mm/s), the growth of the process's peak
resident memory during the timed fit (``ru_maxrss``, which also sees XLA's buffers), the peak of Python's
allocations (``tracemalloc``: NumPy's arrays) during one more fit of the same data in the same process,
untimed (``tracemalloc`` slows every allocation, so no timed fit runs under it), and
``os.getloadavg()`` at the start and end.  Ratios are
against ``baseline`` of the same case, measured in the same run: the machine is shared.

    python benchmarks/bench_scale.py          # prints, writes benchmarks/results/scale.json
    python benchmarks/run.py scale            # the same, through make bench
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

#: (case, K, rows) in the order they run; M = max_samples of the scaled rows
CASES = [
    ("gshape7000", 5, ("baseline", "default", "subsampled", "scaled")),
    ("gshape7000", 20, ("baseline", "default", "subsampled", "scaled")),
    ("gshape7000", 40, ("baseline", "default", "subsampled", "scaled", "scaled, cached")),
    ("gshape100k", 20, ("baseline", "default", "subsampled", "scaled", "scaled, cached")),
]
MAX_SAMPLES = 2000
#: the ``scaled`` fit of K = 40 on 7000 samples, repeated this many more times, each with an empty cache (the
#: first fit of that size on a machine: the target of 4 s without the compilation cache)
FIRST_FIT_REPEATS = 9
TARGETS = {("gshape7000", 40): 4.0, ("gshape100k", 20): 10.0}
UPSAMPLE = 14286


def data(case):
    """``(X, Xdot)`` arrays (n_demos, n_steps, d) of a case (see the module docstring)."""
    from dspolicy.data import load_lasa

    demos = load_lasa("GShape")
    P, V = np.asarray(demos.positions, float), np.asarray(demos.velocities, float)
    if case == "gshape7000":
        return P, V
    t = np.arange(P.shape[1])
    tt = np.linspace(0, t[-1], UPSAMPLE)
    up = [np.stack([np.stack([np.interp(tt, t, A[i, :, j]) for j in range(A.shape[2])], axis=1)
                    for i in range(A.shape[0])]) for A in (P, V)]
    return up[0], up[1]


def _child(case, K, row):
    """One fit, in this (fresh) process; prints one JSON line."""
    import contextlib
    import resource
    import time
    import tracemalloc

    from dspolicy.evaluate.metrics import rmse
    from dspolicy.learn import stable

    X, Xdot = data(case)
    kwargs = {"subsampled": {"max_samples": MAX_SAMPLES, "polish_iter": 0},
              "scaled": {"max_samples": MAX_SAMPLES}, "scaled, cached": {"max_samples": MAX_SAMPLES}}.get(row, {})
    if row == "baseline":
        stable.threadpool_limits = lambda **_: contextlib.nullcontext()
    load0 = os.getloadavg()[0]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    model = stable.StableDS(K, **kwargs).fit(X, Xdot)
    seconds = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    warm = None
    if row in ("subsampled", "scaled"):  # the same fit again in this process: compiled, so without JAX's compilation
        t0 = time.perf_counter()
        stable.StableDS(K, **kwargs).fit(X, Xdot)
        warm = time.perf_counter() - t0
    # NumPy's peak in one more fit, untimed: tracemalloc slows every Python allocation (the timed fit of
    # K = 40 on 7000 samples took 1-2 s longer under it), so it stays out of the fits that are timed
    tracemalloc.start()
    stable.StableDS(K, **kwargs).fit(X, Xdot)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    Xs, Vs = X.reshape(-1, X.shape[-1]), Xdot.reshape(-1, X.shape[-1])
    stab = model.check_stability()
    print(json.dumps({
        "case": case, "K": K, "row": row, "n_samples": int(Xs.shape[0]), "kwargs": kwargs,
        "seconds": seconds, "warm_seconds": warm, "n_iter": model.fit_info_["n_iter"], "n_polish": model.fit_info_["n_polish"],
        "stride": model.fit_info_["stride"], "objective": float(model.objective_value_),
        "rmse_train": float(rmse(model.predict(Xs), Vs)), "stable": bool(stab.stable),
        "max_sym_eig": float(stab.max_sym_eig), "tracemalloc_peak_mb": peak / 2**20,
        "maxrss_growth_mb": (rss1 - rss0) / 1024, "load_start": load0, "load_end": os.getloadavg()[0]}))


def _fit_in_child(case, K, name, cache):
    """One row's fit in a fresh process whose JAX compilation cache is the directory ``cache``."""
    from dspolicy._jax import CACHE_ENV

    p = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", case, str(K), name],
                       capture_output=True, text=True, cwd=ROOT,
                       env={**os.environ, CACHE_ENV: cache,
                            "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")})
    if p.returncode != 0:
        raise RuntimeError(f"{case} K={K} {name} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def run(cases=CASES, first_fit_repeats=FIRST_FIT_REPEATS):
    import tempfile

    rows = []
    tmp = tempfile.TemporaryDirectory(prefix="bench-scale-cache-")
    for case, K, names in cases:
        base = None
        for name in names:
            # an empty cache per row, but "scaled, cached" reads the one that "scaled" wrote
            r = _fit_in_child(case, K, name, os.path.join(tmp.name, f"{case}-{K}-{name.split(',')[0]}"))
            if name == "baseline":
                base = r
            r["speedup"] = base["seconds"] / r["seconds"] if base else None
            r["rmse_vs_baseline"] = r["rmse_train"] / base["rmse_train"] if base else None
            target = TARGETS.get((case, K))
            r["target_seconds"] = target
            rows.append(r)
            print(f"  {case:10s} K={K:2d} {name:14s} n={r['n_samples']:6d} {r['seconds']:6.2f} s "
                  f"(x{r['speedup'] or 0:.1f}) it {r['n_iter']}+{r['n_polish']} obj {r['objective']:.5f} "
                  f"rmse {r['rmse_train']:.3f} rss +{r['maxrss_growth_mb']:.0f} MB "
                  f"py {r['tracemalloc_peak_mb']:.0f} MB load {r['load_start']:.1f}-{r['load_end']:.1f}",
                  flush=True)
    # the first fit of K = 40 on 7000 samples on a machine, again: each in a fresh process with an empty cache
    repeats = [_fit_in_child("gshape7000", 40, "scaled", os.path.join(tmp.name, f"first-fit-{i}"))
               for i in range(first_fit_repeats)]
    for r in repeats:
        print(f"  gshape7000 K=40 scaled, again   {r['seconds']:6.2f} s  load {r['load_start']:.1f}-{r['load_end']:.1f}",
              flush=True)
    tmp.cleanup()  # the caches this run made, and nothing else
    return {"max_samples": MAX_SAMPLES, "upsample_steps_per_demo": UPSAMPLE, "rows": rows,
            "first_fit_repeats": [{k: r[k] for k in ("seconds", "objective", "load_start", "load_end")}
                                  for r in repeats], "cpus": os.cpu_count()}


def markdown(doc):
    """The table of docs/benchmarks.md from a result document."""
    lines = ["| data | N | K | fit | seconds | vs baseline | compiled: seconds | iterations | objective | rmse train | "
             "RSS growth MB | NumPy peak MB | load |", "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in doc["rows"]:
        it = f"{r['n_iter']}" + (f" + {r['n_polish']}" if r["n_polish"] else "")
        lines.append(f"| {r['case']} | {r['n_samples']} | {r['K']} | {r['row']} | {r['seconds']:.2f} | "
                     f"x{r['speedup']:.1f} | {'' if r.get('warm_seconds') is None else format(r['warm_seconds'], '.2f')} | {it} | {r['objective']:.5f} | {r['rmse_train']:.3f} | "
                     f"{r['maxrss_growth_mb']:.0f} | {r['tracemalloc_peak_mb']:.0f} | "
                     f"{r['load_start']:.1f}-{r['load_end']:.1f} |")
    first = [r["seconds"] for r in doc["rows"] if (r["case"], r["K"], r["row"]) == ("gshape7000", 40, "scaled")]
    first += [r["seconds"] for r in doc.get("first_fit_repeats", [])]
    if first:
        target = TARGETS[("gshape7000", 40)]
        lines.append(f"\nfirst fits of K = 40 on 7000 samples, empty cache: {len(first)}, median "
                     f"{np.median(first):.2f} s, {sum(t <= target for t in first)} of {len(first)} within {target:g} s "
                     f"({', '.join(f'{t:.2f}' for t in first)})")
    return "\n".join(lines)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _child(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    else:
        from dspolicy._io import write_json

        doc = {"benchmark": "scale", **run()}
        write_json(os.path.join(HERE, "results", "scale.json"), doc)
        print(markdown(doc))
