"""Writing files, and the one JSON codec.

Every file dspolicy writes goes through :func:`atomic_write`: the bytes go to
a temporary file with a unique name in the destination's folder, are flushed
to disk, and the temporary file is renamed over the destination
(``os.replace``, atomic on POSIX).  A reader, or a process killed half way,
sees either the old file or the new one, never a mixture, and two processes
never share a temporary file.  :class:`WriteBehind` runs such writes in a
background thread, one batch at a time (a run's checkpoints: the next update
is computed while the last one's ``fsync`` waits for the disk).

:func:`to_json` turns Python and NumPy values into JSON-able ones, in one of
two modes:

``exact=False`` (results, configs, metrics: files that people read)
    arrays become nested lists, NumPy scalars Python numbers, tuples lists,
    and non-finite floats ``null``.
``exact=True`` (optimizer states: files that must restore bit for bit)
    arrays become ``{"__ndarray__": [flat values], "dtype": ..., "shape":
    [...]}`` with non-finite entries as the strings ``"inf"``, ``"-inf"``,
    ``"nan"``; a non-finite scalar becomes ``{"__float__": "inf"}``.  Finite
    floats are written by ``json`` with ``repr``, which round-trips exactly.
    :func:`from_json` inverts it.

:func:`read_json` is the one reader of JSON files (and :func:`parse_json` of
JSON text held elsewhere, such as the header inside an NPZ file).  Whatever
is wrong with the file, it raises a
:class:`~dspolicy.exceptions.FileFormatError` (a ``ValueError``) with a
one-line message that starts with the path: not UTF-8, not valid JSON (with
the line and column), nested more than :data:`MAX_JSON_DEPTH` levels, or a
top-level value of another type than the caller expects.  A file that
cannot be opened raises ``OSError``, which names the path too.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import re
import secrets
import threading

import numpy as np

from .exceptions import FileFormatError

__all__ = ["MAX_JSON_DEPTH", "atomic_write", "WriteBehind", "write_json", "read_json", "parse_json", "to_json",
           "from_json"]

_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}

#: The deepest nesting of arrays and objects that :func:`read_json` accepts.
#: Python's ``json`` parser recurses once per level, and the recursion limit
#: (1000 by default) is shared with the caller's own stack, so a deeper
#: document would fail with a ``RecursionError`` at a depth that depends on
#: where it is read from.  A fixed, documented limit well below it makes the
#: outcome the same everywhere; dspolicy's own files nest at most 5 levels.
MAX_JSON_DEPTH = 100

#: a complete JSON string (in valid JSON, every quote outside a string opens one)
_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)

_JSON_TYPE_NAMES = {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
                    int: "a number", float: "a number", type(None): "null"}
_EXPECTED = {dict: "a JSON object", list: "a JSON array"}


def atomic_write(path, data):
    """Write ``data`` (str or bytes) to ``path`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The destination; missing folders are created.  A symbolic link is
        written through (its target is replaced); a device or a pipe is
        written to directly.
    data : str or bytes
        Text is encoded as UTF-8.

    Returns
    -------
    str
        ``path``.
    """
    path = os.fspath(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    real = os.path.realpath(path)  # through a symbolic link: replace its target, not the link
    if os.path.exists(real) and not os.path.isfile(real):
        # a device or a pipe (/dev/null, /dev/stdout): nothing to rename over, write through
        with open(real, "wb") as fh:
            fh.write(data)
        return path
    folder, name = os.path.split(real)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        os.makedirs(folder, exist_ok=True)
        # os.open with 0o666 honours the umask, as a plain open() would
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        # name the destination, and the folder that failed (not the temporary file)
        culprit = os.fspath(path) if exc.filename in (None, tmp) else exc.filename
        raise OSError(exc.errno, f"cannot write {path}: {exc.strerror}", culprit) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, real)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


class WriteBehind:
    """:func:`atomic_write` in a background thread, one batch of files at a time, in order.

    ``submit([(path, data), ...])`` waits for the batch before it (and raises its error), then returns
    while a thread writes the new batch's files, in their order; :meth:`flush` waits for the last batch
    (and raises its error).  The caller's next step overlaps the write, most of which is waiting for the
    disk (``fsync``).  Each file is still written atomically; at most one batch (the last submitted) is
    not yet on disk, and it is once :meth:`flush` returns.

    Examples
    --------
    >>> import os, tempfile
    >>> folder = tempfile.mkdtemp()
    >>> w = WriteBehind()
    >>> w.submit([(os.path.join(folder, "a.txt"), "1")])
    >>> w.submit([(os.path.join(folder, "a.txt"), "2"), (os.path.join(folder, "b.txt"), "3")])
    >>> w.flush()
    >>> [open(os.path.join(folder, n)).read() for n in ("a.txt", "b.txt")]
    ['2', '3']
    """

    def __init__(self):
        self._thread, self._error = None, None

    def submit(self, files):
        """Write ``files`` (``[(path, str or bytes), ...]``) in the background, after the batch before them."""
        self.flush()
        # not a daemon: an interpreter that exits waits for the files in flight
        self._thread = threading.Thread(target=self._write, args=(list(files),), name="dspolicy-write-behind")
        self._thread.start()

    def _write(self, files):
        try:
            for path, data in files:
                atomic_write(path, data)
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread, by flush()
            self._error = exc

    def flush(self):
        """Wait until every submitted file is written; raise the error of a write that failed."""
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()
        error, self._error = self._error, None
        if error is not None:
            raise error


def _float(v, exact):
    v = float(v)
    if math.isfinite(v):
        return v
    if not exact:
        return None
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def to_json(value, *, exact=False):
    """A JSON-able copy of ``value`` (see the module docstring for the two modes).

    Parameters
    ----------
    value : dict, list, tuple, ndarray, number, str, bool or None
    exact : bool
        Lossless, tagged arrays and non-finite floats (``True``), or plain
        JSON for people (``False``).

    Returns
    -------
    object
        Built of dicts, lists, str, int, float, bool and None.

    Raises
    ------
    TypeError
        For a value of another type, an array of a non-numeric dtype, or
        (``exact=True``) a dict key that is not a string.
    """
    # the exact types first (a float, an int, a str: most of a checkpoint's leaves); the ABCs below are slow
    kind = type(value)
    if kind is float:
        v = _float(value, exact)
        return {"__float__": v} if isinstance(v, str) else v
    if kind is int or kind is str or kind is bool or value is None:
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise TypeError(f"cannot store arrays of dtype {value.dtype}")
        finite = value.dtype.kind != "f" or bool(np.isfinite(value).all())
        if not exact:  # tolist() gives Python ints, bools and floats: already what the element-wise path gives
            return value.tolist() if finite else to_json(value.tolist())
        flat = value.ravel().tolist()
        if not finite:
            flat = [_float(v, True) for v in flat]
        return {"__ndarray__": flat, "dtype": value.dtype.str, "shape": list(value.shape)}
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        v = _float(value, exact)
        return {"__float__": v} if isinstance(v, str) else v
    if isinstance(value, dict):
        if exact:
            bad = [k for k in value if not isinstance(k, str)]
            if bad:
                raise TypeError(f"cannot store a dict key of type {type(bad[0]).__name__}")
        return {k: to_json(v, exact=exact) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json(v, exact=exact) for v in value]
    raise TypeError(f"cannot store a value of type {type(value).__name__}")


def from_json(value):
    """Invert :func:`to_json` with ``exact=True``.

    Raises
    ------
    ValueError
        For a malformed array or float tag.
    """
    if isinstance(value, dict):
        if "__ndarray__" in value:
            try:
                dtype = np.dtype(value["dtype"])
                if dtype.kind not in "biuf":
                    raise ValueError(f"dtype {dtype}")
                flat = [(_NONFINITE[v] if isinstance(v, str) else v) for v in value["__ndarray__"]]
                return np.array(flat, dtype=dtype).reshape([int(s) for s in value["shape"]])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"bad array: {exc}") from exc
        if "__float__" in value:
            try:
                return _NONFINITE[value["__float__"]]
            except (KeyError, TypeError) as exc:
                raise ValueError(f"bad float: {value!r}") from exc
        return {k: from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    return value


def write_json(path, doc, *, indent=1, exact=False):
    """Write ``doc`` as JSON to ``path``, atomically (:func:`to_json` first).

    Returns
    -------
    str
        ``path``.
    """
    text = json.dumps(to_json(doc, exact=exact), indent=indent, allow_nan=False)
    return atomic_write(path, text + "\n")


def _json_depth_exceeds(text, limit):
    """Whether ``text`` nests arrays and objects more than ``limit`` levels (brackets in strings do not count).

    Cheap: a text with at most ``limit`` opening brackets in all cannot be
    deeper, and is not scanned.  For a text that is not valid JSON (an
    unterminated string) the answer is False: the parser reports the error.
    """
    if text.count("[") + text.count("{") <= limit:
        return False
    outside = _JSON_STRING.sub("", text)
    if '"' in outside:
        return False
    codes = np.frombuffer(outside.encode("utf-8", "surrogatepass"), dtype=np.uint8)
    step = np.zeros(codes.shape, dtype=np.int32)
    step[(codes == ord("[")) | (codes == ord("{"))] = 1
    step[(codes == ord("]")) | (codes == ord("}"))] = -1
    return bool(np.cumsum(step, dtype=np.int32).max(initial=0) > limit)


def _unique_keys(pairs):
    """An object's pairs as a dict; a key given twice is an error (``json`` would keep the last silently)."""
    doc = dict(pairs)
    if len(doc) != len(pairs):
        seen = set()
        key = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise ValueError(f"the key {key!r} appears twice in one object")
    return doc


def parse_json(data, where, *, expect=None):
    """Parse JSON text, with one-line errors that name ``where``.

    Parameters
    ----------
    data : str or bytes
        Bytes must be UTF-8 (a leading byte order mark is allowed).
    where : str or os.PathLike
        The file the text came from, for the messages.
    expect : {None, dict, list}
        The type the top-level value must have (``dict``: a JSON object).

    Returns
    -------
    object
        The parsed document (``NaN``, ``Infinity`` and ``-Infinity`` are read
        as floats, as Python's ``json`` does).

    Raises
    ------
    FileFormatError
        ``"{where}: not UTF-8 text (...)"``, ``"{where}: not valid JSON (line L,
        column C: ...)"``, ``"{where}: nested too deeply (more than N levels)"``
        or ``"{where}: expected a JSON object at the top level, got an array"``.
    """
    where = os.fspath(where)
    if expect is not None and expect not in _EXPECTED:
        raise TypeError(f"expect must be None, dict or list, got {expect!r}")
    if isinstance(data, (bytes, bytearray, memoryview)):
        try:
            text = bytes(data).decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            bad = exc.object[exc.start:exc.start + 1].hex()
            raise FileFormatError(where, f"not UTF-8 text (byte 0x{bad} at offset {exc.start})") from None
    else:
        text = data
    too_deep = f"nested too deeply (more than {MAX_JSON_DEPTH} levels of arrays and objects)"
    if _json_depth_exceeds(text, MAX_JSON_DEPTH):
        raise FileFormatError(where, too_deep)
    try:
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        reason = "empty file" if not text.strip() else f"line {exc.lineno}, column {exc.colno}: {exc.msg}"
        raise FileFormatError(where, f"not valid JSON ({reason})") from None
    except RecursionError:  # not expected below MAX_JSON_DEPTH; a deep invalid text may get here
        raise FileFormatError(where, too_deep) from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise FileFormatError(where, f"not valid JSON ({exc})") from None
    if expect is not None and not isinstance(doc, expect):
        got = _JSON_TYPE_NAMES.get(type(doc), type(doc).__name__)
        raise FileFormatError(where, f"expected {_EXPECTED[expect]} at the top level, got {got}")
    return doc


def read_json(path, *, expect=None):
    """Parse the JSON file at ``path``: the one reader of JSON files.

    Parameters
    ----------
    path : str or os.PathLike
    expect : {None, dict, list}
        The type the top-level value must have (``dict``: a JSON object).

    Returns
    -------
    object
        The parsed document.

    Raises
    ------
    FileFormatError
        (a ``ValueError``) naming the path: not UTF-8, not valid JSON (line
        and column), nested more than :data:`MAX_JSON_DEPTH` levels, or a
        top-level value that is not ``expect`` (see :func:`parse_json`).
    OSError
        If the file cannot be read (the message names the path).
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        data = fh.read()
    return parse_json(data, path, expect=expect)
