"""``dspolicy.__version__``: the installed metadata, else the source tree's ``pyproject.toml``, else ``0+unknown``."""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

import dspolicy
from dspolicy import _version

ROOT = Path(__file__).resolve().parent.parent


def pyproject_version():
    with open(ROOT / "pyproject.toml", "rb") as fh:
        return tomllib.load(fh)["project"]["version"]


def test_the_version_is_the_pyprojects():
    assert dspolicy.__version__ == pyproject_version()


def test_without_metadata_the_source_trees_pyproject_gives_it(monkeypatch):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    assert _version.package_version() == pyproject_version()


def test_a_pyproject_of_another_project_or_none_gives_no_version(tmp_path):
    p = tmp_path / "pyproject.toml"
    assert _version._source_tree_version(p) is None  # no file
    p.write_text('[project]\nname = "other"\nversion = "9.9"\n')
    assert _version._source_tree_version(p) is None
    p.write_text('[project\nname = "dspolicy"\n')  # not TOML
    assert _version._source_tree_version(p) is None
    p.write_text('[project]\nname = "dspolicy"\nversion = "1.2.3"\n')
    assert _version._source_tree_version(p) == "1.2.3"


def test_with_neither_the_version_is_unknown(monkeypatch, tmp_path):
    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    monkeypatch.setattr(_version, "__file__", str(tmp_path / "dspolicy" / "_version.py"))
    assert _version.package_version() == _version.UNKNOWN == "0+unknown"
