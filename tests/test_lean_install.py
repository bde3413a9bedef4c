"""``pip install dspolicy`` without extras: learning, improving, plotting and the version work; the robot is absent.

A fresh virtual environment in ``tmp_path`` gets the package from a copy of
the source tree (``pyproject.toml``, ``README.md``, ``LICENSE``, ``dspolicy/``:
the build's files land in the copy, never in the repository), installed by pip
from the package index, with no extra.  Then MuJoCo and gymnasium-robotics
must not be importable there, and :data:`COMMANDS` run with its ``dspolicy``
script, one after the other in one folder (a command may read what an earlier
one wrote), each exiting 0 and writing its files.  ``dspolicy simulate``
there exits 2 with the install hint of the ``robot`` extra.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: ``(argv, files it writes)``: the commands a lean install must run, in order, in one working folder
COMMANDS = [
    (["--version"], []),
    (["fit", "--data", "lasa:GShape", "--subsample", "4", "-K", "4", "--restarts", "1", "--out", "fit"],
     ["fit/model.json", "fit/metrics.json", "fit/figure.png"]),
    (["improve", "--preset", "viapoint", "--updates", "2", "--out", "viapoint"],
     ["viapoint/result.json", "viapoint/history.csv", "viapoint/model.json", "viapoint/costs.png",
      "viapoint/rollouts.png"]),
    (["export", "fit/model.json", "--format", "lpvds-yaml", "--out", "export/model.yml"], ["export/model.yml"]),
    (["export", "viapoint/model.json", "--format", "mat", "--out", "export/viapoint.mat"], ["export/viapoint.mat"]),
]

#: the packages of the ``robot`` extra that a lean install does not have (Pillow comes with matplotlib)
ROBOT_ONLY = ["mujoco", "gymnasium_robotics", "gymnasium"]

#: a 3-D model for ``simulate``, written with the library (a one-component linear DS to (0.5, 0, 0.1))
MODEL_3D = ("import numpy as np; from dspolicy import GMRDS; A = -3 * np.eye(3); g = np.array([0.5, 0, 0.1]); "
            "GMRDS.from_arrays([1.0], [g], [np.eye(3)], [A], g, b=[-A @ g]).save('m3.json')")


def _copy_source(dest):
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, dest / name)
    shutil.copytree(ROOT / "dspolicy", dest / "dspolicy", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


def _run(argv, cwd, env, timeout=600):
    return subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow  # a fresh virtual environment, pip install from the index and 3 commands (about 90 s on 2 cores)
def test_lean_install_learns_improves_and_plots_without_the_robot(tmp_path):
    src, venv, work = tmp_path / "src", tmp_path / "venv", tmp_path / "work"
    src.mkdir()
    work.mkdir()
    _copy_source(src)
    # the environment's own packages only: no PYTHONPATH (it would put the source tree first)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    p = _run([sys.executable, "-m", "venv", venv], tmp_path, env)
    assert p.returncode == 0, p.stderr
    python, dspolicy = venv / "bin" / "python", venv / "bin" / "dspolicy"
    p = _run([python, "-m", "pip", "install", "-v", src.resolve()], tmp_path, env, timeout=1200)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    # the build's own output (-v): the SPDX license string, not the table form that setuptools deprecates
    assert "SetuptoolsDeprecationWarning" not in p.stdout + p.stderr

    probe = ("import importlib.metadata as md, importlib.util as u, dspolicy; "
             f"print([m for m in {ROBOT_ONLY!r} if u.find_spec(m)]); print(dspolicy.__file__); "
             "print(md.metadata('dspolicy')['License-Expression'])")
    p = _run([python, "-c", probe], work, env)
    assert p.returncode == 0, p.stderr
    found, where, license_ = p.stdout.splitlines()
    assert found == "[]", f"a lean install has the robot's packages: {found}"
    assert Path(where).resolve().is_relative_to(venv.resolve()), where  # the installed copy, not the source
    assert license_ == "BSD-3-Clause"

    with open(ROOT / "pyproject.toml", "rb") as fh:
        version = tomllib.load(fh)["project"]["version"]
    for argv, files in COMMANDS:
        p = _run([dspolicy, *argv], work, env)
        assert p.returncode == 0, (argv, p.stdout[-2000:], p.stderr[-2000:])
        missing = [f for f in files if not (work / f).is_file()]
        assert not missing, (argv, missing)
        if argv == ["--version"]:
            assert p.stdout == f"dspolicy {version}\n"
    p = _run([python, "-m", "dspolicy", "--version"], work, env)
    assert (p.returncode, p.stdout) == (0, f"dspolicy {version}\n"), p.stderr

    p = _run([python, "-c", MODEL_3D], work, env)
    assert p.returncode == 0, p.stderr
    p = _run([dspolicy, "simulate", "--model", "m3.json", "--scene", "empty", "--start", "0.4,0.1,0.3"], work, env)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert p.stderr == ("dspolicy: error: 'dspolicy simulate' needs the robot extra (mujoco is not installed): "
                        "pip install 'dspolicy[robot]'\n")
    assert not (work / "runs").exists()
