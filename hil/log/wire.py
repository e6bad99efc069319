"""The records the control loop hands to its log-writer process (encode and decode side by side).

A record is ``kind`` (u8) and the payload length (u32), then the payload, little-endian:

- CYCLE: ``t_ns`` (i64), then one value per /hil/cycle field — i64 for ``INTEGER_FIELDS``, f64 for the rest —
  exactly the values that become the JSON message (packing an f64 is exact);
- FRAME: ``t_ns`` (i64), ``bus_timestamp`` (f64), ``id`` (u32), ``dlc`` (u8), ``flags`` (u8: 1 received,
  2 extended identifier, 4 error frame), ``n`` (u8), ``data[n]``;
- EVENT: ``t_ns`` (i64), ``kind`` (u8, :class:`~hil.log.schemas.EventKind`), ``line`` (u32), ``m`` (u16), the
  source file (``m`` bytes of UTF-8) that logged it, the message in UTF-8;
- CLOSE: JSON of the producer's counts (items it dropped) and its clock at the close (``t_ns``); the writer
  finishes the file with its summary;
- METADATA: JSON ``{"name": …, "record": {str: str}}``, a metadata record known only after the file was opened
  (the drives' identities, read at bring-up);
- TRUTH (the emulator's truth log): ``t_ns`` (i64, plant time), ``publish_ns`` (i64), eight f64 (t, θl, ωl, θm,
  ωm, τm, τl, α_l).

Packing costs the loop ≈ 1 µs a record, against ≈ 8 µs for a JSON message (REFERENCE.md), and the JSON and MCAP
work then runs in another process, off the loop's GIL.
"""

from __future__ import annotations

import enum
import json
import struct
from collections.abc import Callable, Sequence
from typing import Any

from hil.log.schemas import INTEGER_FIELDS, EventKind

HEAD = struct.Struct("<BI")
_FRAME = struct.Struct("<qdIBBB")
_FRAME_RECORD = struct.Struct("<BI" + _FRAME.format[1:])  # HEAD and _FRAME in one pack (the loop logs 5 a cycle)
_EVENT = struct.Struct("<qBIH")
_RX, _EXTENDED, _ERROR = 1, 2, 4
_TRUTH = struct.Struct("<qq8d")
_TRUTH_RECORD = struct.Struct("<BI" + _TRUTH.format[1:])  # HEAD and _TRUTH in one pack: one a SYNC


class Kind(enum.IntEnum):
    CYCLE = 0
    FRAME = 1
    EVENT = 2
    CLOSE = 3
    TRUTH = 4
    METADATA = 5


_TRUTH_KIND = int(Kind.TRUTH)


def cycle_struct(fields: Sequence[str]) -> struct.Struct:
    """The payload layout of a CYCLE record: ``t_ns`` then ``fields``."""
    return struct.Struct("<q" + "".join("q" if f in INTEGER_FIELDS else "d" for f in fields))


def make_cycle(layout: struct.Struct, t_ns: int, values: Sequence[Any]) -> bytes:
    """A CYCLE record (``values`` in field order); struct.error if a value does not fit its field's type."""
    return cycle_packer(layout)(t_ns, values)


def cycle_packer(layout: struct.Struct) -> Callable[[int, Sequence[Any]], bytes]:
    """:func:`make_cycle` for one layout, made once: the head and the payload in one pack (one a cycle)."""
    whole = struct.Struct("<BI" + layout.format[1:])
    kind, size = int(Kind.CYCLE), layout.size

    def pack(t_ns: int, values: Sequence[Any]) -> bytes:
        return whole.pack(kind, size, t_ns, *values)

    return pack


def make_frame(t_ns: int, bus_timestamp: float, can_id: int, dlc: int, data: bytes, rx: bool,
               extended: bool = False, error: bool = False) -> bytes:
    """A FRAME record; the arguments in the order of :class:`drivers.monitor.FrameRecord`'s fields."""
    flags = (_RX if rx else 0) | (_EXTENDED if extended else 0) | (_ERROR if error else 0)
    n = len(data)
    return _FRAME_RECORD.pack(Kind.FRAME, _FRAME.size + n, t_ns, bus_timestamp, can_id, dlc, flags, n) + data


def make_event(t_ns: int, kind: EventKind, message: str, file: str = "", line: int = 0) -> bytes:
    where = file.encode("utf-8", "replace")[:0xFFFF]
    payload = _EVENT.pack(t_ns, kind, line, len(where)) + where + message.encode("utf-8", "replace")
    return HEAD.pack(Kind.EVENT, len(payload)) + payload


def make_close(counts: dict[str, int]) -> bytes:
    payload = json.dumps(counts).encode()
    return HEAD.pack(Kind.CLOSE, len(payload)) + payload


def make_metadata(name: str, record: dict[str, str]) -> bytes:
    payload = json.dumps({"name": name, "record": record}).encode()
    return HEAD.pack(Kind.METADATA, len(payload)) + payload


def read_metadata(payload: bytes) -> tuple[str, dict[str, str]]:
    """(name, record) of a METADATA payload."""
    doc = json.loads(payload)
    return str(doc["name"]), {str(k): str(v) for k, v in doc["record"].items()}


def read_cycle(layout: struct.Struct, payload: bytes) -> tuple[int, tuple[Any, ...]]:
    """(t_ns, values) of a CYCLE payload."""
    t_ns, *values = layout.unpack(payload)
    return t_ns, tuple(values)


def read_frame(payload: bytes) -> tuple[int, float, int, int, bytes, bool, bool, bool]:
    """(t_ns, bus_timestamp, id, dlc, data, rx, extended, error) of a FRAME payload."""
    t_ns, ts, can_id, dlc, flags, n = _FRAME.unpack_from(payload)
    return (t_ns, ts, can_id, dlc, payload[_FRAME.size:_FRAME.size + n], bool(flags & _RX),
            bool(flags & _EXTENDED), bool(flags & _ERROR))


def read_event(payload: bytes) -> tuple[int, EventKind, str, str, int]:
    """(t_ns, kind, message, file, line) of an EVENT payload."""
    t_ns, kind, line, m = _EVENT.unpack_from(payload)
    at = _EVENT.size + m
    return (t_ns, EventKind(kind), payload[at:].decode("utf-8", "replace"),
            payload[_EVENT.size:at].decode("utf-8", "replace"), line)


def make_truth(t_ns: int, publish_ns: int, values: Sequence[float]) -> bytes:
    return _TRUTH_RECORD.pack(_TRUTH_KIND, _TRUTH.size, t_ns, publish_ns, *values)


def read_truth(payload: bytes) -> tuple[int, int, tuple[float, ...]]:
    """(t_ns, publish_ns, (t, θl, ωl, θm, ωm, τm, τl, α_l)) of a TRUTH payload."""
    t_ns, publish_ns, *values = _TRUTH.unpack(payload)
    return t_ns, publish_ns, tuple(values)
