"""Run directories: one writer, owned files, a fresh start that deletes only what the run wrote."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from dspolicy._rundir import LOCK, MANIFEST, RunDir, RunDirError, read_job

FILES = ("model.json", "metrics.json")


def _snapshot(folder):
    return {p: open(os.path.join(folder, p), "rb").read() for p in sorted(os.listdir(folder))
            if os.path.isfile(os.path.join(folder, p))}


def test_a_new_folder_gets_a_lock_and_a_manifest(tmp_path):
    out = tmp_path / "run"
    with RunDir(out, "fit", FILES).open(identity="abc") as rd:
        assert rd.path("model.json") == os.path.join(out, "model.json")
        with pytest.raises(ValueError, match="not a declared output"):
            rd.path("other.json")
        man = json.loads((out / MANIFEST).read_text())
        assert man["files"] == list(FILES)  # while the run writes, it claims every name it may write
        open(rd.path("model.json"), "w").write("{}")
    man = json.loads((out / MANIFEST).read_text())
    # once it is done, only what it wrote: metrics.json stays free for the user
    assert man["kind"] == "fit" and man["owner"] == "fit" and man["files"] == ["model.json"]
    assert man["identity"] == "abc" and (out / LOCK).exists()
    (out / "metrics.json").write_text("the user's")
    with pytest.raises(RunDirError, match="metrics.json, which the dspolicy run there did not write"):
        RunDir(out, "fit", FILES).open()
    assert (out / "metrics.json").read_text() == "the user's"


def test_a_link_in_the_folder_is_not_written_through(tmp_path):
    out = tmp_path / "linked"
    with RunDir(out, "fit", FILES).open() as rd:
        open(rd.path("model.json"), "w").write("{}")
    (tmp_path / "precious.txt").write_text("keep")
    (out / "model.json").unlink()
    (out / "model.json").symlink_to(tmp_path / "precious.txt")
    with pytest.raises(RunDirError, match="is a symbolic link"):
        RunDir(out, "fit", FILES).open()
    assert (tmp_path / "precious.txt").read_text() == "keep"


def test_a_users_file_with_an_output_name_is_never_overwritten(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "model.json").write_text("my model")
    (out / "notes.txt").write_text("my notes")
    before = _snapshot(out)
    with pytest.raises(RunDirError, match="model.json, which no dspolicy run claims"):
        RunDir(out, "fit", FILES).open()
    assert _snapshot(out) == before  # nothing written, not even a lock file
    # a folder with only unrelated files is fine: they are left alone
    (out / "model.json").unlink()
    with RunDir(out, "fit", FILES).open():
        pass
    assert (out / "notes.txt").read_text() == "my notes"


def test_another_kind_of_run_and_an_input_are_refused(tmp_path):
    out = tmp_path / "fit"
    with RunDir(out, "fit", FILES).open() as rd:
        open(rd.path("model.json"), "w").write("{}")
    with pytest.raises(RunDirError, match="holds a 'fit' run"):
        RunDir(out, "improve", ("model.json",)).open()
    with pytest.raises(RunDirError, match="is an input of this run"):
        RunDir(out, "fit", FILES, inputs=[str(out / "model.json")]).open()
    with RunDir(out, "fit", FILES).open():  # the same kind may replace its own files
        pass


def test_a_second_writer_is_refused_while_the_first_holds_the_lock(tmp_path):
    out = tmp_path / "busy"
    first = RunDir(out, "fit", FILES).open()
    with pytest.raises(RunDirError, match="another dspolicy process"):
        RunDir(out, "fit", FILES).open()
    # and from another process, where flock is what stops it
    code = ("import sys; from dspolicy._rundir import RunDir, RunDirError\n"
            "try:\n    RunDir(sys.argv[1], 'fit', ['model.json']).open()\nexcept RunDirError as e:\n"
            "    print(e); sys.exit(3)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3 and "another dspolicy process" in proc.stdout
    first.close()
    with RunDir(out, "fit", FILES).open():  # released: the next writer gets it
        pass


def test_the_lock_dies_with_its_process(tmp_path):
    out = tmp_path / "killed"
    code = ("import sys, time; from dspolicy._rundir import RunDir\n"
            "rd = RunDir(sys.argv[1], 'fit', ['model.json']).open(); print('locked', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirError, match="another dspolicy process"):
            RunDir(out, "fit", FILES).open()
    finally:
        proc.kill()
        proc.wait(timeout=30)
    with RunDir(out, "fit", FILES).open():  # kill -9 released it: no stale lock
        pass


def test_fresh_deletes_only_files_the_same_owner_wrote(tmp_path):
    out = tmp_path / "demo"
    with RunDir(out, "improve", ("checkpoint.json", "result.json"), owner="demo").open() as rd:
        open(rd.path("checkpoint.json"), "w").write("{}")
    (out / "mine.txt").write_text("keep")
    (out / "sub").mkdir()
    with RunDir(out, "improve", ("checkpoint.json", "result.json"), owner="demo").open(
            fresh=True, has_run="checkpoint.json"):
        pass
    assert not (out / "checkpoint.json").exists()
    assert (out / "mine.txt").read_text() == "keep" and (out / "sub").is_dir()
    # a run the user started is not the demo's to replace
    user = tmp_path / "user"
    with RunDir(user, "improve", ("checkpoint.json",)).open() as rd:
        open(rd.path("checkpoint.json"), "w").write("{}")
    before = _snapshot(user)
    with pytest.raises(RunDirError, match="started by 'improve'"):
        RunDir(user, "improve", ("checkpoint.json",), owner="demo").open(fresh=True)
    assert _snapshot(user) == before


def test_resume_needs_the_same_identity_and_a_run_needs_resume(tmp_path):
    out = tmp_path / "r"
    with RunDir(out, "improve", ("checkpoint.json",)).open(identity="one") as rd:
        open(rd.path("checkpoint.json"), "w").write("{}")
    before = _snapshot(out)
    with pytest.raises(RunDirError, match="already holds a run"):
        RunDir(out, "improve", ("checkpoint.json",)).open(identity="one", has_run="checkpoint.json")
    with pytest.raises(RunDirError, match="another task or model"):
        RunDir(out, "improve", ("checkpoint.json",)).open(resume=True, identity="two", has_run="checkpoint.json")
    assert _snapshot(out) == before
    with RunDir(out, "improve", ("checkpoint.json",)).open(resume=True, identity="one", has_run="checkpoint.json"):
        pass


def test_a_failure_in_a_folder_the_run_created_leaves_nothing(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with RunDir(out, "fit", FILES).open():
            raise RuntimeError("the fit failed")
    assert not out.exists()
    with pytest.raises(RunDirError, match="not a folder"):
        (tmp_path / "file").write_text("x")
        RunDir(tmp_path / "file", "fit", FILES).open()
    bad = tmp_path / "badman"
    bad.mkdir()
    (bad / MANIFEST).write_text("[1, 2]")
    with pytest.raises(RunDirError, match="not a dspolicy run manifest"):
        RunDir(bad, "fit", FILES).open()


def test_read_job_checks_the_version_the_identity_and_the_fields(tmp_path):
    path = tmp_path / "job.json"
    good = {"version": 1, "identity": "ab" * 32, "record": {"x": 1}}
    path.write_text(json.dumps(good))
    assert read_job(str(path), 1, "ab" * 32, ("record",)) == good
    for bad, why in (({**good, "version": 2}, r"version 2, this dspolicy writes 1"),
                     ({**good, "identity": "cd" * 32}, r"made with another config \(identity cdcdcdcdcdcd, this one "
                                                       r"abababababab\)"),
                     ({"version": 1, "identity": "ab" * 32}, r"no field 'record'"), ([1], r"not a JSON object")):
        path.write_text(json.dumps(bad))
        with pytest.raises(RunDirError, match=r"job.json: not a finished job of this sweep \(" + why + r"\); use "
                                              r"another --out$"):
            read_job(str(path), 1, "ab" * 32, ("record",))
