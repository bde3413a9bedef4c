"""The optimizers' state, their results, and their files.

Every optimizer holds its whole state once, in one dataclass (a subclass of
:class:`OptimizerState`, as in evosax); ``get_state`` returns a copy and
``set_state`` restores it exactly.  This module knows the state classes
through a registry that :class:`dspolicy.optim.base.Optimizer` fills.

File format (``format_version`` 1).  JSON::

    {"format": "dspolicy-optimizer", "format_version": 1, "class": "XNES",
     "state": {field: value, ...}}

where values are encoded by :func:`dspolicy._io.to_json` with ``exact=True``
(arrays as ``{"__ndarray__": [flat values], "dtype": ..., "shape": ...}``,
non-finite floats as ``"inf"``, ``"-inf"``, ``"nan"``; finite floats
round-trip exactly).  NPZ (chosen by a ``.npz`` suffix): one array per
top-level array field, keyed by the field name, plus ``__meta__``, a 0-d
string array holding the JSON of the header and of every other field.
Loading never unpickles (``allow_pickle=False``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import numbers
import os
from dataclasses import dataclass

import numpy as np

from .._io import atomic_write, from_json, parse_json, to_json
from ..exceptions import DSPolicyError, FileFormatError

__all__ = ["FORMAT", "FORMAT_VERSION", "OptimizerState", "OptimizerStateError", "OptimResult", "register",
           "optimizer_class", "validate_common", "normalize_common", "state_to_dict", "state_from_dict", "save_state", "load_state"]

FORMAT = "dspolicy-optimizer"
FORMAT_VERSION = 1

#: optimizer class name -> optimizer class (filled by :func:`register`)
_REGISTRY: dict[str, type] = {}


class OptimizerStateError(DSPolicyError):
    """An optimizer state or state file that is corrupt, inconsistent, or of an unknown version."""


@dataclass(frozen=True)
class OptimResult:
    """Summary of a run so far.

    Attributes
    ----------
    xbest : ndarray of shape (m,) or None
        The best solution told so far (``None`` until a cost below ``+inf``
        has been told).
    fbest : float
        Its cost (``inf`` if none).
    xmean : ndarray of shape (m,)
        The current mean of the search distribution.
    evals : int
        Number of costs told.
    iterations : int
        Number of calls to ``tell``.
    sigma : float
        The current global step size (see each optimizer for its meaning).
    """

    xbest: np.ndarray | None
    fbest: float
    xmean: np.ndarray
    evals: int
    iterations: int
    sigma: float


@dataclass(kw_only=True)
class OptimizerState:
    """Fields of the state that every optimizer has.

    Attributes
    ----------
    seed : int
        The seed the random generator was created from.
    popsize : int
        Population size ``l``.
    options : dict
        All options (common and algorithm-specific), JSON-able.
    mean : ndarray of shape (m,)
        Mean of the search distribution.
    sigma : float
        Global step size.
    evals, iterations : int
        Counters of told costs and of ``tell`` calls.
    xbest : ndarray of shape (m,) or None
        Best solution so far.
    fbest : float
        Its cost.
    best_iteration : int
        The iteration (1-based) at which ``fbest`` last improved (0: never).
    fhist : ndarray of shape (k,)
        The best cost of each of the last ``k`` iterations (for ``tolfun``).
    rng_state : dict
        ``np.random.Generator.bit_generator.state``.
    """

    seed: int
    popsize: int
    options: dict
    mean: np.ndarray
    sigma: float
    evals: int
    iterations: int
    xbest: np.ndarray | None
    fbest: float
    best_iteration: int
    fhist: np.ndarray
    rng_state: dict


def register(cls):
    """Make the optimizer class ``cls`` (with its ``state_class``) known to the files."""
    _REGISTRY[cls.__name__] = cls
    return cls


def optimizer_class(state):
    """The registered optimizer class whose state class is ``type(state)``."""
    cls = next((c for c in _REGISTRY.values() if type(state) is c.state_class), None)
    if cls is None:
        raise OptimizerStateError(f"no optimizer has state class {type(state).__name__}")
    return cls


def validate_common(state):
    """Check the fields of :class:`OptimizerState`; OptimizerStateError naming the first bad one."""

    def bad(msg):
        raise OptimizerStateError(f"invalid optimizer state: {msg}")

    for name in ("seed", "popsize", "evals", "iterations", "best_iteration"):
        v = getattr(state, name)
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 0:
            bad(f"{name} must be a non-negative integer, got {v!r}")
    if state.popsize < 2:
        bad("popsize must be >= 2")
    if not isinstance(state.options, dict):
        bad("options must be a dict")
    if not isinstance(state.rng_state, dict):
        bad("rng_state must be a dict")
    mean = state.mean
    if not isinstance(mean, np.ndarray) or mean.ndim != 1 or mean.size < 1 or mean.dtype.kind != "f":
        bad("mean must be a non-empty 1-d float array")
    if not np.all(np.isfinite(mean)):
        bad("mean must be finite")
    if not isinstance(state.sigma, numbers.Real) or not (np.isfinite(state.sigma) and state.sigma > 0):
        bad(f"sigma must be positive and finite, got {state.sigma!r}")
    if state.xbest is not None and (not isinstance(state.xbest, np.ndarray) or state.xbest.shape != mean.shape):
        bad("xbest must be None or an array shaped like mean")
    if not isinstance(state.fbest, numbers.Real) or math.isnan(state.fbest):
        bad("fbest must be a float")
    if not isinstance(state.fhist, np.ndarray) or state.fhist.ndim != 1:
        bad("fhist must be a 1-d array")
    if state.best_iteration > state.iterations:
        bad("best_iteration exceeds iterations")


def normalize_common(state):
    """Give the validated common fields their exact types (in place): ints, floats, float arrays."""
    state.seed, state.popsize = int(state.seed), int(state.popsize)
    state.evals, state.iterations = int(state.evals), int(state.iterations)
    state.best_iteration, state.fbest = int(state.best_iteration), float(state.fbest)
    state.fhist = np.asarray(state.fhist, dtype=float)
    state.mean = state.mean.astype(float)


# --- files ---------------------------------------------------------------------------------

def _encode(value):
    try:
        return to_json(value, exact=True)
    except TypeError as exc:
        raise OptimizerStateError(str(exc)) from None


def _decode(value):
    try:
        return from_json(value)
    except ValueError as exc:
        raise OptimizerStateError(f"bad value in state: {exc}") from exc


def _header(state):
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "class": optimizer_class(state).__name__}


def state_to_dict(state, raw=False):
    """The JSON-able dictionary of an optimizer state (see the module docstring).

    Parameters
    ----------
    state : OptimizerState
    raw : bool
        Leave the fields' values as they are (arrays stay arrays), for a writer that encodes them itself
        into the same text (the checkpoint's, :class:`dspolicy.improve.checkpoint.CheckpointText`).

    Returns
    -------
    dict
    """
    enc = (lambda v: v) if raw else _encode
    return {**_header(state), "state": {f.name: enc(getattr(state, f.name)) for f in dataclasses.fields(state)}}


def _state_from_fields(cls_name, fields):
    cls = _REGISTRY.get(cls_name) if isinstance(cls_name, str) else None
    if cls is None:
        raise OptimizerStateError(f"unknown optimizer class {cls_name!r}; known: {sorted(_REGISTRY)}")
    state_cls = cls.state_class
    if not isinstance(fields, dict):
        raise OptimizerStateError("'state' must be an object")
    names = {f.name for f in dataclasses.fields(state_cls)}
    missing, unknown = sorted(names - set(fields)), sorted(set(fields) - names)
    if missing or unknown:
        raise OptimizerStateError(f"{cls_name} state: missing fields {missing}, unknown fields {unknown}")
    # the values are validated by ``set_state`` (``Optimizer.load``)
    return state_cls(**fields)


def _check_header(d):
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise OptimizerStateError(f"not a {FORMAT} file")
    version = d.get("format_version")
    if version != FORMAT_VERSION:
        raise OptimizerStateError(f"unsupported format_version {version!r} (this version reads {FORMAT_VERSION})")


def state_from_dict(d):
    """The optimizer state stored in a dictionary made by :func:`state_to_dict`.

    Raises
    ------
    OptimizerStateError
        If the dictionary is not a valid state of a known version.
    """
    _check_header(d)
    fields = d.get("state")
    if not isinstance(fields, dict):
        raise OptimizerStateError("'state' must be an object")
    return _state_from_fields(d.get("class"), {k: _decode(v) for k, v in fields.items()})


def save_state(state, path, format=None):
    """Write an optimizer state to ``path`` as JSON or NPZ, atomically.

    Parameters
    ----------
    state : OptimizerState
    path : str or os.PathLike
    format : {"json", "npz"}, optional
        Default: ``"npz"`` if ``path`` ends with ``.npz``, else ``"json"``.
    """
    path = os.fspath(path)
    if format is None:
        format = "npz" if path.lower().endswith(".npz") else "json"
    if format not in ("json", "npz"):
        raise ValueError(f"format must be 'json' or 'npz', got {format!r}")
    if format == "json":
        data = json.dumps(state_to_dict(state), allow_nan=False).encode("utf-8")
    else:
        arrays, meta = {}, {}
        for f in dataclasses.fields(state):
            v = getattr(state, f.name)
            if isinstance(v, np.ndarray):
                if v.dtype.kind not in "biuf":
                    raise OptimizerStateError(f"cannot store arrays of dtype {v.dtype}")
                arrays[f.name] = v
            else:
                meta[f.name] = _encode(v)
        if "__meta__" in arrays:
            raise OptimizerStateError("field name __meta__ is reserved")
        header = {**_header(state), "state": meta, "arrays": sorted(arrays)}
        buf = io.BytesIO()
        np.savez(buf, __meta__=np.array(json.dumps(header, allow_nan=False)), **arrays)
        data = buf.getvalue()
    atomic_write(path, data)


def load_state(path):
    """Read an optimizer state written by :func:`save_state`.

    Raises
    ------
    OptimizerStateError
        For a corrupt or truncated file, an unknown format version, or an
        inconsistent state; the message starts with the path, and names the
        field where one is at fault.
    OSError
        If the file cannot be read.
    """
    path = os.fspath(path)
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        if raw[:4] == b"PK\x03\x04":
            return _load_npz_state(raw, path)
        try:
            d = parse_json(raw, path, expect=dict)
        except FileFormatError as exc:
            raise OptimizerStateError(f"corrupt optimizer state file {exc}") from None
        return state_from_dict(d)
    except OptimizerStateError as exc:
        raise OptimizerStateError(_in_file(path, exc)) from None
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise OptimizerStateError(f"{path}: invalid optimizer state: {_describe(exc)}") from None


def _in_file(path, exc):
    """The message of ``exc``, starting with ``path`` (once)."""
    msg = str(exc)
    return msg if path in msg else f"{path}: {msg}"


def _describe(exc):
    """A one-line description of an unexpected error while rebuilding a state (KeyError: the field)."""
    if isinstance(exc, KeyError) and exc.args:
        return f"missing field {exc.args[0]!r}"
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def _load_npz_state(raw, path):
    """The state in the bytes of an NPZ state file (see the module docstring)."""
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise OptimizerStateError(f"corrupt optimizer state file {path}: no __meta__ header "
                                          f"(found {sorted(z.files)})")
            meta_array = z["__meta__"]
            if meta_array.shape != () or meta_array.dtype.kind != "U":
                raise OptimizerStateError(f"corrupt optimizer state file {path}: __meta__ must be a 0-d string, "
                                          f"got dtype {meta_array.dtype} and shape {meta_array.shape}")
            try:
                header = parse_json(str(meta_array[()]), f"{path} (__meta__)", expect=dict)
            except FileFormatError as exc:
                raise OptimizerStateError(f"corrupt optimizer state file {exc}") from None
            _check_header(header)
            names = header.get("arrays")
            if not isinstance(names, list) or set(names) != set(z.files) - {"__meta__"}:
                raise OptimizerStateError("array list in __meta__ does not match the file")
            arrays = {name: z[name] for name in names}
    except OptimizerStateError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, ValueError (object arrays), OSError, EOFError, ...
        raise OptimizerStateError(f"corrupt optimizer state file {path}: {_describe(exc)}") from None
    meta = header.get("state")
    if not isinstance(meta, dict):
        raise OptimizerStateError("'state' must be an object")
    fields = {k: _decode(v) for k, v in meta.items()}
    overlap = set(fields) & set(arrays)
    if overlap:
        raise OptimizerStateError(f"fields stored twice: {sorted(overlap)}")
    fields.update(arrays)
    return _state_from_fields(header.get("class"), fields)
