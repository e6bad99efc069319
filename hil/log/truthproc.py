"""The truth log's writer process (``python -m hil.log.truthproc``): TRUTH records in, ``/plant/truth`` MCAP out.

Besides ``/plant/truth`` (one JSON message per SYNC) it writes ``/plant/truth_columns``: the same records, a block
of ``hil.log.columns.BLOCK`` per message as base64 columns (``hil.log.columns``), which replay reads. The plumbing is the
run log's (:func:`hil.log.writer.serve`: header, ``ok``/``error``/``done`` status lines,
SCHED_IDLE, signals ignored); the file is described in :mod:`hil.log.truth`. Chunks close at ``chunk_size`` or
when their oldest record is ``flush_interval`` old, so a crash loses at most that; if the emulator dies, the file
is finished with what it had handed over. With ``split`` in the header the log is written in parts cut at the
same cycles as the run log's (:mod:`hil.log.split`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, IndexType

from hil.log import wire as logwire
from hil.log.columns import BLOCK, ColumnBuffer, columns_schema
from hil.log.encode import number_array
from hil.log.errors import LogError
from hil.log.mcapfast import FastWriter
from hil.log.truth import DESCRIPTIONS, FIELDS, JSON_KEY, SCHEMA, TOPIC, TOPIC_COLUMNS
from hil.log.wire import Kind
from hil.log.writer import Chunks, run_writer

TAIL = 64  # records of a new part held before it starts (hil.log.split.SplitFile's ``lazy``)
# A /plant/truth message as json.dumps writes it (its default separators), filled with hil.log.encode.number_array's
# texts; a record with a value that is not finite goes through json.dumps itself (NaN, Infinity)
_NUMBERS = ("{" + ", ".join(JSON_KEY.format(k) + "%s" for k in FIELDS) + "}").encode()


def truth_json(values: tuple[float, ...]) -> bytes:
    """``json.dumps(dict(zip(FIELDS, values))).encode()``, the fast way (one a SYNC)."""
    numbers = number_array(values)
    if numbers is not None and numbers.find(b"null") < 0:  # (json.dumps writes NaN and Infinity)
        return _NUMBERS % tuple(numbers[1:-1].split(b","))
    return json.dumps(dict(zip(FIELDS, values, strict=True))).encode()


class TruthFile:
    """The MCAP file of one truth log (see :class:`hil.log.split.RecordFile`); ``carry``: the previous part of a
    split log, whose counts this part continues."""

    def __init__(self, header: dict[str, Any], carry: TruthFile | None = None) -> None:
        self.path = Path(header["path"])
        self.offset_ns = int(header["clock_offset_ns"])
        self.written: dict[str, int] = carry.written if carry is not None else {"records": 0, "columns": 0}
        try:
            self._fh: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (owned until finish)
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write truth log: {exc.strerror or exc}") from None
        self._writer = FastWriter(self._fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        self._writer.start(profile="", library="elastic-joint-hil sim_plant")
        schema = self._writer.register_schema("plant_truth", "jsonschema", json.dumps(SCHEMA).encode())
        self._channel = self._writer.register_channel(TOPIC, "json", schema)
        self._writer.add_metadata("clock", {"clock_offset_ns": str(self.offset_ns), "log_time": "the run's clock "
                                            "(ns since the Unix epoch) when the emulator handled the SYNC"})
        schema = self._writer.register_schema("plant_truth_columns", "jsonschema", columns_schema(
            FIELDS, DESCRIPTIONS, "plant_truth_columns", TOPIC))
        self._columns_channel = self._writer.register_channel(TOPIC_COLUMNS, "json", schema)
        for name, record in header.get("metadata", {}).items():
            self._writer.add_metadata(name, dict(record))
        self._columns = ColumnBuffer(FIELDS)
        self._last_ns = 0
        self._chunks: Chunks = Chunks(self._writer, header["chunk_size"], header["flush_interval"],
                                      None if carry is None else carry._chunks.closes)

    @property
    def chunk_closes(self) -> list[int]:
        return list(self._chunks.closes)

    def add(self, kind: Kind, payload: bytes) -> None:
        if kind is not Kind.TRUTH:
            return
        t_ns, publish_ns, values = logwire.read_truth(payload)
        data = truth_json(values)
        log_time = publish_ns + self.offset_ns
        self._chunks.add(self._channel, log_time, data, log_time, self.written["records"])
        self.written["records"] += 1
        self._columns.append(t_ns, values)
        self._last_ns = log_time
        if self._columns.rows >= BLOCK:  # right after the block's last record
            self._write_columns()
        self.tick()

    def _write_columns(self) -> None:
        data = self._columns.encode()
        self._chunks.add_alone(self._columns_channel, self._last_ns, data, self._last_ns, self.written["columns"])
        self.written["columns"] += 1

    def tick(self) -> None:
        self._chunks.tick()

    def seconds_to_flush(self) -> float | None:
        return self._chunks.seconds_to_flush()

    def end_part(self, next_path: Path) -> None:
        """Finish this file as one part of a split log (its columns, the index)."""
        if self._columns.rows:
            self._write_columns()
        self._writer.finish()
        self._fh.close()

    def finish(self, producer: dict[str, int] | None) -> None:
        if self._columns.rows:
            self._write_columns()
        if producer is not None and producer.get("records"):
            self._writer.add_metadata("truth", {"dropped_records": str(producer["records"])})
        self._writer.finish()
        self._fh.close()


if __name__ == "__main__":
    from hil.log.split import record_index, splitting

    # SYNCs after the loop's last cycle (4 of the shutdown, watchdog_cycles + 1 of an expiry) stay in the last part
    sys.exit(run_writer(lambda header: splitting(header, TruthFile, record_index(), lazy=TAIL)))
