"""Streaming reader of run logs written by :class:`hil.log.runlog.RunLog` (never loads a whole file).

Two ways through a file, both through the ``mcap`` library:

- INDEXED: the footer and summary (channels, statistics, chunk and metadata indexes) are read from the end
  (:func:`hil.log.mcapsummary.read_summary`, the library's records); messages chunk by chunk via the chunk index
  (``mcap.reader.SeekingReader``).
- STREAMING: ``mcap.stream_reader.StreamReader`` — records front to back. This is the only way into a file
  cut short by a crash (no footer): it yields every message of the complete chunks, then stops at the cut and
  sets :attr:`RunLogReader.truncated`.

AUTO picks INDEXED when the file ends in a valid footer and magic, else STREAMING. The replay's fast path
(:meth:`RunLogReader.tagged_data`) and a whole-file pass (:func:`file_records`, for ``hil.log.truthsync``) parse
chunks straight from their bytes, with the one record layout below.
Every problem is a one-line :class:`LogError` naming the file (and the topic where one is missing).
"""

from __future__ import annotations

import enum
import io
import json
import math
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from hil.log.errors import LogError
from hil.log.mcapsummary import read_summary
from hil.log.schemas import (
    EVENT_LEVEL,
    META_LOG,
    META_SUMMARY,
    TOPIC_CYCLE,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    EventKind,
    LogLevel,
)

_MAGIC = b"\x89MCAP0\r\n"
# What the mcap library raises on a damaged or cut file (chunks are zstd: a damaged one raises ZstdError).
_BAD = (McapError, struct.error, ValueError, EOFError, zstandard.ZstdError)
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_FOOTER_OPCODE = 0x02
_RECORD_HEAD = struct.Struct("<BQ")  # every record: opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # a Message record's fields before its data: channel, sequence, log/publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # a Chunk's: start and end time, uncompressed size, crc, compression's length
_LENGTH = struct.Struct("<Q")
_READERS: dict[int, Any] = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                            Opcode.METADATA: Metadata, Opcode.DATA_END: DataEnd}


def chunk_data(buf: bytes, at: int, dctx: zstandard.ZstdDecompressor) -> bytes:
    """The (decompressed) records of the Chunk record whose body starts at ``buf[at]``."""
    _start, _end, size, _crc, n = _CHUNK_HEAD.unpack_from(buf, at)
    at += _CHUNK_HEAD.size
    compression = buf[at:at + n].decode()
    (length,) = _LENGTH.unpack_from(buf, at + n)
    body = buf[at + n + 8:at + n + 8 + length]
    if compression == "zstd":
        return dctx.decompress(body, max_output_size=size)
    if compression == "":
        return body
    raise McapError(f"chunk compression {compression!r} not supported")


def file_records(src: IO[bytes]) -> Iterator[McapRecord]:
    """Every record of an MCAP file up to its data end, in order, those of each chunk parsed straight from its
    decompressed bytes (the chunks' message indexes skipped): for a pass over a whole file, ~3× the speed of mcap's
    StreamReader, which reads every record field by field. A damaged or cut file raises one of ``_BAD``."""
    if src.read(len(_MAGIC)) != _MAGIC:
        raise McapError("not an MCAP file (no magic)")
    dctx = zstandard.ZstdDecompressor()
    while True:
        head = src.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise McapError("the file ends before its data end record")
        op, length = _RECORD_HEAD.unpack(head)
        body = src.read(length)
        if len(body) < length:
            raise McapError("the file ends inside a record")
        if op == Opcode.CHUNK:
            buf = chunk_data(body, 0, dctx)
            pos = 0
            while pos < len(buf):
                inner, n = _RECORD_HEAD.unpack_from(buf, pos)
                at, pos = pos + _RECORD_HEAD.size, pos + _RECORD_HEAD.size + n
                if inner == Opcode.MESSAGE:
                    yield _message(buf, at, n)
                elif inner in (Opcode.CHANNEL, Opcode.SCHEMA):
                    yield _READERS[inner].read(ReadDataStream(io.BytesIO(buf[at:pos])))
        elif op == Opcode.MESSAGE:
            yield _message(body, 0, length)
        elif op in _READERS:
            yield _READERS[op].read(ReadDataStream(io.BytesIO(body)))
            if op == Opcode.DATA_END:
                return


def _message(buf: bytes, at: int, length: int) -> Message:
    channel, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(buf, at)
    return Message(channel_id=channel, sequence=sequence, log_time=log_time, publish_time=publish_time,
                   data=buf[at + _MESSAGE_HEAD.size:at + length])


class ReadMode(enum.IntEnum):
    AUTO = 0
    INDEXED = 1
    STREAMING = 2


@dataclass(frozen=True, slots=True)
class FrameRow:
    """One /can/frames message (any format: 1 and 2 wrote the data as hex and ``rx``, 3 a byte list and ``is_rx``)."""

    t: float
    t_ns: int
    bus_timestamp: float
    id: int
    dlc: int
    data: bytes
    rx: bool
    is_extended: bool = False
    is_error: bool = False


@dataclass(frozen=True, slots=True)
class EventRow:
    """One /hil/events message (format 3: ``foxglove.Log`` with ``kind`` and ``t_ns``; before: ``hil.Event``)."""

    t: float
    t_ns: int
    kind: EventKind
    message: str
    level: LogLevel = LogLevel.UNKNOWN
    name: str = ""
    file: str = ""
    line: int = 0


def event_kind(doc: dict[str, Any]) -> EventKind:
    """The kind of a decoded /hil/events message of any format (all name it in ``kind``)."""
    return EventKind[doc["kind"]]


@dataclass(frozen=True, slots=True)
class LogStats:
    """Message statistics: from the summary section (INDEXED) or counted by a scan (STREAMING)."""

    message_counts: dict[str, int]  # topic → count
    message_start_time: int  # ns
    message_end_time: int  # ns
    chunk_count: int
    metadata_count: int


class RunLogReader:
    """Reader of one run log.

    Parameters
    ----------
    path : Path
        The MCAP file.
    mode : ReadMode
        INDEXED needs a complete file (else LogError); STREAMING always works; AUTO chooses.

    Attributes
    ----------
    mode : ReadMode
        The mode in use (never AUTO).
    complete : bool
        The file ends in a valid footer (it was closed).
    truncated : bool
        ``not complete``: the file was cut (a crash, a full disk); a streaming pass yields everything up to the
        last complete chunk and stops there without error.
    """

    def __init__(self, path: Path, mode: ReadMode = ReadMode.AUTO) -> None:
        self.path = Path(path)
        try:
            with open(self.path, "rb") as fh:
                head = fh.read(len(_MAGIC))
                size = fh.seek(0, io.SEEK_END)
                tail = b""
                if size >= 2 * len(_MAGIC) + _FOOTER_LEN:
                    fh.seek(size - len(_MAGIC) - _FOOTER_LEN)
                    tail = fh.read()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror or exc}") from None
        if head != _MAGIC:
            raise LogError(f"{self.path}: not an MCAP file")
        self.complete = (len(tail) == _FOOTER_LEN + len(_MAGIC) and tail.endswith(_MAGIC)
                         and tail[0] == _FOOTER_OPCODE and struct.unpack_from("<Q", tail, 1)[0] == 20)
        if mode is ReadMode.INDEXED and not self.complete:
            raise LogError(f"{self.path}: truncated (no footer), cannot be read indexed; read it streaming")
        self.mode = mode if mode is not ReadMode.AUTO else (
            ReadMode.INDEXED if self.complete else ReadMode.STREAMING)
        self.truncated = not self.complete
        self._topics: dict[str, Channel] | None = None
        self._summary_cache: Any = None

    # ---------------------------------------------------------------- public helpers

    def topics(self) -> dict[str, Channel]:
        """Channels by topic (INDEXED: the summary; STREAMING: those written before the first message)."""
        if self._topics is None:
            if self.mode is ReadMode.INDEXED:
                with self._open() as fh:
                    summary = self._summary(fh)
                    self._topics = {c.topic: c for c in summary.channels.values()}
            else:
                self._topics = {}
                for rec in self._records():
                    if isinstance(rec, Channel):
                        self._topics[rec.topic] = rec
                    elif isinstance(rec, Message):
                        break
        return dict(self._topics)

    def messages(self, topic: str) -> Iterator[tuple[int, dict[str, Any]]]:
        """(log_time [ns], decoded JSON) of every message on ``topic``, in the order written."""
        topics = self.topics()
        if topic not in topics:
            raise LogError(f"{self.path}: no topic {topic} in the log")
        if self.mode is ReadMode.INDEXED:
            with self._open() as fh:
                reader = SeekingReader(fh)
                try:
                    for _schema, _channel, msg in reader.iter_messages(topics=[topic], log_time_order=False):
                        yield msg.log_time, self._decode(topic, msg.data)
                except _BAD as exc:
                    raise LogError(f"{self.path}: {topic}: corrupt: {exc}") from None
        else:
            cid = topics[topic].id
            for rec in self._records():
                if isinstance(rec, Message) and rec.channel_id == cid:
                    yield rec.log_time, self._decode(topic, rec.data)

    def message_data(self, topic: str) -> Iterator[bytes]:
        """The raw payload of every message on ``topic``, in the order written (see :meth:`tagged_data`)."""
        for _i, data in self.tagged_data((topic,)):
            yield data

    def tagged_data(self, topics: tuple[str, ...]) -> Iterator[tuple[int, bytes]]:
        """(index into ``topics``, raw payload) of every message on these topics, in file order (replay's fast path).

        INDEXED: reads the chunks that hold them straight from the chunk index, decompresses each once and picks
        the messages at the offsets of the chunk's message indexes (no record objects, no walk over other topics,
        no CRC check); STREAMING as :meth:`messages`.
        """
        known = self.topics()
        for topic in topics:
            if topic not in known:
                raise LogError(f"{self.path}: no topic {topic} in the log")
        ids = {known[t].id: i for i, t in enumerate(topics)}
        if self.mode is not ReadMode.INDEXED:
            for rec in self._records():
                if isinstance(rec, Message) and rec.channel_id in ids:
                    yield ids[rec.channel_id], rec.data
            return
        unpack_q = struct.Struct("<Q").unpack_from
        dctx = zstandard.ZstdDecompressor()
        with self._open() as fh:
            chunks = sorted((c for c in self._summary(fh).chunk_indexes
                             if any(cid in c.message_index_offsets for cid in ids)),
                            key=lambda c: c.chunk_start_offset)
            for ci in chunks:
                fh.seek(ci.chunk_start_offset)
                raw = fh.read(ci.chunk_length + ci.message_index_length)
                try:
                    buf = chunk_data(raw, _RECORD_HEAD.size, dctx)
                    # The chunk's message index records (opcode, length, channel id, u32 byte count, then
                    # (log_time, offset) u64 pairs) say where each wanted message sits: no walk over the others.
                    found: list[tuple[int, int]] = []
                    for cid, tag in ids.items():
                        at = ci.message_index_offsets.get(cid)
                        if at is None:
                            continue
                        rel = at - ci.chunk_start_offset
                        n = struct.unpack_from("<I", raw, rel + 11)[0]
                        pairs = np.frombuffer(raw, dtype="<u8", count=n // 8, offset=rel + 15)
                        found.extend((int(o), tag) for o in pairs[1::2])
                    found.sort()
                except _BAD as exc:
                    raise LogError(f"{self.path}: corrupt chunk at {ci.chunk_start_offset}: {exc}") from None
                for pos, tag in found:
                    length = unpack_q(buf, pos + 1)[0]
                    yield tag, buf[pos + _RECORD_HEAD.size + _MESSAGE_HEAD.size:pos + _RECORD_HEAD.size + length]

    def cycles(self) -> Iterator[dict[str, float | int]]:
        """Every /hil/cycle record as a dict (``t_ns`` plus the fields of :meth:`fields`); null → NaN."""
        for _t, doc in self.messages(TOPIC_CYCLE):
            if None in doc.values():
                doc = {k: math.nan if v is None else v for k, v in doc.items()}
            yield doc

    def frames(self) -> Iterator[FrameRow]:
        """Every /can/frames record."""
        for _t, d in self.messages(TOPIC_FRAMES):
            data = d["data"]
            if isinstance(data, str):  # formats 1 and 2
                yield FrameRow(d["t"], d["t_ns"], d["bus_timestamp"], d["id"], d["dlc"], bytes.fromhex(data), d["rx"])
            else:
                yield FrameRow(d["t"], d["t_ns"], d["bus_timestamp"], d["id"], d["dlc"], bytes(data), d["is_rx"],
                               d["is_extended"], d["is_error"])

    def events(self) -> Iterator[EventRow]:
        """Every /hil/events record."""
        t0 = None
        for _t, d in self.messages(TOPIC_EVENTS):
            kind = event_kind(d)
            if "t" in d:  # formats 1 and 2
                yield EventRow(d["t"], d["t_ns"], kind, d["message"], EVENT_LEVEL[kind])
                continue
            if t0 is None:
                t0 = int(self.metadata().get(META_LOG, {}).get("t0_ns", d["t_ns"]))
            yield EventRow((d["t_ns"] - t0) * 1e-9, d["t_ns"], kind, d["message"], LogLevel(d["level"]), d["name"],
                           d["file"], d["line"])

    def clock_offset_ns(self) -> int | None:
        """``log_time − t_ns`` of every message (format 3: the run's clock on the epoch); None for older logs."""
        value = self.metadata().get(META_LOG, {}).get("clock_offset_ns")
        return None if value is None else int(value)

    def metadata(self) -> dict[str, dict[str, str]]:
        """All metadata records by name (STREAMING: those before the cut of a truncated file)."""
        out: dict[str, dict[str, str]] = {}
        if self.mode is ReadMode.INDEXED:
            with self._open() as fh:
                try:
                    for index in self._summary(fh).metadata_indexes:  # as SeekingReader.iter_metadata, parsed once
                        fh.seek(index.offset)
                        rec = next(StreamReader(fh, skip_magic=True).records)
                        if not isinstance(rec, Metadata):
                            raise McapError(f"expected a metadata record at {index.offset}, got {type(rec).__name__}")
                        out[rec.name] = dict(rec.metadata)
                except _BAD as exc:
                    raise LogError(f"{self.path}: corrupt metadata: {exc}") from None
        else:
            for rec in self._records():
                if isinstance(rec, Metadata):
                    out[rec.name] = dict(rec.metadata)
        return out

    def fields(self) -> tuple[str, ...]:
        """The /hil/cycle field names in the writer's order (from the ``log`` metadata record)."""
        log = self.metadata().get(META_LOG)
        if log is None:
            raise LogError(f"{self.path}: no {META_LOG!r} metadata record (not a run log?)")
        return tuple(log["fields"].split(","))

    def summary(self) -> dict[str, int] | None:
        """The counts written at close (cycles, frames, events, dropped_*), None if the log was never closed."""
        rec = self.metadata().get(META_SUMMARY)
        return None if rec is None else {k: int(v) for k, v in rec.items()}

    def statistics(self) -> LogStats:
        """Message statistics. INDEXED: the file's Statistics record; STREAMING: counted in one pass."""
        if self.mode is ReadMode.INDEXED:
            with self._open() as fh:
                s = self._summary(fh)
                st = s.statistics
                if st is None:
                    raise LogError(f"{self.path}: the summary has no statistics record")
                return LogStats({s.channels[c].topic: n for c, n in st.channel_message_counts.items()},
                                st.message_start_time, st.message_end_time, st.chunk_count, st.metadata_count)
        counts: dict[int, int] = {}
        names: dict[int, str] = {}
        start, end, metas = 0, 0, 0
        chunks = [0]
        for rec in self._records(chunks):
            if isinstance(rec, Channel):
                names[rec.id] = rec.topic
            elif isinstance(rec, Message):
                start = rec.log_time if not counts else min(start, rec.log_time)
                end = max(end, rec.log_time)
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            elif isinstance(rec, Metadata):
                metas += 1
        return LogStats({names[c]: n for c, n in counts.items()}, start, end, chunks[0], metas)

    # ---------------------------------------------------------------- internals

    def _open(self) -> IO[bytes]:
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror or exc}") from None

    def _summary(self, fh: IO[bytes]) -> Any:
        """The summary section, parsed once (:func:`hil.log.mcapsummary.read_summary`: the mcap library took
        ≈ 0.1 s per 1,000 chunk indexes)."""
        if self._summary_cache is not None:
            return self._summary_cache
        try:
            summary = read_summary(fh)
        except _BAD as exc:
            raise LogError(f"{self.path}: corrupt summary: {exc}") from None
        if summary is None:
            raise LogError(f"{self.path}: no summary section")
        self._summary_cache = summary
        return summary

    def _records(self, chunk_counter: list[int] | None = None) -> Iterator[Any]:
        """Records front to back, chunks broken up; stops at a cut (sets :attr:`truncated`)."""
        with self._open() as fh:
            try:
                for rec in StreamReader(fh, emit_chunks=True).records:
                    if isinstance(rec, Chunk):
                        inner = breakup_chunk(rec, validate_crc=True)
                        if chunk_counter is not None:
                            chunk_counter[0] += 1
                        yield from inner
                    else:
                        yield rec
                        if isinstance(rec, Footer):
                            return
            except _BAD as exc:
                if self.complete:  # a file with a valid footer never ends early: corruption, not a crash
                    raise LogError(f"{self.path}: corrupt: {exc}") from None
                # Cut by a crash: everything before the cut has been yielded; stop quietly.

    def _decode(self, topic: str, data: bytes) -> dict[str, Any]:
        try:
            doc = json.loads(data)
        except ValueError:
            raise LogError(f"{self.path}: {topic}: a message is not JSON") from None
        if not isinstance(doc, dict):
            raise LogError(f"{self.path}: {topic}: a message is not a JSON object")
        return doc
