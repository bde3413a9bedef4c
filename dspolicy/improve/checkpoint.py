"""The checkpoint of an improvement run: its format, its reader and the history table.

``checkpoint.json`` is one JSON object, written atomically after every update
(docs/method.md, section 3.8):

=====================  ========================================================
``version``            :data:`CHECKPOINT_VERSION`
``config_hash``        the run's identity (the resolved config's hash)
``policy_hash``        the initial policy (the fitted model's hash)
``settings``           the resolved ``[optimizer]`` table
``optimizer_state``    the optimizer's dynamic state (:mod:`dspolicy.optim.state`)
``history``            the rows of ``history.csv`` (lossless: inf stays inf)
``n_rollouts``,        counts, the first success's rollouts, the run's time,
``n_unstable``,        and the means kept for the figures
``first_success``,
``seconds``,
``snapshots``
``restart_finals``     the final means of the restarts so far
``best_mean``          the best mean so far, ``{theta, success, cost, update}``,
                       or null
``stopped``            why the run stopped before its budget (the optimizer's
                       stop criteria, a stall without restarts left), or null;
                       the update's stop or restart is decided before its
                       checkpoint is written (version 5)
=====================  ========================================================

Version 4 (no ``stopped``; the checkpoint was written before the update's
stop or restart was decided) still loads: the resumed run decides it first.

:func:`read_checkpoint` checks everything that does not need the fitted
model, so that a resume is refused before the fit, with the file and the
field named.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re

import numpy as np

from .._io import atomic_write, from_json, read_json, to_json
from ..exceptions import DSPolicyError
from ..optim import Optimizer, state_from_dict

__all__ = ["CHECKPOINT_VERSION", "READABLE_VERSIONS", "CheckpointError", "read_checkpoint", "check_sizes", "write_history_csv",
           "CheckpointText"]

#: 2: the checkpoint records the config hash and the model hash (exact resume of the same task only);
#: 3: and the final means of the restarts so far; 4: and the best mean so far; 5: and the run's stop, with
#: the update's stop or restart decided before its checkpoint
CHECKPOINT_VERSION = 5
#: the versions read_checkpoint reads
READABLE_VERSIONS = (4, 5)


class CheckpointError(DSPolicyError):
    """A checkpoint that cannot be resumed: corrupt, of another version, or of another task."""


def _count(doc, name, types=int):
    """The non-negative number ``doc[name]`` of a checkpoint (KeyError if missing, ValueError if bad)."""
    v = doc[name]
    if isinstance(v, bool) or not isinstance(v, types) or not 0 <= v < float("inf"):
        raise ValueError(f"{name}: expected a non-negative {'integer' if types is int else 'number'}, got {v!r}")
    return v


def read_checkpoint(path, identity):
    """Read and check a run's ``checkpoint.json`` against the run's ``identity`` (its config hash).

    Everything but the initial policy, which needs the fitted model, is
    checked here, so that a resume is refused before the fit: the file,
    its version, the config hash and every field.

    Returns
    -------
    dict
        ``optimizer`` (an Optimizer), ``history`` (list of rows), ``counts``
        ``(n_rollouts, n_unstable, seconds)``, ``first_success``,
        ``snapshots`` (dict or None), ``policy_hash``, ``restart_finals``,
        ``best_mean``, ``updates`` (the run's ``optimizer.updates``), ``stopped``
        (None or the reason) and ``decided`` (False for version 4: the last
        update's stop or restart is still to be decided).

    Raises
    ------
    CheckpointError
    """
    try:
        doc = read_json(path)
    except OSError as exc:  # a folder, or unreadable
        raise CheckpointError(f"{path}: cannot read the checkpoint: {exc.strerror or exc}") from None
    if not isinstance(doc, dict):
        raise CheckpointError(f"{path}: not a checkpoint (expected a JSON object)")
    version = doc.get("version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise CheckpointError(f"{path}: checkpoint version {version!r}, this dspolicy reads versions "
                              f"{', '.join(map(str, READABLE_VERSIONS))}; start a new run with another --out")
    missing = [k for k in ("config_hash", "policy_hash") if k not in doc]
    if missing:
        raise CheckpointError(f"{path}: missing field {missing[0]!r}; the file is damaged")
    if doc["config_hash"] != identity:
        raise CheckpointError(f"{path}: made with another task config (hash {str(doc['config_hash'])[:12]}, "
                              f"this one {identity[:12]}); --resume needs the same config, or use another --out")
    try:
        optimizer = Optimizer.from_state(state_from_dict(doc["optimizer_state"]))
        history = from_json(doc["history"])
        counts = (_count(doc, "n_rollouts"), _count(doc, "n_unstable"), _count(doc, "seconds", (int, float)))
        first, snapshots = doc["first_success"], doc.get("snapshots")
        finals = doc["restart_finals"]
        if not isinstance(finals, list) or not all(isinstance(c, list) for c in finals):
            raise ValueError(f"restart_finals: expected a list of parameter lists, got {str(finals)[:40]}")
        restarts = len(finals)
        best = from_json(doc["best_mean"])
        if best is not None:
            _check_best_mean(best)
        if first is not None:
            _count(doc, "first_success")
        stopped = doc["stopped"] if version >= 5 else None
        if stopped is not None and not isinstance(stopped, str):
            raise ValueError(f"stopped: expected null or a reason, got {str(stopped)[:40]}")
        if snapshots is not None and (not isinstance(snapshots, dict)
                                      or not all(isinstance(v, list) for v in snapshots.values())):
            raise ValueError(f"snapshots: expected an object of parameter lists, got {str(snapshots)[:40]}")
        if not isinstance(history, list) or not all(isinstance(r, dict) and "cost_best" in r for r in history):
            raise ValueError("history: expected a list of rows with a cost_best")
    except KeyError as exc:
        raise CheckpointError(f"{path}: missing field {exc.args[0]!r}; the file is damaged") from None
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: a field has a bad value ({exc}); the file is damaged") from None
    current = sum(1 for r in history if r.get("restart", 0) == restarts)  # the updates of this restart
    if current != optimizer.iterations:
        raise CheckpointError(f"{path}: history and optimizer state disagree ({current} vs "
                              f"{optimizer.iterations} updates); the file is damaged")
    updates = doc["settings"].get("updates") if isinstance(doc.get("settings"), dict) else None
    if isinstance(updates, bool) or not isinstance(updates, int) or updates < 1:
        raise CheckpointError(f"{path}: settings.updates: expected a positive integer, got {updates!r}; the file "
                              f"is damaged")
    return {"optimizer": optimizer, "history": history, "counts": counts, "first_success": first, "updates": updates,
            "snapshots": snapshots, "policy_hash": doc["policy_hash"], "restart_finals": finals,
            "best_mean": best, "stopped": stopped, "decided": version >= 5}


def _check_best_mean(best):
    """Raise ValueError unless ``best`` is a checkpoint's ``best_mean`` object."""
    if not isinstance(best, dict) or set(best) != {"theta", "success", "cost", "update"}:
        raise ValueError(f"best_mean: expected an object with theta, success, cost and update, got "
                         f"{str(best)[:40]}")
    theta = best["theta"]
    if not isinstance(theta, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                              for v in theta):
        raise ValueError("best_mean.theta: expected a list of numbers")
    if not isinstance(best["success"], bool):
        raise ValueError(f"best_mean.success: expected true or false, got {best['success']!r}")
    if isinstance(best["cost"], bool) or not isinstance(best["cost"], (int, float)):
        raise ValueError(f"best_mean.cost: expected a number, got {best['cost']!r}")
    if isinstance(best["update"], bool) or not isinstance(best["update"], int) or best["update"] < 1:
        raise ValueError(f"best_mean.update: expected an update number >= 1, got {best['update']!r}")


def check_sizes(path, ck, n_params):
    """Raise CheckpointError unless every parameter vector of ``ck`` (:func:`read_checkpoint`'s
    dict) has the policy's ``n_params`` entries: the optimizer, the restarts' final means, the best mean."""
    if ck["optimizer"].dimension != n_params:
        raise CheckpointError(f"{path}: the optimizer has {ck['optimizer'].dimension} parameters, the policy "
                              f"{n_params}; the file is damaged")
    if any(len(c) != n_params for c in ck["restart_finals"]):
        raise CheckpointError(f"{path}: a restart's final policy has the wrong size; the file is damaged")
    best = ck["best_mean"]
    if best is not None and len(best["theta"]) != n_params:
        raise CheckpointError(f"{path}: best_mean.theta has {len(best['theta'])} parameters, the policy "
                              f"{n_params}; the file is damaged")


def _columns(history, keys=None):
    """The CSV columns of ``history``: the first row's keys, then each key first seen in a later row (after
    ``keys``, the columns of the rows before ``history``, when given)."""
    keys = list(history[0]) if keys is None else list(keys)
    for row in history:
        keys += [k for k in row if k not in keys]
    return keys


def write_history_csv(path, history):
    """Write ``history`` (rows of dicts; a key first seen in a later row becomes a later column) to ``path``."""
    if not history:
        return
    keys = _columns(history)
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for row in history:
        w.writerow(row)
    atomic_write(path, buf.getvalue())


class CheckpointText:
    """The text of ``checkpoint.json`` and ``history.csv`` after every update, what only grows encoded once.

    A run's history only grows (rows are appended, never changed), and so do some fields of an optimizer's
    state (CMA-ES keeps every population and its costs, to replay them on resume: :mod:`dspolicy.optim.cmaes`).
    Re-encoding all of it after every update, as :func:`write_history_csv` and :func:`~dspolicy._io.write_json`
    do, made the checkpoints the larger part of a job's time, quadratic in the updates.  Here each history row
    is encoded once, and each array of the document once per row along its first axis: an array whose leading
    rows are those of the array last seen at the same place (same dtype and row shape, the same bytes) reuses
    their text, and only its new rows are encoded.  The text is the plain writers', byte for byte (a test
    checks it).  A history that is not the one seen last (a resumed run's), or that shrank, and an array that
    changed, are encoded afresh.
    """

    _SENTINEL = "\x00history\x00"
    #: the placeholders of the history and of the arrays, in the text of the rest of the document
    _MARKS = re.compile(r'("\\u0000(?:history|array[0-9]+)\\u0000")')

    def __init__(self):
        self._of, self._json, self._csv, self._keys, self._header = None, [], [], None, ""
        #: the place of an array in the document (its keys) -> ((dtype, row shape), bytes of its rows, the texts
        #: of its rows in chunks, its number of rows)
        self._arrays = {}

    def _sync(self, history):
        if self._of is not history or len(history) < len(self._json):
            self._of, self._json, self._csv, self._keys = history, [], [], None

    def _array_text(self, place, a):
        """The text of ``json.dumps(to_json(a, exact=True))`` for an array of ``ndim >= 1``, its known rows reused.

        Rows along the first axis (a 1-d array's values); the rows not seen before are encoded in one chunk, so
        that an array that grows by a row per update costs a row, and one that changes costs one encoding.
        """
        rows = a.reshape(a.shape[0], math.prod(a.shape[1:]))
        head = (a.dtype.str, a.shape[1:])
        known = self._arrays.get(place)
        chunks, n = [], 0  # the texts of the first n rows
        if known is not None and known[0] == head and known[3] <= len(rows) and rows[:known[3]].tobytes() == known[1]:
            chunks, n = list(known[2]), known[3]
        if n < len(rows):  # a row's values are what they are in the whole array's (to_json's rule is per value)
            chunks.append(json.dumps(to_json(rows[n:].ravel(), exact=True)["__ndarray__"], allow_nan=False)[1:-1])
        self._arrays[place] = (head, rows.tobytes(), chunks, len(rows))
        return ('{"__ndarray__": [' + ", ".join(t for t in chunks if t) + '], "dtype": ' + json.dumps(a.dtype.str)
                + ', "shape": ' + json.dumps(list(a.shape)) + "}")

    def checkpoint(self, doc, history):
        """The text of :func:`~dspolicy._io.write_json` ``(doc with "history": history, indent=None, exact)``.

        ``doc``'s arrays (in its dicts, at any depth) may be given as they are (``state_to_dict(raw=True)``).
        """
        self._sync(history)
        for row in history[len(self._json):]:
            self._json.append(json.dumps(to_json(row, exact=True), allow_nan=False))
        texts = {json.dumps(self._SENTINEL): "[" + ", ".join(self._json) + "]"}

        def swap(d, place):
            out = {}
            for k, v in d.items():
                if isinstance(v, dict):
                    out[k] = swap(v, place + (k,))
                elif type(v) is np.ndarray and v.ndim >= 1 and v.dtype.kind in "biuf" and v.dtype.itemsize <= 8:
                    # (not a subclass, a matrix's rows are not its values; not a long double, whose values
                    # to_json keeps as they are unless the whole array has a non-finite one)
                    mark = f"\x00array{len(texts)}\x00"
                    texts[json.dumps(mark)] = self._array_text(place + (k,), v)
                    out[k] = mark
                else:
                    out[k] = v
            return out

        parts = self._MARKS.split(json.dumps(to_json(swap({**doc, "history": self._SENTINEL}, ()), exact=True),
                                             allow_nan=False))
        if sorted(parts[1::2]) != sorted(texts):  # a string of the document reads as a placeholder: the plain text
            return json.dumps(to_json({**doc, "history": history}, exact=True), allow_nan=False) + "\n"
        parts[1::2] = [texts[m] for m in parts[1::2]]
        return "".join(parts) + "\n"

    def csv(self, history):
        """The text :func:`write_history_csv` writes for ``history`` (empty for no rows)."""
        self._sync(history)
        if not history:
            return ""
        keys = _columns(history[len(self._csv):], self._keys) if self._keys else _columns(history)
        if keys != self._keys:  # a new column: every row again
            self._keys, self._csv = keys, []
            buf = io.StringIO(newline="")
            csv.DictWriter(buf, fieldnames=keys).writeheader()
            self._header = buf.getvalue()
        for row in history[len(self._csv):]:
            buf = io.StringIO(newline="")
            csv.DictWriter(buf, fieldnames=keys).writerow(row)
            self._csv.append(buf.getvalue())
        return self._header + "".join(self._csv)
