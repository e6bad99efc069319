"""The one columnar reader: the records of a run log (/hil/cycle) or a truth log (/plant/truth) as numpy blocks.

Both logs write every record twice: once as a JSON message (what Foxglove plots) and, ``BLOCK`` records a message,
as base64 columns (:mod:`hil.log.columns`, what a replay decodes ≈ 100× faster). Each column block follows the
JSON records it repeats, so:

- a closed log (INDEXED) is read from its blocks alone; their total is checked against the statistics record;
- a log cut by a crash (STREAMING) is read from its blocks and, after the last block, from the JSON records;
- an old log without blocks (format 1) is read from the JSON records, ``batch`` a ``json.loads``.

Every problem is a one-line :class:`BadLogError` naming the file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.log.ahead import read_ahead
from hil.log.columns import BLOCK, TOPIC_COLUMNS, decode_columns
from hil.log.errors import BadLogError, LogError
from hil.log.parts import Reader, open_run
from hil.log.read import ReadMode
from hil.log.schemas import INTEGER_FIELDS, TOPIC_CYCLE
from hil.log.truth import TOPIC as TRUTH_TOPIC
from hil.log.truth import TOPIC_COLUMNS as TRUTH_COLUMNS_TOPIC

__all__ = ["CYCLES", "TRUTH", "Columns", "Stream", "TruthByCycle", "batches", "column_blocks", "open_truth"]

Columns = dict[str, np.ndarray]


@dataclass(frozen=True, slots=True)
class Stream:
    """A record stream written twice: ``rows`` (one JSON record a message) and ``columns`` (blocks of them)."""

    rows: str
    columns: str
    t_ns: bool  # the JSON records carry ``t_ns`` (a column block always does)


CYCLES = Stream(TOPIC_CYCLE, TOPIC_COLUMNS, t_ns=True)
TRUTH = Stream(TRUTH_TOPIC, TRUTH_COLUMNS_TOPIC, t_ns=False)


def column_blocks(reader: Reader, stream: Stream, fields: Sequence[str], *, batch: int = BLOCK,
                  side: MutableMapping[str, list[bytes]] | None = None) -> Iterator[Columns]:
    """Every record of ``stream`` as column blocks (``fields`` → array, plus ``t_ns`` for a stream that has it), in
    one pass that also collects the raw payloads of the ``side`` topics present in the log (e.g. /hil/events).

    Integer fields (:data:`hil.log.schemas.INTEGER_FIELDS`) are int64, the others float64 (JSON null → NaN).
    """
    path = reader.path
    try:
        topics = reader.topics()
        if stream.rows not in topics and stream.columns not in topics:
            raise BadLogError(f"{path}: no topic {stream.rows}")
        has_columns = stream.columns in topics
        blocks_only = has_columns and reader.mode is ReadMode.INDEXED
        extra = tuple(t for t in (side or {}) if t in topics)
        wanted = tuple(t for t in (stream.rows, stream.columns, *extra)
                       if t in topics and not (blocks_only and t == stream.rows))
        tail: list[bytes] = []  # JSON records not (yet) covered by a block
        rows = 0
        for tag, data in reader.tagged_data(wanted):
            topic = wanted[tag]
            if topic == stream.rows:
                tail.append(data)
                if not has_columns and len(tail) >= batch:
                    yield _rows_block(path, stream, tail, fields)
                    tail.clear()
            elif topic == stream.columns:
                try:
                    block = decode_columns(data, fields)
                except ValueError as exc:
                    raise BadLogError(f"{path}: {exc}") from None
                n = block["t_ns"].shape[0]
                if not blocks_only and n != len(tail):
                    raise BadLogError(f"{path}: a {stream.columns} block of {n} records follows {len(tail)} "
                                      f"{stream.rows} messages")
                rows += n
                tail.clear()
                yield block
            elif side is not None:
                side[topic].append(data)
        if tail:
            yield _rows_block(path, stream, tail, fields)
        if blocks_only and rows != (logged := reader.statistics().message_counts.get(stream.rows, 0)):
            raise BadLogError(f"{path}: {stream.columns} holds {rows} records, {stream.rows} {logged}")
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(str(exc)) from None


def _rows_block(path: Path, stream: Stream, rows: Sequence[bytes], fields: Sequence[str]) -> Columns:
    """JSON records as a column block, decoded with one ``json.loads``; null → NaN."""
    try:
        docs = json.loads(b"[" + b",".join(rows) + b"]")
        out: Columns = {}
        for f in (("t_ns",) if stream.t_ns else ()) + tuple(fields):
            if f in INTEGER_FIELDS:
                out[f] = np.array([d[f] for d in docs], dtype=np.int64)
            else:
                out[f] = np.array([math.nan if d[f] is None else d[f] for d in docs], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as exc:
        raise BadLogError(f"{path}: {stream.rows}: a message does not match the fields of the log ({exc})") from None
    return out


def batches(blocks: Iterator[Columns], rows: int) -> Iterator[Columns]:
    """Consecutive blocks joined into batches of at least ``rows`` records (fewer, larger numpy and kernel calls)."""
    parts: list[Columns] = []
    n = 0
    for b in blocks:
        parts.append(b)
        n += next(iter(b.values())).shape[0]
        if n >= rows:
            yield parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            parts, n = [], 0
    if parts:
        yield parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def open_truth(path: Path) -> Reader:
    """Open and check the emulator's truth log — all its parts when it is split (:mod:`hil.log.parts`) — (a
    :class:`BadLogError` naming it otherwise)."""
    try:
        reader = open_run(path)
        if TRUTH_TOPIC not in reader.topics():
            raise BadLogError(f"truth log {path}: no topic {TRUTH_TOPIC}")
    except BadLogError:
        raise
    except LogError as exc:
        raise BadLogError(f"truth log: {exc}") from None
    return reader


class TruthByCycle:
    """θl of the truth log by SYNC index, read block by block as increasing cycles are asked for (streamed).

    Truth record i is the state at SYNC i, and cycle k of the loop was sampled at SYNC k (no SYNC is sent before
    the loop starts). Cycles may be missing from a run log (none is logged while the loop waits for the very first
    TPDOs), so records are matched by the ``cycle`` field, not by position.
    """

    __slots__ = ("_base", "_done", "_it", "_theta", "matched")

    def __init__(self, reader: Reader, batch: int = 4096) -> None:
        # read by a forked child while the caller computes (a fifth of a 10-minute replay read in this process)
        self._it = read_ahead(lambda: column_blocks(reader, TRUTH, ("theta_l",), batch=batch), ("theta_l",),
                              f"truth log {reader.path}")
        self._base = 0  # SYNC index of self._theta[0]
        self._theta = np.empty(0)
        self._done = False
        self.matched = 0

    def theta_l(self, cycles: np.ndarray) -> np.ndarray:
        """θl at SYNC ``cycles`` (increasing, and not below an earlier call's); NaN past the log's end."""
        if cycles.size == 0:
            return np.empty(0)
        while not self._done and cycles[-1] >= self._base + self._theta.shape[0]:
            try:
                more = next(self._it, None)
            except BadLogError as exc:
                raise BadLogError(f"truth log: {exc}") from None
            if more is None:
                self._done = True
                break
            keep = max(0, min(int(cycles[0]) - self._base, self._theta.shape[0]))  # drop what is behind
            self._theta = np.concatenate((self._theta[keep:], more["theta_l"]))
            self._base += keep
        idx = cycles - self._base
        ok = (idx >= 0) & (idx < self._theta.shape[0])
        out = np.full(cycles.shape[0], math.nan)
        out[ok] = self._theta[idx[ok]]
        self.matched += int(np.count_nonzero(ok))
        return out
