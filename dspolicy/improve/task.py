"""A resolved policy-improvement task: :class:`Task`, what every run of it needs.

:func:`dspolicy.improve.config.prepare_task` builds it from a config (every
check but the fit's); :meth:`Task.fit` fits the model and measures the
imitated DS, which sets the horizon and the cost scales (docs/method.md,
section 3.9); :meth:`Task.make_policy` and :meth:`Task.make_rollouts` give
the optimizer's search space and its cost.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..evaluate.metrics import first_arrival
from ..learn import StableDS, scaled
from ..limits import GIB, check_limit
from ..optim import memory_estimate
from .costs import cost_scales
from .executed import ExecutedImpedanceRollouts, ExecutedRollouts
from .impedance import ImpedanceRollouts, n_stiffness_params, stiffness_policy
from .local import feature_centres
from .policy import DSPolicy, matrix_scale
from .rollout import Rollouts, initial_paths
from .schema import ConfigError, config_hash

__all__ = ["Task", "HORIZON_MARGIN"]

logger = logging.getLogger(__name__)

#: the derived horizon is this many times the imitated DS's (slowest) arrival time
HORIZON_MARGIN = 1.5


def _start_bytes(d, P, T):
    """Bytes of one start: ``(rollout, trajectory)``, its states in the batch of ``P`` rollouts (training starts)
    and its stored trajectories for the figures (three snapshots of positions and velocities, every start)."""
    return 8.0 * 8 * P * d, 8.0 * 3 * 2 * (T + 1) * d



@dataclass
class Task:
    """A resolved, validated task: everything a run needs.

    Attributes
    ----------
    config : dict
        The resolved config (written as ``config.json``).
    model : StableDS
        The DS to improve.
    demos : Demonstrations or None
        The data it was fitted on (for plots).
    starts : array (S, d)
        The starts the policy is improved from.
    test_starts : array (S', d)
        Further starts the final policy is evaluated from (may be empty).
    via_points : array (n_via, d)
    obstacles : list of Obstacle
    weights : CostWeights
    tool_spheres : array (J, d + 1) or None
        The tool model of ``task.tool_spheres``
        (:func:`dspolicy.improve.obstacles.as_tool_spheres`); None: a point.
    user_costs : callable, dict of callables, or None
        Python-defined cost terms (see :mod:`dspolicy.improve.costs`); only from the
        Python API, since a config file cannot hold code.
    data : Demonstrations or None
        The data to fit, in its own units (before ``model.scale``); None with ``model.path``.
    goal : array (d,)
        The attractor, known before the fit.
    n_steps_bound : int or None
        ``task.n_steps``, or the most steps its derived value may take (for
        the limits, before the fit).
    n_steps : int or None
        The horizon ``T`` of the rollouts; set by :meth:`fit` (derived from
        the imitated DS when ``task.n_steps`` is not given).
    scales : array (7,) or None
        The cost scales of normalised costs (:func:`~dspolicy.improve.costs.cost_scales`),
        set by :meth:`fit`; None: raw costs.
    reference : dict or None
        What :meth:`fit` measured on the imitated DS: ``arrival_time``,
        ``speed``, ``n_steps``, ``n_steps_derived``, ``arrived``.
    executor : callable or None
        What runs the rollouts with ``task.rollouts = "panda"``
        (:class:`~dspolicy.improve.executed.ExecutedRollouts`), e.g.
        ``dspolicy.robot.ArmExecutor.from_config(config["task"])``; set
        from a higher layer (the command line does it), since the high level
        does not import the robot.
    """

    config: dict
    model: object
    demos: object
    starts: np.ndarray
    test_starts: np.ndarray
    via_points: np.ndarray
    obstacles: list
    weights: object
    user_costs: object = None
    stiffness_weight: float = 0.0
    tool_spheres: object = None
    data: object = None
    goal: object = None
    n_steps_bound: object = None
    n_steps: object = None
    scales: object = None
    reference: object = None
    executor: object = None

    @property
    def d(self):
        return self.starts.shape[1]

    @property
    def config_hash(self):
        """:func:`dspolicy.improve.schema.config_hash` of :attr:`config` (a run's identity)."""
        return config_hash(self.config)

    def fit(self, progress=None):
        """Fit the model on :attr:`data` if it is not fitted yet (``model.source``); returns ``self``."""
        if self.model is None:
            m = self.config["model"]
            if progress:
                progress(f"fitting StableDS (K={m['n_components']}, {m['objective']}) on {self.data.name}")
            model = StableDS(m["n_components"], objective=m["objective"], lyapunov=m.get("lyapunov", "identity"),
                             eps=m["eps"], max_samples=m.get("max_samples"), max_components=m.get("max_components", 10),
                             random_state=m["random_state"]).fit(self.data)
            model = model if m["scale"] == 1.0 else scaled(model, m["scale"])
            self.model = model.set_params(max_speed=m.get("max_speed"))  # in the task's units (section 2.8)
        if self.n_steps is None:
            self._calibrate()
        return self

    def _calibrate(self):
        """The horizon and the cost scales, from the imitated DS's rollouts (docs/method.md, section 3.9).

        The imitated DS is rolled out from the training starts, without
        obstacles (the skill's own timing), for :attr:`n_steps_bound` steps.
        Its arrival time ``T_a`` (first sample within the goal tolerance; the
        mean over starts) and mean speed ``V`` (path length to arrival over
        ``T_a``) set the scales; the horizon is :data:`HORIZON_MARGIN` times
        the slowest arrival, unless ``task.n_steps`` is given.
        """
        t = self.config["task"]
        dt, bound = float(t["dt"]), int(self.n_steps_bound)
        policy = DSPolicy.from_model(self.model)
        X = Rollouts(policy, self.starts, dt=dt, n_steps=bound).trajectories(policy.theta0)[0]  # (S, T+1, d)
        if not np.all(np.isfinite(X)):  # explicit Euler with steps too long for the field's speed (method.md, 2.3)
            raise ConfigError(f"task.dt: the imitated DS's Euler rollouts from the training starts diverge with steps "
                              f"of {dt:g} s, too long for the field's speed; use a smaller task.dt")
        arrive = np.atleast_1d(first_arrival(X, np.asarray(self.model.attractor_, float), self.tolerances()[1]))
        arrived = arrive >= 0
        steps = np.where(arrived, arrive, bound)
        seg = np.linalg.norm(np.diff(X, axis=1), axis=-1)  # (S, T)
        length = np.array([seg[s, :max(int(n), 1)].sum() for s, n in enumerate(steps)])
        T_a = max(float(np.mean(steps)) * dt, dt)
        V = float(np.mean(length)) / T_a
        if not V > 0:  # every start at the goal
            V = self.workspace_diagonal / T_a
        if t["n_steps"] is not None:
            n_steps = int(t["n_steps"])
        elif not np.all(arrived):
            n_steps = bound
            logger.warning("the imitated DS does not reach the goal from %d of %d starts within %d steps (%.3g s); "
                           "the horizon is that bound (set task.n_steps to change it)", int(np.sum(~arrived)),
                           len(arrived), bound, bound * dt)
        else:
            n_steps = min(bound, max(10, int(np.ceil(HORIZON_MARGIN * float(np.max(steps))))))
        self.n_steps = n_steps
        if self.config["cost"]["normalize"]:
            self.scales = cost_scales(self.workspace_diagonal, V, T_a, dt)
        self.reference = {"arrival_time": T_a, "speed": V, "n_steps": n_steps,
                          "n_steps_derived": t["n_steps"] is None, "arrived": int(np.sum(arrived))}

    def estimate(self, runs=1):
        """The memory (bytes) and the integration steps that ``runs`` improvement runs need.

        Memory: the optimizer (:func:`dspolicy.optim.memory_estimate`, the
        same estimate the optimizer checks itself), the rollout
        batch (states and one ``A`` per rollout), and the stored
        trajectories of the figures (three snapshots, from every start).
        Steps: ``updates * (popsize + 1) * S * T`` per run, plus the final
        evaluation.  Estimates, not measurements: within a small factor.

        Returns
        -------
        dict
            ``{"memory_bytes": float, "steps": float}``.
        """
        o, t = self.config["optimizer"], self.config["task"]
        K = self.model.n_components_ if self.model is not None else self.config["model"]["n_components"]
        K = self.config["model"].get("max_components", 10) if K == "bic" else int(K)  # "bic" tries at most that
        d, P, T = self.d, int(o["popsize"]), int(self.n_steps or self.n_steps_bound)
        S, S_all = len(self.starts), len(self.starts) + len(self.test_starts)
        J = len(self.via_points) + len(self.obstacles) if not t["impedance"] and o["local_width"] > 0 else 0
        K = K + J  # at most one local component per via-point and obstacle, each with a gate
        m = K * d * d + J + (n_stiffness_params(K, d) if t["impedance"] else 0)
        rollout, trajectory = _start_bytes(d, P, T)
        memory = float(memory_estimate(m, P)) + 8.0 * P * K * d * d + S * rollout + S_all * trajectory
        steps = float(runs) * (int(o["updates"]) * (P + 1) + 1) * S * T + S_all * T
        return {"memory_bytes": memory, "steps": steps}

    def check_limits(self, runs=1):
        """Refuse a run above the limits of ``[limits]`` (:mod:`dspolicy.limits`); returns :meth:`estimate`."""
        est, lim = self.estimate(runs), self.config["limits"]
        what = "the task" if runs == 1 else f"{runs} runs of the task"
        check_limit(f"{what} (optimizer.popsize, task.starts, task.n_steps)", est["memory_bytes"],
                    lim["memory_gib"] * GIB, how="limits.memory_gib or --max-memory")
        check_limit(f"{what} (optimizer.updates x popsize x starts x task.n_steps)", est["steps"],
                    lim["rollout_steps"], kind="steps", how="limits.rollout_steps or --max-steps")
        return est

    def workspace_box(self):
        """The bounding box ``(low, high)`` of the skill: the demonstrations and the goal, each (d,).

        Without demonstrations (``model.path``), of the model's Gaussians
        (means +- 2 standard deviations) and the goal.  Starts and
        via-points are not part of it: a start far from the data must not
        widen the success tolerances.
        """
        goal = np.asarray(self.goal if self.model is None else self.model.attractor_, float)[None]
        if self.demos is not None:
            P = np.vstack([self.demos.stacked()[0], goal])
        else:
            mu = np.asarray(self.model.means_x_, float)
            sd = np.sqrt(np.maximum(np.diagonal(np.asarray(self.model.covariances_x_, float), axis1=1, axis2=2), 0))
            P = np.vstack([mu - 2 * sd, mu + 2 * sd, goal])
        return P.min(axis=0), P.max(axis=0)

    @property
    def workspace_diagonal(self):
        """Diagonal of :meth:`workspace_box` (1 if it is a point)."""
        low, high = self.workspace_box()
        return float(np.linalg.norm(high - low)) or 1.0

    def check_via_points_reach(self):
        """Refuse a via-point farther from :meth:`workspace_box` than its diagonal: a task, not a typo, is needed.

        Such a via-point asks the policy to leave the demonstrated region by
        more than its own size; it is refused before any rollout rather than
        reported as a failure after the whole budget.
        """
        low, high = self.workspace_box()
        diag = self.workspace_diagonal
        for i, v in enumerate(self.via_points):
            gap = float(np.linalg.norm(np.maximum(np.maximum(low - v, v - high), 0.0)))
            if gap > diag:
                raise ConfigError(f"task.via_points[{i}]: {np.round(v, 6).tolist()} lies {gap:.3g} outside the "
                                  f"region the demonstrations cover (a box with a diagonal of {diag:.3g}); a via-point "
                                  f"must be within one diagonal of it")

    def tolerances(self):
        """Absolute ``(via_point_tol, goal_tol)`` of the success criterion."""
        s = self.config["task"]["success"]
        diag = self.workspace_diagonal
        via = s["via_point_tol_abs"] if s["via_point_tol_abs"] is not None else s["via_point_tol"] * diag
        goal = s["goal_tol_abs"] if s["goal_tol_abs"] is not None else s["goal_tol"] * diag
        return float(via), float(goal)

    def optimizer_settings(self):
        return dict(self.config["optimizer"])

    @property
    def impedance(self):
        return self.config["task"]["impedance"]

    def make_policy(self, exploration, speed="free", local_width=0.0):
        """The improvable policy: motion only, or motion and stiffness (60) with ``task.impedance``;
        ``speed`` of :class:`~dspolicy.improve.policy.DSPolicy` (``"free"`` or ``"imitated"``).

        ``local_width > 0`` (a fraction of :attr:`workspace_diagonal`): a
        local component at each of :func:`~dspolicy.improve.local.feature_centres`, shut at ``theta0``
        (docs/method.md, section 3.11), with the gate scale ``zeta_s`` the
        initial step size ``optimizer.sigma0`` gives the model's matrices.  Not with
        ``task.impedance``, whose stiffness (60) has one entry per component
        of the model.
        """
        imp = self.impedance
        if imp is not None:
            return stiffness_policy(self.model, imp["k_bounds"], imp["k0"], exploration=exploration, speed=speed)
        policy = DSPolicy.from_model(self.model, mode=exploration, speed=speed)
        if not local_width > 0:
            return policy
        sigma = float(local_width) * self.workspace_diagonal
        paths = initial_paths(policy, self.starts, self.config["task"]["dt"], self.n_steps)
        centres = feature_centres(paths, self.via_points, self.obstacles, self.tool_spheres, sigma)
        if len(centres) == 0:
            return policy
        logger.info("local components: %d, shut at the start, std %.3g (%.3g of the workspace diagonal), at the "
                    "via-points and obstacles", len(centres), sigma, local_width)
        scale = float(self.config["optimizer"]["sigma0"]) * matrix_scale(policy)  # the matrices' initial step
        return DSPolicy.from_model(self.model, mode=exploration, speed=speed, local_means=centres,
                                   local_covariances=np.broadcast_to(sigma**2 * np.eye(self.d),
                                                                     (len(centres), self.d, self.d)),
                                   local_scale=scale)

    def _impedance_settings(self, imp, keys):
        """The keyword arguments of the impedance rollouts: ``keys`` of ``task.impedance`` and the task's."""
        return {**{k: imp[k] for k in keys}, "k_bounds": imp["k_bounds"], "via_points": self.via_points,
                "weights": self.weights, "stiffness_weight": self.stiffness_weight, "scales": self.scales}

    def make_rollouts(self, policy, starts=None, obstacles=True):
        """The rollouts of ``policy`` from ``starts`` (default: the training starts); without the task's
        obstacles if ``obstacles`` is False (the policy's own path, for the imitation error).  With
        ``task.rollouts = "panda"`` (and ``obstacles``), executed by :attr:`executor` on the arm."""
        t = self.config["task"]
        starts = self.starts if starts is None else starts
        imp = self.impedance
        if t.get("rollouts", "model") == "panda" and obstacles:
            if self.executor is None:
                kind = "TrackingExecutor" if imp is not None else "ArmExecutor"
                raise ConfigError(f"task.rollouts = 'panda': no arm attached to the task; set task.executor = "
                                  f"dspolicy.robot.{kind}.from_config(task.config['task']) (the command "
                                  f"line does it)")
            if imp is not None:
                return ExecutedImpedanceRollouts(policy, starts, self.executor, dt=t["dt"], n_steps=self.n_steps,
                                                 **self._impedance_settings(imp, ("force", "mass", "damping")))
            return ExecutedRollouts(policy, starts, self.executor, dt=t["dt"], n_steps=self.n_steps,
                                    via_points=self.via_points, weights=self.weights, scales=self.scales)
        if imp is not None:
            given = self._impedance_settings(imp, ("force", "mass", "damping", "feedforward"))
            return ImpedanceRollouts(policy, starts, dt=t["dt"], n_steps=self.n_steps, **given)
        return Rollouts(policy, starts, dt=t["dt"], n_steps=self.n_steps,
                        obstacles=self.obstacles if obstacles else (), via_points=self.via_points, weights=self.weights,
                        user_costs=self.user_costs, tool_spheres=self.tool_spheres, scales=self.scales)
