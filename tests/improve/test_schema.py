"""The task-config schema: the JSON Schema in docs/ is current and true, and random configs never crash.

The fuzz test throws random JSON documents at :func:`build_task`: each gives a
valid task (or reaches the fit, which is patched out) or a ``ConfigError``,
never another exception, in bounded time.  Whatever the validator accepts,
the published JSON Schema (checked by the independent ``jsonschema``
package) accepts too.
"""

from __future__ import annotations

import copy
import json
import math
import pathlib

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from improve_support import FitReached, saved_hand_model, small_config

from dspolicy.improve import config as config_module
from dspolicy.improve import preset
from dspolicy.improve.config import ConfigError, Task, build_task
from dspolicy.improve.presets import PRESETS
from dspolicy.improve.schema import config_differences, config_hash, json_schema, validate_config
from dspolicy.learn import StableDS

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCHEMA_FILE = ROOT / "docs" / "config.schema.json"


def _no_fit(self, *args, **kwargs):
    raise FitReached


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return saved_hand_model(tmp_path_factory.mktemp("model"))


def test_the_schema_in_docs_is_current():
    # regenerate with: python -m dspolicy.improve.schema > docs/config.schema.json
    assert json.loads(SCHEMA_FILE.read_text(encoding="utf-8")) == json_schema()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_and_examples_satisfy_the_published_schema(name):
    jsonschema.validate(PRESETS[name], json_schema())
    example = ROOT / "examples" / f"{name}.toml"
    if example.exists():
        import tomllib

        jsonschema.validate(tomllib.loads(example.read_text(encoding="utf-8")), json_schema())


@pytest.mark.parametrize("section, change", [
    ("task", {"n_steps": True}), ("optimizer", {"popsize": "10"}), ("optimizer", {"popsize": 10.7}),
    ("model", {"n_components": 2.5}), ("cost", {"terminal": True}), ("task", {"dt": "0.01"}),
    ("optimizer", {"name": "adam"}), ("task", {"via_points": [[1.0, "x"]]}), ("model", {"extra": 1}),
    ("run", {"scheduler": 8786}), ("run", {"scheduler": ""}), ("run", {"jobs": 2}),
])
def test_published_schema_and_validator_both_refuse(section, change):
    doc = copy.deepcopy(preset("viapoint"))
    doc.setdefault(section, {}).update(change)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, json_schema())
    with pytest.raises(ConfigError, match=f"{section}.{next(iter(change))}"):
        validate_config(doc)


def test_resolved_config_has_every_field_and_a_stable_hash():
    cfg = validate_config({"model": {"source": "lasa:Sine"}})
    assert set(cfg) == {"model", "task", "cost", "optimizer", "limits", "run"}
    assert cfg["run"] == {"scheduler": None}
    assert cfg["optimizer"] == {"name": "xnes", "exploration": "chart", "sigma0": 0.1, "sigma0_stiffness": 0.5,
                                "popsize": 10, "updates": 200, "seed": 0, "restarts": 4,
                                "obstacle_growth": 0.1, "result": "best", "speed": "imitated",
                                "local_width": 0.05}
    assert cfg["task"]["n_steps"] is None and cfg["cost"]["normalize"] is True  # derived after the fit
    assert cfg["task"]["success"] == {"via_point_tol": 0.01, "goal_tol": 0.01, "via_point_tol_abs": None,
                                      "goal_tol_abs": None}
    # defaults written out or left implicit are the same config; updates and limits are not part of the identity
    explicit = validate_config({"model": {"source": "lasa:Sine", "n_components": 5}, "task": {"dt": 0.01}})
    assert config_hash(cfg) == config_hash(explicit)
    more = validate_config({"model": {"source": "lasa:Sine"}, "optimizer": {"updates": 500},
                            "limits": {"memory_gib": 16}, "run": {"scheduler": " tcp://head:8786 "}})
    assert more["run"]["scheduler"] == "tcp://head:8786"
    assert config_hash(more) == config_hash(cfg)  # nor is the scheduler
    # model.max_components at its default is a run made before it existed (whose saved config lacks it)
    old = {**cfg, "model": {k: v for k, v in cfg["model"].items() if k != "max_components"}}
    assert cfg["model"]["max_components"] == 10 and config_hash(old) == config_hash(cfg)
    capped = validate_config({"model": {"source": "lasa:Sine", "n_components": "bic", "max_components": 12}})
    assert config_hash(capped) != config_hash(validate_config({"model": {"source": "lasa:Sine", "n_components": "bic"}}))
    for change in ({"task": {"n_steps": 999}}, {"optimizer": {"seed": 1}}, {"cost": {"terminal": 2.0}},
                   {"task": {"via_points": [[1.0, 2.0]]}}, {"optimizer": {"result": "final"}},
                   {"optimizer": {"speed": "free"}}):
        assert config_hash(validate_config({"model": {"source": "lasa:Sine"}, **change})) != config_hash(cfg)


# --- fuzzing ------------------------------------------------------------------------------------

_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.integers(1, 50), st.floats(1e-3, 10.0),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                     st.sampled_from(["demos", "bic", "xnes", "paper", "sphere", "mse", "unit", "lasa:Sine"]))
_json = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                     max_leaves=12)

_FIELDS = {
    "model": ["source", "path", "n_components", "objective", "subsample", "demos", "eps", "random_state", "scale",
              "lyapunov", "max_samples", "max_components"],
    "task": ["starts", "dt", "n_steps", "via_points", "obstacles", "success", "test_starts", "impedance",
             "tool_spheres"],
    "cost": ["terminal", "via_point", "acceleration", "velocity", "control", "collision", "collision_penalty",
             "stiffness"],
    "optimizer": ["name", "exploration", "sigma0", "sigma0_stiffness", "popsize", "updates", "seed"],
    "limits": ["memory_gib", "rollout_steps"],
}
_mutation = st.tuples(st.sampled_from(sorted(_FIELDS)), st.data())


def _check_outcome(doc):
    try:
        task = build_task(doc)
    except (ConfigError, FitReached):
        return
    assert isinstance(task, Task)
    assert math.isfinite(task.config["task"]["dt"]) and task.n_steps >= 1  # given, or derived after the fit
    assert task.config["task"]["n_steps"] in (None, task.n_steps)
    # what the validator accepts, the published schema accepts
    jsonschema.validate(json.loads(json.dumps(doc, allow_nan=True)), json_schema())


@settings(max_examples=150, deadline=3000, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(doc=_json)
def test_fuzz_whole_documents(doc, monkeypatch):
    monkeypatch.setattr(StableDS, "fit", _no_fit)
    _check_outcome(doc)


@settings(max_examples=300, deadline=3000, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(mutations=st.lists(st.tuples(st.sampled_from(sorted(_FIELDS)), st.integers(0, 8), _json), min_size=1,
                          max_size=3),
       base=st.sampled_from(["small", "viapoint", "stiffness", "bucket"]))
def test_fuzz_one_field_at_a_time(mutations, base, monkeypatch, model_path):
    monkeypatch.setattr(StableDS, "fit", _no_fit)
    assert config_module.StableDS is StableDS
    doc = small_config(model_path) if base == "small" else preset(base)
    for section, i, value in mutations:
        names = _FIELDS[section]
        doc.setdefault(section, {})[names[i % len(names)]] = value
    _check_outcome(doc)


@pytest.mark.parametrize("section, key, hint", [
    ("task", "via_point", "via_points"),   # a field of [cost] too: the hint comes from the key's own table
    ("cost", "imitaton", "imitation"),
    ("model", "n_component", "n_components"),
])
def test_an_unknown_key_close_to_a_field_of_its_table_gets_a_hint(section, key, hint):
    doc = {"model": {"source": "lasa:Sine"}, "task": {"starts": "demos"}}
    doc.setdefault(section, {})[key] = 1
    with pytest.raises(ConfigError, match=rf"^{section}\.{key}: unknown field; did you mean '{hint}'\?$"):
        validate_config(doc)


def test_an_unknown_key_far_from_every_field_gets_no_hint():
    with pytest.raises(ConfigError, match=r"^task\.zzz: unknown field$"):
        validate_config({"model": {"source": "lasa:Sine"}, "task": {"starts": "demos", "zzz": 1}})


@pytest.mark.parametrize("value, message", [
    (0, "model.n_components: must be a positive integer or 'bic', got 0"),
    (-3, "model.n_components: must be a positive integer or 'bic', got -3"),
    (2**63, f"model.n_components: must be a positive integer (at most 2**63 - 1) or 'bic', got {2**63}"),
    ("BIC", "model.n_components: must be a positive integer or 'bic', got 'BIC'"),
])
def test_n_components_errors_say_what_is_allowed(value, message):
    with pytest.raises(ConfigError) as info:
        validate_config({"model": {"source": "lasa:Sine", "n_components": value}})
    assert str(info.value) == message


def test_config_differences_name_what_makes_another_run():
    base = validate_config({"model": {"source": "lasa:Sine"}})
    other = validate_config({"model": {"source": "lasa:Sine"}, "task": {"n_steps": 700},
                             "optimizer": {"updates": 5, "speed": "free"}, "limits": {"memory_gib": 8},
                             "run": {"scheduler": "tcp://head:8786"}})
    assert config_differences(base, other) == ['optimizer.speed: "imitated" -> "free"', "task.n_steps: unset -> 700"]
    assert config_differences(base, base) == []
