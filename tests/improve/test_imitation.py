"""Keeping the skill: the imitation cost term, the imitation error, normalised costs, the derived horizon,
and restarts (docs/method.md, section 3.9).

Oracles: loops over the trajectories in numpy, closed forms (a path against a shifted copy), and a
task against the same task in other units.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from improve_support import hand_model, saved_hand_model, small_config

from dspolicy.evaluate.imitation import N_POINTS, arc_length_resample, imitation_error, path_error
from dspolicy.improve import CostWeights, Rollouts, build_task
from dspolicy.improve.checkpoint import CHECKPOINT_VERSION
from dspolicy.improve.costs import COMPONENTS, cost_scales, reference_costs
from dspolicy.improve.impedance import ImpedanceRollouts, stiffness_policy
from dspolicy.improve.policy import DSPolicy
from dspolicy.improve.rollout import REFERENCE_POINTS
from dspolicy.improve.run import STALL_UPDATES, ImprovementRun
from dspolicy.learn import scaled

STARTS = np.array([[1.0, 0.9], [0.9, -0.5]])


def mixture_policy():
    """The hand model's policy (three Gaussians from the goal to about (1, 1))."""
    return DSPolicy.from_model(hand_model(d=2, K=3))


# --- the imitation error (DTW per point) -----------------------------------------------------------------------

def test_a_shifted_copy_of_a_path_is_off_by_the_shift():
    x = np.linspace(0.0, 10.0, 300)
    demo = np.stack([x, np.zeros_like(x)], axis=1)
    shifted = demo + [0.0, 0.7]
    assert path_error(shifted, demo, goal=[10.0, 0.0], tol=1e-9) == pytest.approx(0.7, rel=1e-12)


def test_the_sampling_and_the_speed_along_the_path_do_not_count():
    s = np.linspace(0.0, 1.0, 1000)
    demo = np.stack([np.cos(np.pi * s), np.sin(np.pi * s)], axis=1)  # a half circle, uniform speed
    u = np.linspace(0.0, 1.0, 57) ** 3  # the same path, few samples, accelerating, then resting at the goal
    slow = np.vstack([np.stack([np.cos(np.pi * u), np.sin(np.pi * u)], axis=1), np.repeat([[-1.0, 0.0]], 200, 0)])
    err = path_error(slow, demo, goal=[-1.0, 0.0], tol=1e-3)
    assert err < 2e-3  # the chord error of 57 samples on a unit half circle: the same path
    assert path_error(0.5 * slow, demo, goal=[-1.0, 0.0], tol=1e-3) > 0.2  # a smaller half circle is not


def test_arc_length_resampling_is_equally_spaced_and_keeps_the_ends():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.standard_normal((40, 3)), axis=0)
    r = arc_length_resample(path, 25)
    seg = np.linalg.norm(np.diff(r, axis=0), axis=1)
    np.testing.assert_allclose(r[[0, -1]], path[[0, -1]], atol=1e-12)
    total = np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))
    assert np.all(seg <= total / 24 + 1e-12) and seg.sum() <= total + 1e-9
    assert np.all(arc_length_resample(np.ones((5, 2)), 7) == 1.0)


def test_imitation_error_is_the_mean_over_demonstrations_and_inf_for_a_nonfinite_rollout():
    demo = np.stack([np.linspace(0, 1, 50), np.zeros(50)], axis=1)
    rolls = np.stack([demo + [0, 0.1], demo + [0, 0.3]])
    assert imitation_error(rolls, [demo, demo], [1.0, 0.0], 1e-9) == pytest.approx(0.2, rel=1e-12)
    rolls[1, 3, 0] = np.nan
    assert imitation_error(rolls, [demo, demo], [1.0, 0.0], 1e-9) == np.inf
    with pytest.raises(ValueError, match="2 rollouts for 1"):
        imitation_error(rolls, [demo], [1.0, 0.0], 1e-9)
    assert N_POINTS == 100


# --- the imitation cost term ----------------------------------------------------------------------------------

def _segment_sq_dist(x, a, b):
    """Squared distance of ``x`` to the segment ``a -> b``: the nearest of the ends and the foot of the normal."""
    cands = [a, b]
    ab = b - a
    if ab @ ab > 0:
        t = float((x - a) @ ab / (ab @ ab))
        if 0.0 <= t <= 1.0:
            cands.append(a + t * ab)
    return min(float(np.sum((x - c) ** 2)) for c in cands)


def _oracle_imitation(traj, ref, n_steps, n_run):
    """``1/T sum_t dist(x_t, polyline)^2`` over the steps taken plus the mean over the polyline's points of
    their squared distance to the rollout's polyline, with loops."""
    forward = sum(min(_segment_sq_dist(traj[t], ref[j], ref[j + 1]) for j in range(len(ref) - 1))
                  for t in range(n_run)) / n_steps
    backward = np.mean([min(_segment_sq_dist(r, traj[t], traj[t + 1]) for t in range(len(traj) - 1)) for r in ref])
    return forward + backward


@pytest.mark.parametrize("kind", ["kinematic", "impedance"])
def test_the_imitation_component_is_the_squared_distance_to_the_reference_path(kind):
    w = CostWeights(imitation=2.0)
    if kind == "kinematic":
        pol = mixture_policy()
        ro = Rollouts(pol, STARTS, dt=0.05, n_steps=40, weights=w)
    else:
        pol = stiffness_policy(hand_model(d=2, K=3), [100.0, 1000.0], k0=300.0)
        ro = ImpedanceRollouts(pol, STARTS, dt=1e-3, n_steps=300, force=[0.0, 8.0], weights=w)
    assert ro.reference.shape == (2, REFERENCE_POINTS, 2)
    rng = np.random.default_rng(3)
    X, _ = pol.repair(pol.theta0, pol.theta0 + 0.3 * rng.standard_normal((3, pol.n_params)))
    res = ro.evaluate(X)
    traj = ro.trajectories(X)
    for p in range(3):
        for s in range(2):
            expect = _oracle_imitation(traj[p, s], ro.reference[s], ro.n_steps, ro.n_steps)
            got = res.components_per_start["imitation"][p, s]
            assert got == pytest.approx(2.0 * expect, rel=1e-9), (p, s)
    own = ro.evaluate(pol.theta0).raw_components["imitation"][0]
    if kind == "kinematic":  # the reference is the imitated DS's own path: its rollout stays on it (chords aside)
        assert own < 1e-3 * res.raw_components["imitation"].min()
    else:  # the mass under the force leaves the DS's path: the imitation term sees it
        assert own > 0.1 * res.raw_components["imitation"].min()


def test_the_reference_path_is_the_imitated_rollout_resampled():
    pol = mixture_policy()
    ro = Rollouts(pol, STARTS, dt=0.05, n_steps=40, weights=CostWeights(imitation=1.0))
    traj0 = Rollouts(pol, STARTS, dt=0.05, n_steps=40).trajectories(pol.theta0)[0]
    for s in range(2):
        np.testing.assert_allclose(ro.reference[s, 0], STARTS[s], atol=1e-12)
        np.testing.assert_allclose(ro.reference[s, -1], traj0[s, -1], atol=1e-10)
        d = np.min(np.linalg.norm(traj0[s][:, None] - ro.reference[s][None], axis=-1), axis=1)
        step = np.max(np.linalg.norm(np.diff(traj0[s], axis=0), axis=1))
        assert d.max() <= step  # every state of the rollout lies within one Euler step of a reference point


def test_without_an_imitation_weight_no_reference_is_built():
    ro = Rollouts(mixture_policy(), STARTS, dt=0.05, n_steps=40)
    assert ro.reference.shape == (2, 0, 2)
    assert ro.evaluate(ro.policy.theta0).raw_components["imitation"][0] == 0.0


# --- normalised costs: one set of weights for any units ---------------------------------------------------------

def test_cost_scales_by_name():
    s = dict(zip(COMPONENTS, cost_scales(2.0, 3.0, 5.0, 0.01)))
    assert s == {"terminal": 4.0, "via_point": 4.0, "acceleration": 3.0 * 0.01, "velocity": 2.0,
                 "control": 45.0, "collision": 4.0, "imitation": 4.0}
    with pytest.raises(ValueError, match="positive"):
        cost_scales(0.0, 1.0, 1.0, 0.01)


def _task_in_units(tmp_path, factor):
    model = hand_model(d=2, K=3)
    path = tmp_path / f"hand{factor}.json"
    (model if factor == 1 else scaled(model, factor)).save(path)
    doc = small_config(path, starts=(STARTS * factor).tolist(), via_points=[[0.7 * factor, 0.6 * factor]],
                       success={"via_point_tol": 0.02, "goal_tol": 0.02})
    doc["cost"] = {}  # the defaults: normalised
    del doc["task"]["n_steps"]
    return build_task(doc)


def test_normalised_costs_are_the_same_in_millimetres_and_in_metres(tmp_path):
    """The same task in two units: every weighted component, the horizon and the success agree."""
    a, b = _task_in_units(tmp_path, 1), _task_in_units(tmp_path, 1e3)
    assert a.n_steps == b.n_steps and a.config["cost"]["normalize"]
    pa, pb = DSPolicy.from_model(a.model), DSPolicy.from_model(b.model)
    ra, rb = a.make_rollouts(pa), b.make_rollouts(pb)
    rng = np.random.default_rng(0)
    Xa, _ = pa.repair(pa.theta0, pa.theta0 + 0.3 * rng.standard_normal((4, pa.n_params)))
    Xb = Xa.copy()  # the A_k (1/s) do not change with the length unit
    res_a, res_b = ra.evaluate(Xa), rb.evaluate(Xb)
    for c in COMPONENTS:
        np.testing.assert_allclose(res_a.components[c], res_b.components[c], rtol=1e-7, atol=1e-12, err_msg=c)
    np.testing.assert_allclose(res_a.total, res_b.total, rtol=1e-7)
    raw = {c: res_b.raw_components[c] / res_a.raw_components[c] for c in ("terminal", "velocity")
           if np.all(res_a.raw_components[c] > 0)}
    np.testing.assert_allclose(raw["terminal"], 1e6, rtol=1e-7)  # the raw costs do change: mm^2 vs m^2
    assert a.config["cost"]["terminal"] == CostWeights.normalized().terminal


# --- the derived horizon ------------------------------------------------------------------------------------------

def test_the_horizon_is_one_and_a_half_arrival_times_of_the_imitated_ds(tmp_path):
    doc = small_config(saved_hand_model(tmp_path))
    del doc["task"]["n_steps"]
    task = build_task(doc)
    dt, tol = doc["task"]["dt"], doc["task"]["success"]["goal_tol_abs"]
    pol = DSPolicy.from_model(task.model)
    traj = Rollouts(pol, task.starts, dt=dt, n_steps=task.n_steps_bound).trajectories(pol.theta0)[0]
    arrive = [int(np.flatnonzero(np.linalg.norm(x - pol.attractor, axis=1) <= tol)[0]) for x in traj]
    assert task.n_steps == int(np.ceil(1.5 * max(arrive)))
    assert task.reference["n_steps_derived"] and task.reference["arrived"] == 2
    assert task.reference["arrival_time"] == pytest.approx(np.mean(arrive) * dt)
    given = build_task(small_config(saved_hand_model(tmp_path)))
    assert given.n_steps == 80 and not given.reference["n_steps_derived"]


# --- restarts and the best policy ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def stalling_task(tmp_path_factory):
    """A via-point the policy cannot reach with a tiny step: every restart stalls."""
    doc = small_config(saved_hand_model(tmp_path_factory.mktemp("stall")), via_points=[[1.6, -0.9]],
                       success={"via_point_tol_abs": 1e-4, "goal_tol_abs": 0.05})
    # no local component: its gate would make the flat cost differ at 1e-9 between means
    doc["optimizer"].update(sigma0=1e-9, popsize=4, updates=8 * STALL_UPDATES, restarts=2, local_width=0.0)
    return build_task(doc)


def test_a_stalled_run_restarts_with_twice_the_population_within_its_budget(stalling_task):
    run = ImprovementRun(stalling_task, None)
    res = run.run()
    rows = run.history
    budget = run.settings["updates"] * run.settings["popsize"]
    assert res["restarts"] == 2 and res["rollouts"] <= budget
    assert sum(r["popsize"] for r in rows) == res["rollouts"] == rows[-1]["rollouts"]
    assert [r["popsize"] for r in rows if r["restart"] == 1][0] == 8
    assert [r["popsize"] for r in rows if r["restart"] == 2][0] == 16
    first = [r for r in rows if r["restart"] == 0]
    assert len(first) == 2 * STALL_UPDATES  # the first restart comes as soon as the stall test can tell
    # the result is the best of the three restarts' final means, evaluated here
    finals = [*run.restart_finals, run.optimizer.mean]
    costs = run.rollouts.evaluate(np.array(finals)).total
    assert res["final_cost"] == pytest.approx(float(np.min(costs)), rel=1e-12)


def test_resume_across_a_restart_is_exact(stalling_task, tmp_path):
    full = ImprovementRun(stalling_task, None)
    full_res = full.run()
    n = 2 * STALL_UPDATES + 3  # stop three updates after the first restart
    part = ImprovementRun(stalling_task, str(tmp_path / "r"), updates=n)
    part.run()
    assert part.restarts == 1
    cont = ImprovementRun(stalling_task, str(tmp_path / "r"))
    cont.resume()
    res = cont.run()
    cont.close()
    assert [r["cost_mean"] for r in cont.history] == [r["cost_mean"] for r in full.history]
    for k in ("final_cost", "rollouts", "restarts", "rollouts_to_success"):
        assert res[k] == full_res[k], k
    doc = json.loads((tmp_path / "r" / "result.json").read_text())
    assert doc["imitation_error"] is None  # a saved model without its demonstrations


class _Killed(Exception):
    pass


def _killed_at(n):
    def progress(update, total, row):
        if update == n:  # after the update's checkpoint, before anything else: what kill -9 leaves
            raise _Killed()

    return progress


def _stall_task(tmp_path_factory, restarts):
    doc = small_config(saved_hand_model(tmp_path_factory.mktemp("stop")), via_points=[[1.6, -0.9]],
                       success={"via_point_tol_abs": 1e-4, "goal_tol_abs": 0.05})
    doc["optimizer"].update(sigma0=1e-9, popsize=4, updates=8 * STALL_UPDATES, restarts=restarts, local_width=0.0)
    return build_task(doc)


def _without_seconds(path):
    return {k: v for k, v in json.loads(path.read_text()).items() if k != "seconds"}


@pytest.mark.parametrize("restarts, old_format", [(0, False), (0, True), (1, False)])
def test_a_run_killed_at_its_stop_or_restart_resumes_to_the_fresh_result(tmp_path_factory, tmp_path, restarts,
                                                                          old_format):
    """Killed right after the update at which the run stalls (restarts=0: it stops; 1: it restarts), before
    result.json: the resumed run stops (or restarts) where the fresh one did, and ends with its result.
    ``old_format``: the checkpoint rewritten as version 4 (no ``stopped``), which the resume decides again."""
    task = _stall_task(tmp_path_factory, restarts)
    fresh = ImprovementRun(task, str(tmp_path / "fresh"))
    fresh.run()
    at = 2 * STALL_UPDATES  # the first update at which the stall test can tell
    assert fresh.history[at - 1]["restart"] == 0 and len(fresh.history) > at - 1
    if restarts == 0:
        assert len(fresh.history) == at and fresh.stopped.startswith("stopped without success")
    else:
        assert fresh.history[at]["restart"] == 1 and fresh.restarts == 1
    killed = ImprovementRun(task, str(tmp_path / "killed"))
    with pytest.raises(_Killed):
        killed.run(_killed_at(at))
    killed.close()
    assert not (tmp_path / "killed" / "result.json").exists()
    ck = tmp_path / "killed" / "checkpoint.json"
    doc = json.loads(ck.read_text())
    assert doc["version"] == CHECKPOINT_VERSION and (doc["stopped"] is None) == (restarts == 1)
    if old_format:
        ck.write_text(json.dumps({**{k: v for k, v in doc.items() if k != "stopped"}, "version": 4}))
    run = ImprovementRun(task, str(tmp_path / "killed"))
    assert run.resume()
    run.run()
    run.close()
    assert run.history == fresh.history
    assert _without_seconds(tmp_path / "killed" / "result.json") == _without_seconds(tmp_path / "fresh" / "result.json")
    assert (tmp_path / "killed" / "history.csv").read_text() == (tmp_path / "fresh" / "history.csv").read_text()


def test_a_checkpoint_with_a_bad_stop_is_refused(tmp_path_factory, tmp_path):
    task = _stall_task(tmp_path_factory, 0)
    ImprovementRun(task, str(tmp_path / "r"), updates=2).run()
    ck = tmp_path / "r" / "checkpoint.json"
    ck.write_text(json.dumps({**json.loads(ck.read_text()), "stopped": 3}))
    with pytest.raises(ValueError, match="stopped: expected null or a reason"):
        ImprovementRun(task, str(tmp_path / "r"), updates=2).resume()


def test_a_rollout_that_skips_part_of_the_path_pays_for_it():
    """Closed form: the reference runs along the x axis from 0 to 1; a rollout that stays on its first half
    is never off the path (forward term 0), but the points beyond 1/2 are far from it (backward term)."""
    M = 11
    ref = np.stack([np.linspace(0.0, 1.0, M), np.zeros(M)], axis=1)
    traj = np.stack([np.linspace(0.0, 0.5, 21), np.zeros(21)], axis=1)
    c = reference_costs(traj, np.zeros_like(traj), np.zeros(2), 0.1, reference=ref)
    assert c["imitation"] == pytest.approx(np.mean(np.maximum(ref[:, 0] - 0.5, 0.0) ** 2), rel=1e-12)
    whole = np.stack([np.linspace(0.0, 1.0, 21), np.zeros(21)], axis=1)
    assert reference_costs(whole, np.zeros_like(whole), np.zeros(2), 0.1, reference=ref)["imitation"] < 1e-30
