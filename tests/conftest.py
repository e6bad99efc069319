"""Suite-wide fixtures."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _cpu_affinity() -> Iterator[None]:
    """A test that runs ``hil run`` in this process (``hil.cli.main``) has it pin this process to the loop's CPU
    (``hil.timing.pin_loop``). The tests after it, and the processes they start, must not inherit that: a later
    wall-clock run would find one CPU for its loop, emulator and log writer (seen: 5,999 of 6,000 cycles missed)."""
    cpus = os.sched_getaffinity(0)
    yield
    if os.sched_getaffinity(0) != cpus:
        os.sched_setaffinity(0, cpus)


@pytest.fixture(autouse=True, scope="session")
def _certificate_store(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """``hil run`` keeps the P of each certified gain (``hil.run.certificates``): the suite's in a directory of its
    own, never the user's cache (inherited by the ``hil run`` processes the tests start)."""
    old = os.environ.get("HIL_CACHE_DIR")
    os.environ["HIL_CACHE_DIR"] = str(tmp_path_factory.mktemp("hil-cache"))
    yield
    if old is None:
        os.environ.pop("HIL_CACHE_DIR", None)
    else:
        os.environ["HIL_CACHE_DIR"] = old
