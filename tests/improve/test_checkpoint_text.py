"""CheckpointText (dspolicy.improve.checkpoint): the checkpoint's and history.csv's text, each history row and each
array row encoded once, is byte for byte the text of the plain writers (write_json of the whole document,
write_history_csv), after every appended row, with new columns, non-finite costs, a history replaced by a resumed
one, and arrays that grow, change, shrink or change their dtype."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy._io import write_json
from dspolicy.improve.checkpoint import CheckpointText, write_history_csv

_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
                    st.none(), st.text(max_size=6))
_rows = st.lists(st.dictionaries(st.sampled_from(["update", "cost_mean", "cost_best", "restart", "success", "via",
                                                  "a,b", 'q"']), _values, min_size=1), min_size=1, max_size=12)


def _plain(tmp, doc, history):
    write_json(tmp / "c.json", {**doc, "history": history}, indent=None, exact=True)
    write_history_csv(tmp / "h.csv", history)
    return (tmp / "c.json").read_text(), (tmp / "h.csv").read_text()


@settings(max_examples=60, deadline=None)
@given(rows=_rows)
def test_the_text_of_each_update_is_the_plain_writers_text(tmp_path_factory, rows):
    tmp = tmp_path_factory.mktemp("ck")
    doc = {"version": 5, "config_hash": "abc", "history": None, "best_mean": {"theta": np.array([1.0, math.inf])},
           "n_rollouts": 3}
    text = CheckpointText()
    history = []
    for row in rows:
        history.append(row)
        ck, csv_text = _plain(tmp, doc, history)
        assert text.checkpoint(doc, history) == ck
        with open(tmp / "h.csv", newline="") as fh:
            assert text.csv(history) == fh.read()
    # a resumed run holds another list: encoded afresh, still the same text
    again = [dict(r) for r in history[:-1]] or [{"update": 1}]
    ck, _ = _plain(tmp, doc, again)
    assert text.checkpoint(doc, again) == ck
    with open(tmp / "h.csv", newline="") as fh:
        assert text.csv(again) == fh.read()
    assert csv_text  # the plain writer wrote the rows



_floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-310, 1e308])
#: one step of an array's life in a checkpoint: a row appended (the common case), a value changed in place
#: (0.0 to -0.0 too: equal as numbers, not as text), the last row dropped, or the dtype changed
_steps = st.lists(st.one_of(st.tuples(st.just("append"), st.lists(_floats, min_size=3, max_size=3)),
                            st.tuples(st.just("change"), st.integers(0, 10**6), _floats),
                            st.tuples(st.just("drop"), st.none()), st.tuples(st.just("int"), st.none())),
                  min_size=1, max_size=15)


@settings(max_examples=80, deadline=None)
@given(steps=_steps)
def test_growing_arrays_are_written_as_the_plain_writer_writes_them(tmp_path_factory, steps):
    tmp = tmp_path_factory.mktemp("arr")
    text = CheckpointText()
    hist_x, asks = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    history = [{"update": 1, "cost_best": 1.0}]
    for op, a, *b in steps:
        if op == "append":
            hist_x, asks = np.vstack([hist_x, np.array(a)[None]]), np.append(asks, np.int64(len(asks)))
        elif op == "change" and hist_x.size:
            hist_x = hist_x.copy()
            hist_x.flat[a % hist_x.size] = b[0] if hist_x.dtype.kind == "f" else 3
        elif op == "drop":
            hist_x, asks = hist_x[:-1], asks[:-1]
        elif op == "int":
            hist_x = np.clip(np.nan_to_num(hist_x), -1e6, 1e6).astype(np.int32)
        doc = {"version": 5, "history": None, "optimizer_state": {"format": "x", "state": {
            "hist_x": hist_x, "hist_asks": asks, "pending": np.int64(2), "sigma": np.float64(0.5),
            "nested": {"empty": np.zeros((0, 2, 0)), "one": np.array([math.inf])}}}}
        write_json(tmp / "c.json", {**doc, "history": history}, indent=None, exact=True)
        assert text.checkpoint(doc, history) == (tmp / "c.json").read_text()


def test_a_cmaes_checkpoint_encodes_each_population_once(monkeypatch):
    """The oracle of the speed: CMA-ES's replayed populations (its state grows by one every update) are encoded
    once each, not once per update; counted by the rows that reach ``to_json``."""
    from dspolicy.improve import checkpoint
    from dspolicy.optim import make_optimizer, state_to_dict

    opt = make_optimizer("cmaes", np.zeros(4), 0.3, seed=1, popsize=6)
    encoded = []
    real = checkpoint.to_json
    monkeypatch.setattr(checkpoint, "to_json", lambda v, **kw: encoded.append(np.shape(v)) or real(v, **kw))
    text, history = CheckpointText(), []
    for update in range(1, 21):
        X = opt.ask()
        opt.tell(X, np.sum(X**2, axis=1))
        history.append({"update": update, "cost_best": 0.0})
        doc = {"version": 5, "history": None, "optimizer_state": state_to_dict(opt.get_state(), raw=True)}
        assert text.checkpoint(doc, history) == json.dumps(real({**doc, "history": history}, exact=True)) + "\n"
    n, m = opt.get_state().hist_x.shape[1:]
    assert opt.get_state().hist_x.shape[0] == 20
    # each population of hist_x (a row of n x m values) once: 20 encodings, not 1 + 2 + ... + 20 = 210
    assert sum(1 for shape in encoded if shape == (n * m,)) == 20


@pytest.mark.filterwarnings("ignore:the matrix subclass:PendingDeprecationWarning")
def test_a_document_that_holds_a_placeholders_text_is_written_as_the_plain_writer_writes_it(tmp_path):
    """A string (or key) of the document that reads as one of the placeholders, of an array or of the history,
    and arrays that are not encoded row by row (a matrix, long doubles) give the plain text, not an error."""
    text = CheckpointText()
    history = [{"update": 1, "cost_best": math.inf}]
    grown = np.array([[math.inf, 1.0]], dtype=np.longdouble)
    for doc in ({"version": 5, "history": None, "note": "\x00array1\x00", "x": np.array([1.0, 2.0])},
                {"version": 5, "history": None, "s": {"\x00history\x00": 1, "x": np.zeros((2, 0))}},
                {"version": 5, "history": None, "s": {"x": np.ones(3), "y": 'a"\x00array9\x00'}},
                {"version": 5, "history": None, "m": np.matrix([[1.0, 2.0]]), "g": grown},
                {"version": 5, "history": None, "m": np.matrix([[1.0, 2.0], [3.0, 4.0]]),
                 "g": np.vstack([grown, [[2.0, 3.0]]])}):
        write_json(tmp_path / "c.json", {**doc, "history": history}, indent=None, exact=True)
        assert text.checkpoint(doc, history) == (tmp_path / "c.json").read_text()
