"""Waiting for absolute deadlines on the monotonic clock, with a configurable strategy.

On this VM (REFERENCE.md §4) plain sleeping wakes up to milliseconds late in the tail; sleeping to
``deadline − margin`` then spinning trims the typical lateness; spinning alone gives ~10 µs at 100 % of a core.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from hil.config import CpuPin, LoopConfig, WaitStrategy
from observer.errors import ConfigError

PR_SET_TIMERSLACK = 29


@dataclass(frozen=True, slots=True)
class RunClock:
    """The one clock of a run: epoch time [ns] = monotonic time [ns] + ``offset_ns``.

    .. math:: t_\\mathrm{epoch} = w_0 + (m - m_0) = m + \\underbrace{(w_0 - m_0)}_{\\texttt{offset\\_ns}}

    with one wall-clock reading :math:`w_0` at the start of the run and the monotonic reading :math:`m_0` right
    after it. Every MCAP ``log_time`` (run log, truth log, live view) and every candump timestamp of the run is
    :meth:`epoch_ns` of a monotonic time, so the files line up on one axis and never step (NTP may step the wall
    clock during a run; the monotonic clock never steps). Processes of one run share ``offset_ns`` (``sim-plant
    --clock-offset-ns``): CLOCK_MONOTONIC is one clock for the whole machine.
    """

    offset_ns: int
    monotonic: Callable[[], int] = time.monotonic_ns  # the run's time source (tests give their own)

    @classmethod
    def start(cls) -> RunClock:
        """A clock for a new run: the wall clock read once, now."""
        wall = time.time_ns()
        return cls(wall - time.monotonic_ns())

    def now(self) -> int:
        """Monotonic time [ns] of the run's time source (what the loop and the logs' records carry)."""
        return self.monotonic()

    def epoch_ns(self, monotonic_ns: int) -> int:
        """The epoch time [ns] of a monotonic time of this run."""
        return monotonic_ns + self.offset_ns


def reduce_timer_slack() -> bool:
    """Ask Linux for 1 ns timer slack (``prctl(PR_SET_TIMERSLACK, 1)``): sleeps end closer to their deadline."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        return int(libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def wait_until(deadline_ns: int, strategy: WaitStrategy, spin_margin_ns: int) -> int:
    """Block until ``time.monotonic_ns() >= deadline_ns``; return the wake-up time [ns].

    Returns at once when the deadline has passed (the caller counts the lateness).
    """
    now = time.monotonic_ns()
    if strategy is not WaitStrategy.SPIN:
        target = deadline_ns - (spin_margin_ns if strategy is WaitStrategy.SLEEP_SPIN else 0)
        if target > now:
            time.sleep((target - now) * 1e-9)
            now = time.monotonic_ns()
    while now < deadline_ns:
        now = time.monotonic_ns()
    return now


GIL_SWITCH_INTERVAL = 1e-4  # s


def prefer_the_loop_thread() -> None:
    """Real-time tuning of the loop's process: 1 ns timer slack, and a 100 µs GIL switch interval.

    The log writers are processes now (``hil.log.pipe``), but any thread of the process (one started by a library,
    or the emulator's thread in an in-process test) would otherwise hold the GIL for up to
    ``sys.getswitchinterval()`` (5 ms by default) while the loop thread waits; 100 µs bounds that.
    """
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    reduce_timer_slack()


def realtime_loop(loop: LoopConfig) -> str:
    """SCHED_FIFO at ``loop.rt_priority`` for this process (0: nothing), reset for the processes it starts later
    (``SCHED_RESET_ON_FORK``: log writers, emulator). On a machine shared with other work a normal-priority loop is
    preempted for milliseconds; a FIFO one that sleeps to its deadline (never ``spin``: RT throttling) is not.

    Returns why the kernel refused (e.g. not root), or "" — the run then goes on at normal priority, as the
    emulator's does (a refusal is a fact of the machine, not bad input).
    """
    if not loop.rt_priority:
        return ""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(loop.rt_priority))
    except OSError as exc:
        return f"loop.rt_priority: SCHED_FIFO {loop.rt_priority} refused ({exc.strerror or exc}); normal scheduling"
    return ""


PM_QOS_DEVICE = "/dev/cpu_dma_latency"


class CpuLatencyRequest:
    """A PM QoS request: while it is held no CPU sleeps in an idle state slower to wake than ``latency`` [s].

    Writing the latency in µs (a native int32) to ``/dev/cpu_dma_latency`` and keeping the file open asks the cpuidle
    governor for that bound; closing the file ends the request (as cyclictest and tuned's *latency-performance* do).
    On this VM (cpuidle driver haltpoll: states POLL, 0 µs, and halt, 1 µs) 0 µs keeps an idle vCPU polling instead
    of halting, so the SYNC and the loop's deadline find it awake instead of waiting for the host to run it again
    (REFERENCE.md §4: "idle vCPUs wake late"); measured in bench/realtime.py. Costs the idle time of the CPUs.

    Parameters
    ----------
    latency : float or None
        The bound [s]; None asks nothing.
    device : str
        The PM QoS file (tests give their own).
    """

    def __init__(self, latency: float | None, device: str = PM_QOS_DEVICE) -> None:
        self.latency = latency
        self.device = device
        self._fd: int | None = None
        self.refused = ""  # why the request could not be made (held: "")

    def __enter__(self) -> CpuLatencyRequest:
        if self.latency is not None:
            try:
                fd = os.open(self.device, os.O_WRONLY)
            except OSError as exc:
                self.refused = f"loop.cpu_latency: {self.device}: {exc.strerror or exc}; the CPUs may idle deeply"
                return self
            try:
                os.write(fd, round(self.latency * 1e6).to_bytes(4, sys.byteorder, signed=True))
            except OSError as exc:
                os.close(fd)
                self.refused = f"loop.cpu_latency: {self.device}: {exc.strerror or exc}; the CPUs may idle deeply"
                return self
            self._fd = fd
        return self

    @property
    def held(self) -> bool:
        return self._fd is not None

    def close(self) -> None:
        """End the request (safe to call twice)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __exit__(self, *exc: object) -> None:
        self.close()


def pin_loop(loop: LoopConfig) -> frozenset[int] | None:
    """Pin this process to its CPU (``loop.cpu``); return the CPUs its helper processes are to use (None: any).

    On 2 cores the loop, the emulator and the log writer otherwise meet on one core now and then: measured
    (10 s at 1 kHz, spin, logging on) p99 lateness 86 µs and 190 held-over TPDOs unpinned, 15 µs and 16 pinned.
    Raises :class:`ConfigError` for a CPU this process may not use.
    """
    allowed = frozenset(os.sched_getaffinity(0))
    if loop.pin is CpuPin.NONE or (loop.pin is CpuPin.AUTO and len(allowed) < 2):
        return None
    cpu = max(allowed) if loop.pin is CpuPin.AUTO else loop.cpu
    if cpu not in allowed:
        raise ConfigError(f"loop.cpu: CPU {cpu} is not available to this process (it may use "
                          f"{', '.join(map(str, sorted(allowed)))})")
    os.sched_setaffinity(0, {cpu})
    return (allowed - {cpu}) or None


def place(pid: int, cpus: frozenset[int] | None) -> None:
    """Restrict a helper process (a log writer) to ``cpus`` (None: leave it); it may have exited already. (The
    emulator gets its CPUs before exec: :mod:`hil.run.emulate`.)"""
    if cpus:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(pid, cpus)


def freeze_the_heap() -> None:
    """Move every object built so far (numpy, scipy, cvxpy, the configuration …) out of the cyclic collector's
    reach: a full collection of them stalls a deadline loop for milliseconds, and the loop itself makes little
    cyclic garbage. Call once per process, after the imports and before the loop (``hil run``, ``sim-plant``)."""
    gc.collect()
    gc.freeze()
