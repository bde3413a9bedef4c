"""``dspolicy export``: the command line (the formats themselves: tests/learn/test_export.py)."""

import numpy as np
import pytest
import scipy.io
from cli_helpers import assert_input_error, run_cli

from dspolicy.learn import GMRDS, StableDS


def models(tmp_path):
    """Model files: a StableDS, the same with the speed law (section 3.10), and a GMRDS with free biases."""
    rng = np.random.default_rng(0)
    K, d = 3, 3
    A = np.stack([-(1.0 + k) * np.eye(d) for k in range(K)])
    args = (np.full(K, 1 / K), rng.normal(size=(K, d)), np.stack([np.eye(d)] * K), A, np.zeros(d))
    paths = {}
    for name, model in [("stable", StableDS.from_arrays(*args)),
                        ("speed", StableDS.from_arrays(*args, speed_A=A[:2] * 0.5)),
                        ("gmr", GMRDS.from_arrays(*args, b=rng.normal(size=(K, d))))]:
        paths[name] = tmp_path / f"{name}.json"
        model.save(paths[name])
    return paths


def test_export_each_format(tmp_path, capsys):
    paths = models(tmp_path)
    for fmt, ext in [("lpvds-yaml", "yml"), ("mat", "mat"), ("json", "json")]:
        out = tmp_path / f"out.{ext}"
        code, stdout, _ = run_cli(capsys, "export", paths["stable"], "--format", fmt, "--out", out)
        assert code == 0 and out.exists() and f"wrote {out}" in stdout
    assert "K: 3.0" in (tmp_path / "out.yml").read_text()
    np.testing.assert_array_equal(scipy.io.loadmat(tmp_path / "out.mat")["att"], np.zeros((3, 1)))


def test_export_refuses_an_existing_out(tmp_path, capsys):
    paths = models(tmp_path)
    out = tmp_path / "taken.yml"
    out.write_text("mine")
    assert_input_error(capsys, ["export", paths["stable"], "--format", "lpvds-yaml", "--out", out],
                       "never overwrites")
    assert out.read_text() == "mine"


def test_export_refuses_what_the_format_cannot_hold(tmp_path, capsys):
    paths = models(tmp_path)
    assert_input_error(capsys, ["export", paths["speed"], "--format", "lpvds-yaml", "--out", tmp_path / "a.yml"],
                       "--drop-speed-law")
    assert_input_error(capsys, ["export", paths["gmr"], "--format", "lpvds-yaml", "--out", tmp_path / "b.yml"],
                       "free biases")
    assert not (tmp_path / "a.yml").exists() and not (tmp_path / "b.yml").exists()
    code, stdout, _ = run_cli(capsys, "export", paths["speed"], "--format", "mat", "--out", tmp_path / "c.mat",
                              "--drop-speed-law")
    assert code == 0 and "without its speed law" in stdout
    code, _, _ = run_cli(capsys, "export", paths["gmr"], "--format", "mat", "--out", tmp_path / "d.mat")
    assert code == 0


def test_export_bad_arguments(tmp_path, capsys):
    assert_input_error(capsys, ["export", tmp_path / "missing.json", "--format", "mat", "--out", tmp_path / "x.mat"],
                       "no such model file")
    with pytest.raises(SystemExit) as exc:
        run_cli(capsys, "export", tmp_path / "m.json", "--format", "csv", "--out", tmp_path / "x")
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err
