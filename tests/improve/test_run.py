"""Tests of dspolicy.improve.run: the improvement loop, its books, checkpoints and exact resume.

docs/method.md, sections 3.7 (initial step sizes) and 3.8 (the loop, checkpoints, resume).
Most tests run a cheap task on a saved hand-built 2-D model (no fit, 80 steps, popsize 6);
the slow ones repeat the main checks on the viapoint preset (fitted once per session).  Every
parameter vector the loop evaluates is recorded and judged by the eigenvalue oracle.
"""

from __future__ import annotations

import csv
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
from improve_support import hand_model, oracle_stable, preset_task, small_config

from dspolicy.improve import ImprovementRun, build_task, initial_step_sizes, stiffness_policy
from dspolicy.improve.checkpoint import CHECKPOINT_VERSION
from dspolicy.improve.policy import DSPolicy
from dspolicy.learn import StableDS
from dspolicy.learn.modelio import load_model


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "hand.json"
    hand_model(d=2, K=3).save(path)
    return path


@pytest.fixture(scope="module")
def small_task(model_path):
    return build_task(small_config(model_path))


@pytest.fixture(scope="module", params=["small", pytest.param("viapoint", marks=pytest.mark.slow)])
def task(request, small_task):
    return small_task if request.param == "small" else preset_task("viapoint")


def record(run):
    """Wrap ``run.rollouts.evaluate`` to keep every parameter batch it is given."""
    seen = []
    evaluate = run.rollouts.evaluate

    def recording(theta, **kw):
        seen.append(np.atleast_2d(np.array(theta, float)))
        return evaluate(theta, **kw)

    run.rollouts.evaluate = recording
    return seen


def assert_all_stable(run, seen):
    """Every evaluated policy satisfies (41), by the eigenvalue oracle."""
    pol = run.policy
    for X in seen:
        assert oracle_stable(pol.to_A(X), pol.eps).all()


def inf_while_no_history(run):
    """Make every cost of the first update (samples and mean) +inf."""
    evaluate = run.rollouts.evaluate

    def patched(theta, **kw):
        res = evaluate(theta, **kw)
        if not run.history:
            res.total = np.full_like(res.total, np.inf)
        return res

    run.rollouts.evaluate = patched


def without_seconds(doc):
    return {k: v for k, v in doc.items() if k != "seconds"}


# --------------------------------------------------------------------------
# the loop and its books
# --------------------------------------------------------------------------

def test_run_is_deterministic_and_keeps_every_policy_stable(task):
    a_run = ImprovementRun(task, None, updates=6)
    seen = record(a_run)
    a = a_run.run()
    b = ImprovementRun(task, None, updates=6).run()
    assert without_seconds(a) == without_seconds(b)
    popsize = task.optimizer_settings()["popsize"]
    assert len(seen) == 6 * 2 + 1  # samples and mean per update, the final mean
    assert sum(len(X) for X in seen[:-1:2]) == a["rollouts"] == 6 * popsize
    assert_all_stable(a_run, seen)
    assert a["unstable"] == 0 and a["updates"] == 6 == len(a_run.history)
    # the result is the final mean's evaluation
    mean = a_run.optimizer.mean
    res = a_run.rollouts.evaluate(mean[None])
    assert a["final_cost"] == float(res.total[0])
    assert a["goal_error"] == float(np.max(res.goal_error[0]))
    assert a["via_point_errors"] == res.via_point_errors[0].tolist()
    assert a["components"] == {k: float(v[0]) for k, v in res.components.items()}
    via_tol, goal_tol = task.tolerances()
    assert a["tolerances"] == {"via_point": via_tol, "goal": goal_tol}
    ok = (np.all(res.via_point_errors[0] <= via_tol) and np.all(res.goal_error[0] <= goal_tol)
          and not res.collided[0].any())
    assert a["success"] == bool(ok)
    assert (a["optimizer"], a["exploration"], a["seed"]) == ("xnes", "paper", 0)


def test_history_rows(small_task):
    run = ImprovementRun(small_task, None, updates=5)
    results = []
    evaluate = run.rollouts.evaluate

    def keep(theta, **kw):
        results.append(evaluate(theta, **kw))
        return results[-1]

    run.rollouts.evaluate = keep
    rows = []
    result = run.run(progress=lambda update, total, row: rows.append((update, total, row)))
    assert [u for u, _, _ in rows] == [1, 2, 3, 4, 5] and {t for _, t, _ in rows} == {5}
    assert [r for _, _, r in rows] == run.history
    sample_best = np.minimum.accumulate([np.min(r.total) for r in results[0:10:2]])
    via_tol, goal_tol = small_task.tolerances()
    for i, row in enumerate(run.history):
        mean_res = results[2 * i + 1]  # the mean after the update
        assert row["update"] == i + 1 and row["rollouts"] == 6 * (i + 1)
        assert row["cost_mean"] == float(mean_res.total[0])
        assert row["cost_best"] == sample_best[i]
        for name, v in mean_res.components.items():
            assert row[name] == float(v[0]), name
        assert row["via_error_0"] == float(mean_res.via_point_errors[0, 0])
        assert row["goal_error"] == float(np.max(mean_res.goal_error[0]))
        assert row["success"] == int(row["via_error_0"] <= via_tol and row["goal_error"] <= goal_tol)
        assert row["unstable"] == 0 and row["collisions"] == 0
    # without restarts, the result is the final mean's (Algorithm 1)
    assert result["restarts"] == 0 and run.history[-1]["cost_mean"] == result["final_cost"]
    np.testing.assert_array_equal(run.final_theta, run.optimizer.mean)
    assert run.history[-1]["sigma"] == run.optimizer.sigma
    first = next((r["rollouts"] for r in run.history if r["success"]), None)
    assert result["rollouts_to_success"] == first == run.first_success


@pytest.mark.parametrize("optimizer, exploration", [("xnes", "chart"), ("cmaes", "paper"), ("pibb", "paper"),
                                                    ("cmaes", "chart"), ("pibb", "chart")])
def test_all_optimizers_and_modes_run_stably(small_task, optimizer, exploration):
    run = ImprovementRun(small_task, None, optimizer=optimizer, exploration=exploration, updates=4)
    seen = record(run)
    res = run.run()
    assert (res["optimizer"], res["exploration"]) == (optimizer, exploration)
    assert run.policy.mode == exploration
    assert_all_stable(run, seen)
    assert res["unstable"] == 0 and res["rollouts"] == 4 * 6
    assert np.isfinite(res["final_cost"])


@pytest.mark.slow
@pytest.mark.parametrize("optimizer, exploration", [("xnes", "chart"), ("cmaes", "paper"), ("pibb", "paper"),
                                                    ("cmaes", "chart"), ("pibb", "chart")])
def test_all_optimizers_run_stably_on_the_viapoint_preset(optimizer, exploration):
    run = ImprovementRun(preset_task("viapoint"), None, optimizer=optimizer, exploration=exploration, updates=4)
    seen = record(run)
    res = run.run()
    assert_all_stable(run, seen)
    assert res["unstable"] == 0 and np.isfinite(res["final_cost"])


def test_user_defined_cost_is_reported_by_name(model_path):
    def path_length(traj, xdot):
        return float(np.sum(np.linalg.norm(np.diff(traj, axis=0), axis=1)))

    task = build_task(small_config(model_path), user_costs={"path_length": path_length})
    run = ImprovementRun(task, None, updates=2)
    res = run.run()
    traj = run.rollouts.trajectories(run.final_theta[None])[0]
    expect = np.mean([path_length(t, None) for t in traj])
    assert res["components"]["path_length"] == pytest.approx(expect, rel=1e-12)
    assert expect > 0.5  # the starts are 0.9 and 1.1 from the goal
    assert run.history[-1]["path_length"] == res["components"]["path_length"]


def test_files_of_a_run(small_task, tmp_path):
    out = tmp_path / "run"
    run = ImprovementRun(small_task, str(out), updates=4)
    result = run.run()
    assert json.loads((out / "result.json").read_text()) == json.loads(json.dumps(result))
    config = json.loads((out / "config.json").read_text())
    assert config["optimizer"] == {**small_task.optimizer_settings(), "updates": 4}
    assert config["task"]["n_steps"] == 80
    model = load_model(out / "model.json")
    np.testing.assert_array_equal(model.A_, run.policy.to_A(run.final_theta)[0])
    assert oracle_stable(model.A_[None], model.eps_)[0]
    np.testing.assert_allclose(model.b_, -model.A_ @ model.attractor_, atol=1e-12)
    with open(out / "history.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["cost_mean"]) for r in rows] == [r["cost_mean"] for r in run.history]
    ckpt = json.loads((out / "checkpoint.json").read_text())
    assert ckpt["version"] == CHECKPOINT_VERSION and ckpt["n_rollouts"] == 24
    # snapshots: the start, half way, the result (the best mean, optimizer.result's default) if it is not the
    # final mean, and the final mean
    labels = [label for label, _ in run.snapshot_list()]
    k = result["result_update"]
    expect = {0: "update 0", 2: "update 2", k: f"update {k} (best)", 4: "update 4 (final)"}
    assert labels == [expect[u] for u in sorted(expect)]
    np.testing.assert_array_equal(run.snapshot_list()[0][1], run.policy.theta0)
    np.testing.assert_array_equal(run.snapshot_list()[-1][1], run.optimizer.mean)
    np.testing.assert_array_equal(run.mean_model().A_, model.A_)


def test_test_starts_are_evaluated_at_the_end(model_path):
    task = build_task(small_config(model_path, test_starts=[[0.8, 0.8], [1.1, -0.2], [0.5, 1.0]]))
    run = ImprovementRun(task, None, updates=2)
    res = run.run()
    test = task.make_rollouts(run.policy, task.test_starts).evaluate(run.final_theta[None])
    goal_tol = task.tolerances()[1]
    assert res["test_starts"] == {"n": 3, "collisions": 0, "goal_error": float(np.max(test.goal_error[0])),
                                  "success": bool(np.all(test.goal_error[0] <= goal_tol))}


def test_overrides_of_the_settings(small_task):
    run = ImprovementRun(small_task, None, optimizer="pibb", exploration="chart", seed=3, updates=2)
    assert run.settings == {**small_task.optimizer_settings(), "name": "pibb", "exploration": "chart", "seed": 3,
                            "updates": 2}
    assert small_task.optimizer_settings()["name"] == "xnes"  # the task is not changed


# --------------------------------------------------------------------------
# initial step sizes (docs/method.md 3.7)
# --------------------------------------------------------------------------

def test_initial_step_sizes_closed_form():
    model = hand_model(d=2, K=3)
    pol = DSPolicy.from_model(model)
    rms = np.sqrt(np.mean(pol.theta0**2))
    sig, stds = initial_step_sizes(pol, 0.2)
    assert sig == pytest.approx(0.2 * rms) and stds is None
    local = DSPolicy.from_model(model, local_means=[[0.5, 0.5]], local_covariances=[0.01 * np.eye(2)])
    # local components change neither the model's matrices' step nor the unit (their gates and mixed matrices
    # are not the model's entries)
    assert np.sqrt(np.mean(local.theta0[: local.n_A] ** 2)) != pytest.approx(rms)
    assert initial_step_sizes(local, 0.2) == (pytest.approx(0.2 * rms, rel=1e-12), None)
    imp = stiffness_policy(model, (100.0, 3000.0))
    sig, stds = initial_step_sizes(imp, 0.005, 0.5)
    rms = np.sqrt(np.mean(imp.theta0[: imp.n_motion] ** 2))
    assert sig == pytest.approx(0.005 * rms)
    np.testing.assert_array_equal(stds[: imp.n_motion], 1.0)
    np.testing.assert_allclose(sig * stds[imp.n_motion:], 0.5)
    zero = SimpleNamespace(theta0=np.zeros(4), K_model=1, d=2, n_motion=4, n_extra=0)  # only these are read
    assert initial_step_sizes(zero, 0.3) == (0.3, None)  # RMS 0 counts as 1


def test_stiffness_and_motion_get_their_own_initial_step_sizes(model_path):
    imp = {"k_bounds": [100.0, 3000.0], "force": [0.0, 8.0]}
    task = build_task(small_config(model_path, impedance=imp, dt=0.001, n_steps=50))
    task.config["optimizer"].update(sigma0=0.005, sigma0_stiffness=0.5)
    run = ImprovementRun(task, None, updates=1)
    pol = run.policy
    rms = np.sqrt(np.mean(pol.theta0[: pol.n_motion] ** 2))
    # the optimizer's initial per-coordinate standard deviations are the requested ones
    st = run.optimizer.get_state()
    sd = run.optimizer.sigma * np.sqrt(np.sum(st.B**2, axis=1))
    np.testing.assert_allclose(sd[: pol.n_motion], 0.005 * rms)
    np.testing.assert_allclose(sd[pol.n_motion:], 0.5)


# --------------------------------------------------------------------------
# checkpoints and exact resume (docs/method.md 3.8)
# --------------------------------------------------------------------------

class _Crash(Exception):
    pass


def _crash_at(n):
    def progress(update, total, row):
        if update == n:
            raise _Crash()

    return progress


def _resume_matches(task, tmp_path, optimizer, updates, crash_at, patch=None):
    full_run = ImprovementRun(task, str(tmp_path / "full"), optimizer=optimizer, updates=updates)
    if patch:
        patch(full_run)
    full = full_run.run()
    out = str(tmp_path / "crashed")
    crashed = ImprovementRun(task, out, optimizer=optimizer, updates=updates)
    if patch:
        patch(crashed)
    with pytest.raises(_Crash):
        crashed.run(_crash_at(crash_at))
    run = ImprovementRun(task, out, optimizer=optimizer, updates=updates)
    assert run.resume()
    if patch:
        patch(run)
    assert run.history == full_run.history[:crash_at]
    resumed = run.run()
    assert without_seconds(resumed) == without_seconds(full)
    assert run.history == full_run.history
    for name in ("history.csv", "result.json"):
        a = (tmp_path / "full" / name).read_text()
        b = (tmp_path / "crashed" / name).read_text()
        if name == "result.json":
            a, b = without_seconds(json.loads(a)), without_seconds(json.loads(b))
        assert a == b, name
    np.testing.assert_array_equal(load_model(tmp_path / "full" / "model.json").A_,
                                  load_model(tmp_path / "crashed" / "model.json").A_)
    return full_run, run


@pytest.mark.parametrize("optimizer", ["xnes", "cmaes", "pibb"])
def test_resume_after_a_crash_matches_an_uninterrupted_run(small_task, tmp_path, optimizer):
    full_run, _ = _resume_matches(small_task, tmp_path, optimizer, updates=8, crash_at=5)
    hist = (tmp_path / "crashed" / "history.csv").read_text().strip().splitlines()
    assert len(hist) == 1 + 8
    assert oracle_stable(full_run.policy.to_A(full_run.optimizer.mean), full_run.policy.eps)[0]


@pytest.mark.slow
@pytest.mark.parametrize("optimizer", ["xnes", "cmaes"])
def test_resume_after_a_crash_on_the_viapoint_preset(tmp_path, optimizer):
    _resume_matches(preset_task("viapoint"), tmp_path, optimizer, updates=8, crash_at=5)


@pytest.mark.parametrize("optimizer", ["xnes", "cmaes", "pibb"])
def test_resume_keeps_infinite_costs_exactly(small_task, tmp_path, optimizer):
    """Every cost of update 1 is +inf: the checkpoint restores the inf rows and the run resumes exactly."""
    full_run, resumed = _resume_matches(small_task, tmp_path, optimizer, updates=5, crash_at=2,
                                        patch=inf_while_no_history)
    first = full_run.history[0]
    assert first["cost_mean"] == np.inf and first["cost_best"] == np.inf
    assert resumed.history[0]["cost_best"] == np.inf  # restored as inf, not None or NaN
    assert np.isfinite(full_run.history[1]["cost_best"])
    rows = (tmp_path / "crashed" / "history.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert rows[1].split(",")[header.index("cost_best")] == "inf"


def test_resume_refusals(small_task, tmp_path):
    out = tmp_path / "r"
    assert not ImprovementRun(small_task, str(out), updates=2).resume()  # nothing to resume
    ImprovementRun(small_task, str(out), updates=2).run()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ValueError, match="another task or model"):
        ImprovementRun(small_task, str(out), seed=7, updates=4).resume()
    with pytest.raises(ValueError, match="another task or model"):
        ImprovementRun(small_task, str(out), optimizer="cmaes", updates=2).resume()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # a refused resume writes nothing
    assert ImprovementRun(small_task, str(out), updates=4).resume()  # more updates are fine
    path = out / "checkpoint.json"
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "config_hash": "0" * 64}))
    with pytest.raises(ValueError, match="another task config"):
        ImprovementRun(small_task, str(out), updates=4).resume()
    path.write_text(json.dumps({**doc, "policy_hash": "0" * 64}))
    with pytest.raises(ValueError, match="another model"):
        ImprovementRun(small_task, str(out), updates=4).resume()
    path.write_text(json.dumps({k: v for k, v in doc.items() if k != "n_rollouts"}))
    with pytest.raises(ValueError, match="missing field 'n_rollouts'"):
        ImprovementRun(small_task, str(out), updates=4).resume()
    path.write_text(json.dumps({**doc, "version": CHECKPOINT_VERSION + 1}))
    with pytest.raises(ValueError, match="checkpoint version"):
        ImprovementRun(small_task, str(out), updates=4).resume()
    path.write_text(json.dumps({**doc, "history": doc["history"][:1]}))
    with pytest.raises(ValueError, match="disagree"):
        ImprovementRun(small_task, str(out), updates=4).resume()


def test_resumed_run_continues_to_more_updates(small_task, tmp_path):
    out = str(tmp_path / "more")
    ImprovementRun(small_task, out, updates=3).run()
    run = ImprovementRun(small_task, out, updates=6)
    assert run.resume()
    res = run.run()
    full = ImprovementRun(small_task, None, updates=6).run()
    assert res["final_cost"] == full["final_cost"] and res["rollouts"] == 36


@pytest.mark.slow
def test_cli_resume_after_kill_9_matches_uninterrupted(tmp_path):
    """``dspolicy improve`` killed with SIGKILL mid-run, then ``--resume``: same result as a clean run."""
    import signal
    import subprocess
    import sys
    import time

    exe = os.path.join(os.path.dirname(sys.executable), "dspolicy")
    if not os.path.exists(exe):
        pytest.skip("console script not installed")
    args = ["improve", "--preset", "viapoint", "--updates", "30", "--no-figures"]
    clean = tmp_path / "clean"
    subprocess.run([exe, "-q", *args, "--out", str(clean)], check=True, capture_output=True, timeout=300)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([exe, "-q", *args, "--out", str(killed)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = killed / "checkpoint.json"
    deadline = time.time() + 240
    while time.time() < deadline:
        if ckpt.exists() and '"update": 5,' in ckpt.read_text():
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "result.json").exists(), "the run finished before it could be killed"
    subprocess.run([exe, "-q", *args, "--out", str(killed), "--resume"], check=True, capture_output=True,
                   timeout=300)
    a = json.loads((clean / "result.json").read_text())
    b = json.loads((killed / "result.json").read_text())
    for key in ("final_cost", "via_point_errors", "rollouts", "rollouts_to_success", "unstable"):
        assert a[key] == b[key], key
    assert (clean / "history.csv").read_text() == (killed / "history.csv").read_text()



@pytest.mark.parametrize("exploration", ["paper", "chart"])
def test_a_model_with_a_learned_lyapunov_function_improves_stably_under_its_own_p(tmp_path, exploration):
    """docs/method.md, section 2.11, Claim 7: every evaluated policy satisfies A^T P + P A <= -eps P (SciPy's
    generalised eigenvalues, not the library's test), although the matrices need not satisfy (41) itself."""
    import scipy.linalg

    base = hand_model(d=2, K=3)
    R = np.array([[2.0, 0.0], [1.5, 0.5]])  # det 1
    P = R.T @ R
    A = np.linalg.inv(R) @ base.A_ @ R  # stable under P exactly when base.A_ is under (41)
    model = StableDS.from_arrays(base.priors_, base.means_x_, base.covariances_x_, A, base.attractor_,
                                 eps=base.eps_, lyapunov_matrix=P)
    assert not oracle_stable(A[None], base.eps_).all()  # outside (41): only the learned V proves it stable
    model.save(tmp_path / "m.json")
    run = ImprovementRun(build_task(small_config(tmp_path / "m.json")), None, exploration=exploration, updates=4)
    seen = record(run)
    res = run.run()
    assert res["unstable"] == 0
    eps = run.policy.eps
    for X in seen:
        for A_p in run.policy.to_A(X):
            lam = [scipy.linalg.eigh(a.T @ P + P @ a, P, eigvals_only=True)[-1] for a in A_p]
            assert max(lam) <= -eps + 1e-8 * (1 + np.abs(A_p).max())
    out = run.mean_model()
    assert np.array_equal(out.lyapunov_matrix_, P) and out.check_stability().stable


def test_a_time_step_that_makes_the_imitated_ds_diverge_is_a_config_error_naming_task_dt(model_path):
    """Found by tests/improve/test_schema.py's fuzzing: task.dt = 87 s made the calibration's Euler rollouts
    overflow and stop with "traj contains NaN values"."""
    from dspolicy.improve.schema import ConfigError

    with pytest.raises(ConfigError, match=r"^task\.dt: the imitated DS's Euler rollouts .* diverge with steps of 87 s"):
        build_task(small_config(model_path, dt=87.0))
