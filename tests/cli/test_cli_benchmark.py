"""``dspolicy benchmark lasa``: the JSON and Markdown it writes, and its input errors.

The document's summary is recomputed here from its per-shape rows (one shape:
the means are that shape's numbers), and the Markdown file is the library's
table of the same document.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import assert_input_error, run_cli

from dspolicy.evaluate import lasa_benchmark


@pytest.mark.slow  # a K = 10 fit on a LASA shape (its own JAX compile)
def test_benchmark_lasa_json_and_markdown(capsys, tmp_path):
    out, md = tmp_path / "lasa.json", tmp_path / "lasa.md"
    code, stdout, _ = run_cli(capsys, "benchmark", "lasa", "--shapes", "Sine", "--max-iter", "60",
                              "--json", out, "--markdown", md)
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["protocol"] == "ds-opt" and doc["objective"] == "rmse"
    s = doc["settings"]
    assert (s["n_components"], s["repetitions"], s["seed"], s["max_iter"], s["eps"], s["min_std"],
            s["n_restarts"]) == (10, 1, 0, 60, 1e-3, 0.05, 1)
    assert list(doc["shapes"]) == ["Sine"]
    row = doc["shapes"]["Sine"]
    assert row["K"] == 10
    assert row["max_sym_eig"] <= -1e-3 + 1e-12
    # the field predicts the demonstrated velocities far better than xdot = 0 does; the
    # zero field's error is the mean over points of the RMS speed, computed here from the data
    for part, demos in zip(("train", "test"), lasa_benchmark.split_shape("Sine")):
        v = demos.velocities.reshape(-1, 2)
        zero_field = np.mean(np.sqrt(np.mean(v**2, axis=1)))
        assert row[f"rmse_{part}"] < 0.4 * zero_field, (part, row[f"rmse_{part}"], zero_field)
    # one shape: the summary is its row
    summary = doc["summary"]
    assert summary["n_shapes"] == 1
    for key in ("rmse_train", "rmse_test", "edot_train", "edot_test", "dtwd_train", "dtwd_test",
                "sea_train", "sea_test"):
        assert summary[f"{key}_mean"] == pytest.approx(row[key], rel=1e-12), key
    assert summary["converged_fraction_min"] == row["converged_fraction"]
    assert summary["max_sym_eig_max"] == row["max_sym_eig"]
    assert summary["fit_seconds_median"] == row["fit_seconds"]
    assert md.read_text() == lasa_benchmark.markdown_table(doc) + "\n"
    assert lasa_benchmark.markdown_table(doc).split("\n\n", 1)[1] in stdout
    assert "published SEDS" in stdout
    assert f"wrote {out}" in stdout and f"wrote {md}" in stdout


def test_benchmark_bad_input_exits_2_with_one_line(capsys, tmp_path):
    out = tmp_path / "lasa.json"
    assert_input_error(capsys, ["benchmark", "lasa", "--shapes", "Angle,Nope", "--json", out], "Nope")
    assert not out.exists()  # the names are checked before any fitting


def _untimed(doc):
    return {k: v for k, v in doc.items() if k not in ("shapes", "summary")}, \
        {n: {k: v for k, v in r.items() if k != "fit_seconds"} for n, r in doc["shapes"].items()}


@pytest.mark.slow  # 2 small fits, twice, one of them on a LocalCluster of 2 workers
def test_benchmark_lasa_on_the_engine_with_job_folders(capsys, tmp_path):
    pytest.importorskip("distributed")
    common = ["benchmark", "lasa", "--shapes", "Sine,Angle", "-K", "2", "--max-iter", "8"]
    docs = []
    for jobs in ("1", "2"):
        code, stdout, stderr = run_cli(capsys, *common, "--jobs", jobs, "--out", tmp_path / f"jobs{jobs}",
                                       "--json", tmp_path / f"lasa{jobs}.json")
        assert code == 0, stderr
        assert stdout.index("Sine") < stdout.index("Angle")  # the progress lines in the shapes' order
        docs.append(json.loads((tmp_path / f"lasa{jobs}.json").read_text()))
    assert _untimed(docs[0]) == _untimed(docs[1])
    folders = sorted(p.name for p in (tmp_path / "jobs1").iterdir())
    assert folders == ["Angle-rep0", "Sine-rep0"]
    mtimes = {f: (tmp_path / "jobs1" / f / "job.json").stat().st_mtime_ns for f in folders}
    code, _, stderr = run_cli(capsys, *common, "--out", tmp_path / "jobs1", "--json", tmp_path / "again.json")
    assert code == 0, stderr
    assert {f: (tmp_path / "jobs1" / f / "job.json").stat().st_mtime_ns for f in folders} == mtimes  # read back
    assert json.loads((tmp_path / "again.json").read_text()) == docs[0]  # the fit times too: they were read back
