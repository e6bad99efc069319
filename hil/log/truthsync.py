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
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hil.log.columns import TOPIC_COLUMNS, decode_columns
from hil.log.errors import LogError
from hil.log.read import RunLogReader
from hil.log.schemas import META_LOG, err_fields, object_schema
from hil.log.split import META_SPLIT
from hil.log.truth import TOPIC
from hil.log.truth import TOPIC_COLUMNS as TRUTH_COLUMNS

TOPIC_ERR = "/plant/observer_err"


def _cycles(reader: RunLogReader, observers: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(cycle, t_ns, θl estimates (n, observers)) of every cycle of the run log, in order."""
    est = [f"{o}_theta_l" for o in observers]
    if reader.complete and TOPIC_COLUMNS in reader.topics():
        blocks = [decode_columns(d, ("cycle", *est)) for d in reader.message_data(TOPIC_COLUMNS)]
        if blocks:
            cyc = np.concatenate([b["cycle"] for b in blocks])
            t_ns = np.concatenate([b["t_ns"] for b in blocks])
            return cyc, t_ns, np.stack([np.concatenate([b[f] for b in blocks]) for f in est], axis=1)
    docs = list(reader.cycles())
    return (np.array([d["cycle"] for d in docs], dtype=np.int64), np.array([d["t_ns"] for d in docs], dtype=np.int64),
            np.array([[d[f] for f in est] for d in docs], dtype=np.float64).reshape(len(docs), len(est)))


def align_truth(run_log: Path, truth_log: Path) -> int:
    """Rewrite ``truth_log`` onto ``run_log``'s cycles (see the module); returns the number of records aligned.

    Raises :class:`LogError` (naming the file) when either log cannot be read or the new file cannot be written.
    """
    reader = RunLogReader(run_log)
    offset = reader.clock_offset_ns()
    if offset is None:
        raise LogError(f"{run_log}: a log of format 1 or 2 has no clock offset to align a truth log to")
    observers = tuple(o for o in reader.metadata()[META_LOG].get("observers", "").split(",") if o)
    cyc, t_ns, est = _cycles(reader, observers)
    base = int(cyc.min()) if cyc.size else 0  # a part of a split log starts at its first cycle
    row = np.full(int(cyc.max()) + 1 - base if cyc.size else 0, -1, dtype=np.int64)
    row[cyc - base] = np.arange(cyc.size)
    names = err_fields(observers)
    err_schema = object_schema("plant_observer_err", {
        "cycle": {"type": "integer", "description": "cycle index k = SYNC index of the truth record"},
        **{n: {"type": ["number", "null"], "description": f"observer {o}: estimate - true link angle, "
                                                          f"{o}_theta_l - /plant/truth theta_l [rad]"}
           for n, o in zip(names, observers, strict=True)}},
        "the observers' link-angle errors against the emulator's true link angle, at the cycle's log_time")
    tmp = truth_log.with_name(truth_log.name + ".part")
    aligned = 0
    try:
        with open(truth_log, "rb") as src, open(tmp, "wb") as dst:
            mcap = make_reader(src)
            header = mcap.get_header()
            writer = Writer(dst, chunk_size=1 << 20, compression=CompressionType.ZSTD)
            writer.start(profile=header.profile, library=header.library)
            for meta in mcap.iter_metadata():  # first, as the emulator wrote them: a reader finds them at the head
                writer.add_metadata(meta.name, dict(meta.metadata))
            ids: dict[int, int] = {}
            sid = writer.register_schema("plant_observer_err", "jsonschema", err_schema)
            err_channel = writer.register_channel(TOPIC_ERR, "json", sid)
            split = {m.name: m for m in mcap.iter_metadata()}.get(META_SPLIT)
            index = int(split.metadata["first_cycle"]) if split is not None else 0  # SYNC index of the next record
            last_time = 0  # log_time of the last /plant/truth record written
            for schema, channel, msg in mcap.iter_messages(log_time_order=False):
                if channel.id not in ids:
                    s_id = 0 if schema is None else writer.register_schema(schema.name, schema.encoding, schema.data)
                    ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, s_id,
                                                              dict(channel.metadata))
                log_time = msg.log_time
                if channel.topic == TOPIC:
                    r = int(row[index - base]) if 0 <= index - base < row.size else -1
                    if r >= 0:
                        log_time = int(t_ns[r]) + offset
                        true_l = float(json.loads(msg.data)["theta_l"])
                        doc = {"cycle": index, **{n: _finite(float(est[r, j]) - true_l) for j, n in enumerate(names)}}
                        writer.add_message(err_channel, log_time, json.dumps(doc).encode(), log_time, aligned)
                        aligned += 1
                    last_time = log_time
                    index += 1
                elif channel.topic == TRUTH_COLUMNS:
                    log_time = last_time
                writer.add_message(ids[channel.id], log_time, msg.data, msg.publish_time, msg.sequence)
            writer.add_metadata("aligned", {"run_log": run_log.name, "records_aligned": str(aligned),
                                            "clock_offset_ns": str(offset), "topic_err": TOPIC_ERR})
            writer.finish()
        os.replace(tmp, truth_log)
    except (OSError, McapError, ValueError, KeyError) as exc:
        tmp.unlink(missing_ok=True)
        raise LogError(f"{truth_log}: cannot align the truth log to {run_log.name}: {exc}") from None
    return aligned


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
