"""The files that ship inside the package: robot folders and reward databases.

Both are package data of ``qlab`` (``qlab.urdf`` and ``qlab.databases``), found through
:mod:`importlib.resources`, so a wheel install, an editable install and the source tree resolve
them the same way from any working directory.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["robots_dir", "databases_dir", "presets_dir"]


def _folder(package: str) -> Path:
    return Path(str(resources.files(package)))


def robots_dir() -> Path:
    """The folder of the shipped robots: one sub-folder per robot (``urdf/`` of the repository)."""
    return _folder("qlab.urdf")


def databases_dir() -> Path:
    """The folder of the shipped reward databases (``databases/`` of the repository)."""
    return _folder("qlab.databases")


def presets_dir() -> Path:
    """The folder of the shipped result presets (``databases/presets/``)."""
    return databases_dir() / "presets"
