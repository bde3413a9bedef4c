"""Policy improvement runs: the loop of Algorithm 1 with stable exploration.

One update (dmpbbo's split: the Task gives the cost, :class:`Rollouts` is
the task solver, the optimizer is the updater)::

    X  = optimizer.ask()                    # (popsize, m)
    X' = policy.repair(optimizer.mean, X)   # "paper": shaped noise, (45)-(49)
    r  = rollouts.evaluate(X')              # costs, collisions, (41) check
    optimizer.tell(X', r.total)             # the noise actually applied
    optimizer.mean = policy.project_mean(optimizer.mean)

After each update the mean policy is rolled out once more for the history
(not counted in ``rollouts``).  A run directory holds ``config.json``,
``history.csv``, ``checkpoint.json`` (written atomically after every
update, so ``resume`` works after any interruption, kill -9 included),
``result.json``, ``model.json`` (the improved DS) and figures (written by
:mod:`dspolicy.plotting.runs`).  docs/method.md, section 3.8.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import time

import numpy as np

from .._io import atomic_write, from_json, to_json, write_json
from ..optim import Optimizer, make_optimizer, state_from_dict, state_to_dict

__all__ = ["ImprovementRun", "initial_step_sizes", "CHECKPOINT_VERSION"]

logger = logging.getLogger(__name__)

CHECKPOINT_VERSION = 1


def initial_step_sizes(policy, sigma0, sigma0_stiffness=0.5):
    """The optimizer's ``sigma0`` and per-coordinate ``stds`` for ``policy``.

    The motion entries (the ``A_k``) get ``sigma0 * RMS(A_k entries of
    theta0)``.  Extra entries (the stiffness parameters (60) of
    :func:`dspolicy.improve.impedance.stiffness_policy`) live in logit units of the
    sigmoid that maps them into ``[K_min, K_max]``, unrelated to the scale of
    the ``A_k``; they get the absolute ``sigma0_stiffness``.

    Parameters
    ----------
    policy : DSPolicy
    sigma0 : float
        Relative to the RMS of the motion part of ``policy.theta0``.
    sigma0_stiffness : float, optional
        Absolute, for the extra entries.

    Returns
    -------
    sigma0_abs : float
    stds : ndarray of shape (m,) or None
        ``None`` when the policy has no extra entries.
    """
    theta0 = policy.theta0
    motion = theta0[: policy.n_motion]
    scale = float(np.sqrt(np.mean(motion**2))) or 1.0
    sigma_abs = float(sigma0) * scale
    if policy.n_extra == 0:
        return sigma_abs, None
    stds = np.ones(theta0.size)
    stds[policy.n_motion:] = float(sigma0_stiffness) / sigma_abs
    return sigma_abs, stds


class ImprovementRun:
    """A policy-improvement run of a :class:`~dspolicy.improve.config.Task`.

    Parameters
    ----------
    task : Task
    out : str or None
        Run directory; None keeps everything in memory (used by ``compare``).
    optimizer : str or None
        Overrides ``task.config["optimizer"]["name"]``.
    exploration : str or None
        Overrides the exploration mode.
    seed : int or None
        Overrides the seed.
    """

    def __init__(self, task, out=None, *, optimizer=None, exploration=None, seed=None, updates=None):
        self.task = task
        self.out = out
        o = task.optimizer_settings()
        if optimizer is not None:
            o["name"] = optimizer
        if exploration is not None:
            o["exploration"] = exploration
        if seed is not None:
            o["seed"] = int(seed)
        if updates is not None:
            o["updates"] = int(updates)
        self.settings = o
        self.policy = task.make_policy(o["exploration"])
        self.rollouts = task.make_rollouts(self.policy)
        theta0 = self.policy.theta0
        self.sigma0, stds = initial_step_sizes(self.policy, o["sigma0"], o.get("sigma0_stiffness", 0.5))
        self.optimizer = make_optimizer(o["name"], theta0, self.sigma0, popsize=o["popsize"], seed=o["seed"],
                                        stds=stds)
        self.via_tol, self.goal_tol = task.tolerances()
        self.history = []
        self.n_rollouts = 0
        self.n_unstable = 0
        self.first_success = None
        self.seconds = 0.0
        #: mean parameters at update 0 and halfway, for the figures
        self.snapshots = {"0": theta0.tolist()}

    # -- bookkeeping --------------------------------------------------------------
    def _success(self, res, i=0):
        via_ok = bool(np.all(res.via_point_errors[i] <= self.via_tol)) if res.via_point_errors.size else True
        return bool(via_ok and not np.any(res.collided[i]) and np.all(res.goal_error[i] <= self.goal_tol)
                    and res.finite[i])

    def _row(self, update, mean_res, best_cost):
        row = {"update": update, "rollouts": self.n_rollouts, "cost_mean": float(mean_res.total[0]),
               "cost_best": float(best_cost), "sigma": float(self.optimizer.sigma)}
        for name, vals in mean_res.components.items():
            row[name] = float(vals[0])
        row["collisions"] = int(np.sum(mean_res.collided[0]))
        row["goal_error"] = float(np.max(mean_res.goal_error[0]))
        for j, e in enumerate(mean_res.via_point_errors[0]):
            row[f"via_error_{j}"] = float(e)
        row["success"] = int(self._success(mean_res))
        row["unstable"] = self.n_unstable
        return row

    # -- checkpointing ------------------------------------------------------------
    def _paths(self):
        return {name: os.path.join(self.out, name) for name in
                ("config.json", "history.csv", "checkpoint.json", "result.json", "model.json")}

    def _checkpoint(self):
        if self.out is None:
            return
        p = self._paths()
        # one file, written atomically: the optimizer state and the history always agree
        doc = {"version": CHECKPOINT_VERSION, "settings": self.settings,
               "optimizer_state": state_to_dict(self.optimizer.get_state()),
               "history": to_json(self.history, exact=True),  # inf costs restore as inf
               "n_rollouts": self.n_rollouts, "n_unstable": self.n_unstable,
               "first_success": self.first_success, "seconds": self.seconds, "snapshots": self.snapshots}
        write_json(p["checkpoint.json"], doc, indent=None)
        self._write_history()

    def _write_history(self):
        if not self.history:
            return
        keys = list(self.history[0])
        for row in self.history:
            keys += [k for k in row if k not in keys]
        buf = io.StringIO(newline="")
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for row in self.history:
            w.writerow(row)
        atomic_write(self._paths()["history.csv"], buf.getvalue())

    def resume(self):
        """Load the checkpoint of ``out``; returns False if there is none."""
        p = self._paths()
        if not os.path.exists(p["checkpoint.json"]):
            return False
        with open(p["checkpoint.json"], encoding="utf-8") as fh:
            doc = json.load(fh)
        if doc.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{p['checkpoint.json']}: unknown checkpoint version {doc.get('version')!r}")
        fixed = {k: v for k, v in to_json(self.settings).items() if k != "updates"}
        # fields added to the settings later get their defaults, so that older checkpoints still resume
        saved = {"sigma0_stiffness": 0.5, **doc["settings"]}
        if {k: v for k, v in saved.items() if k != "updates"} != fixed:
            raise ValueError(f"{self.out}: the checkpoint was made with other optimizer settings "
                             f"({doc['settings']}); use another --out or drop --resume")
        self.optimizer = Optimizer.from_state(state_from_dict(doc["optimizer_state"]))
        if len(doc["history"]) != self.optimizer.iterations:
            raise ValueError(f"{self.out}: checkpoint and optimizer state disagree "
                             f"({len(doc['history'])} vs {self.optimizer.iterations} updates)")
        self.history = from_json(doc["history"])
        self.n_rollouts = int(doc["n_rollouts"])
        self.n_unstable = int(doc["n_unstable"])
        self.first_success = doc["first_success"]
        self.seconds = float(doc["seconds"])
        self.snapshots = doc.get("snapshots", self.snapshots)
        logger.info("resuming %s after update %d", self.out, len(self.history))
        return True

    # -- the loop -----------------------------------------------------------------
    def run(self, progress=None):
        """Run the remaining updates; returns the result dict (``result.json``)."""
        if self.out is not None:
            write_json(self._paths()["config.json"], {**self.task.config, "optimizer": self.settings})
        updates = int(self.settings["updates"])
        best = min([np.inf if r["cost_best"] is None else r["cost_best"] for r in self.history], default=np.inf)
        for update in range(len(self.history) + 1, updates + 1):
            t0 = time.perf_counter()
            X = self.optimizer.ask()
            X, _ = self.policy.repair(self.optimizer.mean, X)
            res = self.rollouts.evaluate(X)
            self.n_rollouts += X.shape[0]
            self.n_unstable += res.n_unstable
            self.optimizer.tell(X, res.total)
            self.optimizer.mean = self.policy.project_mean(self.optimizer.mean)
            best = min(best, float(np.min(res.total)))
            mean_res = self.rollouts.evaluate(self.optimizer.mean[None])
            self.n_unstable += mean_res.n_unstable
            row = self._row(update, mean_res, best)
            if update == max(1, updates // 2):
                self.snapshots[str(update)] = self.optimizer.mean.tolist()
            if row["success"] and self.first_success is None:
                self.first_success = self.n_rollouts
            self.seconds += time.perf_counter() - t0
            self.history.append(row)
            self._checkpoint()
            if progress is not None:
                progress(update, updates, row)
            if self.optimizer.stop():
                logger.info("optimizer stopped: %s", self.optimizer.stop())
                break
        return self.finish()

    def finish(self):
        """Evaluate the final mean policy and write result.json and model.json."""
        mean = self.optimizer.mean
        res = self.rollouts.evaluate(mean[None])
        result = {
            "success": self._success(res),
            "final_cost": float(res.total[0]),
            "components": {k: float(v[0]) for k, v in res.components.items()},
            "via_point_errors": [float(e) for e in res.via_point_errors[0]],
            "collisions": int(np.sum(res.collided[0])),
            "goal_error": float(np.max(res.goal_error[0])),
            "rollouts": self.n_rollouts,
            "rollouts_to_success": self.first_success,
            "updates": len(self.history),
            "seconds": self.seconds,
            "unstable": self.n_unstable,
            "optimizer": self.settings["name"],
            "exploration": self.settings["exploration"],
            "seed": self.settings["seed"],
            "tolerances": {"via_point": self.via_tol, "goal": self.goal_tol},
        }
        if len(self.task.test_starts):
            test = self.task.make_rollouts(self.policy, self.task.test_starts).evaluate(mean[None])
            result["test_starts"] = {"n": int(len(self.task.test_starts)),
                                     "collisions": int(np.sum(test.collided[0])),
                                     "goal_error": float(np.max(test.goal_error[0])),
                                     "success": bool(not np.any(test.collided[0])
                                                     and np.all(test.goal_error[0] <= self.goal_tol))}
        self.result = result
        if self.out is not None:
            p = self._paths()
            write_json(p["result.json"], result)
            model = self.policy.with_theta(mean)
            model.save(p["model.json"])
        return result

    def mean_model(self):
        return self.policy.with_theta(self.optimizer.mean)

    def snapshot_list(self):
        """``[(label, theta), ...]`` at the start, middle and end of learning."""
        out = [(f"update {k}", np.asarray(v)) for k, v in sorted(self.snapshots.items(), key=lambda kv: int(kv[0]))]
        out.append((f"update {len(self.history)} (final)", self.optimizer.mean))
        return out
