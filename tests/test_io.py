"""Tests of dspolicy._io: atomic file writes, the JSON codec (plain and exact modes), and the one JSON reader.

The last section checks that optimizer state files are read through it (model files: tests/learn/test_modelio.py).
"""

import copy
import io
import json
import math
import os
import pickle
import stat

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dspolicy import _io
from dspolicy._io import MAX_JSON_DEPTH, atomic_write, from_json, parse_json, read_json, to_json, write_json
from dspolicy.exceptions import DSPolicyError, FileFormatError
from dspolicy.optim import XNES, OptimizerStateError, load_state


def _listing(folder):
    return sorted(os.listdir(folder))


def _via_json_text(value):
    """``value`` through ``to_json(exact=True)``, JSON text (no NaN allowed) and back."""
    text = json.dumps(to_json(value, exact=True), allow_nan=False)
    return from_json(json.loads(text))


def _assert_same_array(a, b):
    """Same type, dtype, shape and bytes."""
    assert isinstance(b, np.ndarray)
    assert b.dtype == a.dtype
    assert b.shape == a.shape
    assert b.tobytes() == a.tobytes()


@pytest.fixture
def umask():
    """Set the umask for one test, restoring it afterwards."""
    old = os.umask(0o022)
    yield os.umask
    os.umask(old)


# --------------------------------------------------------------------------
# atomic_write
# --------------------------------------------------------------------------


def test_atomic_write_text_and_bytes(tmp_path):
    path = tmp_path / "a.txt"
    assert atomic_write(path, "héllo\n") == str(path)
    assert path.read_bytes() == "héllo\n".encode("utf-8")
    raw = bytes(range(256))
    assert atomic_write(str(path), raw) == str(path)  # replaces the old content
    assert path.read_bytes() == raw
    assert _listing(tmp_path) == ["a.txt"]  # no temporary file left behind


def test_atomic_write_relative_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert atomic_write("rel.txt", "x") == "rel.txt"
    assert (tmp_path / "rel.txt").read_text() == "x"
    assert _listing(tmp_path) == ["rel.txt"]


def test_atomic_write_temporary_file_is_in_the_destination_folder(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        with open(src, "rb") as fh:
            seen.append((src, dst, fh.read()))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    atomic_write(tmp_path / "f.json", b"one")
    atomic_write(tmp_path / "f.json", b"two")
    assert [s[1] for s in seen] == [str(tmp_path / "f.json")] * 2
    assert [s[2] for s in seen] == [b"one", b"two"]  # the temporary file held the full data
    tmp_names = [os.path.basename(s[0]) for s in seen]
    for src, _, _ in seen:
        assert os.path.dirname(src) == str(tmp_path)  # same file system: the rename is atomic
    for name in tmp_names:
        assert name.startswith(".f.json.") and name.endswith(".tmp")
        assert f".{os.getpid()}." in name
    # two writers (here the same process twice) never share a temporary file
    assert tmp_names[0] != tmp_names[1]
    assert _listing(tmp_path) == ["f.json"]


def test_atomic_write_failed_replace_leaves_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "keep.txt"
    path.write_text("old content")

    def boom(src, dst):
        assert os.path.exists(src)  # the new data was written, then the rename fails
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        atomic_write(path, "new content")
    assert path.read_text() == "old content"
    assert _listing(tmp_path) == ["keep.txt"]


def test_atomic_write_failed_write_leaves_no_file(tmp_path, monkeypatch):
    def boom(fd):
        raise OSError("fsync failed")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError, match="fsync failed"):
        atomic_write(tmp_path / "new.txt", "data")
    assert _listing(tmp_path) == []
    monkeypatch.undo()
    # data that is neither str nor bytes fails in the write, after the temporary file exists
    (tmp_path / "old.txt").write_text("old")
    with pytest.raises(TypeError):
        atomic_write(tmp_path / "old.txt", 12345)
    assert (tmp_path / "old.txt").read_text() == "old"
    assert _listing(tmp_path) == ["old.txt"]


def test_write_behind_returns_before_the_write_and_flush_waits_for_it(tmp_path, monkeypatch):
    import threading

    go, real = threading.Event(), _io.atomic_write

    def slow(path, data):  # a disk that takes its time: the write waits until the test lets it go
        assert go.wait(10), "the write was never let go"
        return real(path, data)

    monkeypatch.setattr(_io, "atomic_write", slow)
    w = _io.WriteBehind()
    w.submit([(tmp_path / "a.txt", "1"), (tmp_path / "b.txt", "2")])
    assert _listing(tmp_path) == []  # submit returned while its batch still waits
    go.set()
    w.flush()
    assert (tmp_path / "a.txt").read_text() == "1" and (tmp_path / "b.txt").read_text() == "2"
    assert _listing(tmp_path) == ["a.txt", "b.txt"]


def test_write_behind_writes_batches_in_order_and_raises_a_failed_write(tmp_path):
    w = _io.WriteBehind()
    path = tmp_path / "a.txt"
    for i in range(20):
        w.submit([(path, str(i)), (tmp_path / "b.txt", str(-i))])
    w.flush()
    assert path.read_text() == "19" and (tmp_path / "b.txt").read_text() == "-19"
    (tmp_path / "plain").write_text("x")
    bad = tmp_path / "plain" / "c.txt"  # a folder that is a file: the write fails, in the thread
    w.submit([(bad, "1")])
    with pytest.raises(OSError, match="c.txt"):
        w.flush()
    w.flush()  # raised once
    w.submit([(bad, "1")])
    with pytest.raises(OSError, match="c.txt"):  # the next submit raises it, and writes nothing of its own
        w.submit([(path, "new")])
    w.flush()
    assert path.read_text() == "19"


def test_atomic_write_interrupt_cleans_up(tmp_path, monkeypatch):
    # BaseException too (Ctrl-C between write and rename)
    def interrupt(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", interrupt)
    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "x.txt", "data")
    assert _listing(tmp_path) == []


def test_atomic_write_creates_missing_folders(tmp_path):
    target = tmp_path / "no" / "such" / "file.txt"
    assert atomic_write(target, "x") == str(target)
    assert target.read_text() == "x"
    assert (_listing(tmp_path), _listing(tmp_path / "no"), _listing(target.parent)) == (["no"], ["such"], ["file.txt"])


def test_atomic_write_under_a_file_names_the_path(tmp_path):
    (tmp_path / "plain").write_text("keep")
    target = tmp_path / "plain" / "file.txt"
    with pytest.raises(OSError) as err:  # FileExistsError: "plain" is a file where a folder is needed
        atomic_write(target, "x")
    assert f"cannot write {target}" in str(err.value) and err.value.filename == str(tmp_path / "plain")
    assert (tmp_path / "plain").read_text() == "keep"
    assert _listing(tmp_path) == ["plain"]


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_write_mode_follows_umask(tmp_path, umask, mask, mode):
    umask(mask)
    atomic_write(tmp_path / "atomic.txt", "x")
    with open(tmp_path / "plain.txt", "w") as fh:  # what a plain open() gives
        fh.write("x")
    assert stat.S_IMODE(os.stat(tmp_path / "atomic.txt").st_mode) == mode
    assert stat.S_IMODE(os.stat(tmp_path / "plain.txt").st_mode) == mode


# --------------------------------------------------------------------------
# to_json, plain mode
# --------------------------------------------------------------------------


def test_to_json_plain_arrays_and_scalars():
    doc = {
        "a": np.array([[1.5, -2.0], [np.nan, np.inf]]),
        "i": np.arange(3, dtype=np.int32),
        "b": np.array([True, False]),
        "f32": np.float32(0.5),
        "f64": np.float64(-1.25),
        "i64": np.int64(7),
        "u8": np.uint8(255),
        "flag": np.bool_(True),
        "t": (1, 2.0, "x", None),
        "nan": float("nan"),
        "ninf": np.float64(-np.inf),
        "nested": {"list": [np.float64(np.nan), {"x": np.array(3.0)}]},
    }
    out = to_json(doc)
    assert out == {
        "a": [[1.5, -2.0], [None, None]],
        "i": [0, 1, 2],
        "b": [True, False],
        "f32": 0.5,
        "f64": -1.25,
        "i64": 7,
        "u8": 255,
        "flag": True,
        "t": [1, 2.0, "x", None],
        "nan": None,
        "ninf": None,
        "nested": {"list": [None, {"x": 3.0}]},
    }
    # Python types, not NumPy ones (json.dumps would refuse np.int64 and np.bool_)
    assert type(out["i"][0]) is int and type(out["b"][0]) is bool
    assert type(out["f32"]) is float and type(out["i64"]) is int and type(out["u8"]) is int
    assert type(out["flag"]) is bool and type(out["nested"]["list"][1]["x"]) is float
    json.dumps(out, allow_nan=False)  # valid strict JSON
    # a float32 array gives the float32 values themselves
    assert to_json(np.array([0.1], np.float32)) == [float(np.float32(0.1))]


def test_to_json_plain_allows_non_string_keys():
    assert to_json({1: np.int64(2)}) == {1: 2}


def test_to_json_does_not_modify_its_input():
    a = np.array([1.0, np.nan])
    doc = {"a": a, "l": [np.nan]}
    to_json(doc)
    to_json(doc, exact=True)
    assert doc["l"][0] != doc["l"][0] and np.isnan(a[1]) and doc["a"] is a


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("bad", [np.array(["a", "b"]), np.array([object()], dtype=object),
                                 np.array([1 + 2j]), {1, 2}, 1 + 2j, object(), b"bytes"])
def test_to_json_rejects_unstorable_values(bad, exact):
    with pytest.raises(TypeError):
        to_json({"x": [bad]}, exact=exact)


# --------------------------------------------------------------------------
# to_json, exact mode, and from_json
# --------------------------------------------------------------------------


def test_to_json_exact_tags():
    a = np.array([[1.0, -np.inf], [np.nan, -0.0], [np.inf, 2.5]])
    assert to_json(a, exact=True) == {"__ndarray__": [1.0, "-inf", "nan", -0.0, "inf", 2.5],
                                      "dtype": "<f8", "shape": [3, 2]}
    assert to_json(np.array([1, 2], np.int16), exact=True) == {"__ndarray__": [1, 2], "dtype": "<i2",
                                                                 "shape": [2]}
    assert to_json(np.array(True), exact=True) == {"__ndarray__": [True], "dtype": "|b1", "shape": []}
    assert to_json(float("inf"), exact=True) == {"__float__": "inf"}
    assert to_json(np.float32(-np.inf), exact=True) == {"__float__": "-inf"}
    assert to_json(float("nan"), exact=True) == {"__float__": "nan"}
    assert to_json((1.5, np.int64(2), np.bool_(False)), exact=True) == [1.5, 2, False]


def test_to_json_exact_requires_string_keys():
    with pytest.raises(TypeError, match="int"):
        to_json({"ok": {3: 1.0}}, exact=True)


def test_from_json_round_trip_bit_for_bit():
    doc = {
        "f8": np.array([[0.1, -0.0, np.nan], [np.inf, -np.inf, 5e-324]]),
        "f4": np.array([np.float32(0.1), -np.float32(0.0), np.float32(np.inf), np.float32(np.nan)]),
        "i8": np.array([-(2**63), 2**63 - 1], np.int64),
        "u8": np.array([0, 2**64 - 1], np.uint64),
        "i1": np.array([[-128, 127]], np.int8),
        "b": np.array([[True, False, True]]),
        "empty": np.zeros((0, 3)),
        "scalar0d": np.array(np.pi),
        "big_endian": np.array([1.5, -2.25], ">f8"),
        "plain": [1, 2.5, "s", None, True, {"k": -0.0}],
    }
    back = _via_json_text(doc)
    assert set(back) == set(doc)
    for key, value in doc.items():
        if isinstance(value, np.ndarray):
            _assert_same_array(value, back[key])
    assert back["plain"] == doc["plain"]
    assert math.copysign(1.0, back["plain"][5]["k"]) == -1.0


@pytest.mark.parametrize("x", [-0.0, 0.1, 1e308, 5e-324, -np.inf, np.inf, 2.0**-1074, 1 / 3])
def test_from_json_round_trip_scalars(x):
    back = _via_json_text({"x": x})["x"]
    assert type(back) is float
    assert np.array(back).tobytes() == np.array(x).tobytes()


def test_from_json_round_trip_nan_scalar():
    back = _via_json_text([float("nan"), np.float64(np.nan)])
    assert all(type(v) is float and math.isnan(v) for v in back)


_DTYPES = [np.float64, np.float32, np.int64, np.int32, np.uint8, np.bool_]


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(_DTYPES), st.lists(st.integers(0, 3), min_size=0, max_size=3), st.data())
def test_from_json_inverts_exact_mode_property(dtype, shape, data):
    dt = np.dtype(dtype)
    if dt.kind == "f":
        # non-finite values, -0.0 and subnormals included (NaN is the standard quiet NaN, which
        # is what "nan" reads back as)
        elements = st.one_of(st.floats(width=8 * dt.itemsize, allow_nan=False),
                             st.just(float("nan")))
    else:
        elements = None
    a = data.draw(arrays(dt, tuple(shape), elements=elements))
    _assert_same_array(a, _via_json_text({"a": a})["a"])


def test_from_json_leaves_plain_values():
    v = {"a": [1, 2.5, None, "inf", {"b": True}]}
    assert from_json(v) == v  # a plain string "inf" is not a tagged float


@pytest.mark.parametrize("bad", [
    {"__ndarray__": [1, 2], "dtype": "<U3", "shape": [2]},
    {"__ndarray__": [1, 2], "dtype": "|O", "shape": [2]},
    {"__ndarray__": [1, 2], "dtype": "not-a-dtype", "shape": [2]},
    {"__ndarray__": [1, 2], "dtype": "<f8"},
    {"__ndarray__": [1, 2], "shape": [2]},
    {"__ndarray__": [1, 2, 3], "dtype": "<f8", "shape": [2]},
    {"__ndarray__": ["infinity"], "dtype": "<f8", "shape": [1]},
    {"__float__": "huge"},
    {"__float__": [1]},
])
def test_from_json_rejects_malformed_tags(bad):
    with pytest.raises(ValueError, match="bad"):
        from_json({"x": [bad]})


# --------------------------------------------------------------------------
# write_json, read_json
# --------------------------------------------------------------------------


def test_write_json_plain(tmp_path):
    path = tmp_path / "m.json"
    doc = {"rmse": np.float64(1.5), "bad": np.nan, "arr": np.array([1, 2])}
    assert write_json(path, doc) == str(path)
    text = path.read_text()
    assert text == json.dumps({"rmse": 1.5, "bad": None, "arr": [1, 2]}, indent=1) + "\n"
    assert read_json(path) == {"rmse": 1.5, "bad": None, "arr": [1, 2]}
    write_json(path, {"x": [1]}, indent=None)
    assert path.read_text() == '{"x": [1]}\n'
    assert _listing(tmp_path) == ["m.json"]


def test_write_json_exact_round_trip(tmp_path):
    state = {"mean": np.array([0.1, -0.0, np.inf]), "sigma": np.float64(np.nan), "n": 3}
    write_json(tmp_path / "s.json", state, exact=True)
    back = from_json(read_json(tmp_path / "s.json"))
    _assert_same_array(state["mean"], back["mean"])
    assert math.isnan(back["sigma"]) and back["n"] == 3
    # strict JSON: no bare NaN / Infinity tokens in the file
    assert "NaN" not in (tmp_path / "s.json").read_text()
    assert "Infinity" not in (tmp_path / "s.json").read_text()


def test_write_json_unstorable_value_leaves_old_file(tmp_path):
    path = tmp_path / "doc.json"
    write_json(path, {"v": 1})
    with pytest.raises(TypeError):
        write_json(path, {"v": {1, 2}})
    with pytest.raises(TypeError):
        write_json(path, {1: 2.0}, exact=True)
    assert read_json(path) == {"v": 1}
    assert _listing(tmp_path) == ["doc.json"]


def test_read_json_errors(tmp_path):
    with pytest.raises(OSError):
        read_json(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text('{"a": ')
    with pytest.raises(ValueError):
        read_json(tmp_path / "broken.json")


def _read_error(path, **kwargs):
    """The one-line message of the FileFormatError that ``read_json(path)`` raises."""
    with pytest.raises(FileFormatError) as err:
        read_json(path, **kwargs)
    assert isinstance(err.value, DSPolicyError) and isinstance(err.value, ValueError)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    assert err.value.path == str(path) and msg == f"{path}: {err.value.reason}"
    return msg


def test_read_json_deep_nesting_is_refused_not_a_recursion_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100000 + "]" * 100000)
    assert _read_error(path) == f"{path}: nested too deeply (more than {MAX_JSON_DEPTH} levels of arrays and objects)"
    # unbalanced and mixed brackets too
    path.write_text('{"a": ' * 5000 + "1" + "}" * 5000)
    assert "nested too deeply" in _read_error(path)
    path.write_text("[" * 100000)
    assert "nested too deeply" in _read_error(path)


def test_read_json_depth_limit_is_exact_and_ignores_brackets_in_strings(tmp_path):
    path = tmp_path / "d.json"
    path.write_text("[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH)
    doc = read_json(path)
    for _ in range(MAX_JSON_DEPTH - 1):
        doc = doc[0]
    assert doc == []
    path.write_text("[" * (MAX_JSON_DEPTH + 1) + "]" * (MAX_JSON_DEPTH + 1))
    assert "more than 100 levels" in _read_error(path)
    text = json.dumps(["[{" * 10000 + '\\"', '"[[', "]]"])  # brackets inside strings, escaped quotes
    path.write_text(text)
    assert read_json(path) == json.loads(text)
    # many brackets, little depth: a long flat list of short lists
    flat = [[i] for i in range(5000)]
    path.write_text(json.dumps(flat))
    assert read_json(path) == flat


def test_read_json_truncated_file_names_file_line_and_column(tmp_path):
    path = tmp_path / "cut.json"
    text = json.dumps({"a": list(range(10)), "b": {"c": [1.5, 2.5]}}, indent=1)
    path.write_text(text[:40])
    msg = _read_error(path)
    err = pytest.raises(json.JSONDecodeError, json.loads, text[:40]).value
    assert msg == f"{path}: not valid JSON (line {err.lineno}, column {err.colno}: {err.msg})"
    assert err.lineno > 1  # the position is the file's own
    path.write_text("")
    assert _read_error(path) == f"{path}: not valid JSON (empty file)"
    path.write_text("1" * 5000)  # a ValueError of json other than JSONDecodeError
    assert "not valid JSON" in _read_error(path)


def test_read_json_non_utf8_file(tmp_path):
    path = tmp_path / "latin1.json"
    path.write_bytes('{"name": "caf\xe9"}'.encode("latin-1"))
    assert _read_error(path) == f"{path}: not UTF-8 text (byte 0xe9 at offset 13)"
    path.write_bytes(b"\xef\xbb\xbf" + b'{"a": 1}')  # a UTF-8 byte order mark is fine
    assert read_json(path, expect=dict) == {"a": 1}


@pytest.mark.parametrize("text, got", [("[1, 2]", "an array"), ('"x"', "a string"), ("3", "a number"),
                                       ("null", "null"), ("true", "a boolean")])
def test_read_json_expect_object(tmp_path, text, got):
    path = tmp_path / "top.json"
    path.write_text(text)
    assert read_json(path) == json.loads(text)  # no expectation: any document
    assert _read_error(path, expect=dict) == f"{path}: expected a JSON object at the top level, got {got}"


def test_read_json_expect_array_and_bad_expect(tmp_path):
    path = tmp_path / "top.json"
    path.write_text('{"a": 1}')
    assert _read_error(path, expect=list) == f"{path}: expected a JSON array at the top level, got an object"
    path.write_text("[1]")
    assert read_json(path, expect=list) == [1]
    with pytest.raises(TypeError, match="expect"):
        read_json(path, expect=int)


def test_read_json_keeps_nan_and_infinity_tokens(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text("[NaN, Infinity, -Infinity]")
    out = read_json(path)
    assert math.isnan(out[0]) and out[1:] == [math.inf, -math.inf]


def test_parse_json_names_where_the_text_came_from():
    with pytest.raises(FileFormatError, match=r"^state.npz \(__meta__\): not valid JSON \(line 1, column 2"):
        parse_json("{not json", "state.npz (__meta__)")
    assert parse_json(b'{"a": [1]}', "x", expect=dict) == {"a": [1]}


def test_file_format_error_pickles():
    err = pickle.loads(pickle.dumps(FileFormatError("f.json", "not UTF-8 text")))
    assert (err.path, err.reason, str(err)) == ("f.json", "not UTF-8 text", "f.json: not UTF-8 text")


# --------------------------------------------------------------------------
# the package's JSON files go through read_json / parse_json: optimizer state files
# (model files: tests/learn/test_modelio.py)
# --------------------------------------------------------------------------


def _state_error(path):
    with pytest.raises(OptimizerStateError) as err:
        load_state(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith((f"{path}: ", f"corrupt optimizer state file {path}")), msg
    assert msg.count(str(path)) == 1, msg
    return msg


@pytest.fixture
def state_json(tmp_path):
    path = tmp_path / "state.json"
    XNES(np.ones(3), 0.5, seed=0).save(path)
    return path


def test_state_file_missing_field_names_the_file_and_the_field(state_json):
    doc = json.loads(state_json.read_text())
    del doc["state"]["sigma"]
    state_json.write_text(json.dumps(doc))
    msg = _state_error(state_json)
    assert msg.startswith(f"{state_json}: ") and "missing fields ['sigma']" in msg


def test_state_file_wrong_types_name_the_file(state_json):
    doc = json.loads(state_json.read_text())
    for edit, needle in ((lambda d: d.update(state=[1]), "'state' must be an object"),
                         (lambda d: d["state"].update(mean={"__ndarray__": 5, "dtype": "<f8", "shape": [3]}),
                          "bad array"),
                         (lambda d: d.update({"class": 7}), "unknown optimizer class 7")):
        bad = copy.deepcopy(doc)
        edit(bad)
        state_json.write_text(json.dumps(bad))
        assert needle in _state_error(state_json)
    state_json.write_text("[1, 2]")
    assert "expected a JSON object at the top level, got an array" in _state_error(state_json)


def test_state_file_corrupt_json_names_the_file(state_json):
    text = state_json.read_text()
    state_json.write_text(text[: len(text) // 2])
    assert f"{state_json}: not valid JSON (line 1, column " in _state_error(state_json)
    state_json.write_text("[" * 100000 + "]" * 100000)
    assert "nested too deeply" in _state_error(state_json)
    state_json.write_bytes(b'{"format": "\xe9"}')
    assert "not UTF-8 text" in _state_error(state_json)


def test_state_npz_header_errors_name_the_file(tmp_path):
    good = tmp_path / "good.npz"
    XNES(np.ones(3), 0.5, seed=0).save(good)
    with np.load(good) as z:
        content = {k: z[k] for k in z.files}
    bad = tmp_path / "bad.npz"

    def write(**arrays):
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        bad.write_bytes(buf.getvalue())
        return bad

    msg = _state_error(write(**dict(content, __meta__=np.array('{"format": '))))
    assert msg.startswith(f"corrupt optimizer state file {bad} (__meta__): not valid JSON (line 1, column 12")
    msg = _state_error(write(**dict(content, __meta__=np.array("[" * 5000 + "]" * 5000))))
    assert "(__meta__): nested too deeply" in msg
    msg = _state_error(write(**dict(content, __meta__=np.array("[]"))))
    assert "(__meta__): expected a JSON object at the top level, got an array" in msg
    msg = _state_error(write(**dict(content, __meta__=np.array([1.0, 2.0]))))
    assert "__meta__ must be a 0-d string" in msg
    msg = _state_error(write(**{k: v for k, v in content.items() if k != "__meta__"}))
    assert "no __meta__ header" in msg
    meta = json.loads(str(content["__meta__"][()]))
    del meta["state"]["sigma"]
    msg = _state_error(write(**dict(content, __meta__=np.array(json.dumps(meta)))))
    assert msg.startswith(f"{bad}: ") and "missing fields ['sigma']" in msg


@given(st.lists(st.sampled_from([0.0, -1.5, 2.5e-300, 1e300, float("nan"), float("inf"), -float("inf")]),
                min_size=0, max_size=12), st.booleans())
def test_to_json_arrays_fast_path_is_the_element_wise_conversion(values, as_matrix):
    """Whole arrays (finite or not) convert as their elements do, in both modes (oracle: per element here)."""
    arr = np.array(values, float)
    if as_matrix and arr.size % 2 == 0 and arr.size:
        arr = arr.reshape(2, -1)

    def plain(v):
        return [plain(x) for x in v] if isinstance(v, list) else (v if math.isfinite(v) else None)

    assert to_json(arr) == plain(arr.tolist())
    tags = {"nan": math.isnan, "inf": lambda v: v == math.inf, "-inf": lambda v: v == -math.inf}
    exact = to_json(arr, exact=True)
    assert exact["shape"] == list(arr.shape) and exact["dtype"] == arr.dtype.str
    for got, v in zip(exact["__ndarray__"], arr.ravel().tolist()):
        assert (got == v and type(got) is float) if math.isfinite(v) else tags[got](v)
    assert to_json(np.arange(len(values))) == list(range(len(values)))
    assert to_json(np.array(values) > 0) == [bool(v > 0) for v in values]
