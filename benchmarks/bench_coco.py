"""xNES vs. pycma's CMA-ES on COCO/BBOB functions: expected running time (ERT).

``dspolicy.optim.XNES`` against ``dspolicy.optim.CMAES`` (the adapter over
pycma), both with their default population size, on the noiseless ``bbob``
suite of the COCO platform (package ``coco-experiment``, module ``cocoex``;
the functions are compiled into the wheel, nothing is downloaded and no
observer is attached, so no COCO output files are written).

Protocol
--------
* functions f1 (sphere), f2 (separable ellipsoid), f8 (Rosenbrock),
  f10 (rotated ellipsoid), f15 (rotated Rastrigin); dimensions 2, 5, 10, 20
  (``quick``: 2 and 5); instances 1-5 of each (``quick``: 1-3).
* one *run* per (function, dimension, instance, optimizer): a budget of
  ``2000 d`` evaluations, spent on independent restarts with the same default
  population size and a new seed; each restart starts from ``x0`` uniform in
  ``[-4, 4]^d`` with ``sigma0 = 2`` and stops at the optimizer's own criteria
  (``tolx``, ``tolfun`` = 1e-12, and, for CMA-ES, pycma's ``tolstagnation``
  etc.) or when the budget is used.  The run ends as soon as
  ``f - f_opt <= 1e-8``.  Every restart's ``x0`` and seed depend only on
  (function, dimension, instance, restart number), so the two optimizers
  start from the same points.
* the costs given to the optimizers are the raw BBOB values (``f_opt`` is not
  subtracted); the last population is cut to the remaining budget, so no run
  uses more than ``2000 d`` evaluations.
* ``f_opt``: cocoex 2.8 exposes no ``f_opt`` (``Problem._f0`` refers to a
  ``final_target_fvalue1`` that does not exist), so it is ``f(x_opt)`` with
  ``x_opt`` from the unofficial ``Problem._best_parameter("print")`` (which
  writes a text file: done in a temporary directory that is deleted),
  evaluated on a separate problem object.  Checked per run: ``x_opt`` hits
  COCO's own final target (``final_target_hit``), and a run's own
  ``f - f_opt <= 1e-8`` agrees with ``final_target_hit`` of the problem it ran
  on.
* targets ``f - f_opt <= 1e-2`` and ``<= 1e-8``.  ERT (Hansen et al., COCO)
  = (evaluations summed over all runs, each counted until it first reached the
  target, or its whole budget if it never did) / (number of runs that reached
  it); ``inf`` if none did (``null`` in the JSON, like a ratio that cannot
  be formed).  Evaluations are counted one by one, so a target
  reached by the 3rd member of a population costs 3 evaluations of it.

    python benchmarks/bench_coco.py            # prints tables, writes benchmarks/results/coco.json
    python benchmarks/bench_coco.py --quick    # d = 2, 5 only
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from dspolicy._io import write_json  # noqa: E402
from dspolicy.optim import CMAES, XNES  # noqa: E402

FUNCTIONS = {1: "sphere", 2: "ellipsoid", 8: "Rosenbrock", 10: "rotated ellipsoid", 15: "rotated Rastrigin"}
DIMENSIONS = (2, 5, 10, 20)
QUICK_DIMENSIONS = (2, 5)
INSTANCES = (1, 2, 3, 4, 5)
QUICK_INSTANCES = (1, 2, 3)
BUDGET_PER_DIM = 2000
TARGETS = (1e-2, 1e-8)
FINAL_TARGET = 1e-8
SIGMA0 = 2.0
X0_BOX = 4.0
OPTIMIZERS = {"xnes": XNES, "cmaes": CMAES}


# --- cocoex helpers ----------------------------------------------------------------

def _suite(fid, dim, inst):
    """A bbob suite holding just one problem (building the whole suite takes a second)."""
    import cocoex

    return cocoex.Suite("bbob", "", f"function_indices:{fid} dimensions:{dim} instance_indices:{inst}")


@contextlib.contextmanager
def _in_tempdir():
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="bench_coco_") as tmp:
        os.chdir(tmp)
        try:
            yield tmp
        finally:
            os.chdir(old)


def f_opt(suite, fid, dim, inst):
    """``f(x_opt)`` of a bbob problem, computed on a throwaway problem object."""
    p = suite.get_problem_by_function_dimension_instance(fid, dim, inst)
    try:
        with _in_tempdir():
            p._best_parameter("print")
            xopt = np.loadtxt("._bbob_problem_best_parameter.txt").reshape(-1)
        fo = float(p(xopt))
        if not p.final_target_hit:
            raise RuntimeError(f"{p.id}: x_opt from _best_parameter does not hit COCO's final target")
        return fo
    finally:
        p.free()


def _seed(fid, dim, inst, restart):
    """Seeds of a restart: the same for both optimizers."""
    ss = np.random.SeedSequence([fid, dim, inst, restart])
    a, b = ss.generate_state(2)
    return int(a), int(b)


# --- one run ---------------------------------------------------------------------------

def one_run(task):
    """One run (restarts until the budget is used or the final target is hit).

    ``task = (optimizer name, function, dimension, instance)``; returns a dict.
    """
    name, fid, dim, inst = task
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        limits = contextlib.nullcontext()
    else:
        limits = threadpool_limits(1)
    with limits:
        return _one_run(name, fid, dim, inst)


def _one_run(name, fid, dim, inst):
    cls = OPTIMIZERS[name]
    suite = _suite(fid, dim, inst)
    fo = f_opt(suite, fid, dim, inst)
    problem = suite.get_problem_by_function_dimension_instance(fid, dim, inst)
    budget = BUDGET_PER_DIM * dim
    evals = 0
    hits = {t: None for t in TARGETS}
    best = math.inf
    restarts = []
    t0 = time.process_time()
    try:
        while evals < budget and hits[FINAL_TARGET] is None:
            x_seed, opt_seed = _seed(fid, dim, inst, len(restarts))
            x0 = np.random.default_rng(x_seed).uniform(-X0_BOX, X0_BOX, dim)
            opt = cls(x0, SIGMA0, seed=opt_seed, max_evals=budget - evals)
            start = evals
            while not opt.stop():
                X = opt.ask()
                f = []
                for x in X:
                    if evals >= budget:
                        break
                    fx = float(problem(x))
                    evals += 1
                    df = fx - fo
                    best = min(best, df)
                    for t in TARGETS:
                        if hits[t] is None and df <= t:
                            hits[t] = evals
                    f.append(fx)
                    if hits[FINAL_TARGET] is not None:
                        break
                if len(f) < len(X):
                    break
                opt.tell(X, f)
            restarts.append({"evals": evals - start,
                             "stop": sorted(opt.stop()) or ["target" if hits[FINAL_TARGET] else "budget"]})
        coco_hit = bool(problem.final_target_hit)
    finally:
        problem.free()
        suite.free()
    if coco_hit != (hits[FINAL_TARGET] is not None):
        raise RuntimeError(f"f{fid} d{dim} i{inst} {name}: own 1e-8 bookkeeping ({hits[FINAL_TARGET]}) "
                           f"disagrees with cocoex final_target_hit ({coco_hit})")
    return {"optimizer": name, "function": fid, "dimension": dim, "instance": inst, "budget": budget,
            "evals": evals, "hits": {f"{t:g}": h for t, h in hits.items()}, "best_delta_f": best,
            "n_restarts": len(restarts), "restarts": restarts, "cpu_seconds": time.process_time() - t0}


# --- ERT --------------------------------------------------------------------------------

def ert(runs, target):
    """(ERT, successes, runs) for one target over a list of run dicts."""
    key = f"{target:g}"
    succ = [r for r in runs if r["hits"][key] is not None]
    total = sum(r["hits"][key] if r["hits"][key] is not None else r["evals"] for r in runs)
    return (total / len(succ) if succ else math.inf), len(succ), len(runs)


def run(quick=False, workers=None):
    """Run the benchmark and return its results as a dict (see the module docstring).

    ``workers`` processes (default ``min(2, cpu_count)``) share the runs; the
    results do not depend on it.
    """
    import cma
    import cocoex

    dims = QUICK_DIMENSIONS if quick else DIMENSIONS
    instances = QUICK_INSTANCES if quick else INSTANCES
    tasks = [(name, fid, d, i) for d in dims for fid in FUNCTIONS for i in instances for name in OPTIMIZERS]
    # longest first (d = 20 runs dominate), for a balanced pool
    tasks.sort(key=lambda t: -t[2])
    workers = min(2, os.cpu_count() or 1) if workers is None else int(workers)
    t0 = time.perf_counter()
    if workers <= 1:
        runs = [one_run(t) for t in tasks]
    else:
        # spawn, not fork: benchmarks/run.py has JAX (multithreaded) loaded by then
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            runs = list(pool.map(one_run, tasks))
    wall = time.perf_counter() - t0
    rows = []
    for d in dims:
        for fid in FUNCTIONS:
            row = {"function": fid, "name": FUNCTIONS[fid], "dimension": d, "budget": BUDGET_PER_DIM * d}
            for name in OPTIMIZERS:
                mine = [r for r in runs if r["optimizer"] == name and r["function"] == fid and r["dimension"] == d]
                mine.sort(key=lambda r: r["instance"])
                for t in TARGETS:
                    e, s, n = ert(mine, t)
                    row[f"ert_{name}_{t:g}"] = e
                    row[f"succ_{name}_{t:g}"] = s
                    row[f"runs_{name}_{t:g}"] = n
                row[f"median_best_delta_f_{name}"] = float(np.median([r["best_delta_f"] for r in mine]))
                row[f"restarts_{name}"] = sum(r["n_restarts"] for r in mine)
                row[f"cpu_seconds_{name}"] = sum(r["cpu_seconds"] for r in mine)
            for t in TARGETS:
                a, b = row[f"ert_xnes_{t:g}"], row[f"ert_cmaes_{t:g}"]
                row[f"ratio_{t:g}"] = (a / b) if math.isfinite(a) and math.isfinite(b) else None
            rows.append(row)
    return {
        "settings": {"suite": "bbob", "functions": FUNCTIONS, "dimensions": list(dims),
                     "instances": list(instances), "budget": f"{BUDGET_PER_DIM} * d evaluations per run",
                     "restarts": "independent, same default popsize 4 + floor(3 ln d), new seed",
                     "x0": f"uniform in [-{X0_BOX:g}, {X0_BOX:g}]^d", "sigma0": SIGMA0,
                     "targets": list(TARGETS), "optimizer_options": "defaults (tolx = tolfun = 1e-12)",
                     "quick": bool(quick), "workers": workers},
        "versions": {"coco-experiment": cocoex.__version__, "cma": cma.__version__, "numpy": np.__version__},
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "wall_seconds": wall,
        "rows": rows,
        "runs": runs,
    }


# --- output -------------------------------------------------------------------------------

def _fmt_ert(x):
    """An ERT for the tables: ``inf`` (or ``None``, as read back from the JSON) when never reached."""
    return "inf" if x is None or not math.isfinite(x) else f"{x:.0f}"


def markdown(result):
    """Markdown tables, one per target."""
    out = []
    for t in TARGETS:
        k = f"{t:g}"
        out.append(f"\nTarget f - f_opt <= {k} (ERT in evaluations; ratio = ERT xNES / ERT CMA-ES)\n")
        out.append("| f | d | ERT xNES | ERT CMA-ES | ratio | xNES succ | CMA-ES succ |")
        out.append("|---|---:|---:|---:|---:|---:|---:|")
        for r in result["rows"]:
            ratio = "" if r[f"ratio_{k}"] is None else f"{r[f'ratio_{k}']:.2f}"
            out.append(f"| f{r['function']} {r['name']} | {r['dimension']} | {_fmt_ert(r[f'ert_xnes_{k}'])} | "
                       f"{_fmt_ert(r[f'ert_cmaes_{k}'])} | {ratio} | "
                       f"{r[f'succ_xnes_{k}']}/{r[f'runs_xnes_{k}']} | {r[f'succ_cmaes_{k}']}/{r[f'runs_cmaes_{k}']} |")
    out.append("\nMedian best f - f_opt per run, restarts and CPU seconds (sum over instances)\n")
    out.append("| f | d | median best xNES | median best CMA-ES | restarts xNES | restarts CMA-ES "
               "| CPU s xNES | CPU s CMA-ES |")
    out.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in result["rows"]:
        out.append(f"| f{r['function']} | {r['dimension']} | {r['median_best_delta_f_xnes']:.2g} | "
                   f"{r['median_best_delta_f_cmaes']:.2g} | {r['restarts_xnes']} | {r['restarts_cmaes']} | "
                   f"{r['cpu_seconds_xnes']:.1f} | {r['cpu_seconds_cmaes']:.1f} |")
    out.append(f"\nwall time {result['wall_seconds']:.1f} s with {result['settings']['workers']} worker(s)")
    return "\n".join(out)


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    result = run(quick="--quick" in sys.argv)
    print(markdown(result))
    path = write_json(os.path.join(HERE, "results", "coco.json"), {"benchmark": "coco", **result})
    print(f"wrote {os.path.relpath(path)}")
