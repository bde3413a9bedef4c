"""The command line without the ``robot`` extra, and ``--version`` / ``python -m dspolicy``.

The robot's packages are hidden from a fresh interpreter with a ``sys.modules``
blocker: an entry set to None makes ``import mujoco`` raise
:class:`ModuleNotFoundError` and :func:`importlib.util.find_spec` return None,
as if the package were not installed.  A fresh virtual environment without the
extra is in ``tests/test_lean_install.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import pytest
from cli_helpers import linear_ds_file

from dspolicy._cliutil import ArgumentError, missing_robot_package, needs_robot

ROOT = Path(__file__).resolve().parents[2]
HINT = "pip install 'dspolicy[robot]'"


def pyproject_version():
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]["version"]


def run_hidden(argv, hidden, cwd):
    """``dspolicy ARGV`` in a fresh interpreter in which the modules ``hidden`` cannot be imported."""
    code = (f"import sys\nfor m in {list(hidden)!r}:\n    sys.modules[m] = None\n"
            f"from dspolicy.cli import main\nsys.exit(main({[str(a) for a in argv]!r}))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=600)


def robot_model(tmp_path):
    return linear_ds_file(tmp_path / "m3.json", 3, [0.5, 0.0, 0.1])


SIM_ARGS = ["--scene", "empty", "--start", "0.4,0.1,0.3"]


@pytest.mark.parametrize("hidden, package", [(["mujoco"], "mujoco"), (["PIL"], "Pillow")])
def test_simulate_without_the_robot_exits_2_with_the_install_hint(tmp_path, hidden, package):
    # PIL: only --render needs it, so the render is asked for; mujoco is missing before any run
    render = ["--render", tmp_path / "run.gif"] if package == "Pillow" else []
    if package == "Pillow":
        pytest.importorskip("mujoco")
        pytest.importorskip("gymnasium_robotics")
    out = tmp_path / "sim"
    p = run_hidden(["simulate", "--model", robot_model(tmp_path), *SIM_ARGS, "--duration", "0.2", "--out", out,
                    *render], hidden, tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert lines == [f"dspolicy: error: 'dspolicy simulate' needs the robot extra ({package} is not installed): "
                     f"{HINT}"], p.stderr
    if package == "mujoco":  # refused before the run: nothing written
        assert not out.exists()


def test_simulate_without_gymnasium_robotics_names_it(tmp_path):
    pytest.importorskip("mujoco")  # the Panda model is looked for once MuJoCo has loaded
    p = run_hidden(["simulate", "--model", robot_model(tmp_path), *SIM_ARGS, "--out", tmp_path / "sim"],
                   ["gymnasium_robotics"], tmp_path)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert p.stderr.strip() == (f"dspolicy: error: 'dspolicy simulate' needs the robot extra (gymnasium-robotics "
                                f"is not installed): {HINT}")
    assert not (tmp_path / "sim").exists()


def test_simulate_input_errors_come_before_the_missing_robot(tmp_path):
    # a 2-D model is refused as such, without MuJoCo as with it
    model = linear_ds_file(tmp_path / "m2.json", 2, [0.0, 0.0])
    p = run_hidden(["simulate", "--model", model, *SIM_ARGS], ["mujoco"], tmp_path)
    assert p.returncode == 2 and "needs a 3-D model" in p.stderr and HINT not in p.stderr, p.stderr


def test_missing_robot_package_names_the_first_one_hidden(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium_robotics", None)
    assert missing_robot_package() in ("mujoco", "gymnasium-robotics")  # mujoco may be missing for real
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert missing_robot_package() == "mujoco"


def test_needs_robot_turns_only_the_robots_packages_into_an_input_error():
    def command(name):
        def run(args):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return run

    args = SimpleNamespace(command="simulate")
    with pytest.raises(ArgumentError, match=r"needs the robot extra \(mujoco is not installed\)"):
        needs_robot(command("mujoco.viewer"))(args)
    with pytest.raises(ModuleNotFoundError) as info:  # another missing module is a bug, not an input error
        needs_robot(command("scipy"))(args)
    assert not isinstance(info.value, ArgumentError) and info.value.name == "scipy"
    assert needs_robot(lambda a: 7)(args) == 7


@pytest.mark.slow  # the demo's fit and one via-point update (20-40 s on 2 cores)
def test_demo_without_the_robot_skips_it_and_says_so(tmp_path):
    out = tmp_path / "demo"
    p = run_hidden(["demo", "--updates", "1", "--out", out], ["mujoco"], tmp_path)
    assert p.returncode == 0, (p.stdout, p.stderr)
    skip = [ln for ln in p.stdout.splitlines() if "skipping the robot part" in ln]
    assert len(skip) == 1 and "mujoco is not installed" in skip[0] and HINT in skip[0], p.stdout
    assert (out / "model.json").is_file() and (out / "viapoint" / "result.json").is_file()
    assert not (out / "bucket").exists()
    assert "done (" in p.stdout.splitlines()[-1]


def test_version_and_python_m_dspolicy(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    for argv in (["-m", "dspolicy", "--version"], ["-m", "dspolicy.cli", "--version"]):
        p = subprocess.run([sys.executable, *argv], cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 0 and p.stdout == f"dspolicy {pyproject_version()}\n", (argv, p.stdout, p.stderr)
