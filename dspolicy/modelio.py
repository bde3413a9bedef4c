"""Saving and loading fitted dynamical systems as JSON (no pickle).

File layout, format version 1::

    {
      "format": "dspolicy-model",
      "format_version": 1,
      "class": "StableDS" | "GMRDS",
      "params": {...constructor arguments...},
      "n_dims": d, "n_components": K,
      "priors": [K], "means_x": [K][d], "covariances_x": [K][d][d],
      "A": [K][d][d], "b": [K][d], "attractor": [d],
      "state": {...class-specific: the joint GMM, fit information...}
    }

The DS is fully described by ``priors, means_x, covariances_x, A, b`` (the
weights and the local linear systems); the joint GMM in ``state`` is kept
for reference.  Loading checks the version, every shape, finiteness,
positive definite covariances, and, for a ``StableDS``, the stability
condition (41): an edited file that breaks it is refused.
"""

from __future__ import annotations

import json
import os

import numpy as np

from .exceptions import ModelFileError

FORMAT = "dspolicy-model"
FORMAT_VERSION = 1


def _classes():
    from .ds import GMRDS
    from .stable import StableDS

    return {"StableDS": StableDS, "GMRDS": GMRDS}


def model_to_dict(model):
    """The JSON-able dictionary of a fitted model."""
    model._check_fitted()
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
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
        "state": model._extra_state(),
    }


def save_model(model, path):
    """Write ``model`` to ``path`` as JSON (atomically: a temporary file, then rename)."""
    text = json.dumps(model_to_dict(model), indent=1)
    path = os.fspath(path)
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)


def _array(doc, key, shape, where):
    if key not in doc:
        raise ModelFileError(f"{where}: missing field '{key}'")
    try:
        arr = np.asarray(doc[key], dtype=float)
    except (TypeError, ValueError):
        raise ModelFileError(f"{where}: field '{key}' is not a numeric array") from None
    if arr.shape != shape:
        raise ModelFileError(f"{where}: field '{key}' has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"{where}: field '{key}' contains NaN or inf")
    return arr


def model_from_dict(doc, where="model"):
    """Rebuild a model from :func:`model_to_dict` output, validating everything."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFileError(f"{where}: not a dspolicy model file (no \"format\": \"{FORMAT}\")")
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise ModelFileError(
            f"{where}: unknown format_version {version!r}; this dspolicy reads version {FORMAT_VERSION}"
        )
    classes = _classes()
    name = doc.get("class")
    if name not in classes:
        raise ModelFileError(f"{where}: unknown model class {name!r}; expected one of {sorted(classes)}")
    try:
        d = int(doc["n_dims"])
        K = int(doc["n_components"])
    except (KeyError, TypeError, ValueError):
        raise ModelFileError(f"{where}: n_dims and n_components must be integers") from None
    if d < 1 or K < 1:
        raise ModelFileError(f"{where}: n_dims and n_components must be >= 1")
    priors = _array(doc, "priors", (K,), where)
    if np.any(priors < 0) or abs(priors.sum() - 1.0) > 1e-6:
        raise ModelFileError(f"{where}: priors must be non-negative and sum to 1")
    means_x = _array(doc, "means_x", (K, d), where)
    covs = _array(doc, "covariances_x", (K, d, d), where)
    try:
        np.linalg.cholesky(covs)
    except np.linalg.LinAlgError:
        raise ModelFileError(f"{where}: covariances_x are not all positive definite") from None
    A = _array(doc, "A", (K, d, d), where)
    b = _array(doc, "b", (K, d), where)
    attractor = _array(doc, "attractor", (d,), where)
    params = doc.get("params", {})
    if not isinstance(params, dict):
        raise ModelFileError(f"{where}: 'params' must be an object")
    cls = classes[name]
    try:
        model = cls(**params)
    except TypeError as exc:
        raise ModelFileError(f"{where}: bad constructor parameters: {exc}") from None
    model.priors_, model.means_x_, model.covariances_x_ = priors, means_x, covs
    model.A_, model.b_, model.attractor_ = A, b, attractor
    state = doc.get("state", {})
    try:
        model._set_extra_state(state)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{where}: bad 'state' section: {exc}") from None
    if name == "StableDS":
        report = model.check_stability()
        if not report.stable:
            raise ModelFileError(
                f"{where}: the StableDS in this file violates the stability condition (41) "
                f"(max eig of A+A^T = {report.max_sym_eig:.3g}, |b + A x_g| = {report.max_bias_residual:.3g})"
            )
    return model


def load_model(path):
    """Read a model written by :func:`save_model`.

    Raises
    ------
    ModelFileError
        If the file is not JSON, not a dspolicy model, of an unknown
        version, or has inconsistent contents.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise ModelFileError(f"no such model file: {path}") from None
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: corrupt model file (not valid JSON: {exc})") from None
    return model_from_dict(doc, where=path)
