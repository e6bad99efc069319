"""``/hil/columns``: the /hil/cycle records again, a block of cycles per message, column by column (encode and decode).

/hil/cycle (one flat JSON object per cycle) is what Foxglove plots; decoding it costs ≈ 30 µs a cycle in Python,
which alone would hold a replay to 30× real time. Each /hil/columns message carries the same fields for up to
``BLOCK`` consecutive cycles as little-endian arrays — int64 for the integer fields (``INTEGER_FIELDS``), float64
for the others, NaN kept — each base64 in a JSON string, so a block decodes with one ``json.loads`` and one
``np.frombuffer`` per field. The values are the very floats of /hil/cycle (bit for bit: JSON writes floats with
``repr``, which round-trips). A crash loses at most the block in progress; replay then takes the remaining cycles
from /hil/cycle.
"""

from __future__ import annotations

import base64
import binascii
import json
from array import array
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.log.schemas import INTEGER_FIELDS, field_schema, object_schema

TOPIC_COLUMNS = "/hil/columns"
BLOCK = 100  # cycles per message: 0.1 s at 1 kHz
_ROWS = "rows"


COLUMNS_SCHEMA = "hil.CycleColumns"  # the MCAP schema name of /hil/columns


def columns_schema(fields: Sequence[str], descriptions: Mapping[str, str] | None = None,
                   name: str = COLUMNS_SCHEMA, of: str = "/hil/cycle") -> bytes:
    """JSON Schema of a block message: ``rows`` and one base64 string per field (``t_ns`` first).

    ``descriptions`` (field → text) default to the /hil/cycle ones; ``of`` names the topic the block repeats. The
    title says what it is: a copy for replay, not a topic to plot.
    """
    props: dict[str, dict[str, object]] = {_ROWS: {"type": "integer", "description": "records in this block"}}
    for f in ("t_ns", *fields):
        kind = "int64" if f in INTEGER_FIELDS else "float64"
        desc = (descriptions or {}).get(f) or str(field_schema(f).get("description", f))
        props[f] = {"type": "string", "contentEncoding": "base64",
                    "description": f"{desc}; {_ROWS} little-endian {kind} values"}
    title = f"{name}: {of} again in blocks of up to {BLOCK} records as base64 columns, for hil replay (plot {of})"
    return object_schema(title, props, f"Decoding a block costs one json.loads and one numpy.frombuffer per field "
                                       f"(about 0.05 us a record against 30 us for a {of} message)")


class ColumnBuffer:
    """Rows of /hil/cycle values (``t_ns`` first, then ``fields``) gathered into one /hil/columns message."""

    __slots__ = ("_cols", "_names", "rows")

    def __init__(self, fields: Sequence[str]) -> None:
        self._names = ("t_ns", *fields)
        self._cols: list[array[Any]] = [array("q") if f in INTEGER_FIELDS else array("d") for f in self._names]
        self.rows = 0

    def append(self, t_ns: int, values: Sequence[float]) -> None:
        """One cycle: ``values`` in field order (ints for the integer fields)."""
        cols = self._cols
        cols[0].append(t_ns)
        for col, v in zip(cols[1:], values, strict=True):
            col.append(v)
        self.rows += 1

    def encode(self) -> bytes:
        """The message of the rows so far, and start a new block."""
        for name, col in zip(self._names, self._cols, strict=True):
            if col.itemsize != 8:
                raise ValueError(f"column {name}: itemsize {col.itemsize}, need 8")
        data = _message(self.rows, [(name, col.tobytes()) for name, col in zip(self._names, self._cols, strict=True)])
        for col in self._cols:
            del col[:]
        self.rows = 0
        return data


class PackedColumns:
    """:class:`ColumnBuffer` fed with the run log's packed CYCLE payloads (``hil.log.wire``: ``t_ns`` then the
    fields, 8 little-endian bytes each, int64 or float64 — the very bytes of the columns): a row is kept as it came,
    and :meth:`encode` cuts the block into columns with numpy, instead of 30-odd appends a cycle. The same message
    byte for byte (tests/test_logwire.py)."""

    __slots__ = ("_names", "_payloads", "rows")

    def __init__(self, fields: Sequence[str]) -> None:
        self._names = ("t_ns", *fields)
        self._payloads: list[bytes] = []
        self.rows = 0

    def append(self, payload: bytes) -> None:
        """One cycle's CYCLE payload (8 bytes a column)."""
        if len(payload) != 8 * len(self._names):
            raise ValueError(f"a cycle payload of {len(payload)} bytes for {len(self._names)} columns")
        self._payloads.append(payload)
        self.rows += 1

    def encode(self) -> bytes:
        """The message of the rows so far, and start a new block."""
        raw = np.frombuffer(b"".join(self._payloads), dtype=np.uint8).reshape(self.rows, len(self._names), 8)
        data = _message(self.rows, [(name, raw[:, j, :].tobytes()) for j, name in enumerate(self._names)])
        self._payloads.clear()
        self.rows = 0
        return data


def _message(rows: int, columns: Sequence[tuple[str, bytes]]) -> bytes:
    """A /hil/columns message: ``rows``, then each column's little-endian bytes in base64, compact JSON."""
    doc: dict[str, object] = {_ROWS: rows}
    for name, raw in columns:
        doc[name] = base64.b64encode(raw).decode("ascii")
    return json.dumps(doc, separators=(",", ":")).encode()


def decode_columns(data: bytes, fields: Sequence[str]) -> dict[str, npt.NDArray[np.generic]]:
    """The arrays of one /hil/columns message (``t_ns`` and ``fields``); ValueError if it does not fit.

    A message as the writers write it (compact JSON, ``rows`` first, base64 strings, which hold no quote or
    backslash) is read where its columns sit, without parsing the others: a replay decodes 12,000 blocks of a
    10-minute log and wants fewer than half the columns. Anything else goes through ``json.loads``; either way the
    same arrays (tests/test_logwire.py).
    """
    fast = _decode_located(data, fields)
    if fast is not None:
        return fast
    doc = json.loads(data)
    if not isinstance(doc, dict) or not isinstance(doc.get(_ROWS), int):
        raise ValueError("a /hil/columns message is not an object with an integer 'rows'")
    rows = doc[_ROWS]
    out: dict[str, npt.NDArray[np.generic]] = {}
    for name in ("t_ns", *fields):
        text = doc.get(name)
        if not isinstance(text, str):
            raise ValueError(f"a /hil/columns message lacks the column {name!r}")
        a = np.frombuffer(base64.b64decode(text), dtype="<i8" if name in INTEGER_FIELDS else "<f8")
        if a.shape[0] != rows:
            raise ValueError(f"/hil/columns column {name!r} has {a.shape[0]} values, the block {rows} rows")
        out[name] = a
    return out


_ROWS_HEAD = b'{"' + _ROWS.encode() + b'":'


def _decode_located(data: bytes, fields: Sequence[str]) -> dict[str, npt.NDArray[np.generic]] | None:
    """:func:`decode_columns` of a message of the writers' own layout, or None (then it is parsed as JSON).

    One walk over ``{"rows":N,"key":"base64",...}``: each key and its string located by the next quote.
    """
    if not data.startswith(_ROWS_HEAD) or b"\\" in data:
        return None
    pos = data.find(b",", len(_ROWS_HEAD))
    try:
        rows = int(data[len(_ROWS_HEAD):pos])
    except ValueError:
        return None
    spans: dict[bytes, tuple[int, int]] = {}
    while pos >= 0 and data.startswith(b',"', pos):
        key_end = data.find(b'":"', pos + 2)
        if key_end < 0:
            return None
        value_end = data.find(b'"', key_end + 3)
        if value_end < 0:
            return None
        key = data[pos + 2:key_end]
        if key in spans:  # twice: JSON keeps the last, let it say so
            return None
        spans[key] = (key_end + 3, value_end)
        pos = value_end + 1
    if pos != len(data) - 1 or data[pos:] != b"}":
        return None
    out: dict[str, npt.NDArray[np.generic]] = {}
    for name in ("t_ns", *fields):
        span = spans.get(name.encode())
        if span is None:
            return None  # the JSON path names what is missing
        try:
            raw = binascii.a2b_base64(data[span[0]:span[1]], strict_mode=True)
        except binascii.Error:
            return None
        a = np.frombuffer(raw, dtype="<i8" if name in INTEGER_FIELDS else "<f8")
        if a.shape[0] != rows:
            raise ValueError(f"/hil/columns column {name!r} has {a.shape[0]} values, the block {rows} rows")
        out[name] = a
    return out
