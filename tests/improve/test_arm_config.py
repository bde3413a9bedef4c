"""``task.rollouts`` and ``task.arm`` (dspolicy.improve.schema, config, task): defaults, hashes, refusals.

Without MuJoCo: the arm itself is tested in tests/robot/test_arm_rollouts.py.
"""

from __future__ import annotations

import json
import os

import pytest

from dspolicy.improve.config import build_task, prepare_task, resolve_config
from dspolicy.improve.presets import preset
from dspolicy.improve.schema import ConfigError, config_hash
from dspolicy.improve.suite import load_suite

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUCKET_MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")


def tiny_bucket_doc():
    doc = preset("bucket")
    doc["model"] = {"path": BUCKET_MODEL}
    doc["task"].update(starts=[[0.15, 0.0, 0.3]], n_steps=20, test_starts=None, rollouts="panda")
    doc["optimizer"].update(popsize=3, updates=1)
    return doc


def test_the_presets_keep_their_hash_and_panda_is_another_run():
    # the hashes of the presets before task.rollouts existed (the tree before this key)
    old = {"bucket": "6e85ceaab652baae9ae3b70fa6a61118ddbdae453b8b811623649a82beedb058",
           "stiffness": "13d0936a48eda2c755a8d7d708fc48bcc60fd54435eee42380bf936334108dbd",
           "viapoint": "571cb630f4311bb366f157b7b702066f8f66bb9d800118c8588ddab99abbb0b4"}
    for name, h in old.items():
        assert config_hash(resolve_config(preset(name))) == h
        doc = preset(name)
        doc["task"]["rollouts"] = "model"
        assert config_hash(resolve_config(doc)) == h
    doc = preset("bucket")
    doc["task"]["rollouts"] = "panda"
    cfg = resolve_config(doc)
    assert cfg["task"]["arm"] == {"base": [-0.25, 0.0, 0.0], "k_p": 1000.0, "max_acceleration": 13.0, "plane": None}
    assert config_hash(cfg) != old["bucket"]
    # the hash of the bucket on the arm before task.arm.plane existed (a 3-D task has no plane)
    assert config_hash(cfg) == "d8cf69e795d8344a646fe1aa9626f99f74a21b0f4a5678a43862e40e22134a76"
    assert config_hash(prepare_task(doc).config) == config_hash(cfg)
    doc["task"]["arm"] = {"k_p": 800.0}
    assert config_hash(resolve_config(doc)) != config_hash(cfg)


@pytest.mark.parametrize("change, message", [
    ({"arm": {"k_p": 500.0}}, "task.arm: only with task.rollouts = 'panda'"),
    ({"rollouts": "panda", "obstacles": [{"type": "sphere", "center": [0.5, 0, 0.2], "radius": 0.1}]},
     "task.obstacles"),
    ({"rollouts": "arm"}, "task.rollouts"),
    ({"rollouts": "panda", "arm": {"base": [0.0, 0.0, 0.1]}}, "task.arm.base"),
])
def test_bad_arm_settings_are_refused_naming_the_field(change, message):
    doc = preset("bucket")
    doc["task"].update(change)
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        resolve_config(doc)


def test_panda_rollouts_need_an_attached_arm_and_a_3d_model():
    doc = preset("viapoint")
    doc["task"]["rollouts"] = "panda"
    with pytest.raises(ConfigError, match="2-D model only for the stiffness task"):
        prepare_task(doc)
    task = build_task(tiny_bucket_doc())
    with pytest.raises(ConfigError, match="no arm attached"):
        task.make_rollouts(task.make_policy("paper"))
    assert task.make_rollouts(task.make_policy("paper"), obstacles=False).__class__.__name__ == "Rollouts"


def test_user_costs_and_the_suite_refuse_arm_rollouts(tmp_path):
    doc = tiny_bucket_doc()
    with pytest.raises(ConfigError, match="user_costs: the arm's rollouts"):
        prepare_task(doc, user_costs={"height": lambda x, t: x[..., 2]})
    (tmp_path / "arm.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="the suite runs model rollouts only"):
        load_suite(tmp_path)


# --- the stiffness task on the arm: task.arm.plane ------------------------------------------------------------

def stiffness_on_arm(**arm):
    doc = preset("stiffness")
    doc["task"]["rollouts"] = "panda"
    if arm:
        doc["task"]["arm"] = arm
    return doc


def test_a_2d_stiffness_task_gets_the_default_plane_and_its_own_hash():
    task = prepare_task(stiffness_on_arm())
    plane = task.config["task"]["arm"]["plane"]
    assert plane == {"origin": [0.15, 0.235, 0.25], "e_u": [0.0, 1.0, 0.0], "e_v": [1.0, 0.0, 0.0], "k_normal": 1000.0}
    h = task.config_hash
    assert h != config_hash(resolve_config(preset("stiffness")))
    # the defaults written out are the same run; another plane is another run
    assert prepare_task(stiffness_on_arm(plane=dict(plane))).config_hash == h
    other = prepare_task(stiffness_on_arm(plane={"origin": [0.15, 0.2, 0.3]}))
    assert other.config_hash != h and other.config["task"]["arm"]["plane"]["e_u"] == [0.0, 1.0, 0.0]


@pytest.mark.parametrize("plane, message", [
    ({"e_u": [0.0, 2.0, 0.0]}, r"task\.arm\.plane\.e_u: must be a unit vector along a world axis.*norm 2"),
    ({"e_v": [0.6, 0.8, 0.0]}, r"task\.arm\.plane\.e_v: must be a unit vector along a world axis"),
    ({"e_u": [1.0, 0.0, 0.0]}, r"task\.arm\.plane: e_u and e_v must be orthogonal, got e_u \[1\.0, 0\.0, 0\.0\]"),
    ({"origin": [0.1, 0.2]}, r"task\.arm\.plane\.origin: expected 3 numbers"),
    ({"k_normal": -5.0}, r"task\.arm\.plane\.k_normal: .*greater than 0, got -5"),
    ({"normal": [0, 0, 1]}, r"task\.arm\.plane\.normal: unknown field"),
])
def test_bad_planes_are_refused_naming_the_field(plane, message):
    with pytest.raises(ConfigError, match=message):
        resolve_config(stiffness_on_arm(plane=plane))


def test_the_arm_refuses_what_it_cannot_run_of_the_stiffness_task():
    doc = preset("bucket")
    doc["task"].update(rollouts="panda", arm={"plane": {}})
    with pytest.raises(ConfigError, match=r"task\.arm\.plane: only for a 2-D task"):
        prepare_task(doc)
    doc = stiffness_on_arm()
    doc["task"]["dt"] = 0.002
    with pytest.raises(ConfigError, match=r"task\.dt: .*arm's 0\.001 s step; got 0\.002"):
        resolve_config(doc)
    doc = stiffness_on_arm()
    doc["task"]["impedance"]["feedforward"] = "acceleration"
    with pytest.raises(ConfigError, match=r"task\.impedance\.feedforward"):
        resolve_config(doc)
    doc = stiffness_on_arm()
    doc["task"]["impedance"]["force"] = {"type": "sine", "amplitude": [0.0, 8.0], "frequency": 1.0}
    with pytest.raises(ConfigError, match=r"task\.impedance\.force: on the arm .*constant.*\['sine'\]"):
        resolve_config(doc)

def test_the_arms_defaults_have_one_home():
    """task.arm's defaults are dspolicy.scenes.DEFAULT_ARM, which the arm executor's defaults also take."""
    from dspolicy.scenes import DEFAULT_ARM

    doc = tiny_bucket_doc()
    doc["task"].pop("arm", None)
    assert resolve_config(doc)["task"]["arm"] == {**DEFAULT_ARM, "plane": None}  # a 3-D task: no plane
    assert DEFAULT_ARM == {"base": [-0.25, 0.0, 0.0], "k_p": 1000.0, "max_acceleration": 13.0}
