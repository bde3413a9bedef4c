"""``dspolicy simulate``: result.json fields and bad input (issue 4, work in progress)."""

import json

import pytest

pytest.importorskip("mujoco")

from dspolicy.cli import main  # noqa: E402
from dspolicy.data import make_synthetic  # noqa: E402
from dspolicy.learn.stable import StableDS  # noqa: E402


@pytest.fixture(scope="module")
def model_3d(tmp_path_factory):
    demos = make_synthetic(n_demos=3, n_steps=60, d=3, seed=1)
    model = StableDS(2, max_iter=30, n_restarts=1, random_state=0).fit(demos, attractor=[0.45, 0.1, 0.25])
    path = tmp_path_factory.mktemp("m") / "m3.json"
    model.save(path)
    return path


def test_simulate_writes_result_fields(model_3d, tmp_path, capsys):
    code = main(["simulate", "--model", str(model_3d), "--scene", "empty", "--start", "0.4,0.1,0.35",
                 "--duration", "0.5", "--k-p", "300", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    result = json.loads((tmp_path / "result.json").read_text())
    for key in ("contacts", "goal_error", "via_point_errors", "tracking_error_rms", "real_time_factor"):
        assert key in result
    assert result["contacts"] == 0


def test_simulate_bad_input_exits_2(model_3d, tmp_path, capsys):
    demos = make_synthetic(n_demos=3, n_steps=60, d=2, seed=1)
    flat = tmp_path / "m2.json"
    StableDS(2, max_iter=20, n_restarts=1, random_state=0).fit(demos).save(flat)
    cases = [
        (["simulate", "--model", str(flat), "--start", "0.4,0.1,0.35"], "3-D"),
        (["simulate", "--model", str(model_3d), "--scene", "empty", "--start", "3,0,0.3"], "reach"),
        (["simulate", "--model", str(model_3d), "--start", "0.4,0.1"], "three"),
    ]
    for args, needle in cases:
        code = main(args + ["--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert code == 2, (args, err)
        assert needle in err and "Traceback" not in err, (args, err)


def test_simulate_new_goal_moves_the_ds_and_the_bucket(tmp_path, capsys):
    import os

    model = os.path.join(os.path.dirname(__file__), "..", "docs", "bucket", "model.json")
    code = main(["simulate", "--model", model, "--start", "0.2,0.0,0.3", "--goal", "0.45,0.12,0.03",
                 "--duration", "5", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["goal"] == pytest.approx([0.45, 0.12, 0.03])
    assert result["bucket_center"] == pytest.approx([0.45, 0.12, 0.0])
    assert result["goal_error"] < 0.01 and result["contacts"] == 0
    # a goal that would lift the bucket off the table is refused
    code = main(["simulate", "--model", model, "--start", "0.2,0.0,0.3", "--goal", "0.45,0.12,0.1",
                 "--out", str(tmp_path / "b")])
    assert code == 2 and "table" in capsys.readouterr().err


def test_simulate_reports_an_unstable_run(model_3d, tmp_path, capsys):
    code = main(["simulate", "--model", str(model_3d), "--scene", "empty", "--start", "0.4,0.1,0.35",
                 "--duration", "0.5", "--k-p", "1e8", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["stable"] is False
    assert result["runs"][0]["unstable_reason"]


def test_demo_ends_with_the_bucket_reach_on_the_panda(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--updates", "3", "--bucket-updates", "3"])
    assert code == 0, capsys.readouterr().err
    sim = json.loads((out / "bucket" / "panda" / "result.json").read_text())
    for key in ("contacts", "goal_error", "tracking_error_rms", "real_time_factor", "stable"):
        assert key in sim
    assert "render" in sim, sim.get("render_error")
    assert (out / "bucket" / "panda" / "reach.gif").stat().st_size > 10_000
    assert (out / "viapoint" / "result.json").exists() and (out / "bucket" / "model.json").exists()
    # a second demo into the same folder starts afresh (the earlier run left files and folders there)
    code = main(["demo", "--out", str(out), "--updates", "2", "--bucket-updates", "2"])
    assert code == 0, capsys.readouterr().err
    assert json.loads((out / "bucket" / "result.json").read_text())["updates"] == 2
