"""Optimizers compared on one task over seeds: rollouts to success and cost curves.

``dspolicy compare`` runs it; the paper's comparison (its method converging
after 1000 rollouts against 2000 for CMA-ES) is measured this way, not
assumed (docs/method.md, section 7).
"""

from __future__ import annotations

import numpy as np

from .config import EXPLORATION, OPTIMIZERS, ConfigError
from .run import ImprovementRun

__all__ = ["parse_entries", "quartiles", "compare"]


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


def compare(task, entries, seeds, *, updates=None, progress=None, on_entry=None):
    """Run every optimizer of ``entries`` with seeds ``0..seeds-1`` on ``task``, in memory.

    Parameters
    ----------
    task : Task
    entries : list of (label, optimizer, exploration or None)
        From :func:`parse_entries`.
    seeds : int
        ``>= 1``.
    updates : int or None
        Overrides ``optimizer.updates``.
    progress : callable or None
        ``progress(label, seed, updates)`` returns the per-update callback
        of that run (see :meth:`ImprovementRun.run`), or None.
    on_entry : callable or None
        ``on_entry(label, summary)`` after the seeds of one entry.

    Returns
    -------
    dict
        The ``compare.json`` document: ``seeds``, ``optimizers`` (label ->
        rollouts to success per seed, success rate, median and quartiles,
        final costs, imitation ratios per seed and their median),
        ``unstable_total`` and ``curves`` (label -> per seed
        ``{"rollouts": [...], "cost": [...]}``).
    """
    if not (isinstance(seeds, int) and seeds >= 1):
        raise ConfigError(f"seeds: must be an integer >= 1, got {seeds!r}")
    summary, curves, unstable_total = {}, {}, 0
    for label, opt, mode in entries:
        per_seed, finals, curve, ratios, speeds = [], [], [], [], []
        for seed in range(seeds):
            run = ImprovementRun(task, None, optimizer=opt, exploration=mode, seed=seed, updates=updates)
            res = run.run(None if progress is None else progress(label, seed, run.settings["updates"]))
            per_seed.append(res["rollouts_to_success"])
            finals.append(res["final_cost"])
            ratios.append(res["imitation_ratio"])
            speeds.append(res["speed_ratio"])
            unstable_total += res["unstable"]
            curve.append({"rollouts": [r["rollouts"] for r in run.history],
                          "cost": [r["cost_mean"] for r in run.history]})
        med, q1, q3 = quartiles(per_seed)
        summary[label] = {"rollouts_to_success": per_seed,
                          "success_rate": float(np.mean([v is not None for v in per_seed])),
                          "median": med, "q1": q1, "q3": q3,
                          "final_cost_median": float(np.median(finals)), "final_costs": finals,
                          "imitation_ratios": ratios,
                          "imitation_ratio_median": quartiles(ratios)[0],
                          "speed_ratios": speeds, "speed_ratio_median": quartiles(speeds)[0],
                          "exploration": run.settings["exploration"], "optimizer": opt}
        curves[label] = curve
        if on_entry is not None:
            on_entry(label, summary[label])
    return {"seeds": seeds, "optimizers": summary, "unstable_total": unstable_total, "curves": curves}
