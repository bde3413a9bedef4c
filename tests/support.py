"""Small helpers shared by test folders (not a test file; ``tests/`` is on the path of every test)."""

from __future__ import annotations

import numpy as np

from dspolicy import GMRDS


def linear_ds(d, goal, rate=3.0):
    """A one-component GMRDS, ``xdot = -rate (x - goal)``, built from arrays."""
    A = -rate * np.eye(d)
    goal = np.asarray(goal, float)
    return GMRDS.from_arrays([1.0], [goal], [np.eye(d)], [A], goal, b=[-A @ goal])


def linear_ds_file(path, d, goal, rate=3.0):
    """:func:`linear_ds` saved as a model file; returns the path as a string."""
    linear_ds(d, goal, rate).save(path)
    return str(path)
