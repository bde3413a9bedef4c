"""Helpers of ``tests/test_bad_input.py`` (not a test module): the workspace of bad files, and the CLI harness.

- :func:`build_workspace` writes, once per module, every file the cases read: small model files
  (a fitted 2-D StableDS, a 3-D linear StableDS at the bucket's goal, unstable models), task configs
  (JSON and TOML) and their bad variants, CSV and NPZ demonstrations with bad cells, files nested
  100,000 levels deep, a finished improvement run and damaged copies of its checkpoint, folders of a
  user's files (where the demo and the runs must write nothing), and a read-only folder.
- :func:`run_cli` runs ``python -m dspolicy.cli ARGS`` in a subprocess and records its exit
  status, output, wall time and peak memory (the child's own ``VmHWM``), and :func:`snapshot` the files and
  bytes of a folder, so that a case can show that nothing was left and nothing lost.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dspolicy import GMRDS, StableDS
from dspolicy._cliutil import FIT_FILES
from dspolicy._rundir import RunDir
from dspolicy.data import make_synthetic, save_csv
from dspolicy.improve import ImprovementRun, build_task
from dspolicy.scenes import BUCKET_GOAL

#: the data of the session's small 2-D fit (conftest ``small_stable_fit(2, "mse", 3)``)
DEMOS2 = make_synthetic(n_demos=3, n_steps=60, d=2, seed=1)
STARTS2 = DEMOS2.positions[:, 0].tolist()
VIA2 = DEMOS2.positions[0, 30:31].tolist()
DEEP = 100_000
#: the environment of every subprocess: headless MuJoCo, no terminal
ENV = {**os.environ, "MUJOCO_GL": "egl", "COLUMNS": "80"}
ENV.pop("PYTHONWARNINGS", None)


def base_config(model_path):
    """The tiny improvement task: the small 2-D model, 3 starts, 50 steps, one via-point, popsize 4, 2 updates."""
    return {"model": {"path": str(model_path)},
            "task": {"starts": STARTS2, "dt": 0.01, "n_steps": 50, "via_points": VIA2},
            "cost": {"terminal": 1.0, "via_point": 1.0},
            "optimizer": {"name": "xnes", "popsize": 4, "updates": 2, "seed": 0}}


def source_config():
    """A task whose model is fitted from data (LASA Sine, every 10th sample, K = 2): checks must precede the fit."""
    return {"model": {"source": "lasa:Sine", "subsample": 10, "n_components": 2},
            "task": {"starts": "demos", "dt": 0.01, "n_steps": 50, "via_points": [[-30.0, 5.0]]},
            "cost": {"terminal": 1.0, "via_point": 1.0},
            "optimizer": {"name": "xnes", "popsize": 4, "updates": 2, "seed": 0}}


def variant(doc, **changes):
    """A copy of ``doc`` with ``section__key=value`` (``task__success__goal_tol=...``) set; ``None`` deletes."""
    out = copy.deepcopy(doc)
    for dotted, value in changes.items():
        *parents, key = dotted.split("__")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        if value is None:
            node.pop(key, None)
        else:
            node[key] = value
    return out


def write_json(path, doc):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))  # inf and nan as Infinity and NaN, as Python's json reads them
    return path


def linear_stable3(rate=3.0):
    g = np.array(BUCKET_GOAL)
    return StableDS.from_arrays([1.0], [g], [0.01 * np.eye(3)], [-rate * np.eye(3)], g)


def unstable_gmr3():
    """A GMRDS with ``A = +3 I``: flagrantly unstable (every path leaves the goal)."""
    g, A = np.array(BUCKET_GOAL), 3.0 * np.eye(3)
    return GMRDS.from_arrays([1.0], [g], [0.01 * np.eye(3)], [A], g, b=[-A @ g])


def snapshot(path):
    """``{relative name: bytes}`` of every file under ``path`` (folders as ``None``); ``None`` if it does not exist."""
    path = Path(path)
    if not os.path.lexists(path):
        return None
    if path.is_file():
        return {".": path.read_bytes()}
    out = {}
    for p in sorted(path.rglob("*")):
        out[str(p.relative_to(path))] = p.read_bytes() if p.is_file() else None
    return out


# --- the workspace --------------------------------------------------------------------------------------

def _csv_text(rows_patch=None, header="demo,t,x1,x2", n=20):
    lines = [header] + [f"0,{0.1 * i:.1f},{-10 + 0.5 * i:.1f},{2.0 - 0.1 * i:.1f}" for i in range(n)]
    if rows_patch:
        lines[11] = rows_patch  # line 12 of the file
    return "\n".join(lines) + "\n"


def _data_files(w):
    (w / "big.csv").write_text(_csv_text("0,1.0,1e308,1.0"))
    (w / "neg_big.csv").write_text(_csv_text("0,1.0,2.0,-1e308"))
    (w / "nan.csv").write_text(_csv_text("0,1.0,nan,1.0"))
    (w / "inf.csv").write_text(_csv_text("0,1.0,inf,1.0"))
    (w / "text.csv").write_text(_csv_text("0,1.0,abc,1.0"))
    (w / "empty.csv").write_text("")
    (w / "header_only.csv").write_text("demo,t,x1,x2\n")
    (w / "unknown_col.csv").write_text(_csv_text(header="demo,t,x1,y"))
    (w / "short.csv").write_text("demo,t,x1,x2\n0,0,1,2\n0,0.1,1,2\n")
    (w / "t_back.csv").write_text(_csv_text("0,0.05,1.0,1.0"))
    (w / "fields.csv").write_text(_csv_text("0,1.0,1.0"))
    (w / "latin1.csv").write_bytes(b"demo,t,x1,x2\n0,0,1,\xe9\n")
    (w / "folder.csv").mkdir()
    save_csv(DEMOS2, w / "good.csv")
    np.savez(w / "nopos.npz", foo=np.zeros(3))
    np.savez(w / "both.npz", positions=np.zeros((1, 20, 2)), dt=0.1, times=np.tile(np.arange(20.0), (1, 1)))
    np.savez(w / "huge.npz", positions=np.full((1, 20, 2), 1e308), dt=0.1)
    np.savez(w / "nan.npz", positions=np.full((1, 20, 2), np.nan), dt=0.1)
    raw = (w / "nopos.npz").read_bytes()
    (w / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    (w / "text.npz").write_text("positions = [1, 2, 3]\n")


def _model_files(w, model2):
    model2.save(w / "m2.json")
    linear_stable3().save(w / "lin3.json")
    unstable_gmr3().save(w / "unstable_gmr3.json")
    doc = json.loads((w / "lin3.json").read_text())
    g = np.array(doc["attractor"])
    bad = {**doc, "A": [(3.0 * np.eye(3)).tolist()], "b": [(-3.0 * g).tolist()]}
    write_json(w / "unstable_sds3.json", bad)  # a StableDS file that breaks (41)
    text = (w / "m2.json").read_text()
    (w / "m_trunc.json").write_text(text[: len(text) // 2])
    doc2 = json.loads(text)
    write_json(w / "m_noA.json", {k: v for k, v in doc2.items() if k != "A"})
    write_json(w / "m_nanA.json", {**doc2, "A": np.full(np.shape(doc2["A"]), np.nan).tolist()})
    (w / "deep_model.json").write_text('{"a":' * DEEP + "1" + "}" * DEEP)


def _configs(w):
    c = w / "cfg"
    c.mkdir()
    base = base_config(w / "m2.json")
    src = source_config()
    write_json(c / "base.json", base)
    (c / "base.toml").write_text(
        f'[model]\npath = "{w / "m2.json"}"\n[task]\nstarts = {json.dumps(STARTS2)}\ndt = 0.01\nn_steps = 50\n'
        f'via_points = {json.dumps(VIA2)}\n[cost]\nterminal = 1.0\nvia_point = 1.0\n'
        f'[optimizer]\nname = "xnes"\npopsize = 4\nupdates = 2\nseed = 0\n')
    toml = (c / "base.toml").read_text()
    (c / "popsize_str.toml").write_text(toml.replace("popsize = 4", 'popsize = "10"'))
    (c / "popsize_huge.toml").write_text(toml.replace("popsize = 4", "popsize = 1000000000"))
    (c / "goal_tol_inf.toml").write_text(toml + "[task.success]\ngoal_tol = inf\n")
    (c / "dt_nan.toml").write_text(toml.replace("dt = 0.01", "dt = nan"))
    (c / "bool_steps.toml").write_text(toml.replace("n_steps = 50", "n_steps = true"))
    (c / "limits_steps.toml").write_text(toml + "[limits]\nrollout_steps = 10\n")
    (c / "model_int.toml").write_text("model = 5\n")
    (c / "empty.toml").write_text("")
    (c / "syntax.toml").write_text("[model\npath = ")
    (c / "deep.toml").write_text("a = " + "[" * DEEP + "]" * DEEP + "\n")
    configs = {
        "n_steps_huge": variant(base, task__n_steps=1_000_000_000),
        "random_huge": variant(base, task__starts={"random": 100_000_000, "low": [0.0, 0.0], "high": [1.0, 1.0]}),
        "test_random_huge": variant(base, task__test_starts={"random": 100_000_000, "low": [0.0, 0.0],
                                                             "high": [1.0, 1.0]}),
        "popsize_huge": variant(base, optimizer__popsize=1_000_000_000),
        "updates_huge": variant(base, optimizer__updates=1_000_000_000),
        "memory_tiny": variant(base, limits={"memory_gib": 1e-6}),
        "n_steps_true": variant(base, task__n_steps=True),
        "n_components_true": variant(src, model__n_components=True),
        "terminal_true": variant(base, cost__terminal=True),
        "popsize_str": variant(base, optimizer__popsize="10"),
        "popsize_float": variant(base, optimizer__popsize=10.7),
        "n_components_float": variant(src, model__n_components=2.5),
        "goal_tol_inf": variant(base, task__success={"goal_tol": float("inf")}),
        "obstacles_and_impedance": variant(base, task__dt=0.001, task__obstacles=[
            {"type": "sphere", "center": [5.0, 5.0], "radius": 0.1}],
            task__impedance={"k_bounds": [100.0, 3000.0]}),
        "radius_str": variant(base, task__obstacles=[{"type": "sphere", "center": [5.0, 5.0], "radius": "0.1"}]),
        "unknown_key": variant(base, task__via_point=[[1.0, 2.0]]),
        "unknown_section": {**base, "tasks": {}},
        "via_str": variant(base, task__via_points="a"),
        "model_path_int": variant(base, model={"path": 5}),
        "model_path_deep": variant(base, model={"path": str(w / "deep_model.json")}),
        "model_path_gmr": variant(base, model={"path": str(w / "unstable_gmr3.json")}),
        "model_source_big": variant(src, model__source=str(w / "big.csv")),
        # checked before the fit: the model comes from data
        "src_via_dim": variant(src, task__via_points=[[1.0, 2.0, 3.0]]),
        "src_start_dim": variant(src, task__starts=[[1.0]]),
        "src_start_in_obstacle": variant(src, task__starts=[[-45.0, 0.0]],
                                         task__obstacles=[{"type": "sphere", "center": [-45.0, 0.0], "radius": 2.0}]),
        "src_tool_radius": variant(src, task__tool_spheres=[[0.0, 0.0, -1.0]]),
        "src_scale_huge": variant(src, model__scale=1e300),
        "src_scale_neg": variant(src, model__scale=-1.0),
        "src_k_bounds": variant(src, task__dt=0.001, task__impedance={"k_bounds": [3000.0, 100.0]}),
        "src_force_dim": variant(src, task__dt=0.001, task__impedance={"k_bounds": [100.0, 3000.0],
                                                                       "force": [0.0, 0.0, 8.0]}),
        "src_random_huge": variant(src, task__starts={"random": 100_000_000, "low": [0.0, 0.0], "high": [1.0, 1.0]}),
        "src": src,
        # a resume must be of the same task
        "resume_via": variant(base, task__via_points=[[v + 1.0 for v in VIA2[0]]]),
        "resume_cost": variant(base, cost__terminal=2.0),
        "resume_horizon": variant(base, task__n_steps=60),
        "resume_n_components": variant(base, model__n_components=3),
        "resume_seed": variant(base, optimizer__seed=1),
        "resume_popsize": variant(base, optimizer__popsize=5),
        "own_model": variant(base, model={"path": str(w / "F" / "model.json")}),
        "own_model_dotted": variant(base, model={"path": f"{w / 'F'}/../F/./model.json"}),
        "fit_model": variant(base, model={"path": str(w / "fitF" / "model.json")}),
        "swapped": variant(base, model={"path": str(w / "mA.json")}),
        "lock": variant(base, task__n_steps=1000),
    }
    for name, doc in configs.items():
        write_json(c / f"{name}.json", doc)
    write_json(c / "list.json", [base])
    (c / "empty.json").write_text("")
    (c / "latin1.json").write_bytes(b'{"model": {"path": "\xe9"}}')
    (c / "deep.json").write_text("[" * DEEP + "]" * DEEP)
    (c / "folder.json").mkdir()
    return base


def _checkpoints(w):
    """Copies of the finished run ``run0`` with a damaged ``checkpoint.json`` (or manifest)."""
    text = (w / "run0" / "checkpoint.json").read_text()
    doc = json.loads(text)

    def without(key):
        return json.dumps({k: v for k, v in doc.items() if k != key})

    def with_(path, value):
        d = copy.deepcopy(doc)
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        return json.dumps(d)

    damaged = {
        "truncated": text[: len(text) // 2], "empty": "", "deep": "[" * DEEP + "]" * DEEP, "list": "[1, 2]",
        "no_n_rollouts": without("n_rollouts"), "no_optimizer_state": without("optimizer_state"),
        "no_config_hash": without("config_hash"), "version": with_(["version"], 99),
        "n_rollouts_str": with_(["n_rollouts"], "x"), "n_rollouts_neg": with_(["n_rollouts"], -4),
        "history_short": with_(["history"], []), "snapshots_int": with_(["snapshots"], 5),
        "popsize_bool": with_(["optimizer_state", "state", "popsize"], True),
        "state_format": with_(["optimizer_state", "format"], "pickle"),
        "binary": "\x00\x01 not json",
    }
    for name, body in damaged.items():
        shutil.copytree(w / "run0", w / f"ck_{name}")
        (w / f"ck_{name}" / "checkpoint.json").write_text(body)
    shutil.copytree(w / "run0", w / "ck_folder")
    (w / "ck_folder" / "checkpoint.json").unlink()
    (w / "ck_folder" / "checkpoint.json").mkdir()
    shutil.copytree(w / "run0", w / "ck_manifest")
    (w / "ck_manifest" / ".dspolicy-run.json").write_text("[1]")


def _user_folders(w, model2):
    """Folders holding a user's files: the runs and the demo must refuse them and change nothing."""
    for name, files in {"user_improve": ["result.json"], "user_fit": ["figure.png", "notes.txt"],
                        "user_sim": ["result.json"], "user_compare": ["compare.json"],
                        "demo_via/viapoint": ["result.json", "checkpoint.json"],
                        "demo_via/bucket": ["model.json"], "demo_top": ["model.json"],
                        "demo_bucket/bucket": ["history.csv"], "demo_panda/bucket/panda": ["result.json"]}.items():
        (w / name).mkdir(parents=True)
        for f in files:
            (w / name / f).write_text('{"mine": true}' if f == "checkpoint.json" else f"the user's {f}\n")
    (w / "demo_run").mkdir()
    shutil.copytree(w / "run0", w / "demo_run" / "viapoint")  # a run the user made with dspolicy improve
    shutil.copytree(w / "run0", w / "F")  # F/model.json is the improved model of a run in F
    with RunDir(w / "fitF", "fit", FIT_FILES).open() as rd:  # a dspolicy fit folder
        model2.save(rd.path("model.json"))
    (w / "ro").mkdir()
    (w / "ro" / "keep.txt").write_text("read-only\n")
    os.chmod(w / "ro", 0o555)


def build_workspace(w, model2):
    """Every file the cases read, under ``w``; ``model2`` is a fitted 2-D StableDS (the data ``DEMOS2``)."""
    w = Path(w)
    _data_files(w)
    _model_files(w, model2)
    base = _configs(w)
    ImprovementRun(build_task(base), str(w / "run0")).run()  # a finished run of cfg/base.json
    shutil.copy(w / "m2.json", w / "mA.json")
    ImprovementRun(build_task(json.loads((w / "cfg" / "swapped.json").read_text())), str(w / "run_swapped")).run()
    linear2 = StableDS.from_arrays([1.0], [DEMOS2.goal], [np.eye(2)], [-2.0 * np.eye(2)], DEMOS2.goal)
    linear2.save(w / "mA.json")  # the model of run_swapped replaced by another one after the run
    _checkpoints(w)
    _user_folders(w, model2)
    return w


# --- the subprocess harness -----------------------------------------------------------------------------

@dataclass
class Result:
    rc: int
    stdout: str
    stderr: str
    seconds: float
    maxrss: int  # bytes
    before: dict = field(default_factory=dict)
    after: dict = field(default_factory=dict)
    out_exists: bool = False


#: runs the CLI and writes the process's own peak resident memory (VmHWM, kB) to argv[1] on exit.  ru_maxrss
#: from wait4 cannot be used: Linux carries the parent's peak into the child at fork/exec, so every child of a
#: big pytest process would report the parent's size
_MEASURED = ("import sys\n"
             "from dspolicy.cli import main\n"
             "out = sys.argv.pop(1)\n"
             "try:\n"
             "    code = main(sys.argv[1:])\n"
             "finally:\n"
             "    hwm = [ln.split()[1] for ln in open('/proc/self/status') if ln.startswith('VmHWM:')]\n"
             "    open(out, 'w').write(hwm[0] if hwm else '0')\n"
             "sys.exit(code)\n")


def run_cli(args, cwd, timeout=240, env=None):
    """``python -m dspolicy.cli ARGS`` in ``cwd``: a :class:`Result` with the peak memory of the process."""
    hwm = tempfile.NamedTemporaryFile(suffix=".hwm", delete=False)
    hwm.close()
    argv = [sys.executable, "-c", _MEASURED, hwm.name, *[str(a) for a in args]]
    with tempfile.TemporaryFile() as fo, tempfile.TemporaryFile() as fe:
        t0 = time.perf_counter()
        p = subprocess.Popen(argv, cwd=cwd, stdout=fo, stderr=fe, stdin=subprocess.DEVNULL, env=env or ENV)
        killer = threading.Timer(timeout, p.kill)
        killer.start()
        try:
            _, status, usage = os.wait4(p.pid, 0)
        finally:
            killer.cancel()
        p.returncode = os.waitstatus_to_exitcode(status)
        seconds = time.perf_counter() - t0
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read().decode("utf-8", "replace"), fe.read().decode("utf-8", "replace")
    try:
        with open(hwm.name) as fh:
            peak = int(fh.read().strip() or 0) * 1024
    except (OSError, ValueError):  # killed before it could write: fall back on wait4's (upper) bound
        peak = usage.ru_maxrss * 1024
    finally:
        os.unlink(hwm.name)
    return Result(p.returncode, out, err, seconds, peak)


def start_cli(args, cwd, log):
    """``python -m dspolicy.cli ARGS`` started in the background (output to the file ``log``)."""
    fh = open(log, "wb")  # noqa: SIM115 - closed by the caller's process end
    argv = [sys.executable, "-m", "dspolicy.cli", *[str(a) for a in args]]
    return subprocess.Popen(argv, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=ENV)


def error_lines(stderr):
    """The lines of ``stderr`` that report an error (``dspolicy: error: ...``, or anything else saying error)."""
    return [ln for ln in stderr.splitlines() if "error" in ln.lower()]


def is_root():
    return hasattr(os, "geteuid") and os.geteuid() == 0
