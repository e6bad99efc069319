"""The run log: an indexed, zstd-compressed MCAP file written by a thread, never by the control loop.

The producer (the loop) calls :meth:`RunLog.cycle`, :meth:`RunLog.frame` and :meth:`RunLog.event`: each appends
one tuple to a bounded ``collections.deque`` (atomic under the GIL) and returns; nothing blocks, nothing is
serialised there. When the queue is full the item is dropped and counted (events have a reserve of their own,
so a fault is still recorded when cycles are being dropped). The writer thread turns tuples into JSON, adds them
to the MCAP writer and closes a chunk itself — when it holds ``chunk_size`` bytes or its oldest message is
``flush_interval`` old — and flushes the file to the OS right then, so a crash loses at most the chunk in
progress (≤ ``flush_interval``). The file is written at PATH directly and is readable after a crash up to the last
finished chunk (``hil.logread`` reads such a file streaming and reports the truncation).

A write error (disk full …) on the writer thread stops the writing, sets :attr:`RunLog.error` (the loop checks
it, or :meth:`RunLog.check`, each cycle) and is raised by :meth:`close`; it never kills the process.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol

import can
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from hil.columns import BLOCK, TOPIC_COLUMNS, ColumnBuffer, columns_schema
from hil.schemas import (
    CYCLE_HEAD,
    EVENT_SCHEMA,
    FRAME_SCHEMA,
    META_HOST,
    META_LOG,
    META_SUMMARY,
    META_VERSIONS,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    EventKind,
    config_metadata,
    cycle_fields,
    cycle_schema,
    host,
    versions,
)
from observer.errors import LogError

__all__ = ["EventKind", "FrameLike", "RunLog", "config_metadata", "host", "versions"]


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

_CYCLE, _FRAME, _EVENT, _COLUMNS = 0, 1, 2, 3
LOG_FORMAT = 2  # the "format" of the "log" metadata record; bump it when the layout of a log changes (2: /hil/columns)
_N_HEAD = len(CYCLE_HEAD)
_MESSAGE_OVERHEAD = 31  # bytes of an MCAP Message record besides its data (opcode, length, header fields)
_EVENT_RESERVE = 1024  # extra queue slots only events may use
# The writer holds the GIL while it serialises: it works in bursts of at most _BURST_NS, then sleeps _POLL, so
# the loop thread never waits for the GIL longer than one burst (or one chunk close, ≈ 0.3 ms at 64 KiB).
# Capacity ≈ 200/(200 + ~560) µs ≈ 25 % of a core (≈ 45 % with a backlog of > 1/8 of the queue); it needs
# ≈ 6–10 % at 1 kHz with 5 frames a cycle on an idle machine.
_BURST_NS = 200_000
_POLL = 0.0005
_BACKLOG_POLL = 0.00025
_IDLE_POLL = 0.002  # s: with nothing queued, wake (and take the GIL) less often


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
        Uncompressed bytes after which the writer closes a chunk. 1 s of 1 kHz data is ≈ 1.7 MB with four
        observers and five frames per cycle, so 64 KiB closes ~26 chunks a second, each ≈ 0.3 ms of work with
        the GIL held (mostly the message index; 1 MiB chunks hold it for ≈ 4 ms).
    flush_interval : float
        Also close the chunk when its oldest message is this old [s]: the most a crash loses.
    queue_size : int
        Capacity of the queue in items (cycles + frames); beyond it items are dropped and counted.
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
        self.observers = tuple(observers)
        self.t0_ns = time.monotonic_ns() if t0_ns is None else int(t0_ns)
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self._capacity = int(queue_size)
        self._n_obs = len(self.observers)
        self._n_extra = len(tuple(extra_fields))
        self._queue: collections.deque[tuple[int, int, Any]] = collections.deque()
        self._dropped = [0, 0, 0]
        self._written = [0, 0, 0, 0]
        self._columns = ColumnBuffer(self.fields)
        self._last_cycle_ns = 0
        self._chunk_closes: collections.deque[int] = collections.deque(maxlen=1 << 16)  # ns per chunk close
        self.error: LogError | None = None
        self._closed = False
        self._stop = threading.Event()
        self._fh, self._writer, self._channels = self._open(self.path, metadata, overwrite)
        self._thread = threading.Thread(target=self._run, name=f"runlog:{self.path.name}", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- producer side (the loop thread)

    @property
    def dropped(self) -> int:
        """Items dropped so far because the queue was full or the writer had failed."""
        return sum(self._dropped)

    @property
    def failed(self) -> LogError | None:
        """The writer thread's error (truthy) once writing has failed, else None: check it each cycle."""
        return self.error

    @property
    def queued(self) -> int:
        """Items waiting for the writer thread."""
        return len(self._queue)

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        """Queue one /hil/cycle record (never blocks; flattening and JSON happen on the writer thread).

        Parameters
        ----------
        t_ns : int
            Log time [ns, monotonic] (e.g. the SYNC time of the cycle).
        head : sequence of float
            The values of ``CYCLE_HEAD``: cycle, t, counts_m, counts_l, theta_m, theta_l, acc_l, reference,
            tau_cmd, tau_actual.
        estimates : sequence
            One estimate per observer, in the order given at open: an object with attributes ``theta_l``,
            ``omega_l``, ``theta_m``, ``omega_m`` or a 4-sequence in that order. Must not be mutated afterwards.
        late_ns, compute_ns : int
            Wake lateness and compute time [ns]; logged as ``late_us``, ``compute_us``.
        extra : sequence of float
            The values of the ``extra_fields`` given at open.

        Raises :class:`LogError` if a length does not match what was declared at open.
        """
        if len(head) != _N_HEAD or len(estimates) != self._n_obs or len(extra) != self._n_extra:
            raise LogError(f"{self.path}: a cycle record needs {_N_HEAD} head values, {self._n_obs} estimates and "
                           f"{self._n_extra} extra values, got {len(head)}, {len(estimates)}, {len(extra)}")
        if self.error is not None or len(self._queue) >= self._capacity:
            self._dropped[_CYCLE] += 1
            return
        self._queue.append((_CYCLE, t_ns, (head, estimates, late_ns, compute_ns, extra)))

    def frame(self, t_ns: int, msg: can.Message | FrameLike, rx: bool) -> None:
        """Queue one /can/frames record (never blocks); ``msg`` must not be modified afterwards.

        ``msg`` is a ``can.Message`` (its ``timestamp`` is logged as ``bus_timestamp``) or any object with
        ``arbitration_id``, ``dlc``, ``data`` and ``bus_timestamp`` (e.g. ``drivers.monitor.FrameRecord``).
        """
        if self.error is not None or len(self._queue) >= self._capacity:
            self._dropped[_FRAME] += 1
            return
        self._queue.append((_FRAME, t_ns, (msg, rx)))

    def event(self, t_ns: int, kind: EventKind, message: str) -> None:
        """Queue one /hil/events record (never blocks; events may use a reserve beyond the queue size)."""
        if self.error is not None or len(self._queue) >= self._capacity + _EVENT_RESERVE:
            self._dropped[_EVENT] += 1
            return
        self._queue.append((_EVENT, t_ns, (EventKind(kind), str(message))))

    def check(self) -> None:
        """Raise the writer thread's :class:`LogError` if it has failed."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Drain the queue, write the summary event and record, finish the file (index, statistics), close it.

        Idempotent. Raises the writer's :class:`LogError` (once) if writing failed.
        """
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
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

    @property
    def chunk_close_ns(self) -> tuple[int, ...]:
        """Duration of the last 65536 chunk closes [ns] (a measurement for bench/logging.py)."""
        return tuple(self._chunk_closes)

    # ---------------------------------------------------------------- opening (caller's thread)

    def _open(self, path: Path, metadata: Mapping[str, Mapping[str, str]],
              overwrite: bool) -> tuple[IO[bytes], Writer, tuple[int, int, int, int]]:
        for name, record in metadata.items():
            if name in (META_LOG, META_VERSIONS, META_HOST, META_SUMMARY):
                raise LogError(f"{path}: metadata record name {name!r} is reserved")
            bad = [k for k, v in record.items() if not (isinstance(k, str) and isinstance(v, str))]
            if bad:
                raise LogError(f"{path}: metadata {name!r}: key {bad[0]!r}: keys and values must be str")
        try:
            fh = open(path, "wb" if overwrite else "xb")  # noqa: SIM115 - owned by the writer thread
        except FileExistsError:
            raise LogError(f"{path}: exists (refusing to overwrite a log)") from None
        except OSError as exc:
            raise LogError(f"{path}: cannot create: {exc.strerror or exc}") from None
        try:
            # The writer never closes chunks on its own (chunk_size huge): _run does, so that it can flush.
            writer = Writer(fh, chunk_size=1 << 40, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
            vers = versions()
            writer.start(profile="", library=f"elastic-joint-hil {vers['elastic-joint-hil']}")
            ids = []
            for topic, title, schema in ((TOPIC_CYCLE, "hil.Cycle", cycle_schema(self.fields)),
                                         (TOPIC_FRAMES, "hil.CanFrame", FRAME_SCHEMA),
                                         (TOPIC_EVENTS, "hil.Event", EVENT_SCHEMA),
                                         (TOPIC_COLUMNS, "hil.CycleColumns", columns_schema(self.fields))):
                sid = writer.register_schema(title, SchemaEncoding.JSONSchema, schema)
                ids.append(writer.register_channel(topic, MessageEncoding.JSON, sid))
            writer.add_metadata(META_LOG, {
                "format": str(LOG_FORMAT), "fields": ",".join(self.fields), "observers": ",".join(self.observers),
                "column_block": str(BLOCK),
                "t0_ns": str(self.t0_ns), "chunk_size": str(self.chunk_size),
                "flush_interval": repr(self.flush_interval), "queue_size": str(self._capacity)})
            writer.add_metadata(META_VERSIONS, vers)
            writer.add_metadata(META_HOST, host())
            for name, record in metadata.items():
                writer.add_metadata(name, dict(record))
            fh.flush()
        except OSError as exc:
            _discard(fh, path)
            raise LogError(f"{path}: cannot write: {exc.strerror or exc}") from None
        return fh, writer, (ids[0], ids[1], ids[2], ids[3])

    # ---------------------------------------------------------------- writer thread

    def _run(self) -> None:
        q, stop = self._queue, self._stop
        pending = 0  # uncompressed bytes in the chunk in progress
        chunk_t0 = 0  # monotonic ns when the chunk in progress got its first message
        seen_dropped = 0
        backlog = max(1, self._capacity // 8)
        try:
            while True:
                busy = bool(q)
                burst_end = time.perf_counter_ns() + _BURST_NS
                while q and time.perf_counter_ns() < burst_end:
                    if pending == 0:
                        chunk_t0 = time.monotonic_ns()
                    pending += self._write(*q.popleft())
                dropped = self.dropped
                if dropped != seen_dropped:
                    seen_dropped = dropped
                    pending += self._write(_EVENT, time.monotonic_ns(),
                                           (EventKind.DROPPED, f"{dropped} log items dropped so far"))
                if pending and (pending >= self.chunk_size
                                or time.monotonic_ns() - chunk_t0 >= self.flush_interval * 1e9):
                    self._close_chunk()
                    pending = 0
                if stop.is_set():
                    if not q:
                        break
                else:
                    # A real sleep hands the GIL to the loop thread: it waits for us at most one burst. With a
                    # backlog (a slow or loaded machine) sleep less, to keep up rather than drop.
                    stop.wait(_IDLE_POLL if not busy else _POLL if len(q) < backlog else _BACKLOG_POLL)
            self._finish()
        except Exception as exc:  # any failure is reported to the producer; the thread never dies silently
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else f"{type(exc).__name__}: {exc}"
            self.error = LogError(f"{self.path}: write failed: {why}")
            q.clear()
            with contextlib.suppress(OSError):
                self._fh.close()

    def _close_chunk(self) -> None:
        t = time.perf_counter_ns()
        self._writer.flush()  # finishes the chunk + its message indexes and flushes the file to the OS
        self._chunk_closes.append(time.perf_counter_ns() - t)

    def _write(self, tag: int, t_ns: int, payload: Any) -> int:
        """Serialise one queued item to JSON and add it to the MCAP writer; returns its record size."""
        t = (t_ns - self.t0_ns) * 1e-9
        size = 0
        if tag == _CYCLE:
            values = _flatten(*payload)
            doc: dict[str, Any] = {"t_ns": t_ns}
            doc.update(zip(self.fields, values, strict=True))
            self._columns.append(t_ns, values)
            self._last_cycle_ns = t_ns
        elif tag == _FRAME:
            msg, rx = payload
            ts = msg.bus_timestamp if hasattr(msg, "bus_timestamp") else msg.timestamp
            doc = {"t": t, "t_ns": t_ns, "bus_timestamp": float(ts), "id": int(msg.arbitration_id),
                   "dlc": int(msg.dlc), "data": bytes(msg.data).hex(), "rx": bool(rx)}
        else:
            kind, text = payload
            doc = {"t": t, "t_ns": t_ns, "kind": kind.name, "code": int(kind), "message": text}
        data = _dumps(doc)
        self._writer.add_message(self._channels[tag], t_ns, data, t_ns, self._written[tag])
        self._written[tag] += 1
        if tag == _CYCLE and self._columns.rows >= BLOCK:
            size = self._write_columns(t_ns)  # after the block's last /hil/cycle message, in the same chunk
        return size + len(data) + _MESSAGE_OVERHEAD

    def _write_columns(self, t_ns: int) -> int:
        """The /hil/columns message of the cycles gathered so far (log time ``t_ns``: the last cycle's)."""
        data = self._columns.encode()
        self._writer.add_message(self._channels[_COLUMNS], t_ns, data, t_ns, self._written[_COLUMNS])
        self._written[_COLUMNS] += 1
        return len(data) + _MESSAGE_OVERHEAD

    def _finish(self) -> None:
        if self._columns.rows:
            self._write_columns(self._last_cycle_ns)
        counts = {"cycles": self._written[_CYCLE], "frames": self._written[_FRAME],
                  "events": self._written[_EVENT] + 1, "dropped_cycles": self._dropped[_CYCLE],
                  "dropped_frames": self._dropped[_FRAME], "dropped_events": self._dropped[_EVENT]}
        text = " ".join(f"{k}={v}" for k, v in counts.items())
        self._write(_EVENT, time.monotonic_ns(), (EventKind.SUMMARY, text))
        self._writer.add_metadata(META_SUMMARY, {k: str(v) for k, v in counts.items()})
        self._writer.finish()
        self._fh.close()


def _flatten(head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
             extra: Sequence[float]) -> list[Any]:
    """The values of a cycle record in field order (see :meth:`RunLog.cycle`)."""
    out = list(head)
    for e in estimates:
        if hasattr(e, "theta_l"):
            out += (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
        else:
            th_l, w_l, th_m, w_m = e
            out += (th_l, w_l, th_m, w_m)
    out += (late_ns * 1e-3, compute_ns * 1e-3)
    out += extra
    return out


def _scalar(obj: object) -> object:
    """json's fallback: numpy scalars (np.int64 …) become Python numbers."""
    item = getattr(obj, "item", None)
    if item is None:
        raise TypeError(f"cannot log a {type(obj).__name__}")
    return item()


def _dumps(doc: dict[str, Any]) -> bytes:
    """Compact JSON; NaN/±inf (not JSON) become null."""
    s = json.dumps(doc, separators=(",", ":"), default=_scalar)
    if "NaN" in s or "Infinity" in s:
        s = json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in doc.items()},
                       separators=(",", ":"), default=_scalar)
    return s.encode()


def _discard(fh: IO[bytes], path: Path) -> None:
    """Close a half-opened log and remove it: only a regular file (never e.g. /dev/full)."""
    with contextlib.suppress(OSError):
        fh.close()
    if path.is_file():
        path.unlink(missing_ok=True)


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
