"""Tests of dspolicy.improve.config: the task schema, its validation, starts, and ``Task``.

Every config error must be found before the model is fitted: in this module
``StableDS.fit`` is replaced by a function that raises ``FitReached``, so an error case
passes only with a ``ConfigError`` naming the field and no fit, and a valid preset is shown
to be valid by reaching the fit.  Tasks that need a model use a saved hand-built one
(``model.path``), which is loaded, not fitted.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from improve_support import FitReached, hand_model, saved_hand_model, small_config

from dspolicy.data import load_lasa
from dspolicy.exceptions import DSPolicyError
from dspolicy.improve import ConfigError, build_task, load_config, preset
from dspolicy.improve import config as config_module
from dspolicy.improve.impedance import ImpedanceRollouts
from dspolicy.improve.obstacles import Bucket, Sphere
from dspolicy.improve.rollout import Rollouts
from dspolicy.learn.stable import StableDS
from dspolicy.scenes import BUCKET


@pytest.fixture(autouse=True)
def no_fit(monkeypatch):
    """Every test here runs without fitting; the list records the fit attempts."""
    calls = []

    def fit(self, *args, **kwargs):
        calls.append(self)
        raise FitReached

    monkeypatch.setattr(StableDS, "fit", fit)
    assert config_module.StableDS is StableDS  # the class that build_task fits
    return calls


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return saved_hand_model(tmp_path_factory.mktemp("model"))


def _with(doc, section, **kw):
    doc = copy.deepcopy(doc)
    doc[section].update(kw)
    return doc


def _fails(doc, field, no_fit):
    """``build_task(doc)`` raises a ConfigError whose message holds ``field`` (or each of a tuple), unfitted."""
    with pytest.raises(ConfigError) as err:
        build_task(doc)
    for part in (field,) if isinstance(field, str) else field:
        assert part in str(err.value)
    assert no_fit == []


#: the starts of the viapoint preset: the first samples of LASA Sine demos 0-3, subsampled by 2
SINE_STARTS = load_lasa("Sine").subsample(2).select([0, 1, 2, 3]).positions[:, 0]


@pytest.mark.parametrize("section, change, field", [
    # optimizer
    ("optimizer", {"name": "sgd"}, "optimizer.name"),
    ("optimizer", {"exploration": "wild"}, "optimizer.exploration"),
    ("optimizer", {"popsize": 1}, "optimizer.popsize"),
    ("optimizer", {"popsize": "ten"}, "optimizer.popsize"),
    ("optimizer", {"updates": 0}, "optimizer.updates"),
    ("optimizer", {"updates": 2.5}, "optimizer.updates"),
    ("optimizer", {"updates": True}, "optimizer.updates"),
    ("optimizer", {"seed": -1}, "optimizer.seed"),
    ("optimizer", {"sigma0": 0.0}, "optimizer.sigma0"),
    ("optimizer", {"sigma0": float("nan")}, "optimizer.sigma0"),
    ("optimizer", {"sigma0_stiffness": -1.0}, "optimizer.sigma0_stiffness"),
    ("optimizer", {"lr": 0.1}, "optimizer.lr"),
    # cost
    ("cost", {"via_point": -1.0}, "cost.via_point"),
    ("cost", {"terminal": "x"}, "cost.terminal"),
    ("cost", {"jerk": 1.0}, "cost.jerk: unknown field"),
    ("cost", {"stiffness": 1e-3}, "cost.stiffness"),  # without task.impedance
    # task numbers
    ("task", {"dt": -0.01}, "task.dt"),
    ("task", {"dt": "fast"}, "task.dt"),
    ("task", {"n_steps": 0}, "task.n_steps"),
    ("task", {"n_steps": 10.5}, "task.n_steps"),
    ("task", {"success": "yes"}, "task.success"),
    ("task", {"success": {"tol": 0.1}}, "task.success.tol"),
    ("task", {"success": {"goal_tol": -1.0}}, "task.success.goal_tol"),
    ("task", {"horizon_s": 3}, "task.horizon_s"),
    # model
    ("model", {"path": "model.json"}, "exactly one of model.source"),
    ("model", {"source": None}, "exactly one of model.source"),
    ("model", {"n_components": 0}, "model.n_components"),
    ("model", {"n_components": "many"}, "model.n_components"),
    ("model", {"objective": "foo"}, "model.objective"),
    ("model", {"eps": 0.0}, "model.eps"),
    ("model", {"subsample": 0}, "model.subsample"),
    ("model", {"random_state": -1}, "model.random_state"),
    ("model", {"scale": 0.0}, "model.scale"),
    ("model", {"demos": [9]}, "model.demos"),
    ("model", {"demos": []}, "model.demos"),
    # via-points
    ("task", {"via_points": [[1.0, 2.0, 3.0]]}, "task.via_points[0]"),
    ("task", {"via_points": [[1.0, 2.0], [3.0]]}, "task.via_points"),
    ("task", {"via_points": [[0.0, float("nan")]]}, "task.via_points"),
    ("task", {"via_points": "abc"}, "task.via_points"),
    # obstacles
    ("task", {"obstacles": [{"type": "sphere", "center": [0.0, 0.0], "radius": 1.0}]},
     ("task.obstacles: obstacle 0 (sphere) contains the", "goal")),
    ("task", {"obstacles": [{"type": "box", "center": SINE_STARTS[2].tolist(), "half_sizes": [0.2, 0.2]}]},
     "obstacle 0 (box) contains the start 2"),
    ("task", {"test_starts": [[10.0, 10.0]], "obstacles": [{"type": "sphere", "center": [10.0, 10.0], "radius": 1}]},
     "contains the test start 0"),
    ("task", {"obstacles": [{"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 1.0}]},
     "task.obstacles: obstacle 0: sphere: center has 3 entries"),
    ("task", {"obstacles": [{"type": "cone", "center": [5.0, 5.0]}]}, "task.obstacles: obstacle 0: unknown"),
    ("task", {"obstacles": [{"type": "sphere", "center": [5.0, 5.0], "radius": -1.0}]}, "task.obstacles"),
    # starts
    ("task", {"starts": [[1.0, 2.0, 3.0]]}, "task.starts[0]"),
    ("task", {"starts": []}, "task.starts: at least one start"),
    ("task", {"starts": "first"}, "task.starts"),
    ("task", {"starts": {"random": 0, "low": [0, 0], "high": [1, 1]}}, "task.starts.random"),
    ("task", {"starts": {"random": 3, "low": [0, 0], "high": [0, 1]}}, "task.starts: low and high"),
    ("task", {"starts": {"random": 3, "low": [0, 0, 0], "high": [1, 1, 1]}}, "task.starts.low[0]"),
    ("task", {"starts": {"random": 3, "lo": [0, 0], "high": [1, 1]}}, "task.starts.lo: unknown field"),
    ("task", {"starts": ["demos", [1.0, 2.0, 3.0]]}, "task.starts[1]"),
    ("task", {"test_starts": [[1.0]]}, "task.test_starts[0]"),
    # tool spheres
    ("task", {"tool_spheres": [[0.0, 0.0]]}, "task.tool_spheres"),
    ("task", {"tool_spheres": [[0.0, 0.0, -0.1]]}, "task.tool_spheres"),
])
def test_bad_configs_fail_naming_the_field_without_fitting(section, change, field, no_fit):
    _fails(_with(preset("viapoint"), section, **change), field, no_fit)


@pytest.mark.parametrize("change, field", [
    ({"k_bounds": [0.0, 100.0]}, "task.impedance.k_bounds"),
    ({"k_bounds": [500.0, 100.0]}, "task.impedance.k_bounds"),
    ({"k_bounds": "stiff"}, "task.impedance.k_bounds"),
    ({"force": [0.0, 8.0, 1.0]}, "task.impedance.force"),
    ({"stiff": 1}, "task.impedance.stiff: unknown field"),
])
def test_bad_impedance_configs_name_the_field(change, field, no_fit):
    doc = preset("stiffness")
    doc["task"]["impedance"].update(change)
    _fails(doc, field, no_fit)


def test_impedance_section_shape_and_the_stiffness_weight(no_fit):
    doc = preset("stiffness")
    del doc["task"]["impedance"]["k_bounds"]
    _fails(doc, "task.impedance.k_bounds: required", no_fit)
    _fails(_with(preset("stiffness"), "task", impedance="yes"), "task.impedance: must be a table", no_fit)
    _fails(_with(preset("stiffness"), "cost", stiffness=-1.0), "cost.stiffness", no_fit)
    _fails(_with(preset("stiffness"), "task", tool_spheres=[[0.0, 0.0, 0.0]]), "task.tool_spheres", no_fit)


@pytest.mark.parametrize("change", [{"mass": -1.0}, {"damping": "critical"}, {"feedforward": "jerk"},
                                    {"k0": 1e5}, {"force": {"type": "magnet"}}])
def test_bad_impedance_settings_are_config_errors(change, no_fit):
    doc = preset("stiffness")
    doc["task"]["impedance"].update(change)
    _fails(doc, f"task.impedance.{next(iter(change))}", no_fit)


@pytest.mark.parametrize("seed", ["abc", -1])
def test_bad_random_start_seed_is_a_config_error(seed, no_fit):
    doc = _with(preset("viapoint"), "task", starts={"random": 3, "low": [0, 0], "high": [1, 1], "seed": seed})
    _fails(doc, "task.starts.seed", no_fit)


def test_bucket_tool_spheres_are_checked_against_the_starts_and_the_goal(no_fit):
    doc = preset("bucket")
    _fails(_with(doc, "task", tool_spheres=[[0.0, 0.0, 0.1]]), "task.tool_spheres", no_fit)
    # a start where the point is free but the hand would overlap the bucket rim is refused
    start = [0.5 + 0.15 + 0.005 + 0.02, 0.0, 0.05]  # 2 cm outside the wall, 5 cm up
    assert not Bucket.from_dict(BUCKET).contains(start)
    _fails(_with(doc, "task", starts=[start]), "contains the start 0 (with the tool spheres)", no_fit)
    # the same start without the hand model only reaches the fit
    with pytest.raises(FitReached):
        build_task(_with(doc, "task", starts=[start], tool_spheres=None))


def test_unknown_sections_and_non_tables_are_rejected(no_fit):
    _fails({**preset("viapoint"), "robot": {}}, "unknown config section 'robot'", no_fit)
    _fails({**preset("viapoint"), "task": 3}, "task: must be a table", no_fit)


def test_data_and_model_file_errors_come_before_the_fit(model_path, tmp_path, no_fit):
    with pytest.raises(DSPolicyError, match="Nope"):
        build_task(_with(preset("viapoint"), "model", source="lasa:Nope"))
    with pytest.raises(DSPolicyError, match="no such model file"):
        build_task(small_config(tmp_path / "missing.json"))
    from dspolicy import GMRDS
    m = hand_model()
    gmr = GMRDS.from_arrays(m.priors_, m.means_x_, m.covariances_x_, m.A_, m.attractor_, b=m.b_)
    gmr.save(tmp_path / "gmr.json")
    _fails(small_config(tmp_path / "gmr.json"), "model.path", no_fit)
    _fails(_with(small_config(model_path), "task", starts="demos"), "task.starts: 'demos' needs model.source",
           no_fit)
    assert no_fit == []


@pytest.mark.parametrize("name", ["viapoint", "bucket", "stiffness"])
def test_presets_pass_validation_and_reach_the_fit(name, no_fit):
    messages = []
    with pytest.raises(FitReached):
        build_task(preset(name), fit_progress=messages.append)
    assert len(no_fit) == 1
    est = no_fit[0]
    doc = preset(name)["model"]
    assert (est.n_components, est.objective, est.eps) == (doc["n_components"], doc["objective"], 1e-3)
    assert messages and f"K={doc['n_components']}" in messages[0]


# --------------------------------------------------------------------------
# a valid task: what it resolves to
# --------------------------------------------------------------------------

def test_task_from_a_saved_model(model_path, no_fit):
    doc = small_config(model_path, obstacles=[{"type": "sphere", "center": [-1.0, -1.0], "radius": 0.2}],
                       test_starts=[[0.8, 0.8]])
    task = build_task(doc)
    assert no_fit == []
    model = hand_model(d=2, K=3)
    np.testing.assert_array_equal(task.model.A_, model.A_)
    np.testing.assert_array_equal(task.starts, doc["task"]["starts"])
    np.testing.assert_array_equal(task.test_starts, [[0.8, 0.8]])
    np.testing.assert_array_equal(task.via_points, doc["task"]["via_points"])
    assert task.obstacles == (Sphere([-1.0, -1.0], 0.2),)
    assert task.d == 2 and task.demos is None and task.impedance is None
    assert task.weights.acceleration == 1e-3 and task.weights.terminal == 1.0
    assert task.tolerances() == (0.05, 0.05)  # the absolute tolerances
    # relative tolerances: fractions of the diagonal of the model's Gaussians (+- 2 std) and the goal;
    # the starts do not widen it
    rel = build_task(small_config(model_path, success={"via_point_tol": 0.02, "goal_tol": 0.1}))
    sd = np.array([np.sqrt(np.diag(c)) for c in model.covariances_x_])
    pts = np.vstack([model.means_x_ - 2 * sd, model.means_x_ + 2 * sd, model.attractor_[None]])
    diag = np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))
    assert rel.workspace_diagonal == pytest.approx(diag)
    np.testing.assert_allclose(rel.tolerances(), (0.02 * diag, 0.1 * diag))
    # the resolved config has every default
    assert task.config["optimizer"]["sigma0_stiffness"] == 0.5
    assert task.config["task"]["tool_spheres"] is None
    ro = task.make_rollouts(task.make_policy("paper"))
    assert isinstance(ro, Rollouts) and ro.obstacles == task.obstacles and ro.n_steps == 80 and ro.dt == 0.02
    assert task.make_rollouts(task.make_policy("chart"), task.test_starts).n_starts == 1


def test_task_with_impedance(model_path, no_fit):
    imp = {"k_bounds": [100.0, 3000.0], "k0": 500.0, "mass": 2.0, "damping": "mass", "force": [0.0, 8.0],
           "feedforward": "acceleration"}
    doc = small_config(model_path, impedance=imp, dt=0.001, n_steps=50)
    doc["cost"]["stiffness"] = 1e-4
    task = build_task(doc)
    pol = task.make_policy("paper", local_width=0.05)  # no local components: (60) has one entry per component
    assert pol.n_extra == 3 * 2 * 3 and pol.k_bounds == (100.0, 3000.0) and pol.n_local == 0
    ro = task.make_rollouts(pol)
    assert isinstance(ro, ImpedanceRollouts)
    assert (ro.mass, ro.damping, ro.feedforward, ro.stiffness_weight) == (2.0, "mass", "acceleration", 1e-4)
    assert task.stiffness_weight == 1e-4


def test_start_specs(model_path, monkeypatch, no_fit):
    spec = {"random": 4, "low": [-1.0, 0.0], "high": [1.0, 0.5], "seed": 3}
    task = build_task(small_config(model_path, starts=[[0.5, 0.5], spec]))
    expect = np.random.default_rng(3).uniform([-1.0, 0.0], [1.0, 0.5], size=(4, 2))
    np.testing.assert_array_equal(task.starts, np.vstack([[0.5, 0.5], expect]))
    # "demos": the first samples of the (subsampled, selected) demonstrations
    shown = {}

    def grab(self, demos):
        shown["demos"] = demos
        raise FitReached

    monkeypatch.setattr(StableDS, "fit", grab)
    with pytest.raises(FitReached):
        build_task(_with(preset("viapoint"), "task", starts=["demos", [1.0, 1.0]]))
    np.testing.assert_array_equal(shown["demos"].positions[:, 0], SINE_STARTS)


def test_load_config_toml_json_and_errors(tmp_path, no_fit):
    doc = {"model": {"source": "lasa:Sine"}, "task": {"n_steps": 10, "via_points": [[1.0, 2.0]]}}
    (tmp_path / "a.json").write_text(json.dumps(doc))
    assert load_config(tmp_path / "a.json") == doc
    (tmp_path / "a.toml").write_text('[model]\nsource = "lasa:Sine"\n[task]\nn_steps = 10\nvia_points = [[1.0, 2.0]]\n')
    assert load_config(tmp_path / "a.toml") == doc
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[model\n")
    with pytest.raises(ConfigError, match="cannot parse"):
        load_config(tmp_path / "bad.toml")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ConfigError, match="bad.json"):
        load_config(tmp_path / "bad.json")


def test_a_step_too_large_for_the_stiffest_gain_names_task_dt(no_fit):
    # the point mass on the stiffest spring oscillates at omega = sqrt(K_max / m); the
    # integrator needs dt omega <= 0.5, here 0.01 * sqrt(10000 / 1) = 1
    doc = preset("stiffness")
    doc["task"]["dt"] = 0.01
    doc["task"]["impedance"].update(k_bounds=[100.0, 10000.0], mass=1.0)
    _fails(doc, "task.dt: dt = 0.01 is too large for K_max = 10000.0", no_fit)
    # four times the mass halves omega: dt omega = 0.5 is accepted and the fit is reached
    doc["task"]["impedance"]["mass"] = 4.0
    with pytest.raises(FitReached):
        build_task(doc)
    assert len(no_fit) == 1


def test_a_via_point_inside_an_obstacle_or_far_from_the_data_is_refused_before_the_fit(no_fit):
    doc = _with(preset("viapoint"), "task", obstacles=[{"type": "sphere", "center": [-17.2, 6.4], "radius": 2.0}])
    _fails(doc, ("task.obstacles", "contains the via-point 1"), no_fit)
    # LASA Sine spans a box of diagonal 56.7 (mm): 500 is 456 beyond its right edge, 16.7 + 56.7 is just beyond
    far = _with(preset("viapoint"), "task", via_points=[[-26.7, 11.2], [500.0, 6.4]])
    _fails(far, ("task.via_points[1]", "[500.0, 6.4]", "diagonal of 56.7"), no_fit)
    demos = build_task_data_box()
    edge = demos[1][0] + 56.68 + 0.5
    _fails(_with(preset("viapoint"), "task", via_points=[[edge, 0.0]]), "task.via_points[0]", no_fit)
    with pytest.raises(FitReached):  # just inside one diagonal: accepted, and the fit is reached
        build_task(_with(preset("viapoint"), "task", via_points=[[demos[1][0] + 56.0, 0.0]]))


def build_task_data_box():
    """(low, high) of the viapoint preset's data (an independent computation from the loaded demonstrations)."""
    from dspolicy.data import load_demonstrations

    d = load_demonstrations("lasa:Sine").subsample(2).select([0, 1, 2, 3])
    X = np.concatenate([d.trajectory(i)[0] for i in range(d.n_demos)])
    return X.min(axis=0), X.max(axis=0)
