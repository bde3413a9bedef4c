"""Helpers shared by the tests of the ``dspolicy`` command line (not a test module)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import linear_ds_file  # noqa: F401  (re-exported for the CLI tests)

from dspolicy.cli import main


def run_cli(capsys, *args):
    """``dspolicy ARGS`` in-process: ``(exit status, stdout, stderr)``."""
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_input_error(capsys, args, needle):
    """``dspolicy ARGS`` exits with status 2 and one ``dspolicy: error:`` line naming ``needle``, no traceback."""
    code, _, stderr = run_cli(capsys, *args)
    assert code == 2, (args, code, stderr)
    lines = [ln for ln in stderr.strip().splitlines() if ln.startswith("dspolicy: error:")]
    assert len(lines) == 1, (args, stderr)
    assert needle.lower() in lines[0].lower(), (args, lines[0])
    assert "Traceback" not in stderr, (args, stderr)
    return lines[0]


def assert_stable_model_file(path, eps):
    """The saved model satisfies (41), judged from its A_k, b_k with numpy (docs/method.md, section 2.3)."""
    with open(path) as fh:
        doc = json.load(fh)
    A, b, g = np.array(doc["A"]), np.array(doc["b"]), np.array(doc["attractor"])
    for A_k, b_k in zip(A, b):
        assert np.linalg.eigvalsh(A_k + A_k.T).max() <= -eps + 1e-9
        np.testing.assert_allclose(b_k + A_k @ g, 0.0, atol=1e-9 * (1 + np.abs(b_k).max()))
    return doc


def require_robot():
    """Skip unless MuJoCo and the gymnasium-robotics Panda are installed."""
    pytest.importorskip("mujoco", reason="mujoco is not installed (the robot simulation needs it)")
    from dspolicy.robot import panda_asset_dir

    try:
        panda_asset_dir()
    except ImportError as exc:
        pytest.skip(f"dspolicy.robot unavailable: {exc}")


def assert_json_close(a, b, rel=1e-9, path="$"):
    """Two JSON documents equal up to a relative tolerance on the floats."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(a), sorted(b))
        for k in a:
            assert_json_close(a[k], b[k], rel, f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_json_close(x, y, rel, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=rel, abs=1e-12), (path, a, b)
    else:
        assert a == b, (path, a, b)
