"""The run log's writer process: records from the loop (``hil.log.wire``) in, an indexed zstd MCAP file out.

``python -m hil.log.writer`` reads, on stdin, a header (u32 length + JSON: path, overwrite, observers, fields,
metadata, t0_ns, clock_offset_ns, can_channel, frames, live, chunk_size, flush_interval) and then records until
CLOSE or end of file. It answers on stdout with one line: ``ok`` once the file is open with its metadata on disk,
or ``error <message>`` (then exits 1); at the end ``done <JSON>`` (counts and chunk-close times).

Why a process: the JSON and MCAP work (≈ 50 µs of Python per 1 kHz cycle with five frames) in a thread of the
loop's process holds the loop's GIL; measured in bench/loop.py, that alone turned a clean 1 kHz wall-clock run
(0 missed cycles) into hundreds of late cycles. Here it runs off the loop's CPU and GIL, under SCHED_IDLE (nice 10
only where SCHED_IDLE is refused), see :func:`run_writer`.

Chunks: closed at ``chunk_size`` uncompressed bytes or when the oldest message in it is ``flush_interval`` old,
and the file flushed to the OS right then, so a crash of this process loses at most that. A column block
(/hil/columns) has a chunk of its own, right after the JSON records it repeats: the replay reads only those. When the loop's
process dies, its end of the pipe closes: the file is finished (index, footer) with an event that says so, but
without the ``summary`` record that only a close writes (a reader knows the run did not end normally).
SIGINT and SIGTERM are ignored (a Ctrl-C reaches the whole process group; the loop closes the log itself).

Time: records carry the loop's monotonic clock (``t_ns``, kept as a field); every ``log_time`` is
``t_ns + clock_offset_ns`` (:class:`hil.timing.RunClock`), ns since the Unix epoch. Besides the records it writes
``<observer>_err`` into each /hil/cycle message, the frames it can decode (``drivers.dbc``) into
``/can/decoded/<frame name>``, and, with ``live``, serves /hil/cycle (every ``every``-th cycle), /hil/events and
the decoded frames (likewise decimated) over a Foxglove WebSocket (``hil.log.live``): this process, never the
loop's, does that work.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import select
import signal
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from drivers.dbc import FrameSpec, FrameValues
from hil.log import wire as logwire
from hil.log.columns import BLOCK, COLUMNS_SCHEMA, TOPIC_COLUMNS, PackedColumns, columns_schema
from hil.log.encode import CycleJson, ObjectJson, dumps, frame_json
from hil.log.errors import LogError
from hil.log.live import LiveView
from hil.log.mcapfast import FastWriter
from hil.log.schemas import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    FRAME_SCHEMA,
    META_LOG,
    META_SUMMARY,
    TOPIC_CYCLE,
    TOPIC_DECODED,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    EventKind,
    cycle_schema,
    decoded_schema,
    event_doc,
)
from hil.log.space import DiskWatch
from hil.log.split import RecordFile
from hil.log.wire import Kind

# The "format" of the "log" metadata record; bump it when the layout of a log changes. 2: /hil/columns;
# 3: log_time on the epoch (clock_offset_ns), /hil/events as foxglove.Log, /can/frames data as a byte list with
# is_rx/is_extended/is_error, /can/decoded/<frame>, <observer>_err on /hil/cycle.
LOG_FORMAT = 3
WRITER_NAME = "hil.log.writer"  # the foxglove.Log ``name`` of the events this process writes itself
LOOP_NAME = "hil"  # … and of those the run's process hands over
_ROOT = str(Path(__file__).resolve().parents[2]) + os.sep


def source_name(filename: str) -> str:
    """A source file as ``foxglove.Log`` names it here: relative to the project (``hil/run/loop.py``)."""
    return filename.removeprefix(_ROOT)
_MESSAGE_OVERHEAD = 31  # bytes of an MCAP Message record besides its data (opcode, length, header fields)
_LEN = struct.Struct("<I")
_CLOSES_KEPT = 4096


class Chunks:
    """Chunk closing for a writer process's MCAP file: when the chunk holds ``chunk_size`` uncompressed bytes or its
    oldest message is ``flush_interval`` [s] old; the file is flushed to the OS right then (the crash bound)."""

    def __init__(self, writer: Writer, chunk_size: int, flush_interval: float,
                 closes: collections.deque[int] | None = None) -> None:
        self._writer = writer
        self.chunk_size = int(chunk_size)
        self.flush_interval_ns = float(flush_interval) * 1e9
        # ns each chunk close took: the last _CLOSES_KEPT (a run of hours closes ~10^5 chunks an hour)
        self.closes: collections.deque[int] = collections.deque(maxlen=_CLOSES_KEPT) if closes is None else closes
        self._pending = 0  # uncompressed bytes in the chunk in progress
        self._t0 = 0  # monotonic ns of its first message

    def add(self, channel: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        if self._pending == 0:
            self._t0 = time.monotonic_ns()
        self._writer.add_message(channel, log_time, data, publish_time, sequence)
        self._pending += len(data) + _MESSAGE_OVERHEAD

    def add_alone(self, channel: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        """Add a message in a chunk of its own: a reader that wants only its channel (the replay reads the column
        blocks, 14 % of a run log's bytes) then decompresses none of the others' chunks."""
        self.close()
        self.add(channel, log_time, data, publish_time, sequence)
        self.close()

    def tick(self) -> None:
        """Close the chunk in progress if it is full or its oldest message is ``flush_interval`` old."""
        if self._pending and (self._pending >= self.chunk_size
                              or time.monotonic_ns() - self._t0 >= self.flush_interval_ns):
            self.close()

    def close(self) -> None:
        """Close the chunk in progress (if any)."""
        if self._pending:
            t = time.perf_counter_ns()
            self._writer.flush()  # finishes the chunk + its message indexes and flushes the file to the OS
            self.closes.append(time.perf_counter_ns() - t)
            self._pending = 0

    def seconds_to_flush(self) -> float | None:
        """How long until the chunk in progress must be closed (None: nothing pending)."""
        if not self._pending:
            return None
        return max(0.0, (self._t0 + self.flush_interval_ns - time.monotonic_ns()) * 1e-9)


class DecodedJson:
    """The ``/can/decoded/<frame>`` message of one DBC frame: its signals in SI units
    (:class:`drivers.dbc.FrameValues`, what :meth:`drivers.dbc.FrameDecoder.decode` gives), in JSON. Four of these a
    cycle in a 1 kHz run log."""

    __slots__ = ("_json", "channel", "dlc", "name", "topic", "values")

    def __init__(self, spec: FrameSpec) -> None:
        self.name = spec.name
        self.topic = TOPIC_DECODED + spec.name
        self.dlc = spec.dlc
        self.channel = 0  # its MCAP channel, once the file is open
        self.values = FrameValues(spec)
        self._json = ObjectJson(self.values.names)

    def encode(self, data: bytes) -> bytes:
        return self._json.encode(self.values(data))


class LogFile:
    """The MCAP file of one run log: opened with its metadata, fed decoded records, finished.

    ``carry``: the previous part of a split log (:mod:`hil.log.split`), whose counts (and message sequence
    numbers) this part continues.
    """

    def __init__(self, header: dict[str, Any], carry: LogFile | None = None) -> None:
        self.path = Path(header["path"])
        self.fields: tuple[str, ...] = tuple(header["fields"])
        self.observers: tuple[str, ...] = tuple(header["observers"])
        self.t0_ns = int(header["t0_ns"])
        self.offset_ns = int(header["clock_offset_ns"])
        self.written: dict[str, int] = (carry.written if carry is not None
                                        else {"cycles": 0, "frames": 0, "events": 0, "columns": 0, "decoded": 0})
        self._layout = logwire.cycle_struct(self.fields)
        self._columns = PackedColumns(self.fields)
        i_enc = self.fields.index("theta_l")
        self._cycle_json = CycleJson(self.fields, tuple((f"{o}_err", self.fields.index(f"{o}_theta_l"), i_enc)
                                                        for o in self.observers))
        self._frames = tuple(FrameSpec.from_dict(d) for d in header["frames"])
        # /can/decoded/<frame> of each frame with signals, by identifier
        self._decoders = {i: DecodedJson(f) for i, f in {f.can_id: f for f in self._frames}.items() if f.signals}
        self._last_cycle_ns = 0
        # latest t_ns of any record: nothing this process writes itself is stamped before it
        self._last_ns: int = 0 if carry is None else carry._last_ns
        live = header.get("live")  # first: a port in use fails before the file exists
        # the live view outlives the parts of a split log (one server for the run)
        self._live: LiveView | None = carry._live if carry is not None else (
            None if live is None else LiveView(live, self.fields, self.observers, self._frames))
        try:
            self._fh, self._writer, self._channels = self._open(header)
        except LogError:
            if self._live is not None:
                self._live.close()
            raise
        self._chunks: Chunks = Chunks(self._writer, header["chunk_size"], header["flush_interval"],
                                      None if carry is None else carry._chunks.closes)
        self._frames_channel = self._channels[TOPIC_FRAMES]
        for decoder in self._decoders.values():
            decoder.channel = self._channels[decoder.topic]

    @property
    def chunk_closes(self) -> list[int]:
        return list(self._chunks.closes)

    def _open(self, header: dict[str, Any]) -> tuple[IO[bytes], Writer, dict[str, int]]:
        path = self.path
        try:
            fh = open(path, "wb" if header["overwrite"] else "xb")  # noqa: SIM115 - owned until finish()
        except FileExistsError:
            raise LogError(f"{path}: exists (refusing to overwrite a log)") from None
        except OSError as exc:
            raise LogError(f"{path}: cannot create: {exc.strerror or exc}") from None
        try:
            # The writer never closes chunks on its own (an unbounded chunk size): add() does, so that it can flush.
            writer = FastWriter(fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
            writer.start(profile="", library=header["library"])
            ids = {}
            channels = [(TOPIC_CYCLE, "hil.Cycle", cycle_schema(self.fields, self.observers)),
                        (TOPIC_FRAMES, "hil.CanFrame", FRAME_SCHEMA),
                        (TOPIC_EVENTS, EVENT_SCHEMA_NAME, EVENT_SCHEMA),
                        (TOPIC_COLUMNS, COLUMNS_SCHEMA, columns_schema(self.fields))]
            channels += [(TOPIC_DECODED + f.name, f"hil.decoded.{f.name}", decoded_schema(f))
                         for f in self._frames if f.signals]
            for topic, title, schema in channels:
                sid = writer.register_schema(title, SchemaEncoding.JSONSchema, schema)
                ids[topic] = writer.register_channel(topic, MessageEncoding.JSON, sid)
            writer.add_metadata(META_LOG, {
                "format": str(LOG_FORMAT), "fields": ",".join(self.fields), "observers": ",".join(self.observers),
                "column_block": str(BLOCK), "t0_ns": str(self.t0_ns), "clock_offset_ns": str(self.offset_ns),
                "clock": "log_time = t_ns + clock_offset_ns [ns since the Unix epoch]; t_ns: the monotonic clock",
                "can_channel": str(header["can_channel"]), "chunk_size": str(int(header["chunk_size"])),
                "flush_interval": repr(float(header["flush_interval"])), "queue_size": str(header["queue_size"])})
            for name, record in header["metadata"].items():
                writer.add_metadata(name, dict(record))
            fh.flush()
        except OSError as exc:
            _discard(fh, path)
            raise LogError(f"{path}: cannot write: {exc.strerror or exc}") from None
        return fh, writer, ids

    def add(self, kind: Kind, payload: bytes) -> None:
        """Write one record; close the chunk when it is full or its oldest message too old."""
        if kind is Kind.CYCLE:
            t_ns, values = logwire.read_cycle(self._layout, payload)
            data = self._encoded(TOPIC_CYCLE, "cycles", t_ns, self._cycle_json.encode(t_ns, values))
            if self._live is not None:
                self._live.cycle(t_ns + self.offset_ns, values[0], data)
            self._columns.append(payload)
            self._last_cycle_ns = t_ns
            if self._columns.rows >= BLOCK:  # right after the block's last /hil/cycle message
                self._write_columns()
        elif kind is Kind.FRAME:  # five a cycle, four of them with a decoded message: their channel ids at hand
            t_ns, ts, can_id, dlc, data, rx, ext, err = logwire.read_frame(payload)
            self._put(self._frames_channel, "frames", t_ns,
                      frame_json((t_ns - self.t0_ns) * 1e-9, t_ns, ts, can_id, dlc, data, rx, ext, err))
            decoder = None if ext or err else self._decoders.get(can_id)
            if decoder is not None and len(data) == decoder.dlc:
                out = self._put(decoder.channel, "decoded", t_ns, decoder.encode(data))
                if self._live is not None:
                    self._live.decoded(decoder.name, t_ns + self.offset_ns, out)
        elif kind is Kind.EVENT:
            t_ns, ev, message, file, line = logwire.read_event(payload)
            self.event(t_ns, ev, message, LOOP_NAME, file, line)
        elif kind is Kind.METADATA:
            self._writer.add_metadata(*logwire.read_metadata(payload))
        self.tick()

    def event(self, t_ns: int, kind: EventKind, message: str, name: str, file: str, line: int) -> None:
        epoch = t_ns + self.offset_ns
        data = self._message(TOPIC_EVENTS, "events", t_ns, event_doc(epoch, t_ns, kind, message, name, file, line))
        if self._live is not None:
            self._live.event(epoch, data)

    def _own_event(self, t_ns: int, kind: EventKind, message: str) -> None:
        """An event of this process, stamped no earlier than the last record (the run's clock never steps back)."""
        caller = sys._getframe(1)
        self.event(max(t_ns, self._last_ns), kind, message, WRITER_NAME, source_name(caller.f_code.co_filename),
                   caller.f_lineno)

    def tick(self) -> None:
        self._chunks.tick()

    def seconds_to_flush(self) -> float | None:
        return self._chunks.seconds_to_flush()

    def end_part(self, next_path: Path) -> None:
        """Finish this file as one part of a split log: its columns, an event naming the next part, the index."""
        if self._columns.rows:
            self._write_columns()
        self._own_event(self._last_ns, EventKind.STATE, f"log continues in {next_path.name}")
        self._writer.finish()
        self._fh.close()

    def finish(self, producer: dict[str, int] | None) -> None:
        """The last block of columns, the summary event (and, after a CLOSE, the summary record), the index."""
        if self._columns.rows:
            self._write_columns()
        if producer is None:
            # The run's process is gone, and with it the run's time source: the monotonic clock it read.
            self._own_event(time.monotonic_ns(), EventKind.FAULT,
                            "log writer: the run's process ended without closing its log (it died)")
        else:
            counts = {"cycles": self.written["cycles"], "frames": self.written["frames"],
                      "events": self.written["events"] + 1, "dropped_cycles": producer["cycles"],
                      "dropped_frames": producer["frames"], "dropped_events": producer["events"]}
            self._own_event(int(producer["t_ns"]), EventKind.SUMMARY, " ".join(f"{k}={v}" for k, v in counts.items()))
            self._writer.add_metadata(META_SUMMARY, {k: str(v) for k, v in counts.items()})
        self._writer.finish()
        self._fh.close()
        if self._live is not None:
            self._live.close()

    def _message(self, topic: str, counter: str, t_ns: int, doc: dict[str, Any]) -> bytes:
        return self._encoded(topic, counter, t_ns, dumps(doc))

    def _encoded(self, topic: str, counter: str, t_ns: int, data: bytes) -> bytes:
        return self._put(self._channels[topic], counter, t_ns, data)

    def _put(self, channel: int, counter: str, t_ns: int, data: bytes) -> bytes:
        """One message on ``channel`` at the run's ``t_ns``, counted under ``counter``; returns ``data``."""
        log_time = t_ns + self.offset_ns
        self._chunks.add(channel, log_time, data, log_time, self.written[counter])
        self.written[counter] += 1
        if t_ns > self._last_ns:
            self._last_ns = t_ns
        return data

    def _write_columns(self) -> None:
        """The /hil/columns message of the cycles gathered so far (log time: the last cycle's)."""
        data = self._columns.encode()
        log_time = self._last_cycle_ns + self.offset_ns
        self._chunks.add_alone(self._channels[TOPIC_COLUMNS], log_time, data, log_time, self.written["columns"])
        self.written["columns"] += 1


def _discard(fh: IO[bytes], path: Path) -> None:
    """Close a half-opened log and remove it: only a regular file (never e.g. /dev/full)."""
    with contextlib.suppress(OSError):
        fh.close()
    if path.is_file():
        path.unlink(missing_ok=True)


def _status(line: str) -> None:
    sys.stdout.write(line.replace("\n", " ") + "\n")
    sys.stdout.flush()


def _read_exactly(fd: int, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = os.read(fd, n - len(out))
        if not chunk:
            raise EOFError
        out += chunk
    return out


_KINDS = {int(k): k for k in Kind}


def serve(fd: int, open_file: Callable[[dict[str, Any]], RecordFile]) -> int:
    """Read the header and the records from ``fd`` and write them with ``open_file(header)``; the exit code.

    With ``min_free`` in the header, the free space of the file's filesystem is watched: below it, one ``low``
    status line tells the producer to stop (the file goes on being written and is finished as usual).
    """
    try:
        header = json.loads(_read_exactly(fd, _LEN.unpack(_read_exactly(fd, _LEN.size))[0]))
    except (EOFError, ValueError):
        return 1  # the producer went away before it said anything
    try:
        log = open_file(header)
    except LogError as exc:
        _status(f"error {exc}")
        return 1
    _status("ok")
    watch = DiskWatch(Path(header["path"]), float(header.get("min_free", 0)))
    buf = bytearray()
    producer: dict[str, int] | None = None
    head = logwire.HEAD
    try:
        while producer is None:
            wait = log.seconds_to_flush()
            ready, _w, _x = select.select([fd], [], [], wait)
            if not ready:
                log.tick()
                continue
            data = os.read(fd, 1 << 20)
            if not data:
                break  # the producer's end closed without CLOSE: it died
            buf += data
            pos = 0
            while len(buf) - pos >= head.size:
                kind, n = head.unpack_from(buf, pos)
                if len(buf) - pos - head.size < n:
                    break
                payload = bytes(buf[pos + head.size:pos + head.size + n])
                pos += head.size + n
                if kind == Kind.CLOSE:
                    producer = json.loads(payload)
                    break
                known = _KINDS.get(kind)
                log.add(Kind(kind) if known is None else known, payload)  # (Kind(kind): the error of an unknown one)
            del buf[:pos]
            if low := watch.low():
                _status("low " + low)
        log.finish(producer)
    except OSError as exc:
        _status(f"error {log.path}: write failed: {exc.strerror or exc}")
        return 1
    except Exception as exc:  # never die silently: the producer reads this line
        _status(f"error {log.path}: write failed: {type(exc).__name__}: {exc}")
        return 1
    _status("done " + json.dumps({**log.written, "chunk_close_ns": log.chunk_closes}))
    return 0


def run_writer(open_file: Callable[[dict[str, Any]], RecordFile]) -> int:
    """The main of a log-writer process: out of the way of the loop, fed on stdin."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # The loop and the emulator come first: SCHED_IDLE runs this process only on a core nothing else wants;
    # the pipe absorbs the lag. Measured (bench/loop.py, 10 s at 1 kHz, sleep): nice 10 left p99 lateness at
    # 154 us, SCHED_IDLE 36 us (no log: 26 us); gathering records for 10 ms before each read made it 3 ms.
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        with contextlib.suppress(OSError):
            os.nice(10)
    return serve(sys.stdin.fileno(), open_file)


if __name__ == "__main__":
    from hil.log.split import cycle_index, splitting

    sys.exit(run_writer(lambda header: splitting(header, LogFile, cycle_index(header["fields"]))))
