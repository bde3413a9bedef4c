"""``dspolicy demo``: the main job on built-in data (a LASA fit, the via-point task, the bucket reach on the Panda).

The demo is run once, with few updates, and its files are recomputed with the
library: ``metrics.json`` is ``fit_report`` of the saved model, the Panda's
``result.json`` is :func:`dspolicy.robot.run_summary` of the saved bucket
model run again with :func:`dspolicy.robot.run_ds`.  A second demo into the
same folder starts afresh.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from cli_helpers import assert_input_error, assert_json_close, assert_stable_model_file, run_cli

from dspolicy.data import load_lasa
from dspolicy.evaluate import fit_report
from dspolicy.learn import load_model


def test_demo_bad_shape_exits_2(capsys, tmp_path):
    assert_input_error(capsys, ["demo", "--shape", "Nope", "--out", tmp_path / "demo"], "unknown LASA shape 'Nope'")
    assert not (tmp_path / "demo").exists()


def history_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow  # the whole demo: fits, two improvement runs, 25 s on the Panda, a rendered GIF (about a minute)
def test_demo_end_to_end_and_again(capsys, tmp_path):
    out = tmp_path / "demo"
    code, stdout, stderr = run_cli(capsys, "demo", "--out", out, "--updates", "3", "--bucket-updates", "3")
    assert code == 0, stderr

    # part 1: the LASA fit
    assert {"model.json", "metrics.json", "figure.png"} <= {p.name for p in out.iterdir()}
    metrics = json.loads((out / "metrics.json").read_text())
    expected, _ = fit_report(load_model(out / "model.json"), load_lasa("GShape").subsample(2))
    expected.pop("fit_seconds", None)
    assert metrics.pop("data") == "GShape" and metrics.pop("fit_seconds") > 0
    assert_json_close(metrics, json.loads(json.dumps(expected)))
    assert metrics["converged_fraction"] == 1.0 and metrics["n_components"] == 10
    assert_stable_model_file(out / "model.json", eps=1e-3)
    assert f"rmse {metrics['rmse']:.3g}" in stdout
    # GShape's outward fraction (0.12) is above the hint's, but the demo has no --lyapunov to suggest
    assert metrics["outward_fraction"] > 0.1 and "--lyapunov" not in stdout

    # part 2: the via-point task
    via = json.loads((out / "viapoint" / "result.json").read_text())
    assert via["updates"] == 3 and via["rollouts"] == 30
    assert len(history_rows(out / "viapoint" / "history.csv")) == 3
    assert {"costs.png", "rollouts.png", "model.json"} <= {p.name for p in (out / "viapoint").iterdir()}

    # part 3: the bucket reach, improved, then on the Panda
    bucket = json.loads((out / "bucket" / "result.json").read_text())
    assert bucket["updates"] == 3 and bucket["test_starts"]["n"] > 0
    sim = json.loads((out / "bucket" / "panda" / "result.json").read_text())
    from dspolicy.robot import PandaSim, run_ds, run_summary
    from dspolicy.scenes import PANDA_CARTESIAN_ACCELERATION, make_bucket_demos

    x0 = make_bucket_demos().positions[0, 0]
    # the preset's tool speed limit (docs/robot.md): at the DS's own speed, starting at Franka's acceleration
    res = run_ds(PandaSim("bucket", base=(-0.25, 0.0, 0.0)), str(out / "bucket" / "model.json"), x0,
                 duration=5.0, k_p=1000.0, time_scale=1.0, max_acceleration=PANDA_CARTESIAN_ACCELERATION,
                 record_every=100)
    want = run_summary(res, x0)
    assert sim["start"] == want["start"] and sim["k_p"] == 1000.0 and sim["time_scale"] == 1.0
    assert sim["max_acceleration"] == PANDA_CARTESIAN_ACCELERATION
    assert (sim["contacts"], sim["stable"]) == (want["contacts"], want["stable"])
    assert sim["goal_error"] == pytest.approx(want["goal_error"], rel=1e-6)
    assert sim["goal_error"] == pytest.approx(np.linalg.norm(res["x"][-1] - res["attractor"]), rel=1e-6)
    assert sim["tracking_error_rms"] == pytest.approx(want["tracking_error_rms"], rel=1e-6)
    assert "via_point_errors" not in sim
    assert sim.get("render") == str(out / "bucket" / "panda" / "reach.gif"), sim.get("render_error")
    from PIL import Image

    with Image.open(sim["render"]) as gif:
        # 5 frames per simulated second (the postures at 0, 0.2, ..., 4.8 s), in real time: 200 ms each; identical
        # consecutive frames (the arm at rest) are one frame shown longer, so count the time
        durations = []
        for i in range(gif.n_frames):
            gif.seek(i)
            durations.append(gif.info["duration"])
    # as many frames as recorded fifths of a second: 25 for a run of 5 s, fewer if the arm stopped early (a joint
    # speed limit: how far this 3-update policy gets depends on the MuJoCo and JAX versions)
    frames = len(res["qpos_frames"][::round(0.2 / res["frame_dt"])])
    assert sum(durations) == frames * 200 and (frames == 25 or not sim["stable"])
    assert f"robot-bucket contacts {sim['contacts']}" in stdout

    # a second demo into the same folder starts afresh, but replaces only what the demo wrote: a user's
    # files and folders in it survive
    (out / "viapoint" / "stale").mkdir()
    (out / "viapoint" / "stale" / "x.txt").write_text("old")
    (out / "viapoint" / "old.txt").write_text("old")
    code, _, stderr = run_cli(capsys, "demo", "--out", out, "--updates", "2", "--no-robot")
    assert code == 0, stderr
    assert json.loads((out / "viapoint" / "result.json").read_text())["updates"] == 2
    assert len(history_rows(out / "viapoint" / "history.csv")) == 2
    assert (out / "viapoint" / "stale" / "x.txt").read_text() == "old"
    assert (out / "viapoint" / "old.txt").read_text() == "old"
    # --no-robot leaves the bucket part alone
    assert json.loads((out / "bucket" / "result.json").read_text())["updates"] == 3
    assert json.loads((out / "bucket" / "panda" / "result.json").read_text()) == sim
