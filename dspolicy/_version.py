"""The package's version, read from its installed metadata (``pyproject.toml`` is the one source).

``importlib.metadata.version("dspolicy")`` gives the version that ``pip
install`` recorded.  A source tree run without an install (``PYTHONPATH``)
has no metadata; the version is then read from the ``pyproject.toml`` beside
the package, and is ``"0+unknown"`` (a valid PEP 440 version) if there is
none either.
"""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

__all__ = ["__version__"]

#: the version when neither the metadata nor a ``pyproject.toml`` of dspolicy gives one
UNKNOWN = "0+unknown"


def _source_tree_version(pyproject):
    """The ``[project] version`` of ``pyproject`` if it describes dspolicy, else None."""
    try:
        with open(pyproject, "rb") as fh:
            project = tomllib.load(fh).get("project", {})
    except (OSError, tomllib.TOMLDecodeError):
        return None
    return project.get("version") if project.get("name") == "dspolicy" else None


def package_version():
    """The installed distribution's version, else the source tree's, else :data:`UNKNOWN`."""
    try:
        return importlib.metadata.version("dspolicy")
    except importlib.metadata.PackageNotFoundError:
        return _source_tree_version(Path(__file__).resolve().parent.parent / "pyproject.toml") or UNKNOWN


__version__ = package_version()
