"""The LASA handwriting benchmark, following the ds-opt evaluation protocol.

The protocol of the published SEDS / LPV-DS comparisons (Figueroa and
Billard, ds-opt ``evaluate_SEDS.m``):

- the 26 single-pattern shapes (not ``Multi_Models_*``);
- demonstrations 1-4 train, 5-7 test; every 2nd sample of each;
- ``rmse`` and ``edot`` of the velocity field on all train / test samples;
- reproductions start at sample 20 of each demonstration, are integrated
  with forward Euler at ``dt = 0.01`` for at most 3000 steps, and stop once
  within 0.1 of the goal;
- the DTW distance of each reproduction against its own demonstration.

Units are the dataset's (mm, mm/s).  The published SEDS figures (MSE
objective) under this protocol, averaged over the 26 shapes, are
:data:`SEDS_PUBLISHED`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time

import numpy as np

from .._engine import Engine
from .._io import from_json, to_json, write_json
from .._rundir import RunDir, read_job
from ..data import LASA_SINGLE_PATTERN, load_lasa
from ..exceptions import DSPolicyError
from ..learn import StableDS, load_model
from ..learn.stability import matrix_name
from . import metrics

logger = logging.getLogger(__name__)

#: the protocol's constants
SUBSAMPLE = 2
TRAIN = (0, 1, 2, 3)
TEST = (4, 5, 6)
START_INDEX = 19  # sample 20 in MATLAB's 1-based indexing
DT = 0.01
MAX_STEPS = 3000
TOL = 0.1

#: SEDS (MSE objective) under this protocol, mean over the 26 shapes
SEDS_PUBLISHED = {"rmse_train": 3.58, "rmse_test": 6.34, "dtwd_train": 2782.0, "dtwd_test": 3954.0}


def _reproduce(model, demos):
    """Protocol reproductions of ``demos``: trimmed trajectories and arrival flags."""
    starts = demos.positions[:, START_INDEX]
    traj = model.simulate(starts, DT, MAX_STEPS)
    goal = model.attractor_
    trimmed = [metrics.trim_at_arrival(t, goal, TOL) for t in traj]
    arrived = metrics.reached_goal(traj, goal, TOL)
    return trimmed, np.asarray(arrived, bool)


def evaluate_model(model, train, test):
    """All protocol metrics of a fitted model on a train / test split.

    Returns
    -------
    dict
        ``rmse_*``, ``edot_*``, ``dtwd_*``, ``sea_*`` for ``*`` in train,
        test; ``converged_fraction``; ``max_sym_eig``; and the reproductions
        under ``"repro_train"`` / ``"repro_test"`` (lists of arrays).
    """
    out = {}
    for split, demos in (("train", train), ("test", test)):
        X, Xdot = demos.stacked()
        pred = model.predict(X)
        out[f"rmse_{split}"] = metrics.rmse(pred, Xdot)
        out[f"edot_{split}"] = metrics.edot(pred, Xdot)
        trimmed, arrived = _reproduce(model, demos)
        refs = [demos.trajectory(i)[0] for i in range(demos.n_demos)]
        out[f"dtwd_{split}"] = float(np.mean([metrics.dtw_distance(r, g) for r, g in zip(trimmed, refs)]))
        out[f"sea_{split}"] = float(np.mean([metrics.swept_error_area(r, g) for r, g in zip(trimmed, refs)]))
        out[f"arrived_{split}"] = arrived
        out[f"repro_{split}"] = trimmed
    arrived = np.concatenate([out.pop("arrived_train"), out.pop("arrived_test")])
    out["converged_fraction"] = float(np.mean(arrived))
    out["max_sym_eig"] = model.check_stability().max_sym_eig
    return out


def split_shape(name):
    """The protocol's train and test Demonstrations of one shape."""
    demos = load_lasa(name).subsample(SUBSAMPLE)
    return demos.select(list(TRAIN)), demos.select(list(TEST))


def default_model(objective="rmse", n_components=10, random_state=0, **kwargs):
    """The StableDS configuration used for ``dspolicy benchmark lasa``."""
    params = dict(objective=objective, n_components=n_components, random_state=random_state,
                  n_restarts=1, convergence={"dt": DT, "n_steps": MAX_STEPS, "tol": TOL,
                                             "start_index": START_INDEX})
    params.update(kwargs)
    return StableDS(**params)


_PER_SHAPE_KEYS = ("rmse_train", "rmse_test", "edot_train", "edot_test", "dtwd_train", "dtwd_test",
                   "sea_train", "sea_test", "converged_fraction", "max_sym_eig", "fit_seconds")


JOB_FILES = ("job.json", "model.json")
#: the format of a (shape, repetition) job's job.json
JOB_VERSION = 1


def job_folder(out, name, rep):
    """The run folder of repetition ``rep`` of shape ``name`` under ``out``."""
    return os.path.join(os.path.abspath(out), f"{name}-rep{rep}")  # absolute: workers may run elsewhere


def fit_job(name, objective, n_components, seed, model_kwargs, folder=None):
    """One (shape, repetition) job: fit the protocol's model, evaluate it; a pure function of its arguments.

    Parameters
    ----------
    name : str
        A LASA shape.
    objective, n_components, seed, model_kwargs
        Of :func:`default_model` (``seed`` is its ``random_state``).
    folder : str or None
        The job's run folder (:func:`job_folder`): a finished job
        (``job.json``, ``model.json``) is read back instead of fitted again;
        one made with other settings is refused.

    Returns
    -------
    metrics : dict
        The per-shape keys of the ``--json`` document (``rmse_train``, ...,
        ``fit_seconds``), ``K`` and ``eps``.
    model : StableDS
    """
    kept = {k: v for k, v in model_kwargs.items() if not (k == "lyapunov" and v == "identity")}  # as before it
    settings = {"shape": name, "objective": objective, "n_components": n_components, "seed": seed,
                "model_kwargs": kept, "protocol": [SUBSAMPLE, TRAIN, TEST, START_INDEX, DT, MAX_STEPS, TOL]}
    identity = hashlib.sha256(json.dumps(to_json(settings), sort_keys=True).encode()).hexdigest()
    if folder is None:
        return _fit_job(name, objective, n_components, seed, model_kwargs)
    with RunDir(folder, "lasa", JOB_FILES, owner="benchmark").open(resume=True, identity=identity,
                                                                     has_run="job.json") as rd:
        path = rd.path("job.json")
        if os.path.exists(path) and os.path.exists(rd.path("model.json")):
            doc = read_job(path, JOB_VERSION, identity, ("metrics",), "a job of these benchmark settings",
                           error=DSPolicyError)
            return from_json(doc["metrics"]), load_model(rd.path("model.json"))
        metrics, model = _fit_job(name, objective, n_components, seed, model_kwargs)
        model.save(rd.path("model.json"))
        write_json(path, {"version": JOB_VERSION, "identity": identity, "settings": settings, "metrics": metrics},
                   exact=True)
    return metrics, model


def _fit_job(name, objective, n_components, seed, model_kwargs):
    train, test = split_shape(name)
    model = default_model(objective, n_components, seed, **model_kwargs)
    t0 = time.perf_counter()
    model.fit(train)
    seconds = time.perf_counter() - t0
    res = evaluate_model(model, train, test)
    metrics = {k: float(res[k]) for k in _PER_SHAPE_KEYS if k != "fit_seconds"}
    metrics.update(fit_seconds=seconds, K=int(model.n_components_), eps=float(model.eps_))
    return metrics, model


def _shape_row(reps):
    row = {"K": int(np.median([r["K"] for r in reps]))}
    for key in _PER_SHAPE_KEYS:
        vals = [r[key] for r in reps]
        if key == "converged_fraction":
            row[key] = float(np.min(vals))
        elif key == "max_sym_eig":
            row[key] = float(np.max(vals))
        else:
            row[key] = float(np.mean(vals))
    row["eps"] = float(np.max([r["eps"] for r in reps]))
    return row


def run(shapes=None, *, objective="rmse", n_components=10, repetitions=1, seed=0, model_kwargs=None,
        progress=None, keep_models=False, engine=None, out=None):
    """Run the protocol and return the ``--json`` document.

    Parameters
    ----------
    shapes : sequence of str or None
        Defaults to the 26 single-pattern shapes.
    objective : str
        StableDS objective.
    n_components : int or "bic"
    repetitions : int
        Fits per shape with seeds ``seed, seed+1, ...``; metrics are
        averaged (the worst converged fraction and stability margin are
        kept).
    model_kwargs : dict or None
        Further StableDS arguments.
    progress : callable or None
        Called as ``progress(i, n, name, shape_result)`` once the
        repetitions of shape ``i`` are done.
    keep_models : bool
        Also return ``(name, model, train, test, repro_train, repro_test)``
        tuples of the last repetition, for plotting.
    engine : dspolicy._engine.Engine or None
        Where the (shape, repetition) jobs (:func:`fit_job`) run (started);
        None runs them here, one after another.  The document is the same
        whatever the engine, but for the fit times.
    out : str or None
        A folder for the jobs' run folders (:func:`job_folder`); the
        finished ones are read back instead of fitted again.

    Returns
    -------
    doc : dict
        ``{"protocol": "ds-opt", "objective", "shapes": {NAME: {...}},
        "summary": {...}}``; with ``keep_models`` a tuple ``(doc, models)``.
    """
    shapes = list(LASA_SINGLE_PATTERN if shapes is None else shapes)
    model_kwargs = dict(model_kwargs or {})
    engine = Engine(1) if engine is None else engine
    reps = int(repetitions)
    jobs = [(f"{name}-rep{r}", (name, objective, n_components, seed + r, model_kwargs,
                                None if out is None else job_folder(out, name, r)))
            for name in shapes for r in range(reps)]
    results, rows = {}, {}

    def on_done(key, result, status):
        if key is None:
            return
        results[key] = result
        while len(rows) < len(shapes):  # the shapes whose repetitions are all done, in order
            name = shapes[len(rows)]
            keys = [f"{name}-rep{r}" for r in range(reps)]
            if not all(k in results for k in keys):
                break
            rows[name] = _shape_row([results[k][0] for k in keys])
            if progress is not None:
                progress(len(rows) - 1, len(shapes), name, rows[name])

    engine.run(fit_job, jobs, on_done=on_done)
    per_shape = {name: rows[name] for name in shapes}
    kept = []
    if keep_models:
        for name in shapes:
            model = results[f"{name}-rep{reps - 1}"][1]
            train, test = split_shape(name)
            kept.append((name, model, train, test, _reproduce(model, train)[0], _reproduce(model, test)[0]))
    doc = {
        "protocol": "ds-opt",
        "objective": objective,
        "settings": {"n_components": n_components, "repetitions": reps, "seed": seed,
                     "subsample": SUBSAMPLE, "dt": DT, "max_steps": MAX_STEPS, "tol": TOL,
                     "start_sample": START_INDEX + 1, **{k: v for k, v in model_kwargs.items()}},
        "shapes": per_shape,
        "summary": summarize(per_shape),
        "seds_published": SEDS_PUBLISHED,
    }
    return (doc, kept) if keep_models else doc


def summarize(per_shape):
    """Means over shapes, the worst convergence and margin, the median fit time."""
    rows = list(per_shape.values())

    def col(key):
        return np.array([r[key] for r in rows], float)

    return {
        "rmse_train_mean": float(col("rmse_train").mean()),
        "rmse_test_mean": float(col("rmse_test").mean()),
        "edot_train_mean": float(col("edot_train").mean()),
        "edot_test_mean": float(col("edot_test").mean()),
        "dtwd_train_mean": float(col("dtwd_train").mean()),
        "dtwd_test_mean": float(col("dtwd_test").mean()),
        "sea_train_mean": float(col("sea_train").mean()),
        "sea_test_mean": float(col("sea_test").mean()),
        "converged_fraction_min": float(col("converged_fraction").min()),
        "max_sym_eig_max": float(col("max_sym_eig").max()),
        "fit_seconds_median": float(np.median(col("fit_seconds"))),
        "n_shapes": len(rows),
    }


def markdown_table(doc):
    """The per-shape and summary tables of a ``run`` document, as Markdown.

    With a learned Lyapunov function the eigenvalue column is that of ``A~_k + A~_k^T``,
    ``A~_k = R A_k R^-1``, ``R^T R = P`` (docs/method.md, section 2.11).
    """
    At = matrix_name(doc.get("settings", {}).get("lyapunov", "identity"))
    lines = ["| shape | K | rmse train | rmse test | edot train | edot test | DTWD train | DTWD test "
             f"| converged | max eig({At}+{At}^T) | fit s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in doc["shapes"].items():
        lines.append(
            f"| {name} | {r['K']} | {r['rmse_train']:.2f} | {r['rmse_test']:.2f} | {r['edot_train']:.3f} "
            f"| {r['edot_test']:.3f} | {r['dtwd_train']:.0f} | {r['dtwd_test']:.0f} "
            f"| {r['converged_fraction']:.2f} | {r['max_sym_eig']:.3g} | {r['fit_seconds']:.2f} |")
    s = doc["summary"]
    p = doc["seds_published"]
    lines += [
        "",
        "| summary | dspolicy | published SEDS | change |",
        "|---|---:|---:|---:|",
        f"| rmse train (mean) | {s['rmse_train_mean']:.2f} | {p['rmse_train']:.2f} "
        f"| {100 * (s['rmse_train_mean'] / p['rmse_train'] - 1):+.0f}% |",
        f"| rmse test (mean) | {s['rmse_test_mean']:.2f} | {p['rmse_test']:.2f} "
        f"| {100 * (s['rmse_test_mean'] / p['rmse_test'] - 1):+.0f}% |",
        f"| DTWD train (mean) | {s['dtwd_train_mean']:.0f} | {p['dtwd_train']:.0f} "
        f"| {100 * (s['dtwd_train_mean'] / p['dtwd_train'] - 1):+.0f}% |",
        f"| DTWD test (mean) | {s['dtwd_test_mean']:.0f} | {p['dtwd_test']:.0f} "
        f"| {100 * (s['dtwd_test_mean'] / p['dtwd_test'] - 1):+.0f}% |",
        f"| converged fraction (worst shape) | {s['converged_fraction_min']:.2f} | | |",
        f"| max eig({At}_k + {At}_k^T) (worst shape) | {s['max_sym_eig_max']:.3g} | | |",
        f"| fit seconds (median) | {s['fit_seconds_median']:.2f} | | |",
    ]
    return "\n".join(lines)
