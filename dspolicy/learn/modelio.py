"""Saving and loading fitted dynamical systems as JSON (no pickle); docs/method.md, section 2.7.

File layout, format version 3::

    {
      "format": "dspolicy-model",
      "format_version": 3,
      "class": "StableDS" | "GMRDS",
      "params": {...constructor arguments...},   (with "max_speed": v_max or null, section 2.8)
      "n_dims": d, "n_components": K,
      "priors": [K], "means_x": [K][d], "covariances_x": [K][d][d],
      "A": [K][d][d], "b": [K][d], "attractor": [d],
      "speed_A": [K_s][d][d],            (optional, K_s <= K: a field that keeps a speed)
      "lyapunov_matrix": [d][d],         (optional: P of a learned Lyapunov function, section 2.11)
      "state": {"velocity_covariances": [K][d][d],
                "means": [K][2d], "covariances": [K][2d][2d], ...class-specific...}
    }

The DS is fully described by ``priors, means_x, covariances_x, A, b`` (the
weights and the local linear systems) and, where present, ``speed_A``: the
matrices of the field whose speed it keeps (docs/method.md, section 3.10),
with the weights of the first ``K_s`` components alone (``K_s < K`` after
local components, section 3.11).
Version 2 added ``speed_A``, version 3 ``lyapunov_matrix`` (the matrix ``P`` of the
model's Lyapunov function ``(x - x_g)^T P (x - x_g)``, docs/method.md,
section 2.11), and a file gets the lowest version that holds it: a model
with ``lyapunov_matrix`` is written as version 3, else one with ``speed_A`` as
version 2, else version 1, so that an older reader refuses what it cannot
hold rather than drop it, and reads every other model as before; the joint GMM over ``[x; xdot]`` in
``state`` gives the velocity covariances ``Q_k`` (its Schur complements).
Loading checks the version, every shape, finiteness, positive definite
covariances, and then hands the arrays to the class, which checks what is
its own: a ``StableDS`` refuses a file that breaks the stability condition
(41).

This module knows no model class: the classes of
:mod:`dspolicy.learn.mixture` register themselves (:func:`register`), and
build themselves from a parsed file with their ``_from_file`` classmethod.
"""

from __future__ import annotations

import os

import numpy as np

from .._io import read_json, write_json
from ..exceptions import FileFormatError, ModelFileError
from .field import check_max_speed
from .stability import check_lyapunov

__all__ = ["FORMAT", "FORMAT_VERSION", "register", "model_classes", "model_to_dict", "model_from_dict",
           "save_model", "load_model"]

FORMAT = "dspolicy-model"
FORMAT_VERSION = 3
#: the versions this reader accepts (1: before ``speed_A``; 2: before ``lyapunov_matrix``)
READ_VERSIONS = (1, 2, 3)

_CLASSES: dict[str, type] = {}


def register(cls):
    """Make ``cls`` loadable under its class name (called for every model class)."""
    _CLASSES[cls.__name__] = cls
    return cls


def model_classes():
    """Class name -> class of every loadable model."""
    return dict(_CLASSES)


def _version(model):
    """The lowest format version that holds ``model`` (readable by older readers)."""
    if model.lyapunov_matrix_ is not None:
        return 3
    return 2 if model.speed_A_ is not None else 1


def model_to_dict(model):
    """The JSON-able dictionary of a fitted model."""
    model._check_fitted()
    return {
        "format": FORMAT,
        "format_version": _version(model),
        "class": type(model).__name__,
        "params": model.get_params(),
        "n_dims": model.n_dims_,
        "n_components": model.n_components_,
        "priors": model.priors_.tolist(),
        "means_x": model.means_x_.tolist(),
        "covariances_x": model.covariances_x_.tolist(),
        "A": model.A_.tolist(),
        "b": model.b_.tolist(),
        "attractor": model.attractor_.tolist(),
        **({} if model.speed_A_ is None else {"speed_A": model.speed_A_.tolist()}),
        **({} if model.lyapunov_matrix_ is None else {"lyapunov_matrix": model.lyapunov_matrix_.tolist()}),
        "state": model._extra_state(),
    }


def save_model(model, path):
    """Write ``model`` to ``path`` as JSON (atomically)."""
    write_json(path, model_to_dict(model))


def _array(doc, key, shape, where, section=""):
    """The field ``key`` of ``doc`` as a finite float array of ``shape`` (``section``: ``"state."`` for the label)."""
    label = section + key
    if key not in doc:
        raise ModelFileError(f"{where}: missing field '{label}'")
    try:
        arr = np.asarray(doc[key], dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ModelFileError(f"{where}: field '{label}' is not a numeric array") from None
    if arr.shape != shape:
        raise ModelFileError(f"{where}: field '{label}' has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{where}: field '{label}' contains NaN or inf")
    return arr


def _size(doc, key, where):
    """The integer field ``key`` (``n_dims``, ``n_components``), at least 1."""
    if key not in doc:
        raise ModelFileError(f"{where}: missing field '{key}' (n_dims and n_components must be integers)")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ModelFileError(f"{where}: field '{key}' must be an integer >= 1, got {value!r} "
                             "(n_dims and n_components must be integers)")
    return value


def _check_state_arrays(state, K, d, where):
    """The arrays every model class reads from ``state``: ``Q_k``, or (older files) the joint GMM."""
    if "velocity_covariances" in state:
        _array(state, "velocity_covariances", (K, d, d), where, "state.")
        return
    for key, shape in (("means", (K, 2 * d)), ("covariances", (K, 2 * d, 2 * d))):
        if key not in state:
            raise ModelFileError(f"{where}: bad 'state' section: missing field 'state.velocity_covariances' "
                                 f"(or, in an older file, 'state.means' and 'state.covariances')")
        _array(state, key, shape, where, "state.")


def model_from_dict(doc, where="model"):
    """Rebuild a model from :func:`model_to_dict` output, validating everything.

    Raises
    ------
    ModelFileError
        Naming the field that is missing, malformed or inconsistent.
    """
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"{where}: not a dspolicy model file (no \"format\": \"{FORMAT}\")")
    version = doc.get("format_version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise ModelFileError(
            f"{where}: unknown format_version {version!r}; this dspolicy reads versions "
            f"{', '.join(map(str, READ_VERSIONS))}"
        )
    name = doc.get("class")
    if name not in _CLASSES:
        raise ModelFileError(f"{where}: unknown model class {name!r}; expected one of {sorted(_CLASSES)}")
    d = _size(doc, "n_dims", where)
    K = _size(doc, "n_components", where)
    arrays = {"priors": _array(doc, "priors", (K,), where)}
    if np.any(arrays["priors"] < 0) or abs(arrays["priors"].sum() - 1.0) > 1e-6:
        raise ModelFileError(f"{where}: priors must be non-negative and sum to 1")
    arrays["means_x"] = _array(doc, "means_x", (K, d), where)
    arrays["covariances_x"] = _array(doc, "covariances_x", (K, d, d), where)
    try:
        np.linalg.cholesky(arrays["covariances_x"])
    except np.linalg.LinAlgError:
        raise ModelFileError(f"{where}: covariances_x are not all positive definite") from None
    arrays["A"] = _array(doc, "A", (K, d, d), where)
    arrays["b"] = _array(doc, "b", (K, d), where)
    arrays["attractor"] = _array(doc, "attractor", (d,), where)
    if "speed_A" in doc:
        if version < 2:
            raise ModelFileError(f"{where}: field 'speed_A' needs format_version 2, got {version}")
        try:
            shape = np.shape(np.asarray(doc["speed_A"], dtype=float))
        except (TypeError, ValueError, OverflowError):
            raise ModelFileError(f"{where}: field 'speed_A' is not a numeric array") from None
        K_s = shape[0] if len(shape) == 3 else K
        if not 1 <= K_s <= K:
            raise ModelFileError(f"{where}: field 'speed_A' has {K_s} matrices; expected 1 to {K} (the first "
                                 f"components, which set the speed)")
        arrays["speed_A"] = _array(doc, "speed_A", (K_s, d, d), where)
    if "lyapunov_matrix" in doc:
        if version < 3:
            raise ModelFileError(f"{where}: field 'lyapunov_matrix' needs format_version 3, got {version}")
        arrays["lyapunov_matrix"] = _array(doc, "lyapunov_matrix", (d, d), where)
        try:
            check_lyapunov(arrays["lyapunov_matrix"], d, "field 'lyapunov_matrix'")
        except ValueError as exc:
            raise ModelFileError(f"{where}: {exc}") from None
    params = doc.get("params", {})
    if not isinstance(params, dict):
        raise ModelFileError(f"{where}: 'params' must be an object")
    try:  # the speed limit (docs/method.md, section 2.8); files without it have none
        check_max_speed(params.get("max_speed"), "field 'params.max_speed'")
    except ValueError as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    if "state" not in doc:
        raise ModelFileError(f"{where}: bad 'state' section: missing field 'state'")
    state = doc["state"]
    if not isinstance(state, dict):
        raise ModelFileError(f"{where}: 'state' must be an object")
    _check_state_arrays(state, K, d, where)
    try:
        return _CLASSES[name]._from_file(params, arrays, state)
    except TypeError as exc:
        raise ModelFileError(f"{where}: bad constructor parameters: {exc}") from None
    except ModelFileError as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    except (KeyError, ValueError, np.linalg.LinAlgError) as exc:
        raise ModelFileError(f"{where}: bad 'state' section: {exc}") from None


def load_model(path):
    """Read a model written by :func:`save_model` (or ``model.save``).

    Raises
    ------
    ModelFileError
        If the file is not JSON, not a dspolicy model, of an unknown
        version, or has inconsistent contents.
    """
    path = os.fspath(path)
    try:
        doc = read_json(path)
    except FileNotFoundError:
        raise ModelFileError(f"no such model file: {path}") from None
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {path}: {exc.strerror or exc}") from None
    except FileFormatError as exc:
        if os.path.splitext(path)[1].lower() in (".csv", ".npz"):  # the data, given where its model was asked for
            raise ModelFileError(f"{path}: demonstrations, not a model file; fit a model on them first "
                                 f"(dspolicy fit --data {path})") from None
        raise ModelFileError(f"{path}: corrupt model file ({exc.reason})") from None
    return model_from_dict(doc, where=path)
