"""The command line's shared checks and its progress line."""

from __future__ import annotations

import io
import math
import os

import pytest

from dspolicy._cliutil import (
    ArgumentError,
    LiveLine,
    Progress,
    check_number,
    check_output_file,
    fit_line,
    vector3,
    wrap_parts,
)


@pytest.mark.parametrize("flag, value, kw, needle", [
    ("--subsample", 0, {"low": 1, "integer": True}, "--subsample: must be an integer >= 1, got 0"),
    ("--duration", 0.0, {"low": 0, "low_open": True}, "--duration: must be a finite number > 0, got 0"),
    ("--duration", math.inf, {"low": 0, "low_open": True}, "got inf"),
    ("--time-scale", 2.0, {"low": 0, "low_open": True, "high": 1}, "> 0 and <= 1, got 2"),
    ("--k-p", math.nan, {"low": 0, "low_open": True}, "--k-p: must be a finite number > 0, got nan"),
    ("--eps", -1e-3, {"low": 0, "low_open": True}, "got -0.001"),
])
def test_check_number_names_the_flag_the_value_and_the_range(flag, value, kw, needle):
    with pytest.raises(ArgumentError, match="^" + flag) as err:
        check_number(flag, value, **kw)
    assert needle in str(err.value)


def test_check_number_accepts_the_edges():
    assert check_number("--time-scale", 1.0, low=0, low_open=True, high=1) == 1.0
    assert check_number("--smooth", 0, low=0, integer=True) == 0
    assert check_number("--seed", None, low=0) is None


def test_check_output_file(tmp_path):
    check_output_file("--json", tmp_path / "new" / "deeper" / "out.json")  # folders will be created
    with pytest.raises(ArgumentError, match="--json: .* is a folder"):
        check_output_file("--json", tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(ArgumentError, match="--json: cannot create .*f/out.json: .*f is not a folder"):
        check_output_file("--json", tmp_path / "f" / "out.json")
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as root: a read-only folder is still writable")
        with pytest.raises(ArgumentError, match="not writable"):
            check_output_file("--json", ro / "out.json")
    finally:
        os.chmod(ro, 0o755)


def test_vector3_refuses_non_finite_and_wrong_lengths():
    assert vector3("1,2,3", "--start").tolist() == [1.0, 2.0, 3.0]
    for text in ("1,2", "1,2,3,4", "a,b,c", "nan,0,0", "inf,0,0"):
        with pytest.raises(ArgumentError, match="--start: expected three"):
            vector3(text, "--start")


def test_progress_lines_fit_80_columns(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    p = Progress(100000, label="xnes-paper seed 19 ")
    row = {"cost_mean": -1.234567e+300, "cost_best": 9.87654e-300, "cost_best_mean": 9.87654e-300,
           "sigma": 1.2345e-12, "unstable": 123456, "success": 1, "growth": 0.5}
    for update in (1, 10000, 100000):
        p(update, 100000, row)
    lines = err.getvalue().splitlines()
    assert lines and all(len(line) <= 79 for line in lines), [len(line) for line in lines]
    assert lines[-1].startswith("xnes-paper seed 19 [################] 100000/100000 cost -1.235e+300")
    assert fit_line("x" * 100).endswith("...") and len(fit_line("x" * 100)) == 79


def test_progress_shows_the_best_mean_and_the_growth(monkeypatch):
    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    p = Progress(10)
    base = {"cost_mean": 1.5, "sigma": 0.1, "unstable": 0, "cost_best": float("inf")}
    p(1, 1, {**base, "cost_best_mean": 2.5, "growth": 0.25})
    p(1, 1, {**base, "cost_best_mean": 0.75, "growth": 1.0})
    first, second = err.getvalue().splitlines()
    assert "cost 1.5 best 2.5 growing 25% sigma" in first
    assert "cost 1.5 best 0.75 sigma" in second and "growing" not in second


def test_a_live_line_clears_itself_on_a_terminal_only(capsys):
    line = LiveLine()
    line.tty, line.width = True, 20
    line.show("suite: 1/4 done", last=False, plain=False)
    line.clear()
    assert capsys.readouterr().err == "\r" + "suite: 1/4 done".ljust(20) + "\r" + " " * 20 + "\r"
    line.tty = False
    line.clear()
    assert capsys.readouterr().err == ""


def test_result_lines_wrap_between_their_parts_and_lose_no_number():
    parts = ["rollouts to success 96 (IQR 94-96)", "final cost 22.02", "imitation x12.44", "speed x3.95"]
    text = wrap_parts("xnes-paper: success 100%", parts)
    lines = text.splitlines()
    assert len(lines) == 2 and all(len(line) <= 79 for line in lines)
    assert "..." not in text and all(p in text for p in parts)  # a cut (fit_line) dropped the speed ratio
    assert lines[1] == "  imitation x12.44, speed x3.95"
    assert wrap_parts("a: 1", ["b 2", "c 3"]) == "a: 1, b 2, c 3"  # one line when it fits


def test_ctrl_c_in_a_sweep_ends_the_open_progress_line_first(capsys):
    line = LiveLine()
    line.tty, line.width = True, 20
    line.show("compare: 1/4 done", last=False, plain=False)
    capsys.readouterr()
    LiveLine.end()
    assert capsys.readouterr().err == "\n"  # "dspolicy: interrupted" then starts on its own line
    LiveLine.end()
    line.show("compare: 4/4 done", last=True, plain=False)
    capsys.readouterr()
    LiveLine.end()
    assert capsys.readouterr().err == ""  # nothing left open: no blank line
