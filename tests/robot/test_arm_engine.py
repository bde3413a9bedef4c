"""The arm's rollouts on the engine (dspolicy._engine.Engine.map_sim, dspolicy.robot.rollouts.rollout_chunk):

- the deterministic split of a population into chunks, and its reassembly in order;
- 2 real local Dask workers give the inline executor's rollouts bit for bit, each worker building its
  simulator once and keeping it between chunks and calls;
- a worker that dies in a chunk has the chunk run again elsewhere;
- ``dspolicy improve --jobs 2`` writes the history, checkpoint and result of ``--jobs 1``, and ``--resume``
  on workers continues it exactly; workers are refused for the kinematic rollouts.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dspolicy._engine import Engine, split_chunks

os.environ.setdefault("MUJOCO_GL", "egl")


@given(st.lists(st.integers(), max_size=40), st.integers(1, 12))
def test_split_chunks_keeps_the_order_and_balances_the_sizes(items, n):
    parts = split_chunks(items, n)
    assert [x for p in parts for x in p] == items
    assert all(p for p in parts) and len(parts) <= n
    if items:
        sizes = [len(p) for p in parts]
        assert max(sizes) - min(sizes) <= 1 and len(parts) == min(n, len(items))
        assert sizes == sorted(sizes, reverse=True)  # the longer chunks first: a function of the items alone


def _square_all(sim, chunk, offset=0):
    """A stand-in 'simulator' job: the sim is a list that counts the chunks it saw."""
    sim.append(len(chunk))
    return [x * x + offset for x in chunk]


def test_map_sim_inline_runs_one_chunk_on_this_process_cached_sim():
    eng = Engine(1)
    assert eng.inline and not Engine(1, cluster=True).inline  # a 1-worker cluster, to measure against N workers
    key = ("test-map-sim", os.getpid())
    assert eng.map_sim(_square_all, range(5), key=key, build=list, offset=1) == [1, 2, 5, 10, 17]
    assert eng.map_sim(_square_all, [3], key=key, build=list) == [9]
    assert eng.map_sim(_square_all, [], key=key, build=list) == []
    from dspolicy._engine import worker_cache

    assert worker_cache(key, list) == [5, 1]  # built once, one chunk per call


mujoco = pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
try:
    from dspolicy.robot import ArmExecutor, TrackingExecutor, rollout_chunk
    from dspolicy.robot.panda import panda_asset_dir

    panda_asset_dir()
except ImportError as exc:  # gymnasium-robotics (the Panda model) missing
    pytest.skip(f"dspolicy.robot unavailable: {exc}", allow_module_level=True)

from dspolicy.cli import main  # noqa: E402
from dspolicy.improve import DSPolicy, Task  # noqa: E402
from dspolicy.improve.presets import preset  # noqa: E402
from dspolicy.scenes import PANDA_PLANE  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUCKET_MODEL = os.path.join(ROOT, "docs", "bucket", "model.json")
BASE = (-0.25, 0.0, 0.0)


def _models(n):
    """``n`` linear DS toward slightly different goals (one component each)."""
    return [_linear(np.array([0.35 + 0.02 * i, 0.0, 0.25]), 2.0 + i) for i in range(n)]


def _linear(goal, rate):
    pol = DSPolicy([1.0], [goal], [np.eye(3) * 0.01], [-rate * np.eye(3)], goal)
    return pol.with_theta(pol.theta0)


def _same(a, b):
    """Two executors' outputs are the same, bit for bit (the wall time aside)."""
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert len(ra) == len(rb)
        for oa, ob in zip(ra, rb):
            assert oa["x"].tobytes() == ob["x"].tobytes()
            assert {k: v for k, v in oa.items() if k not in ("x", "wall")} == \
                   {k: v for k, v in ob.items() if k not in ("x", "wall")}


def _sim_identity(sim, chunk):
    return [(os.getpid(), id(sim))] * len(chunk)


def _die_once(sim, chunk, marker):
    """Kills its worker process the first time any chunk runs; then the rollouts of :func:`rollout_chunk`."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return rollout_chunk(sim, chunk, 30, 0.01, k_p=1000.0, max_acceleration=13.0)


@pytest.mark.slow  # a 2-worker LocalCluster, each worker imports MuJoCo and JAX and builds the Panda
def test_two_workers_give_the_inline_rollouts_bit_for_bit_and_keep_their_sims(tmp_path):
    pytest.importorskip("distributed")
    models = _models(3)
    starts = np.array([[0.15, 0.0, 0.3], [0.1, 0.15, 0.3]])
    inline = ArmExecutor(BASE, max_acceleration=13.0, scene="bucket")
    ref = inline(models, starts, 40, 0.01)
    assert inline.n_rollouts == 6
    with Engine(2) as eng:
        if hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2:  # one CPU each, not the same
            cpus = list(eng.client.run(os.sched_getaffinity, 0).values())
            assert all(len(c) == 1 for c in cpus) and len(set.union(*cpus)) == 2
            assert len(os.sched_getaffinity(0)) >= 2  # the command's process is not pinned
        arm = ArmExecutor(BASE, max_acceleration=13.0, scene="bucket", engine=eng)
        _same(arm(models, starts, 40, 0.01), ref)
        _same(arm(models[::-1], starts, 40, 0.01), ref[::-1])  # the order of the samples, whatever the chunks
        assert arm.n_rollouts == 12 and arm._sim is None  # nothing ran in this process
        # the chunks of two calls: one simulator per worker process, built once (the key of the executor)
        seen = eng.map_sim(_sim_identity, range(8), key=arm.sim_key, build=arm.build)
        seen += eng.map_sim(_sim_identity, range(8), key=arm.sim_key, build=arm.build, chunks=8)
        sims = {}
        for pid, sid in seen:
            sims.setdefault(pid, set()).add(sid)
        assert os.getpid() not in sims and all(len(s) == 1 for s in sims.values())
        # a worker that dies in its chunk: the chunk runs again on a worker, the results are complete and in order
        pairs = [(m, x0) for m in models for x0 in starts]
        again = eng.map_sim(_die_once, pairs, key=arm.sim_key, build=arm.build, marker=str(tmp_path / "died"),
                            chunks=2)
        # the stiffness task's executor on the same workers: the tracked trajectories of the inline executor
        X_d, K = _targets()
        plane = PANDA_PLANE
        tracked = TrackingExecutor(BASE, plane, d=2, engine=eng).track(X_d, K, [0.0, 8.0], 0.001)
    assert (tmp_path / "died").exists()
    _same([again], [[o for row in inline(models, starts, 30, 0.01) for o in row]])
    alone = TrackingExecutor(BASE, plane, d=2)
    ref_tracked = alone.track(X_d, K, [0.0, 8.0], 0.001)
    assert alone.n_rollouts == 4 and len(tracked) == 2 and all(len(row) == 2 for row in tracked)
    for row, ref_row in zip(tracked, ref_tracked):
        for o, r in zip(row, ref_row):
            for k in ("x", "command", "x_world", "k_p"):
                np.testing.assert_array_equal(o[k], r[k])
            assert o["stop_step"] == r["stop_step"] and o["stop_reason"] == r["stop_reason"]


def _targets(T=40):
    """Two samples x two starts of straight targets on the plane (task coordinates, m) and their stiffness."""
    s = np.linspace(0.0, 1.0, T + 1)[:, None]
    X_d = np.empty((2, 2, T + 1, 2))
    K = np.empty((2, 2, T, 2))
    for p in range(2):
        for j in range(2):
            a = np.array([0.01 * j, -0.01 * p])
            X_d[p, j] = a + s * np.array([0.01, 0.005 * (p + 1)])
            K[p, j] = np.array([800.0 + 300 * p, 1200.0 + 100 * j])
    return X_d, K


def _config(tmp_path, updates=2):
    """The bucket from the sphere model's result, on the arm: 2 starts, a 0.5 s horizon, 2 x 3 rollouts."""
    doc = preset("bucket")
    doc["model"] = {"path": BUCKET_MODEL}
    doc["task"].update(starts=[[0.15, 0.0, 0.3], [0.1, 0.15, 0.3]], n_steps=50, test_starts=[[0.2, -0.1, 0.3]],
                       rollouts="panda")
    doc["optimizer"].update(popsize=3, updates=updates, speed="imitated")
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(doc))
    return path


def _improve(config, out, *extra):
    code = main(["improve", str(config), "--out", str(out), "--no-figures", *map(str, extra)])
    assert code == 0
    with open(os.path.join(out, "history.csv")) as fh:
        history = list(csv.DictReader(fh))
    with open(os.path.join(out, "result.json")) as fh:
        result = json.load(fh)
    with open(os.path.join(out, "checkpoint.json")) as fh:
        checkpoint = json.load(fh)
    timing = ("seconds", "wall", "time", "elapsed")
    for row in history:
        for k in [k for k in row if any(t in k for t in timing)]:
            del row[k]
    result = {k: v for k, v in result.items() if not any(t in k for t in timing)}
    return history, result, checkpoint, open(os.path.join(out, "model.json")).read()


@pytest.mark.slow  # three improvement runs on the arm, two of them on a 2-worker LocalCluster
def test_improve_on_two_workers_writes_the_run_of_jobs_1_and_resumes(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    started = []

    class Counted(distributed.LocalCluster):
        def __init__(self, *a, **kw):
            started.append(kw["n_workers"])
            super().__init__(*a, **kw)

    monkeypatch.setattr(distributed, "LocalCluster", Counted)
    config = _config(tmp_path)
    one = _improve(config, tmp_path / "one", "--jobs", "1")
    assert started == []
    two = _improve(config, tmp_path / "two", "--jobs", "2")
    assert started == [2]  # one cluster for the run, not one per update
    assert two[0] == one[0] and two[1] == one[1] and two[3] == one[3]
    assert {k: v for k, v in two[2].items() if "second" not in k} == \
           {k: v for k, v in one[2].items() if "second" not in k}
    # a run stopped after its first update, continued on the workers: the same run
    _improve(config, tmp_path / "resumed", "--jobs", "2", "--updates", "1")
    resumed = _improve(config, tmp_path / "resumed", "--jobs", "2", "--resume", "--updates", "2")
    assert resumed[0] == one[0] and resumed[3] == one[3]


def test_improve_refuses_workers_for_the_kinematic_rollouts(capsys, tmp_path):
    code = main(["improve", "--preset", "viapoint", "--out", str(tmp_path / "v"), "--jobs", "2"])
    err = capsys.readouterr().err
    assert code == 2 and "--jobs 2: only rollouts on the arm (task.rollouts = 'panda') run on workers" in err
    assert not (tmp_path / "v").exists()


@pytest.mark.parametrize("field, points, index", [
    ("starts", [[0.15, 0.0, 0.3], [1.3, 0.0, 0.3]], 1),  # 1.2 m from the shoulder
    ("test_starts", [[0.2, -0.1, 0.3], [0.2, 0.1, 0.3], [0.3, 0.0, 0.005]], 2),  # under the table
])
def test_a_start_out_of_the_arms_reach_is_a_config_error_before_the_fit(capsys, tmp_path, monkeypatch, field, points,
                                                                        index):
    doc = json.loads(_config(tmp_path).read_text())
    doc["task"][field] = points
    doc["task"].pop("tool_spheres")  # its warning: not used on the arm
    (tmp_path / "far.json").write_text(json.dumps(doc))
    fitted = []
    monkeypatch.setattr(Task, "fit", lambda self, *a, **kw: fitted.append(1))
    code = main(["improve", str(tmp_path / "far.json"), "--out", str(tmp_path / "far"), "--jobs", "2"])
    err = capsys.readouterr().err
    assert code == 2 and fitted == [] and not (tmp_path / "far").exists()
    assert f"task.{field}: start {index} of {len(points)}: position {points[index]} is outside the Panda's reach" in err
    assert len(err.strip().splitlines()) == 1, err
