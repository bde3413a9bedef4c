"""``dspolicy simulate``: a 3-D DS on the simulated Panda; ``result.json`` and input errors.

The models are one-component linear DS files (``xdot = -a (x - g)``), so no
fitting is needed.  Every number of ``result.json`` is recomputed here by
running the same starts with :func:`dspolicy.robot.run_ds` (the simulation is
deterministic) and :func:`dspolicy.robot.run_summary`; the per-run numbers
are aggregated as documented (contacts summed, errors the worst start).
Tests that run MuJoCo are marked slow; the input errors are found before
anything runs.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from cli_helpers import assert_input_error, linear_ds_file, require_robot, run_cli

GOAL_EMPTY = [0.4, 0.1, 0.4]
ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    return {"empty": linear_ds_file(d / "m3.json", 3, GOAL_EMPTY),
            # from outside the bucket, low, to its bottom: the straight line goes through the wall
            "wall": linear_ds_file(d / "wall.json", 3, [0.5, 0.0, 0.05], rate=1.0),
            "flat": linear_ds_file(d / "m2.json", 2, [0.0, 0.0])}


def rerun(model, starts, *, scene, base, duration, k_p, time_scale, vias=()):
    """The runs of ``dspolicy simulate``, done with the library."""
    from dspolicy.robot import PandaSim, run_ds, run_summary

    sim = PandaSim(scene, base=base)
    out = []
    for x0 in starts:
        res = run_ds(sim, model, np.asarray(x0, float), duration=duration / time_scale, k_p=k_p,
                     time_scale=time_scale)
        out.append((res, run_summary(res, x0, np.asarray(vias, float).reshape(-1, 3))))
    return out


def assert_summary_equal(got, want):
    for key in ("start", "contacts", "stable", "unstable_reason", "time_scale"):
        assert got[key] == want[key], key
    for key in ("goal_error", "tracking_error_rms"):
        assert got[key] == pytest.approx(want[key], rel=1e-9), key
    np.testing.assert_allclose(got["via_point_errors"], want["via_point_errors"], rtol=1e-9)


def test_simulate_bad_input_exits_2(models, tmp_path, capsys):
    require_robot()
    m3 = models["empty"]
    cases = [
        (["--model", models["flat"], "--start", "0.4,0.1,0.35"], "3-D"),
        (["--model", m3, "--scene", "empty", "--start", "3,0,0.3"], "reach"),
        (["--model", m3, "--scene", "empty", "--start", "0.4,0.1,0.3", "--start", "3,0,0.3"], "start 1"),
        (["--model", m3, "--start", "0.4,0.1"], "three"),
        (["--model", m3, "--scene", "empty"], "--start"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--k-p", "0"], "--k-p"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--time-scale", "2"], "--time-scale"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--max-acceleration", "-1"], "--max-acceleration"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--max-acceleration", "inf"], "--max-acceleration"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--force", "1,2"], "--force"),
        (["--model", m3, "--start", "0.4,0.1,0.3", "--base", "0,0,0.1"], "base"),
        # a goal that would lift the bucket off the table
        (["--model", m3, "--start", "0.4,0.1,0.3", "--goal", "0.45,0.12,0.1"], "table"),
        (["--model", tmp_path / "missing.json", "--start", "0.4,0.1,0.3"], "no such"),
    ]
    for args, needle in cases:
        assert_input_error(capsys, ["simulate", *args, "--out", tmp_path / "o"], needle)
    assert not (tmp_path / "o").exists()  # every start is checked before anything runs


@pytest.mark.slow  # MuJoCo runs
def test_simulate_result_is_the_runs(models, tmp_path, capsys):
    require_robot()
    starts = [[0.4, 0.1, 0.35], [0.45, -0.1, 0.3]]
    via = [0.4, 0.1, 0.38]
    code, stdout, stderr = run_cli(capsys, "simulate", "--model", models["empty"], "--scene", "empty",
                                   "--start", "0.4,0.1,0.35", "--start", "0.45,-0.1,0.3", "--via", "0.4,0.1,0.38",
                                   "--duration", "0.5", "--k-p", "300", "--out", tmp_path)
    assert code == 0, stderr
    result = json.loads((tmp_path / "result.json").read_text())
    runs = rerun(models["empty"], starts, scene="empty", base=None, duration=0.5, k_p=300.0, time_scale=1.0,
                 vias=[via])
    assert len(result["runs"]) == 2
    for got, (res, want) in zip(result["runs"], runs):
        assert_summary_equal(got, want)
        # goal_error: the last tool position's distance to the goal
        assert got["goal_error"] == pytest.approx(np.linalg.norm(res["x"][-1] - GOAL_EMPTY), rel=1e-9)
        assert got["contacts"] == 0  # far from any bucket, in the empty scene
    assert (result["robot"], result["scene"], result["k_p"], result["force"], result["bucket_center"]) == \
        ("panda", "empty", 300.0, None, None)
    assert result["goal"] == GOAL_EMPTY
    assert result["contacts"] == 0
    assert result["goal_error"] == max(r["goal_error"] for r in result["runs"])
    assert result["tracking_error_rms"] == max(r["tracking_error_rms"] for r in result["runs"])
    assert result["via_point_errors"] == [max(r["via_point_errors"][0] for r in result["runs"])]
    assert result["real_time_factor"] == pytest.approx(np.median([r["real_time_factor"] for r in result["runs"]]))
    assert result["stable"] is True
    assert f"wrote {tmp_path}/result.json: contacts 0, goal error {result['goal_error']:.4f} m" in stdout


@pytest.mark.slow  # MuJoCo runs
def test_simulate_path_through_the_bucket_wall_has_contacts(models, tmp_path, capsys):
    require_robot()
    code, _, stderr = run_cli(capsys, "simulate", "--model", models["wall"], "--start", "0.15,0,0.06",
                              "--duration", "1", "--time-scale", "0.5", "--out", tmp_path)
    assert code == 0, stderr
    result = json.loads((tmp_path / "result.json").read_text())
    (res, want), = rerun(models["wall"], [[0.15, 0.0, 0.06]], scene="bucket", base=[-0.25, 0.0, 0.0],
                         duration=1.0, k_p=1000.0, time_scale=0.5)  # the bucket scene's default base
    assert_summary_equal(result["runs"][0], want)
    assert result["contacts"] == res["contacts"] > 0
    assert result["k_p"] == 1000.0 and result["scene"] == "bucket"


@pytest.mark.slow  # MuJoCo runs, 25 s of simulated time
def test_simulate_new_goal_moves_the_ds_and_the_bucket(tmp_path, capsys):
    require_robot()
    model = os.path.join(ROOT, "docs", "bucket", "model.json")
    code, _, stderr = run_cli(capsys, "simulate", "--model", model, "--start", "0.2,0.0,0.3",
                              "--goal", "0.45,0.12,0.03", "--duration", "5", "--out", tmp_path)
    assert code == 0, stderr
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["goal"] == pytest.approx([0.45, 0.12, 0.03])
    assert result["bucket_center"] == pytest.approx([0.45, 0.12, 0.0])
    assert result["runs"][0]["time_scale"] == 1.0  # the default for a model with a speed limit (docs/robot.md)
    assert result["goal_error"] < 0.01 and result["contacts"] == 0


@pytest.mark.slow  # MuJoCo runs
def test_simulate_reports_an_unstable_run(models, tmp_path, capsys):
    require_robot()
    code, stdout, stderr = run_cli(capsys, "simulate", "--model", models["empty"], "--scene", "empty",
                                   "--start", "0.4,0.1,0.35", "--duration", "0.5", "--k-p", "1e8", "--out", tmp_path)
    assert code == 0, stderr  # an unstable run is a result, not an input error

    def no_constants(token):  # strict JSON: no NaN, Infinity or -Infinity tokens
        raise AssertionError(f"result.json holds the non-standard token {token}")

    result = json.loads((tmp_path / "result.json").read_text(), parse_constant=no_constants)
    assert result["stable"] is False and result["runs"][0]["stable"] is False
    reason = result["runs"][0]["unstable_reason"]
    assert "speed" in reason or "non-finite" in reason
    assert f"UNSTABLE: {reason}" in stdout


@pytest.mark.slow  # MuJoCo runs and software rendering
def test_simulate_render_writes_a_gif(models, tmp_path, capsys):
    require_robot()
    import mujoco
    from PIL import Image

    from dspolicy.robot import PandaSim

    try:
        mujoco.Renderer(PandaSim("empty").model, height=48, width=64).close()
    except Exception as exc:  # noqa: BLE001 - any failure to get a GL context
        pytest.skip(f"no OpenGL context: {exc}")
    gif = tmp_path / "anim" / "reach.gif"
    code, stdout, stderr = run_cli(capsys, "simulate", "--model", models["empty"], "--scene", "empty",
                                   "--start", "0.4,0.1,0.35", "--duration", "0.3", "--render", gif,
                                   "--out", tmp_path)
    assert code == 0, stderr
    assert f"wrote {gif}" in stdout
    with Image.open(gif) as im:
        # postures every 50 ms for 0.3 s, drawn at 10 frames per second: every 2nd one
        assert im.n_frames == 3 and im.size == (320, 240)
    # a GIF the user named is written there, alone: no frames, and the folder around it is not claimed
    assert sorted(p.name for p in gif.parent.iterdir()) == ["reach.gif"]
    # a render folder is owned like a run folder: its lock and manifest, the GIF and the frames; a user's
    # file with a frame's name is not overwritten (the command is refused before it runs)
    frames = tmp_path / "frames"
    code, _, stderr = run_cli(capsys, "simulate", "--model", models["empty"], "--scene", "empty",
                              "--start", "0.4,0.1,0.35", "--duration", "0.3", "--render", frames, "--out", tmp_path)
    assert code == 0, stderr
    assert sorted(p.name for p in frames.iterdir()) == [".dspolicy-lock", ".dspolicy-run.json", "run.gif"] + [
        f"run_{i:04d}.png" for i in range(3)]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "run_0001.png").write_bytes(b"my picture")
    code, _, stderr = run_cli(capsys, "simulate", "--model", models["empty"], "--scene", "empty",
                              "--start", "0.4,0.1,0.35", "--duration", "0.3", "--render", tmp_path / "mine",
                              "--out", tmp_path / "o2")
    assert code == 2 and "run_0001.png, which no dspolicy run claims" in stderr
    assert (tmp_path / "mine" / "run_0001.png").read_bytes() == b"my picture" and not (tmp_path / "o2").exists()
