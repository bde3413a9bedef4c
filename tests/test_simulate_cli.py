"""``dspolicy simulate``: result.json fields and bad input (issue 4, work in progress)."""

import json

import pytest

pytest.importorskip("mujoco")

from dspolicy.cli import main  # noqa: E402
from dspolicy.data import make_synthetic  # noqa: E402
from dspolicy.stable import StableDS  # noqa: E402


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
