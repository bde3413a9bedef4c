"""Exporting a fitted model to the field's real-time stacks: LPV-DS YAML, ds-opt MAT, our JSON; method.md 2.10.

Three formats (:data:`FORMATS`):

``"lpvds-yaml"``
    The YAML file that the LPV-DS ``ds_motion_generator`` ROS nodes load as
    parameters and hand to the C++ ``lpvDS`` library (its constructor from
    ``K, M`` and four ``vector<double>``), and that ds-opt's
    ``save_lpvDS_to_Yaml`` writes.  Keys::

        name: "..."            the model's name
        K: 10.0                the number of components (a float, as ds-opt writes it)
        M: 3.0                 the dimension d
        Priors: [K]            pi_k
        Mu: [M K]              the means, column-major: Mu(:) of the M x K matrix [mu_1 ... mu_K]
        Sigma: [M M K]         the covariances, column-major: Sigma(:) of the M x M x K array
        A: [M M K]             the matrices A_k, column-major: A(:) of the M x M x K array
        attractor: [M]         x_g
        P: [M M]               only for a learned Lyapunov function (docs/method.md, 2.11): its P, column-major

    Column-major (MATLAB's ``X(:)``, NumPy's ``order="F"``): the first index
    runs fastest, so ``Mu = [mu_1; mu_2; ...]`` and ``A = [A_1(:); A_2(:); ...]``
    with each ``A_k(:)`` its columns one after the other.  The library
    computes ``f(x) = sum_k gamma_k(x) A_k (x - attractor)``, with no
    ``b_k``: only a model with tied biases ``b_k = -A_k x_g`` (a ``StableDS``,
    an improved policy) can be written; a ``GMRDS`` with free biases is
    refused (use ``"mat"``).  Numbers are written with ``repr`` (they read
    back bit for bit) and always with a decimal point, which YAML 1.1 readers
    (PyYAML, used by ``rosparam``) need to read them as floats.

``"mat"``
    A MATLAB file (``scipy.io.savemat``, format 5) with the variables that
    ds-opt's ``save_lpvDS_to_Mat`` writes and its ``lpv_ds(x, ds_gmm, A_k,
    b_k)`` reads: ``name``; ``ds_gmm``, a struct with ``Mu`` (M x K),
    ``Sigma`` (M x M x K), ``Priors`` (1 x K); ``A_k`` (M x M x K); ``b_k``
    (M x K); ``att`` (M x 1); ``constr_type`` and ``P_est``: ``0`` and ``I``
    for the Lyapunov function ``|x - x_g|^2`` of (41); for a learned one
    (docs/method.md, section 2.11) ``2`` (ds-opt's ``A_k^T P + P A_k < 0``
    with ``P`` given, a field in the data's coordinates; its ``1`` means a
    field fitted to data shifted to the origin, which ds-opt's scripts
    evaluate at ``x - att``) and the model's ``P``, also as ``P_opt``.  The
    field is ``sum_k gamma_k(x) (A_k x + b_k)`` in the data's coordinates
    either way.  Free biases are fine here.

``"json"``
    dspolicy's own model file (:mod:`dspolicy.learn.modelio`), which keeps
    everything.

What the LPV-DS formats cannot hold is refused, never dropped silently:
the speed law of docs/method.md, section 3.10 (``speed_A_``; an improved
policy keeps the imitated DS's speed) unless ``drop_speed_law=True``, which
exports the field ``f`` alone -- the same paths (the speed law multiplies
``f`` by a positive number) at ``f``'s own speed --, and a speed cap
``max_speed`` unless ``drop_max_speed=True`` (the same paths, uncapped: set
the cap in the controller that runs the field).  The weights differ in one
place: both stacks evaluate the densities directly, not in log space, so far
from the data, where every density underflows, the C++ library falls back to
equal weights ``1/K`` (still a convex combination of stable ``A_k``).

An existing file is never overwritten (:class:`FileExistsError`).
"""

from __future__ import annotations

import errno
import io
import logging
import os

import numpy as np
import scipy.io

from .._io import atomic_write
from . import modelio, stability

__all__ = ["FORMATS", "ExportError", "export_model", "lpvds_yaml", "ds_opt_mat"]

logger = logging.getLogger(__name__)

FORMATS = ("lpvds-yaml", "mat", "json")

class ExportError(ValueError):
    """The model cannot be written exactly in the requested format (the message says why)."""


def _yaml_float(v):
    """``repr`` of a finite float, with a decimal point (YAML 1.1 reads ``1e-05`` as a string)."""
    s = repr(float(v))
    if not np.isfinite(v):
        raise ExportError(f"cannot write the non-finite value {s}")
    mant, sep, exp = s.partition("e")
    if "." not in mant:
        mant += ".0"
    return mant + (sep + (exp if exp[:1] in "+-" else "+" + exp) if sep else "")


def _yaml_list(a):
    return "[" + ", ".join(_yaml_float(v) for v in np.ravel(a, order="F")) + "]"


def _check_exportable(model, fmt, drop_speed_law, drop_max_speed):
    model._check_fitted()
    if model.max_speed is not None and not drop_max_speed:
        raise ExportError(f"{fmt}: the model caps its speed at max_speed = {model.max_speed:g} (docs/method.md, "
                          "section 2.8), which the format cannot hold; export with --format json, or drop the cap "
                          "(--drop-max-speed: the same paths, uncapped) and set it in the controller that runs "
                          "the field")
    if model.speed_A_ is not None and not drop_speed_law:
        raise ExportError(f"{fmt}: the model keeps the imitated DS's speed (speed_A, {model.speed_A_.shape[0]} "
                          "matrices; docs/method.md, section 3.10), which the format cannot hold; export with "
                          "--format json, or drop the speed law (--drop-speed-law: the same paths at the field's "
                          "own speed)")


def lpvds_yaml(model, name="dspolicy-model", drop_speed_law=False, drop_max_speed=False):
    """The LPV-DS YAML text of ``model`` (see the module docstring for the keys and the order).

    Raises
    ------
    ExportError
        For free biases (``b_k != -A_k x_g``), ``speed_A_`` without
        ``drop_speed_law``, or ``max_speed`` without ``drop_max_speed``.
    """
    _check_exportable(model, "lpvds-yaml", drop_speed_law, drop_max_speed)
    A, b, xg = model.A_, model.b_, model.attractor_
    if not stability.bias_tied(A, b, xg):  # the first part of (41), with the stability test's tolerance
        raise ExportError(f"lpvds-yaml: the lpvDS library computes f(x) = sum_k gamma_k(x) A_k (x - attractor), "
                          f"so b_k must be -A_k x_g, but this {type(model).__name__} has free biases (max "
                          f"|b_k + A_k x_g| = {stability.bias_residual(A, b, xg):.3g}); export it with --format mat (ds-opt's lpv_ds "
                          "takes b_k) or json")
    K, d = model.n_components_, model.n_dims_
    lines = [
        "# LPV-DS for the lpvDS library and ds_motion_generator, written by dspolicy (docs/method.md, 2.10).",
        "# f(x) = sum_k gamma_k(x) A_k (x - attractor), gamma_k(x) = Priors_k N(x; Mu_k, Sigma_k) / sum_i ...",
        "# Mu (M x K), Sigma (M x M x K) and A (M x M x K) are flattened column-major (MATLAB's X(:)).",
        f"name: {_yaml_string(name)}",
        f"K: {_yaml_float(K)}",
        f"M: {_yaml_float(d)}",
        f"Priors: {_yaml_list(model.priors_)}",
        f"Mu: {_yaml_list(model.means_x_.T)}",
        f"Sigma: {_yaml_list(np.moveaxis(model.covariances_x_, 0, -1))}",
        f"A: {_yaml_list(np.moveaxis(A, 0, -1))}",
        f"attractor: {_yaml_list(xg)}",
    ]
    if model.lyapunov_matrix_ is not None:  # not read by the lpvDS library, which needs only the field
        lines.append(f"P: {_yaml_list(model.lyapunov_matrix_)}")
    return "\n".join(lines) + "\n"


def _yaml_string(s):
    s = str(s)
    if any(ord(c) < 32 for c in s):
        raise ExportError(f"the name must be one line without control characters, got {s!r}")
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def ds_opt_mat(model, name="dspolicy-model", drop_speed_law=False, drop_max_speed=False):
    """The ds-opt MAT file of ``model`` as bytes (see the module docstring for the variables)."""
    _check_exportable(model, "mat", drop_speed_law, drop_max_speed)
    d = model.n_dims_
    doc = {
        "name": str(name),
        "ds_gmm": {"Mu": model.means_x_.T, "Sigma": np.moveaxis(model.covariances_x_, 0, -1),
                   "Priors": model.priors_[None, :]},
        "A_k": np.moveaxis(model.A_, 0, -1),
        "b_k": model.b_.T,
        "att": model.attractor_[:, None],
        "constr_type": 0.0 if model.lyapunov_matrix_ is None else 2.0,
        "P_est": np.eye(d) if model.lyapunov_matrix_ is None else model.lyapunov_matrix_,
    }
    if model.lyapunov_matrix_ is not None:
        doc["P_opt"] = model.lyapunov_matrix_
    buf = io.BytesIO()
    scipy.io.savemat(buf, doc, format="5", oned_as="column")
    return buf.getvalue()


def export_model(model, path, fmt, *, name=None, drop_speed_law=False, drop_max_speed=False):
    """Write ``model`` to a new file ``path`` in the format ``fmt`` (one of :data:`FORMATS`).

    Parameters
    ----------
    model : MixtureDS
    path : str or os.PathLike
        Must not exist: an existing file is never overwritten.
    fmt : {"lpvds-yaml", "mat", "json"}
    name : str or None
        The ``name`` written in the LPV-DS formats (default: the file's name
        without its extension).
    drop_speed_law : bool
        Export the field without the speed law (``speed_A_``; the same paths
        at the field's own speed) instead of refusing it.  Ignored by
        ``"json"``, which keeps everything.
    drop_max_speed : bool
        Export the field without its speed cap ``max_speed`` (the same
        paths, uncapped) instead of refusing it; ignored by ``"json"``.

    Returns
    -------
    str
        The path written.

    Raises
    ------
    ExportError
        If the format cannot hold the model exactly (the message says why).
    FileExistsError
        If ``path`` exists.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    path = os.fspath(path)
    if name is None:
        name = os.path.splitext(os.path.basename(path))[0] or "dspolicy-model"
    data = None
    if fmt == "mat":
        data = ds_opt_mat(model, name, drop_speed_law, drop_max_speed)
    elif fmt == "lpvds-yaml":
        data = lpvds_yaml(model, name, drop_speed_law, drop_max_speed)
    else:
        model._check_fitted()
    if os.path.lexists(path):
        raise FileExistsError(errno.EEXIST, "the file exists, and dspolicy never overwrites a file; give another "
                              "path", path)
    if data is None:
        modelio.save_model(model, path)
    else:
        atomic_write(path, data)
    if fmt != "json" and model.speed_A_ is not None:
        logger.warning("%s: wrote the field without its speed law (the same paths at the field's own speed)", path)
    if fmt != "json" and model.max_speed is not None:
        logger.warning("%s: wrote the field without its speed cap; cap the speed at %g in the controller", path,
                       model.max_speed)
    return path
