"""Demonstrations for learning a dynamical system ``xdot = f(x)``: the container and its sources.

==========================  ================================================
``demonstrations``          :class:`Demonstrations`: positions, velocities,
                            times, goal; preprocessing
``_lasa``                   the LASA handwriting data set (:func:`load_lasa`)
``_csv``                    long-format CSV files (:func:`load_csv`,
                            :func:`save_csv`)
``_npz``                    NumPy archives (:func:`load_npz`,
                            :func:`save_npz`)
``_synthetic``              curved reaching motions in any dimension
                            (:func:`make_synthetic`)
``sources``                 :func:`load_demonstrations` from a source string
==========================  ================================================

The file formats are described in ``docs/data_format.md``.  Units are
whatever the user's data uses (LASA: millimetres, mm/s, seconds).
"""

from ._csv import load_csv, save_csv
from ._lasa import LASA_NAMES, LASA_SINGLE_PATTERN, load_lasa
from ._npz import NPZ_FORMAT_VERSION, load_npz, save_npz
from ._synthetic import make_synthetic
from .demonstrations import MIN_SAMPLES, Demonstrations, size_text
from .sources import load_demonstrations

__all__ = [
    "LASA_NAMES",
    "LASA_SINGLE_PATTERN",
    "MIN_SAMPLES",
    "NPZ_FORMAT_VERSION",
    "Demonstrations",
    "load_csv",
    "load_demonstrations",
    "load_lasa",
    "load_npz",
    "make_synthetic",
    "save_csv",
    "save_npz",
    "size_text",
]
