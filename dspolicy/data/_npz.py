"""Demonstrations in a NumPy ``.npz`` archive (no pickle; docs/data_format.md)."""

from __future__ import annotations

import io
import logging
import zipfile
from pathlib import Path

import numpy as np

from .._io import atomic_write
from ..exceptions import DataError
from .demonstrations import Demonstrations, size_text

__all__ = ["NPZ_FORMAT_VERSION", "load_npz", "save_npz"]

logger = logging.getLogger(__name__)

#: Version written to (and the newest accepted from) ``.npz`` files.
NPZ_FORMAT_VERSION = 1


def load_npz(path) -> Demonstrations:
    """Read demonstrations from a NumPy ``.npz`` archive.

    Parameters
    ----------
    path : str or os.PathLike
        An archive with key ``positions`` (n_demos, n_steps, d) and
        optionally ``velocities`` (n_demos, n_steps, d), ``times``
        (n_demos, n_steps) or ``dt`` (scalar), ``lengths`` (n_demos,),
        ``goal`` (d,), ``name`` (0-d string) and ``format_version``.
        Exactly one of ``times`` and ``dt`` must be present (``save_npz``
        writes ``times``).

    Returns
    -------
    Demonstrations
        Name defaults to the file name without its extension.

    Raises
    ------
    DataError
        Missing file, not an ``.npz`` archive, object (pickled) arrays,
        missing ``positions``, neither or both of ``times`` and ``dt``, bad
        shapes, an unknown format version, or any :class:`Demonstrations`
        validation error (values above
        :data:`~dspolicy.data.demonstrations.MAX_ABS_VALUE` in magnitude
        included).  Every message names the path.
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(f"no such file: {path} is a folder")
    if not path.is_file():
        raise DataError(f"no such file: {path}")
    not_ours = f"{path} is not a dspolicy demonstrations file"
    with open(path, "rb") as fh:
        magic = fh.read(6)
    if magic[:4] != b"PK\x03\x04" and magic != b"\x93NUMPY":  # np.load would guess a pickle
        raise DataError(f"{not_ours} (not an .npz archive: it does not start as a zip file)")
    try:
        archive = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise DataError(f"{not_ours} ({e})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DataError(f"{not_ours} (expected an .npz archive, found a single .npy array)")
    data = {}
    with archive:
        for key in archive.files:
            try:
                data[key] = archive[key]
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
                raise DataError(f"{not_ours} (key {key!r}: {e})") from None
    for key, value in data.items():
        if value.dtype.kind == "O":  # pragma: no cover - np.load refuses these
            raise DataError(f"{not_ours} (key {key!r} holds Python objects)")
    if "positions" not in data:
        raise DataError(f"{not_ours} (missing key 'positions'; found {sorted(data)})")
    if "format_version" in data:
        fv = data["format_version"]
        if fv.shape != () or fv.dtype.kind not in "iu":
            raise DataError(f"{not_ours} (format_version must be a 0-d integer)")
        if int(fv) > NPZ_FORMAT_VERSION or int(fv) < 1:
            raise DataError(
                f"{path}: unsupported format_version {int(fv)} (this dspolicy reads "
                f"version {NPZ_FORMAT_VERSION})"
            )
    unknown = set(data) - {
        "positions",
        "velocities",
        "times",
        "dt",
        "lengths",
        "goal",
        "name",
        "format_version",
    }
    if unknown:
        logger.warning("%s: ignoring unknown key(s) %s", path, ", ".join(sorted(unknown)))
    for key, value in data.items():
        if key != "name" and value.dtype.kind not in "biuf":
            raise DataError(f"{not_ours} (key {key!r} has non-numeric dtype {value.dtype})")
    if "dt" in data and "times" in data:
        raise DataError(f"{path}: has both 'dt' and 'times'; give one of them (a constant time step 'dt', "
                        "or the sample times 'times')")
    if "dt" not in data and "times" not in data:
        raise DataError(f"{path}: has neither 'dt' nor 'times'; give one of them (a constant time step 'dt', "
                        "or the sample times 'times')")
    dt = None
    if "dt" in data:
        if data["dt"].size != 1:
            raise DataError(f"{path}: 'dt' must be a scalar, got shape {data['dt'].shape}")
        dt = float(data["dt"].reshape(()))
    times = data.get("times")
    name = path.stem
    if "name" in data:
        nm = data["name"]
        if nm.shape != () or nm.dtype.kind != "U":
            raise DataError(f"{not_ours} ('name' must be a 0-d string)")
        name = str(nm[()])
    try:
        demos = Demonstrations(
            data["positions"],
            data.get("velocities"),
            dt=dt,
            times=times,
            goal=data.get("goal"),
            name=name,
            lengths=data.get("lengths"),
        )
    except DataError as e:
        raise DataError(f"{path}: {e}") from None
    logger.info("loaded %s: %s", path, size_text(demos))
    return demos



def save_npz(demos, path):
    """Write a compressed ``.npz`` file readable by :func:`load_npz` (atomically).

    Parameters
    ----------
    demos : Demonstrations
    path : str or os.PathLike
        Written exactly as given (no ``.npz`` is appended).

    Notes
    -----
    Keys: ``positions`` (n_demos, n_steps, d), ``velocities``
    (n_demos, n_steps, d), ``times`` (n_demos, n_steps), ``lengths``
    (n_demos,), ``goal`` (d,), ``name`` (0-d unicode array) and
    ``format_version`` (0-d int, currently 1).
    """
    if not isinstance(demos, Demonstrations):
        raise DataError(f"save_npz needs a Demonstrations object, got {type(demos).__name__}")
    buf = io.BytesIO()
    np.savez_compressed(buf, positions=demos.positions, velocities=demos.velocities, times=demos.times,
                        lengths=demos.lengths, goal=demos.goal, name=np.array(demos.name, dtype=np.str_),
                        format_version=np.array(NPZ_FORMAT_VERSION))
    atomic_write(path, buf.getvalue())
    logger.info("wrote %s to %s", demos, path)
