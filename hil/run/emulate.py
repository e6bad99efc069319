"""``hil run --emulate``: the emulated rig as a child process on a private bus.

The child is ``sim-plant`` on ``udp_multicast`` (``hop_limit=0``: nothing leaves the machine) on a UDP port of its
own, so parallel runs cannot hear each other.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import resource
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from drivers.errors import DriveError
from hil.config import EmulatorCpu, EmulatorMode
from hil.config.faults import FaultSpec
from hil.run.signals import StopRequested
from hil.timing import RunClock

_PR_SET_PDEATHSIG = 1


def _child_setup(cpus: frozenset[int] | None) -> None:
    """In the child before exec: SIGTERM when hil dies (even by SIGKILL), none of hil's file-size limit, and the
    helpers' CPUs (``cpus``; None: hil's), which the truth log's writer it starts inherits.

    On SIGTERM the emulator lets its drives' RPDO watchdog expire (the master is gone), then closes its truth
    log. The emulator stands for the rig's hardware, so a size limit put on hil (a full log disk) is not its own.
    """
    ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() == 1:  # hil died before the prctl: nobody to serve
        os._exit(1)
    _soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (hard, hard))
    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, cpus)


def emulator_cpu(where: EmulatorCpu, mode: EmulatorMode, helpers: frozenset[int] | None) -> int | None:
    """The CPU a wall-clock emulator pins itself to once its truth log's writer runs (``emulator.cpu: loop``):
    the loop's, to which :func:`hil.timing.pin_loop` pinned this process. None: it stays on the ``helpers``.

    On the loop's CPU, above the loop (``emulator.rt_priority``), the emulator answers a SYNC the moment it is
    sent, and a host that takes that CPU away stops the SYNC and its answer alike, as a real bus would see them;
    on a CPU of its own it went silent for 7–40 ms while the loop ran (docs/guide/timing.md).
    """
    if where is not EmulatorCpu.LOOP or mode is not EmulatorMode.WALL_CLOCK or not helpers:
        return None
    return min(os.sched_getaffinity(0))


_POLL = 0.05  # s: how often the wait for "ready" looks at the cancel flag


def free_udp_port() -> int:
    """A UDP port that is free on this machine now (bound on 127.0.0.1, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class EmulatorProcess:
    """``sim-plant`` as a child process; a context manager whose ``stop()`` is safe to call twice."""

    def __init__(self, config: Path, port: int, mode: EmulatorMode, rate: float, truth_log: Path | None,
                 faults: tuple[FaultSpec, ...] = (), ready_timeout: float = 20.0,
                 cancelled: Callable[[], int | None] | None = None, cpus: frozenset[int] | None = None,
                 channel: str | None = None, clock: RunClock | None = None,
                 truth_split: int = 0, run_id: str = "", cpu: int | None = None) -> None:
        cmd = [sys.executable, "-m", "sim_plant.cli", "--config", str(config), "--interface", "udp_multicast",
               "--port", str(port), "--lockstep" if mode is EmulatorMode.LOCKSTEP else "--wall-clock",
               "--rate", repr(rate)]
        if channel is not None:
            cmd += ["--channel", channel]
        if clock is not None:
            cmd += ["--clock-offset-ns", str(clock.offset_ns)]  # one clock for the run log and the truth log
        if truth_log is not None:
            cmd += ["--truth-log", str(truth_log)]
            if truth_split > 0:  # parts cut at the run log's cycles (hil.log.split)
                cmd += ["--truth-split", str(truth_split), "--run-id", run_id]
        for f in faults:  # those of the config file the child reads itself
            cmd += ["--fault", f.text]
        if cpu is not None:
            cmd += ["--cpu", str(cpu)]
        self.truth_log = truth_log
        # Its own process group: a Ctrl-C at the terminal reaches hil first, which then stops the child in order.
        # A file, not a pipe: a chatty child can never block on it. Closed with the process object.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=self._stderr, start_new_session=True,
                                     preexec_fn=lambda: _child_setup(cpus))  # off the loop's CPU (pin_loop)
        self._wait_ready(ready_timeout, cancelled)

    def _wait_ready(self, timeout: float, cancelled: Callable[[], int | None] | None) -> None:
        assert self.proc.stdout is not None
        end = time.monotonic() + timeout
        fd = self.proc.stdout.fileno()
        buf = b""
        while time.monotonic() < end:
            if cancelled is not None and (signum := cancelled()) is not None:
                self.stop()
                raise StopRequested(signum)
            r, _, _ = select.select([fd], [], [], min(_POLL, max(0.0, end - time.monotonic())))
            if not r:
                continue
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            if b"ready" in buf:
                return
        err = self._stop_and_read_stderr()
        raise DriveError(f"emulator did not start: {err or 'no ready line within ' + str(timeout) + ' s'}")

    def _stop_and_read_stderr(self) -> str:
        self.stop()
        self._stderr.seek(0)
        text = self._stderr.read().decode(errors="replace").strip().splitlines()
        return text[-1] if text else ""

    def exit_code(self) -> int | None:
        """The child's exit code (negative: killed by that signal) once it has ended, else None."""
        return self.proc.poll()

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, wait, then SIGKILL; the child closes its truth log on SIGTERM."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
