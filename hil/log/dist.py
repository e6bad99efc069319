"""This project's distribution and the versions pip knows (the log's metadata, ``--version``): a module of its own
so that ``hil --version`` imports nothing else."""

from __future__ import annotations

from importlib import metadata as importlib_metadata

DISTRIBUTION = "elastic-joint-hil"  # this project, as pip knows it


def dist_version(dist: str = DISTRIBUTION) -> str:
    """An installed distribution's version, from its metadata ("unknown" in a source tree never installed)."""
    try:
        return importlib_metadata.version(dist)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"
