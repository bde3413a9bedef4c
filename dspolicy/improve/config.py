"""Policy-improvement tasks: the configuration schema and its validation, and :class:`Task`.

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

Every field is checked before the model is fitted and before any rollout;
errors are ValueErrors naming the field (``task.via_points[1]: expected 2
numbers ...``).  The built-in tasks are in :mod:`dspolicy.improve.presets`.
"""

from __future__ import annotations

import copy
import json
import numbers
import os
import tomllib
from dataclasses import dataclass

import numpy as np

from ..data import load_demonstrations
from ..exceptions import DSPolicyError
from ..learn import StableDS, load_model, scaled
from ..learn.stable import OBJECTIVES
from ..scenes import make_bucket_demos
from .costs import CostWeights
from .impedance import (
    DAMPING,
    DEFAULT_MASS,
    FEEDFORWARD,
    ImpedanceRollouts,
    check_k_bounds,
    check_step,
    constant_stiffness_extra,
    parse_forces,
    stiffness_policy,
)
from .obstacles import as_tool_spheres, check_free, obstacles_from_config
from .policy import DSPolicy
from .rollout import Rollouts

__all__ = ["ConfigError", "DEFAULTS", "OPTIMIZERS", "EXPLORATION", "Task", "build_task", "load_config"]

OPTIMIZERS = ("xnes", "cmaes", "pibb")
EXPLORATION = ("paper", "chart")
IMPEDANCE_FIELDS = ("k_bounds", "k0", "mass", "damping", "force", "feedforward")
SUCCESS_FIELDS = ("via_point_tol", "goal_tol", "via_point_tol_abs", "goal_tol_abs")


class ConfigError(DSPolicyError):
    """A task configuration that cannot be run."""


DEFAULTS = {
    "model": {"source": None, "path": None, "n_components": 5, "objective": "mse", "subsample": 1,
              "demos": None, "eps": 1e-3, "random_state": 0, "scale": 1.0},
    "task": {"starts": "demos", "dt": 0.01, "n_steps": 1000, "via_points": [], "obstacles": [],
             "success": {"via_point_tol": 0.01, "goal_tol": 0.01}, "test_starts": None, "impedance": None,
             "tool_spheres": None},
    "cost": {},
    "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.1, "sigma0_stiffness": 0.5,
                  "popsize": 10, "updates": 200, "seed": 0},
}


def load_config(path):
    """Read a TOML or JSON task config (by extension; JSON otherwise)."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise ConfigError(f"no such config file: {path}") from None
    try:
        if path.endswith(".toml"):
            return tomllib.loads(raw.decode("utf-8"))
        return json.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot parse config: {exc}") from None


def _merge(defaults, doc, where):
    out = copy.deepcopy(defaults)
    for section, values in (doc or {}).items():
        if section not in defaults:
            raise ConfigError(f"unknown config section '{section}'; expected {sorted(defaults)}")
        if not isinstance(values, dict):
            raise ConfigError(f"'{section}' must be a table")
        if section != "cost":
            unknown = sorted(set(values) - set(defaults[section]))
            if unknown:
                raise ConfigError(f"unknown field(s) {[f'{section}.{u}' for u in unknown]}")
        out[section].update(copy.deepcopy(values))
    return out


def _points(value, d, field):
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ConfigError(f"{field}: expected a list of {d}-dimensional points") from None
    if arr.size == 0:
        return np.zeros((0, d))
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2:
        raise ConfigError(f"{field}: expected a list of {d}-dimensional points")
    for i, p in enumerate(arr):
        if p.shape[0] != d:
            raise ConfigError(f"{field}[{i}]: expected {d} numbers (the model's dimension), got {p.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{field}: contains NaN or inf")
    return arr


def _is_int(v):
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_number(v):
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and bool(np.isfinite(v))


def _check_optimizer(o):
    name = str(o["name"]).lower()
    if name not in OPTIMIZERS:
        raise ConfigError(f"optimizer.name: unknown optimizer {o['name']!r}; choose one of {list(OPTIMIZERS)}")
    o["name"] = name
    if o["exploration"] not in EXPLORATION:
        raise ConfigError(f"optimizer.exploration: must be one of {list(EXPLORATION)}, got {o['exploration']!r}")
    if not _is_int(o["popsize"]):
        raise ConfigError(f"optimizer.popsize: must be an integer, got {o['popsize']!r}")
    if o["popsize"] < 2:
        raise ConfigError(f"optimizer.popsize: must be at least 2, got {o['popsize']}")
    for key in ("updates", "seed"):
        if not _is_int(o[key]) or o[key] < (1 if key == "updates" else 0):
            raise ConfigError(f"optimizer.{key}: must be a {'positive' if key == 'updates' else 'non-negative'} "
                              f"integer, got {o[key]!r}")
    for key in ("sigma0", "sigma0_stiffness"):
        if not (_is_number(o[key]) and o[key] > 0):
            raise ConfigError(f"optimizer.{key}: must be a positive number, got {o[key]!r}")


def _check_cost(cost, impedance):
    """The cost weights and the stiffness weight ``alpha_2`` of (63)."""
    cost = dict(cost)
    stiffness_weight = cost.pop("stiffness", 2e-4 if impedance else 0.0)
    if not (_is_number(stiffness_weight) and stiffness_weight >= 0):
        raise ConfigError(f"cost.stiffness: must be a number >= 0, got {stiffness_weight!r}")
    if stiffness_weight and not impedance:
        raise ConfigError("cost.stiffness: only meaningful with a task.impedance section")
    try:
        return CostWeights.from_dict(cost), float(stiffness_weight)
    except ValueError as exc:
        raise ConfigError(f"cost: {exc}") from None


def _check_impedance(imp, dt):
    """``task.impedance``, and the step ``dt`` (checked already) against its stiffest gain."""
    if imp is None:
        return
    if not isinstance(imp, dict):
        raise ConfigError("task.impedance: must be a table")
    unknown = sorted(set(imp) - set(IMPEDANCE_FIELDS))
    if unknown:
        raise ConfigError(f"task.impedance: unknown field(s) {unknown}; expected {list(IMPEDANCE_FIELDS)}")
    if "k_bounds" not in imp:
        raise ConfigError("task.impedance.k_bounds: required, e.g. [100, 2000] (N/m)")
    try:
        k_max = check_k_bounds(imp["k_bounds"])[1]
    except ValueError as exc:
        raise ConfigError(f"task.impedance.k_bounds: {exc}") from None
    if "mass" in imp and not (_is_number(imp["mass"]) and imp["mass"] > 0):
        raise ConfigError(f"task.impedance.mass: must be a positive number (kg), got {imp['mass']!r}")
    for key, allowed in (("damping", DAMPING), ("feedforward", FEEDFORWARD)):
        if key in imp and imp[key] not in allowed:
            raise ConfigError(f"task.impedance.{key}: must be one of {list(allowed)}, got {imp[key]!r}")
    try:
        check_step(dt, k_max, imp.get("mass", DEFAULT_MASS))
    except ValueError as exc:
        raise ConfigError(f"task.dt: {exc}") from None


def _check_impedance_geometry(imp, d):
    """The parts of ``task.impedance`` that depend on the dimension: the force and ``k0``."""
    if imp is None:
        return
    try:
        parse_forces(imp.get("force"), d)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"task.impedance.force: {exc}") from None
    if isinstance(imp.get("force"), (list, tuple)) and all(isinstance(v, (int, float)) for v in imp["force"]) \
            and len(imp["force"]) != d:
        raise ConfigError(f"task.impedance.force: has {len(imp['force'])} entries, the model is {d}-D")
    if imp.get("k0") is not None:
        try:
            constant_stiffness_extra(1, d, imp["k_bounds"], imp["k0"])
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"task.impedance.k0: {exc}") from None


def _check_task_numbers(t):
    if not (_is_number(t["dt"]) and t["dt"] > 0):
        raise ConfigError(f"task.dt: must be a positive number, got {t['dt']!r}")
    if not (_is_int(t["n_steps"]) and t["n_steps"] >= 1):
        raise ConfigError(f"task.n_steps: must be a positive integer, got {t['n_steps']!r}")
    succ = t["success"]
    if not isinstance(succ, dict):
        raise ConfigError("task.success: must be a table")
    for k, v in succ.items():
        if k not in SUCCESS_FIELDS:
            raise ConfigError(f"task.success.{k}: unknown field")
        if not (_is_number(v) and v > 0):
            raise ConfigError(f"task.success.{k}: must be a positive number, got {v!r}")


def _check_model_section(m):
    if (m["source"] is None) == (m["path"] is None):
        raise ConfigError("model: give exactly one of model.source (data to fit) and model.path (a saved model)")
    K = m["n_components"]
    if not ((_is_int(K) and K >= 1) or (isinstance(K, str) and K.lower() == "bic")):
        raise ConfigError(f"model.n_components: must be a positive integer or 'bic', got {K!r}")
    if m["objective"] not in OBJECTIVES:
        raise ConfigError(f"model.objective: must be one of {list(OBJECTIVES)}, got {m['objective']!r}")
    if not (_is_number(m["eps"]) and m["eps"] > 0):
        raise ConfigError(f"model.eps: must be a positive number, got {m['eps']!r}")
    if not (_is_int(m["subsample"]) and m["subsample"] >= 1):
        raise ConfigError(f"model.subsample: must be a positive integer, got {m['subsample']!r}")
    if not (m["random_state"] is None or (_is_int(m["random_state"]) and m["random_state"] >= 0)):
        raise ConfigError(f"model.random_state: must be a non-negative integer, got {m['random_state']!r}")
    if not (_is_number(m["scale"]) and m["scale"] > 0):
        raise ConfigError(f"model.scale: must be a positive number, got {m['scale']!r}")


def _model_data(m):
    """The data to fit (or the saved model), before any fit.

    Returns ``(demos, model)``: the demonstrations the model is fitted on
    (in the data's units) and None, or None and the loaded model.
    """
    if m["path"] is not None:
        try:
            model = load_model(m["path"])
        except DSPolicyError as exc:
            raise ConfigError(f"model.path: {exc}") from None
        if not isinstance(model, StableDS):
            raise ConfigError(f"model.path: {m['path']} holds a {type(model).__name__}; a StableDS is needed")
        return None, model
    source = m["source"]
    try:
        demos = make_bucket_demos() if source == "bucket" else load_demonstrations(source)
    except DSPolicyError as exc:
        raise ConfigError(f"model.source: {exc}") from None
    if m["subsample"] > 1:
        demos = demos.subsample(m["subsample"])
    if m["demos"] is not None:
        idx = list(m["demos"]) if isinstance(m["demos"], (list, tuple)) else [m["demos"]]
        if not idx or any((not _is_int(i)) or i < 0 or i >= demos.n_demos for i in idx):
            raise ConfigError(f"model.demos: indices must be in 0..{demos.n_demos - 1}, got {m['demos']!r}")
        demos = demos.select(idx)
    return demos, None


def _geometry(t, d, goal, demos):
    """Starts, test starts, via-points, obstacles and the tool model, checked against each other."""
    imp = t.get("impedance")
    _check_impedance_geometry(imp, d)
    starts = _starts(t["starts"], d, demos, "task.starts")
    if len(starts) == 0:
        raise ConfigError("task.starts: at least one start is needed")
    via = _points(t["via_points"], d, "task.via_points")
    try:
        obstacles = obstacles_from_config(t["obstacles"], d)
    except ValueError as exc:
        raise ConfigError(f"task.obstacles: {exc}") from None
    test_starts = (np.zeros((0, d)) if t["test_starts"] is None
                   else _starts(t["test_starts"], d, demos, "task.test_starts"))
    names = ([f"start {i}" for i in range(len(starts))] + [f"test start {i}" for i in range(len(test_starts))]
             + ["goal"])
    tool = None
    if t["tool_spheres"] is not None:
        try:
            tool = as_tool_spheres(t["tool_spheres"], d)
        except ValueError as exc:
            raise ConfigError(f"task.tool_spheres: {exc}") from None
        if imp:
            raise ConfigError("task.tool_spheres: not used by the impedance (stiffness) task, which has no obstacles")
    try:
        check_free(obstacles, np.vstack([starts, test_starts, np.asarray(goal, float)[None]]), names,
                   tool_spheres=tool)
    except ValueError as exc:
        raise ConfigError(f"task.obstacles: {exc}" + (" (with the tool spheres)" if tool is not None else "")) from None
    return starts, test_starts, via, obstacles, tool


def build_task(doc, *, fit_progress=None, user_costs=None):
    """Validate a config dict and build the :class:`Task` (fits the model if needed).

    Every field is checked before the model is fitted: the settings, then
    the data (loaded, not fitted), and the geometry (starts, via-points,
    obstacles against the starts and the goal) in the data's dimension.
    ``user_costs`` adds Python-defined cost terms, e.g. ``{"height": lambda
    traj, xdot: float(-traj[:, 2].min())}``; each is reported under its own
    name.  ``fit_progress(message)`` is called before the fit.
    """
    cfg = _merge(DEFAULTS, doc, "config")
    m, t = cfg["model"], cfg["task"]
    _check_optimizer(cfg["optimizer"])
    weights, stiffness_weight = _check_cost(cfg["cost"], t.get("impedance"))
    _check_task_numbers(t)
    _check_impedance(t.get("impedance"), t["dt"])
    _check_model_section(m)
    demos, model = _model_data(m)
    if model is None:
        # the model will be fitted on ``demos`` and then rescaled: its goal is the demos' goal, scaled
        shown = demos if m["scale"] == 1.0 else demos.scaled(m["scale"])
        d, goal = demos.n_dims, shown.goal
    else:
        shown, d, goal = None, model.n_dims_, model.attractor_
    starts, test_starts, via, obstacles, tool = _geometry(t, d, goal, shown)
    if model is None:
        if fit_progress:
            fit_progress(f"fitting StableDS (K={m['n_components']}, {m['objective']}) on {demos.name}")
        model = StableDS(m["n_components"], objective=m["objective"], eps=m["eps"],
                         random_state=m["random_state"]).fit(demos)
        if m["scale"] != 1.0:
            model = scaled(model, m["scale"])
    return Task(cfg, model, shown, starts, test_starts, via, obstacles, weights, user_costs,
                stiffness_weight, tool)


def _starts(spec, d, demos, field):
    """Start states from a config entry.

    ``"demos"`` (the demonstrations' first samples), a list of points,
    ``{random = n, low = [...], high = [...], seed = s}`` (uniform in a box),
    or a list mixing these, e.g. ``["demos", {random = 5, ...}]``.
    """
    if isinstance(spec, str):
        if spec != "demos" or demos is None:
            raise ConfigError(f"{field}: 'demos' needs model.source; otherwise give a list of points")
        return np.asarray(demos.positions[:, 0], float)
    if isinstance(spec, dict):
        unknown = sorted(set(spec) - {"random", "low", "high", "seed"})
        if unknown:
            raise ConfigError(f"{field}: unknown field(s) {unknown}")
        n = spec.get("random")
        if not (isinstance(n, int) and n >= 1):
            raise ConfigError(f"{field}.random: must be a positive integer, got {n!r}")
        low = _points(spec.get("low"), d, f"{field}.low")
        high = _points(spec.get("high"), d, f"{field}.high")
        if len(low) != 1 or len(high) != 1 or np.any(high[0] <= low[0]):
            raise ConfigError(f"{field}: low and high must be single points with low < high")
        seed = spec.get("seed", 0)
        if not (_is_int(seed) and seed >= 0):
            raise ConfigError(f"{field}.seed: must be a non-negative integer, got {seed!r}")
        rng = np.random.default_rng(int(seed))
        return rng.uniform(low[0], high[0], size=(n, d))
    if isinstance(spec, list) and any(isinstance(e, (str, dict)) for e in spec):
        parts = [_starts(e, d, demos, f"{field}[{i}]") if isinstance(e, (str, dict))
                 else _points([e], d, f"{field}[{i}]") for i, e in enumerate(spec)]
        return np.vstack(parts)
    return _points(spec, d, field)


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

    @property
    def d(self):
        return self.starts.shape[1]

    @property
    def workspace_diagonal(self):
        """Diagonal of the bounding box of the demos, starts and goal."""
        pts = [self.starts, self.model.attractor_[None]]
        if self.demos is not None:
            pts.append(self.demos.stacked()[0])
        P = np.vstack(pts)
        return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))) or 1.0

    def tolerances(self):
        """Absolute ``(via_point_tol, goal_tol)`` of the success criterion."""
        s = self.config["task"]["success"]
        diag = self.workspace_diagonal
        via = s.get("via_point_tol_abs", s.get("via_point_tol", 0.01) * diag)
        goal = s.get("goal_tol_abs", s.get("goal_tol", 0.01) * diag)
        return float(via), float(goal)

    def optimizer_settings(self):
        return dict(self.config["optimizer"])

    @property
    def impedance(self):
        return self.config["task"].get("impedance")

    def make_policy(self, exploration):
        """The improvable policy: motion only, or motion and stiffness (60) with ``task.impedance``."""
        imp = self.impedance
        if imp is None:
            return DSPolicy.from_model(self.model, mode=exploration)
        return stiffness_policy(self.model, imp["k_bounds"], imp.get("k0"), exploration=exploration)

    def make_rollouts(self, policy, starts=None):
        """The rollouts of ``policy`` from ``starts`` (default: the training starts)."""
        t = self.config["task"]
        starts = self.starts if starts is None else starts
        imp = self.impedance
        if imp is not None:
            given = {k: imp[k] for k in ("force", "mass", "damping", "feedforward") if k in imp}  # else its defaults
            return ImpedanceRollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"], k_bounds=imp["k_bounds"],
                                     via_points=self.via_points, weights=self.weights,
                                     stiffness_weight=self.stiffness_weight, **given)
        return Rollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"],
                        obstacles=self.obstacles, via_points=self.via_points, weights=self.weights,
                        user_costs=self.user_costs, tool_spheres=self.tool_spheres)
