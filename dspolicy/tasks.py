"""Policy-improvement tasks: configuration files, validation, built-in presets.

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

    [cost]                      # weights, see dspolicy.costs.CostWeights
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

Every field is checked before any rollout; errors are ValueErrors naming
the field (``task.via_points[1]: expected 2 numbers ...``).
"""

from __future__ import annotations

import copy
import json
import os
import tomllib
from dataclasses import dataclass

import numpy as np

from .exceptions import DSPolicyError

OPTIMIZERS = ("xnes", "cmaes", "pibb")
EXPLORATION = ("paper", "chart")


class ConfigError(DSPolicyError):
    """A task configuration that cannot be run."""


DEFAULTS = {
    "model": {"source": None, "path": None, "n_components": 5, "objective": "mse", "subsample": 1,
              "demos": None, "eps": 1e-3, "random_state": 0, "scale": 1.0},
    "task": {"starts": "demos", "dt": 0.01, "n_steps": 1000, "via_points": [], "obstacles": [],
             "success": {"via_point_tol": 0.01, "goal_tol": 0.01}, "test_starts": None, "impedance": None, "tool_spheres": None},
    "cost": {},
    "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.1, "sigma0_stiffness": 0.5,
                  "popsize": 10, "updates": 200, "seed": 0},
}


# --- built-in data: the bucket reach ------------------------------------------------

#: the bucket of the 3-D obstacle task (Section VI-A): open-topped, on the table (z = 0)
BUCKET = {"type": "bucket", "center": [0.5, 0.0, 0.0], "radius": 0.15, "height": 0.15, "wall": 0.01,
          "bottom": 0.01}
BUCKET_GOAL = (0.5, 0.0, 0.03)
#: The Panda's hand and wrist as spheres ``[dx, dy, dz, r]`` around the tool
#: point (the fingertips; hand pointing down, arm reaching from -x, as in
#: ``dspolicy.robot`` with the base at (-0.25, 0, 0)).  Measured from the
#: collision geometry of the gymnasium-robotics Panda at the goal
#: (``docs/robot.md``): the fingers (within 3.5 cm of the axis, up to 10 cm
#: above the tips), the hand (a 0.2 x 0.06 m box 8-18 cm above the tips, its
#: corners 0.104 m from the axis: three spheres of radius 0.11 cover it at
#: every height) and, roughly, link 6 (towards the base, from 19 cm up).
PANDA_HAND_SPHERES = [[0.0, 0.0, 0.02, 0.035], [0.0, 0.0, 0.10, 0.11], [0.0, 0.0, 0.13, 0.11],
                      [0.0, 0.0, 0.16, 0.11], [-0.05, 0.0, 0.27, 0.10]]


def make_bucket_demos(n_demos=5, n_steps=300, dt=0.01, seed=0):
    """Five synthetic demonstrations of a reach to the bottom of a bucket.

    The demonstrations were "recorded without the bucket": smooth,
    minimum-jerk-like curves from starts above the table, 0.35-0.45 m from
    the bucket, that come down to the goal at the bottom centre
    :data:`BUCKET_GOAL`.  They pass below the rim, so the imitated DS
    collides with the bucket wall (radius 0.15 m, height 0.15 m).

    Returns
    -------
    Demonstrations
        ``n_demos`` demos of ``n_steps`` samples in 3-D (metres).
    """
    from .data import Demonstrations

    rng = np.random.default_rng(seed)
    goal = np.asarray(BUCKET_GOAL, float)
    t = np.linspace(0.0, 1.0, n_steps)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5  # minimum-jerk phase
    pos = np.empty((n_demos, n_steps, 3))
    for i in range(n_demos):
        angle = np.deg2rad(180 + rng.uniform(-35, 35))
        r = rng.uniform(0.35, 0.45)
        start = goal + np.array([r * np.cos(angle), r * np.sin(angle), 0.0])
        start[2] = rng.uniform(0.22, 0.32)
        line = start + s[:, None] * (goal - start)
        # a gentle sideways bow, zero at both ends
        bow = 0.04 * rng.uniform(-1, 1) * np.sin(np.pi * s)
        normal = np.array([-np.sin(angle), np.cos(angle), 0.0])
        pos[i] = line + bow[:, None] * normal
    return Demonstrations(pos, dt=dt, goal=goal, name="bucket")


# --- presets ---------------------------------------------------------------------------

PRESETS = {
    # Section 6 via-point comparison: a DS learned on a LASA shape, two via-points off the path
    "viapoint": {
        "model": {"source": "lasa:Sine", "n_components": 5, "objective": "mse", "subsample": 2,
                  "demos": [0, 1, 2, 3]},
        "task": {"starts": "demos", "dt": 0.01, "n_steps": 600,
                 "via_points": [[-26.7, 11.2], [-17.2, 6.4]],
                 "success": {"via_point_tol": 0.01, "goal_tol": 0.01}},
        "cost": {"terminal": 1.0, "via_point": 1.0, "acceleration": 1e-3, "velocity": 0.0, "control": 1e-6},
        "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.1, "popsize": 10, "updates": 200,
                      "seed": 0},
    },
    # Section VI-A: 3-D obstacle avoidance, reach into a bucket
    "bucket": {
        "model": {"source": "bucket", "n_components": 5, "objective": "mse"},
        # improved from the 5 demo starts and 20 random starts above the table (seed 1);
        # evaluated from 10 other random starts (seed 0) that the optimizer never sees
        "task": {"starts": ["demos", {"random": 20, "low": [0.0, -0.25, 0.22], "high": [0.3, 0.25, 0.35],
                                      "seed": 1}],
                 "dt": 0.01, "n_steps": 500, "obstacles": [BUCKET], "tool_spheres": PANDA_HAND_SPHERES,
                 "success": {"goal_tol_abs": 0.01},
                 "test_starts": {"random": 10, "low": [0.0, -0.25, 0.22], "high": [0.3, 0.25, 0.35], "seed": 0}},
        # (62) with alpha = (1e-5, 0.1, 1e-3); the terminal weight is large because distances are
        # in metres: with weight 1 a policy that stalls 12 cm short of the goal costs only 0.014
        "cost": {"terminal": 1000.0, "acceleration": 1e-5, "velocity": 0.1, "control": 1e-3},
        "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.3, "popsize": 10, "updates": 200,
                      "seed": 0},
    },
}


# Section VI-B: stiffness learning under F_ext = [0, 8] N (dspolicy.impedance; docs/stiffness.md).
# LASA Sine is fitted in its own units and laid out at robot scale (model.scale = 1e-2: a 0.57 m
# workspace diagonal, so the 1 % tolerance is 5.7 mm); the via-points lie on the mean demonstration
# at 20/40/60/80 % of its length; squared position errors weigh 1e6 (mm^2).  The motion and the
# stiffness parameters get separate initial step sizes (sigma0 relative to the RMS of the A_k,
# sigma0_stiffness in logit units of the sigmoid (60)).
PRESETS["stiffness"] = {
    "model": {"source": "lasa:Sine", "n_components": 5, "objective": "mse", "subsample": 2,
              "demos": [0, 1, 2, 3], "scale": 1e-2},
    "task": {"starts": [[-0.4689, 0.01115]], "dt": 0.001, "n_steps": 7000,
             "via_points": [[-0.39524, 0.16497], [-0.2975, 0.0172], [-0.16855, -0.02843], [-0.04689, 0.10236]],
             "success": {"via_point_tol": 0.01, "goal_tol": 0.01},
             "impedance": {"k_bounds": [100.0, 3000.0], "mass": 1.0, "damping": "unit", "force": [0.0, 8.0]}},
    "cost": {"terminal": 1e6, "via_point": 1e6, "acceleration": 1e-3, "velocity": 0.0, "control": 1e-6,
             "stiffness": 2e-4},
    "optimizer": {"name": "xnes", "exploration": "paper", "sigma0": 0.005, "sigma0_stiffness": 0.5,
                  "popsize": 10, "updates": 100, "seed": 0},
}

IMPEDANCE_FIELDS = ("k_bounds", "k0", "mass", "damping", "force", "feedforward")


def preset(name):
    """A copy of a built-in task config."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])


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
        (:func:`dspolicy.obstacles.as_tool_spheres`); None: a point.
    user_costs : callable, dict of callables, or None
        Python-defined cost terms (see :mod:`dspolicy.costs`); only from the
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
        from .policy import DSPolicy

        imp = self.impedance
        if imp is None:
            return DSPolicy.from_model(self.model, mode=exploration)
        from .impedance import stiffness_policy

        return stiffness_policy(self.model, imp["k_bounds"], imp.get("k0"), exploration=exploration)

    def make_rollouts(self, policy, starts=None):
        t = self.config["task"]
        starts = self.starts if starts is None else starts
        imp = self.impedance
        if imp is not None:
            from .impedance import ImpedanceRollouts

            return ImpedanceRollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"], force=imp.get("force"),
                                     k_bounds=imp["k_bounds"], mass=imp.get("mass", 1.0),
                                     damping=imp.get("damping", "unit"), via_points=self.via_points,
                                     weights=self.weights, stiffness_weight=self.stiffness_weight,
                                     feedforward=imp.get("feedforward", "none"))
        from .rollout import Rollouts

        return Rollouts(policy, starts, dt=t["dt"], n_steps=t["n_steps"],
                        obstacles=self.obstacles, via_points=self.via_points, weights=self.weights,
                        user_costs=self.user_costs, tool_spheres=self.tool_spheres)


def build_task(doc, *, fit_progress=None, user_costs=None):
    """Validate a config dict and build the :class:`Task` (fits the model if needed).

    Every field is checked before the model is fitted, and the obstacles
    against the starts and the goal before any rollout.  ``user_costs``
    adds Python-defined cost terms, e.g. ``{"height": lambda traj, xdot:
    float(-traj[:, 2].min())}``; each is reported under its own name.
    """
    from .costs import CostWeights
    from .obstacles import check_free, obstacles_from_config

    cfg = _merge(DEFAULTS, doc, "config")
    m, t, o = cfg["model"], cfg["task"], cfg["optimizer"]
    # -- optimizer --
    name = str(o["name"]).lower()
    if name not in OPTIMIZERS:
        raise ConfigError(f"optimizer.name: unknown optimizer {o['name']!r}; choose one of {list(OPTIMIZERS)}")
    o["name"] = name
    if o["exploration"] not in EXPLORATION:
        raise ConfigError(f"optimizer.exploration: must be one of {list(EXPLORATION)}, got {o['exploration']!r}")
    try:
        popsize = int(o["popsize"])
    except (TypeError, ValueError):
        raise ConfigError(f"optimizer.popsize: must be an integer, got {o['popsize']!r}") from None
    if popsize < 2:
        raise ConfigError(f"optimizer.popsize: must be at least 2, got {popsize}")
    o["popsize"] = popsize
    for key in ("updates", "seed"):
        if not isinstance(o[key], int) or o[key] < (1 if key == "updates" else 0):
            raise ConfigError(f"optimizer.{key}: must be a {'positive' if key == 'updates' else 'non-negative'} "
                              f"integer, got {o[key]!r}")
    for key in ("sigma0", "sigma0_stiffness"):
        if not (isinstance(o[key], (int, float)) and not isinstance(o[key], bool) and o[key] > 0):
            raise ConfigError(f"optimizer.{key}: must be a positive number, got {o[key]!r}")
    # -- cost --
    cost = dict(cfg["cost"])
    stiffness_weight = cost.pop("stiffness", 2e-4 if t.get("impedance") else 0.0)
    if not (isinstance(stiffness_weight, (int, float)) and stiffness_weight >= 0):
        raise ConfigError(f"cost.stiffness: must be a number >= 0, got {stiffness_weight!r}")
    if stiffness_weight and not t.get("impedance"):
        raise ConfigError("cost.stiffness: only meaningful with a task.impedance section")
    try:
        weights = CostWeights.from_dict(cost)
    except ValueError as exc:
        raise ConfigError(f"cost: {exc}") from None
    imp = t.get("impedance")
    if imp is not None:
        from .impedance import check_k_bounds

        if not isinstance(imp, dict):
            raise ConfigError("task.impedance: must be a table")
        unknown = sorted(set(imp) - set(IMPEDANCE_FIELDS))
        if unknown:
            raise ConfigError(f"task.impedance: unknown field(s) {unknown}; expected {list(IMPEDANCE_FIELDS)}")
        if "k_bounds" not in imp:
            raise ConfigError("task.impedance.k_bounds: required, e.g. [100, 2000] (N/m)")
        try:
            check_k_bounds(imp["k_bounds"])
        except ValueError as exc:
            raise ConfigError(f"task.impedance.k_bounds: {exc}") from None
    # -- task numbers --
    if not (isinstance(t["dt"], (int, float)) and t["dt"] > 0):
        raise ConfigError(f"task.dt: must be a positive number, got {t['dt']!r}")
    if not (isinstance(t["n_steps"], int) and t["n_steps"] >= 1):
        raise ConfigError(f"task.n_steps: must be a positive integer, got {t['n_steps']!r}")
    succ = t["success"]
    if not isinstance(succ, dict):
        raise ConfigError("task.success: must be a table")
    for k, v in succ.items():
        if k not in ("via_point_tol", "goal_tol", "via_point_tol_abs", "goal_tol_abs"):
            raise ConfigError(f"task.success.{k}: unknown field")
        if not (isinstance(v, (int, float)) and v > 0):
            raise ConfigError(f"task.success.{k}: must be a positive number, got {v!r}")
    # -- model --
    model, demos = _resolve_model(m, fit_progress)
    d = model.n_dims_
    if imp is not None and imp.get("force") is not None:
        f = imp["force"]
        if isinstance(f, (list, tuple)) and all(isinstance(v, (int, float)) for v in f) and len(f) != d:
            raise ConfigError(f"task.impedance.force: has {len(f)} entries, the model is {d}-D")
    # -- geometry --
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
             + ["the goal"])
    tool = None
    if t["tool_spheres"] is not None:
        from .obstacles import as_tool_spheres

        try:
            tool = as_tool_spheres(t["tool_spheres"], d)
        except ValueError as exc:
            raise ConfigError(f"task.tool_spheres: {exc}") from None
        if t.get("impedance"):
            raise ConfigError("task.tool_spheres: not used by the impedance (stiffness) task, which has no obstacles")
    try:
        check_free(obstacles, np.vstack([starts, test_starts, model.attractor_[None]]), names, tool_spheres=tool)
    except ValueError as exc:
        raise ConfigError(f"task.obstacles: {exc}" + (" (with the tool spheres)" if tool is not None else "")) from None
    return Task(cfg, model, demos, starts, test_starts, via, obstacles, weights, user_costs,
                float(stiffness_weight), tool)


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
        rng = np.random.default_rng(int(spec.get("seed", 0)))
        return rng.uniform(low[0], high[0], size=(n, d))
    if isinstance(spec, list) and any(isinstance(e, (str, dict)) for e in spec):
        parts = [_starts(e, d, demos, f"{field}[{i}]") if isinstance(e, (str, dict))
                 else _points([e], d, f"{field}[{i}]") for i, e in enumerate(spec)]
        return np.vstack(parts)
    return _points(spec, d, field)


def _resolve_model(m, fit_progress=None):
    from .data import load_demonstrations
    from .modelio import load_model
    from .stable import StableDS

    if (m["source"] is None) == (m["path"] is None):
        raise ConfigError("model: give exactly one of model.source (data to fit) and model.path (a saved model)")
    if m["path"] is not None:
        model = load_model(m["path"])
        if not isinstance(model, StableDS):
            raise ConfigError(f"model.path: {m['path']} holds a {type(model).__name__}; a StableDS is needed")
        return model, None
    source = m["source"]
    demos = make_bucket_demos() if source == "bucket" else load_demonstrations(source)
    if int(m["subsample"]) > 1:
        demos = demos.subsample(int(m["subsample"]))
    if m["demos"] is not None:
        idx = list(m["demos"])
        if any((not isinstance(i, int)) or i < 0 or i >= demos.n_demos for i in idx):
            raise ConfigError(f"model.demos: indices must be in 0..{demos.n_demos - 1}, got {idx}")
        demos = demos.select(idx)
    if fit_progress:
        fit_progress(f"fitting StableDS (K={m['n_components']}, {m['objective']}) on {demos.name}")
    model = StableDS(m["n_components"], objective=m["objective"], eps=m["eps"],
                     random_state=m["random_state"]).fit(demos)
    scale = m.get("scale", 1.0)
    if not (isinstance(scale, (int, float)) and scale > 0):
        raise ConfigError(f"model.scale: must be a positive number, got {scale!r}")
    if scale != 1.0:
        model, demos = scale_model(model, scale), _scale_demos(demos, scale)
    return model, demos


def scale_model(model, s):
    """A copy of ``model`` in units scaled by ``s`` (e.g. 1e-3 for mm -> m).

    Positions and velocities scale by ``s``; every ``A_k`` is unchanged, so
    (41) and the margin are preserved.
    """
    import copy as _copy

    out = _copy.deepcopy(model)
    out.means_x_ = model.means_x_ * s
    out.covariances_x_ = model.covariances_x_ * s**2
    out.attractor_ = model.attractor_ * s
    out.b_ = model.b_ * s
    if hasattr(model, "means_"):
        out.means_ = model.means_ * s
        out.covariances_ = model.covariances_ * s**2
    return out


def _scale_demos(demos, s):
    from .data import Demonstrations

    return Demonstrations(np.asarray(demos.positions) * s, np.asarray(demos.velocities) * s,
                          times=np.asarray(demos.times), goal=np.asarray(demos.goal) * s, name=demos.name,
                          lengths=np.asarray(demos.lengths))
