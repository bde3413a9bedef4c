"""A task suite: every task of a folder, improved by several optimizers over seeds, on default settings.

``dspolicy suite benchmarks/tasks`` runs it (docs/improvement.md).  Each
``*.toml`` / ``*.json`` file of the folder is one task config; each is
fitted once, then improved by every optimizer entry (``xnes-chart``,
``cmaes``, ...; :func:`dspolicy.improve.compare.parse_entries`) with seeds
``0..seeds-1``.  The document it returns (``suite.json``) holds one record
per run and a summary

- per task and entry: the success rate, the median and IQR of the rollouts
  to success, the median imitation ratio (all runs and successful runs), and
  the unstable policies evaluated;
- per entry over the suite: the success rate over (task, seed) pairs, the
  median rollouts to success, the median imitation ratio over the runs and
  the largest per-task median over the successful runs;
- the paper's claim, re-tested: per task, the median rollouts to success of
  each xNES entry over that of CMA-ES (where both succeed at least once).

A run's record carries its identity (the hash of its resolved config), so a
suite that was interrupted continues with the runs it has not done
(``resume``), and a changed task is run again.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .._engine import Engine
from .compare import job_folder, quartiles, run_job
from .config import ConfigError, load_config, prepare_task
from .run import ImprovementRun, run_identity, run_settings

__all__ = ["load_suite", "run_suite", "summarize", "suite_markdown", "SUITE_VERSION"]

logger = logging.getLogger(__name__)

#: 2: records have speed_ratio and imitation_error_fraction
SUITE_VERSION = 2
#: what a run's record keeps of its result.json
RECORD_KEYS = ("success", "rollouts_to_success", "rollouts", "final_cost", "imitation_error",
               "imitation_error_initial", "imitation_ratio", "imitation_error_fraction", "speed_ratio", "unstable", "restarts", "collisions", "goal_error",
               "via_point_errors", "seconds", "n_steps")


def load_suite(folder, names=None):
    """The task configs of ``folder``: ``[(name, path, doc), ...]`` sorted by name.

    ``names`` (a list) keeps only those tasks; an unknown name is a ConfigError.
    """
    if not os.path.isdir(folder):
        raise ConfigError(f"suite: {folder} is not a folder of task configs")
    found = {os.path.splitext(f)[0]: os.path.join(folder, f) for f in sorted(os.listdir(folder))
             if f.endswith((".toml", ".json")) and not f.startswith(".")}
    if not found:
        raise ConfigError(f"suite: {folder} holds no task configs (*.toml, *.json)")
    if names is not None:
        unknown = [n for n in names if n not in found]
        if unknown:
            raise ConfigError(f"--tasks: no task {unknown[0]!r} in {folder}; it has {', '.join(sorted(found))}")
        found = {n: found[n] for n in names}
    out = []
    for name, path in sorted(found.items()):
        doc = load_config(path)
        if not isinstance(doc, dict):
            raise ConfigError(f"{path}: a task config must be a table, got a {type(doc).__name__}")
        if isinstance(doc.get("task"), dict) and doc["task"].get("rollouts", "model") != "model":
            raise ConfigError(f"{path}: task.rollouts = {doc['task']['rollouts']!r}: the suite runs model rollouts "
                              "only; run this task with dspolicy improve or compare")
        out.append((name, path, doc))
    return out


def run_suite(tasks, entries, seeds, *, updates=None, done=(), progress=None, on_run=None, keep_theta=True, jobs=1,
              engine=None, out=None, on_job=None):
    """Run every entry with every seed on every task.

    Parameters
    ----------
    tasks : list of (name, path, doc)
        From :func:`load_suite`.
    entries : list of (label, optimizer, exploration or None)
    seeds : int
    updates : int or None
        Overrides ``optimizer.updates``.
    done : sequence of dict
        Records of an earlier suite run; a run with the same task, entry,
        seed, identity and ``updates`` is not run again.
    progress : callable or None
        ``progress(task, label, seed, updates)`` returns the per-update callback.
    on_run : callable or None
        ``on_run(record, records)`` for each reused record, then after each
        run as it ends.
    jobs : int
        Jobs run in this many worker processes at once (a local Dask
        cluster, :class:`dspolicy._engine.Engine`): first one fit per task,
        then one job per (task, entry, seed) run.  The records are the same
        as a serial run's, in the same order; ``progress`` is not called in
        the workers.
    engine : Engine or None
        Where the jobs run, instead of ``jobs`` (e.g. on a scheduler); an
        inline engine runs them here, one after another.
    out : str or None
        The suite's folder: each (task, entry, seed) run is a job of
        :func:`dspolicy.improve.compare.run_job` in its own folder,
        ``out/jobs/<task>/<entry>-seed<k>-u<updates>-<identity>`` (its checkpoint
        after every update, ``job.json`` once finished), so a suite run again
        reads its finished runs back and resumes the others from their
        checkpoints; a changed task or other ``updates`` gets new folders.  None: in memory.
    on_job : callable or None
        ``on_job(key, record, status)`` as each run ends (``key``:
        ``"<task>/<entry>-seed<k>"``), and ``on_job(None, None, status)`` for
        the progress display (:meth:`dspolicy._engine.Engine.run`).

    Returns
    -------
    records : list of dict
    figures : dict name -> dict
        Per task, what the suite figure draws: ``d``, ``demos``, ``before``
        and ``after`` (rollouts of the imitated DS and of the first entry's
        seed-0 policy from the training starts), ``via_points``, ``obstacles``.
    """
    if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
        raise ConfigError(f"seeds: must be an integer >= 1, got {seeds!r}")
    # the identity (config hash) leaves out optimizer.updates, so --updates is part of the key
    previous = {(r["task"], r["optimizer"], r["seed"], r["identity"], r.get("updates_override")): r for r in done}
    prepared = []
    for name, path, doc in tasks:  # every task is checked before the first fit
        if updates is not None:
            doc = {**doc, "optimizer": {**doc.get("optimizer", {}), "updates": int(updates)}}
        try:
            task = prepare_task(doc)
            task.check_limits(runs=len(entries) * seeds)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
        prepared.append((name, task, doc))
    n_runs = len(prepared) * len(entries) * seeds
    engine = Engine(max(1, min(int(jobs), n_runs))) if engine is None else engine
    records, jobs_, rank = [], [], {}
    with engine:
        # the fits first, one job per task; the fitted tasks come back here (the figures) and go to every worker
        fitted = engine.run(_fit_task, [(name, (task,)) for name, task, _ in prepared])
        for name, _, _ in prepared:
            task = fitted[name]
            for label, opt, mode in entries:
                for seed in range(seeds):
                    rank[(name, label, seed)] = len(rank)
                    settings = run_settings(task, optimizer=opt, exploration=mode, seed=seed)
                    identity = run_identity(task, settings)
                    rec = previous.get((name, label, seed, identity, updates))
                    if rec is not None:
                        records.append(rec)
                        if on_run is not None:
                            on_run(rec, records)
                        continue
                    cb = None
                    if progress is not None and engine.inline:
                        cb = progress(name, label, seed, settings["updates"])
                    jobs_.append((f"{name}/{label}-seed{seed}",
                                  (name, label, opt, mode, seed, identity, updates, keep_theta, out, cb)))

        def on_done(key, rec, status):
            if key is not None:
                records.append(rec)
                if on_run is not None:
                    on_run(rec, records)
            if on_job is not None:
                on_job(key, rec, status)

        engine.run(_run_job, jobs_, shared=fitted, on_done=on_done, reused=len(records))
    records.sort(key=lambda r: rank[(r["task"], r["optimizer"], r["seed"])])  # a serial run's order
    figures = {}
    for name, _, _ in prepared:
        first = next((r for r in records if r["task"] == name and "theta" in r), None)
        if first is None:
            figures[name] = None
            continue
        label, opt, mode = next(e for e in entries if e[0] == first["optimizer"])
        run = ImprovementRun(fitted[name], None, optimizer=opt, exploration=mode, seed=first["seed"])
        figures[name] = _figure_data(fitted[name], run, np.asarray(first["theta"], float))
    return records, figures


def _fit_task(task):
    """A suite's task, fitted (a job: in a worker, a copy of the task)."""
    return task.fit(logger.info)


def _job_record(run, res):
    """What a suite job keeps of its run (``job.json``; :func:`dspolicy.improve.compare.run_job`'s ``record``)."""
    return {"identity": run.identity, "exploration": run.settings["exploration"], "speed": run.settings["speed"],
            **{k: res[k] for k in RECORD_KEYS}, "theta": run.final_theta.tolist()}


def _run_job(tasks, name, label, opt, mode, seed, identity, updates, keep_theta, out, progress):
    """One (task, entry, seed) run of a suite, a job of :func:`dspolicy.improve.compare.run_job`: its record.

    ``tasks``: name -> fitted task (the engine's shared argument).
    """
    task = tasks[name]
    # a changed task, or other updates, is another job, in another folder (the old one is kept)
    tag = f"u{run_settings(task)['updates']}-{identity[:10]}"
    folder = None if out is None else job_folder(out, label, seed, task=name, tag=tag)
    job = run_job(task, folder, opt, mode, seed, None, progress, record=_job_record, owner="suite")
    rec = {"task": name, "optimizer": label, "seed": seed, "identity": identity, "updates_override": updates,
           **{k: v for k, v in job.items() if k != "identity"}}
    if not keep_theta:
        del rec["theta"]
    return rec


def _figure_data(task, run, theta):
    ro = task.make_rollouts(run.policy)
    X = ro.trajectories(np.array([run.policy.theta0, theta]))
    demos = task.demos
    return {"d": task.d, "before": X[0], "after": X[1], "via_points": task.via_points, "obstacles": task.obstacles,
            "demos": None if demos is None else [demos.trajectory(i)[0] for i in range(demos.n_demos)],
            "label": run.settings["name"] + "-" + run.settings["exploration"]}


def _median(values):
    vals = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.median(vals)) if vals else None


def summarize(records, entries):
    """The summary of :mod:`dspolicy.improve.suite`'s docstring from the run records."""
    labels = [e[0] for e in entries]
    tasks = list(dict.fromkeys(r["task"] for r in records))
    per_task = {}
    for t in tasks:
        per_task[t] = {}
        for label in labels:
            rs = [r for r in records if r["task"] == t and r["optimizer"] == label]
            if not rs:
                continue
            med, q1, q3 = quartiles([r["rollouts_to_success"] if r["success"] else None for r in rs])
            per_task[t][label] = {
                "runs": len(rs), "success_rate": float(np.mean([r["success"] for r in rs])),
                "rollouts_median": med, "rollouts_q1": q1, "rollouts_q3": q3,
                "imitation_ratio_median": _median([r["imitation_ratio"] for r in rs]),
                "imitation_ratio_median_success": _median([r["imitation_ratio"] for r in rs if r["success"]]),
                "imitation_fraction_median_success": _median([r["imitation_error_fraction"] for r in rs
                                                              if r["success"]]),
                "speed_ratio_median": _median([r["speed_ratio"] for r in rs]),
                "unstable": int(sum(r["unstable"] for r in rs)),
            }
    overall = {}
    for label in labels:
        rs = [r for r in records if r["optimizer"] == label]
        if not rs:
            continue
        succ_medians = [per_task[t][label]["imitation_ratio_median_success"] for t in tasks if label in per_task[t]]
        succ_medians = [v for v in succ_medians if v is not None]
        med, q1, q3 = quartiles([r["rollouts_to_success"] if r["success"] else None for r in rs])
        overall[label] = {
            "runs": len(rs), "success_rate": float(np.mean([r["success"] for r in rs])),
            "rollouts_median": med, "rollouts_q1": q1, "rollouts_q3": q3,
            "imitation_ratio_median": _median([r["imitation_ratio"] for r in rs]),
            "imitation_ratio_worst_task": max(succ_medians) if succ_medians else None,
            "speed_ratio_median": _median([r["speed_ratio"] for r in rs]),
            "unstable": int(sum(r["unstable"] for r in rs)),
        }
    claim = {}
    base = [lb for lb in labels if lb.split("-")[0] == "cmaes"]
    for label in [lb for lb in labels if lb.split("-")[0] == "xnes"]:
        for b in base:
            ratios = {}
            for t in tasks:
                x, c = per_task[t].get(label, {}), per_task[t].get(b, {})
                if x.get("rollouts_median") and c.get("rollouts_median"):
                    ratios[t] = x["rollouts_median"] / c["rollouts_median"]
            claim[f"{label}/{b}"] = {"per_task": ratios, "median": _median(list(ratios.values())),
                                     "tasks_compared": len(ratios)}
    return {"per_task": per_task, "overall": overall, "xnes_vs_cmaes": claim}


def plural(n, word):
    """``"1 task"``, ``"2 tasks"``."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def _percent(v):
    return "" if v is None else f" ({100 * v:.2g} %)"


def suite_markdown(doc):
    """The tables of a ``suite.json`` document as Markdown (``suite.md``)."""
    s, labels = doc["summary"], doc["optimizers"]
    n_tasks = len({r["task"] for r in doc["records"]})
    lines = [f"{plural(n_tasks, 'task')}, {plural(doc['seeds'], 'seed')} per task and optimizer.", "",
             "| optimizer | success | median rollouts to success (IQR) | median imitation ratio (all runs) | "
             "worst task (its median over its successful runs) | median peak speed ratio | unstable |",
             "|---|---|---|---|---|---|---|"]
    for label in labels:
        o = s["overall"].get(label)
        if o is None:
            continue
        iqr = "" if o["rollouts_median"] is None else f" ({o['rollouts_q1']:g}-{o['rollouts_q3']:g})"
        lines.append(f"| {label} | {o['success_rate']:.0%} of {o['runs']} | {_fmt(o['rollouts_median'], 'g')}{iqr} | "
                     f"{_fmt(o['imitation_ratio_median'], '.2f')} | {_fmt(o['imitation_ratio_worst_task'], '.2f')} | "
                     f"{_fmt(o['speed_ratio_median'], '.2f')} | {o['unstable']} |")
    lines += ["", "Per task: success rate, median rollouts to success, median imitation ratio of the successful "
              "runs (in brackets: their median imitation error, in % of the workspace diagonal).", "", "| task | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for task, per in s["per_task"].items():
        cells = []
        for label in labels:
            c = per.get(label)
            cells.append("" if c is None else f"{c['success_rate']:.0%}, {_fmt(c['rollouts_median'], 'g')}, "
                                              f"x{_fmt(c['imitation_ratio_median_success'], '.2f')}"
                                              f"{_percent(c['imitation_fraction_median_success'])}")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    if s["xnes_vs_cmaes"]:
        lines += ["", "xNES against CMA-ES: median over the tasks where both succeeded at least once of "
                  "(xNES's median rollouts to success / CMA-ES's); below 1, xNES is faster.", "",
                  "| comparison | tasks compared | median ratio |", "|---|---|---|"]
        for key, c in s["xnes_vs_cmaes"].items():
            lines.append(f"| {key} | {c['tasks_compared']} | {_fmt(c['median'], '.2f')} |")
    return "\n".join(lines) + "\n"
