"""Rollouts run by an executor (the simulated arm), costed like the kinematic ones; docs/method.md, 3.3 and 5.

:class:`ExecutedRollouts` is a rollout kind of the high level whose trajectories come from an *executor*, a
callable ``executor(models, starts, n_steps, dt)`` that runs each policy sample (a fitted DS,
:meth:`DSPolicy.with_theta`) from each start and returns, per sample and start, a dict with

- ``x`` (T+1, d): the tool trajectory that was produced, sampled at ``t = 0, dt, .., T dt``, frozen where
  it stopped;
- ``stop_step``: ``t_c``, the steps taken before the rollout stopped (-1: it ran to the end);
- ``stop_reason``: ``"contact"`` (a collision), another string (a limit was violated: a joint's speed or
  torque) or None.

:class:`dspolicy.robot.ArmExecutor` is one, on the MuJoCo Panda; it is plugged in from a higher layer (the
command line, or the user's script sets :attr:`Task.executor <dspolicy.improve.task.Task>`), since the high
level and the robot share a layer and do not import each other.

The costs are :func:`dspolicy.improve.costs.reference_costs` of the executed trajectory, with the velocities
``xdot_t = (x_{t+1} - x_t) / dt`` of the tool, zero after a stop: the same components, weights and scales as
:class:`~dspolicy.improve.rollout.Rollouts`.  A stop of either kind is costed as a collision at step ``t_c``
(the rollout's ``collided`` is true, so a run counts it and a success excludes it); the result's
``contact`` and ``violation`` tell the two apart.  A sample that violates (41) or is not finite is not
executed: its cost is ``+inf``.

:class:`ExecutedImpedanceRollouts` is the stiffness task (:mod:`dspolicy.improve.impedance`) run the same way:
the executor (:class:`dspolicy.robot.TrackingExecutor`) tracks each sample's target ``x_d(t)`` and stiffness
``K_P(t)``, computed by :class:`~dspolicy.improve.impedance.ImpedanceRollouts`, under the task's constant force,
and the costs are :func:`dspolicy.improve.costs.impedance_reference_costs` of the trajectory and the controller
command that came back (docs/method.md, section 5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import costs as _costs
from .costs import COMPONENTS, CostWeights
from .impedance import IMPEDANCE_COMPONENTS, ImpedanceRollouts, parse_forces
from .rollout import RolloutBase, RolloutResult

__all__ = ["ExecutedRollouts", "ExecutedImpedanceRollouts", "ExecutedResult", "stop_outcome"]


@dataclass
class ExecutedResult(RolloutResult):
    """A :class:`RolloutResult` with how the executed rollouts stopped, each (P, S).

    ``contact`` (bool): stopped at a contact; ``violation`` (bool): stopped at a limit violation (both are in
    ``collided``); ``reasons``: the stop reasons (None where it ran to the end or was not executed).
    """

    contact: np.ndarray = None
    violation: np.ndarray = None
    reasons: list = None


def stop_outcome(outcome, dt):
    """``(traj, xdot, collided, t_c)`` of one executed rollout: its trajectory (T+1, d), the tool's
    velocities (T+1, d) (differences over ``dt``, zero from the stop on and at ``T``), and how it stopped."""
    X = np.asarray(outcome["x"], float)
    t_c = int(outcome["stop_step"])
    collided = t_c >= 0
    n_run = X.shape[0] - 1 if not collided else t_c
    V = np.zeros_like(X)
    V[:n_run] = np.diff(X, axis=0)[:n_run] / dt
    return X, V, collided, t_c


class ExecutedRollouts(RolloutBase):
    """Rollouts of a :class:`~dspolicy.improve.policy.DSPolicy` run by an executor (the module docstring).

    Parameters
    ----------
    policy : DSPolicy
    starts : array (S, d) or (d,)
    executor : callable ``(models, starts, n_steps, dt) -> list (P) of lists (S) of dicts``
    dt, n_steps : float, int
        The step at which the executor samples the trajectory, and ``T``.
    via_points : array (n_via, d) or None
    weights : CostWeights, dict or None
    scales : array (7,) or None

    Notes
    -----
    The obstacles are the executor's (the arm's scene): nothing here grows them (``can_grow`` is False).
    """

    components = COMPONENTS
    can_grow = False

    def __init__(self, policy, starts, executor, dt=0.01, n_steps=500, via_points=None, weights=None, scales=None):
        self.weights = weights = CostWeights.coerce(weights)
        super().__init__(policy, starts, dt, n_steps, via_points, scales, imitate=weights.imitation > 0)
        if not callable(executor):
            raise ValueError(f"executor must be callable (models, starts, n_steps, dt), got {executor!r}")
        self.executor = executor
        self.collision_penalty = _costs.collision_penalty(weights, self.starts, self.goal)

    def weight_vector(self):
        """The weights of the seven built-in components, in order (7,)."""
        return self.weights.vector()

    def execute(self, theta_batch):
        """Run every sample that satisfies (41) from every start: ``(theta, A, outcomes)``, ``outcomes`` a
        list (P) of the executor's lists (S), None for a sample not run."""
        theta, A, _ = self._thetas(theta_batch)
        ok = self.policy.is_stable(theta)
        idx = np.flatnonzero(ok)
        ran = self.executor([self.policy.with_theta(theta[i]) for i in idx], self.starts, self.n_steps, self.dt)
        outcomes = [None] * theta.shape[0]
        for i, row in zip(idx, ran):
            outcomes[i] = row
        return theta, A, outcomes

    def evaluate(self, theta_batch, growth=1.0):
        """Execute every policy from every start and compute the costs (``growth`` is ignored): an
        :class:`ExecutedResult`."""
        theta, A, outcomes = self.execute(theta_batch)
        P, S, d, n = theta.shape[0], self.n_starts, self.policy.d, len(self.components)
        n_via = self.via_points.shape[0]
        raw = np.full((n, P, S), np.inf)
        out = {"raw": raw, "total": np.full((P, S), np.inf), "finite": np.zeros((P, S), bool),
               "collided": np.zeros((P, S), bool), "collision_step": np.full((P, S), -1, np.int64),
               "final": np.full((P, S, d), np.nan), "via_min": np.full((P, S, n_via), np.inf)}
        contact, violation = np.zeros((P, S), bool), np.zeros((P, S), bool)
        reasons = [[None] * S for _ in range(P)]
        cw = self.weight_vector() / self.scales
        for p, row in enumerate(outcomes):
            for s, o in enumerate(row or ()):
                X, collided, t_c, c = self._outcome_costs(o, s)
                raw[:, p, s] = [c[k] for k in self.components]
                fin = bool(np.all(np.isfinite(X[-1])) and np.all(np.isfinite(raw[:, p, s])))
                total = np.sum(cw * np.where(np.isfinite(raw[:, p, s]), raw[:, p, s], 0.0))
                out["total"][p, s] = total if fin and np.isfinite(total) else np.inf
                out["finite"][p, s], out["collided"][p, s], out["final"][p, s] = fin, collided, X[-1]
                out["collision_step"][p, s] = t_c
                if n_via:
                    out["via_min"][p, s] = np.min(np.sum((X[None] - self.via_points[:, None]) ** 2, axis=-1), axis=1)
                reasons[p][s] = o["stop_reason"]
                contact[p, s] = collided and o["stop_reason"] == "contact"
                violation[p, s] = collided and not contact[p, s]
        res = self._result(out, theta, A)
        return ExecutedResult(**vars(res), contact=contact, violation=violation, reasons=reasons)

    def _outcome_costs(self, outcome, s):
        """``(traj, collided, t_c, raw components by name)`` of one executed rollout from start ``s``."""
        X, V, collided, t_c = stop_outcome(outcome, self.dt)
        with np.errstate(all="ignore"):
            c = _costs.reference_costs(X, V, self.goal, self.dt, self.via_points, collided, t_c,
                                       self.collision_penalty, self._reference(s))
        return X, collided, t_c, c

    def _reference(self, s):
        return self.reference[s] if self.reference.shape[1] else None

    def trajectories(self, theta_batch, return_velocities=False):
        """The executed trajectories (P, S, T+1, d) (NaN for a sample not run), and the velocities of
        :func:`stop_outcome` if ``return_velocities``."""
        theta, _, outcomes = self.execute(theta_batch)
        shape = (theta.shape[0], self.n_starts, self.n_steps + 1, self.policy.d)
        X, V = np.full(shape, np.nan), np.full(shape, np.nan)
        for p, row in enumerate(outcomes):
            for s, o in enumerate(row or ()):
                X[p, s], V[p, s] = stop_outcome(o, self.dt)[:2]
        return (X, V) if return_velocities else X

    def __repr__(self):
        return (f"ExecutedRollouts(S={self.n_starts}, dt={self.dt}, n_steps={self.n_steps}, "
                f"n_via={self.via_points.shape[0]}, executor={self.executor!r})")


class ExecutedImpedanceRollouts(ExecutedRollouts):
    """The stiffness task (paper (50)-(60), (63)) executed by an executor (the simulated arm).

    Each sample's target ``x_d(t)`` and stiffness ``K_P(t)`` are those of the point-mass rollouts
    (:meth:`ImpedanceRollouts.desired <dspolicy.improve.impedance.ImpedanceRollouts.desired>`: one definition);
    ``executor.track(X_d, K, force, dt)`` runs them under the task's constant force and returns, per sample and
    start, the trajectory ``x`` (T+1, d), the controller's command ``command`` (T, d), ``stop_step`` and
    ``stop_reason`` (:class:`dspolicy.robot.TrackingExecutor` does, on the arm).  The costs are
    :func:`~dspolicy.improve.costs.impedance_reference_costs` of what came back, with the components
    (:data:`~dspolicy.improve.impedance.IMPEDANCE_COMPONENTS`), weights and scales of
    :class:`~dspolicy.improve.impedance.ImpedanceRollouts`; stops and unstable samples as in
    :class:`ExecutedRollouts`.

    Parameters
    ----------
    policy : DSPolicy
        A stiffness policy (:func:`~dspolicy.improve.impedance.stiffness_policy`).
    starts : array (S, d)
    executor : object with ``track(X_d, K, force, dt)``
    dt, n_steps : float, int
    force : array (d,), a constant force table, a list of them, or None
        Only constant forces (the arm applies one through ``xfrc_applied``).
    **impedance
        ``k_bounds``, ``mass``, ``damping``, ``via_points``, ``weights``, ``stiffness_weight``, ``scales`` of
        :class:`~dspolicy.improve.impedance.ImpedanceRollouts` (``mass`` and ``damping`` shape the point mass's own
        rollouts, not the executor's).
    """

    components = IMPEDANCE_COMPONENTS

    def __init__(self, policy, starts, executor, dt=1e-3, n_steps=5000, force=None, **impedance):
        if not callable(getattr(executor, "track", None)):
            raise ValueError(f"executor must have a method track(X_d, K, force, dt), got {executor!r}")
        self.model_rollouts = model = ImpedanceRollouts(policy, starts, dt, n_steps, force=force, **impedance)
        kinds, params = parse_forces(force, policy.d)
        if any(k != "constant" for k in kinds):
            raise ValueError(f"force: the executor applies constant forces only, got {list(kinds)}")
        #: the constant force (d,), N
        self.force = np.sum([p[:policy.d] for p in params], axis=0) if params else np.zeros(policy.d)
        self.stiffness_weight = model.stiffness_weight
        RolloutBase.__init__(self, policy, model.starts, model.dt, model.n_steps, model.via_points, model.scales)
        self.weights, self.reference = model.weights, model.reference
        self.executor = executor
        self.collision_penalty = _costs.collision_penalty(model.weights, self.starts, self.goal)

    def weight_vector(self):
        """The weights of :data:`~dspolicy.improve.impedance.IMPEDANCE_COMPONENTS`, in order (8,)."""
        return self.model_rollouts.weight_vector()

    def execute(self, theta_batch):
        """Track the target and stiffness of every sample that satisfies (41) from every start: ``(theta, A,
        outcomes)`` as in :meth:`ExecutedRollouts.execute`."""
        theta, A, _ = self._thetas(theta_batch)
        idx = np.flatnonzero(self.policy.is_stable(theta))
        outcomes = [None] * theta.shape[0]
        if idx.size:
            X_d, K = self.model_rollouts.desired(theta[idx])
            for i, row in zip(idx, self.executor.track(X_d, K, self.force, self.dt)):
                outcomes[i] = row
        return theta, A, outcomes

    def _outcome_costs(self, outcome, s):
        X = np.asarray(outcome["x"], float)
        t_c = int(outcome["stop_step"])
        with np.errstate(all="ignore"):
            c = _costs.impedance_reference_costs(X, outcome["command"], outcome["k_p"], self.goal, self.dt,
                                                 self.via_points, t_c >= 0, t_c, self.collision_penalty,
                                                 self._reference(s))
        return X, t_c >= 0, t_c, c

    def stiffness_profiles(self, theta_batch):
        """The commanded ``K_P`` per axis (P, S, T, d): the policy's (as the point mass's)."""
        return self.model_rollouts.stiffness_profiles(theta_batch)

    def __repr__(self):
        return (f"ExecutedImpedanceRollouts(S={self.n_starts}, dt={self.dt}, n_steps={self.n_steps}, "
                f"force={self.force.tolist()}, executor={self.executor!r})")
