"""Optimizer states and state files (``dspolicy.optim.state``, ``get_state``/``set_state``, ``save``/``load``).

The state dataclasses and the fact that ``opt.state`` holds the whole state
once; ``get_state`` as a deep copy whose generator state reproduces the next
draws; exact resumption (bit-identical ``ask`` outputs and states) after
``tell``, between ``ask`` and ``tell`` and after a mean assignment, through
``set_state`` and through JSON and NPZ files; the file layout (docs/method.md,
sections 3.6 and 3.8); ``validate_common``/``normalize_common``; and corrupt,
truncated or inconsistent files, which raise ``OptimizerStateError`` (a
``ValueError``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from optim_helpers import ALL, generator_from, history_run, run, sphere

from dspolicy._io import from_json, to_json
from dspolicy.exceptions import DSPolicyError
from dspolicy.optim import (
    CMAES,
    FORMAT_VERSION,
    PIBB,
    XNES,
    CMAESState,
    Optimizer,
    OptimizerState,
    OptimizerStateError,
    PIBBState,
    XNESState,
    load_optimizer,
    load_state,
    save_state,
    state_from_dict,
    state_to_dict,
)
from dspolicy.optim import state as state_module
from dspolicy.optim.state import normalize_common, optimizer_class, validate_common

COMMON_FIELDS = ["seed", "popsize", "options", "mean", "sigma", "evals", "iterations", "xbest", "fbest",
                 "best_iteration", "fhist", "rng_state"]
OWN_FIELDS = {
    XNES: ["B", "pending_x", "pending_s"],
    CMAES: ["x0", "sigma0", "hist_x", "hist_f", "hist_asks", "pending_asks", "mean_set_at", "mean_set_values",
            "cma_version"],
    PIBB: ["covariance"],
}


def assert_states_equal(s, t):
    """Every field equal, bit for bit, arrays with their dtype and shape."""
    assert type(s) is type(t)
    for f in dataclasses.fields(s):
        a, b = getattr(s, f.name), getattr(t, f.name)
        if isinstance(a, np.ndarray):
            assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, f.name
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert type(a) is type(b) and a == b, (f.name, a, b)


def _started(cls, iterations=4, seed=123):
    opt = cls(np.ones(4), 0.8, seed=seed)
    history_run(opt, iterations)
    return opt


# --- the state dataclasses ------------------------------------------------------------------------

@pytest.mark.parametrize("cls", ALL)
def test_opt_state_is_an_instance_of_the_state_class(cls):
    opt = cls(np.ones(3), 0.5, seed=0)
    assert cls.state_class is {XNES: XNESState, CMAES: CMAESState, PIBB: PIBBState}[cls]
    assert type(opt.state) is cls.state_class and isinstance(opt.state, OptimizerState)
    assert [f.name for f in dataclasses.fields(opt.state)] == COMMON_FIELDS + OWN_FIELDS[cls]
    s = opt.get_state()
    assert type(s) is cls.state_class and s is not opt.state
    assert optimizer_class(s) is cls and state_module._REGISTRY[cls.__name__] is cls


def test_optimizer_class_of_an_unregistered_state_raises():
    s = XNES(np.ones(2), 0.5, seed=0).get_state()
    base = OptimizerState(**{f.name: getattr(s, f.name) for f in dataclasses.fields(OptimizerState)})
    with pytest.raises(OptimizerStateError, match="no optimizer has state class OptimizerState"):
        optimizer_class(base)
    with pytest.raises(OptimizerStateError, match="no optimizer"):
        state_to_dict(base)


@pytest.mark.parametrize("cls", [XNES, PIBB])
def test_the_state_is_held_once(cls):
    """The attributes read ``opt.state`` itself: no second copy to fall out of step."""
    opt = _started(cls)
    np.testing.assert_array_equal(opt.mean, opt.state.mean)
    assert opt.sigma == opt.state.sigma and opt.evals == opt.state.evals
    opt.state.mean[:] = 0.25
    np.testing.assert_array_equal(opt.mean, np.full(4, 0.25))
    opt.mean = np.full(4, -0.5)
    np.testing.assert_array_equal(opt.state.mean, np.full(4, -0.5))
    if cls is XNES:
        np.testing.assert_array_equal(opt.B, opt.state.B)
        np.testing.assert_allclose(opt.covariance, opt.state.sigma ** 2 * opt.state.B @ opt.state.B.T, rtol=1e-15)
    else:
        np.testing.assert_array_equal(opt.covariance, opt.state.covariance)
        assert opt.sigma == math.sqrt(np.linalg.eigvalsh(opt.state.covariance)[-1])


def test_cmaes_state_holds_the_told_history():
    opt = CMAES(np.ones(3), 0.5, seed=0)
    told_X, told_f = [], []
    for k in range(3):
        X = opt.ask()
        if k == 1:
            opt.ask()                                   # a second ask before this tell
        f = sphere(X)
        f[0] = np.nan
        opt.tell(X, f)
        told_X.append(X)
        told_f.append(np.where(np.isnan(f), np.inf, f))
    opt.mean = [0.1, 0.2, 0.3]
    opt.ask()
    s = opt.state
    np.testing.assert_array_equal(s.hist_x, np.array(told_X))
    np.testing.assert_array_equal(s.hist_f, np.array(told_f))       # NaN stored as +inf
    np.testing.assert_array_equal(s.hist_asks, [1, 2, 1])
    assert s.pending_asks == 1 and s.evals == 3 * opt.popsize
    np.testing.assert_array_equal(s.mean_set_at, [[3, 0]])
    np.testing.assert_array_equal(s.mean_set_values, [[0.1, 0.2, 0.3]])
    # pycma holds the distribution: the copy carries its mean and step size
    g = opt.get_state()
    np.testing.assert_array_equal(g.mean, opt.es.mean)
    assert g.sigma == opt.es.sigma


@pytest.mark.parametrize("cls", ALL)
def test_mutating_the_returned_state_does_not_change_the_optimizer(cls):
    a, twin = _started(cls), _started(cls)
    s = a.get_state()
    for f in dataclasses.fields(s):
        v = getattr(s, f.name)
        if isinstance(v, np.ndarray) and v.size:
            v[...] = 7
    s.options["max_evals"] = 1
    s.options.clear()
    s.rng_state["state"]["state"] = 0
    s.rng_state.clear()
    assert_states_equal(a.get_state(), twin.get_state())
    Xa, Xt = a.ask(), twin.ask()
    np.testing.assert_array_equal(Xa, Xt)
    a.tell(Xa, sphere(Xa))
    twin.tell(Xt, sphere(Xt))
    np.testing.assert_array_equal(a.mean, twin.mean)
    # and the other way round: the copy does not follow the optimizer
    s2 = a.get_state()
    mean2 = s2.mean.copy()
    history_run(a, 2)
    np.testing.assert_array_equal(s2.mean, mean2)


def test_rng_state_gives_the_next_draws():
    """The generator state in ``get_state`` is the one the next ``ask`` draws from."""
    opt = _started(XNES)
    s = opt.get_state()
    assert s.rng_state["bit_generator"] == "PCG64" and opt.state.rng_state == {}
    S = generator_from(s.rng_state).standard_normal((opt.popsize, 4))
    np.testing.assert_array_equal(opt.ask(), s.mean + s.sigma * (S @ s.B.T))
    # PI^BB: x = mu + A z with A A^T = Sigma, so (x - mu)^T Sigma^-1 (x - mu) = |z|^2
    opt = _started(PIBB)
    s = opt.get_state()
    Z = generator_from(s.rng_state).standard_normal((opt.popsize, 4))
    D = opt.ask() - s.mean
    np.testing.assert_allclose(np.einsum("ij,ij->i", D, np.linalg.solve(s.covariance, D.T).T),
                               np.sum(Z ** 2, axis=1), rtol=1e-9)


# --- exact resume -------------------------------------------------------------------------------------

MOMENTS = ["after_tell", "between_ask_and_tell", "after_mean_assignment", "mean_between_ask_and_tell"]


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("moment", MOMENTS)
def test_set_state_resumes_bit_identically(cls, moment):
    a = _started(cls)
    X = None
    if moment in ("between_ask_and_tell", "mean_between_ask_and_tell"):
        X = a.ask()
    if moment in ("after_mean_assignment", "mean_between_ask_and_tell"):
        a.mean = np.clip(a.mean, -0.2, 0.2) + 0.01
    s = a.get_state()
    b = cls(np.zeros(4), 2.0, seed=99, popsize=a.popsize + 3, max_evals=7)   # everything is replaced
    b.set_state(s)
    c = Optimizer.from_state(s)
    assert type(c) is cls
    for opt in (b, c):
        assert_states_equal(opt.get_state(), s)
    if X is not None:
        Xt = X.copy()
        Xt[0] = np.clip(Xt[0], -0.3, 0.3)                    # one repaired row, the others as asked
        for opt in (a, b, c):
            opt.tell(Xt, sphere(Xt))
    for k in range(4):
        Xa, Xb, Xc = (history_run(opt, 1, rng_seed=k)[0] for opt in (a, b, c))
        np.testing.assert_array_equal(Xa, Xb)
        np.testing.assert_array_equal(Xa, Xc)
    sa = a.get_state()
    assert_states_equal(b.get_state(), sa)
    assert_states_equal(c.get_state(), sa)


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("fmt", ["json", "npz"])
def test_resume_from_a_file_is_exact(cls, fmt, tmp_path):
    a = _started(cls, iterations=10)
    path = tmp_path / f"state.{fmt}"
    a.save(path)
    b, c = cls.load(path), load_optimizer(path)                # the class's loader and the generic one
    assert type(b) is cls and type(c) is cls
    assert_states_equal(b.get_state(), a.get_state())
    assert_states_equal(c.get_state(), a.get_state())
    for k in range(5):
        Xa, Xb, Xc = (history_run(opt, 1, rng_seed=k)[0] for opt in (a, b, c))
        np.testing.assert_array_equal(Xa, Xb)
        np.testing.assert_array_equal(Xa, Xc)
    assert_states_equal(b.get_state(), a.get_state())
    assert a.result.fbest == b.result.fbest


@pytest.mark.parametrize("cls", ALL)
def test_file_saved_between_ask_and_tell_and_rewinding_with_set_state(cls, tmp_path):
    a = cls(np.ones(3), 0.5, seed=7)
    history_run(a, 4)
    X = a.ask()
    state = a.get_state()
    a.save(tmp_path / "mid.json")
    b = cls.from_state(state)
    c = cls.load(tmp_path / "mid.json")
    Xt = np.clip(X, -0.5, 0.5)
    for opt in (a, b, c):
        opt.tell(Xt, sphere(Xt))
    Xa, Xb, Xc = a.ask(), b.ask(), c.ask()
    np.testing.assert_array_equal(Xa, Xb)
    np.testing.assert_array_equal(Xa, Xc)
    np.testing.assert_array_equal(a.mean, c.mean)
    # set_state on an object that has run on rewinds it
    b.tell(Xb, sphere(Xb))
    b.set_state(state)
    b.tell(Xt, sphere(Xt))
    np.testing.assert_array_equal(b.ask(), Xa)


@pytest.mark.parametrize("cls", ALL)
def test_stds_survive_save_and_resume(cls, tmp_path):
    stds = np.array([1.0, 1.0, 10.0, 0.1])

    def f(X):
        return np.sum((X * [1, 1, 0.1, 10]) ** 2, axis=1)

    a = cls(np.ones(4), 0.3, popsize=6, seed=3, stds=stds)
    run(a, f, iterations=3)
    a.save(tmp_path / "s.json")
    b = cls.load(tmp_path / "s.json")
    assert b.options["stds"] == [1.0, 1.0, 10.0, 0.1]
    for _ in range(3):
        Xa, Xb = a.ask(), b.ask()
        np.testing.assert_array_equal(Xa, Xb)
        a.tell(Xa, f(Xa))
        b.tell(Xb, f(Xb))
    np.testing.assert_array_equal(a.mean, b.mean)


@pytest.mark.parametrize("cls", ALL)
def test_stds_in_a_restored_state_must_fit_the_dimension(cls):
    s = cls(np.zeros(4), 0.5, seed=0, stds=[1.0, 1.0, 10.0, 0.1]).get_state()
    s.options["stds"] = [1.0, 2.0]
    with pytest.raises(OptimizerStateError, match="stds"):
        cls.from_state(s)


# --- the file format ------------------------------------------------------------------------------------

def test_json_file_layout_and_strictness(tmp_path):
    a = XNES(np.ones(2), 0.5, seed=0)
    X = a.ask()
    a.tell(X, np.full(len(X), np.inf))       # fbest stays inf, xbest None
    s = a.get_state()
    a.save(tmp_path / "s.json")
    text = (tmp_path / "s.json").read_text()
    d = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert d == state_to_dict(s)
    assert {k: d[k] for k in ("format", "format_version", "class")} == \
        {"format": "dspolicy-optimizer", "format_version": FORMAT_VERSION, "class": "XNES"}
    assert FORMAT_VERSION == 1
    assert list(d["state"]) == COMMON_FIELDS + OWN_FIELDS[XNES]
    # the values are dspolicy._io's exact codec, field by field
    assert d["state"] == {f.name: to_json(getattr(s, f.name), exact=True) for f in dataclasses.fields(s)}
    np.testing.assert_array_equal(from_json(d["state"]["B"]), s.B)
    assert d["state"]["B"] == {"__ndarray__": s.B.ravel().tolist(), "dtype": "<f8", "shape": [2, 2]}
    assert d["state"]["fbest"] == {"__float__": "inf"}
    assert d["state"]["xbest"] is None and d["state"]["pending_x"] is None
    assert d["state"]["evals"] == 6 and d["state"]["seed"] == 0
    assert XNES.load(tmp_path / "s.json").result.fbest == math.inf


def test_npz_file_layout(tmp_path):
    a = _started(CMAES)
    s = a.get_state()
    path = tmp_path / "s.npz"
    a.save(path)
    arrays = {f.name for f in dataclasses.fields(s) if isinstance(getattr(s, f.name), np.ndarray)}
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == arrays | {"__meta__"}
        for name in arrays:
            assert z[name].dtype == getattr(s, name).dtype
            np.testing.assert_array_equal(z[name], getattr(s, name))
        meta = json.loads(str(z["__meta__"][()]))
    assert meta["format"] == "dspolicy-optimizer" and meta["format_version"] == 1 and meta["class"] == "CMAES"
    assert meta["arrays"] == sorted(arrays)
    assert set(meta["state"]) == {f.name for f in dataclasses.fields(s)} - arrays
    assert meta["state"]["pending_asks"] == s.pending_asks and meta["state"]["sigma0"] == 0.8
    assert_states_equal(load_state(path), s)


@pytest.mark.parametrize("cls", ALL)
def test_state_dict_round_trip_is_exact(cls):
    s = _started(cls).get_state()
    t = state_from_dict(json.loads(json.dumps(state_to_dict(s), allow_nan=False)))
    assert_states_equal(t, s)


@settings(max_examples=30, deadline=None)
@given(values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=3, max_size=3),
       fbest=st.sampled_from([math.inf, -math.inf, 0.1 + 0.2, 5e-324]))
def test_floats_round_trip_bit_for_bit(values, fbest):
    opt = PIBB(np.zeros(3), 1.0, seed=0)
    opt.mean = values
    s = opt.get_state()
    s.fbest = fbest
    t = state_from_dict(json.loads(json.dumps(state_to_dict(s), allow_nan=False)))
    np.testing.assert_array_equal(t.mean.view(np.int64), np.array(values).view(np.int64))
    assert t.fbest == fbest and math.copysign(1, t.fbest) == math.copysign(1, fbest)


def test_save_format_option_and_atomic_write(tmp_path):
    a = _started(XNES)
    path = tmp_path / "s.json"
    a.save(path, format="npz")                   # the format option wins over the suffix
    assert path.read_bytes()[:4] == b"PK\x03\x04"
    assert_states_equal(XNES.load(path).get_state(), a.get_state())
    history_run(a, 1)
    a.save(path)                                 # replaces the file in place
    assert path.read_bytes()[:1] == b"{"
    assert_states_equal(XNES.load(path).get_state(), a.get_state())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]      # no temporary file left
    with pytest.raises(ValueError, match="format"):
        save_state(a.get_state(), tmp_path / "x.json", format="xml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


# --- validate_common / normalize_common ------------------------------------------------------------------

BAD_COMMON = [
    ("seed", -1, "seed"), ("seed", 1.5, "seed"), ("popsize", 1, "popsize"), ("evals", True, "evals"),
    ("iterations", -2, "iterations"), ("best_iteration", 10**6, "best_iteration exceeds"),
    ("options", [], "options"), ("rng_state", None, "rng_state"), ("mean", [1.0, 1.0], "mean"),
    ("mean", np.zeros(0), "mean"), ("mean", np.array([1, 2]), "mean"), ("mean", np.array([np.inf, 0.0]), "mean"),
    ("sigma", 0.0, "sigma"), ("sigma", math.nan, "sigma"), ("sigma", "1", "sigma"),
    ("xbest", np.zeros(3), "xbest"), ("fbest", math.nan, "fbest"), ("fhist", np.zeros((2, 2)), "fhist"),
]


@pytest.mark.parametrize("field, value, match", BAD_COMMON)
def test_validate_common_names_the_bad_field(field, value, match):
    s = _started(XNES).get_state()
    validate_common(s)                                # the good state passes
    setattr(s, field, value)
    with pytest.raises(OptimizerStateError, match=match):
        validate_common(s)
    with pytest.raises(OptimizerStateError, match=match):
        XNES.from_state(s)


def test_normalize_common_gives_exact_types():
    s = _started(XNES).get_state()
    s.seed, s.popsize, s.evals = np.int64(5), np.int32(7), np.uint8(28)
    s.iterations, s.best_iteration, s.fbest = np.int64(4), np.int16(2), np.float32(0.5)
    s.mean, s.fhist = s.mean.astype(np.float32), np.array([1, 2, 3])
    validate_common(s)
    normalize_common(s)
    assert [type(v) for v in (s.seed, s.popsize, s.evals, s.iterations, s.best_iteration, s.fbest)] == \
        [int, int, int, int, int, float]
    assert (s.seed, s.popsize, s.evals, s.iterations, s.best_iteration, s.fbest) == (5, 7, 28, 4, 2, 0.5)
    assert s.mean.dtype == np.float64 and s.fhist.dtype == np.float64
    np.testing.assert_array_equal(s.fhist, [1.0, 2.0, 3.0])


# --- corrupt and inconsistent files --------------------------------------------------------------------------

def test_the_error_is_a_value_error():
    assert issubclass(OptimizerStateError, DSPolicyError) and issubclass(OptimizerStateError, ValueError)


def _array(values, shape):
    return {"__ndarray__": values, "dtype": "<f8", "shape": shape}


JSON_EDITS = {
    "format_version": (lambda d: d.update(format_version=99), "format_version 99"),
    "format": (lambda d: d.update(format="other"), "not a dspolicy-optimizer"),
    "class": (lambda d: d.update({"class": "Nelder"}), "unknown optimizer class 'Nelder'"),
    "missing field": (lambda d: d["state"].pop("B"), r"missing fields \['B'\]"),
    "unknown field": (lambda d: d["state"].update(extra=1), r"unknown fields \['extra'\]"),
    "state not an object": (lambda d: d.update(state=[1]), "'state' must be an object"),
    "det B": (lambda d: d["state"].update(B=_array([2.0, 0, 0, 0, 1, 0, 0, 0, 1], [3, 3])), "det"),
    "B shape": (lambda d: d["state"].update(B=_array([1.0, 0, 0, 1], [2, 2])), "B must be"),
    "sigma": (lambda d: d["state"].update(sigma=-1.0), "sigma"),
    "mean": (lambda d: d["state"].update(mean=_array([1.0], [1])), "B must be"),
    "array tag": (lambda d: d["state"].update(mean=_array([1.0, 2.0], [3])), "bad array"),
    "float tag": (lambda d: d["state"].update(fbest={"__float__": "huge"}), "bad float"),
    "pending": (lambda d: d["state"].update(pending_x=_array([0.0] * 3, [1, 3])), "pending_x and pending_s"),
    "bit generator": (lambda d: d["state"]["rng_state"].update(bit_generator="Mersenne"), "bit generator"),
    "rng state": (lambda d: d["state"]["rng_state"].update(state="x"), "rng_state"),
    "option value": (lambda d: d["state"]["options"].update(max_evals=0), "invalid options"),
}


@pytest.mark.parametrize("edit", sorted(JSON_EDITS))
def test_edited_json_files_raise(edit, tmp_path):
    good = tmp_path / "a.json"
    XNES(np.ones(3), 0.5, seed=0).save(good)
    change, match = JSON_EDITS[edit]
    bad = json.loads(good.read_text())
    change(bad)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(OptimizerStateError, match=match):
        XNES.load(p)
    with pytest.raises(OptimizerStateError, match=match):
        load_optimizer(p)


def _with_fields(cls, path, **changes):
    s = _started(cls).get_state()
    d = state_to_dict(s)
    d["state"].update(changes)
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("cls, changes, match", [
    (PIBB, {"covariance": _array([1.0, 2, 0, 0, 2, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], [4, 4])}, "positive definite"),
    (PIBB, {"covariance": _array([1.0, 0.5, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], [4, 4])}, "symmetric"),
    (PIBB, {"covariance": _array([1.0] * 9, [3, 3])}, "covariance must be"),
    (CMAES, {"hist_f": _array([0.0] * 7, [1, 7])}, "hist_f must have shape"),
    (CMAES, {"evals": 3}, "evals=3 but the history holds"),
    (CMAES, {"mean_set_at": {"__ndarray__": [99, 0], "dtype": "<i8", "shape": [1, 2]},
             "mean_set_values": _array([0.0] * 4, [1, 4])}, "outside the history"),
    (CMAES, {"sigma0": 0.0}, "sigma0"),
])
def test_inconsistent_algorithm_fields_raise(cls, changes, match, tmp_path):
    p = _with_fields(cls, tmp_path / "s.json", **changes)
    with pytest.raises(OptimizerStateError, match=match):
        cls.load(p)


def test_garbage_and_truncated_files_raise(tmp_path):
    a = _started(XNES, iterations=3)
    good_npz = tmp_path / "a.npz"
    a.save(good_npz)
    cases = {
        "garbage.json": b"\x00\x01 not a state",
        "text.json": b"[1, 2, 3]",
        "latin1.json": "{\"format\": \"\xe9\"}".encode("latin-1"),
        "truncated.npz": good_npz.read_bytes()[:200],
    }
    for name, raw in cases.items():
        p = tmp_path / name
        p.write_bytes(raw)
        with pytest.raises(OptimizerStateError):
            load_optimizer(p)


def _npz_bytes(**arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_edited_npz_files_raise(tmp_path):
    a = _started(XNES, iterations=3)
    good = tmp_path / "a.npz"
    a.save(good)
    with np.load(good) as z:
        content = {k: z[k] for k in z.files}
    meta = json.loads(str(content["__meta__"][()]))

    def write(**arrays):
        p = tmp_path / "bad.npz"
        p.write_bytes(_npz_bytes(**arrays))
        return p

    # an array that the header does not list
    with pytest.raises(OptimizerStateError, match="array list"):
        XNES.load(write(**content, extra=np.zeros(2)))
    # an object array: loading never unpickles
    obj = dict(content, B=np.array([{"a": 1}], dtype=object))
    with pytest.raises(OptimizerStateError, match="corrupt"):
        XNES.load(write(**obj))
    # a field stored both as an array and in the header
    twice = dict(meta, state=dict(meta["state"], B=None))
    with pytest.raises(OptimizerStateError, match="stored twice"):
        XNES.load(write(**dict(content, __meta__=np.array(json.dumps(twice)))))
    # another format version, and a header that is not JSON
    v2 = dict(meta, format_version=2)
    with pytest.raises(OptimizerStateError, match="format_version 2"):
        XNES.load(write(**dict(content, __meta__=np.array(json.dumps(v2)))))
    with pytest.raises(OptimizerStateError, match="corrupt"):
        XNES.load(write(**dict(content, __meta__=np.array("{not json"))))
    # not a zip archive although it starts like one
    p = tmp_path / "zipstart.npz"
    p.write_bytes(b"PK\x03\x04" + b"\x00" * 50)
    with pytest.raises(OptimizerStateError, match="corrupt"):
        load_optimizer(p)
    assert zipfile.is_zipfile(good)


def test_a_state_of_another_class_is_refused(tmp_path):
    p = tmp_path / "pibb.json"
    PIBB(np.ones(3), 0.5, seed=0).save(p)
    with pytest.raises(OptimizerStateError, match="holds a PIBBState, not a XNESState"):
        XNES.load(p)
    assert type(Optimizer.load(p)) is PIBB
    with pytest.raises(OptimizerStateError, match="needs a XNESState, got PIBBState"):
        XNES(np.ones(3), 0.5).set_state(PIBB(np.ones(3), 0.5).get_state())
    with pytest.raises(OptimizerStateError, match="needs a PIBBState, got dict"):
        PIBB.from_state({"mean": np.ones(3)})


def test_a_refused_state_leaves_the_optimizer_unchanged():
    a, twin = _started(XNES), _started(XNES)
    bad = a.get_state()
    bad.B = 2.0 * bad.B                                    # det B != 1
    with pytest.raises(OptimizerStateError, match="det"):
        a.set_state(bad)
    assert_states_equal(a.get_state(), twin.get_state())
    np.testing.assert_array_equal(a.ask(), twin.ask())
