"""Checks of written figures shared by the tests of ``dspolicy.plotting`` (not a test module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.image import imread

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png_with_content(path, shape=None):
    """``path`` is a PNG with real content (many colours, contrast); of ``shape`` (height, width) if given.

    Returns the image array.
    """
    path = Path(path)
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    if shape is not None:
        assert img.shape[:2] == tuple(shape), img.shape
    rgb = img[..., :3]
    # a blank (or single-colour) figure fails: real content has many colours and contrast
    assert rgb.std() > 0.05
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50
    return img
