"""``dspolicy suite``: a folder of tasks, several optimizers, seeds; suite.json, suite.png and --resume."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from cli_helpers import assert_input_error, run_cli

from dspolicy.data import Demonstrations, make_synthetic, save_csv
from dspolicy.improve.suite import summarize

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

pytestmark = pytest.mark.slow  # fits two small models and runs 2 x 2 x 2 short improvement runs


def _demos():
    """Three arcs to the origin, in millimetres."""
    t = np.linspace(0.0, 1.0, 60)
    paths = []
    for k, r in enumerate((40.0, 44.0, 48.0)):
        a = np.pi * (1.0 - t) ** 1.5
        paths.append(np.stack([r * np.cos(a) - r, r * np.sin(a) + 0.5 * k], axis=1) * (1.0 - t[:, None] ** 4))
    return Demonstrations(np.array(paths), dt=0.05, name="arcs")


@pytest.fixture(scope="module")
def suite_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("suite")
    save_csv(_demos(), root / "arcs.csv")
    tasks = root / "tasks"
    tasks.mkdir()
    src = str(root / "arcs.csv")
    (tasks / "via.toml").write_text(f'[model]\nsource = "{src}"\nn_components = 2\n\n'
                                    f'[task]\nvia_points = [[-40.0, 38.0]]\n')
    (tasks / "disc.toml").write_text(f'[model]\nsource = "{src}"\nn_components = 2\n\n'
                                     f'[task]\nobstacles = [{{type = "sphere", center = [-44.0, 44.0], '
                                     f'radius = 3.0}}]\n')
    (tasks / "notes.txt").write_text("not a task")
    return root


def test_suite_writes_records_summary_and_figure_and_resumes(capsys, suite_folder, tmp_path):
    out = tmp_path / "out"
    args = ["suite", suite_folder / "tasks", "--optimizers", "xnes-chart,cmaes", "--seeds", "2", "--updates", "6",
            "--out", out]
    code, stdout, _ = run_cli(capsys, *args)
    assert code == 0, stdout
    assert "2 tasks x 2 optimizers x 2 seeds = 8 runs" in stdout
    assert all(len(line) <= 79 for line in stdout.splitlines() if not line.startswith("wrote"))
    doc = json.loads((out / "suite.json").read_text())
    assert (out / "suite.png").stat().st_size > 10_000
    md = (out / "suite.md").read_text()
    assert "| xnes-chart | " in md and "| via | " in md and "xnes-chart/cmaes" in md
    recs = doc["records"]
    assert [(r["task"], r["optimizer"], r["seed"]) for r in recs] == [
        (t, o, s) for t in ("disc", "via") for o in ("xnes-chart", "cmaes") for s in (0, 1)]
    for r in recs:
        assert r["rollouts"] == 60 and r["unstable"] == 0
        assert r["imitation_ratio"] == pytest.approx(r["imitation_error"] / r["imitation_error_initial"])
        assert 0.5 < r["speed_ratio"] < 2.0  # the default policy keeps the imitated DS's speed
        P = _demos().positions.reshape(-1, 2)  # every task point lies in the demonstrations' box
        assert r["imitation_error_fraction"] == pytest.approx(r["imitation_error"] / np.linalg.norm(np.ptp(P, axis=0)))
    # the summary, recomputed here from the records
    for t in ("disc", "via"):
        for o in ("xnes-chart", "cmaes"):
            rs = [r for r in recs if r["task"] == t and r["optimizer"] == o]
            s = doc["summary"]["per_task"][t][o]
            assert s["success_rate"] == sum(r["success"] for r in rs) / 2
            assert s["imitation_ratio_median"] == pytest.approx(np.median([r["imitation_ratio"] for r in rs]))
            assert s["speed_ratio_median"] == pytest.approx(np.median([r["speed_ratio"] for r in rs]))
            fractions = [r["imitation_error_fraction"] for r in rs if r["success"]]
            assert s["imitation_fraction_median_success"] == (pytest.approx(np.median(fractions)) if fractions
                                                              else None)
    ov = doc["summary"]["overall"]["xnes-chart"]
    assert ov["runs"] == 4 and ov["success_rate"] == np.mean([r["success"] for r in recs
                                                               if r["optimizer"] == "xnes-chart"])
    assert doc["summary"] == summarize(recs, [("xnes-chart",), ("cmaes",)])
    # --resume: nothing is run again
    code, stdout, _ = run_cli(capsys, *args, "--resume")
    assert code == 0 and "(8 done before)" in stdout
    assert json.loads((out / "suite.json").read_text())["records"] == recs
    # a changed task is run again, the other is kept
    via = suite_folder / "tasks" / "via.toml"
    saved = via.read_text()
    try:
        via.write_text(saved.replace("[-40.0, 38.0]", "[-41.0, 38.0]"))
        code, stdout, _ = run_cli(capsys, *args, "--resume")
    finally:
        via.write_text(saved)
    assert code == 0
    again = json.loads((out / "suite.json").read_text())["records"]
    assert again[:4] == recs[:4] and all(a["identity"] != b["identity"] for a, b in zip(again[4:], recs[4:]))
    # other --updates: another run of every task (the config hash leaves optimizer.updates out)
    more = [a if a != "6" else "7" for a in args]
    code, stdout, _ = run_cli(capsys, *more, "--resume")
    assert code == 0 and "(8 done before)" in stdout
    assert all(r["rollouts"] == 70 for r in json.loads((out / "suite.json").read_text())["records"])
    # without --resume the folder is refused
    assert_input_error(capsys, args, "--resume")


def test_suite_input_errors(capsys, suite_folder, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_input_error(capsys, ["suite", empty, "--out", tmp_path / "o1"], "no task configs")
    assert_input_error(capsys, ["suite", tmp_path / "missing", "--out", tmp_path / "o2"], "not a folder")
    assert_input_error(capsys, ["suite", suite_folder / "tasks", "--tasks", "via,nope", "--out", tmp_path / "o3"],
                       "'nope'")
    assert_input_error(capsys, ["suite", suite_folder / "tasks", "--optimizers", "adam", "--out", tmp_path / "o4"],
                       "adam")
    assert_input_error(capsys, ["suite", suite_folder / "tasks", "--seeds", "0", "--out", tmp_path / "o5"],
                       "--seeds")
    bad = tmp_path / "bad"
    shutil.copytree(suite_folder / "tasks", bad)
    (bad / "via.toml").write_text((bad / "via.toml").read_text().replace("[[-40.0, 38.0]]", "[[-40.0, 38.0, 1.0]]"))
    assert_input_error(capsys, ["suite", bad, "--out", tmp_path / "o6"], "via.toml")
    assert not (tmp_path / "o6" / "suite.json").exists()



def test_suite_on_a_local_dask_cluster_gives_the_records_of_jobs_1(capsys, tmp_path, small_stable_fit):
    pytest.importorskip("distributed")
    tasks = _tiny_tasks(tmp_path, small_stable_fit)
    docs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"jobs{jobs}"
        code, stdout, stderr = run_cli(capsys, "suite", tasks, "--optimizers", "xnes-chart", "--seeds", "2",
                                       "--updates", "3", "--no-figure", "--jobs", jobs, "--out", out)
        assert code == 0, stderr
        docs.append(json.loads((out / "suite.json").read_text()))
    assert _untimed(tmp_path / "jobs1" / "suite.json") == _untimed(tmp_path / "jobs2" / "suite.json")
    assert [(r["task"], r["seed"]) for r in docs[1]["records"]] == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]


def _tiny_tasks(tmp_path, small_stable_fit):
    """Two tasks on a saved small 2-D model (no fit in the suite): via-points at two places, popsize 4."""
    small_stable_fit(2, "mse", 3).save(tmp_path / "model.json")  # a fitted model: the workers only roll out
    demos = make_synthetic(n_demos=3, n_steps=60, d=2, seed=1)
    tasks = tmp_path / "tasks"
    tasks.mkdir()
    for name, i in (("a", 20), ("b", 40)):
        (tasks / f"{name}.json").write_text(json.dumps({
            "model": {"path": str(tmp_path / "model.json")},
            "task": {"starts": demos.positions[:, 0].tolist(), "dt": 0.01, "n_steps": 100,
                     "via_points": demos.positions[0, i:i + 1].tolist()},
            "optimizer": {"popsize": 4}}))
    return tasks


def _untimed(path):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in json.loads(path.read_text())["records"]]


def _finished_jobs(out):
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in sorted((out / "jobs").rglob("job.json"))}


def test_suite_killed_then_run_again_keeps_its_finished_jobs_and_resumes_the_others(capsys, tmp_path,
                                                                                     small_stable_fit):
    """Each (task, optimizer, seed) run has its job folder: after SIGKILL mid-suite, the same command (with
    --resume) reads the finished jobs back untouched, resumes the rest, and writes the uninterrupted records."""
    tasks = _tiny_tasks(tmp_path, small_stable_fit)
    args = ["suite", str(tasks), "--optimizers", "xnes-chart,cmaes", "--seeds", "2", "--updates", "30",
            "--no-figure"]
    code, _, stderr = run_cli(capsys, *args, "--out", tmp_path / "ref")
    assert code == 0, stderr
    jobs = sorted(p.parent.relative_to(tmp_path / "ref" / "jobs") for p in (tmp_path / "ref" / "jobs").rglob("job.json"))
    assert [(p.parts[0], p.parts[1].split("-u30-")[0]) for p in jobs] == [
        (t, f"{o}-seed{s}") for t in ("a", "b") for o in ("cmaes", "xnes-chart") for s in (0, 1)]
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "dspolicy.cli", "-q", *args, "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if (out / "jobs").is_dir() and len(list((out / "jobs").rglob("job.json"))) >= 1 \
                and len(list((out / "jobs").rglob("checkpoint.json"))) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = _finished_jobs(out)
    assert 1 <= len(done) < 8 and not (out / "suite.md").exists(), "the suite was not killed mid-way"
    unfinished = [p for p in (out / "jobs").rglob("checkpoint.json") if not (p.parent / "job.json").exists()]
    code, _, stderr = run_cli(capsys, *args, "--out", out, "--resume")
    assert code == 0, stderr
    after = _finished_jobs(out)
    assert {k: after[k] for k in done} == done and len(after) == 8  # the finished jobs were not run again
    assert _untimed(out / "suite.json") == _untimed(tmp_path / "ref" / "suite.json")
    for ck in unfinished:  # the unfinished ones went on from their checkpoints to the reference's end
        ref = tmp_path / "ref" / ck.relative_to(out)
        assert ck.parent.joinpath("history.csv").read_text() == ref.parent.joinpath("history.csv").read_text()
