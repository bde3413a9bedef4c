"""Bad input and interruptions, as a careless or hostile user produces them: the acceptance test of issue 9.

Five classes of cases (the issue's numbering), on the command line and in the Python API:

1. data loss and mixed-up runs: a user's files, a run's own input, a resume of another task, two writers;
2. sizes without limits: refused at once, naming the size and the limit, without allocating it;
3. values that must be refused: booleans, strings and floats for integers, inf, unstable models;
4. checks before work: every field is checked before the StableDS is fitted or the benchmark runs;
5. tracebacks and messages: one line that names the field or the file, the bad value and what is valid.

The command-line cases run as subprocesses (``python -m dspolicy.cli``), three at a time, once per
module (:func:`cli_results`; about 2 minutes on 2 cores, so all but the ten of :data:`FAST` are marked
slow); each test asserts on its case's recorded result: exit status 2, one ``dspolicy: error:`` line
naming the field, no traceback, no output folder left, every watched file byte-identical, no fit
started, and a peak memory far below the refused size.  The cases that depend on order (two writers,
a killed run resumed, the demo run twice) run on their own.  The API cases run in-process and assert
the exception type and message.
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import os
import re
import shlex
import shutil
import signal
import time
from dataclasses import dataclass

import numpy as np
import pytest
from bad_input_support import (
    DEEP,
    STARTS2,
    base_config,
    build_workspace,
    error_lines,
    is_root,
    run_cli,
    snapshot,
    source_config,
    start_cli,
    variant,
    write_json,
)

from dspolicy import StableDS
from dspolicy._io import atomic_write, read_json
from dspolicy._io import write_json as io_write_json
from dspolicy._rundir import RunDir, RunDirError
from dspolicy.data import load_demonstrations
from dspolicy.exceptions import DataError, DSPolicyError, FileFormatError, ModelFileError
from dspolicy.improve import ImprovementRun
from dspolicy.improve.checkpoint import CheckpointError
from dspolicy.improve.config import build_task, prepare_task
from dspolicy.improve.run import RUN_FILES
from dspolicy.improve.schema import ConfigError, validate_config
from dspolicy.learn import load_model
from dspolicy.limits import LimitError
from dspolicy.optim import CMAES, PIBB, XNES, OptimizerStateError, load_state, make_optimizer

GIB = 2**30
#: the peak memory of a refused command: the interpreter, JAX and MuJoCo, and nothing of the refused size
MAX_RSS = 1.5 * GIB
#: what the commands print when their work starts: a fit, the benchmark, the demo's first part
WORK_STARTED = ("fitting StableDS", "fitting GMRDS", "LASA benchmark (ds-opt", "learning a stable DS")
ROOT_SKIP = "running as root: chmod does not stop root from writing, so a read-only folder cannot be made"


@pytest.fixture(scope="module")
def ws(tmp_path_factory, small_stable_fit):
    w = tmp_path_factory.mktemp("bad_input")
    yield build_workspace(w, small_stable_fit(2, "mse", 3))
    os.chmod(w / "ro", 0o755)


# =====================================================================================================
# the command line
# =====================================================================================================

@dataclass(frozen=True)
class Case:
    id: str
    args: str  # shlex-split; "{out}" is the case's own output path, which must not exist afterwards
    needles: tuple  # each in the one error line (case-insensitive)
    watch: tuple = ()  # paths that must be byte-identical afterwards
    nonroot: bool = False  # needs a read-only folder
    stdout_not: tuple = ()  # text that shows the work started
    verbose: bool = False  # -v: the traceback is wanted


def C(id, args, *needles, watch=(), nonroot=False, stdout_not=()):
    return Case(id, args, needles, tuple(watch), nonroot, tuple(stdout_not))


IMP = "improve --no-figures"
SIM = "simulate --model lin3.json"
DEMO = "demo --updates 2 --bucket-updates 2"

CASES = [
    # --- 1. data loss and mixed-up runs ---------------------------------------------------------------
    C("own-model", f"{IMP} cfg/own_model.json --out F", "F/model.json", "input", watch=["F"]),
    C("own-model-resume", f"{IMP} cfg/own_model.json --out F --resume", "model.json", "input", watch=["F"]),
    C("own-model-fit-folder", f"{IMP} cfg/fit_model.json --out fitF", "fitF/model.json", "input",
      watch=["fitF"]),
    C("own-config", f"{IMP} run0/config.json --out run0 --resume --updates 5", "config.json", "input",
      watch=["run0"]),
    C("user-files-improve", f"{IMP} cfg/base.json --out user_improve", "result.json", "user_improve",
      watch=["user_improve"]),
    C("user-files-fit", "fit --data good.csv -K 1 --out user_fit", "figure.png", watch=["user_fit"]),
    C("user-files-simulate", f"{SIM} --out user_sim", "result.json", watch=["user_sim"]),
    C("resume-via-points", f"{IMP} cfg/resume_via.json --out run0 --resume", "run0", "--resume", "config",
      watch=["run0"]),
    C("resume-cost-weight", f"{IMP} cfg/resume_cost.json --out run0 --resume", "run0", "--resume",
      watch=["run0"]),
    C("resume-horizon", f"{IMP} cfg/resume_horizon.json --out run0 --resume", "run0", "--resume",
      watch=["run0"]),
    C("resume-n-components", f"{IMP} cfg/resume_n_components.json --out run0 --resume", "run0", "--resume",
      watch=["run0"]),
    C("resume-seed", f"{IMP} cfg/resume_seed.json --out run0 --resume", "run0", "--resume", watch=["run0"]),
    C("resume-optimizer-flag", f"{IMP} cfg/base.json --out run0 --resume --optimizer cmaes", "run0", "--resume",
      watch=["run0"]),
    C("resume-model-replaced", f"{IMP} cfg/swapped.json --out run_swapped --resume", "checkpoint.json",
      "another model", watch=["run_swapped"]),
    C("run-already-there", f"{IMP} cfg/base.json --out run0", "already holds a run", "--resume",
      watch=["run0"]),
    C("simulate-into-improve-run", f"{SIM} --out run0", "'improve' run", watch=["run0"]),
    C("demo-user-viapoint", f"{DEMO} --no-robot --out demo_via", "viapoint", "checkpoint.json",
      watch=["demo_via"]),
    C("demo-user-top", f"{DEMO} --no-robot --out demo_top", "model.json", watch=["demo_top"]),
    C("demo-user-bucket", f"{DEMO} --out demo_bucket", "bucket", "history.csv", watch=["demo_bucket"]),
    C("demo-user-panda", f"{DEMO} --out demo_panda", "panda", "result.json", watch=["demo_panda"]),
    C("demo-user-run", f"{DEMO} --no-robot --out demo_run", "viapoint", "'improve'", watch=["demo_run"]),
    # --- 2. sizes without limits ------------------------------------------------------------------------
    C("n-steps-huge", f"{IMP} cfg/n_steps_huge.json --out {{out}}", "task.n_steps", "GiB", "limit of 4 GiB",
      "--max-memory"),
    C("random-starts-huge", f"{IMP} cfg/random_huge.json --out {{out}}", "task.starts.random", "limit of 4 GiB"),
    C("popsize-huge", f"{IMP} cfg/popsize_huge.json --out {{out}}", "optimizer.popsize", "GiB", "limit"),
    C("popsize-huge-toml", f"{IMP} cfg/popsize_huge.toml --out {{out}}", "optimizer.popsize", "limit"),
    C("updates-huge", f"{IMP} cfg/updates_huge.json --out {{out}}", "optimizer.updates", "steps", "1e+10",
      "--max-steps"),
    C("compare-seeds-huge", "compare cfg/base.json --seeds 100000000 --out {out}", "runs", "steps", "limit"),
    C("limits-rollout-steps", f"{IMP} cfg/limits_steps.toml --out {{out}}", "steps", "limit of 10",
      "limits.rollout_steps"),
    C("max-memory-flag-raises", f"{IMP} cfg/n_steps_huge.json --max-memory 1000 --max-steps 1e15 --out m2.json",
      "m2.json", "not a folder", watch=["m2.json"]),
    C("max-steps-flag-raises", f"{IMP} cfg/updates_huge.json --max-steps 1e12 --out m2.json", "m2.json",
      "not a folder", watch=["m2.json"]),
    C("sim-duration-huge", f"{SIM} --duration 1e7 --out {{out}}", "--duration", "steps", "limit of 1e+06",
      "--max-steps"),
    C("sim-duration-inf", f"{SIM} --duration inf --out {{out}}", "--duration", "inf", "finite"),
    C("sim-time-scale-tiny", f"{SIM} --time-scale 1e-9 --out {{out}}", "--time-scale", "steps", "limit"),
    C("sim-max-steps-raises", f"{SIM} --duration 1e7 --max-steps 1e12 --out m2.json", "m2.json",
      "not a folder", watch=["m2.json"]),
    # --- 3. values that must be refused -----------------------------------------------------------------
    C("n-steps-bool", f"{IMP} cfg/n_steps_true.json --out {{out}}", "task.n_steps", "True", "integer"),
    C("n-components-bool", f"{IMP} cfg/n_components_true.json --out {{out}}", "model.n_components", "True"),
    C("cost-terminal-bool", f"{IMP} cfg/terminal_true.json --out {{out}}", "cost.terminal", "True", "number"),
    C("popsize-str", f"{IMP} cfg/popsize_str.json --out {{out}}", "optimizer.popsize", "'10'", "integer"),
    C("popsize-str-toml", f"{IMP} cfg/popsize_str.toml --out {{out}}", "optimizer.popsize", "'10'"),
    C("popsize-float", f"{IMP} cfg/popsize_float.json --out {{out}}", "optimizer.popsize", "10.7", "integer"),
    C("n-components-float", f"{IMP} cfg/n_components_float.json --out {{out}}", "model.n_components", "2.5"),
    C("goal-tol-inf", f"{IMP} cfg/goal_tol_inf.json --out {{out}}", "task.success.goal_tol", "inf", "finite"),
    C("dt-nan-toml", f"{IMP} cfg/dt_nan.toml --out {{out}}", "task.dt", "nan"),
    C("impedance-with-obstacles", f"{IMP} cfg/obstacles_and_impedance.json --out {{out}}", "task.obstacles",
      "impedance"),
    C("obstacle-radius-str", f"{IMP} cfg/radius_str.json --out {{out}}", "task.obstacles", "radius", "'0.1'"),
    C("sim-unstable-gmr", "simulate --model unstable_gmr3.json --scene empty --start 0.4,0,0.3 --out {out}",
      "--model", "unstable_gmr3.json", "not certified stable", "--allow-unstable"),
    C("sim-unstable-stableds", "simulate --model unstable_sds3.json --out {out}", "unstable_sds3.json",
      "stability condition (41)"),
    C("sim-allow-unstable", "simulate --model unstable_gmr3.json --scene empty --start 0.4,0,0.3 "
      "--allow-unstable --out m2.json", "m2.json", "not a folder", watch=["m2.json"]),
    C("sim-goal-unreachable", f"{SIM} --goal 5,5,0.03 --out {{out}}", "--goal", "[5.0, 5.0, 0.03]", "reach"),
    C("sim-goal-off-table", f"{SIM} --goal 0.5,0,0.5 --out {{out}}", "--goal", "z = 0.03"),
    C("sim-2d-model", "simulate --model m2.json --out {out}", "--model", "3-D", "2-D"),
    C("fit-K-zero", "fit --data good.csv -K 0 --out {out}", "-K", "got 0"),
    C("unknown-command", "train --out {out}", "'train'", "invalid choice"),
    # --- 4. checks before work (the model is fitted from data: no fit may start) ------------------------
    C("before-fit-via-dim", f"{IMP} cfg/src_via_dim.json --out {{out}}", "task.via_points[0]", "2 numbers", "3"),
    C("before-fit-start-in-obstacle", f"{IMP} cfg/src_start_in_obstacle.json --out {{out}}", "task.obstacles",
      "start 0"),
    C("before-fit-tool-spheres", f"{IMP} cfg/src_tool_radius.json --out {{out}}", "task.tool_spheres", "-1"),
    C("before-fit-scale-huge", f"{IMP} cfg/src_scale_huge.json --out {{out}}", "model.scale", "1e+300"),
    C("before-fit-k-bounds", f"{IMP} cfg/src_k_bounds.json --out {{out}}", "task.impedance.k_bounds", "3000"),
    C("before-fit-out-file", f"{IMP} cfg/src.json --out good.csv", "good.csv", "not a folder",
      watch=["good.csv"]),
    C("before-fit-out-under-file", f"{IMP} cfg/src.json --out good.csv/run", "good.csv/run", "not a directory",
      watch=["good.csv"]),
    C("before-fit-out-read-only", f"{IMP} cfg/src.json --out ro/run", "ro/run", watch=["ro"], nonroot=True),
    C("before-fit-run-there", f"{IMP} cfg/src.json --out run0", "already holds a run", watch=["run0"]),
    C("before-fit-optimizer-flag", f"{IMP} cfg/src.json --optimizer adam --out {{out}}", "optimizer.name",
      "'adam'", "xnes"),
    C("before-fit-exploration-flag", f"{IMP} cfg/src.json --exploration wild --out {{out}}",
      "optimizer.exploration", "'wild'", "paper"),
    C("before-fit-updates-zero", f"{IMP} cfg/src.json --updates 0 --out {{out}}", "optimizer.updates",
      "greater than or equal to 1", "got 0"),
    C("before-fit-compare-optimizers", "compare cfg/src.json --optimizers xnes,adam --out {out}", "'adam'"),
    C("before-benchmark-json-under-file", "benchmark lasa --shapes Sine --json good.csv/r.json", "--json",
      "good.csv", watch=["good.csv"], stdout_not=["LASA benchmark"]),
    C("before-benchmark-json-read-only", "benchmark lasa --shapes Sine --json ro/r.json", "--json", "ro",
      watch=["ro"], nonroot=True, stdout_not=["LASA benchmark"]),
    # --- 5. tracebacks and messages ---------------------------------------------------------------------
    C("config-deep-json", f"{IMP} cfg/deep.json --out {{out}}", "cfg/deep.json", "nested too deeply"),
    C("config-deep-toml", f"{IMP} cfg/deep.toml --out {{out}}", "cfg/deep.toml", "nested too deeply"),
    C("config-list", f"{IMP} cfg/list.json --out {{out}}", "cfg/list.json", "table", "list"),
    C("config-folder", f"{IMP} cfg/folder.json --out {{out}}", "cfg/folder.json", "is a folder"),
    C("config-syntax-toml", f"{IMP} cfg/syntax.toml --out {{out}}", "cfg/syntax.toml", "line 1"),
    C("model-path-int", f"{IMP} cfg/model_path_int.json --out {{out}}", "model.path", "5", "string"),
    C("model-path-deep", f"{IMP} cfg/model_path_deep.json --out {{out}}", "model.path", "deep_model.json",
      "nested too deeply"),
    C("model-deep-plot", "plot deep_model.json --out {out}.png", "deep_model.json", "nested too deeply"),
    C("model-truncated", "plot m_trunc.json --out {out}.png", "m_trunc.json", "not valid JSON"),
    C("model-missing-field", "plot m_noA.json --out {out}.png", "m_noA.json", "'A'", "missing"),
    C("checkpoint-truncated", f"{IMP} cfg/base.json --out ck_truncated --resume", "ck_truncated/checkpoint.json",
      "not valid JSON", watch=["ck_truncated"]),
    C("checkpoint-deep", f"{IMP} cfg/base.json --out ck_deep --resume", "ck_deep/checkpoint.json",
      "nested too deeply", watch=["ck_deep"]),
    C("checkpoint-missing-field", f"{IMP} cfg/base.json --out ck_no_n_rollouts --resume",
      "ck_no_n_rollouts/checkpoint.json", "'n_rollouts'", "missing", watch=["ck_no_n_rollouts"]),
    C("checkpoint-bad-count", f"{IMP} cfg/base.json --out ck_n_rollouts_str --resume", "checkpoint.json",
      "n_rollouts", "'x'", watch=["ck_n_rollouts_str"]),
    C("checkpoint-folder", f"{IMP} cfg/base.json --out ck_folder --resume", "ck_folder/checkpoint.json",
      "cannot read", "directory", watch=["ck_folder"]),
    C("manifest-damaged", f"{IMP} cfg/base.json --out ck_manifest --resume", "ck_manifest/.dspolicy-run.json",
      watch=["ck_manifest"]),
    C("sim-duration-zero", f"{SIM} --duration 0 --out {{out}}", "--duration", "> 0", "got 0"),
    C("benchmark-repetitions-zero", "benchmark lasa --shapes Sine --repetitions 0", "--repetitions", ">= 1",
      "got 0", stdout_not=["LASA benchmark"]),
    C("csv-huge-cell", "fit --data big.csv --out {out}", "big.csv", "line 12", "'x1'", "1e308", "1e+12"),
    C("csv-in-config", f"{IMP} cfg/model_source_big.json --out {{out}}", "model.source", "big.csv", "1e308"),
    C("npz-text", "fit --data text.npz --out {out}", "text.npz", "zip"),
]
CASES.append(Case("verbose-traceback", f"-v {IMP} cfg/list.json --out {{out}}", (), verbose=True))
assert len({c.id for c in CASES}) == len(CASES)


def _case_args(case):
    return [a.replace("{out}", f"o_{case.id}") for a in shlex.split(case.args)]


def _run_case(ws, case):
    before = {p: snapshot(ws / p) for p in case.watch}
    r = run_cli(_case_args(case), ws)
    r.before, r.after = before, {p: snapshot(ws / p) for p in case.watch}
    r.out_exists = any(p.name.startswith(f"o_{case.id}") for p in ws.iterdir())
    return r


#: the cases that ``make test-fast`` (``-m "not slow"``) runs: one or two of each class; all of them take ~2 minutes
FAST = {"own-model", "resume-via-points", "n-steps-huge", "random-starts-huge", "popsize-str", "sim-unstable-gmr",
        "before-fit-via-dim", "checkpoint-truncated", "csv-huge-cell", "config-deep-json"}


@pytest.fixture(scope="module")
def cli_results(ws, request):
    """The selected cases of :data:`CASES`, run three at a time (each a subprocess): ``{case id: Result}``."""
    chosen = {item.callspec.params["case"].id for item in request.session.items
              if getattr(item, "originalname", None) == "test_cli_refuses"}
    todo = [c for c in CASES if c.id in chosen and not (c.nonroot and is_root())]
    with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
        futures = {c.id: pool.submit(_run_case, ws, c) for c in todo}
        return {k: f.result() for k, f in futures.items()}


@pytest.mark.parametrize("case", [pytest.param(c, id=c.id, marks=() if c.id in FAST else pytest.mark.slow)
                                  for c in CASES])
def test_cli_refuses(case, cli_results):
    if case.nonroot and is_root():
        pytest.skip(ROOT_SKIP)
    r = cli_results[case.id]
    context = (case.args, r.rc, r.stderr[-2000:])
    if case.verbose:  # -v shows the exception with its traceback
        assert r.rc == 1 and "Traceback" in r.stderr and "ConfigError" in r.stderr, context
        return
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, context
    assert r.rc == 2, context
    errors = error_lines(r.stderr)
    assert len(errors) == 1, context
    line = errors[0]
    assert line.startswith("dspolicy: error: ") and line == r.stderr.strip().splitlines()[-1], context
    assert "[Errno" not in line and "Error:" not in line, line  # no Python exception text
    for needle in case.needles:
        assert needle.lower() in line.lower(), (needle, line)
    for marker in WORK_STARTED:  # refused before any fit, benchmark or demo part
        assert marker not in r.stderr and marker not in r.stdout, (marker, context)
    for text in case.stdout_not:
        assert text not in r.stdout, (text, r.stdout)
    assert not r.out_exists, f"{case.id}: left an output folder"
    for path in case.watch:  # nothing written, nothing lost
        assert r.after[path] == r.before[path], f"{case.id}: changed {path}"
    assert r.maxrss < MAX_RSS, f"{case.id}: peak memory {r.maxrss / GIB:.2f} GiB"


def test_cli_size_cases_are_refused_quickly(cli_results):
    """The size cases took seconds, not the minutes their allocation would (three run at once on 2 cores)."""
    slow = {k: round(r.seconds, 1) for k, r in cli_results.items()
            if any(w in k for w in ("huge", "tiny", "limits-", "over")) and r.seconds > 30}
    assert not slow


# --- two writers, a killed run, and its exact resume ------------------------------------------------------

def _history(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_second_writer_is_refused_and_a_killed_run_resumes_exactly(ws, tmp_path):
    out, log = tmp_path / "run", tmp_path / "first.log"
    cfg = ws / "cfg" / "lock.json"
    first = start_cli(["-q", "improve", cfg, "--out", out, "--updates", "100000", "--no-figures"], ws, log)
    try:
        deadline = time.monotonic() + 120
        while not ((out / "checkpoint.json").exists() and (out / ".dspolicy-lock").exists()):
            assert first.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the first run never wrote a checkpoint"
            time.sleep(0.1)
        for args in (["improve", cfg, "--out", out, "--resume", "--no-figures"],
                     ["improve", cfg, "--out", out, "--resume", "--updates", "3"]):
            second = run_cli(args, ws)
            assert first.poll() is None, "the first run ended before the second writer was refused"
            assert second.rc == 2 and "Traceback" not in second.stderr, second.stderr
            assert error_lines(second.stderr) == [second.stderr.strip().splitlines()[-1]]
            assert "another dspolicy process" in second.stderr and str(out) in second.stderr, second.stderr
            assert "fitting" not in second.stderr
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait(30)
    assert first.returncode == -signal.SIGKILL
    checkpoint = read_json(out / "checkpoint.json")  # whole: written atomically
    done = len(checkpoint["history"])
    assert done >= 1
    # the kill released the lock: a resume continues, and ends where an uninterrupted run ends
    total = done + 3
    resumed = run_cli(["-q", "improve", cfg, "--out", out, "--resume", "--updates", total, "--no-figures"], ws)
    assert resumed.rc == 0, resumed.stderr
    clean = run_cli(["-q", "improve", cfg, "--out", tmp_path / "clean", "--updates", total, "--no-figures"], ws)
    assert clean.rc == 0, clean.stderr
    a, b = (json.loads((p / "result.json").read_text()) for p in (out, tmp_path / "clean"))
    for key in ("final_cost", "via_point_errors", "rollouts", "updates", "unstable", "rollouts_to_success"):
        assert a[key] == b[key], key
    assert a["updates"] == total
    assert _history(out / "history.csv") == _history(tmp_path / "clean" / "history.csv")
    assert (out / "history.csv").read_bytes() == (tmp_path / "clean" / "history.csv").read_bytes()


# --- the demo: never a user's file, and its own files replaced -------------------------------------------

@pytest.mark.slow
def test_demo_twice_in_one_folder_replaces_only_its_own_files(tmp_path):
    out = tmp_path / "demo"
    args = ["-q", "demo", "--out", out, "--updates", "2", "--bucket-updates", "2", "--no-robot"]
    first = run_cli(args, tmp_path)
    assert first.rc == 0, first.stderr
    own = {"model.json", "metrics.json", "figure.png", "viapoint/result.json", "viapoint/history.csv",
           "viapoint/checkpoint.json", "viapoint/model.json"}
    assert own <= set(snapshot(out))
    (out / "notes.txt").write_text("the user's notes\n")
    (out / "viapoint" / "mine.csv").write_text("1,2,3\n")
    (out / "bucket").mkdir()
    (out / "bucket" / "model.json").write_text("the user's model\n")
    user = {k: v for k, v in snapshot(out).items() if k in ("notes.txt", "viapoint/mine.csv", "bucket/model.json")}
    second = run_cli(args, tmp_path)
    assert second.rc == 0, second.stderr
    after = snapshot(out)
    assert {k: after.get(k) for k in user} == user  # the user's files survive, byte for byte
    assert own <= set(after)
    assert read_json(out / "viapoint" / "result.json")["updates"] == 2  # a fresh run, not a resume to 4


# =====================================================================================================
# the Python API
# =====================================================================================================

def _schema_doc(**changes):
    return variant(base_config("model.json"), **changes)


BOOLS = ["task__n_steps", "task__dt", "optimizer__popsize", "optimizer__updates", "optimizer__seed",
         "optimizer__sigma0", "cost__terminal", "cost__via_point", "cost__collision_penalty", "model__n_components",
         "model__subsample", "model__eps", "model__scale", "model__random_state", "limits__memory_gib",
         "limits__rollout_steps", "task__success__goal_tol"]
STRINGS = [("optimizer__popsize", "10"), ("task__n_steps", "100"), ("task__dt", "0.01"), ("cost__terminal", "1"),
           ("model__n_components", "5"), ("limits__memory_gib", "4"), ("optimizer__seed", "0")]
FLOATS_FOR_INTS = [("optimizer__popsize", 10.7), ("optimizer__popsize", 10.0), ("model__n_components", 2.5),
                   ("task__n_steps", 50.5), ("optimizer__updates", 2.0), ("optimizer__seed", 0.5),
                   ("model__subsample", 2.0)]
NON_FINITE = [("task__success__goal_tol", float("inf")), ("task__success__via_point_tol", float("nan")),
              ("task__dt", float("inf")), ("optimizer__sigma0", float("nan")), ("cost__via_point", float("inf")),
              ("limits__rollout_steps", float("inf")), ("model__eps", float("-inf"))]
OUT_OF_RANGE = [("task__n_steps", 0), ("task__dt", -0.01), ("optimizer__popsize", 1), ("optimizer__updates", 0),
                ("cost__acceleration", -1.0), ("task__success__goal_tol", 0.0), ("limits__memory_gib", -4.0),
                ("model__subsample", 0), ("optimizer__sigma0_stiffness", 0.0)]
UNKNOWN_KEYS = [("model__sorce", "lasa:Sine"), ("task__via_point", [[1.0, 2.0]]), ("cost__jerk", 1.0),
                ("optimizer__lr", 0.1), ("limits__cpu", 2), ("task__success__tol", 0.1)]
#: the hint for a typo: the closest field of the key's own table
TYPO_HINTS = {"model__sorce": "source", "task__via_point": "via_points"}
WRONG_TYPES = [("task", "long"), ("cost", [1.0]), ("model", 5), ("task__success", "tight"),
               ("task__via_points", "a"), ("task__starts", 5), ("task__obstacles", {"type": "sphere"}),
               ("optimizer__name", 5), ("task__starts", {"random": 3}), ("model__demos", [0.5])]


def _field(dotted):
    return dotted.replace("__", ".")


@pytest.mark.parametrize("key", BOOLS)
def test_schema_refuses_a_boolean_for_a_number(key):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: True}))
    assert _field(key) in str(info.value) and "True" in str(info.value)


@pytest.mark.parametrize("key, value", STRINGS)
def test_schema_refuses_a_string_for_a_number(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    assert _field(key) in str(info.value) and repr(value) in str(info.value)


@pytest.mark.parametrize("key, value", FLOATS_FOR_INTS)
def test_schema_refuses_a_float_for_an_integer(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    assert _field(key) in str(info.value) and str(value) in str(info.value)


@pytest.mark.parametrize("key, value", NON_FINITE)
def test_schema_refuses_non_finite_numbers(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    msg = str(info.value)
    assert _field(key) in msg and str(value) in msg and "finite" in msg


@pytest.mark.parametrize("key, value", OUT_OF_RANGE)
def test_schema_refuses_zero_and_negative_sizes(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    msg = str(info.value)
    assert _field(key) in msg and f"got {value}" in msg and ("greater than" in msg)


@pytest.mark.parametrize("key, value", UNKNOWN_KEYS)
def test_schema_refuses_unknown_keys(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    hint = f"; did you mean '{TYPO_HINTS[key]}'?" if key in TYPO_HINTS else ""
    assert str(info.value) == f"{_field(key)}: unknown field{hint}"


@pytest.mark.parametrize("key, value", WRONG_TYPES)
def test_schema_refuses_wrong_types(key, value):
    with pytest.raises(ConfigError) as info:
        validate_config(_schema_doc(**{key: value}))
    msg = str(info.value)
    assert msg.startswith(_field(key)) and len(msg.splitlines()) == 1


@pytest.mark.parametrize("doc, needle", [([1, 2], "got a list"), ("model.json", "got a str"), (None, "NoneType"),
                                         ({"task": {}}, "model: required"), ({"modle": {}}, "'modle'")],
                         ids=["list", "string", "none", "no-model", "unknown-section"])
def test_schema_refuses_bad_documents(doc, needle):
    with pytest.raises(ConfigError, match=needle):
        validate_config(doc)


def test_schema_refuses_deep_nesting_in_free_form_fields():
    deep = [1.0]
    for _ in range(50):
        deep = [deep]
    with pytest.raises(ConfigError, match=r"task\.impedance\.force.*nested too deeply"):
        validate_config(_schema_doc(task__impedance={"k_bounds": [1.0, 2.0], "force": [{"force": deep}]}))


# --- tasks: every field checked before the fit ------------------------------------------------------------

@pytest.fixture
def no_fit(monkeypatch):
    """``StableDS.fit`` fails the test if it is called: the checks must come first."""
    def fit(self, *a, **k):
        raise AssertionError("StableDS.fit was called before the config was checked")

    monkeypatch.setattr(StableDS, "fit", fit)


def _src(**changes):
    return variant(source_config(), **changes)


BEFORE_FIT = [
    ("via-dim", dict(task__via_points=[[1.0, 2.0, 3.0]]), ["task.via_points[0]", "2 numbers", "got 3"]),
    ("start-dim", dict(task__starts=[[1.0, 2.0], [1.0]]), ["task.starts[1]"]),
    ("test-start-dim", dict(task__test_starts=[[1.0, 2.0, 3.0]]), ["task.test_starts[0]", "2 numbers"]),
    ("random-low-dim", dict(task__starts={"random": 3, "low": [0.0, 0.0, 0.0], "high": [1.0, 1.0, 1.0]}),
     ["task.starts.low"]),
    ("random-box", dict(task__starts={"random": 3, "low": [1.0, 1.0], "high": [0.0, 0.0]}), ["task.starts", "low"]),
    ("start-in-obstacle", dict(task__starts=[[-45.0, 0.0]], task__obstacles=[
        {"type": "sphere", "center": [-45.0, 0.0], "radius": 2.0}]), ["task.obstacles", "start 0"]),
    ("goal-in-obstacle", dict(task__obstacles=[{"type": "sphere", "center": [0.0, 0.0], "radius": 1.0}]),
     ["task.obstacles", "goal"]),
    ("obstacle-radius-str", dict(task__obstacles=[{"type": "sphere", "center": [9.0, 9.0], "radius": "1"}]),
     ["task.obstacles", "radius", "'1'"]),
    ("obstacle-center-str", dict(task__obstacles=[{"type": "sphere", "center": ["9", "9"], "radius": 1.0}]),
     ["task.obstacles", "center"]),
    ("obstacle-type", dict(task__obstacles=[{"type": "cone", "center": [9.0, 9.0]}]),
     ["task.obstacles", "'cone'", "sphere"]),
    ("obstacle-field", dict(task__obstacles=[{"type": "sphere", "center": [9.0, 9.0], "radius": 1.0, "r": 2}]),
     ["task.obstacles", "'r'"]),
    ("obstacle-radius-negative", dict(task__obstacles=[{"type": "sphere", "center": [9.0, 9.0], "radius": -1}]),
     ["task.obstacles", "radius", "-1"]),
    ("obstacle-dim", dict(task__obstacles=[{"type": "sphere", "center": [9.0, 9.0, 9.0], "radius": 1}]),
     ["task.obstacles", "3 entries"]),
    ("tool-radius", dict(task__tool_spheres=[[0.0, 0.0, -1.0]]), ["task.tool_spheres", "-1"]),
    ("tool-columns", dict(task__tool_spheres=[[0.0, 0.0, 0.0, 1.0]]), ["task.tool_spheres", "(J, 3)"]),
    ("impedance-obstacles", dict(task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0]},
                                 task__obstacles=[{"type": "sphere", "center": [9.0, 9.0], "radius": 1.0}]),
     ["task.obstacles", "impedance"]),
    ("impedance-tool", dict(task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0]},
                            task__tool_spheres=[[0.0, 0.0, 0.1]]), ["task.tool_spheres"]),
    ("impedance-force-dim", dict(task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0],
                                                                  "force": [0.0, 0.0, 8.0]}),
     ["task.impedance.force", "3 entries"]),
    ("impedance-k0", dict(task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0], "k0": 5000.0}),
     ["task.impedance.k0", "5000"]),
    ("impedance-dt", dict(task__dt=0.1, task__impedance={"k_bounds": [100.0, 3000.0]}), ["task.dt", "0.1"]),
    ("impedance-damping", dict(task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0], "damping": "x"}),
     ["task.impedance.damping", "'x'"]),
    ("stiffness-weight", dict(cost__stiffness=1.0), ["cost.stiffness", "impedance"]),
    ("scale-huge", dict(model__scale=1e300), ["model.scale", "1e+300"]),
    ("scale-tiny", dict(model__scale=1e-300), ["model.scale", "1e-300"]),
    ("demos-index", dict(model__demos=[0, 99]), ["model.demos", "99", "0..6"]),
    ("n-components-over-samples", dict(model__n_components=100000), ["model.n_components", "100000"]),
    ("subsample-over-length", dict(model__subsample=10**6), ["model.subsample", "at most 499"]),
    ("source-unknown", dict(model__source="lasa:Sin"), ["model.source", "'Sin'"]),
    ("source-missing-file", dict(model__source="nope.csv"), ["model.source", "nope.csv"]),
    ("starts-demos-needs-source", dict(model={"path": "PATH"}), ["task.starts", "'demos'"]),
]


@pytest.mark.parametrize("name, changes, needles", BEFORE_FIT, ids=[b[0] for b in BEFORE_FIT])
def test_build_task_checks_every_field_before_the_fit(name, changes, needles, ws, no_fit):
    doc = _src(**changes)
    if doc["model"].get("path") == "PATH":
        doc["model"]["path"] = str(ws / "m2.json")
    with pytest.raises(ConfigError) as info:
        build_task(doc)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    for needle in needles:
        assert needle in msg, (needle, msg)


MODEL_PATHS = [("missing", "nope.json", ["model.path", "no such"]),
               ("folder", "cfg", ["model.path", "cfg"]),
               ("gmr", "unstable_gmr3.json", ["model.path", "GMRDS"]),
               ("deep", "deep_model.json", ["model.path", "nested too deeply"]),
               ("truncated", "m_trunc.json", ["model.path", "m_trunc.json"]),
               ("unstable", "unstable_sds3.json", ["model.path", "(41)"])]


@pytest.mark.parametrize("name, path, needles", MODEL_PATHS, ids=[m[0] for m in MODEL_PATHS])
def test_prepare_task_names_a_bad_model_file(name, path, needles, ws):
    with pytest.raises(ConfigError) as info:
        prepare_task(base_config(ws / path))
    for needle in needles:
        assert needle in str(info.value)


@pytest.mark.parametrize("scale, needle", [(1e300, "1e+300"), (1e-300, "1e-300")])
def test_a_saved_model_out_of_float_range_is_refused(scale, needle, ws):
    with pytest.raises(ConfigError, match=rf"^model\.scale: .*{re.escape(needle)}"):
        prepare_task(variant(base_config(ws / "m2.json"), model__scale=scale))


SIZES = [("n-steps", dict(task__n_steps=10**9), "task.n_steps"),
         ("random-starts", dict(task__starts={"random": 10**8, "low": [0.0, 0.0], "high": [1.0, 1.0]}),
          "task.starts.random"),
         ("random-starts-in-list", dict(task__starts=[[0.5, 0.5], {"random": 10**9, "low": [0.0, 0.0],
                                                                   "high": [1.0, 1.0]}]), "task.starts[1].random"),
         ("random-test-starts", dict(task__test_starts={"random": 10**8, "low": [0.0, 0.0], "high": [1.0, 1.0]}),
          "task.test_starts.random"),
         ("popsize", dict(optimizer__popsize=10**9), "optimizer.popsize"),
         ("updates", dict(optimizer__updates=10**9), "optimizer.updates"),
         ("memory-limit", dict(limits={"memory_gib": 1e-6}), "limits.memory_gib"),
         ("steps-limit", dict(limits={"rollout_steps": 10.0}), "limits.rollout_steps")]


@pytest.mark.parametrize("name, changes, field", SIZES, ids=[s[0] for s in SIZES])
def test_sizes_are_refused_at_once_with_the_size_and_the_limit(name, changes, field, ws):
    t0 = time.perf_counter()
    with pytest.raises((ConfigError, LimitError)) as info:
        prepare_task(variant(base_config(ws / "m2.json"), **changes))
    assert time.perf_counter() - t0 < 5.0  # nothing of the refused size was drawn or allocated
    msg = str(info.value)
    assert field in msg and "above the limit of" in msg and "raise it with limits." in msg, msg


def test_raised_limits_let_a_big_task_through_the_checks(ws):
    doc = variant(base_config(ws / "m2.json"), task__n_steps=10**9, optimizer__popsize=1000,
                  limits={"memory_gib": 1e6, "rollout_steps": 1e20})
    task = prepare_task(doc)  # only checked: nothing of the run's size is allocated
    assert task.estimate()["memory_bytes"] > 100 * GIB


@pytest.mark.parametrize("far", [[-5000.0, 3000.0], [1e6, -1e6]])
def test_a_far_start_does_not_widen_the_success_tolerance(far, ws):
    near = prepare_task(base_config(ws / "m2.json")).tolerances()
    doc = variant(base_config(ws / "m2.json"), task__starts=[STARTS2[0], far])
    assert prepare_task(doc).tolerances() == near
    src = prepare_task(source_config()).tolerances()
    assert prepare_task(_src(task__starts=[far])).tolerances() == src
    # and a via-point that far is refused before any rollout, naming it
    with pytest.raises(ConfigError, match=r"task.via_points\[0\]: .* outside the region the demonstrations cover"):
        prepare_task(variant(base_config(ws / "m2.json"), task__via_points=[far]))


def test_a_run_from_a_far_start_does_not_report_success(ws):
    task = prepare_task(base_config(ws / "m2.json"))
    low, high = task.workspace_box()
    via = [float(high[0] + 0.9 * task.workspace_diagonal), float(low[1])]  # just inside the allowed reach
    doc = variant(base_config(ws / "m2.json"), task__starts=[[255.0, 255.0]], task__via_points=[via],
                  optimizer__updates=1)
    run = ImprovementRun(build_task(doc))
    result = run.run()
    assert max(result["via_point_errors"]) > 10 * run.via_tol
    assert result["success"] is False and result["rollouts_to_success"] is None


# --- the optimizers ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [lambda **k: XNES(np.zeros(4), 0.1, **k), lambda **k: CMAES(np.zeros(4), 0.1, **k),
                                  lambda **k: PIBB(np.zeros(4), 0.1, **k),
                                  lambda **k: make_optimizer("xnes", np.zeros(4), 0.1, **k)],
                         ids=["xnes", "cmaes", "pibb", "make_optimizer"])
def test_a_huge_population_is_refused_before_allocation(make):
    t0 = time.perf_counter()
    with pytest.raises(LimitError, match=r"^popsize: the run needs about .* GiB, above the limit of 4 GiB"):
        make(popsize=1_000_000_000)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("popsize", [10.7, True, "10", 1, -4], ids=["float", "bool", "str", "one", "negative"])
@pytest.mark.parametrize("cls", [XNES, CMAES, PIBB])
def test_a_population_size_must_be_an_integer_of_at_least_2(cls, popsize):
    with pytest.raises(ValueError, match=r"popsize must be an integer >= 2, got"):
        cls(np.zeros(3), 0.1, popsize=popsize)


def test_a_huge_dimension_and_a_small_memory_limit_are_refused():
    with pytest.raises(LimitError, match=r"x0 \(dimension m=100000\).*above the limit of 4 GiB"):
        XNES(np.zeros(100_000), 0.1)
    with pytest.raises(LimitError, match=r"popsize.*above the limit of 100 B; raise it with the max_memory"):
        CMAES(np.zeros(3), 0.1, popsize=10, max_memory=100)


def _told(cls, X=lambda A: A, f=lambda n: np.arange(n, dtype=float)):
    opt = cls(np.zeros(3), 0.1, popsize=4, seed=0)
    A = opt.ask()
    before = opt.get_state()
    try:
        opt.tell(X(A), f(4))
    finally:
        after = opt.get_state()
        assert after.evals == before.evals and after.iterations == before.iterations  # nothing recorded
        np.testing.assert_array_equal(after.mean, before.mean)


TELLS = [("fewer-rows", dict(X=lambda A: A[:3]), r"solutions has shape \(3, 3\); expected \(4, 3\)"),
         ("more-rows", dict(X=lambda A: np.vstack([A, A[:1]])), r"shape \(5, 3\); expected \(4, 3\)"),
         ("minus-inf", dict(f=lambda n: [1.0, -np.inf, 2.0, 3.0]), r"costs\[1\] is -inf"),
         ("nan-solution", dict(X=lambda A: np.where(np.eye(4, 3) > 0, np.nan, A)), r"solutions\[0, 0\] is nan"),
         ("costs-length", dict(f=lambda n: np.zeros(n + 1)), r"costs has shape \(5,\); expected \(4,\)"),
         ("costs-text", dict(f=lambda n: ["low"] * n), "costs must be an array of numbers")]


@pytest.mark.parametrize("name, kw, match", TELLS, ids=[t[0] for t in TELLS])
@pytest.mark.parametrize("cls", [XNES, CMAES, PIBB])
def test_tell_refuses_a_wrong_population_and_records_nothing(cls, name, kw, match):
    with pytest.raises(DSPolicyError, match=match):
        _told(cls, **kw)


def _state_files(tmp_path):
    opt = XNES(np.zeros(3), 0.1, popsize=4, seed=0)
    opt.save(tmp_path / "s.json")
    opt.save(tmp_path / "s.npz")
    text = (tmp_path / "s.json").read_text()
    doc = json.loads(text)
    raw = (tmp_path / "s.npz").read_bytes()
    files = {
        "deep.json": "[" * DEEP + "]" * DEEP, "truncated.json": text[: len(text) // 2], "empty.json": "",
        "list.json": "[]", "other.json": json.dumps({"format": "dspolicy-model"}),
        "version.json": json.dumps({**doc, "format_version": 7}),
        "missing.json": json.dumps({**doc, "state": {k: v for k, v in doc["state"].items() if k != "sigma"}}),
        "class.json": json.dumps({**doc, "class": "Adam"}),
    }
    for name, body in files.items():
        (tmp_path / name).write_text(body)
    (tmp_path / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    return tmp_path


STATE_FILES = [("deep.json", "nested too deeply"), ("truncated.json", "not valid JSON"), ("empty.json", "empty"),
               ("list.json", "JSON object"), ("other.json", "not a dspolicy-optimizer file"),
               ("version.json", "format_version 7"), ("missing.json", "'sigma'"), ("class.json", "'Adam'"),
               ("truncated.npz", "corrupt")]


@pytest.mark.parametrize("name, needle", STATE_FILES, ids=[s[0] for s in STATE_FILES])
def test_a_bad_optimizer_state_file_is_named(name, needle, tmp_path):
    path = _state_files(tmp_path) / name
    with pytest.raises(OptimizerStateError) as info:
        load_state(path)
    msg = str(info.value)
    assert str(path) in msg and needle in msg and len(msg.splitlines()) == 1


def test_an_optimizer_state_of_another_class_is_refused(tmp_path):
    XNES(np.zeros(3), 0.1, popsize=4, seed=0).save(tmp_path / "x.json")
    with pytest.raises(OptimizerStateError, match="XNESState, not a CMAESState"):
        CMAES.load(tmp_path / "x.json")


# --- model, data and JSON files ------------------------------------------------------------------------------

def _model_variants(ws):
    doc = json.loads((ws / "m2.json").read_text())
    K, d = doc["n_components"], doc["n_dims"]
    return {"list": [doc], "no_A": {k: v for k, v in doc.items() if k != "A"},
            "A_shape": {**doc, "A": np.zeros((K, d + 1, d)).tolist()},
            "A_nan": {**doc, "A": np.full((K, d, d), np.nan).tolist()},
            "priors": {**doc, "priors": [1.0] * K}, "version": {**doc, "format_version": 4},
            "class": {**doc, "class": "Pickle"}, "n_dims_bool": {**doc, "n_dims": True},
            "covariance": {**doc, "covariances_x": (-np.ones((K, d, d))).tolist()},
            "no_state": {k: v for k, v in doc.items() if k != "state"},
            "format": {**doc, "format": "sklearn"}}


MODEL_FILES = [("list", "not a dspolicy model file"), ("no_A", "missing field 'A'"), ("A_shape", "'A' has shape"),
               ("A_nan", "'A' contains NaN"), ("priors", "priors"), ("version", "format_version 4"),
               ("class", "'Pickle'"), ("n_dims_bool", "'n_dims' must be an integer"),
               ("covariance", "positive definite"), ("no_state", "'state'"), ("format", "not a dspolicy model")]


@pytest.mark.parametrize("name, needle", MODEL_FILES, ids=[m[0] for m in MODEL_FILES])
def test_a_bad_model_file_is_named_with_its_field(name, needle, ws, tmp_path):
    path = write_json(tmp_path / f"{name}.json", _model_variants(ws)[name])
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    msg = str(info.value)
    assert str(path) in msg and needle in msg and len(msg.splitlines()) == 1


@pytest.mark.parametrize("name, needle", [("deep_model.json", "nested too deeply"), ("m_trunc.json", "not valid"),
                                          ("cfg/empty.json", "empty file"), ("cfg", "Is a directory"),
                                          ("nope.json", "no such model file"),
                                          ("unstable_sds3.json", "stability condition (41)")])
def test_a_damaged_model_file_is_named(name, needle, ws):
    with pytest.raises(ModelFileError) as info:
        load_model(ws / name)
    assert str(ws / name) in str(info.value) and needle in str(info.value)


DATA_FILES = [("big.csv", ["line 12", "'x1'", "1e308", "1e+12"]), ("neg_big.csv", ["'x2'", "-1e308"]),
              ("nan.csv", ["line 12", "NaN"]), ("inf.csv", ["line 12", "'x1'"]), ("text.csv", ["'abc'", "'x1'"]),
              ("empty.csv", ["header row"]), ("header_only.csv", ["no data rows"]),
              ("unknown_col.csv", ["'y'", "x1..xd"]), ("short.csv", ["2 samples", "at least 3"]),
              ("t_back.csv", ["line 12", "t=0.05"]), ("fields.csv", ["line 12", "expected 4 fields"]),
              ("latin1.csv", ["UTF-8"]), ("folder.csv", ["is a folder"]), ("nope.csv", ["no such file"]),
              ("nopos.npz", ["'positions'"]), ("both.npz", ["'dt' and 'times'"]), ("huge.npz", ["1e+308", "1e+12"]),
              ("nan.npz", ["NaN"]), ("trunc.npz", ["zip"]), ("text.npz", ["zip"])]


@pytest.mark.parametrize("name, needles", DATA_FILES, ids=[d[0] for d in DATA_FILES])
def test_bad_demonstrations_are_named_with_the_line_and_the_value(name, needles, ws):
    with pytest.raises(DataError) as info:
        load_demonstrations(str(ws / name))
    msg = str(info.value)
    assert name in msg and len(msg.splitlines()) == 1 and "pickle" not in msg and "[Errno" not in msg
    for needle in needles:
        assert needle in msg, (needle, msg)


@pytest.mark.parametrize("source", ["lasa:", "synthetic:0d", "model.json", 5, "lasa:Sine;rm -rf"])
def test_an_unknown_data_source_is_refused(source):
    with pytest.raises(DataError, match="source|LASA shape"):
        load_demonstrations(source)


@pytest.mark.parametrize("body, expect, needle", [
    ("[" * DEEP + "]" * DEEP, None, "nested too deeply"), ("[1, 2]", dict, "expected a JSON object"),
    ("{'a': 1}", None, "line 1, column 2"), (b"\xff\xfe{}", None, "not UTF-8"), ("1" * 5000, None, "not valid JSON"),
    ("", None, "empty file")], ids=["deep", "list", "quotes", "utf16", "huge-int", "empty"])
def test_read_json_names_the_file(body, expect, needle, tmp_path):
    path = tmp_path / "doc.json"
    path.write_bytes(body if isinstance(body, bytes) else body.encode())
    with pytest.raises(FileFormatError) as info:
        read_json(path, expect=expect)
    assert str(info.value).startswith(f"{path}: ") and needle in str(info.value)


def test_atomic_writes_keep_the_old_file_when_they_fail(tmp_path):
    path = tmp_path / "result.json"
    io_write_json(path, {"a": 1})
    old = path.read_bytes()
    with pytest.raises(TypeError, match="object"):
        io_write_json(path, {"a": object()})
    with pytest.raises(TypeError):
        atomic_write(path, 5)
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    with pytest.raises(OSError, match="result.json/x.json"):
        atomic_write(path / "x.json", "{}")
    assert path.read_bytes() == old


def test_a_second_writer_of_a_run_folder_is_refused_in_process(tmp_path):
    with RunDir(tmp_path / "run", "improve", RUN_FILES).open():
        t0 = time.perf_counter()
        with pytest.raises(RunDirError, match="another dspolicy process is writing"):
            RunDir(tmp_path / "run", "improve", RUN_FILES).open()
        assert time.perf_counter() - t0 < 1.0
    RunDir(tmp_path / "run", "improve", RUN_FILES).open().close()  # released with the first


def test_a_user_file_is_never_deleted_by_a_fresh_run(tmp_path):
    out = tmp_path / "run"
    with RunDir(out, "fit", ["model.json"], owner="demo").open() as rd:
        atomic_write(rd.path("model.json"), "ours")
    (out / "notes.txt").write_text("mine")
    with RunDir(out, "fit", ["model.json"], owner="demo").open(fresh=True):
        pass
    assert (out / "notes.txt").read_text() == "mine" and not (out / "model.json").exists()
    with pytest.raises(RunDirError, match="notes.txt"):  # a run that would write the user's file
        RunDir(out, "fit", ["model.json", "notes.txt"], owner="demo").check(fresh=True)
    assert (out / "notes.txt").read_text() == "mine"


RESUMES = [("via-points", dict(task__via_points=[[0.0, 0.0]]), {}), ("cost", dict(cost__via_point=3.0), {}),
           ("horizon", dict(task__n_steps=51), {}), ("dt", dict(task__dt=0.02), {}),
           ("n-components", dict(model__n_components=4), {}), ("starts", dict(task__starts=STARTS2[:2]), {}),
           ("popsize", dict(optimizer__popsize=6), {}), ("sigma0", dict(optimizer__sigma0=0.2), {}),
           ("seed", {}, {"seed": 3}), ("optimizer", {}, {"optimizer": "pibb"}),
           ("exploration", {}, {"exploration": "paper"})]


@pytest.mark.parametrize("name, changes, overrides", RESUMES, ids=[r[0] for r in RESUMES])
def test_a_resume_of_another_task_is_refused_and_writes_nothing(name, changes, overrides, ws, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ws / "run0", out)
    before = snapshot(out)
    run = ImprovementRun(build_task(variant(base_config(ws / "m2.json"), **changes)), str(out), **overrides)
    with pytest.raises(RunDirError, match=r"another task or model .*--resume needs the same config"):
        run.open(resume=True)
    assert snapshot(out) == before


def test_a_resume_with_more_updates_is_the_same_run(ws, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ws / "run0", out)
    with ImprovementRun(build_task(base_config(ws / "m2.json")), str(out), updates=5).open(resume=True) as run:
        assert len(run.history) == 2 and run.settings["updates"] == 5


CHECKPOINTS = [("n_rollouts_neg", "n_rollouts"), ("snapshots_int", "snapshots"), ("history_short", "history"),
               ("state_format", "dspolicy-optimizer"), ("no_config_hash", "'config_hash'"),
               ("truncated", "not valid JSON"), ("folder", "directory")]


@pytest.mark.parametrize("name, needle", CHECKPOINTS, ids=[c[0] for c in CHECKPOINTS])
def test_a_damaged_checkpoint_is_refused_in_process(name, needle, ws, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ws / f"ck_{name}", out)
    before = snapshot(out)
    run = ImprovementRun(build_task(base_config(ws / "m2.json")), str(out))
    with pytest.raises((CheckpointError, FileFormatError)) as info:
        run.open(resume=True)
    msg = str(info.value)
    assert str(out / "checkpoint.json") in msg and needle in msg and len(msg.splitlines()) == 1
    assert snapshot(out) == before
