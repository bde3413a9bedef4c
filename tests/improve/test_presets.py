"""Tests of dspolicy.improve.presets: the built-in tasks of the paper's Section VI.

docs/method.md, section 7.  The fast tests check the configs themselves (the example files,
the scene constants, values derived from the data); the slow ones fit each preset once per
session and check what the experiment starts from: the imitated DS misses the via-points or
hits the bucket, and a few updates of the stiffness task already meet its targets.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from improve_support import oracle_stable, preset_task

from dspolicy.data import load_lasa
from dspolicy.improve import PRESETS, ConfigError, ImprovementRun, load_config, preset
from dspolicy.scenes import BUCKET, PANDA_HAND_SPHERES

EXAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "examples")


def test_the_presets():
    assert sorted(PRESETS) == ["bucket", "stiffness", "viapoint"]
    with pytest.raises(ConfigError, match="unknown preset 'nope'.*bucket"):
        preset("nope")


def test_preset_returns_a_deep_copy():
    doc = preset("bucket")
    doc["task"]["obstacles"][0]["radius"] = 1.0
    doc["task"]["tool_spheres"][0][3] = 1.0
    assert PRESETS["bucket"]["task"]["obstacles"][0]["radius"] == 0.15 == BUCKET["radius"]
    assert preset("bucket")["task"]["tool_spheres"] == PANDA_HAND_SPHERES
    assert PANDA_HAND_SPHERES[0][3] == 0.035


@pytest.mark.parametrize("name", ["viapoint", "bucket", "stiffness"])
def test_example_config_files_are_the_presets(name):
    assert load_config(os.path.join(EXAMPLES, f"{name}.toml")) == preset(name)


def test_bucket_preset_uses_the_scene():
    t = preset("bucket")["task"]
    assert t["obstacles"] == [BUCKET] and t["tool_spheres"] == PANDA_HAND_SPHERES
    assert t["success"] == {"goal_tol_abs": 0.01}
    assert preset("bucket")["model"]["source"] == "bucket"


def test_stiffness_preset_values_come_from_the_scaled_sine_demos():
    """The start is the mean first sample, the via-points the mean demo at 20/40/60/80 % of its samples."""
    doc = preset("stiffness")
    m = doc["model"]
    demos = load_lasa("Sine").subsample(m["subsample"]).select(m["demos"])
    mean = demos.positions.mean(axis=0) * m["scale"]
    np.testing.assert_allclose(doc["task"]["starts"], [mean[0]], atol=1e-5)
    idx = [int(f * (len(mean) - 1)) for f in (0.2, 0.4, 0.6, 0.8)]
    np.testing.assert_allclose(doc["task"]["via_points"], mean[idx], atol=1e-5)
    imp = doc["task"]["impedance"]
    # the integration margin quoted in docs/method.md 4: dt sqrt(K_max / m) = 0.055 (limit 0.5)
    assert doc["task"]["dt"] * np.sqrt(imp["k_bounds"][1] / imp["mass"]) == pytest.approx(0.0548, abs=1e-4)


# --------------------------------------------------------------------------
# the fitted presets (slow: one fit each per session)
# --------------------------------------------------------------------------

@pytest.mark.slow
def test_viapoint_preset_imitation_misses_the_via_points():
    task = preset_task("viapoint")
    run = ImprovementRun(task, None, updates=1)
    res = run.rollouts.evaluate(run.policy.theta0[None])
    via_tol, goal_tol = task.tolerances()
    assert np.max(res.via_point_errors) > via_tol
    assert oracle_stable(run.policy.to_A(run.policy.theta0), run.policy.eps)[0]
    np.testing.assert_allclose(task.starts, load_lasa("Sine").subsample(2).select([0, 1, 2, 3]).positions[:, 0])


@pytest.mark.slow
def test_bucket_preset_imitation_collides():
    task = preset_task("bucket")
    assert task.starts.shape == (25, 3) and task.test_starts.shape == (10, 3)
    run = ImprovementRun(task, None, updates=1)
    res = run.rollouts.evaluate(run.policy.theta0[None])
    assert np.any(res.collided[0, :5]), "the imitated DS should hit the bucket from the demo starts"
    assert oracle_stable(run.policy.to_A(run.policy.theta0), run.policy.eps)[0]


@pytest.mark.slow
def test_stiffness_preset_passes_its_via_points_under_the_force():
    """Experiment B at robot scale: a few updates already meet the 1 % targets (docs/stiffness.md)."""
    task = preset_task("stiffness")
    run = ImprovementRun(task, None, updates=10)
    r0 = run.rollouts.evaluate(run.policy.theta0[None])
    assert np.max(r0.via_point_errors) > run.via_tol  # the imitated DS with mid stiffness misses one
    res = run.run()
    assert res["unstable"] == 0
    assert oracle_stable(run.policy.to_A(run.final_theta), run.policy.eps)[0]
    assert run.first_success is not None
    k = run.rollouts.stiffness_profiles(run.final_theta[None])  # (1, S, T, d)
    assert np.all(k > 100.0) and np.all(k < 3000.0)
    # the stiffness term of (63): alpha_2 sum_t |K_P(t)| dt, mean over starts
    expect = 2e-4 * np.mean(np.sum(np.linalg.norm(k[0], axis=-1), axis=-1)) * task.config["task"]["dt"]
    assert res["components"]["stiffness"] == pytest.approx(expect, rel=1e-9)
    # its own step sizes: 0.005 of the motion RMS, 0.5 in logit units for the stiffness entries
    pol = run.policy
    rms = np.sqrt(np.mean(pol.theta0[: pol.n_motion] ** 2))
    assert run.sigma0 == pytest.approx(0.005 * rms)
