"""The study on Dask: a ``distributed.LocalCluster`` of single-threaded worker processes (one per core unless told),
or the cluster whose scheduler the user names; one task per case, rows written as the cases finish.

Every case is a task of :func:`hil.study.worker.run_case` (the case carries its configurations, so a remote
worker needs the project installed but none of the client's files). A worker that dies takes its case with it:
the row then records the error Dask gives. SIGINT / SIGTERM stop the study between two rows: the unfinished
cases are cancelled, the finished ones are on disk and ``--resume`` runs the rest.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, TextIO

from hil.run.signals import SignalGuard, StopRequested
from hil.study.cases import Case
from hil.study.results import ResultsFile
from hil.study.worker import Row, rmse_columns, run_case, warm_up
from observer.errors import ConfigError, HilError

_LOOPBACK_ANY_PORT = "127.0.0.1:0"

# A case holds its worker's CPU for its whole run, and a worker's own housekeeping takes the GIL from it: the
# statistical profiler walks the case's stack every 10 ms, the event-loop health check runs every 20 ms and the
# system monitor every 0.5 s. At Dask's defaults a 5 s lockstep run took a median 0.58 s on a worker against 0.49 s in
# a plain process; with these, 0.49 s (docs/guide/studies.md). Only the clusters a study starts get them.
QUIET_WORKERS: dict[str, object] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1 s",
    "distributed.admin.tick.limit": "1 h",  # a 1 s tick is no health check: do not report it as one
    "distributed.admin.system-monitor.interval": "10 s",
}


class StudyError(HilError, RuntimeError):
    """The study could not run: no cluster, or no worker for its cases."""


def default_workers() -> int:
    """One worker per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class Cluster:
    """The Dask client of a study (context manager, :meth:`close` idempotent): on a ``LocalCluster`` of
    ``workers`` single-threaded processes bound to 127.0.0.1, or on the cluster at ``scheduler``."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None, timeout: float = 30.0) -> None:
        import dask.config
        from distributed import Client, LocalCluster

        self._cluster: Any = None
        self.client: Any = None
        if scheduler is not None and workers is not None:
            raise ConfigError("--workers: the cluster at --scheduler has its own workers")
        if workers is not None and workers < 1:
            raise ConfigError(f"--workers: must be >= 1, got {workers}")
        try:
            if scheduler is None:
                # Dask serves HTTP (health, metrics) on the scheduler and every worker even without a dashboard,
                # the scheduler on port 8787 first: here on 127.0.0.1, a free port each.
                with dask.config.set(QUIET_WORKERS):  # the nannies pass it on to the workers they spawn
                    self._cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                                 processes=True, host="127.0.0.1",
                                                 dashboard_address=_LOOPBACK_ANY_PORT,
                                                 worker_dashboard_address=_LOOPBACK_ANY_PORT,
                                                 silence_logs=logging.CRITICAL)  # a case's errors are in its row
                self.client = Client(self._cluster, timeout=timeout)
            else:
                self.client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            self.close()
            where = f"the scheduler at {scheduler}" if scheduler else "a local cluster"
            raise StudyError(f"cannot reach {where}: {exc}") from None

    @property
    def address(self) -> str:
        return str(self.client.scheduler.address)

    def workers(self) -> list[str]:
        return sorted(self.client.scheduler_info()["workers"])

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class Progress:
    """A progress bar on the terminal (``stream`` a TTY; elsewhere silent): cases done, failed, time, estimate."""

    def __init__(self, total: int, done: int = 0, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.total, self.done, self.failed = total, done, 0
        self._start_done = done
        self._stream = stream
        self._width = width
        self._t0 = time.monotonic()
        self.enabled = stream.isatty()

    def start(self) -> None:
        """The cases start now (the clock of the estimate; the workers' warm-up is not a case)."""
        self._t0 = time.monotonic()
        self.draw()

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        self.draw()

    def draw(self) -> None:
        if not self.enabled:
            return
        fill = round(self._width * self.done / self.total) if self.total else self._width
        elapsed = time.monotonic() - self._t0
        ran = self.done - self._start_done
        eta = elapsed / ran * (self.total - self.done) if ran else float("nan")
        eta_text = f"{eta:5.0f} s left" if ran else "     ... left"
        self._stream.write(f"\rhil study [{'#' * fill}{'.' * (self._width - fill)}] {self.done}/{self.total} cases, "
                           f"{self.failed} failed, {elapsed:5.0f} s, {eta_text}\x1b[K")  # erase the rest of the line
        self._stream.flush()

    def finish(self) -> None:
        if self.enabled:
            self._stream.write("\n")
            self._stream.flush()


@dataclass
class Tally:
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    stopped: int | None = None  # the signal that stopped the study


def lost_row(case: Case, exc: BaseException) -> Row:
    """The row of a case whose worker never returned one (it died, or Dask could not run the task)."""
    row: Row = {"case": case.name, **dict(case.values)}
    row.update(dict.fromkeys(rmse_columns(case.observed.observer.run)))
    row.update(certified=None, seconds=None, worker="", error=" ".join(f"{type(exc).__name__}: {exc}".split()))
    return row


def run_cases(cluster: Cluster, cases: Sequence[Case], results: ResultsFile, progress: Progress | None = None,
              on_row: Callable[[Row], None] | None = None, warm: bool = True) -> Tally:
    """Run ``cases`` on the cluster, writing each row as it comes; stops between rows on SIGINT / SIGTERM."""
    from distributed import as_completed

    tally = Tally()
    if not cases:
        return tally
    client = cluster.client
    if not cluster.workers():
        raise StudyError(f"the cluster at {cluster.address} has no workers")
    if warm:  # every worker compiles its kernels before its first case is timed
        client.run(warm_up, cases[0])
    if progress is not None:
        progress.start()
    t0 = time.perf_counter()
    futures = {client.submit(run_case, c, key=f"hil-study-{c.name}-{os.getpid()}-{time.monotonic_ns()}",
                             pure=False): c for c in cases}
    pending = as_completed(futures)
    with SignalGuard() as guard:
        try:
            while guard.received is None:
                guard.raising = True  # a signal interrupts the wait for the next case, never a write
                try:
                    fut = next(pending)
                except StopIteration:
                    break
                finally:
                    guard.raising = False
                case = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # the worker died or the task failed outside run_case: still a row
                    row = lost_row(case, exc)
                fut.release()
                results.add(row)
                tally.ran += 1
                tally.failed += bool(row["error"])
                if progress is not None:
                    progress.update(bool(row["error"]))
                if on_row is not None:
                    on_row(row)
        except StopRequested:
            pass
        tally.stopped = guard.received
    if tally.stopped is not None:
        client.cancel(list(futures))
    tally.wall_s = time.perf_counter() - t0
    return tally
