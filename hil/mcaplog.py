"""The run log: an indexed, zstd-compressed MCAP file written by a child process, never by the control loop.

The producer (the loop) calls :meth:`RunLog.cycle`, :meth:`RunLog.frame` and :meth:`RunLog.event`: each packs one
binary record (``hil.logwire``, ≈ 1 µs) into a buffer; :meth:`RunLog.cycle` (the last call of a cycle) and
:meth:`RunLog.event` hand the buffer to the writer process (``hil.logproc``) with one non-blocking ``write`` on a
pipe of up to 1 MiB. Nothing blocks: what the pipe cannot take waits in the buffer (up to the pipe's size again),
and beyond that the new record is dropped and counted — events have a reserve of their own, so a fault is still
recorded while cycles are being dropped, and a DROPPED event says how many went. The writer process does the JSON
and the MCAP work on the other core, off this process's GIL (see ``hil.logproc`` for why and for what a crash
leaves behind).

A write error in the writer process (disk full …) ends it; the next hand-over fails, :attr:`RunLog.failed` is
set to the writer's message (the loop checks it each cycle) and :meth:`close` raises it; the run never crashes.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import struct
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import can

from hil import logwire
from hil.logproc import LOG_FORMAT
from hil.schemas import (
    CYCLE_HEAD,
    META_HOST,
    META_LOG,
    META_SUMMARY,
    META_VERSIONS,
    EventKind,
    config_metadata,
    cycle_fields,
    host,
    versions,
)
from observer.errors import LogError

__all__ = ["LOG_FORMAT", "EventKind", "FrameLike", "NullLog", "RunLog", "config_metadata", "host", "versions"]


class FrameLike(Protocol):
    """A frame as the CAN master records it (structural: ``drivers`` never imports ``hil``)."""

    @property
    def arbitration_id(self) -> int: ...
    @property
    def dlc(self) -> int: ...
    @property
    def data(self) -> bytes: ...
    @property
    def bus_timestamp(self) -> float: ...


_N_HEAD = len(CYCLE_HEAD)
_CYCLES, _FRAMES, _EVENTS = 0, 1, 2
_PIPE_MAX = 1 << 20  # F_SETPIPE_SZ beyond /proc/sys/fs/pipe-max-size (1 MiB by default) needs privileges
_F_SETPIPE_SZ = 1031
_EVENT_RESERVE = 64 * 1024  # bytes of buffer beyond the limit that only events may use
_HANDOVER = 16 * 1024  # hand the buffer over at this size even between cycles (frames before the first cycle)
_START_TIMEOUT = 30.0  # s for the writer process to open the file (a loaded CI machine starts Python slowly)


class RunLog:
    """Writer of one run log (context manager; :meth:`close` is idempotent).

    Parameters
    ----------
    path : Path
        The MCAP file. Refused if it exists, unless ``overwrite``; if opening fails nothing is left behind.
    observers : sequence of str
        Observer names: /hil/cycle gets ``<name>_theta_l``, ``_omega_l``, ``_theta_m``, ``_omega_m`` for each.
    metadata : mapping name → (mapping str → str)
        Metadata records written at open (the resolved configuration, observer gains and certificate, …).
        ``versions``, ``host`` and ``log`` are added here; ``summary`` at close.
    extra_fields : sequence of str
        More numeric /hil/cycle fields, after ``late_us``, ``compute_us``.
    t0_ns : int, optional
        Epoch of the ``t`` fields of frames and events, t = (t_ns − t0_ns)·1e-9 s; default: now.
    chunk_size : int
        Uncompressed bytes after which the writer closes a chunk (64 KiB: ≈ 26 chunks a second at 1 kHz).
    flush_interval : float
        Also close the chunk when its oldest message is this old [s]: the most a crash of the writer loses.
    queue_size : int
        Capacity in items (≈ 256 bytes each) of the pipe and, again, of the producer's buffer; beyond it items
        are dropped and counted.
    overwrite : bool
        Replace an existing file.
    """

    def __init__(self, path: Path, observers: Sequence[str], metadata: Mapping[str, Mapping[str, str]], *,
                 extra_fields: Sequence[str] = (), t0_ns: int | None = None, chunk_size: int = 64 * 1024,
                 flush_interval: float = 0.5, queue_size: int = 65536, overwrite: bool = False) -> None:
        self.path = Path(path)
        if chunk_size < 1024 or queue_size < 1 or not flush_interval > 0:
            raise LogError(f"{self.path}: need chunk_size >= 1024, queue_size >= 1, flush_interval > 0")
        try:
            self.fields = cycle_fields(observers, extra_fields)
        except ValueError as exc:
            raise LogError(f"{self.path}: {exc}") from None
        meta = _check_metadata(self.path, metadata)
        self.observers = tuple(observers)
        self.t0_ns = time.monotonic_ns() if t0_ns is None else int(t0_ns)
        self._n_obs = len(self.observers)
        self._n_extra = len(tuple(extra_fields))
        self._layout = logwire.cycle_struct(self.fields)
        self._limit = min(_PIPE_MAX, max(4096, 256 * int(queue_size)))
        self._buf = bytearray()
        self._dropped = [0, 0, 0]
        self._reported_drops = 0
        self.error: LogError | None = None
        self.chunk_close_ns: tuple[int, ...] = ()  # durations of the writer's chunk closes, after close()
        self._closed = False
        vers = versions()
        header = {"path": str(self.path.absolute()), "overwrite": bool(overwrite), "observers": list(self.observers),
                  "fields": list(self.fields), "t0_ns": self.t0_ns, "chunk_size": int(chunk_size),
                  "flush_interval": float(flush_interval), "queue_size": int(queue_size),
                  "library": f"elastic-joint-hil {vers['elastic-joint-hil']}",
                  "metadata": {META_VERSIONS: vers, META_HOST: host(), **meta}}
        self._proc = self._start(header)

    # ---------------------------------------------------------------- producer side (the loop thread)

    @property
    def dropped(self) -> int:
        """Items dropped so far because the writer could not keep up or had failed."""
        return sum(self._dropped)

    @property
    def failed(self) -> LogError | None:
        """The writer's error (truthy) once writing has failed, else None: check it each cycle."""
        return self.error

    @property
    def queued(self) -> int:
        """Bytes waiting in the producer's buffer (the pipe could not take them yet)."""
        return len(self._buf)

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        """Log one /hil/cycle record and hand this cycle's records to the writer (never blocks).

        Parameters
        ----------
        t_ns : int
            Log time [ns, monotonic] (e.g. the SYNC time of the cycle).
        head : sequence of float
            The values of ``CYCLE_HEAD``: cycle, t, counts_m, counts_l, theta_m, theta_l, acc_l, reference,
            tau_cmd, tau_actual (cycle and the counts are ints).
        estimates : sequence
            One estimate per observer, in the order given at open: an object with attributes ``theta_l``,
            ``omega_l``, ``theta_m``, ``omega_m`` or a 4-sequence in that order.
        late_ns, compute_ns : int
            Wake lateness and compute time [ns]; logged as ``late_us``, ``compute_us``.
        extra : sequence of float
            The values of the ``extra_fields`` given at open.

        Raises :class:`LogError` if a length or a type does not match what was declared at open.
        """
        if len(head) != _N_HEAD or len(estimates) != self._n_obs or len(extra) != self._n_extra:
            raise LogError(f"{self.path}: a cycle record needs {_N_HEAD} head values, {self._n_obs} estimates and "
                           f"{self._n_extra} extra values, got {len(head)}, {len(estimates)}, {len(extra)}")
        values = list(head)
        for e in estimates:
            if hasattr(e, "theta_l"):
                values += (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
            else:
                th_l, w_l, th_m, w_m = e
                values += (th_l, w_l, th_m, w_m)
        values += (late_ns * 1e-3, compute_ns * 1e-3)
        values += extra
        try:
            rec = logwire.make_cycle(self._layout, t_ns, values)
        except struct.error as exc:
            raise LogError(f"{self.path}: a cycle record does not fit its fields: {exc}") from None
        self._add(rec, _CYCLES)
        self._handover()

    def frame(self, t_ns: int, msg: can.Message | FrameLike, rx: bool) -> None:
        """Log one /can/frames record (handed over with the cycle's record).

        ``msg`` is a ``can.Message`` (its ``timestamp`` is logged as ``bus_timestamp``) or any object with
        ``arbitration_id``, ``dlc``, ``data`` and ``bus_timestamp`` (e.g. ``drivers.monitor.FrameRecord``).
        """
        ts = msg.bus_timestamp if hasattr(msg, "bus_timestamp") else msg.timestamp
        self._add(logwire.make_frame(t_ns, float(ts), int(msg.arbitration_id), int(msg.dlc), bytes(msg.data),
                                     bool(rx)), _FRAMES)
        if len(self._buf) >= _HANDOVER:
            self._handover()

    def event(self, t_ns: int, kind: EventKind, message: str) -> None:
        """Log one /hil/events record and hand it over (events may use a reserve beyond the buffer's size)."""
        self._add(logwire.make_event(t_ns, EventKind(kind), str(message)), _EVENTS)
        self._handover()

    def check(self) -> None:
        """Raise the writer's :class:`LogError` if it has failed."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Hand over what is left and CLOSE, wait for the writer to finish the file (summary, index), reap it.

        Idempotent. Raises the writer's :class:`LogError` (once) if writing failed.
        """
        if self._closed:
            return
        self._closed = True
        proc = self._proc
        if self.error is None:
            counts = {"cycles": self._dropped[_CYCLES], "frames": self._dropped[_FRAMES],
                      "events": self._dropped[_EVENTS]}
            if self.dropped != self._reported_drops:
                self._report_drops()
            self._buf += logwire.make_close(counts)
            stdin = proc.stdin
            assert stdin is not None
            try:
                os.set_blocking(stdin.fileno(), True)  # at close, waiting for the writer is the point
                stdin.write(bytes(self._buf))
                self._buf.clear()
                stdin.close()
            except OSError:
                pass  # the writer is gone: its status line says why
        with contextlib.suppress(OSError):
            if proc.stdin is not None:
                proc.stdin.close()
        status = self._status_line()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        if status.startswith("done ") and self.error is None:
            with contextlib.suppress(ValueError):
                self.chunk_close_ns = tuple(json.loads(status[5:]).get("chunk_close_ns", ()))
        elif self.error is None:
            self.error = LogError(status[6:] if status.startswith("error ") else
                                  f"{self.path}: the log writer ended with code {proc.returncode}")
        if self.error is not None:
            raise self.error

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.close()
        except LogError:
            if exc is None:
                raise  # do not mask the exception already on its way out

    # ---------------------------------------------------------------- internals

    def _add(self, rec: bytes, kind: int) -> None:
        limit = self._limit + (_EVENT_RESERVE if kind == _EVENTS else 0)
        if self.error is not None or self._closed or len(self._buf) + len(rec) > limit:
            self._dropped[kind] += 1
            return
        self._buf += rec

    def _handover(self) -> None:
        """One non-blocking write of the buffer; what the pipe does not take stays (a record may be split)."""
        if self.error is not None or not self._buf:
            return
        if self.dropped != self._reported_drops and len(self._buf) < self._limit // 2:
            self._report_drops()  # once the writer has caught up again: one event, not one per dropped item
        stdin = self._proc.stdin
        assert stdin is not None
        try:
            n = os.write(stdin.fileno(), self._buf)
        except BlockingIOError:
            return
        except OSError:  # EPIPE: the writer ended (a write error): say what it said
            self._buf.clear()
            status = self._status_line()
            self.error = LogError(status[6:] if status.startswith("error ") else
                                  f"{self.path}: the log writer ended unexpectedly")
            return
        del self._buf[:n]

    def _report_drops(self) -> None:
        self._reported_drops = self.dropped
        self._buf += logwire.make_event(time.monotonic_ns(), EventKind.DROPPED,
                                        f"{self._reported_drops} log items dropped so far")

    def _status_line(self) -> str:
        out = self._proc.stdout
        if out is None:
            return ""
        try:
            return out.readline().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            return ""

    def _start(self, header: dict[str, Any]) -> subprocess.Popen[bytes]:
        """Start the writer process, send the header, wait for it to open the file (errors raised here)."""
        proc = subprocess.Popen([sys.executable, "-m", "hil.logproc"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                cwd=Path(__file__).resolve().parent.parent, close_fds=True,
                                start_new_session=True)  # a Ctrl-C to the terminal's group is the loop's to handle
        assert proc.stdin is not None and proc.stdout is not None
        data = json.dumps(header).encode()
        try:
            proc.stdin.write(struct.pack("<I", len(data)) + data)
            proc.stdin.flush()
        except OSError:
            pass  # it died at start: its status line (or its absence) says so below
        deadline = time.monotonic() + _START_TIMEOUT
        line = ""
        while time.monotonic() < deadline:
            ready, _w, _x = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
            if ready:
                line = proc.stdout.readline().decode("utf-8", "replace").strip()
                break
        if line != "ok":
            with contextlib.suppress(OSError):
                proc.stdin.close()
            if not line:
                proc.kill()
            proc.wait()
            proc.stdout.close()
            raise LogError(line[6:] if line.startswith("error ") else
                           f"{self.path}: the log writer did not start (exit code {proc.returncode})")
        fd = proc.stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, _F_SETPIPE_SZ, self._limit)
        os.set_blocking(fd, False)
        return proc


def _check_metadata(path: Path, metadata: Mapping[str, Mapping[str, str]]) -> dict[str, dict[str, str]]:
    out = {}
    for name, record in metadata.items():
        if name in (META_LOG, META_VERSIONS, META_HOST, META_SUMMARY):
            raise LogError(f"{path}: metadata record name {name!r} is reserved")
        bad = [k for k, v in record.items() if not (isinstance(k, str) and isinstance(v, str))]
        if bad:
            raise LogError(f"{path}: metadata {name!r}: key {bad[0]!r}: keys and values must be str")
        out[name] = dict(record)
    return out


class NullLog:
    """The run log switched off (``hil run --no-log``, to measure what logging costs the loop): accepts and drops."""

    failed: LogError | None = None
    error: LogError | None = None
    dropped = 0

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        pass

    def frame(self, t_ns: int, msg: Any, rx: bool) -> None:
        pass

    def event(self, t_ns: int, kind: EventKind, message: str) -> None:
        pass

    def close(self) -> None:
        pass
