"""End-to-end checks of the ``dspolicy`` command line.

Commands run in-process through ``dspolicy.cli.main`` (so JAX compiles once
for the whole module); one test runs the installed console script in a
subprocess to check the entry point and the absence of tracebacks.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from dspolicy.cli import main
from dspolicy.data import make_synthetic, save_csv
from dspolicy.learn.modelio import load_model

EXAMPLE_CSV = os.path.join(os.path.dirname(__file__), "..", "examples", "demos_3d.csv")


def run_cli(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def fitted_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    code = main(["-q", "fit", "--data", EXAMPLE_CSV, "-K", "2", "--max-iter", "40", "--restarts", "1",
                 "--out", str(out)])
    assert code == 0
    return out


def test_fit_writes_model_metrics_and_figure(fitted_dir):
    for name in ("model.json", "metrics.json", "figure.png"):
        assert (fitted_dir / name).stat().st_size > 0
    model = load_model(fitted_dir / "model.json")
    assert model.n_dims_ == 3 and model.n_components_ == 2
    metrics = json.loads((fitted_dir / "metrics.json").read_text())
    assert metrics["stability"]["stable"] is True
    assert metrics["stability"]["max_sym_eig"] <= -1e-3 + 1e-12
    assert 0.0 <= metrics["converged_fraction"] <= 1.0
    assert metrics["rmse"] > 0
    with open(fitted_dir / "figure.png", "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_plot_writes_png(fitted_dir, capsys, tmp_path):
    out = tmp_path / "plot.png"
    code, stdout, _ = run_cli(capsys, "plot", str(fitted_dir / "model.json"), "--data", EXAMPLE_CSV,
                              "--out", str(out))
    assert code == 0 and out.stat().st_size > 0 and "wrote" in stdout


def test_fit_2d_gmr_baseline(capsys, tmp_path):
    path = tmp_path / "d2.csv"
    save_csv(make_synthetic(n_demos=3, n_steps=60, d=2, seed=3), path)
    code, stdout, _ = run_cli(capsys, "-q", "fit", "--data", str(path), "--model", "gmr", "-K", "2",
                              "--out", str(tmp_path / "gmr"))
    assert code == 0
    assert "GMRDS" in stdout
    assert load_model(tmp_path / "gmr" / "model.json").n_dims_ == 2


def _bad_inputs(tmp_path):
    nan_csv = tmp_path / "nan.csv"
    nan_csv.write_text("demo,t,x1,x2\n0,0,1,1\n0,0.1,nan,1\n0,0.2,0,0\n")
    short_csv = tmp_path / "short.csv"
    short_csv.write_text("demo,t,x1\n0,0,1\n0,0.1,0.5\n")
    mixed = tmp_path / "mixed.npz"
    np.savez(mixed, positions=np.zeros((2, 5, 2)), velocities=np.zeros((2, 5, 3)), dt=0.1)
    still_csv = tmp_path / "still.csv"
    still_csv.write_text("demo,t,x1,dx1\n0,0,1,0\n0,0.1,1,0\n0,0.2,1,0\n0,0.3,1,0\n")
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("demo,t,x1\n0,0,1\n0,abc,0.5\n0,0.2,0\n")
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "dspolicy-model", "format_version": 1, "cla')
    future = tmp_path / "future.json"
    future.write_text(json.dumps({"format": "dspolicy-model", "format_version": 99}))
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("demo,t,x1\n" + "".join(f"0,{0.1 * i:.1f},{1 - 0.2 * i:.1f}\n" for i in range(4)))
    return [
        (["fit", "--data", str(nan_csv)], "nan"),
        (["fit", "--data", str(short_csv)], "only 2 samples"),
        (["fit", "--data", str(mixed)], "shape"),
        (["fit", "--data", str(still_csv)], "zero"),
        (["fit", "--data", str(tiny), "-K", "9"], "more components"),
        (["fit", "--data", "lasa:NoSuchShape"], "NoSuchShape"),
        (["fit", "--data", str(bad_csv)], "line 3"),
        (["plot", str(corrupt)], "corrupt"),
        (["plot", str(future)], "format_version"),
        (["plot", str(tmp_path / "missing.json")], "no such"),
        (["benchmark", "lasa", "--shapes", "Angle,Nope"], "Nope"),
    ]


def test_bad_input_exits_2_with_one_line(capsys, tmp_path):
    for args, needle in _bad_inputs(tmp_path):
        code, stdout, stderr = run_cli(capsys, *args)
        assert code == 2, (args, code, stderr)
        lines = [ln for ln in stderr.strip().splitlines() if ln.startswith("dspolicy: error:")]
        assert len(lines) == 1, (args, stderr)
        assert needle.lower() in lines[0].lower(), (args, lines[0])
        assert "Traceback" not in stderr


def test_outlier_demo_is_warned_by_name(capsys, tmp_path):
    demos = make_synthetic(n_demos=4, n_steps=40, d=2, seed=0)
    pos = np.array(demos.positions)
    pos[2] += np.array([3.0, 0.0])  # demo 2 ends far from the others
    path = tmp_path / "outlier.csv"
    rows = ["demo,t,x1,x2"]
    for i in range(pos.shape[0]):
        for j in range(pos.shape[1]):
            rows.append(f"{i},{0.01 * j:.2f},{pos[i, j, 0]:.6f},{pos[i, j, 1]:.6f}")
    path.write_text("\n".join(rows) + "\n")
    code, _, stderr = run_cli(capsys, "fit", "--data", str(path), "-K", "2", "--max-iter", "20",
                              "--restarts", "1", "--out", str(tmp_path / "o"))
    assert code == 0
    assert "warning" in stderr and "demo 2" in stderr


def test_benchmark_lasa_json(capsys, tmp_path):
    out = tmp_path / "lasa.json"
    code, stdout, _ = run_cli(capsys, "benchmark", "lasa", "--shapes", "Sine", "--max-iter", "60",
                              "--json", str(out))
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"] == "ds-opt"
    row = doc["shapes"]["Sine"]
    for key in ("K", "rmse_train", "rmse_test", "edot_train", "edot_test", "dtwd_train", "dtwd_test",
                "converged_fraction", "max_sym_eig", "fit_seconds"):
        assert key in row
    for key in ("rmse_train_mean", "rmse_test_mean", "dtwd_train_mean", "dtwd_test_mean",
                "converged_fraction_min", "max_sym_eig_max", "fit_seconds_median"):
        assert key in doc["summary"]
    assert row["max_sym_eig"] <= -1e-3 + 1e-12
    assert "published SEDS" in stdout


def test_demo_writes_run_directory(capsys, tmp_path):
    out = tmp_path / "demo"
    code, stdout, _ = run_cli(capsys, "demo", "--out", str(out), "--no-robot")  # the robot part: test_simulate_cli
    assert code == 0
    assert {"model.json", "metrics.json", "figure.png"} <= set(os.listdir(out))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stability"]["stable"] and metrics["converged_fraction"] == 1.0
    assert "rmse" in stdout


@pytest.mark.skipif(shutil.which("dspolicy") is None and not os.path.exists(
    os.path.join(os.path.dirname(sys.executable), "dspolicy")), reason="console script not installed")
def test_console_script_error_has_no_traceback(tmp_path):
    exe = shutil.which("dspolicy") or os.path.join(os.path.dirname(sys.executable), "dspolicy")
    proc = subprocess.run([exe, "fit", "--data", "lasa:Nope", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("dspolicy: error:")
    assert "Traceback" not in proc.stderr


def test_fit_1d_data_writes_a_time_series_figure(capsys, tmp_path):
    path = tmp_path / "d1.csv"
    save_csv(make_synthetic(n_demos=3, n_steps=60, d=1, seed=2), path)
    code, _, stderr = run_cli(capsys, "-q", "fit", "--data", str(path), "-K", "2", "--max-iter", "30",
                              "--restarts", "1", "--out", str(tmp_path / "one"))
    assert code == 0, stderr
    assert (tmp_path / "one" / "figure.png").stat().st_size > 0
    assert load_model(tmp_path / "one" / "model.json").n_dims_ == 1
