"""Policy improvement runs: the loop of Algorithm 1 with stable exploration.

One update (dmpbbo's split: the Task gives the cost, :class:`Rollouts` is
the task solver, the optimizer is the updater)::

    X  = optimizer.ask()                    # (popsize, m)
    X' = policy.repair(optimizer.mean, X)   # "paper": shaped noise, (45)-(49)
    r  = rollouts.evaluate(X', growth=g)    # costs, collisions, (41) check
    optimizer.tell(X', r.total)             # the noise actually applied
    optimizer.mean = policy.project_mean(optimizer.mean)

``g`` (:func:`growth`) grows the obstacles from the imitated DS's depth in
them to full size over the first ``optimizer.obstacle_growth`` of the
updates of each restart.  After each update the mean policy is rolled out
once more, with the task's obstacles, for the history (not counted in
``rollouts``).  The budget is ``optimizer.updates x
optimizer.popsize`` rollouts.  When the run stalls without success (the
mean's cost improved by less than :data:`STALL_TOL` over the last
:data:`STALL_UPDATES` updates, or the optimizer's own stop criteria), it
restarts from the initial policy with twice the population, at most
``optimizer.restarts`` times (IPOP, docs/method.md, section 3.9); the
rollouts of every restart count in the budget.  The result
(``optimizer.result``) is by default the best mean seen at any update (a
success first, then the lower cost; the rollouts are deterministic, so its
cost is exact): the last mean can have drifted out of a success that an
earlier one held.  ``"final"`` is Algorithm 1's final mean; after restarts,
the best of the restarts' final means.

Every result reports how well the improved policy keeps the skill:
``imitation_error``, ``imitation_error_initial`` (of the imitated DS) and
their ratio (:func:`dspolicy.evaluate.imitation.imitation_error`), the error
as a fraction of the workspace diagonal, and ``speed_ratio``, the ratio of
the peak speeds (:func:`dspolicy.evaluate.imitation.peak_speed`).

A run directory holds ``config.json``, ``history.csv``, ``checkpoint.json``
(written atomically after every update, so ``resume`` works after any
interruption, kill -9 included), ``result.json``, ``model.json`` (the improved DS) and figures (written by
:mod:`dspolicy.plotting.runs`).  docs/method.md, section 3.8.
"""

from __future__ import annotations

import hashlib
import logging
import os
import time

import numpy as np

from .._io import WriteBehind, to_json, write_json
from .._rundir import RunDir
from ..evaluate.imitation import imitation_error, peak_speed
from ..limits import GIB
from ..optim import make_optimizer, state_to_dict
from .checkpoint import CHECKPOINT_VERSION, CheckpointError, CheckpointText, check_sizes, read_checkpoint
from .policy import matrix_scale
from .schema import config_hash

__all__ = ["ImprovementRun", "run_settings", "run_identity", "initial_step_sizes", "imitation_report", "local_report",
           "stalled", "growth", "RUN_FILES"]

logger = logging.getLogger(__name__)

#: a run stalls when the mean's cost improved by less than this fraction over the last STALL_UPDATES updates
STALL_TOL = 1e-3
STALL_UPDATES = 30
#: the files an improvement run writes in its folder (dspolicy._rundir.RunDir owns them)
RUN_FILES = ("config.json", "history.csv", "checkpoint.json", "result.json", "model.json", "costs.png",
             "rollouts.png")


def policy_hash(policy):
    """SHA-256 of what the rollouts of ``policy`` depend on: ``theta0``, the fixed weights, the speed's matrices and a
    learned Lyapunov function's ``P`` (``A_k = R^-1 A~_k R``)."""
    h = hashlib.sha256()
    speed = () if policy.speed_A is None else (policy.speed_A,)
    lyap = () if policy.lyapunov_matrix is None else (policy.lyapunov_matrix,)
    for a in (policy.theta0, *policy.weight_params(), *speed, *lyap):
        a = np.ascontiguousarray(np.asarray(a, float))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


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
    sigma_abs = float(sigma0) * matrix_scale(policy)  # the matrices: the gates of local components start at 0
    if policy.n_extra == 0:
        return sigma_abs, None
    stds = np.ones(theta0.size)
    stds[policy.n_motion:] = float(sigma0_stiffness) / sigma_abs
    return sigma_abs, stds


def imitation_report(task, policy, theta, goal_tol):
    """``imitation_error`` of ``theta`` and of ``theta0``, and their ratio, from the demonstrations' starts,
    and ``speed_ratio``, the ratio of their peak speeds (:func:`dspolicy.evaluate.imitation.peak_speed`).

    The rollouts have the task's horizon but not its obstacles: the error
    measures the path the policy draws, also where the imitated DS would run
    into an obstacle (a collision is a failure of the task, reported apart).
    ``imitation_error_fraction`` is ``imitation_error`` over the workspace
    diagonal ``L``, a scale that does not shrink with how well the fit drew
    the demonstrations.  Without demonstrations (``model.path``) the
    imitation entries are None and the speeds are measured from the training
    starts.
    """
    demos = task.demos
    starts = task.starts if demos is None else np.asarray(demos.positions[:, 0], float)
    ro = task.make_rollouts(policy, starts, obstacles=False)
    X = ro.trajectories(np.array([policy.theta0, theta]))
    v0, v1 = (float(v) for v in peak_speed(X, ro.dt))
    out = {"imitation_error": None, "imitation_error_initial": None, "imitation_ratio": None,
           "imitation_error_fraction": None, "speed_ratio": v1 / v0 if v0 > 0 and np.isfinite(v1) else None}
    if demos is not None:
        ref = [demos.trajectory(i)[0] for i in range(demos.n_demos)]
        goal = np.asarray(policy.attractor, float)
        before, after = (imitation_error(X[j], ref, goal, goal_tol) for j in (0, 1))
        out.update(imitation_error=after, imitation_error_initial=before,
                   imitation_ratio=after / before if before > 0 else None,
                   imitation_error_fraction=after / task.workspace_diagonal)
    return out


def local_report(policy, theta):
    """The local components of ``policy`` (docs/method.md, section 3.11) and how far ``theta`` opened them:
    ``[{"centre", "std", "weight_at_centre"}]`` (weight 0: shut), [] without any."""
    if not policy.n_local:
        return []
    c = policy.means_x[policy.K_model:]
    w = policy.weights(c, theta)[np.arange(policy.n_local), policy.K_model + np.arange(policy.n_local)]
    std = np.sqrt(np.max(np.linalg.eigvalsh(policy.covariances_x[policy.K_model:]), axis=1))
    return [{"centre": ci.tolist(), "std": float(si), "weight_at_centre": float(wi)} for ci, si, wi in zip(c, std, w)]


def stalled(history, restart):
    """Whether the mean's cost in ``history`` (the rows of restart ``restart``) stopped improving.

    Stalled: at least ``2 STALL_UPDATES`` updates, and the best of the last
    ``STALL_UPDATES`` is not better than the best before them by
    ``STALL_TOL`` (relative).
    """
    costs = np.array([row["cost_mean"] for row in history if row.get("restart", 0) == restart], float)
    if costs.size < 2 * STALL_UPDATES:
        return False
    before, last = np.min(costs[:-STALL_UPDATES]), np.min(costs[-STALL_UPDATES:])
    if not np.isfinite(before):
        return not np.isfinite(last)
    return last > before - STALL_TOL * abs(before)


def growth(history, restart, settings):
    """The obstacles' size for the next update's samples (:meth:`Rollouts.obstacle_params`).

    It rises linearly from 0 at the first update of restart ``restart`` to 1
    after ``ceil(optimizer.obstacle_growth x optimizer.updates)`` updates
    (docs/method.md, section 3.9); a function of the history, so a resume is
    exact.  The mean, its success and the result always see the task's
    obstacles.  (The run uses 1 when the initial path enters no obstacle.)
    """
    n = int(np.ceil(float(settings.get("obstacle_growth", 0.0)) * int(settings["updates"])))
    done = sum(1 for r in history if r.get("restart", 0) == restart)
    return 1.0 if n == 0 else min(1.0, done / n)


def better_mean(best, update, row, theta):
    """The best mean so far (``optimizer.result = "best"``), after the mean ``theta`` of ``update``.

    ``best`` is None or ``{"theta", "success", "cost", "update"}``; ``row`` is
    the update's history row.  A success beats a failure, then the lower
    cost wins (a non-finite cost counts as inf); a tie keeps the earlier.
    """
    cost = float(row["cost_mean"]) if np.isfinite(row["cost_mean"]) else np.inf
    if best is not None and (not row["success"], cost) >= (not best["success"], float(best["cost"])):
        return best
    return {"theta": np.asarray(theta, float).tolist(), "success": bool(row["success"]), "cost": cost,
            "update": int(update)}


def decide(run):
    """After an update of ``run`` (an :class:`ImprovementRun`): why it stops (a string), or None to go on,
    restarting it (IPOP) on a stall.

    A function of the run's state; the loop writes its outcome (``run.stopped``, the restart) in the
    same checkpoint as the update, so that no interruption falls between them (docs/method.md, section 3.8).
    """
    if run.first_success is None and run._stalled():
        if run.restarts >= int(run.settings.get("restarts", 0)):
            return f"stopped without success: {_reasons(run.optimizer.stop()) or 'stalled'}"
        run._restart()
        return None
    if run.optimizer.stop():
        return f"stopped: {_reasons(run.optimizer.stop())}"
    return None


def _reasons(stop):
    """An optimizer's stop criteria (:meth:`Optimizer.stop`) as text: ``"tolx=1e-12, stagnation=50"``."""
    return ", ".join(f"{k}={v}" for k, v in stop.items())


def run_settings(task, *, optimizer=None, exploration=None, seed=None, updates=None):
    """The resolved ``[optimizer]`` table of a run of ``task`` with these overrides (None: the config's)."""
    o = task.optimizer_settings()
    for key, value in (("name", optimizer), ("exploration", exploration), ("seed", seed), ("updates", updates)):
        if value is not None:
            o[key] = int(value) if key in ("seed", "updates") else value
    return o


def run_identity(task, settings):
    """A run's identity: the hash of ``task``'s resolved config with the ``settings`` of :func:`run_settings`."""
    return config_hash({**task.config, "optimizer": settings})


class ImprovementRun:
    """A policy-improvement run of a :class:`~dspolicy.improve.config.Task`.

    Parameters
    ----------
    task : Task
    out : str, RunDir or None
        Run directory; None keeps everything in memory (used by ``compare``).
        A folder is opened as a :class:`dspolicy._rundir.RunDir` (locked,
        owned) by :meth:`open`, which :meth:`run` calls if needed; an open
        ``RunDir`` is used as it is.
    optimizer : str or None
        Overrides ``task.config["optimizer"]["name"]``.
    exploration : str or None
        Overrides the exploration mode.
    seed : int or None
        Overrides the seed.
    """

    def __init__(self, task, out=None, *, optimizer=None, exploration=None, seed=None, updates=None):
        self.task = task
        self.rundir = out if isinstance(out, RunDir) else None
        self.out = out.root if isinstance(out, RunDir) else out
        if self.rundir is not None and self.rundir.manifest is None:
            raise ValueError("ImprovementRun: pass a RunDir after RunDir.open(), or a folder")
        o = self.settings = run_settings(task, optimizer=optimizer, exploration=exploration, seed=seed,
                                         updates=updates)
        #: the run's identity: the hash of the resolved config with these settings
        self.identity = run_identity(task, o)
        self.policy = task.make_policy(o["exploration"], o["speed"], o["local_width"])
        self.rollouts = task.make_rollouts(self.policy)
        theta0 = self.policy.theta0
        self.policy_hash = policy_hash(self.policy)
        self.sigma0, self._stds = initial_step_sizes(self.policy, o["sigma0"], o.get("sigma0_stiffness", 0.5))
        self.optimizer = self._new_optimizer(0)
        #: the final means of the restarts before the current one
        self.restart_finals = []
        #: the best mean so far: {"theta", "success", "cost", "update"} (see better_mean), or None
        self.best_mean = None
        #: why the run stopped before its budget (the optimizer's stop criteria, a stall), or None;
        #: in the checkpoint, so that a resumed run stops where a fresh one does
        self.stopped = None
        #: the result's policy, set by finish() (choose_result)
        self.final_theta = None
        self.via_tol, self.goal_tol = task.tolerances()
        self.history = []
        self._text = CheckpointText()  # the checkpoint's text, what only grows encoded once
        self._writes = WriteBehind()  # the checkpoints, written while the next update runs
        self.n_rollouts = 0
        self.n_unstable = 0
        self.first_success = None
        self.seconds = 0.0
        #: mean parameters at update 0 and halfway, for the figures
        self.snapshots = {"0": theta0.tolist()}

    def _new_optimizer(self, restart):
        """The optimizer of restart ``restart``: from ``theta0``, popsize ``2^restart`` times the configured one."""
        o = self.settings
        return make_optimizer(o["name"], self.policy.theta0, self.sigma0, popsize=int(o["popsize"]) * 2**restart,
                              seed=int(o["seed"]) + 1000 * restart,
                              max_memory=self.task.config["limits"]["memory_gib"] * GIB, stds=self._stds)

    @property
    def budget(self):
        """The run's rollouts: ``optimizer.updates x optimizer.popsize``."""
        return int(self.settings["updates"]) * int(self.settings["popsize"])

    def _stalled(self):
        """Whether the current restart stalls: the optimizer's stop criteria, or a mean that stopped improving."""
        return bool(self.optimizer.stop()) or stalled(self.history, self.restarts)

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
        return {name: os.path.join(self.out, name) for name in RUN_FILES}

    def open(self, *, resume=False, fresh=False, owner="improve"):
        """Lock and check the run folder, and load its checkpoint if ``resume``; returns ``self``.

        A resume is refused, before anything is written, unless the
        checkpoint was made with the same resolved config (its hash) and the
        same initial policy (the fitted model); ``fresh`` (the demo) replaces
        an earlier run of the same ``owner``.
        """
        if self.out is None:
            return self
        if self.rundir is None:
            self.rundir = RunDir(self.out, "improve", RUN_FILES, owner=owner,
                                 inputs=[self.task.config["model"]["path"]]).open(
                resume=resume, fresh=fresh, identity=self.identity, has_run="checkpoint.json")
        try:
            if resume and not self._load_checkpoint():
                logger.info("no checkpoint in %s; starting a new run", self.out)
        except BaseException:
            self.close()
            self.rundir = None
            raise
        return self

    def close(self):
        """Release the run folder's lock."""
        if self.rundir is not None:
            self.rundir.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _checkpoint(self):
        if self.out is None:
            return
        p = self._paths()
        # one file, written atomically: the optimizer state and the history always agree
        doc = {"version": CHECKPOINT_VERSION, "config_hash": self.identity, "policy_hash": self.policy_hash,
               "settings": self.settings,
               "optimizer_state": state_to_dict(self.optimizer.get_state(), raw=True),  # arrays: each row once
               "history": None,  # the rows, lossless (inf costs restore as inf), each encoded once
               "n_rollouts": self.n_rollouts, "n_unstable": self.n_unstable,
               "first_success": self.first_success, "seconds": self.seconds, "snapshots": self.snapshots,
               "restart_finals": [c.tolist() for c in self.restart_finals],
               "best_mean": to_json(self.best_mean, exact=True), "stopped": self.stopped}
        files = [(p["checkpoint.json"], self._text.checkpoint(doc, self.history))]
        self._writes.submit(files + ([(p["history.csv"], self._text.csv(self.history))] if self.history else []))

    def resume(self):
        """Open the run folder and load its checkpoint; returns False if there is none (see :meth:`open`)."""
        self.open(resume=True)
        return bool(self.history)

    def _load_checkpoint(self):
        path = self._paths()["checkpoint.json"]
        if not os.path.exists(path):
            return False
        ck = read_checkpoint(path, self.identity)
        if ck["policy_hash"] != self.policy_hash:
            raise CheckpointError(f"{path}: made from another model (the data or the fit changed); --resume needs "
                                  f"the same model, or use another --out")
        check_sizes(path, ck, self.policy.theta0.size)
        optimizer, history = ck["optimizer"], ck["history"]
        if len(history) > int(self.settings["updates"]):
            raise CheckpointError(f"{path}: the run has done {len(history)} updates, more than optimizer.updates = "
                                  f"{self.settings['updates']}; resume with --updates {len(history)} or more")
        counts, first, snapshots = ck["counts"], ck["first_success"], ck["snapshots"] or self.snapshots
        self.restart_finals = [np.asarray(c, float) for c in ck["restart_finals"]]
        self.best_mean = ck["best_mean"]
        self.optimizer, self.history = optimizer, history
        self.n_rollouts, self.n_unstable, self.seconds = counts
        self.first_success, self.snapshots = first, snapshots
        self.stopped = ck["stopped"]
        if not ck["decided"] and any(r.get("restart", 0) == self.restarts for r in history):
            # version 4 wrote the update's checkpoint before its stop or restart: decide now, as the run did
            self.stopped = decide(self)
        logger.info("resuming %s after update %d%s", self.out, len(self.history),
                    "" if self.stopped is None else f" (it had {self.stopped})")
        return True

    # -- the loop -----------------------------------------------------------------
    def run(self, progress=None):
        """Run the remaining updates; returns the result dict (``result.json``)."""
        opened_here = self.out is not None and self.rundir is None
        if opened_here:
            self.open()
        try:
            return self._run(progress)
        finally:
            self._writes.flush()  # the last update's checkpoint is on disk when run() returns or raises
            if opened_here:  # run() opened the folder, so run() releases it; open() and resume() leave that to close()
                self.close()

    def _run(self, progress):
        if self.out is not None:
            write_json(self._paths()["config.json"], {**self.task.config, "optimizer": self.settings})
        updates, budget = int(self.settings["updates"]), self.budget
        best = min([np.inf if r["cost_best"] is None else r["cost_best"] for r in self.history], default=np.inf)
        for update in range(len(self.history) + 1, updates + 1):
            if self.stopped is not None or self.n_rollouts + self.optimizer.popsize > budget:
                break
            t0 = time.perf_counter()
            X = self.optimizer.ask()
            X, _ = self.policy.repair(self.optimizer.mean, X)
            g = growth(self.history, self.restarts, self.settings) if self.rollouts.can_grow else 1.0
            res = self.rollouts.evaluate(X, growth=g)
            self.n_rollouts += X.shape[0]
            self.n_unstable += res.n_unstable
            self.optimizer.tell(X, res.total)
            self.optimizer.mean = self.policy.project_mean(self.optimizer.mean)
            if g == 1.0:  # costs under growing obstacles are not the task's
                best = min(best, float(np.min(res.total)))
            mean_res = self.rollouts.evaluate(self.optimizer.mean[None])
            self.n_unstable += mean_res.n_unstable
            row = self._row(update, mean_res, best)
            row["restart"], row["popsize"], row["growth"] = self.restarts, int(self.optimizer.popsize), g
            self.best_mean = better_mean(self.best_mean, update, row, self.optimizer.mean)
            row["cost_best_mean"] = float(self.best_mean["cost"])
            if update == max(1, updates // 2):
                self.snapshots[str(update)] = self.optimizer.mean.tolist()
            if row["success"] and self.first_success is None:
                self.first_success = self.n_rollouts
            self.seconds += time.perf_counter() - t0
            self.history.append(row)
            self.stopped = decide(self)  # the stop, or a restart, goes into this update's checkpoint
            self._checkpoint()
            if progress is not None:
                progress(update, updates, row)
            if self.stopped is not None:
                logger.info("optimizer %s", self.stopped)
        self._writes.flush()
        return self.finish()

    @property
    def restarts(self):
        """The restarts so far."""
        return len(self.restart_finals)

    def _restart(self):
        """IPOP: keep the final mean, start again from ``theta0`` with twice the population."""
        self.restart_finals.append(np.array(self.optimizer.mean, float))
        self.optimizer = self._new_optimizer(self.restarts)
        logger.info("restart %d after %d rollouts: popsize %d", self.restarts, self.n_rollouts,
                    self.optimizer.popsize)

    def choose_result(self):
        """The result's policy and its update (``optimizer.result``): the best mean seen, or
        (``"final"``) the final mean, after restarts the best of the restarts' final means; update 0
        is the initial policy (no update ran)."""
        if self.settings["result"] == "best" and self.best_mean is not None:
            return np.asarray(self.best_mean["theta"], float), int(self.best_mean["update"])
        ends = {int(row.get("restart", 0)): int(row["update"]) for row in self.history}  # each restart's last
        thetas = [*self.restart_finals, np.asarray(self.optimizer.mean, float)]
        i = 0
        if len(thetas) > 1:
            res = self.rollouts.evaluate(np.array(thetas))
            keys = [(not self._success(res, j), float(res.total[j])) for j in range(len(thetas))]
            i = min(range(len(thetas)), key=keys.__getitem__)
        return thetas[i], ends.get(i, 0)

    def finish(self):
        """Evaluate the result's policy (:meth:`choose_result`) and write result.json and model.json."""
        mean, update = self.choose_result()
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
            **{k: self.settings[k] for k in ("exploration", "speed", "seed", "result")},
            "tolerances": {"via_point": self.via_tol, "goal": self.goal_tol},
            "restarts": self.restarts,
            "result_update": update,
            "n_steps": int(self.rollouts.n_steps),
            "reference": self.task.reference,
            **imitation_report(self.task, self.policy, mean, self.goal_tol),
            "local_components": local_report(self.policy, mean),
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
        self.final_theta = mean
        return result

    def _result_theta(self):
        """The result's policy once :meth:`finish` ran, else the current mean."""
        return self.optimizer.mean if self.final_theta is None else self.final_theta

    def mean_model(self):
        return self.policy.with_theta(self._result_theta())

    def snapshot_list(self):
        """``[(label, theta), ...]`` in update order: the start, the middle, the result and, when the
        result is an earlier mean, the final one (``"update 9 (best)"``, ``"update 20 (final)"``)."""
        snaps = {int(k): (f"update {k}", np.asarray(v)) for k, v in self.snapshots.items()}
        n = len(self.history)
        if self.final_theta is not None and self.result["result_update"] != n:
            k = self.result["result_update"]
            snaps[k] = (f"update {k} ({self.result['result']})", self.final_theta)
        snaps[n] = (f"update {n} (final)", np.asarray(self.optimizer.mean, float))
        return [snaps[k] for k in sorted(snaps)]
