"""The project's commands as separate processes, for the tests that need a far end of their own: ``sim-plant``
started by hand (as a user on a second terminal would) and ``hil`` itself."""

from __future__ import annotations

import selectors
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def sim_plant(cfg: Path, *options: str, cwd: Path, clean_exit: bool = False) -> Iterator[subprocess.Popen[str]]:
    """``sim-plant --config cfg [options]`` until the block ends (SIGTERM); ``clean_exit``: assert it exits 0."""
    proc = subprocess.Popen([sys.executable, "-m", "sim_plant.cli", "--config", str(cfg), *options], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=60.0), "sim-plant did not start"
        assert proc.stdout.readline().strip() == "ready"
        yield proc
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(15.0)
            if clean_exit:
                assert code == 0, proc.stderr.read() if proc.stderr else ""
        finally:
            if proc.poll() is None:
                proc.kill()


def hil(*args: str, cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    """``hil ARGS`` with no terminal (stdin closed: a confirmation cannot be typed)."""
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], cwd=cwd, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=timeout)
