"""The summary section of an MCAP file, read as :meth:`mcap.reader.SeekingReader.get_summary` reads it, faster.

A 10-minute 1 kHz run log has ~22,000 chunks, so ~22,000 chunk-index records in its summary; the mcap library
parses each field by field through its stream (six reads, a dict built entry by entry) and took ~0.1 s per 1,000,
a sixth of a replay. Here the section is read in one call and each chunk index is unpacked with ``struct``; every
other record (schemas, channels, statistics, metadata and attachment indexes, a few of each) is left to the
library's own ``read``. The result is the library's :class:`~mcap.summary.Summary` with the library's record
objects, equal field for field (tests/test_mcapsummary.py).
"""

from __future__ import annotations

import io
import struct
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import AttachmentIndex, Channel, ChunkIndex, MetadataIndex, Schema, Statistics
from mcap.summary import Summary

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, summary offset start, summary CRC
_RECORD = struct.Struct("<BQ")
_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start and end time, chunk offset and length, offsets' byte count
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_OTHERS = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.STATISTICS: Statistics,
           Opcode.METADATA_INDEX: MetadataIndex, Opcode.ATTACHMENT_INDEX: AttachmentIndex}


def read_summary(fh: IO[bytes]) -> Summary | None:
    """The summary of the MCAP file ``fh`` (seekable), None if it has none.

    Raises :class:`mcap.exceptions.McapError` (or ``struct.error``) for a footer or summary that does not parse.
    """
    fh.seek(-(_FOOTER.size + len(_MAGIC)), io.SEEK_END)
    footer_at = fh.tell()
    tail = fh.read(_FOOTER.size + len(_MAGIC))
    opcode, length, summary_start, _offsets, _crc = _FOOTER.unpack_from(tail)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - _RECORD.size or tail[_FOOTER.size:] != _MAGIC:
        raise McapError("expected a footer at the end of the MCAP file")
    if summary_start == 0:
        return None
    if not 0 < summary_start <= footer_at:
        raise McapError(f"summary start {summary_start} outside the file")
    fh.seek(summary_start)
    data = fh.read(footer_at - summary_start)
    summary = Summary()
    chunk_indexes = summary.chunk_indexes
    pos, end = 0, len(data)
    while pos < end:
        opcode, length = _RECORD.unpack_from(data, pos)
        body = pos + _RECORD.size
        pos = body + length
        if pos > end:
            raise McapError(f"a summary record (opcode {opcode:#04x}) runs past the footer")
        if opcode == Opcode.CHUNK_INDEX:
            chunk_indexes.append(_chunk_index(data, body))
            continue
        kind = _OTHERS.get(opcode)
        if kind is None:
            continue  # summary offsets and unknown records: the library keeps none of them either
        record = kind.read(ReadDataStream(io.BytesIO(data[body:pos])))  # type: ignore[attr-defined]
        if isinstance(record, Statistics):
            summary.statistics = record
        elif isinstance(record, Schema):
            summary.schemas[record.id] = record
        elif isinstance(record, Channel):
            summary.channels[record.id] = record
        elif isinstance(record, MetadataIndex):
            summary.metadata_indexes.append(record)
        else:
            summary.attachment_indexes.append(record)
    return summary


def _chunk_index(data: bytes, at: int) -> ChunkIndex:
    start_time, end_time, chunk_start, chunk_length, n = _CHUNK_INDEX_HEAD.unpack_from(data, at)
    at += _CHUNK_INDEX_HEAD.size
    pairs = struct.unpack_from("<" + "HQ" * (n // 10), data, at)
    at += n
    (index_length,) = _U64.unpack_from(data, at)
    (m,) = _U32.unpack_from(data, at + 8)
    compression = data[at + 12:at + 12 + m].decode()
    compressed, uncompressed = struct.unpack_from("<QQ", data, at + 12 + m)
    return ChunkIndex(message_start_time=start_time, message_end_time=end_time, chunk_start_offset=chunk_start,
                      chunk_length=chunk_length, message_index_offsets=dict(zip(pairs[::2], pairs[1::2], strict=True)),
                      message_index_length=index_length, compression=compression, compressed_size=compressed,
                      uncompressed_size=uncompressed)
