r"""Policy-improvement tasks: the configuration schema and its validation, and :class:`Task`.

A task config (TOML or JSON) has four tables::

    [model]                     # the DS to improve
    source = "lasa:Sine"        # data to fit a StableDS on (lasa:NAME, synthetic,
                                # bucket, a .csv / .npz file) ...
    # path = "model.json"       # ... or a saved model
    n_components = 5
    objective = "mse"
    subsample = 2
    demos = [0, 1, 2, 3]        # which demonstrations (default: all)

    [task]
    starts = "demos"            # the demos' first samples, or a list of points
    dt = 0.01
    n_steps = 1000
    via_points = [[-20.0, 5.0]]
    obstacles = [{type = "sphere", center = [0.4, 0.0, 0.1], radius = 0.05}]
    success = {via_point_tol = 0.01, goal_tol = 0.01}   # fractions of the
                                                         # workspace diagonal
    # tool_spheres = [[0, 0, 0.12, 0.1]]   # optional: the hand as spheres [offset, radius]
                                           # around the tool point (collision model)

    [cost]                      # weights, see dspolicy.improve.costs.CostWeights
    terminal = 1.0
    via_point = 1.0

    [optimizer]
    name = "xnes"               # xnes, cmaes, pibb
    exploration = "paper"       # paper, chart
    sigma0 = 0.1                # relative to the RMS of the initial motion parameters (the A_k)
    sigma0_stiffness = 0.5      # with task.impedance: the stiffness parameters' initial
                                # step size, in logit units of the sigmoid (60)
    popsize = 10
    updates = 200
    seed = 0

    [limits]                    # optional: raise the size limits of dspolicy.limits
    memory_gib = 4
    rollout_steps = 1e10

The types, defaults and unknown keys are checked by the schema of
:mod:`dspolicy.improve.schema` (the one validation path for TOML, JSON,
Python dicts and command-line overrides).  This module adds what needs the
data: it loads the data (it does not fit it yet), checks every point
against the data's dimension, the obstacles against the starts, the goal
and the via-points, each via-point against the demonstrated region (at
most one workspace diagonal outside it), the step against the stiffness, and the run's memory and work
against :mod:`dspolicy.limits`.  Only then is the model fitted.  Errors are
:class:`ConfigError`\ s naming the field (``task.via_points[1]: expected 2
numbers ...``).  The built-in tasks are in :mod:`dspolicy.improve.presets`.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass

import numpy as np

from .._io import read_json
from ..data import Demonstrations, load_demonstrations
from ..exceptions import DSPolicyError
from ..learn import StableDS, load_model, scaled
from ..limits import GIB, LimitError, check_limit
from ..optim import memory_estimate
from ..scenes import make_bucket_demos
from .costs import CostWeights
from .impedance import (
    ImpedanceRollouts,
    check_step,
    constant_stiffness_extra,
    n_stiffness_params,
    parse_forces,
    stiffness_policy,
)
from .obstacles import as_tool_spheres, check_free, obstacles_from_config
from .policy import DSPolicy
from .rollout import Rollouts
from .schema import EXPLORATION, OPTIMIZERS, ConfigError, config_hash, validate_config

__all__ = ["ConfigError", "OPTIMIZERS", "EXPLORATION", "Task", "build_task", "load_config", "config_hash",
           "validate_config"]

#: the stiffness weight alpha_2 of (63) when a task has an impedance section and cost.stiffness is not set
DEFAULT_STIFFNESS_WEIGHT = 2e-4


class ConfigLimitError(ConfigError, LimitError):
    """A task config whose run would exceed a limit of :mod:`dspolicy.limits` (both a ConfigError and a LimitError)."""


def load_config(path):
    """Read a TOML or JSON task config (by extension; JSON otherwise).

    Returns the document as read; :func:`build_task` validates it.
    """
    path = os.fspath(path)
    if not path.endswith(".toml"):
        try:
            return read_json(path)
        except FileNotFoundError:
            raise ConfigError(f"no such config file: {path}") from None
        except IsADirectoryError:
            raise ConfigError(f"{path}: is a folder, not a config file") from None
        except DSPolicyError as exc:
            raise ConfigError(str(exc)) from None
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise ConfigError(f"no such config file: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a config file") from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot parse config: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None


def resolve_config(doc):
    """The resolved config of ``doc``: the schema's defaults, and the defaults that depend on other fields.

    Returns
    -------
    dict
        What ``config.json`` holds and :func:`config_hash` hashes.
    """
    cfg = validate_config(doc)
    t, cost = cfg["task"], cfg["cost"]
    if cost["stiffness"] is None:
        cost["stiffness"] = DEFAULT_STIFFNESS_WEIGHT if t["impedance"] else 0.0
    elif cost["stiffness"] and not t["impedance"]:
        raise ConfigError("cost.stiffness: only meaningful with a task.impedance section")
    imp = t["impedance"]
    if imp is not None:
        if t["obstacles"]:
            raise ConfigError("task.obstacles: the impedance (stiffness) task has no obstacles; "
                              "remove task.obstacles or task.impedance")
        if t["tool_spheres"] is not None:
            raise ConfigError("task.tool_spheres: not used by the impedance (stiffness) task, which has no obstacles")
        try:
            check_step(t["dt"], imp["k_bounds"][1], imp["mass"])
        except ValueError as exc:
            raise ConfigError(f"task.dt: {exc}") from None
    return cfg


def _weights(cost):
    try:
        return CostWeights.from_dict({k: v for k, v in cost.items() if k != "stiffness" and v is not None})
    except ValueError as exc:
        raise ConfigError(f"cost: {exc}") from None


def _check_impedance_geometry(imp, d):
    """The parts of ``task.impedance`` that depend on the dimension: the force and ``k0``."""
    if imp is None:
        return
    if d not in (2, 3):
        raise ConfigError(f"task.impedance: the point mass is 2-D or 3-D, the model is {d}-D")
    force = imp["force"]
    if isinstance(force, list) and force and not isinstance(force[0], dict) and len(force) != d:
        raise ConfigError(f"task.impedance.force: has {len(force)} entries, the model is {d}-D")
    try:
        parse_forces(force, d)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"task.impedance.force: {exc}") from None
    if imp["k0"] is not None:
        try:
            constant_stiffness_extra(1, d, imp["k_bounds"], imp["k0"])
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"task.impedance.k0: {exc}") from None


def _points(value, d, field):
    """Points (validated by the schema as lists of finite numbers) in dimension ``d``."""
    for i, p in enumerate(value or ()):
        if len(p) != d:
            raise ConfigError(f"{field}[{i}]: expected {d} numbers (the model's dimension), got {len(p)}")
    return np.asarray(value, float).reshape(-1, d) if value else np.zeros((0, d))


def _model_data(m):
    """The data to fit (or the saved model), before any fit.

    Returns ``(demos, model)``: the demonstrations the model is fitted on
    (in the data's units) and None, or None and the loaded model.
    """
    if m["path"] is not None:
        try:
            model = load_model(m["path"])
        except FileNotFoundError:
            raise ConfigError(f"model.path: no such model file: {m['path']}") from None
        except (DSPolicyError, OSError) as exc:
            raise ConfigError(f"model.path: {exc}") from None
        if not isinstance(model, StableDS):
            raise ConfigError(f"model.path: {m['path']} holds a {type(model).__name__}; a StableDS is needed")
        return None, model
    source = m["source"]
    try:
        demos = make_bucket_demos() if source == "bucket" else load_demonstrations(source)
    except DSPolicyError as exc:
        raise ConfigError(f"model.source: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"model.source: cannot read {source}: {exc.strerror or exc}") from None
    if m["subsample"] > 1:
        if m["subsample"] >= demos.n_steps:
            raise ConfigError(f"model.subsample: {m['subsample']} would leave one sample of the "
                              f"{demos.n_steps} per demonstration; use 1..{max(1, demos.n_steps // 2)}")
        demos = demos.subsample(m["subsample"])
    if m["demos"] is not None:
        bad = [i for i in m["demos"] if i >= demos.n_demos]
        if bad:
            raise ConfigError(f"model.demos: index {bad[0]} is out of range; {source} has demonstrations "
                              f"0..{demos.n_demos - 1}")
        demos = demos.select(m["demos"])
    K = m["n_components"]
    n_samples = demos.n_demos * demos.n_steps
    if K != "bic" and K > n_samples:
        raise ConfigError(f"model.n_components: {K} Gaussians for {n_samples} samples; use at most {n_samples}")
    return demos, None


def _geometry(t, d, goal, demos, budget):
    """Starts, test starts, via-points, obstacles and the tool model, checked against each other."""
    imp = t["impedance"]
    _check_impedance_geometry(imp, d)
    starts = _starts(t["starts"], d, demos, "task.starts", budget)
    via = _points(t["via_points"], d, "task.via_points")
    try:
        obstacles = obstacles_from_config(t["obstacles"], d)
    except ValueError as exc:
        raise ConfigError(f"task.obstacles: {exc}") from None
    test_starts = (np.zeros((0, d)) if t["test_starts"] is None
                   else _starts(t["test_starts"], d, demos, "task.test_starts", budget))
    names = ([f"start {i}" for i in range(len(starts))] + [f"test start {i}" for i in range(len(test_starts))]
             + ["goal"] + [f"via-point {i}" for i in range(len(via))])
    tool = None
    if t["tool_spheres"] is not None:
        try:
            tool = as_tool_spheres(t["tool_spheres"], d)
        except ValueError as exc:
            raise ConfigError(f"task.tool_spheres: {exc}") from None
    try:
        check_free(obstacles, np.vstack([starts, test_starts, np.asarray(goal, float)[None], via]), names,
                   tool_spheres=tool)
    except ValueError as exc:
        raise ConfigError(f"task.obstacles: {exc}" + (" (with the tool spheres)" if tool is not None else "")) from None
    return starts, test_starts, via, obstacles, tool


def build_task(doc, *, fit_progress=None, user_costs=None):
    """Validate a config dict and build the :class:`Task` (fits the model if needed).

    Every field is checked before the model is fitted: the schema
    (:func:`dspolicy.improve.schema.validate_config`), then the data
    (loaded, not fitted), the geometry (starts, via-points, obstacles
    against the starts and the goal) in the data's dimension, and the size
    of the run against its limits (:meth:`Task.check_limits`).
    ``user_costs`` adds Python-defined cost terms, e.g. ``{"height": lambda
    traj, xdot: float(-traj[:, 2].min())}``; each is reported under its own
    name.  ``fit_progress(message)`` is called before the fit.
    """
    task = prepare_task(doc, user_costs=user_costs)
    return task.fit(fit_progress)


def prepare_task(doc, *, user_costs=None):
    """Everything :func:`build_task` does but the fit: a :class:`Task` whose ``model`` may be None.

    Call :meth:`Task.fit` to fit it.  Used to check a run (its output folder,
    a resume) before the fit.
    """
    try:
        return _prepare(doc, user_costs)
    except LimitError as exc:  # a size above its limit is a config that cannot be run: both kinds of error
        raise ConfigLimitError(str(exc)) from None


def _prepare(doc, user_costs):
    cfg = resolve_config(doc)
    m, t = cfg["model"], cfg["task"]
    weights = _weights(cfg["cost"])
    demos, model = _model_data(m)
    if model is None:
        # the model will be fitted on ``demos`` and then rescaled: its goal is the demos' goal, scaled
        shown = demos if m["scale"] == 1.0 else _scaled(demos, m["scale"])
        d, goal = demos.n_dims, shown.goal
    else:
        if m["scale"] != 1.0:
            model = _scaled(model, m["scale"])
        shown, d, goal = None, model.n_dims_, model.attractor_
    # the limit, and the memory of one start (its rollouts and trajectories, as in Task.estimate): a huge
    # task.starts.random is refused before its starts are drawn
    budget = (cfg["limits"]["memory_gib"] * GIB, sum(_start_bytes(d, cfg["optimizer"]["popsize"], t["n_steps"])))
    starts, test_starts, via, obstacles, tool = _geometry(t, d, goal, shown, budget)
    task = Task(cfg, model, shown, starts, test_starts, via, obstacles, weights, user_costs,
                cfg["cost"]["stiffness"], tool, data=demos, goal=np.asarray(goal, float))
    task.check_via_points_reach()
    task.check_limits()
    return task


def _start_bytes(d, P, T):
    """Bytes of one start: ``(rollout, trajectory)``, its states in the batch of ``P`` rollouts (training starts)
    and its stored trajectories for the figures (three snapshots of positions and velocities, every start)."""
    return 8.0 * 8 * P * d, 8.0 * 3 * 2 * (T + 1) * d


def _scaled(obj, s):
    """Demonstrations or a model in the units of ``model.scale = s``; refused if they leave the float range."""
    def spread(x):
        return (np.var(x.stacked()[0], axis=0) if isinstance(x, Demonstrations)
                else np.diagonal(np.asarray(x.covariances_x_, float), axis1=1, axis2=2))

    try:
        out = obj.scaled(s) if isinstance(obj, Demonstrations) else scaled(obj, s)
        before, after = spread(obj), spread(out)
    except OverflowError:  # s**2 of the covariances
        before, after = 1.0, np.inf
    except ValueError as exc:
        raise ConfigError(f"model.scale: cannot scale by {s:g}: {exc}") from None
    if not np.all(np.isfinite(after)) or np.any((before > 0) & (after <= 0)):
        raise ConfigError(f"model.scale: {s:g} takes the model out of floating-point range (its variances "
                          f"become {'inf' if not np.all(np.isfinite(after)) else '0'}); use a scale nearer 1")
    return out


def _starts(spec, d, demos, field, budget):
    """Start states from a (schema-checked) config entry.

    ``"demos"`` (the demonstrations' first samples), a list of points,
    ``{random = n, low = [...], high = [...], seed = s}`` (uniform in a box),
    or a list mixing these, e.g. ``["demos", {random = 5, ...}]``.
    """
    if isinstance(spec, str):
        if demos is None:
            raise ConfigError(f"{field}: 'demos' needs model.source; otherwise give a list of points")
        return np.asarray(demos.positions[:, 0], float)
    if isinstance(spec, dict):
        n = spec["random"]
        limit, per_start = budget
        check_limit(f"{field}.random", per_start * n, limit, how="limits.memory_gib or --max-memory")
        low = _points([spec["low"]], d, f"{field}.low")[0]
        high = _points([spec["high"]], d, f"{field}.high")[0]
        return np.random.default_rng(spec["seed"]).uniform(low, high, size=(n, d))
    if spec and all(isinstance(e, list) for e in spec):
        return _points(spec, d, field)
    return np.vstack([_starts(e, d, demos, f"{field}[{i}]", budget) if isinstance(e, (str, dict))
                      else _points([e], d, f"{field}[{i}]") for i, e in enumerate(spec)])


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
            model = StableDS(m["n_components"], objective=m["objective"], eps=m["eps"],
                             random_state=m["random_state"]).fit(self.data)
            self.model = model if m["scale"] == 1.0 else scaled(model, m["scale"])
        return self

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
        K = 10 if K == "bic" else int(K)  # StableDS's max_components for "bic"
        d, P, T = self.d, int(o["popsize"]), int(t["n_steps"])
        S, S_all = len(self.starts), len(self.starts) + len(self.test_starts)
        m = K * d * d + (n_stiffness_params(K, d) if t["impedance"] else 0)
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

    def make_policy(self, exploration):
        """The improvable policy: motion only, or motion and stiffness (60) with ``task.impedance``."""
        imp = self.impedance
        if imp is None:
            return DSPolicy.from_model(self.model, mode=exploration)
        return stiffness_policy(self.model, imp["k_bounds"], imp["k0"], exploration=exploration)

    def make_rollouts(self, policy, starts=None):
        """The rollouts of ``policy`` from ``starts`` (default: the training starts)."""
        t = self.config["task"]
        starts = self.starts if starts is None else starts
        imp = self.impedance
        if imp is not None:
            given = {k: imp[k] for k in ("force", "mass", "damping", "feedforward")}
            return ImpedanceRollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"], k_bounds=imp["k_bounds"],
                                     via_points=self.via_points, weights=self.weights,
                                     stiffness_weight=self.stiffness_weight, **given)
        return Rollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"],
                        obstacles=self.obstacles, via_points=self.via_points, weights=self.weights,
                        user_costs=self.user_costs, tool_spheres=self.tool_spheres)
