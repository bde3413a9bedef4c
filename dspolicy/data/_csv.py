"""Demonstrations in a long-format CSV file: ``demo, t, x1..xd[, dx1..dxd]`` (docs/data_format.md)."""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from pathlib import Path

import numpy as np

from .._io import atomic_write
from ..exceptions import DataError
from .demonstrations import MAX_ABS_VALUE, MIN_SAMPLES, Demonstrations, size_text

__all__ = ["load_csv", "save_csv"]

logger = logging.getLogger(__name__)

_X_COL = re.compile(r"^x([1-9][0-9]*)$")
_DX_COL = re.compile(r"^dx([1-9][0-9]*)$")


def _parse_header(row: list[str], line: int) -> tuple[list[str], int, bool]:
    names = [c.strip().lower() for c in row]
    if all(_looks_numeric(n) for n in names if n):
        raise DataError(
            f"line {line}: a header row is required (columns demo, t, x1..xd, optionally dx1..dxd)"
        )
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise DataError(f"line {line}: duplicate column(s) {', '.join(map(repr, dupes))}")
    xs, dxs, unknown = [], [], []
    for n in names:
        if n in ("demo", "t"):
            continue
        m = _X_COL.match(n)
        if m:
            xs.append(int(m.group(1)))
            continue
        m = _DX_COL.match(n)
        if m:
            dxs.append(int(m.group(1)))
            continue
        unknown.append(n)
    if unknown:
        raise DataError(
            f"unknown column(s) {', '.join(repr(u) for u in unknown)}; expected demo, t, "
            "x1..xd and optionally dx1..dxd"
        )
    missing = [c for c in ("demo", "t", "x1") if c not in names]
    if missing:
        raise DataError(f"missing column(s) {', '.join(repr(m) for m in missing)}")
    d = max(xs)
    if sorted(xs) != list(range(1, d + 1)):
        gap = sorted(set(range(1, d + 1)) - set(xs))
        raise DataError(f"missing position column(s) {', '.join(f'x{k}' for k in gap)}")
    if dxs and sorted(dxs) != list(range(1, d + 1)):
        gap = sorted(set(range(1, d + 1)) - set(dxs))
        extra = sorted(set(dxs) - set(range(1, d + 1)))
        parts = []
        if gap:
            parts.append("missing " + ", ".join(f"dx{k}" for k in gap))
        if extra:
            parts.append("no position column for " + ", ".join(f"dx{k}" for k in extra))
        raise DataError(f"velocity columns must be dx1..dx{d}: {'; '.join(parts)}")
    return names, d, bool(dxs)


def _looks_numeric(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def load_csv(path, name: str | None = None, goal=None) -> Demonstrations:
    """Read demonstrations from a long-format CSV file.

    The format (see ``docs/data_format.md``): a header row, then one row per
    sample with columns ``demo`` (integer id; the rows of a demo are
    contiguous and demos are numbered in order of first appearance), ``t``
    (seconds, strictly increasing within a demo), ``x1..xd`` (positions,
    any ``d >= 1``) and optionally ``dx1..dxd`` (velocities; finite
    differences if absent).  Blank lines and lines starting with ``#`` are
    ignored.  Column order is free.

    Parameters
    ----------
    path : str or os.PathLike
    name : str, optional
        Defaults to the file name without its extension.
    goal : array_like (d,), optional
        Defaults to the mean of the end points (the CSV stores no goal).

    Returns
    -------
    Demonstrations

    Raises
    ------
    DataError
        Missing file, missing or unknown columns, a cell that is not a
        number, is NaN or inf, or is above
        :data:`~dspolicy.data.demonstrations.MAX_ABS_VALUE` (1e12) in
        magnitude, a row with the wrong number of fields (each naming the
        line number), non-increasing times, or any :class:`Demonstrations`
        validation error.  Every message starts with the path.
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(f"no such file: {path} is a folder")
    if not path.is_file():
        raise DataError(f"no such file: {path}")
    try:
        demos = _load_csv(path, name, goal)
    except DataError as e:
        msg = str(e)
        raise DataError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
    logger.info("loaded %s: %s", path, size_text(demos))
    return demos


def _load_csv(path, name, goal):
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = _read_csv_rows(f)
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not a UTF-8 text file ({e})") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read the file: {e.strerror or e}") from None
    names, d, has_vel, demo_rows = rows
    P, V, T = [], [], []
    for rows_i in demo_rows:
        A = np.array([r[1] for r in rows_i], dtype=np.float64)  # (n_i, ncols)
        T.append(A[:, names.index("t")])
        P.append(A[:, [names.index(f"x{k}") for k in range(1, d + 1)]])
        if has_vel:
            V.append(A[:, [names.index(f"dx{k}") for k in range(1, d + 1)]])
    return Demonstrations.from_list(
        P,
        velocities=V if has_vel else None,
        times=T,
        goal=goal,
        name=path.stem if name is None else name,
    )


def _read_csv_rows(f):
    reader = csv.reader(f)
    header = None
    names: list[str] = []
    d = 0
    has_vel = False
    demo_rows: list[list[tuple[int, list[float]]]] = []
    seen: dict[int, int] = {}
    current = None
    for row in reader:
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if row[0].lstrip().startswith("#"):
            continue
        if header is None:
            names, d, has_vel = _parse_header(row, line)
            header = names
            i_demo = names.index("demo")
            i_t = names.index("t")
            continue
        if len(row) != len(names):
            raise DataError(
                f"line {line}: expected {len(names)} fields ({','.join(names)}), got {len(row)}"
            )
        values = []
        for col, cell in zip(names, row, strict=True):
            c = cell.strip()
            try:
                v = float(c)
            except ValueError:
                raise DataError(
                    f"line {line}: could not parse {c!r} as a number (column {col!r})"
                ) from None
            if not math.isfinite(v):
                raise DataError(f"line {line}: NaN or inf in column {col!r}")
            if abs(v) > MAX_ABS_VALUE:
                raise DataError(f"line {line}: {c} in column {col!r} is too large; values must be at most "
                                f"{MAX_ABS_VALUE:g} in magnitude (rescale the data, or subtract an offset)")
            values.append(v)
        did = values[i_demo]
        if did != round(did):
            raise DataError(f"line {line}: demo id {row[i_demo].strip()!r} is not an integer")
        did = int(did)
        if did != current:
            if did in seen:
                raise DataError(
                    f"line {line}: demo {did} appears again after other demos; "
                    "the rows of one demo must be contiguous"
                )
            seen[did] = line
            demo_rows.append([])
            current = did
        elif values[i_t] <= demo_rows[-1][-1][1][i_t]:
            raise DataError(
                f"line {line}: t={values[i_t]:g} is not greater than the previous "
                f"t={demo_rows[-1][-1][1][i_t]:g} in demo {did}"
            )
        demo_rows[-1].append((line, values))
    if header is None:
        raise DataError("empty CSV file: a header row (demo, t, x1..xd) is required")
    if not demo_rows:
        raise DataError("the CSV file has a header but no data rows")
    for rows_i in demo_rows:
        if len(rows_i) < MIN_SAMPLES:
            did = int(rows_i[0][1][i_demo])
            raise DataError(
                f"line {rows_i[0][0]}: demo {did} has only {len(rows_i)} samples; "
                f"at least {MIN_SAMPLES} are needed"
            )
    return names, d, has_vel, demo_rows


def save_csv(demos: Demonstrations, path, *, decimals: int | None = None) -> None:
    """Write demonstrations in the format read by :func:`load_csv`.

    Parameters
    ----------
    demos : Demonstrations
    path : str or os.PathLike
    decimals : int, optional
        Round every value to this many decimals (to keep files small).  By
        default values are written with full precision, so that
        ``load_csv(save_csv(d))`` reproduces positions, velocities and times
        exactly.

    Notes
    -----
    Columns ``demo, t, x1..xd, dx1..dxd``; demos are numbered from 0.  Only
    valid samples are written.  The goal and name are not stored.
    """
    if not isinstance(demos, Demonstrations):
        raise DataError(f"save_csv needs a Demonstrations object, got {type(demos).__name__}")
    d = demos.n_dims

    def fmt(v: float) -> str:
        v = float(v)
        if decimals is not None:
            v = round(v, decimals)
            if v == 0.0:
                v = 0.0  # no "-0.0"
        return repr(v)

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["demo", "t"] + [f"x{k}" for k in range(1, d + 1)] + [f"dx{k}" for k in range(1, d + 1)])
    for i in range(demos.n_demos):
        p, v, t = demos.trajectory(i)
        for j in range(p.shape[0]):
            w.writerow([str(i), fmt(t[j])] + [fmt(x) for x in p[j]] + [fmt(x) for x in v[j]])
    atomic_write(path, buf.getvalue())
    logger.info("wrote %s to %s", demos, path)

