"""The run log: an indexed, zstd-compressed MCAP file written by a child process, never by the control loop.

The producer (the loop) calls :meth:`RunLog.cycle`, :meth:`RunLog.frame` and :meth:`RunLog.event`: each packs one
binary record (``hil.log.wire``, ≈ 1 µs) into a buffer; :meth:`RunLog.cycle` (the last call of a cycle) and
:meth:`RunLog.event` hand the buffer to the writer process (``hil.log.writer``) with one non-blocking ``write`` on a
pipe of up to 1 MiB. Nothing blocks: what the pipe cannot take waits in the buffer (up to the pipe's size again),
and beyond that the new record is dropped and counted — events have a reserve of their own, so a fault is still
recorded while cycles are being dropped, and a DROPPED event says how many went. The writer process does the JSON
and the MCAP work on the other core, off this process's GIL (see ``hil.log.writer`` for why and for what a crash
leaves behind).

Time: every record carries the run's monotonic clock (:class:`hil.timing.RunClock`); the writer turns it into the
file's ``log_time``, ns since the Unix epoch, with the clock's offset (one wall-clock reading at the start of the
run), so the run log, the truth log and the candump export share one time axis that never steps.

A write error in the writer process (disk full …) ends it; the next hand-over fails, :attr:`RunLog.failed` is
set to the writer's message (the loop checks it each cycle) and :meth:`close` raises it; the run never crashes.
Before that, the writer watches the free space of its filesystem: below ``min_free`` it says so and
:attr:`RunLog.disk_low` is set (the loop then stops through the safe stop while the log can still be finished).
With ``split_cycles`` the writer process cuts the log into parts (:mod:`hil.log.split`); the loop never does.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import can

from drivers.dbc import FrameSpec
from hil.log import wire as logwire
from hil.log.errors import LogError
from hil.log.live import LiveOptions
from hil.log.pipe import HANDOVER_BYTES, RecordPipe
from hil.log.schemas import (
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
from hil.log.writer import LOG_FORMAT, source_name
from hil.timing import RunClock

__all__ = ["LOG_FORMAT", "EventKind", "FrameLike", "NullLog", "RunLog", "config_metadata", "host", "versions"]


# drivers.monitor.FrameRecord's fields: t_ns, bus_timestamp, arbitration_id, dlc, data, is_rx, is_extended, is_error
FrameRecordLike = tuple[int, float, int, int, bytes, bool, bool, bool]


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
_EVENT_RESERVE = 64 * 1024  # bytes of buffer beyond the limit that only events may use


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
    clock : RunClock, optional
        The run's clock: records carry its monotonic time, the file's ``log_time`` is its epoch time; the DROPPED
        and closing events are stamped with it. Default: :meth:`RunClock.start` now.
    t0_ns : int, optional
        Origin of the ``t`` fields of frames, t = (t_ns − t0_ns)·1e-9 s; default: now on ``clock``.
    can_channel : str
        The bus's channel name, for the candump export (``hil.log.candump``).
    frames : sequence of FrameSpec
        The run's DBC frames (``drivers.dbc``): frames of these IDs are also written decoded.
    live : LiveOptions, optional
        Serve the run over a Foxglove WebSocket from the writer process (``hil.log.live``).
    chunk_size : int
        Uncompressed bytes after which the writer closes a chunk (64 KiB: ≈ 26 chunks a second at 1 kHz).
    flush_interval : float
        Also close the chunk when its oldest message is this old [s]: the most a crash of the writer loses.
    queue_size : int
        Capacity in items (≈ 256 bytes each) of the pipe and, again, of the producer's buffer; beyond it items
        are dropped and counted.
    overwrite : bool
        Replace an existing file.
    cpus : set of int, optional
        CPUs for the writer process (``hil.timing.pin_loop``: not the loop's).
    split_cycles : int
        Cycles per part (0: one file): ``path`` names the run, the files are ``hil.log.split.part_path(path, i)``.
    run_id : str
        Written into every part (``split`` metadata) so that parts of different runs are never joined.
    min_free : int
        Bytes the writer keeps free on its filesystem (0: no watch); see :attr:`disk_low`.
    lossless : bool
        Wait for the writer when its pipe is full instead of dropping records (a lockstep run: nothing else waits).
    """

    def __init__(self, path: Path, observers: Sequence[str], metadata: Mapping[str, Mapping[str, str]], *,
                 extra_fields: Sequence[str] = (), clock: RunClock | None = None, t0_ns: int | None = None,
                 can_channel: str = "", frames: Sequence[FrameSpec] = (), live: LiveOptions | None = None,
                 chunk_size: int = 64 * 1024, flush_interval: float = 0.5, queue_size: int = 65536,
                 overwrite: bool = False, cpus: frozenset[int] | None = None, split_cycles: int = 0,
                 run_id: str = "", min_free: int = 0, lossless: bool = False) -> None:
        self.path = Path(path)
        if chunk_size < 1024 or queue_size < 1 or not flush_interval > 0:
            raise LogError(f"{self.path}: need chunk_size >= 1024, queue_size >= 1, flush_interval > 0")
        try:
            self.fields = cycle_fields(observers, extra_fields)
        except ValueError as exc:
            raise LogError(f"{self.path}: {exc}") from None
        meta = _check_metadata(self.path, metadata)
        self.observers = tuple(observers)
        self.clock = RunClock.start() if clock is None else clock
        self.t0_ns = self.clock.now() if t0_ns is None else int(t0_ns)
        self._files: dict[str, str] = {}
        self._n_obs = len(self.observers)
        self._n_extra = len(tuple(extra_fields))
        self._layout = logwire.cycle_struct(self.fields)
        self._pack_cycle = logwire.cycle_packer(self._layout)
        self._dropped = [0, 0, 0]
        self._frames: list[FrameRecordLike] = []  # from frame_sink(), not packed yet
        self._echo_of: int | None = None
        self._reported_drops = 0
        self.chunk_close_ns: tuple[int, ...] = ()  # durations of the writer's chunk closes, after close()
        vers = versions()
        header = {"path": str(self.path.absolute()), "overwrite": bool(overwrite), "observers": list(self.observers),
                  "fields": list(self.fields), "t0_ns": self.t0_ns, "clock_offset_ns": self.clock.offset_ns,
                  "can_channel": str(can_channel), "frames": [f.to_dict() for f in frames],
                  "live": None if live is None else live.to_dict(), "chunk_size": int(chunk_size),
                  "flush_interval": float(flush_interval), "queue_size": int(queue_size),
                  "library": f"elastic-joint-hil {vers['elastic-joint-hil']}",
                  "metadata": {META_VERSIONS: vers, META_HOST: host(), **meta},
                  "split": {"cycles": int(split_cycles), "run_id": str(run_id)}, "min_free": int(min_free)}
        # lossless: a lockstep loop waits for its writer rather than drop records (hil.log.pipe.RecordPipe)
        self._pipe = RecordPipe("hil.log.writer", header, 256 * int(queue_size), _EVENT_RESERVE, cpus, lossless)

    # ---------------------------------------------------------------- producer side (the loop thread)

    @property
    def dropped(self) -> int:
        """Items dropped so far because the writer could not keep up or had failed."""
        return sum(self._dropped)

    @property
    def error(self) -> LogError | None:
        return self._pipe.error

    @property
    def failed(self) -> LogError | None:
        """The writer's error (truthy) once writing has failed, else None: check it each cycle."""
        return self._pipe.error

    @property
    def disk_low(self) -> str:
        """The writer's message once free space fell below ``min_free`` (the run should stop), else ""."""
        return self._pipe.notice

    @property
    def queued(self) -> int:
        """Bytes waiting in the producer's buffer (the pipe could not take them yet)."""
        return len(self._pipe.buf)

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        """Log one /hil/cycle record and hand this cycle's records to the writer (never blocks).

        Parameters
        ----------
        t_ns : int
            Time [ns] on the run's monotonic clock (the SYNC of the cycle); its ``log_time`` is the epoch time.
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
        if self._frames:
            self._pack_frames()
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
            rec = self._pack_cycle(t_ns, values)
        except struct.error as exc:
            raise LogError(f"{self.path}: a cycle record does not fit its fields: {exc}") from None
        self._add(rec, _CYCLES)
        self._handover()

    def frame(self, t_ns: int, msg: can.Message | FrameLike, rx: bool) -> None:
        """Log one /can/frames record (handed over with the cycle's record).

        ``msg`` is a ``can.Message`` (its ``timestamp`` is logged as ``bus_timestamp``) or any object with
        ``arbitration_id``, ``dlc``, ``data``, ``bus_timestamp`` and optionally ``is_extended``, ``is_error``
        (e.g. ``drivers.monitor.FrameRecord``).
        """
        if isinstance(msg, can.Message):
            ts, ext, err = msg.timestamp, msg.is_extended_id, msg.is_error_frame
        else:
            ts, ext, err = msg.bus_timestamp, getattr(msg, "is_extended", False), getattr(msg, "is_error", False)
        # after those of frame_sink(), packed as they are
        self._frames.append((t_ns, float(ts), int(msg.arbitration_id), int(msg.dlc), bytes(msg.data), bool(rx),
                             bool(ext), bool(err)))
        self._pack_frames()
        if len(self._pipe.buf) >= HANDOVER_BYTES:  # frames before the first cycle: no cycle hands them over
            self._handover()

    def frame_sink(self, echo_of: int | None = None) -> Callable[[FrameRecordLike], None]:
        """The master's frame sink (``drivers.monitor.FrameRecord`` in, its fields in :func:`hil.log.wire.make_frame`'s
        order): the records are gathered in a list, a C call a frame, and packed into the log in the order they
        came at the next :meth:`cycle`, :meth:`event`, :meth:`metadata` or :meth:`close` — five frames a cycle,
        where a Python call each for the sink, the record and the buffer cost 4 µs of a lockstep cycle.

        ``echo_of``: a frame of this identifier received (not an error frame) is the bus's echo of one this
        process sent, the same frame on the bus: it is not logged again.
        """
        self._echo_of = echo_of
        return self._frames.append

    def _pack_frames(self) -> None:
        frames, self._frames[:] = self._frames[:], ()
        pipe, echo, make = self._pipe, self._echo_of, logwire.make_frame
        for t_ns, ts, can_id, dlc, data, rx, ext, err in frames:
            if rx and can_id == echo and not err:
                continue
            if not pipe.add(make(t_ns, ts, can_id, dlc, data, rx, ext, err)):
                self._dropped[_FRAMES] += 1

    def event(self, t_ns: int, kind: EventKind, message: str) -> None:
        """Log one /hil/events record and hand it over (events may use a reserve beyond the buffer's size).

        Its ``file`` and ``line`` (``foxglove.Log``) are the caller's.
        """
        if self._frames:  # the frames that came before it, before it
            self._pack_frames()
        caller = sys._getframe(1)
        self._add(logwire.make_event(t_ns, EventKind(kind), str(message), self._source(caller.f_code.co_filename),
                                     caller.f_lineno), _EVENTS)
        self._handover(now=True)

    def metadata(self, name: str, record: Mapping[str, str]) -> None:
        """Add a metadata record after open (e.g. what bring-up read from the drives); names as at open."""
        meta = _check_metadata(self.path, {name: record})
        if self._frames:
            self._pack_frames()
        if not self._pipe.add(logwire.make_metadata(name, meta[name]), reserved=True):
            self._dropped[_EVENTS] += 1
        self._handover(now=True)

    def _source(self, filename: str) -> str:
        name = self._files.get(filename)
        if name is None:
            name = self._files[filename] = source_name(filename)
        return name

    def check(self) -> None:
        """Raise the writer's :class:`LogError` if it has failed."""
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Hand over what is left and CLOSE, wait for the writer to finish the file (summary, index), reap it.

        Idempotent. Raises the writer's :class:`LogError` (once) if writing failed.
        """
        if self._pipe.closed:
            return
        if self._frames:
            self._pack_frames()
        if self.dropped != self._reported_drops:
            self._report_drops()
        counts = {"cycles": self._dropped[_CYCLES], "frames": self._dropped[_FRAMES], "events": self._dropped[_EVENTS],
                  "t_ns": self.clock.now()}
        try:
            self._pipe.close(logwire.make_close(counts))
        finally:
            self.chunk_close_ns = tuple(self._pipe.done.get("chunk_close_ns", ()))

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
        if not self._pipe.add(rec, reserved=kind == _EVENTS):
            self._dropped[kind] += 1

    def _handover(self, now: bool = False) -> None:
        if self.dropped != self._reported_drops and len(self._pipe.buf) < self._pipe.limit // 2:
            self._report_drops()  # once the writer has caught up again: one event, not one per dropped item
        self._pipe.handover(now)

    def _report_drops(self) -> None:
        self._reported_drops = self.dropped
        self._pipe.add(logwire.make_event(self.clock.now(), EventKind.DROPPED,
                                          f"{self._reported_drops} log items dropped so far", source_name(__file__),
                                          sys._getframe().f_lineno), reserved=True)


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
    disk_low = ""
    dropped = 0

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        pass

    def frame(self, t_ns: int, msg: Any, rx: bool) -> None:
        pass

    def event(self, t_ns: int, kind: EventKind, message: str) -> None:
        pass

    def metadata(self, name: str, record: Mapping[str, str]) -> None:
        pass

    def close(self) -> None:
        pass
