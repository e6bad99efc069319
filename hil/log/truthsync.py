"""After a run: the truth log on the run log's time axis, with every observer's error against the true link angle.

The emulator stamps each truth record with the run's clock at the moment it handled the SYNC, some 0.1 ms after the
master sent it; it cannot know the estimates. Once the emulator has finished its file, ``hil run`` rewrites it with
:func:`align_truth`:

- every ``/plant/truth`` record of SYNC k for which the run log has cycle k gets that cycle's ``log_time`` (the SYNC
  as the master sent it), so the true and the estimated link angle of one instant sit at one time in Foxglove; the
  other records (SYNCs before the first TPDOs came, the shutdown's, the watchdog's periods) keep the emulator's
  stamp, and ``publish_time`` stays the emulator's throughout;
- ``/plant/observer_err`` is added beside each such record: ``<observer>_err`` = estimate − true θl [rad]
  (``/hil/cycle`` carries ``<observer>_err`` against the load encoder);
- the data, order and number of the truth messages do not change (replay aligns by SYNC index: its scores against
  the truth stay bit-identical), nor do the ``/plant/truth_columns`` blocks (each at its last record's new time).

The file is replaced in one ``os.replace``; on any error the emulator's file stays as it was. A split run is
aligned part by part (truth part p against run-log part p: the same cycles, :mod:`hil.log.split`), so the memory
this takes is bounded by a part.
"""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType

from hil.log.columns_read import CYCLES, column_blocks
from hil.log.encode import ObjectJson
from hil.log.errors import LogError
from hil.log.mcapfast import FastWriter
from hil.log.parts import head_metadata
from hil.log.read import RunLogReader, file_records
from hil.log.schemas import META_LOG, err_fields, object_schema
from hil.log.split import META_SPLIT
from hil.log.truth import JSON_KEY, TOPIC
from hil.log.truth import TOPIC_COLUMNS as TRUTH_COLUMNS
from hil.log.writer import Chunks

TOPIC_ERR = "/plant/observer_err"
CHUNK = 1 << 20  # uncompressed bytes of a chunk of the aligned file


class _Cycles:
    """The run log's cycles (cycle, t_ns, θ̂l of every observer), streamed block by block as the truth records ask
    for increasing SYNC indexes: constant memory, whatever the length of the run."""

    def __init__(self, reader: RunLogReader, observers: tuple[str, ...]) -> None:
        self._est = [f"{o}_theta_l" for o in observers]
        self._blocks = column_blocks(reader, CYCLES, ("cycle", *self._est))
        self._block: dict[str, np.ndarray] | None = None
        self._at = 0

    def find(self, cycle: int) -> tuple[int, list[float]] | None:
        """(t_ns, estimates) of ``cycle``; None if the run log has no such cycle (asked in increasing order)."""
        while True:
            b = self._block
            if b is not None:
                cyc = b["cycle"]
                while self._at < cyc.shape[0] and cyc[self._at] < cycle:
                    self._at += 1
                if self._at < cyc.shape[0]:
                    if cyc[self._at] != cycle:
                        return None
                    return int(b["t_ns"][self._at]), [float(b[f][self._at]) for f in self._est]
            self._block = next(self._blocks, None)
            self._at = 0
            if self._block is None:
                return None


_THETA_L = JSON_KEY.format("theta_l").encode()  # as hil.log.truthproc writes /plant/truth


def _theta_l(data: bytes) -> float:
    """The ``theta_l`` of a /plant/truth message: the number after its key, where the message is as the truth
    writer writes it (``float`` reads JSON's numbers, NaN and Infinity as ``json.loads`` does); else
    ``json.loads``. One a record: parsing the whole object was a sixth of this pass."""
    at = data.find(_THETA_L)
    if at >= 0 and data.find(_THETA_L, at + 1) < 0:
        start = at + len(_THETA_L)
        end = data.find(b",", start)
        if end < 0:
            end = data.find(b"}", start)
        try:
            return float(data[start:end])
        except ValueError:
            pass
    return float(json.loads(data)["theta_l"])


def align_truth(run_log: Path, truth_log: Path) -> int:
    """Rewrite ``truth_log`` onto ``run_log``'s cycles (see the module); returns the number of records aligned.

    Both files are streamed (the truth log record by record, the run log's cycles block by block): the memory this
    takes does not grow with the run. Raises :class:`LogError` (naming the file) when either log cannot be read or
    the new file cannot be written.
    """
    reader = RunLogReader(run_log)
    offset = reader.clock_offset_ns()
    if offset is None:
        raise LogError(f"{run_log}: a log of format 1 or 2 has no clock offset to align a truth log to")
    observers = tuple(o for o in reader.metadata()[META_LOG].get("observers", "").split(",") if o)
    cycles = _Cycles(reader, observers)
    names = err_fields(observers)
    err_schema = object_schema("plant_observer_err", {
        "cycle": {"type": "integer", "description": "cycle index k = SYNC index of the truth record"},
        **{n: {"type": ["number", "null"], "description": f"observer {o}: estimate - true link angle, "
                                                          f"{o}_theta_l - /plant/truth theta_l [rad]"}
           for n, o in zip(names, observers, strict=True)}},
        "the observers' link-angle errors against the emulator's true link angle, at the cycle's log_time")
    tmp = truth_log.with_name(truth_log.name + ".part")
    aligned = 0
    head = head_metadata(truth_log)  # as the emulator wrote them, first: a reader finds them at the head
    split = head.get(META_SPLIT)
    try:
        with open(truth_log, "rb") as src, open(tmp, "wb") as dst:
            records = file_records(src)
            header = next(records)
            if not isinstance(header, Header):
                raise McapError(f"starts with {type(header).__name__}, not a header")
            # the packed add_message of the run log's writer (the stock one took half of this function's time);
            # it closes no chunk itself: ``chunks`` does, at CHUNK bytes (the writer's own books, no time limit)
            writer = FastWriter(dst, CompressionType.ZSTD, IndexType.ALL)
            chunks = Chunks(writer, CHUNK, math.inf)
            writer.start(profile=header.profile, library=header.library)
            for name, record in head.items():
                writer.add_metadata(name, record)
            later: list[Metadata] = []  # metadata the emulator wrote at the end (e.g. dropped records)
            ids: dict[int, int] = {}
            schemas: dict[int, Schema] = {}
            channels: dict[int, Channel] = {}
            sid = writer.register_schema("plant_observer_err", "jsonschema", err_schema)
            err_channel = writer.register_channel(TOPIC_ERR, "json", sid)
            err_json = ObjectJson(("cycle", *names))  # compact JSON, NaN as null
            index = int(split["first_cycle"]) if split is not None else 0  # SYNC index of the next truth record
            last_time = 0  # log_time of the last /plant/truth record written
            for rec in records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                    continue
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                    continue
                if isinstance(rec, Metadata):
                    if rec.name not in head:
                        later.append(rec)
                    continue
                if isinstance(rec, DataEnd):
                    break  # the summary section follows: the new file gets its own
                if not isinstance(rec, Message):
                    continue
                channel = channels[rec.channel_id]
                if channel.id not in ids:
                    schema = schemas.get(channel.schema_id)
                    s_id = 0 if schema is None else writer.register_schema(schema.name, schema.encoding, schema.data)
                    ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, s_id,
                                                              dict(channel.metadata))
                log_time = rec.log_time
                if channel.topic == TOPIC:
                    found = cycles.find(index)
                    if found is not None:
                        t_ns, est = found
                        log_time = t_ns + offset
                        true_l = _theta_l(rec.data)
                        data = err_json.encode((index, *[e - true_l for e in est]))
                        chunks.add(err_channel, log_time, data, log_time, aligned)
                        aligned += 1
                    last_time = log_time
                    index += 1
                elif channel.topic == TRUTH_COLUMNS:
                    log_time = last_time
                chunks.add(ids[channel.id], log_time, rec.data, rec.publish_time, rec.sequence)
                chunks.tick()
            for meta in later:
                writer.add_metadata(meta.name, dict(meta.metadata))
            writer.add_metadata("aligned", {"run_log": run_log.name, "records_aligned": str(aligned),
                                            "clock_offset_ns": str(offset), "topic_err": TOPIC_ERR})
            writer.finish()
        os.replace(tmp, truth_log)
    except (OSError, McapError, ValueError, KeyError, EOFError, struct.error, StopIteration,  # LogError too
            zstandard.ZstdError) as exc:
        tmp.unlink(missing_ok=True)
        raise LogError(f"{truth_log}: cannot align the truth log to {run_log.name}: {exc}") from None
    return aligned

