"""Demonstrations from a source string: ``lasa:NAME``, ``synthetic[:Nd]``, or a ``.csv`` / ``.npz`` file."""

from __future__ import annotations

import os
import re
from pathlib import Path

from ..exceptions import DataError
from ._csv import load_csv
from ._lasa import load_lasa
from ._npz import load_npz
from ._synthetic import make_synthetic
from .demonstrations import Demonstrations

__all__ = ["load_demonstrations"]

_SYNTH = re.compile(r"^synthetic(?::([1-9][0-9]*)d)?$")


def load_demonstrations(source) -> Demonstrations:
    """Load demonstrations from a source description.

    Parameters
    ----------
    source : str, os.PathLike or Demonstrations
        ``"lasa:NAME"`` (a LASA shape, see :data:`LASA_NAMES`),
        ``"synthetic"`` (3-D) or ``"synthetic:<d>d"`` (e.g.
        ``"synthetic:2d"``; :func:`make_synthetic` defaults otherwise), or a
        path to a ``.csv`` or ``.npz`` file.  A Demonstrations object is
        returned unchanged.

    Returns
    -------
    Demonstrations

    Raises
    ------
    DataError
        Unknown source, unsupported file type, or a missing file
        (``"no such file: ..."``), or any loader error.
    """
    if isinstance(source, Demonstrations):
        return source
    if isinstance(source, str):
        s = source.strip()
        if s.lower().startswith("lasa:"):
            return load_lasa(s[5:].strip())
        m = _SYNTH.match(s.lower())
        if m:
            return make_synthetic(d=int(m.group(1)) if m.group(1) else 3)
    elif not isinstance(source, os.PathLike):
        raise DataError(f"a data source must be a string or a path, got {type(source).__name__}")
    p = Path(source)
    suffix = p.suffix.lower()
    if suffix in (".csv", ".npz"):
        if not p.is_file() and not p.is_dir():
            raise DataError(f"no such file: {p}")
        return load_csv(p) if suffix == ".csv" else load_npz(p)
    raise DataError(
        f"unknown data source {str(source)!r}: use 'lasa:NAME', 'synthetic', "
        "'synthetic:<d>d' (e.g. 'synthetic:2d'), or a path to a .csv or .npz file"
    )

