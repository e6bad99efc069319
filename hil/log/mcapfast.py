"""mcap's :class:`~mcap.writer.Writer` with a cheaper ``add_message`` for the run log's writer process.

The stock ``add_message`` builds a ``Message`` record object and writes it field by field (six ``struct.pack`` and
stream calls): ≈ 5.6 µs a message here, ten messages a 1 kHz cycle. This one packs the record's header in one
``struct`` call into the chunk in progress and keeps the same books (the file's statistics, the chunk's time
range and message index), so the file is byte for byte the stock writer's (tests/test_log_encode.py). It needs
chunking on and the chunk closed by ``flush()``: the writer process closes chunks itself
(:class:`hil.log.writer.Chunks`); any other use falls back to the stock method.

It reads the stock writer's private state: the mcap versions it knows are pinned in pyproject.toml, and
:func:`supported` checks the state is where it expects it (else the stock method is used).
"""

from __future__ import annotations

import itertools
import struct
from typing import IO

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

UNBOUNDED_CHUNK = 1 << 40  # a chunk size the stock writer never reaches: flush() alone closes the chunk
# opcode, record length, channel id, sequence, log time, publish time (the record's fixed part: 22 bytes)
_HEAD = struct.Struct("<BQHIQQ")
_FIXED = 2 + 4 + 8 + 8


class _Index(MessageIndex):
    """A chunk's message index for one channel: :meth:`write` packs its (log time, offset) pairs in one call where
    the stock record calls the stream twice per message (a 1 kHz run log indexes ten messages a cycle)."""

    def write(self, stream: RecordBuilder) -> None:
        records = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(records) * 16)
        stream.write(struct.pack(f"<{2 * len(records)}Q", *itertools.chain.from_iterable(records)))
        stream.finish_record()


def supported(writer: Writer) -> bool:
    """The stock writer's private state is there, as this module reads it."""
    builder = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    return (builder is not None and stats is not None and hasattr(builder, "message_indices")
            and hasattr(builder, "record_writer") and hasattr(builder.record_writer, "_buffer")
            and hasattr(stats, "channel_message_counts"))


class FastWriter(Writer):
    """:class:`mcap.writer.Writer`, its ``add_message`` done in one pack (see the module docstring)."""

    def __init__(self, output: IO[bytes], compression: CompressionType, index_types: IndexType) -> None:
        super().__init__(output, chunk_size=UNBOUNDED_CHUNK, compression=compression, index_types=index_types)
        self._fast = supported(self)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _Index(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        index.records.append((log_time, buf.tell()))
        cb.num_messages += 1
        buf.write(_HEAD.pack(Opcode.MESSAGE, _FIXED + len(data), channel_id, sequence, log_time, publish_time))
        buf.write(data)
