"""Sweeps on the engine: ``compare`` with per-job run folders, re-runs, kills, a real local Dask cluster.

- a comparison run again reads its finished jobs back (their files untouched) and writes the same
  compare.json;
- a comparison killed (SIGKILL) mid-sweep and run again keeps the jobs that had finished and ends
  with the compare.json of an uninterrupted run;
- ``--jobs 2`` (a LocalCluster of 2 worker processes, no dashboard) gives the compare.json of
  ``--jobs 1``, byte for byte;
- a scheduler that does not answer is a one-line error within seconds; without Dask, ``--jobs 2``
  is a one-line install hint; a worker that dies mid-job has its job run again elsewhere.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from types import SimpleNamespace

import pytest
from cli_helpers import run_cli

from dspolicy import _engine, _jobs
from dspolicy._engine import Engine, EngineError
from dspolicy._jobs import job_update
from dspolicy._sweep import SCHEDULER_ENV, SweepLine, make_engine, scheduler_of
from dspolicy.data import make_synthetic
from dspolicy.improve import parse_entries

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def sweep_config(tmp_path_factory, small_stable_fit):
    """A tiny task config (the session's small 2-D StableDS, 3 starts, 100 steps, popsize 4, 6 updates)."""
    d = tmp_path_factory.mktemp("sweep")
    small_stable_fit(2, "mse", 3).save(d / "model.json")
    demos = make_synthetic(n_demos=3, n_steps=60, d=2, seed=1)
    doc = {"model": {"path": str(d / "model.json")},
           "task": {"starts": demos.positions[:, 0].tolist(), "dt": 0.01, "n_steps": 100,
                    "via_points": demos.positions[0, 30:31].tolist()},
           "cost": {"terminal": 1.0, "via_point": 1.0},
           "optimizer": {"name": "xnes", "popsize": 4, "updates": 6, "seed": 0}}
    path = d / "tiny.json"
    path.write_text(json.dumps(doc))
    return path


def _compare(capsys, config, out, *extra):
    code, stdout, stderr = run_cli(capsys, "-q", "compare", config, "--optimizers", "xnes,cmaes", "--seeds", "2",
                                   "--out", out, *extra)
    assert code == 0, stderr
    return stdout, stderr


def _job_files(out):
    jobs = out / "jobs"
    return {p.name: (p / "job.json").stat().st_mtime_ns for p in sorted(jobs.iterdir())
            if (p / "job.json").exists()}


def test_compare_run_again_reads_its_finished_jobs_back(capsys, tmp_path, sweep_config):
    out = tmp_path / "cmp"
    _, stderr = _compare(capsys, sweep_config, out)
    first = (out / "compare.json").read_bytes()
    jobs = _job_files(out)
    assert sorted(jobs) == ["cmaes-seed0", "cmaes-seed1", "xnes-seed0", "xnes-seed1"]
    assert "compare: 4/4 done" in stderr
    assert all(len(line) <= 79 for line in stderr.replace("\r", "\n").splitlines())
    for name in jobs:
        job = json.loads((out / "jobs" / name / "job.json").read_text())
        hist = (out / "jobs" / name / "checkpoint.json").read_text()
        assert len(json.loads(hist)["history"]) == len(job["record"]["curve"]["cost"]) == 6
    _, stderr = _compare(capsys, sweep_config, out)
    assert _job_files(out) == jobs  # not run again: job.json untouched
    assert "4/4 done (4 before), 0 running" in stderr
    assert (out / "compare.json").read_bytes() == first


def test_compare_job_of_another_config_is_refused(capsys, tmp_path, sweep_config):
    out = tmp_path / "cmp"
    _compare(capsys, sweep_config, out)
    code, _, stderr = run_cli(capsys, "-q", "compare", sweep_config, "--optimizers", "xnes,cmaes", "--seeds", "2",
                              "--updates", "5", "--out", out)
    assert code == 2 and "optimizer.updates = 6, and this comparison has 5" in stderr and "--out" in stderr
    assert len(stderr.strip().splitlines()) == 1


@pytest.mark.slow  # two CLI processes and an uninterrupted reference
def test_compare_killed_then_run_again_keeps_finished_jobs_and_its_result(capsys, tmp_path, sweep_config):
    ref = tmp_path / "ref"
    _compare(capsys, sweep_config, ref, "--updates", "40")
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "dspolicy.cli", "-q", "compare", str(sweep_config), "--optimizers", "xnes,cmaes",
           "--seeds", "2", "--updates", "40", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "jobs" / "xnes-seed0" / "job.json"
    deadline = time.monotonic() + 300
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert first.exists() and not (out / "compare.json").exists(), "the sweep was not killed mid-way"
    done = _job_files(out)
    _, stderr = _compare(capsys, sweep_config, out, "--updates", "40")
    after = _job_files(out)
    assert {k: after[k] for k in done} == done  # the finished jobs were not run again
    assert f"({len(done)} before)" in stderr
    assert (out / "compare.json").read_bytes() == (ref / "compare.json").read_bytes()


@pytest.mark.slow  # starts a LocalCluster of 2 worker processes (each imports JAX)
def test_compare_on_a_local_dask_cluster_gives_the_result_of_jobs_1(capsys, tmp_path, sweep_config):
    pytest.importorskip("distributed")
    _compare(capsys, sweep_config, tmp_path / "one", "--jobs", "1")
    _, stderr = _compare(capsys, sweep_config, tmp_path / "two", "--jobs", "2")
    assert "compare: 4/4 done" in stderr
    one, two = (json.loads((tmp_path / n / "compare.json").read_text()) for n in ("one", "two"))
    assert one == two
    assert (tmp_path / "one" / "compare.json").read_bytes() == (tmp_path / "two" / "compare.json").read_bytes()


def test_a_scheduler_that_does_not_answer_is_a_one_line_error(capsys, tmp_path, sweep_config):
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    code, _, stderr = run_cli(capsys, "-q", "compare", sweep_config, "--seeds", "1", "--out", tmp_path / "c",
                              "--scheduler", f"tcp://127.0.0.1:{port}")
    assert time.monotonic() - t0 < 30
    assert code == 2
    assert stderr.strip().splitlines() == [stderr.strip()]
    assert f"--scheduler: no Dask scheduler answered at tcp://127.0.0.1:{port} within 5 s" in stderr


def test_a_port_that_never_speaks_dask_and_a_scheduler_without_workers_are_errors_not_hangs():
    distributed = pytest.importorskip("distributed")
    with socket.socket() as s:  # accepts the connection, then says nothing
        s.bind(("127.0.0.1", 0))
        s.listen(4)
        t0 = time.monotonic()
        with pytest.raises(EngineError, match="no Dask scheduler answered at .* within 2 s"):
            Engine(scheduler=f"tcp://127.0.0.1:{s.getsockname()[1]}", connect_timeout=2.0).start()
        assert time.monotonic() - t0 < 10
    with distributed.LocalCluster(n_workers=0, dashboard_address=None, processes=False, protocol="tcp") as cluster:
        t0 = time.monotonic()
        with pytest.raises(EngineError, match="has no worker after 2 s"):
            Engine(scheduler=cluster.scheduler_address, connect_timeout=2.0).start()
        assert time.monotonic() - t0 < 15


def test_the_scheduler_comes_from_the_flag_then_the_config_then_the_environment(monkeypatch):
    def args(**kw):
        return SimpleNamespace(**{"scheduler": None, "jobs": None, **kw})

    monkeypatch.setenv(SCHEDULER_ENV, "tcp://env:1")
    assert scheduler_of(args(), "tcp://config:1") == "tcp://config:1"
    assert scheduler_of(args(scheduler="tcp://flag:1"), "tcp://config:1") == "tcp://flag:1"
    assert scheduler_of(args(), None) == "tcp://env:1"
    assert scheduler_of(args(jobs=1), "tcp://config:1") is None  # an explicit --jobs runs here or locally
    assert scheduler_of(args(jobs=2), None) is None
    monkeypatch.delenv(SCHEDULER_ENV)
    assert scheduler_of(args(), None) is None


def test_the_configs_scheduler_is_used_and_is_not_part_of_the_runs_identity(capsys, tmp_path, sweep_config,
                                                                            monkeypatch):
    """run.scheduler: compare connects to it (over $DSPOLICY_SCHEDULER); a compare made without it is the
    same run: its job folders are read back by the config that names a scheduler (run here with --jobs 1)."""
    pytest.importorskip("distributed")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    doc = json.loads(sweep_config.read_text())
    doc["run"] = {"scheduler": f"tcp://127.0.0.1:{port}"}
    config = tmp_path / "tiny.json"  # same name as sweep_config: the same task name in compare.json
    config.write_text(json.dumps(doc))
    monkeypatch.setenv(SCHEDULER_ENV, "tcp://127.0.0.1:1")
    code, _, stderr = run_cli(capsys, "-q", "compare", config, "--seeds", "1", "--out", tmp_path / "c")
    assert code == 2 and f"no Dask scheduler answered at tcp://127.0.0.1:{port} within 5 s" in stderr
    monkeypatch.delenv(SCHEDULER_ENV)
    out = tmp_path / "cmp"
    _compare(capsys, sweep_config, out)
    first, jobs = (out / "compare.json").read_bytes(), _job_files(out)
    _, stderr = _compare(capsys, config, out, "--jobs", "1")
    assert "4/4 done (4 before)" in stderr and _job_files(out) == jobs
    assert (out / "compare.json").read_bytes() == first


def test_jobs_and_scheduler_together_are_refused(capsys, tmp_path, sweep_config):
    code, _, stderr = run_cli(capsys, "compare", sweep_config, "--jobs", "2", "--scheduler", "tcp://h:1",
                              "--out", tmp_path / "c")
    assert code == 2 and "give one of them" in stderr


def test_without_dask_parallel_jobs_give_an_install_hint(monkeypatch):
    for name in ("dask", "dask.distributed"):
        monkeypatch.setitem(sys.modules, name, None)  # import dask -> ImportError
    with pytest.raises(EngineError) as err:
        Engine(2).start()
    assert str(err.value) == _engine.INSTALL_HINT and "pip install 'dspolicy[cluster]'" in str(err.value)
    assert Engine(1).start().run(divmod, [("a", (7, 2))]) == {"a": (3, 1)}  # inline: no Dask needed


def test_a_background_start_that_fails_raises_its_error_from_the_first_run(monkeypatch):
    pytest.importorskip("distributed")

    def boom(self, *dask_parts):
        raise OSError("no room for workers")

    monkeypatch.setattr(Engine, "_start_local", boom)
    with Engine(2).start(wait=False) as eng:
        with pytest.raises(OSError, match="no room for workers"):
            eng.run(divmod, [("a", (7, 2))])
        assert eng.client is None
    with Engine(2).start(wait=False):  # never run: closing it is quiet
        pass


@pytest.mark.slow  # a LocalCluster
def test_a_local_cluster_started_in_the_background_runs_the_jobs_of_the_same_engine():
    pytest.importorskip("distributed")
    before = _thread_env()
    t0 = time.perf_counter()
    eng = Engine(2).start(wait=False)
    returned = time.perf_counter() - t0
    with eng:
        assert eng.client is None  # still starting: the caller goes on meanwhile
        out = eng.run(divmod, [(str(i), (i, 3)) for i in range(6)])
        assert eng.client is not None and eng.workers == 2
        assert _thread_env() == before  # the parent's environment is put back
    assert out == {str(i): divmod(i, 3) for i in range(6)}
    assert returned < 1.0, f"start(wait=False) took {returned:.2f} s to return"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the fork server is Linux's")
def test_local_workers_are_forked_from_one_server_that_has_not_started_xla():
    pytest.importorskip("distributed")
    with Engine(2) as eng:
        parents = set(eng.client.run(os.getppid).values())
        started = eng.client.run(_xla_started)
    assert len(parents) == 1 and os.getpid() not in parents  # one fork server, not this process
    assert list(started.values()) == [False, False]  # each worker's XLA starts in it, with THREAD_ENV


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the fork server is Linux's")
def test_the_fork_server_imports_the_modules_the_jobs_name():
    pytest.importorskip("distributed")
    import multiprocessing.forkserver

    multiprocessing.forkserver._forkserver._stop()  # the first cluster of a process starts its server
    assert "wave" not in sys.modules  # a module nothing of ours imports
    with Engine(2, preload=("wave",)) as eng:
        assert set(eng.client.run(_has_module, "wave").values()) == {True}


def test_a_sweep_of_cmaes_jobs_has_its_workers_forked_with_pycma():
    args = SimpleNamespace(jobs=2, scheduler=None)
    assert make_engine(args, entries=parse_entries("xnes,cmaes")).preload == ("cma",)
    assert make_engine(args, entries=parse_entries("xnes,pibb")).preload == ()


def _has_module(name):
    return name in sys.modules


def _xla_started():
    from jax._src import xla_bridge

    return bool(xla_bridge._backends)


def _die_once(marker):
    """A job that kills its worker process the first time it runs."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return os.getpid()


def _thread_env():
    return {k: os.environ.get(k) for k in _engine.THREAD_ENV}


@pytest.mark.slow  # a LocalCluster, and a worker restarted by its nanny
def test_a_worker_that_dies_has_its_job_run_again_and_workers_hold_one_thread(tmp_path):
    pytest.importorskip("distributed")
    before = _thread_env()
    with Engine(2) as eng:
        assert _thread_env() == before  # the parent's environment is put back
        envs = eng.run(_thread_env_job, [(str(i), ()) for i in range(2)])
        assert all(e == _engine.THREAD_ENV for e in envs.values())
        pids = eng.run(_die_once, [("die", (str(tmp_path / "marker"),))])
    assert (tmp_path / "marker").exists() and pids["die"] != os.getpid()


def _die_always():
    os._exit(1)


@pytest.mark.slow  # a LocalCluster whose worker dies, is restarted, and dies again
def test_a_job_that_kills_its_workers_too_often_stops_the_sweep_with_a_message_naming_it():
    pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}), Engine(2) as eng:
        assert eng.run(divmod, [("ok", (7, 2))]) == {"ok": (3, 1)}
        with pytest.raises(EngineError, match=r"^job bad: its worker died while running it, too often .*run the "
                                              r"same command again to continue$"):
            eng.run(_die_always, [("bad", ())])
        assert eng.run(divmod, [("after", (9, 4))]) == {"after": (2, 1)}  # the engine still runs jobs


def _thread_env_job():
    return _thread_env()


@pytest.mark.slow  # a fresh interpreter
def test_without_dask_the_command_gives_the_hint_before_any_work(tmp_path, sweep_config):
    code = ("import sys\nsys.modules['dask'] = sys.modules['dask.distributed'] = None\n"
            "from dspolicy.cli import main\n"
            f"sys.exit(main(['compare', {str(sweep_config)!r}, '--jobs', '2', '--out', {str(tmp_path / 'c')!r}]))")
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert p.stderr == f"dspolicy: error: {_engine.INSTALL_HINT}\n"
    assert not (tmp_path / "c").exists()  # refused before the fit and the run folder


def test_import_dspolicy_imports_no_dask():
    code = ("import sys\nimport dspolicy, dspolicy.improve, dspolicy.cli\n"
            "print([m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')])")
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert p.stdout.strip() == "[]", p.stderr


# --- per-update progress and cancelled jobs (dspolicy._jobs) ---------------------------------------------------------

def _counting_job(path, n, pause):
    """``n`` updates of ``pause`` seconds, each written to ``path`` and reported; returns the updates done."""
    for i in range(1, n + 1):
        time.sleep(pause)
        with open(path, "w") as f:
            f.write(str(i))
        job_update(i, n)
    return n


def test_inline_jobs_report_their_updates_to_the_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(_jobs, "REPORT_EVERY", 0.0)
    seen = []

    def on_done(key, result, status):
        seen.append((key, status.running_updates, status.eta))

    out = Engine(1).run(_counting_job, [(k, (str(tmp_path / k), 4, 0.0)) for k in ("a", "b")], on_done=on_done)
    assert out == {"a": 4, "b": 4}
    ticks = [s for s in seen if s[0] is None]
    assert ticks[0] == (None, (0, 0), None)  # before the first job
    assert [t[1] for t in ticks[1:]] == [(1, 4), (2, 4), (3, 4), (4, 4)] * 2
    assert all(t[2] is not None for t in ticks[1:])
    assert [s[0] for s in seen if s[0] is not None] == ["a", "b"]
    status = _engine.SweepStatus(3, 1)
    status.t0 -= 10.0
    status.updates = {"a": (50, 100)}
    assert status.eta == pytest.approx(10.0 / 0.5 * 2.5, rel=0.01)  # half a job in 10 s: 2.5 jobs left
    line = SweepLine("compare")
    line.tty, line.width = False, 79
    line("a", None, status)
    assert "compare: 0/3 done, 1 running (50/100 updates), ETA 50s, 10s; a" in capsys.readouterr().err


@pytest.mark.slow  # a LocalCluster of 2 workers
def test_worker_jobs_report_updates_and_stop_when_the_sweep_is_interrupted(tmp_path):
    pytest.importorskip("distributed")
    seen = []

    def interrupt(key, result, status):
        seen.append(status.running_updates)
        if status.running_updates[0] > 0:
            raise KeyboardInterrupt

    paths = [tmp_path / f"job{i}" for i in range(2)]
    with Engine(2) as eng:
        assert eng.run(_counting_job, [("quick", (str(tmp_path / "quick"), 3, 0.0))]) == {"quick": 3}
        with pytest.raises(KeyboardInterrupt):
            eng.run(_counting_job, [(f"j{i}", (str(p), 400, 0.05)) for i, p in enumerate(paths)],
                    on_done=interrupt)
        assert seen[-1][0] > 0 and seen[-1][1] in (400, 800)  # the workers' updates reached the line
        time.sleep(2.0)
        counts = [int(p.read_text()) if p.exists() else 0 for p in paths]
        time.sleep(1.0)
        assert [int(p.read_text()) if p.exists() else 0 for p in paths] == counts  # both stopped
        assert max(counts) < 200, counts  # long before their end (400 updates, 20 s)
        t0 = time.monotonic()  # and the workers are free for the next sweep
        assert eng.run(_counting_job, [("after", (str(tmp_path / "after"), 3, 0.0))]) == {"after": 3}
        assert time.monotonic() - t0 < 10


def _sigint_handler():
    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN, os.getpid()


@pytest.mark.slow  # a LocalCluster of 2 workers
def test_local_workers_leave_ctrl_c_to_the_command_and_do_not_claim_dasks_dashboard_port(tmp_path):
    """Ctrl-C on a terminal reaches the workers too (one process group): they ignore it, so that only the
    command answers it (no worker dies with a traceback); and a second cluster on the machine (port 8787
    taken) starts without Dask's "Port 8787 is already in use" warning."""
    pytest.importorskip("distributed")
    taken = socket.socket()
    try:
        taken.bind(("127.0.0.1", 8787))
        taken.listen()
    except OSError:  # another cluster on this machine holds it already: the same situation
        pass
    try:
        with warnings.catch_warnings(record=True) as caught, Engine(2) as eng:
            warnings.simplefilter("always")
            before = eng.client.run(_sigint_handler)
            assert [ignored for ignored, _ in before.values()] == [True, True]
            for _, pid in before.values():
                os.kill(pid, signal.SIGINT)
            time.sleep(1.0)
            assert eng.client.run(_sigint_handler) == before  # the same two workers, alive
            assert eng.run(_counting_job, [("after", (str(tmp_path / "after"), 2, 0.0))]) == {"after": 2}
        assert not [w for w in caught if "already in use" in str(w.message)]
    finally:
        taken.close()


def test_a_suite_whose_tasks_name_two_schedulers_is_refused_before_any_work(capsys, tmp_path, sweep_config):
    tasks = tmp_path / "tasks"
    tasks.mkdir()
    doc = json.loads(sweep_config.read_text())
    for name, port in (("a", 1), ("b", 2)):
        (tasks / f"{name}.json").write_text(json.dumps({**doc, "run": {"scheduler": f"tcp://127.0.0.1:{port}"}}))
    code, _, stderr = run_cli(capsys, "suite", tasks, "--out", tmp_path / "s")
    assert code == 2 and "run.scheduler:" in stderr and "a suite runs on one scheduler" in stderr
    assert str(tasks / "a.json") in stderr and "'tcp://127.0.0.1:2'" in stderr
    assert not (tmp_path / "s").exists()


def test_the_workers_cpus_are_the_most_idle_ones_ties_to_the_lower_numbers(monkeypatch):
    from dspolicy import _pinning

    monkeypatch.setattr(_pinning, "allowed_cpus", lambda: [0, 1, 2, 3, 5])
    # (idle, total) ticks: CPUs 0 and 5 were busy over the window, 1 half busy, 2 and 3 idle
    snaps = iter([{c: (0, 0) for c in range(6)},
                  {0: (1, 100), 1: (50, 100), 2: (100, 100), 3: (99, 100), 4: (100, 100), 5: (0, 100)}])
    monkeypatch.setattr(_pinning, "cpu_times", lambda: next(snaps))
    monkeypatch.setattr(_pinning.time, "sleep", lambda s: None)
    assert _pinning.idle_cpus(3) == [1, 2, 3]  # CPU 4 is not ours
    assert _pinning.idle_cpus(5) == [0, 1, 2, 3, 5]  # as many as ours: all of them, nothing measured
    snaps = iter([{c: (0, 0) for c in range(6)}, {c: (7, 10) for c in range(6)}])
    assert _pinning.idle_cpus(2) == [0, 1]  # all alike: the lower numbers
    monkeypatch.setattr(_pinning, "cpu_times", lambda: {})
    assert _pinning.idle_cpus(2) is None  # nothing to measure: the preload hook's pinning stays


def test_cpu_times_reads_this_machines_cpus():
    if not os.path.exists("/proc/stat"):
        pytest.skip("no /proc/stat")
    from dspolicy import _pinning

    times = _pinning.cpu_times()
    assert set(_pinning.allowed_cpus()) <= set(times)
    assert all(0 <= idle <= total for idle, total in times.values())


def _affinity_after_dying_once(marker):
    """A job that kills its worker the first time it runs; the second time, on the replacement (or another
    worker), its CPUs."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)
    return sorted(os.sched_getaffinity(0))


@pytest.mark.slow  # a LocalCluster, and a worker restarted by its nanny
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="pinning to a chosen CPU needs two CPUs")
def test_a_worker_that_replaces_a_dead_one_is_pinned_to_the_cpu_the_engine_chose(tmp_path, monkeypatch):
    """The engine gave its one worker the last of the CPUs (as if it were the most idle); the worker that
    replaces it after it dies gets that CPU too, not the first one (which another command's workers, or a
    sibling, may hold)."""
    pytest.importorskip("distributed")
    last = sorted(os.sched_getaffinity(0))[-1]
    monkeypatch.setattr(_engine, "idle_cpus", lambda n: [last])
    with Engine(1, cluster=True) as eng:
        assert list(eng.client.run(os.sched_getaffinity, 0).values()) == [{last}]
        out = eng.run(_affinity_after_dying_once, [("die", (str(tmp_path / "marker"),))])
    assert (tmp_path / "marker").exists() and out == {"die": [last]}


@pytest.mark.slow  # two LocalClusters
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="pinning to a chosen CPU needs two CPUs")
def test_a_second_cluster_of_the_process_pins_its_workers_to_its_own_choice(monkeypatch):
    """The fork server keeps the environment of the process's first cluster; a later cluster's choice of CPUs
    and THREAD_ENV reach its workers all the same."""
    pytest.importorskip("distributed")
    first, last = sorted(os.sched_getaffinity(0))[0], sorted(os.sched_getaffinity(0))[-1]
    for cpu in (first, last):
        monkeypatch.setattr(_engine, "idle_cpus", lambda n, cpu=cpu: [cpu])
        with Engine(1, cluster=True) as eng:
            assert list(eng.client.run(os.sched_getaffinity, 0).values()) == [{cpu}]
            assert list(eng.run(_thread_env_job, [("env", ())]).values()) == [_engine.THREAD_ENV]
