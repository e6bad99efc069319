"""hil.log.mcapsummary reads an MCAP summary as the mcap library does: the same records, field for field."""

from __future__ import annotations

import io
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from hil.log.mcapsummary import read_summary


def _same(a: object, b: object) -> None:
    assert a is not None and b is not None
    assert a.statistics == b.statistics  # type: ignore[attr-defined]
    assert a.schemas == b.schemas and a.channels == b.channels  # type: ignore[attr-defined]
    assert a.chunk_indexes == b.chunk_indexes  # type: ignore[attr-defined]
    assert a.metadata_indexes == b.metadata_indexes  # type: ignore[attr-defined]
    assert a.attachment_indexes == b.attachment_indexes  # type: ignore[attr-defined]


def _file(messages: list[tuple[int, int, bytes]], chunk_size: int, compression: CompressionType) -> bytes:
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=compression, index_types=IndexType.ALL)
    w.start(profile="", library="test")
    sid = w.register_schema("s", SchemaEncoding.JSONSchema, b"{}")
    channels = [w.register_channel(f"/c{i}", MessageEncoding.JSON, sid, {"k": str(i)}) for i in range(3)]
    w.add_metadata("m", {"k": "v"})
    for i, (ch, t, data) in enumerate(messages):
        w.add_message(channels[ch], t, data, t, i)
    w.add_attachment(5, 6, "a.txt", "text/plain", b"attached")
    w.add_metadata("later", {"x": "y"})
    w.finish()
    return out.getvalue()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2**63 - 1), st.binary(max_size=200)), max_size=60),
       st.sampled_from([64, 1024, 1 << 20]), st.sampled_from([CompressionType.ZSTD, CompressionType.NONE]))
def test_the_summary_is_the_librarys(messages: list[tuple[int, int, bytes]], chunk_size: int,
                                     compression: CompressionType) -> None:
    raw = _file(messages, chunk_size, compression)
    _same(read_summary(io.BytesIO(raw)), SeekingReader(io.BytesIO(raw)).get_summary())


def test_a_run_log_summary_is_the_librarys(tmp_path: object) -> None:
    """A real run log: thousands of chunk indexes with message index offsets for several channels."""
    from pathlib import Path

    from hil.cli.main import main

    log = Path(str(tmp_path)) / "run.mcap"
    assert main(["run", "--config", "configs/paper.yaml", "--emulate", "--lockstep", "--duration", "1", "--log",
                 str(log)]) == 0
    for path in (log, log.with_name("run.truth.mcap")):
        with open(path, "rb") as fh:
            ours = read_summary(fh)
            fh.seek(0)
            theirs = SeekingReader(fh).get_summary()
        _same(ours, theirs)
        assert ours is not None and len(ours.chunk_indexes) > (10 if path == log else 0)  # (the aligned truth: 1 MiB chunks)


def test_a_file_without_summary_or_footer() -> None:
    out = io.BytesIO()
    w = Writer(out, use_chunking=False, use_summary_offsets=False, use_statistics=False, repeat_channels=False,
               repeat_schemas=False, index_types=IndexType.NONE)
    w.start(profile="", library="test")
    w.finish()
    raw = out.getvalue()
    assert SeekingReader(io.BytesIO(raw)).get_summary() is None and read_summary(io.BytesIO(raw)) is None
    with pytest.raises((McapError, struct.error)):
        read_summary(io.BytesIO(raw[:-3]))  # the magic cut off
