"""Rollouts on the simulated arm, for the high level; the summary of one run.

A rollout executes one DS from one start on a :class:`~dspolicy.robot.panda.PandaSim` under the impedance
controller (:func:`~dspolicy.robot.panda.run_ds`) and returns the tool trajectory the arm produced, sampled at
the task's step, and where and why it stopped: at the first contact between a robot geom and the scene, or at
the first joint-speed or torque-limit violation (docs/method.md, section 3.3; docs/robot.md).  Nothing here
knows about policies or costs: :class:`dspolicy.improve.executed.ExecutedRollouts` turns these trajectories into
the costs of the kinematic rollouts, and a higher layer (the command line) plugs an :class:`ArmExecutor` into
the task.  One :class:`PandaSim` is built once and reset between rollouts; :func:`rollout_chunk` is a function
of (sim, chunk of (model, start) pairs) that an engine runs on its workers (:meth:`dspolicy._engine.Engine.map_sim`,
each worker building its own simulator once, docs/cluster.md).
"""

from __future__ import annotations

import numpy as np

from ..scenes import DEFAULT_ARM  # the arm's settings of a task (task.arm): one home, shared with the schema
from .executor import SimExecutor, rows
from .panda import run_ds
from .tracking import sample_stopped

__all__ = ["arm_rollout", "rollout_chunk", "evaluate_population", "ArmExecutor", "run_summary", "DEFAULT_ARM"]


def _ratio(sim, dt):
    r = float(dt) / sim.dt
    if not (r >= 1 and abs(r - round(r)) < 1e-9):
        raise ValueError(f"dt must be a whole multiple of the arm's step {sim.dt:g} s, got {dt!r}")
    return int(round(r))


def arm_rollout(sim, model, x0, n_steps, dt, *, k_p=1000.0, max_acceleration=None, force=None):
    """One rollout of ``model`` from ``x0`` on the arm, stopped at the first contact or limit violation.

    Parameters
    ----------
    sim : PandaSim
        Reset here (at the IK posture of ``x0``).
    model : fitted 3-D DS (``predict``, ``simulate``)
    x0 : array (3,)
        The start, world coordinates.
    n_steps, dt : int, float
        The task's horizon ``T`` and step (a whole multiple of the arm's 1 ms); the arm runs
        ``T dt`` seconds (``T dt / 1 ms + 1`` steps).
    k_p, max_acceleration, force
        As in :func:`~dspolicy.robot.panda.run_ds`.

    Returns
    -------
    dict
        ``x`` (T+1, 3): the tool at ``t = 0, dt, .., T dt``; after a stop, the samples before it, then the
        tool where it stopped (frozen to the end); ``stop_step``: ``t_c``, the task steps taken before the stop
        (``ceil(i / r)`` for a stop at arm step ``i``, ``r = dt / 1 ms``), -1 if none; ``stop_reason``
        (``"contact"``, a joint speed or torque beyond its limit, or None); ``contacts``, ``contact_bodies``,
        ``arm_steps`` (arm steps run), ``wall`` (s).
    """
    r = _ratio(sim, dt)
    n = int(n_steps) * r + 1
    res = run_ds(sim, model, x0, duration=n * sim.dt, k_p=k_p, force=force, max_acceleration=max_acceleration,
                 record_every=n, stop_on_contact=True, stop_on_torque=True)
    x = res["x"]
    X, t_c = sample_stopped(x, res["stop_step"], n_steps, r)
    return {"x": X, "stop_step": t_c, "stop_reason": res["stop_reason"], "contacts": res["contacts"],
            "contact_bodies": res["contact_bodies"], "arm_steps": len(x),
            "wall": len(x) * sim.dt / max(res["real_time_factor"], 1e-12)}


def rollout_chunk(sim, chunk, n_steps, dt, **run_kw):
    """:func:`arm_rollout` of each ``(model, x0)`` pair of ``chunk``, one after the other on ``sim``: a list of
    its dicts, in the chunk's order.  Each rollout resets ``sim``, so that its result does not depend on the
    rollouts run before it on the same simulator (what lets an engine cut a population into chunks anyhow)."""
    return [arm_rollout(sim, m, x0, n_steps, dt, **run_kw) for m, x0 in chunk]


def _pairs(models, starts):
    starts = np.atleast_2d(np.asarray(starts, float))
    return [(m, x0) for m in models for x0 in starts], len(starts)


def evaluate_population(sim, models, starts, n_steps, dt, **run_kw):
    """:func:`arm_rollout` of every model from every start, one after the other on ``sim``: a list (P) of lists
    (S) of its dicts.  ``run_kw``: ``k_p``, ``max_acceleration``, ``force``."""
    pairs, n_starts = _pairs(models, starts)
    return rows(rollout_chunk(sim, pairs, n_steps, dt, **run_kw), n_starts)


class ArmExecutor(SimExecutor):
    """The arm as a rollout executor of the high level: one :class:`PandaSim`, built on first use, reused.

    Parameters
    ----------
    base : array (3,)
        The robot base (world coordinates, on the table).
    k_p : float
        Translational stiffness (N/m).
    max_acceleration : float or None
        The start ramp (m/s^2), :func:`~dspolicy.robot.panda.start_ramp`.
    scene : {"bucket", "empty"}
    force : array (3,) or None
        A constant external force (N) on the tool.
    engine : dspolicy._engine.Engine or None
        Where the rollouts run (:class:`~dspolicy.robot.executor.SimExecutor`): the population x starts is cut
        into chunks, each a job of :func:`rollout_chunk`; the results are the same, bit for bit.

    Calling it, ``executor(models, starts, n_steps, dt)``, is :func:`evaluate_population` on its sim.
    """

    def __init__(self, base=DEFAULT_ARM["base"], k_p=DEFAULT_ARM["k_p"],
                 max_acceleration=DEFAULT_ARM["max_acceleration"], scene="bucket", force=None, engine=None):
        super().__init__(base, scene, engine)
        self.run_kw = {"k_p": float(k_p), "max_acceleration": max_acceleration, "force": force}

    @classmethod
    def from_config(cls, task):
        """From a resolved ``task`` table: its ``arm`` (``base``, ``k_p``, ``max_acceleration``), and the bucket
        scene when ``task.obstacles`` holds the bucket, else the empty one (the table alone)."""
        arm = task["arm"]
        return cls(arm["base"], arm["k_p"], arm["max_acceleration"],
                   scene="bucket" if task["obstacles"] else "empty")

    def __call__(self, models, starts, n_steps, dt):
        pairs, n_starts = _pairs(models, starts)
        return rows(self.map(rollout_chunk, pairs, n_steps=int(n_steps), dt=float(dt), **self.run_kw), n_starts)


def run_summary(res, x0, via_points=()):
    """The JSON-able summary of one :func:`run_ds` result (``result.json`` of ``dspolicy simulate``).

    Parameters
    ----------
    res : dict
        From :func:`run_ds`.
    x0 : array (3,)
        Its start.
    via_points : array (n, 3)
        Points whose closest approach of the tool is reported (m).

    Returns
    -------
    dict
        ``start``, ``contacts``, ``goal_error`` (m), ``via_point_errors``
        (m), ``tracking_error_rms`` (m), ``real_time_factor``, ``stable``,
        ``unstable_reason``, ``time_scale``, ``max_acceleration`` (m/s^2 or
        None), ``joint_speed_ratio`` (the peak joint speed over its limit; None
        if not finite).
    """
    return {"start": [float(v) for v in x0], "contacts": int(res["contacts"]),
            "goal_error": float(res["goal_error"]),
            "via_point_errors": [float(np.min(np.linalg.norm(res["x"] - v, axis=1))) for v in via_points],
            "tracking_error_rms": float(res["tracking_error_rms"]),
            "real_time_factor": float(res["real_time_factor"]), "stable": bool(res["stable"]),
            "unstable_reason": res.get("unstable_reason"), "time_scale": float(res["time_scale"]),
            "max_acceleration": res.get("max_acceleration"), "joint_speed_ratio": float(res["joint_speed_ratio"]) if np.isfinite(res["joint_speed_ratio"]) else None}
