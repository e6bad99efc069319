"""Disk space of a run's logs: what a run will write, whether it fits, and the watch that stops it before it does not.

Rates are bytes per cycle measured on ``configs/paper.yaml`` at 1 kHz in lockstep (docs/guide/long-runs.md): the
run log (zstd MCAP: /hil/cycle JSON, /hil/columns, five frames a cycle, events) grows with the number of
observers, the truth log does not, and the candump export (text) is one line per frame. Compression depends on the
signals, so the check keeps a margin (:data:`MARGIN`) and the writer process watches the real free space
(:class:`DiskWatch`) as it goes. After the run ``hil run`` rewrites the truth log onto the run log's cycles
(``hil.log.truthsync``): a copy of it (of its largest part, when split) is needed for a moment besides.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the writer processes import this module for DiskWatch alone
    from hil.config import Config

# Bytes per cycle, measured over 10 s lockstep runs of configs/paper.yaml (log format 3) with 1, 2 and 4 observers:
# run log 569, 657, 800 B a cycle; truth log (with hil run's /plant/observer_err) 184, 197, 225; candump 45.5 B a
# frame, 5.1 frames a cycle (SYNC, two TPDO1, two RPDO1, heartbeats). Least squares: base + per observer.
RUN_LOG_BASE = 497.0
RUN_LOG_PER_OBSERVER = 76.0
TRUTH_LOG_BASE = 170.0
TRUTH_LOG_PER_OBSERVER = 14.0
CANDUMP_PER_FRAME = 45.5
FRAMES_PER_CYCLE = 5.1
# An accelerometer on the bus (configs/accelerometer.yaml against paper.yaml, 4 observers each, 10 s): its TPDO a
# cycle and the cycle's y and encoder ω̇ columns, 886 against 798 B a cycle of run log; one frame more a cycle.
RUN_LOG_PER_ACCELEROMETER = 88.0
MARGIN = 1.25  # the estimate must fit this many times over (besides log.min_free) …
TIGHT = 2.0  # … and a warning when it does not fit this many times over
WATCH_INTERVAL = 0.05  # s between two looks of the writer at the free space (a statvfs: µs); a lockstep run
# writes ~3 MB a second, so a look every 0.5 s let a 4 MB log.min_free be crossed by 3 MB before the stop
UNBOUNDED_AT_LEAST = 10.0  # s of logs an unbounded run must find room for (else it is refused)


def run_log_bytes_per_cycle(cfg: Config) -> float:
    """Estimated run-log bytes per cycle (compressed, indexes included)."""
    sensor = RUN_LOG_PER_ACCELEROMETER if cfg.sensors.accelerometer is not None else 0.0
    return RUN_LOG_BASE + RUN_LOG_PER_OBSERVER * len(cfg.observer.run) + sensor


def frames_per_cycle(cfg: Config) -> float:
    """CAN frames a cycle on the bus: SYNC, two TPDO1, two RPDO1, heartbeats, and the accelerometer's TPDO."""
    return FRAMES_PER_CYCLE + (cfg.sensors.accelerometer is not None)


def truth_log_bytes_per_cycle(cfg: Config) -> float:
    """Estimated truth-log bytes per cycle (the emulator's records and, after the run, the observers' errors)."""
    return TRUTH_LOG_BASE + TRUTH_LOG_PER_OBSERVER * len(cfg.observer.run)


def split_cycles(cfg: Config) -> int:
    """Cycles per part of a split log (0: one file). A size is turned into cycles by the run-log estimate, so that
    the truth log, written by another process, splits at the same cycles."""
    if cfg.log.split_time > 0:
        return max(1, round(cfg.log.split_time * cfg.loop.rate))
    if cfg.log.split_size > 0:
        return max(1, math.floor(cfg.log.split_size / run_log_bytes_per_cycle(cfg)))
    return 0


@dataclass(frozen=True, slots=True)
class Target:
    """A file the run writes: where, what, how many bytes per second of run, and bytes needed for a while besides."""

    path: Path
    what: str
    rate: float  # bytes per second of run
    transient: float = 0.0  # bytes (the copy hil.log.truthsync writes of a truth log, or of one part, after the run)


def targets(cfg: Config, log: Path | None, truth: bool, candump: Path | None) -> list[Target]:
    """The files of a run and their estimated growth (bytes per second of run)."""
    out = []
    if log is not None:
        out.append(Target(log, "run log", run_log_bytes_per_cycle(cfg) * cfg.loop.rate))
        if truth:
            rate = truth_log_bytes_per_cycle(cfg) * cfg.loop.rate
            n = split_cycles(cfg)
            part = n / cfg.loop.rate if n else cfg.loop.duration  # the largest file aligned at the end
            out.append(Target(log, "truth log", rate, rate * part if math.isfinite(part) else 0.0))
    if candump is not None:
        out.append(Target(candump, "candump", CANDUMP_PER_FRAME * frames_per_cycle(cfg) * cfg.loop.rate))
    return out


@dataclass(frozen=True, slots=True)
class Verdict:
    """One filesystem: what the run writes there against its free space."""

    directory: Path
    what: str  # "run log + truth log"
    rate: float  # bytes/s
    need: float  # bytes (inf for an unbounded run), transient ones included
    free: float  # bytes
    min_free: float  # bytes kept free (log.min_free)
    transient: float = 0.0  # bytes of need that are freed again after the run

    @property
    def fits(self) -> bool:
        if math.isinf(self.need):
            return self.free > self.min_free + self.transient + self.rate * UNBOUNDED_AT_LEAST
        return self.need * MARGIN + self.min_free <= self.free

    @property
    def tight(self) -> bool:
        return not math.isinf(self.need) and self.need * TIGHT + self.min_free > self.free

    @property
    def lasts(self) -> float:
        """Seconds of run until the free space reaches ``min_free``."""
        return max(0.0, self.free - self.min_free - self.transient) / self.rate if self.rate > 0 else math.inf

    def line(self) -> str:
        """One line with both figures."""
        where = f"{self.what} in {self.directory}"
        if math.isinf(self.need):
            return (f"{where}: {mb(self.free)} free, {mb(self.rate * 3600)} an hour: the disk lasts about "
                    f"{duration(self.lasts)} (the run stops itself with {mb(self.min_free)} left, log.min_free)")
        return (f"{where}: the run writes about {mb(self.need)}, {mb(self.free)} free (needs {MARGIN:g}x the estimate "
                f"+ log.min_free {mb(self.min_free)})")


def check(targets_: Sequence[Target], seconds: float, min_free: float) -> list[Verdict]:
    """A verdict per filesystem the run writes to (files on one filesystem add up)."""
    groups: dict[int, list[Target]] = {}
    dirs: dict[int, Path] = {}
    for t in targets_:
        d = _directory(t.path)
        dev = os.stat(d).st_dev
        groups.setdefault(dev, []).append(t)
        dirs.setdefault(dev, d)
    out = []
    for dev, ts in groups.items():
        rate = sum(t.rate for t in ts)
        transient = sum(t.transient for t in ts)
        need = math.inf if math.isinf(seconds) else rate * seconds + transient
        out.append(Verdict(dirs[dev], " + ".join(t.what for t in ts), rate, need,
                           float(shutil.disk_usage(dirs[dev]).free), min_free, transient))
    return out


def _directory(path: Path) -> Path:
    d = Path(path).absolute().parent
    while not d.exists() and d != d.parent:
        d = d.parent
    return d


def mb(n: float) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


def duration(s: float) -> str:
    if math.isinf(s):
        return "for ever"
    if s >= 3600:
        return f"{s / 3600:.1f} h"
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


class DiskWatch:
    """The writer process's look at the free space of its file's filesystem, at most every :data:`WATCH_INTERVAL`.

    :meth:`low` returns a message once (the first time the free space is below ``min_free``), else "".
    """

    def __init__(self, path: Path, min_free: float) -> None:
        self.directory = _directory(path)
        self.min_free = float(min_free)
        self._next = 0.0
        self._said = not self.min_free > 0

    def low(self) -> str:
        if self._said:
            return ""
        now = time.monotonic()
        if now < self._next:
            return ""
        self._next = now + WATCH_INTERVAL
        try:
            free = shutil.disk_usage(self.directory).free
        except OSError:
            return ""
        if free >= self.min_free:
            return ""
        self._said = True
        return (f"{self.directory}: {mb(free)} free, below log.min_free {mb(self.min_free)}: "
                "stopping before the disk is full")
