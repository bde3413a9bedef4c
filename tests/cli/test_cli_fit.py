"""``dspolicy fit`` and ``dspolicy plot``: the files they write, and their input errors.

Commands run in-process through ``dspolicy.cli.main`` (so JAX compiles once
per process; the fits use the shapes and settings of the session's small fits
of tests/conftest.py).  What ``fit`` writes is recomputed here with the
library: the model is the StableDS the options describe, ``metrics.json`` is
``fit_report`` of the saved model, and the saved model satisfies the
stability condition (41) judged from its ``A_k`` with numpy (docs/method.md,
section 2.3).  One test runs the installed console script in a subprocess.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from cli_helpers import assert_input_error, assert_json_close, assert_stable_model_file, linear_ds_file, run_cli
from matplotlib.image import imread

from dspolicy.cli import main
from dspolicy.data import load_demonstrations, make_synthetic, save_csv
from dspolicy.evaluate import fit_report
from dspolicy.learn import GMRDS, StableDS
from dspolicy.learn.modelio import load_model

EXAMPLE_CSV = os.path.join(os.path.dirname(__file__), "..", "..", "examples", "demos_3d.csv")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: the settings of the session's small fits (tests/conftest.py: SMALL_K, SMALL_MAX_ITER, SMALL_EPS)
FIT_ARGS = ["-K", "3", "--eps", "1e-2", "--max-iter", "30", "--restarts", "1"]


@pytest.fixture(scope="module")
def synth3_csv(tmp_path_factory, synth3_demos):
    path = tmp_path_factory.mktemp("data") / "s3.csv"
    save_csv(synth3_demos, path)
    return path


@pytest.fixture(scope="module")
def fitted(tmp_path_factory, synth3_csv, stable_synth3):
    """``dspolicy fit`` on the session's 3-D data (``stable_synth3`` first: its JAX compile is shared)."""
    out = tmp_path_factory.mktemp("fit")
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["-q", "fit", "--data", str(synth3_csv), *FIT_ARGS, "--out", str(out)])
    assert code == 0
    return out, stdout.getvalue()


def assert_metrics_are_the_fit_report(out, demos, **extra):
    metrics = json.loads((out / "metrics.json").read_text())
    expected, _ = fit_report(load_model(out / "model.json"), demos)
    expected.pop("fit_seconds", None)
    assert metrics.pop("fit_seconds") > 0
    assert metrics.pop("data") == demos.name
    assert metrics.pop("preprocessing") == extra.pop("preprocessing", {"subsample": 1, "smooth": 0, "trim_rest": False})
    assert_json_close(metrics, json.loads(json.dumps(expected)))
    for k, v in extra.items():
        assert metrics[k] == v, k
    return metrics


def test_fit_writes_the_model_that_the_options_describe(fitted, synth3_csv):
    out, _ = fitted
    model = load_model(out / "model.json")
    assert type(model) is StableDS and model.n_dims_ == 3 and model.n_components_ == 3
    demos = load_demonstrations(str(synth3_csv))
    ref = StableDS(3, objective="mse", eps=1e-2, min_std=0.05, n_restarts=1, max_iter=30, random_state=0).fit(demos)
    for name in ("priors_", "means_x_", "covariances_x_", "A_", "b_", "attractor_"):
        np.testing.assert_allclose(getattr(model, name), getattr(ref, name), rtol=1e-12, atol=1e-12, err_msg=name)
    assert_stable_model_file(out / "model.json", eps=1e-2)


def test_fit_metrics_are_the_fit_report_of_the_saved_model(fitted, synth3_csv):
    out, stdout = fitted
    demos = load_demonstrations(str(synth3_csv))
    m = assert_metrics_are_the_fit_report(out, demos)
    A = np.array(json.loads((out / "model.json").read_text())["A"])
    assert m["stability"]["max_sym_eig"] == pytest.approx(max(np.linalg.eigvalsh(a + a.T).max() for a in A))
    # the printed summary is these numbers
    assert f"StableDS K=3 d=3: rmse {m['rmse']:.3g}, edot {m['edot']:.3g}" in stdout
    assert f"max eig(A+A^T) {m['stability']['max_sym_eig']:.3g} (stable)" in stdout
    assert f"wrote {out}/model.json, metrics.json, figure.png" in stdout


def test_fit_figure_is_a_3d_ds_figure(fitted):
    out, _ = fitted
    path = out / "figure.png"
    assert path.read_bytes()[:8] == PNG_MAGIC
    assert imread(path).shape[:2] == (720, 780)  # ds_figure of a 3-D model: 6.5 x 6 inches at 120 dpi


def test_fit_2d_gmr_baseline(capsys, tmp_path):
    path = tmp_path / "d2.csv"
    save_csv(make_synthetic(n_demos=3, n_steps=60, d=2, seed=3), path)
    code, stdout, _ = run_cli(capsys, "-q", "fit", "--data", path, "--model", "gmr", "-K", "2",
                              "--out", tmp_path / "gmr")
    assert code == 0
    assert stdout.startswith("GMRDS K=2 d=2:")
    model = load_model(tmp_path / "gmr" / "model.json")
    ref = GMRDS(2, random_state=0).fit(load_demonstrations(str(path)))
    assert type(model) is GMRDS
    np.testing.assert_allclose(model.means_x_, ref.means_x_, rtol=1e-12)
    np.testing.assert_allclose(model.A_, ref.A_, rtol=1e-12)
    assert model.max_speed is None
    # --max-speed: the same fit, with the limit in the model file (docs/method.md, section 2.8)
    code, _, _ = run_cli(capsys, "-q", "fit", "--data", path, "--model", "gmr", "-K", "2", "--max-speed", "0.05",
                         "--out", tmp_path / "gmr_lim")
    assert code == 0
    lim = load_model(tmp_path / "gmr_lim" / "model.json")
    assert lim.max_speed == 0.05
    np.testing.assert_allclose(lim.A_, ref.A_, rtol=1e-12)
    X = load_demonstrations(str(path)).stacked()[0]
    speed = np.linalg.norm(lim.predict(X), axis=1)
    assert np.max(speed) <= 0.05 * (1 + 1e-12) < np.max(np.linalg.norm(model.predict(X), axis=1))


@pytest.mark.slow  # a 1-D fit: a JAX compile of its own
def test_fit_1d_data_writes_a_time_series_figure(capsys, tmp_path):
    path = tmp_path / "d1.csv"
    save_csv(make_synthetic(n_demos=3, n_steps=60, d=1, seed=1), path)
    code, _, stderr = run_cli(capsys, "-q", "fit", "--data", path, *FIT_ARGS, "--out", tmp_path / "one")
    assert code == 0, stderr
    assert load_model(tmp_path / "one" / "model.json").n_dims_ == 1
    assert imread(tmp_path / "one" / "figure.png").shape[:2] == (408, 720)  # one panel: 6 x 3.4 inches


def test_outlier_demo_is_warned_by_name(capsys, tmp_path):
    demos = make_synthetic(n_demos=3, n_steps=20, d=2, seed=1)
    pos = np.array(demos.positions)
    pos[2] += np.array([3.0, 0.0])  # demo 2 ends far from the others
    path = tmp_path / "outlier.csv"
    rows = ["demo,t,x1,x2"]
    for i in range(pos.shape[0]):
        for j in range(pos.shape[1]):
            rows.append(f"{i},{0.01 * j:.2f},{pos[i, j, 0]:.6f},{pos[i, j, 1]:.6f}")
    path.write_text("\n".join(rows) + "\n")
    # the warning comes while loading the data; -K 99 then stops the command before any fitting
    code, _, stderr = run_cli(capsys, "-q", "fit", "--data", path, "-K", "99", "--out", tmp_path / "o")
    assert code == 2
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr  # -q keeps warnings and errors
    # the warning on lines of an 80-column terminal, the next ones indented; then the error
    assert lines[0].startswith("dspolicy: warning: demo 2 ends") and len(lines) >= 3
    assert all(len(line) <= 79 for line in lines[:-1]) and all(line.startswith("  ") for line in lines[1:-1])
    assert "drop it with select()" in " ".join(line.strip() for line in lines[:-1])
    assert lines[-1].startswith("dspolicy: error:") and "more components" in lines[-1]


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
    tiny = tmp_path / "tiny.csv"
    tiny.write_text("demo,t,x1\n" + "".join(f"0,{0.1 * i:.1f},{1 - 0.2 * i:.1f}\n" for i in range(4)))
    return [
        (["fit", "--data", nan_csv], "nan"),
        (["fit", "--data", short_csv], "only 2 samples"),
        (["fit", "--data", mixed], "shape"),
        (["fit", "--data", still_csv], "zero"),
        (["fit", "--data", tiny, "-K", "9"], "more components"),
        (["fit", "--data", "lasa:NoSuchShape"], "NoSuchShape"),
        (["fit", "--data", bad_csv], "line 3"),
        (["fit", "--data", tmp_path / "missing.csv"], "missing.csv"),
        (["fit", "--data", tiny, "--max-speed", "0"], "--max-speed"),
        (["fit", "--data", tiny, "--max-speed", "-1"], "--max-speed"),
        (["fit", "--data", tiny, "--max-speed", "inf"], "--max-speed"),
    ]


def test_fit_bad_input_exits_2_with_one_line(capsys, tmp_path):
    for args, needle in _bad_inputs(tmp_path):
        assert_input_error(capsys, [*args, "--out", tmp_path / "out"], needle)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())  # nothing written


@pytest.mark.slow  # the shipped example's own shapes: a JAX compile of its own
def test_fit_the_shipped_example(capsys, tmp_path):
    code, _, stderr = run_cli(capsys, "-q", "fit", "--data", EXAMPLE_CSV, "-K", "2", "--max-iter", "40",
                              "--restarts", "1", "--out", tmp_path)
    assert code == 0, stderr
    assert_stable_model_file(tmp_path / "model.json", eps=1e-3)
    assert_metrics_are_the_fit_report(tmp_path, load_demonstrations(EXAMPLE_CSV), n_components=2, n_dims=3)


# --------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------


def test_plot_writes_png(fitted, synth3_csv, capsys, tmp_path):
    out_dir, _ = fitted
    out = tmp_path / "plot.png"
    code, stdout, _ = run_cli(capsys, "plot", out_dir / "model.json", "--data", synth3_csv, "--out", out)
    assert code == 0 and stdout.strip() == f"wrote {out}"
    assert out.read_bytes()[:8] == PNG_MAGIC and imread(out).shape[:2] == (720, 780)
    # without --out: next to the model
    model = tmp_path / "m.json"
    shutil.copy(out_dir / "model.json", model)
    code, stdout, _ = run_cli(capsys, "plot", model, "--data", synth3_csv, "--no-repro")
    assert code == 0 and stdout.strip() == f"wrote {tmp_path / 'm.png'}"
    assert imread(tmp_path / "m.png").shape[:2] == (720, 780)
    # the derived name is not used to replace a file (not even its own earlier figure); naming it is
    before = (tmp_path / "m.png").read_bytes()
    code, _, stderr = run_cli(capsys, "plot", model, "--no-repro")
    assert code == 2 and f"{tmp_path / 'm.png'} exists; pass --out" in stderr
    assert (tmp_path / "m.png").read_bytes() == before
    code, _, _ = run_cli(capsys, "plot", model, "--out", tmp_path / "m.png")
    assert code == 0
    # an input is never an output
    for inp, what in ((model, "the model"), (synth3_csv, "--data")):
        keep = open(inp, "rb").read()
        code, _, stderr = run_cli(capsys, "plot", model, "--data", synth3_csv, "--out", inp)
        assert code == 2 and f"is {what}, an input" in stderr and open(inp, "rb").read() == keep


def test_plot_bad_input_exits_2_with_one_line(capsys, tmp_path):
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "dspolicy-model", "format_version": 1, "cla')
    future = tmp_path / "future.json"
    future.write_text(json.dumps({"format": "dspolicy-model", "format_version": 99}))
    one_d = linear_ds_file(tmp_path / "m1.json", 1, [0.0])
    for args, needle in [
        (["plot", corrupt], "corrupt"),
        (["plot", future], "format_version"),
        (["plot", tmp_path / "missing.json"], "no such"),
        (["plot", one_d], "nothing to draw"),
    ]:
        assert_input_error(capsys, args, needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corrupt.json", "future.json", "m1.json"]


@pytest.mark.slow  # a fresh interpreter importing JAX
@pytest.mark.skipif(shutil.which("dspolicy") is None and not os.path.exists(
    os.path.join(os.path.dirname(sys.executable), "dspolicy")), reason="console script not installed")
def test_console_script_error_has_no_traceback(tmp_path):
    exe = shutil.which("dspolicy") or os.path.join(os.path.dirname(sys.executable), "dspolicy")
    proc = subprocess.run([exe, "fit", "--data", "lasa:Nope", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]  # one line
    assert proc.stderr.startswith("dspolicy: error: unknown LASA shape 'Nope'")
    assert "Traceback" not in proc.stderr


def test_fit_with_a_learned_lyapunov_function(capsys, tmp_path):
    """``--lyapunov learned`` (docs/method.md, section 2.11) on NShape, which moves away from its goal: the file
    holds P, the A_k satisfy A^T P + P A <= -eps P (SciPy's generalised eigenvalues), and the field fits the
    demonstrations better than under (41)."""
    import scipy.linalg

    rmse = {}
    for lyap in ("identity", "learned"):
        out = tmp_path / lyap
        code, stdout, _ = run_cli(capsys, "fit", "--data", "lasa:NShape", "-K", "3", "--max-iter", "60",
                                  "--restarts", "1", "--lyapunov", lyap, "--out", out)
        assert code == 0
        doc = json.loads((out / "model.json").read_text())
        rmse[lyap] = json.loads((out / "metrics.json").read_text())["rmse"]
        assert doc["params"]["lyapunov"] == lyap
    assert doc["format_version"] == 3 and "max eig(A~+A~^T)" in stdout
    P, A = np.array(doc["lyapunov_matrix"]), np.array(doc["A"])
    assert np.linalg.det(P) == pytest.approx(1.0, rel=1e-9)
    for a in A:
        assert scipy.linalg.eigh(a.T @ P + P @ a, P, eigvals_only=True)[-1] <= -1e-3 + 1e-9
    assert rmse["learned"] < 0.85 * rmse["identity"]


def test_fit_refuses_a_learned_lyapunov_function_for_the_gmr_baseline(capsys, tmp_path):
    assert_input_error(capsys, ["fit", "--data", "synthetic", "--model", "gmr", "--lyapunov", "learned",
                                "--out", tmp_path / "f"], "--lyapunov learned")
    assert not (tmp_path / "f" / "model.json").exists()


def test_fit_max_samples_subsamples_the_search_and_is_checked(capsys, tmp_path):
    """``--max-samples`` (docs/method.md, section 2.5): the search runs on every ceil(N/M)-th sample of the
    7000 of GShape, and the model file says so."""
    code, _, _ = run_cli(capsys, "fit", "--data", "lasa:GShape", "-K", "3", "--max-iter", "30", "--restarts", "1",
                         "--max-samples", "1000", "--out", tmp_path / "f")
    assert code == 0
    doc = json.loads((tmp_path / "f" / "model.json").read_text())
    assert doc["params"]["max_samples"] == 1000
    assert (doc["state"]["fit_info"]["stride"], doc["state"]["fit_info"]["n_samples"]) == (7, 7000)
    assert_input_error(capsys, ["fit", "--data", "lasa:GShape", "--max-samples", "5", "--out", tmp_path / "g"],
                       "--max-samples")


def test_fit_keeps_the_preprocessing_in_metrics_json(tmp_path, capsys):
    """Two fits of one source with other preprocessing are told apart by their metrics.json."""
    code, _, _ = run_cli(capsys, "-q", "fit", "--data", EXAMPLE_CSV, "-K", "2", "--max-iter", "5", "--restarts", "1",
                         "--smooth", "5", "--subsample", "2", "--out", tmp_path / "o")
    assert code == 0
    demos = load_demonstrations(EXAMPLE_CSV).subsample(2).smooth(window=5)
    assert_metrics_are_the_fit_report(tmp_path / "o", demos,
                                      preprocessing={"subsample": 2, "smooth": 5, "trim_rest": False})


def test_a_smoothing_window_longer_than_a_demonstration_warns(tmp_path, capsys):
    n = int(load_demonstrations(EXAMPLE_CSV).lengths.min())
    window = n + 1 if n % 2 == 0 else n + 2  # odd, above the shortest demonstration
    code, _, stderr = run_cli(capsys, "fit", "--data", EXAMPLE_CSV, "-K", "2", "--max-iter", "5", "--restarts", "1",
                              "--smooth", str(window), "--out", tmp_path / "o")
    assert code == 0
    text = " ".join(line.strip() for line in stderr.splitlines())
    assert f"--smooth {window} is longer than the shortest demonstration ({n} samples)" in text


def test_fit_suggests_a_learned_p_where_the_data_move_away_from_the_goal(tmp_path, capsys):
    """NShape: 29% of its speed points away from the goal (metrics.json); the identity fit says so and names
    --lyapunov learned, which does not repeat it."""
    from cli_helpers import run_cli

    code, out, _ = run_cli(capsys, "fit", "--data", "lasa:NShape", "--subsample", "10", "-K", "3", "--max-iter",
                           "5", "--out", tmp_path / "a")
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert code == 0 and m["outward_fraction"] == pytest.approx(0.29, abs=0.01)
    assert "note: 29% of the demonstrated speed points away from the goal" in out and "--lyapunov learned" in out
    note = out[out.index("note:"):].splitlines()[:3]  # its lines; the 'wrote' line after holds tmp_path
    assert note[-1].startswith("  ") and max(len(line) for line in note) <= 79
    code, out, _ = run_cli(capsys, "fit", "--data", "lasa:NShape", "--subsample", "10", "-K", "3", "--max-iter",
                           "5", "--lyapunov", "learned", "--out", tmp_path / "b")
    assert code == 0 and "note:" not in out
    code, out, _ = run_cli(capsys, "fit", "--data", "lasa:Sine", "--subsample", "10", "-K", "3", "--max-iter",
                           "5", "--out", tmp_path / "c")
    assert code == 0 and "note:" not in out  # Sine: 1%
