"""Optimizers compared on one task over seeds: rollouts to success and cost curves.

``dspolicy compare`` runs it; the paper's comparison (its method converging
after 1000 rollouts against 2000 for CMA-ES) is measured this way, not
assumed (docs/method.md, section 7).

Each (optimizer, seed) pair is one job (:func:`run_job`), a pure function
of the task, the optimizer and the seed, run by a
:class:`dspolicy._engine.Engine` (inline, or on Dask workers).  With an
output folder each job has its own run folder, ``jobs/<entry>-seed<k>``,
with the improvement run's checkpoint after every update and ``job.json``
once it has finished: a comparison run again reads the finished jobs back,
resumes the unfinished ones from their checkpoints, and returns the same
document (docs/cluster.md).
"""

from __future__ import annotations

import os

import numpy as np

from .._engine import Engine
from .._io import from_json, write_json
from .._jobs import job_update
from .._rundir import RunDir, read_job
from .checkpoint import CheckpointError, read_checkpoint
from .config import EXPLORATION, OPTIMIZERS, ConfigError
from .run import RUN_FILES, ImprovementRun, run_identity, run_settings

__all__ = ["parse_entries", "quartiles", "compare", "run_job", "job_folder", "JOB_VERSION"]

#: the format of a finished job's job.json
JOB_VERSION = 1
#: the files of a job's run folder: an improvement run's and job.json
JOB_FILES = RUN_FILES + ("job.json",)


def parse_entries(spec):
    """``"xnes,cmaes,xnes-chart"`` -> ``[(label, optimizer, exploration or None), ...]``.

    Raises
    ------
    ConfigError
        For an unknown optimizer or exploration mode, or an empty list.
    """
    entries = []
    for item in [s.strip() for s in str(spec).split(",") if s.strip()]:
        opt, _, mode = item.partition("-")
        if opt not in OPTIMIZERS or mode not in ("",) + EXPLORATION:
            raise ConfigError(f"optimizers: unknown entry {item!r}; use {list(OPTIMIZERS)}, "
                              f"optionally with -paper or -chart")
        if any(e[0] == item for e in entries):
            raise ConfigError(f"optimizers: {item!r} is listed twice")
        entries.append((item, opt, mode or None))
    if not entries:
        raise ConfigError("optimizers: give at least one optimizer")
    return entries


def quartiles(values):
    """``(median, q1, q3)`` of the values that are not None; ``(None, None, None)`` if there are none."""
    vals = np.array([v for v in values if v is not None], float)
    if vals.size == 0:
        return None, None, None
    q1, med, q3 = np.percentile(vals, [25, 50, 75])
    return float(med), float(q1), float(q3)


def job_folder(out, label, seed, task=None, tag=None):
    """The run folder of the job ``(label, seed)`` of a comparison written to ``out``: ``out/jobs/<label>-seed<k>``;
    of the suite's task ``task``, ``out/jobs/<task>/<label>-seed<k>-<tag>``."""
    where = (os.path.abspath(out), "jobs") + (() if task is None else (task,))  # absolute: workers run elsewhere
    return os.path.join(*where, f"{label}-seed{seed}" + ("" if tag is None else f"-{tag}"))


def _record(run, res):
    return {"rollouts_to_success": res["rollouts_to_success"], "final_cost": res["final_cost"],
            "imitation_ratio": res["imitation_ratio"], "speed_ratio": res["speed_ratio"],
            "unstable": res["unstable"], "exploration": run.settings["exploration"],
            "curve": {"rollouts": [r["rollouts"] for r in run.history],
                      "cost": [r["cost_mean"] for r in run.history]}}


def finished_job(folder):
    """Whether the job folder ``folder`` holds a finished job (its ``job.json``)."""
    return folder is not None and os.path.isfile(os.path.join(folder, "job.json"))


def run_job(task, folder, optimizer, exploration, seed, updates, progress=None, *, record=_record, owner="compare"):
    """One (optimizer, seed) job of a comparison (or of the suite); what :func:`compare` keeps of it.

    Parameters
    ----------
    task : Task
        Fitted.
    folder : str or None
        The job's run folder (:func:`job_folder`), or None to run in memory.
        A folder with ``job.json`` is read back (nothing runs); one with a
        checkpoint is resumed from it (exactly: docs/method.md, section 3.8).
        A folder whose run was made with another config is refused.
    optimizer, exploration, seed, updates
        The overrides of :class:`~dspolicy.improve.run.ImprovementRun`.
    progress : callable or None
        The per-update callback of :meth:`ImprovementRun.run`.
    record : callable
        ``record(run, result)``: what the job keeps (in ``job.json``) of the
        finished run and its result; by default compare's record (below).
    owner : str
        Who runs the job folder (its :class:`~dspolicy._rundir.RunDir` owner).

    Returns
    -------
    dict
        ``rollouts_to_success``, ``final_cost``, ``imitation_ratio``,
        ``speed_ratio``, ``unstable``, ``exploration`` and ``curve``
        (``{"rollouts": [...], "cost": [...]}`` per update); or what ``record`` returns.
    """
    kw = dict(optimizer=optimizer, exploration=exploration, seed=seed, updates=updates)
    given = progress

    def progress(update, total, row):  # the sweep's line counts the updates (and a cancelled job stops here)
        job_update(update, total)
        if given is not None:
            given(update, total, row)

    if folder is None:
        run = ImprovementRun(task, None, **kw)
        return record(run, run.run(progress))
    settings = run_settings(task, **kw)
    identity, n_updates = run_identity(task, settings), int(settings["updates"])
    rd = RunDir(folder, "improve", JOB_FILES, owner=owner, inputs=[task.config["model"]["path"]])
    with rd.open(resume=True, identity=identity, has_run="checkpoint.json"):
        path = rd.path("job.json")
        if os.path.exists(path):
            doc = read_job(path, JOB_VERSION, identity, ("record",), f"a finished job of this {'comparison' if owner == 'compare' else owner}",
                           error=CheckpointError)
            _same_updates(path, doc.get("updates"), n_updates)
            return from_json(doc["record"])
        ck = rd.path("checkpoint.json")
        resume = os.path.exists(ck)
        if resume:  # the config hash leaves out optimizer.updates, and the run depends on it
            _same_updates(ck, read_checkpoint(ck, identity)["updates"], n_updates)
        run = ImprovementRun(task, rd, **kw).open(resume=resume)
        rec = record(run, run.run(progress))
        write_json(path, {"version": JOB_VERSION, "identity": identity, "updates": n_updates, "record": rec},
                   exact=True)
    return rec


def _same_updates(path, theirs, ours):
    if theirs != ours:
        raise CheckpointError(f"{path}: a job with optimizer.updates = {theirs}, and this comparison has {ours} "
                              f"(the obstacles' growth and the budget depend on it); use another --out")


def compare(task, entries, seeds, *, updates=None, progress=None, on_entry=None, out=None, engine=None,
            on_job=None):
    """Run every optimizer of ``entries`` with seeds ``0..seeds-1`` on ``task``.

    Parameters
    ----------
    task : Task
        Fitted.
    entries : list of (label, optimizer, exploration or None)
        From :func:`parse_entries`.
    seeds : int
        ``>= 1``.
    updates : int or None
        Overrides ``optimizer.updates``.
    progress : callable or None
        ``progress(label, seed, updates)`` returns the per-update callback
        of that run (see :meth:`ImprovementRun.run`), or None; called for
        every job before the first runs.  Inline engines only.
    on_entry : callable or None
        ``on_entry(label, summary)`` for each entry, in order, once all jobs are done.
    out : str or None
        The comparison's folder: each job runs in :func:`job_folder`, and
        finished jobs are read back instead of run again.  None: in memory.
    engine : Engine or None
        Where the jobs run (started); None runs them inline.
    on_job : callable or None
        ``on_job(key, record, status)`` as each job ends (see :meth:`Engine.run`).

    Returns
    -------
    dict
        The ``compare.json`` document: ``seeds``, ``optimizers`` (label ->
        rollouts to success per seed, success rate, median and quartiles,
        final costs, imitation ratios per seed and their median),
        ``unstable_total`` and ``curves`` (label -> per seed
        ``{"rollouts": [...], "cost": [...]}``).  The same whatever the engine.
    """
    if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
        raise ConfigError(f"seeds: must be an integer >= 1, got {seeds!r}")
    engine = Engine(1) if engine is None else engine
    if progress is not None and not engine.inline:
        raise ValueError("compare: per-update progress needs an inline engine")
    jobs, done = [], {}
    for label, opt, mode in entries:
        for seed in range(seeds):
            key, folder = f"{label}-seed{seed}", None if out is None else job_folder(out, label, seed)
            if finished_job(folder):  # read back here: not sent to a worker
                done[key] = run_job(task, folder, opt, mode, seed, updates)
                continue
            cb = None
            if progress is not None:
                cb = progress(label, seed, run_settings(task, updates=updates)["updates"])
            jobs.append((key, (folder, opt, mode, seed, updates, cb)))
    ran = engine.run(run_job, jobs, shared=task, on_done=on_job, reused=len(done))
    records = {**done, **ran}
    summary, curves, unstable_total = {}, {}, 0
    for label, opt, _ in entries:
        recs = [records[f"{label}-seed{seed}"] for seed in range(seeds)]
        per_seed = [r["rollouts_to_success"] for r in recs]
        finals = [r["final_cost"] for r in recs]
        ratios = [r["imitation_ratio"] for r in recs]
        speeds = [r["speed_ratio"] for r in recs]
        unstable_total += sum(r["unstable"] for r in recs)
        med, q1, q3 = quartiles(per_seed)
        summary[label] = {"rollouts_to_success": per_seed,
                          "success_rate": float(np.mean([v is not None for v in per_seed])),
                          "median": med, "q1": q1, "q3": q3,
                          "final_cost_median": float(np.median(finals)), "final_costs": finals,
                          "imitation_ratios": ratios,
                          "imitation_ratio_median": quartiles(ratios)[0],
                          "speed_ratios": speeds, "speed_ratio_median": quartiles(speeds)[0],
                          "exploration": recs[-1]["exploration"], "optimizer": opt}
        curves[label] = [r["curve"] for r in recs]
    if on_entry is not None:
        for label in summary:
            on_entry(label, summary[label])
    return {"seeds": seeds, "optimizers": summary, "unstable_total": unstable_total, "curves": curves}
