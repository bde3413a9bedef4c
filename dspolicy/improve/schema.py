"""The typed schema of a task config, and its one validation path.

A task config comes from a TOML file, a JSON file, a Python dict or a
preset, with the command line's overrides merged in; every one of them goes
through :func:`validate_config`, which returns the *resolved* config: a
plain dict with every default filled in (the ``config.json`` of a run, and
what :func:`config_hash` hashes, in :mod:`dspolicy.improve.identity`).

The schema is a set of pydantic (v2) models in strict mode with unknown keys
refused:

- a boolean is never a number (``n_steps = true`` is refused), a string is
  never a number (``popsize = "10"`` is refused), a float is never an
  integer (``popsize = 10.7`` and ``popsize = 10.0`` are refused), an integer
  is a float where a float is meant (``dt = 1``);
- floats are finite (``goal_tol = inf`` is refused);
- points are lists of finite numbers; their dimension is checked against the
  data after the data is loaded (:mod:`dspolicy.improve.config`), still before
  any fit.

:func:`json_schema` gives the JSON Schema (draft 2020-12) of a task config;
``docs/config.schema.json`` is that schema, and a test checks that the file
is current (regenerate it with ``python -m dspolicy.improve.schema``).
Errors are :class:`ConfigError`\\ s naming the field: ``optimizer.popsize:
input should be a valid integer, got 10.7``.
"""

from __future__ import annotations

import difflib
import json
import numbers
import sys
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, WithJsonSchema, model_validator

from ..data.demonstrations import MAX_ABS_VALUE
from ..exceptions import DSPolicyError
from ..learn.stable import LYAPUNOVS, OBJECTIVES
from ..limits import GIB, MEMORY_BYTES, ROLLOUT_STEPS
from ..scenes import DEFAULT_ARM, PANDA_PLANE
from .identity import config_differences, config_hash
from .impedance import DAMPING, DEFAULT_MASS, FEEDFORWARD
from .policy import SPEEDS

__all__ = ["ConfigError", "validate_config", "config_hash", "config_differences", "json_schema", "SECTIONS"]

SECTIONS = ("model", "task", "cost", "optimizer", "limits", "run")
#: the names of optimizer.name (dspolicy.optim) and optimizer.exploration (dspolicy.improve.policy)
OPTIMIZERS = ("xnes", "cmaes", "pibb")
EXPLORATION = ("paper", "chart")


class ConfigError(DSPolicyError):
    """A task configuration that cannot be run."""


# --- value types ------------------------------------------------------------------------------

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
#: the largest integer a config may hold (int64): sizes above it are refused by the schema, naming the field,
#: and sizes below it by the limits of dspolicy.limits
MAX_INT = 2**63 - 1
#: the largest coordinate of a point (a start, a via-point, a box's corner): the data files' bound
MAX_COORDINATE = MAX_ABS_VALUE
PositiveInt = Annotated[int, Field(ge=1, le=MAX_INT)]
NonNegInt = Annotated[int, Field(ge=0, le=MAX_INT)]

_NUMBER = {"type": "number"}
_POINT = {"type": "array", "items": _NUMBER, "minItems": 1}
_POINTS = {"anyOf": [{"type": "array", "items": _POINT}, _POINT]}  # a list of points, or a single point


def _is_number(v):
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _point(value, what="a point"):
    """A list of finite numbers (not bools, not strings)."""
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"expected {what}: a non-empty list of numbers, got {_show(value)}")
    for i, v in enumerate(value):
        if not _is_number(v):
            raise ValueError(f"[{i}]: expected a number, got {_show(v)}")
        if not abs(float(v)) < float("inf"):
            raise ValueError(f"[{i}]: expected a finite number, got {v}")
        if abs(float(v)) > MAX_COORDINATE:
            raise ValueError(f"[{i}]: {v:g} is too large; coordinates must be at most {MAX_COORDINATE:g} in "
                             f"magnitude, as in the data files")
    return [float(v) for v in value]


def _points(value):
    """A list of points of one length; a single point ``[x, y]`` is a list of one."""
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"expected a list of points, got {_show(value)}")
    if value and all(_is_number(v) for v in value):
        return [_point(value)]
    out = _each(value, _point)
    for i, p in enumerate(out):
        if len(p) != len(out[0]):
            raise ValueError(f"[{i}]: has {len(p)} numbers, point 0 has {len(out[0])}")
    return out


def _each(items, check):
    """``[check(e) for e in items]``, with the index of the failing entry in front of its error: ``[3]: ...``."""
    out = []
    for i, e in enumerate(items):
        try:
            out.append(check(e))
        except ValueError as exc:
            raise ValueError(f"[{i}]{_sep(exc)}") from None
    return out


def _sep(exc):
    s = str(exc)
    return s if s.startswith(("[", ".")) else f": {s}"


def _show(v):
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class RandomStarts(_Strict):
    """``{random = n, low = [...], high = [...], seed = s}``: ``n`` starts uniform in a box."""

    random: PositiveInt
    low: Annotated[list, PlainValidator(_point), WithJsonSchema(_POINT)]
    high: Annotated[list, PlainValidator(_point), WithJsonSchema(_POINT)]
    seed: NonNegInt = 0

    @model_validator(mode="after")
    def _box(self):
        if len(self.low) != len(self.high) or any(h <= lo for lo, h in zip(self.low, self.high)):
            raise ValueError(f"low and high must be points of one length with low < high, got low {self.low}, "
                             f"high {self.high}")
        return self


def _random(value):
    try:
        return RandomStarts.model_validate(value).model_dump()
    except ValidationError as exc:
        msg = _first_error(exc)
        raise ValueError(msg if exc.errors()[0]["loc"] == () else "." + msg) from None


def _starts(value):
    """``"demos"``, a random box, a list of points, or a list mixing the three."""
    if value == "demos":
        return value
    if isinstance(value, dict):
        return _random(value)
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"expected 'demos', a list of points or {{random = n, low, high}}, got {_show(value)}")
    if value and all(_is_number(v) for v in value):
        return [_point(value)]
    out = _each(value, lambda e: e if e == "demos" else (_random(e) if isinstance(e, dict) else _point(e)))
    if not out:
        raise ValueError("at least one start is needed")
    return out


_RANDOM_SCHEMA = {"type": "object", "required": ["random", "low", "high"], "additionalProperties": False,
                  "properties": {"random": {"type": "integer", "minimum": 1}, "low": _POINT, "high": _POINT,
                                 "seed": {"type": "integer", "minimum": 0}}}
_STARTS_SCHEMA = {"anyOf": [{"const": "demos"}, _RANDOM_SCHEMA, _POINT,
                            {"type": "array", "items": {"anyOf": [{"const": "demos"}, _RANDOM_SCHEMA, _POINT]}}]}
Starts = Annotated[Any, PlainValidator(_starts), WithJsonSchema(_STARTS_SCHEMA)]
Points = Annotated[list, PlainValidator(_points), WithJsonSchema(_POINTS)]


def _json_value(value, depth=0):
    """A value built of tables, lists, strings, finite numbers and booleans (obstacles, forces)."""
    if depth > 20:
        raise ValueError("nested too deeply")
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"keys must be strings, got {_show(k)}")
            try:
                _json_value(v, depth + 1)
            except ValueError as exc:
                raise ValueError(f".{k}{_sep(exc)}") from None
    elif isinstance(value, (list, tuple)):
        _each(value, lambda v: _json_value(v, depth + 1))
    elif isinstance(value, bool):
        raise ValueError(f"expected a number or a string, got {value}")
    elif _is_number(value):
        if not abs(float(value)) < float("inf"):
            raise ValueError(f"expected a finite number, got {value}")
    elif not isinstance(value, str) and value is not None:
        raise ValueError(f"unexpected value {_show(value)}")
    return value


def _obstacles(value):
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"expected a list of obstacle tables, got {_show(value)}")
    def table(e):
        if not isinstance(e, dict):
            raise ValueError(f"expected a table with a 'type' (sphere, box, cylinder, bucket), got {_show(e)}")
        return _json_value(e)

    return _each(value, table)


_OBSTACLES_SCHEMA = {"type": "array", "items": {"type": "object", "required": ["type"],
                                                "properties": {"type": {"enum": ["sphere", "box", "cylinder",
                                                                                 "bucket"]}}}}
Obstacles = Annotated[list, PlainValidator(_obstacles), WithJsonSchema(_OBSTACLES_SCHEMA)]


def _n_components(value):
    if value == "bic":
        return value
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_INT:
        return value
    too_large = isinstance(value, int) and not isinstance(value, bool) and value > MAX_INT
    raise ValueError(f"must be a positive integer{' (at most 2**63 - 1)' if too_large else ''} or 'bic', "
                     f"got {_show(value)}")


def _demos(value):
    if value is None:
        return None
    items = value if isinstance(value, (list, tuple)) else [value]
    if not items or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i <= MAX_INT for i in items):
        raise ValueError(f"must be a non-negative integer or a non-empty list of them, got {_show(value)}")
    if len(set(items)) != len(items):
        twice = next(i for i in items if items.count(i) > 1)
        raise ValueError(f"lists demonstration {twice} twice, got {_show(value)}")
    return list(items)


def _force(value):
    if value is None:
        return None
    if isinstance(value, (list, tuple)) and value and all(_is_number(v) for v in value):
        return _point(value, "a force")
    if isinstance(value, dict) or (isinstance(value, (list, tuple)) and value
                                   and all(isinstance(v, dict) for v in value)):
        _json_value(value)
        return value
    raise ValueError(f"expected a force [f_1, ..., f_d] (N), a force table or a list of tables, got {_show(value)}")


def _k0(value):
    if value is None:
        return None
    if _is_number(value):
        return float(_point([value])[0])
    return _point(value, "stiffnesses")


def _k_bounds(value):
    p = _point(value, "[K_min, K_max] (N/m)")
    if len(p) != 2 or not (0 < p[0] < p[1]):
        raise ValueError(f"expected [K_min, K_max] with 0 < K_min < K_max (N/m), got {_show(value)}")
    return p


# --- the sections -----------------------------------------------------------------------------

class ModelSection(_Strict):
    """``[model]``: the DS to improve, fitted from data (``source``) or loaded (``path``)."""

    source: str | None = None
    path: str | None = None
    n_components: Annotated[Any, PlainValidator(_n_components),
                            WithJsonSchema({"anyOf": [{"type": "integer", "minimum": 1}, {"const": "bic"}]})] = 5
    objective: Literal[OBJECTIVES] = "mse"
    lyapunov: Literal[LYAPUNOVS] = "identity"  # docs/method.md, section 2.11
    max_samples: Annotated[int, Field(ge=10)] | None = None  # long demonstrations, section 2.5
    max_components: PositiveInt = 10  # the largest K that n_components = "bic" tries
    subsample: PositiveInt = 1
    demos: Annotated[Any, PlainValidator(_demos),
                     WithJsonSchema({"anyOf": [{"type": "integer", "minimum": 0},
                                               {"type": "array", "items": {"type": "integer", "minimum": 0},
                                                "minItems": 1}, {"type": "null"}]})] = None
    eps: PositiveFloat = 1e-3
    random_state: NonNegInt = 0
    scale: PositiveFloat = 1.0
    #: the speed limit of the model's field, in the task's units per second (after ``scale``); docs/method.md,
    #: section 2.8.  None: a fitted model has none, a loaded one (``path``) keeps its own.
    max_speed: PositiveFloat | None = None

    @model_validator(mode="after")
    def _one_source(self):
        if (self.source is None) == (self.path is None):
            raise ValueError("give exactly one of model.source (data to fit) and model.path (a saved model)")
        if self.path is not None and self.lyapunov != "identity":
            raise ValueError(f"model.lyapunov = {self.lyapunov!r} is a setting of the fit (model.source); a saved "
                             "model (model.path) keeps its own Lyapunov function")
        return self


class Success(_Strict):
    """``task.success``: tolerances, relative to the workspace diagonal or absolute (``*_abs``)."""

    via_point_tol: PositiveFloat | None = 0.01
    goal_tol: PositiveFloat | None = 0.01
    via_point_tol_abs: PositiveFloat | None = None
    goal_tol_abs: PositiveFloat | None = None

    @model_validator(mode="after")
    def _one_each(self):
        # the resolved config (a run's config.json) says which one is used: the other is null
        for name in ("via_point_tol", "goal_tol"):
            rel, absolute = getattr(self, name), getattr(self, f"{name}_abs")
            if absolute is not None:
                if rel is not None and name in self.model_fields_set:
                    raise ValueError(f"give one of {name} (relative) and {name}_abs (absolute), not both")
                setattr(self, name, None)
            elif rel is None:
                raise ValueError(f"give {name} (relative) or {name}_abs (absolute), got neither")
        return self


class Impedance(_Strict):
    """``task.impedance``: the variable impedance (stiffness) task, (50)-(63)."""

    k_bounds: Annotated[list, PlainValidator(_k_bounds),
                        WithJsonSchema({"type": "array", "items": _NUMBER, "minItems": 2, "maxItems": 2})]
    k0: Annotated[Any, PlainValidator(_k0),
                  WithJsonSchema({"anyOf": [_NUMBER, _POINT, {"type": "null"}]})] = None
    mass: PositiveFloat = DEFAULT_MASS
    damping: Literal[DAMPING] = DAMPING[0]
    force: Annotated[Any, PlainValidator(_force),
                     WithJsonSchema({"anyOf": [_POINT, {"type": "object"}, {"type": "array", "items": {
                         "type": "object"}}, {"type": "null"}]})] = None
    feedforward: Literal[FEEDFORWARD] = FEEDFORWARD[0]


def _base(value):
    p = _point(value, "the robot base")
    if len(p) != 3 or p[2] != 0.0:
        raise ValueError(f"the robot base is a 3-D point on the table (z = 0), got {_show(value)}")
    return p


def _vec3(value, what="3 numbers (world x, y, z)"):
    p = _point(value, what)
    if len(p) != 3:
        raise ValueError(f"expected {what}, got {_show(value)}")
    return p


def _axis(value):
    """A unit vector along a world axis: the controller's stiffness is a diagonal in world axes (docs/robot.md)."""
    p, norm = _vec3(value), sum(v * v for v in value) ** 0.5
    if abs(norm - 1.0) > 1e-9 or sorted(abs(v) for v in p) != [0.0, 0.0, 1.0]:
        raise ValueError(f"must be a unit vector along a world axis (the arm's stiffness is a diagonal in world "
                         f"axes), got {_show(value)} (norm {norm:.6g})")
    return p


_VEC3 = Annotated[list, PlainValidator(_vec3), WithJsonSchema({"type": "array", "items": _NUMBER, "minItems": 3,
                                                               "maxItems": 3})]
_AXIS = Annotated[list, PlainValidator(_axis), WithJsonSchema({"type": "array", "items": _NUMBER, "minItems": 3,
                                                               "maxItems": 3})]


class PlaneSection(_Strict):
    """``task.arm.plane``: a 2-D task in the arm's world, ``world = origin + u e_u + v e_v`` (m), the normal axis
    held at ``k_normal`` (N/m); ``e_u``, ``e_v`` along two different world axes."""

    origin: _VEC3 = list(PANDA_PLANE["origin"])
    e_u: _AXIS = list(PANDA_PLANE["e_u"])
    e_v: _AXIS = list(PANDA_PLANE["e_v"])
    k_normal: PositiveFloat = PANDA_PLANE["k_normal"]

    @model_validator(mode="after")
    def _orthogonal(self):
        if sum(a * b for a, b in zip(self.e_u, self.e_v)) != 0.0:
            raise ValueError(f"e_u and e_v must be orthogonal, got e_u {self.e_u}, e_v {self.e_v}")
        return self


class ArmSection(_Strict):
    """``task.arm``: the simulated Panda of ``task.rollouts = "panda"`` (dspolicy.robot.ArmExecutor, docs/robot.md)."""

    #: the robot base, world (task) coordinates, on the table (z = 0); the defaults: dspolicy.scenes.DEFAULT_ARM
    base: Annotated[list, PlainValidator(_base), WithJsonSchema(_POINT)] = list(DEFAULT_ARM["base"])
    #: the controller's translational stiffness (N/m)
    k_p: PositiveFloat = DEFAULT_ARM["k_p"]
    #: the start ramp's acceleration (m/s^2; None: no ramp), Franka's Cartesian limit by default
    max_acceleration: PositiveFloat | None = DEFAULT_ARM["max_acceleration"]
    #: a 2-D task's plane in the world (filled in with the defaults for a 2-D task; None: a 3-D task, whose
    #: coordinates are the world's)
    plane: PlaneSection | None = None


class TaskSection(_Strict):
    """``[task]``: where the policy starts, for how long, and what it must do."""

    starts: Starts = "demos"
    dt: PositiveFloat = 0.01
    #: None: derived from the imitated DS's arrival time after the fit (dspolicy.improve.config.Task.fit)
    n_steps: PositiveInt | None = None
    via_points: Points = []
    obstacles: Obstacles = []
    success: Success = Success()
    test_starts: Annotated[Any, PlainValidator(lambda v: None if v is None else _starts(v)),
                           WithJsonSchema({"anyOf": [_STARTS_SCHEMA, {"type": "null"}]})] = None
    impedance: Impedance | None = None
    tool_spheres: Points | None = None
    #: where the rollouts of the improvement run: the model (the policy's own path, a point or the tool spheres)
    #: or the simulated Panda (dspolicy.improve.executed, docs/robot.md)
    rollouts: Literal["model", "panda"] = "model"
    #: the arm's settings with rollouts = "panda" (filled in with the defaults); None otherwise
    arm: ArmSection | None = None


class CostSection(_Strict):
    """``[cost]``: the weights of the cost components (14), (62), (63); unset ones keep their defaults."""

    terminal: NonNegFloat | None = None
    via_point: NonNegFloat | None = None
    acceleration: NonNegFloat | None = None
    velocity: NonNegFloat | None = None
    control: NonNegFloat | None = None
    collision: NonNegFloat | None = None
    imitation: NonNegFloat | None = None
    collision_penalty: PositiveFloat | None = None
    stiffness: NonNegFloat | None = None
    #: true: every component divided by the task's own scale of it (dspolicy.improve.costs.cost_scales)
    normalize: bool = True


class OptimizerSection(_Strict):
    """``[optimizer]``: the updater and its exploration."""

    name: Literal[OPTIMIZERS] = "xnes"
    exploration: Literal[EXPLORATION] = "chart"
    sigma0: PositiveFloat = 0.1
    sigma0_stiffness: PositiveFloat = 0.5
    popsize: Annotated[int, Field(ge=2, le=MAX_INT)] = 10
    updates: PositiveInt = 200
    seed: NonNegInt = 0
    #: restarts with a doubled population when the run stalls without success, within updates x popsize rollouts
    restarts: NonNegInt = 4
    #: the obstacles grow from the initial path's depth in them to full size over this fraction of the updates
    #: of each restart (0: full size from the start, the paper's method)
    obstacle_growth: Annotated[float, Field(ge=0.0, le=1.0)] = 0.1
    #: the result's policy: the best mean seen (a success first, then the lower cost), or the final mean
    #: (Algorithm 1; after restarts the best of the restarts' final means)
    result: Literal["best", "final"] = "best"
    #: the policy's speed: the imitated DS's (the search sets only the direction of motion), or the field's own
    #: (free, the paper's method); docs/method.md, section 3.10
    speed: Literal[SPEEDS] = "imitated"
    #: a local component, shut at theta0, at each via-point and obstacle: its standard deviation as a fraction of
    #: the workspace diagonal (0: none, the paper's method); docs/method.md, section 3.11
    local_width: Annotated[float, Field(ge=0.0, le=1.0)] = 0.05


class LimitsSection(_Strict):
    """``[limits]``: the size limits of :mod:`dspolicy.limits`, raised for a big run."""

    memory_gib: PositiveFloat = MEMORY_BYTES / GIB
    rollout_steps: PositiveFloat = float(ROLLOUT_STEPS)


def _address(value):
    if value is not None and (not isinstance(value, str) or not value.strip()):
        raise ValueError(f"expected the address of a Dask scheduler, like tcp://host:8786, or none, got {_show(value)}")
    return None if value is None else value.strip()


class RunSection(_Strict):
    """``[run]``: where the sweeps run their jobs; nothing here changes a result (not in the config hash)."""

    #: a running Dask scheduler for compare and suite (docs/cluster.md); --scheduler wins, $DSPOLICY_SCHEDULER loses
    scheduler: Annotated[Any, PlainValidator(_address),
                         WithJsonSchema({"anyOf": [{"type": "string", "minLength": 1}, {"type": "null"}]})] = None


class TaskConfig(_Strict):
    """A whole task config."""

    model: ModelSection
    task: TaskSection = TaskSection()
    cost: CostSection = CostSection()
    optimizer: OptimizerSection = OptimizerSection()
    limits: LimitsSection = LimitsSection()
    run: RunSection = RunSection()


# --- the validation path ----------------------------------------------------------------------

def _location(loc):
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-plain", "function-after", "function-before"):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _did_you_mean(loc):
    """``"; did you mean 'via_points'?"`` for an unknown key close to a field of its own table, else ``""``."""
    cls = TaskConfig
    for part in loc[:-1]:  # the table that holds the key: sections and sub-tables only
        field = cls.model_fields.get(part) if isinstance(part, str) else None
        sub = getattr(field, "annotation", None) if field is not None else None
        if not (isinstance(sub, type) and issubclass(sub, _Strict)):
            return ""
        cls = sub
    close = difflib.get_close_matches(str(loc[-1]), list(cls.model_fields), n=1, cutoff=0.75) if loc else []
    return f"; did you mean '{close[0]}'?" if close else ""


def _first_error(exc):
    """One line for the first error of a pydantic ``ValidationError``: ``field: problem, got value``."""
    errors = exc.errors(include_url=False)
    # a typo is the likely cause of a missing field: name the unknown key first
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    where = _location(err["loc"])
    msg = err["msg"]
    if err["type"] == "value_error":
        msg = msg.removeprefix("Value error, ")
        if msg.startswith(("[", ".")):  # a path inside the field: task.via_points[1]: ...
            return f"{where}{msg}"
    else:
        if err["type"] == "extra_forbidden":
            msg = "unknown field" + _did_you_mean(err["loc"])
        elif err["type"] in ("model_type", "dict_type"):
            msg = f"must be a table, got {_show(err.get('input'))}"
        elif err["type"] == "missing":
            msg = "required"
        else:
            msg = msg[0].lower() + msg[1:]
        if err["type"] not in ("missing", "extra_forbidden", "model_type", "dict_type"):
            msg += f", got {_show(err.get('input'))}"
    return f"{where}: {msg}" if where else msg


def validate_config(doc):
    """Check a task config and fill in its defaults.

    Parameters
    ----------
    doc : dict
        The config, as read from TOML or JSON or built in Python.

    Returns
    -------
    dict
        The resolved config: every section and field, defaults filled in.

    Raises
    ------
    ConfigError
        Naming the first bad field, its value and what is valid.
    """
    if not isinstance(doc, dict):
        raise ConfigError(f"a task config must be a table (a JSON object) with sections {list(SECTIONS)}, "
                          f"got a {type(doc).__name__}")
    unknown = [k for k in doc if k not in SECTIONS]
    if unknown:
        raise ConfigError(f"unknown config section {unknown[0]!r}; expected some of {list(SECTIONS)}")
    for name, section in doc.items():
        if not isinstance(section, dict):
            raise ConfigError(f"{name}: must be a table, got {_show(section)}")
    if "model" not in doc:
        raise ConfigError("model: required (model.source = data to fit, or model.path = a saved model)")
    try:
        cfg = TaskConfig.model_validate(doc)
    except ValidationError as exc:
        raise ConfigError(_first_error(exc)) from None
    except RecursionError:
        raise ConfigError("the config is nested too deeply") from None
    return cfg.model_dump()


def json_schema():
    """The JSON Schema of a task config (a dict)."""
    schema = TaskConfig.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "dspolicy task config"
    return schema


if __name__ == "__main__":  # python -m dspolicy.improve.schema > docs/config.schema.json
    sys.stdout.write(json.dumps(json_schema(), indent=1, sort_keys=True) + "\n")
