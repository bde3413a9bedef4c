"""HistoryText (dspolicy.improve.checkpoint): the checkpoint's and history.csv's text, each history row encoded
once, is byte for byte the text of the plain writers (write_json of the whole document, write_history_csv),
after every appended row, with new columns, non-finite costs, and a history replaced by a resumed one."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dspolicy._io import write_json
from dspolicy.improve.checkpoint import HistoryText, write_history_csv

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
    text = HistoryText()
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

