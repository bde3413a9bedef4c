r"""Policy-improvement tasks: the configuration schema and its validation, and :class:`Task`.

A task config (TOML or JSON) has these tables::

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
    # n_steps = 1000            # default: 1.5 x the imitated DS's arrival time
    via_points = [[-20.0, 5.0]]
    obstacles = [{type = "sphere", center = [0.4, 0.0, 0.1], radius = 0.05}]
    success = {via_point_tol = 0.01, goal_tol = 0.01}   # fractions of the
                                                         # workspace diagonal
    # tool_spheres = [[0, 0, 0.12, 0.1]]   # optional: the hand as spheres [offset, radius]
                                           # around the tool point (collision model)

    [cost]                      # weights, see dspolicy.improve.costs.CostWeights
    normalize = true            # components in the task's own scales (the default)
    terminal = 1e5              # unset weights: CostWeights.normalized() (or CostWeights()
    imitation = 1000.0          # with normalize = false: the paper's raw cost)

    [optimizer]
    name = "xnes"               # xnes, cmaes, pibb
    exploration = "chart"       # chart (default), paper (the paper's method)
    sigma0 = 0.1                # relative to the RMS of the initial motion parameters (the A_k)
    sigma0_stiffness = 0.5      # with task.impedance: the stiffness parameters' initial
                                # step size, in logit units of the sigmoid (60)
    popsize = 10
    updates = 200               # the budget is updates x popsize rollouts (defaults: 200, 10)
    seed = 0
    restarts = 4                # at most this many restarts (doubled popsize) on a stall
    obstacle_growth = 0.1       # obstacles grow to full size over this fraction of the updates
    result = "best"             # best: the best mean seen (a success first, then the lower
                                # cost); final: the final mean (the paper's Algorithm 1)
    speed = "imitated"          # imitated: the policy keeps the imitated DS's speed, the search
                                # sets the direction; free: the field's own (the paper's)
    local_width = 0.05          # a component at each via-point and obstacle, shut at the start:
                                # its std as a fraction of the workspace diagonal (0: none)

    [limits]                    # optional: raise the size limits of dspolicy.limits
    memory_gib = 4
    rollout_steps = 1e10

    [run]                       # optional: where the sweeps run (not part of the run's hash)
    scheduler = "tcp://head:8786"   # a Dask scheduler for compare and suite (docs/cluster.md)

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

import logging
import os
import tomllib

import numpy as np

from .._io import read_json
from ..data import Demonstrations, load_demonstrations
from ..data.quality import warn_noisy_velocities
from ..exceptions import DSPolicyError
from ..learn import StableDS, load_model, scaled
from ..limits import GIB, LimitError, check_limit
from ..scenes import BUCKET, PANDA_STEP, make_bucket_demos
from .costs import COMPONENTS, CostWeights
from .impedance import (
    check_step,
    constant_stiffness_extra,
    parse_forces,
)
from .obstacles import as_tool_spheres, check_free, obstacles_from_config
from .schema import EXPLORATION, OPTIMIZERS, ArmSection, ConfigError, PlaneSection, config_hash, validate_config
from .task import Task, _start_bytes

__all__ = ["ConfigError", "OPTIMIZERS", "EXPLORATION", "Task", "build_task", "load_config", "config_hash",
           "validate_config"]

logger = logging.getLogger(__name__)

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
    # the weights left unset get the defaults of their units, and the resolved config shows them
    defaults = CostWeights.normalized() if cost["normalize"] else CostWeights()
    for name in COMPONENTS:
        if cost[name] is None:
            cost[name] = getattr(defaults, name)
    if cost["stiffness"] is None:
        cost["stiffness"] = DEFAULT_STIFFNESS_WEIGHT if t["impedance"] else 0.0
    elif cost["stiffness"] and not t["impedance"]:
        raise ConfigError("cost.stiffness: only meaningful with a task.impedance section")
    imp = t["impedance"]
    _check_arm(t)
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


def _check_arm(t):
    """``task.rollouts`` and ``task.arm``: the arm's defaults filled in with ``"panda"``, refused without it."""
    if t["rollouts"] == "model":
        if t["arm"] is not None:
            raise ConfigError("task.arm: only with task.rollouts = 'panda'")
        return
    if t["arm"] is None:
        t["arm"] = ArmSection().model_dump()
    if t["impedance"] is not None:
        _check_arm_impedance(t)
    if t["tool_spheres"] is not None:  # kept, so that a model task switches to the arm by one key
        logger.warning("task.tool_spheres: not used with task.rollouts = 'panda', where the arm's own geometry "
                       "collides")
    kinds = [o.get("type") for o in t["obstacles"]]
    if any(k != "bucket" for k in kinds) or len(kinds) > 1:
        raise ConfigError(f"task.obstacles: with task.rollouts = 'panda' the obstacles are the arm's scene, which "
                          f"holds at most the bucket; got {kinds}")
    if kinds and any(v != BUCKET.get(k, v) for k, v in t["obstacles"][0].items()):
        raise ConfigError(f"task.obstacles[0]: with task.rollouts = 'panda' the bucket is the arm's "
                          f"(dspolicy.scenes.BUCKET), got {t['obstacles'][0]}")


def _check_arm_impedance(t):
    """The stiffness task on the arm (docs/robot.md): the target and the stiffness at the arm's own step, a
    constant force (the arm applies it through ``xfrc_applied``), no feed-forward."""
    imp = t["impedance"]
    if t["dt"] != PANDA_STEP:
        raise ConfigError(f"task.dt: the stiffness task on the arm (task.rollouts = 'panda') runs the policy's target "
                          f"and stiffness at the arm's {PANDA_STEP:g} s step; got {t['dt']:g}")
    if imp["feedforward"] != "none":
        raise ConfigError(f"task.impedance.feedforward: the arm's controller has no feed-forward term here; "
                          f"got {imp['feedforward']!r}, use 'none' with task.rollouts = 'panda'")
    items = imp["force"] if isinstance(imp["force"], list) and imp["force"] and isinstance(imp["force"][0], dict) \
        else [imp["force"]] if isinstance(imp["force"], dict) else []
    kinds = [e.get("type", "constant") for e in items]
    if any(k != "constant" for k in kinds):
        raise ConfigError(f"task.impedance.force: on the arm (task.rollouts = 'panda') only constant forces are "
                          f"applied; got {kinds}")


def _check_arm_plane(t, d):
    """``task.arm.plane``: filled in with its defaults for a 2-D task on the arm, refused for a 3-D one."""
    if t["rollouts"] != "panda":
        return
    if d == 2 and t["impedance"] is not None:
        if t["arm"]["plane"] is None:
            t["arm"]["plane"] = PlaneSection().model_dump()
    elif d == 2:
        raise ConfigError("task.rollouts: 'panda' runs a 2-D model only for the stiffness task (task.impedance), "
                          "on the plane task.arm.plane; the model is 2-D")
    elif d != 3:
        raise ConfigError(f"task.rollouts: 'panda' runs a 3-D model (the tool's position), the model is {d}-D")
    elif t["arm"]["plane"] is not None:
        raise ConfigError("task.arm.plane: only for a 2-D task; a 3-D task's coordinates are the arm's world "
                          "coordinates")


def _weights(cost):
    try:
        return CostWeights.from_dict({k: v for k, v in cost.items()
                                      if k not in ("stiffness", "normalize") and v is not None})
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
        try:
            demos = demos.subsample(m["subsample"])
        except DSPolicyError as exc:  # a step that leaves a demonstration too few samples
            raise ConfigError(f"model.subsample: {exc}") from None
    if m["demos"] is not None:
        bad = [i for i in m["demos"] if i >= demos.n_demos]
        if bad:
            raise ConfigError(f"model.demos: index {bad[0]} is out of range; {source} has demonstrations "
                              f"0..{demos.n_demos - 1}")
        demos = demos.select(m["demos"])
    warn_noisy_velocities(demos)
    K = m["n_components"]
    n_samples = demos.n_demos * demos.n_steps
    if K != "bic" and K > n_samples:
        raise ConfigError(f"model.n_components: {K} Gaussians for {n_samples} samples; use at most {n_samples}")
    return demos, None


def _geometry(t, d, goal, demos, budget):
    """Starts, test starts, via-points, obstacles and the tool model, checked against each other."""
    imp = t["impedance"]
    _check_impedance_geometry(imp, d)
    _check_arm_plane(t, d)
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
    if user_costs and t["rollouts"] != "model":
        raise ConfigError(f"user_costs: the arm's rollouts (task.rollouts = {t['rollouts']!r}) have no user cost "
                          "terms yet; use task.rollouts = 'model'")
    weights = _weights(cfg["cost"])
    demos, model = _model_data(m)
    if model is None:
        # the model will be fitted on ``demos`` and then rescaled: its goal is the demos' goal, scaled
        shown = demos if m["scale"] == 1.0 else _scaled(demos, m["scale"])
        d, goal = demos.n_dims, shown.goal
    else:
        if m["scale"] != 1.0:
            model = _scaled(model, m["scale"])
        if m["max_speed"] is not None:  # in the task's units; else the file's own (docs/method.md, section 2.8)
            model = model.with_max_speed(m["max_speed"])
        shown, d, goal = None, model.n_dims_, model.attractor_
        if model.speed_A_ is not None and cfg["optimizer"]["speed"] == "free":
            raise ConfigError(f"optimizer.speed: 'free', but model.path {m['path']} keeps the imitated DS's speed "
                              f"(an improved policy); 'free' would change its field: use 'imitated'")
    # the limit, and the memory of one start (its rollouts and trajectories, as in Task.estimate): a huge
    # task.starts.random is refused before its starts are drawn
    bound = _n_steps_bound(t, shown)
    budget = (cfg["limits"]["memory_gib"] * GIB, sum(_start_bytes(d, cfg["optimizer"]["popsize"], bound)))
    starts, test_starts, via, obstacles, tool = _geometry(t, d, goal, shown, budget)
    task = Task(cfg, model, shown, starts, test_starts, via, obstacles, weights, user_costs,
                cfg["cost"]["stiffness"], tool, data=demos, goal=np.asarray(goal, float), n_steps_bound=bound)
    task.check_via_points_reach()
    task.check_limits()
    return task


#: the derived horizon is at most this many times the longest demonstration (or HORIZON_CAP_SECONDS without demonstrations)
HORIZON_CAP_FACTOR = 4.0
HORIZON_CAP_SECONDS = 20.0


def _n_steps_bound(t, demos):
    """``task.n_steps``, or the most steps the derived horizon may take (:meth:`Task.fit`): known before the fit."""
    if t["n_steps"] is not None:
        return int(t["n_steps"])
    if demos is None:
        seconds = HORIZON_CAP_SECONDS
    else:
        seconds = HORIZON_CAP_FACTOR * max(float(tt[n - 1] - tt[0]) for tt, n in zip(demos.times, demos.lengths))
    return max(10, int(np.ceil(seconds / t["dt"])))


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
