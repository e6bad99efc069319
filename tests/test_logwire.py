"""The loop → writer-process records and the column blocks: encode then decode gives back the same values."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.log import wire as logwire
from hil.log.columns import ColumnBuffer, PackedColumns, decode_columns
from hil.log.schemas import EventKind, cycle_fields
from hil.log.wire import Kind

FIELDS = cycle_fields(("proposed", "rigid"))
I64 = st.integers(-(2**63), 2**63 - 1)
F64 = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _same(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)  # bit for bit: -0.0 and NaN payloads included


def _values(draw: st.DrawFn) -> list[float | int]:
    return [draw(I64) if f in ("cycle", "counts_m", "counts_l") else draw(F64) for f in FIELDS]


@given(st.data())
def test_cycle_round_trip(data: st.DataObject) -> None:
    layout = logwire.cycle_struct(FIELDS)
    t_ns, values = data.draw(I64), _values(data.draw)
    rec = logwire.make_cycle(layout, t_ns, values)
    # the documented layout, byte for byte: kind, length, then the payload of t_ns and the values
    assert rec == struct.pack("<BI", Kind.CYCLE, layout.size) + layout.pack(t_ns, *values)
    kind, n = logwire.HEAD.unpack_from(rec)
    assert kind == Kind.CYCLE and n == len(rec) - logwire.HEAD.size == 8 * (1 + len(FIELDS))
    t2, back = logwire.read_cycle(layout, rec[logwire.HEAD.size:])
    assert t2 == t_ns and len(back) == len(values)
    assert all((a == b) if isinstance(a, int) else _same(a, b) for a, b in zip(values, back, strict=True))


@given(I64, F64, st.integers(0, 2**29 - 1), st.integers(0, 15), st.binary(max_size=64), st.booleans(), st.booleans(),
       st.booleans())
def test_frame_round_trip(t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool, ext: bool,
                          err: bool) -> None:
    rec = logwire.make_frame(t_ns, ts, can_id, dlc, data, rx, ext, err)
    # the documented layout, byte for byte: kind, length, then t_ns, bus_timestamp, id, dlc, flags, n, data
    payload = struct.pack("<qdIBBB", t_ns, ts, can_id, dlc, rx | 2 * ext | 4 * err, len(data)) + data
    assert rec == struct.pack("<BI", Kind.FRAME, len(payload)) + payload
    kind, n = logwire.HEAD.unpack_from(rec)
    assert kind == Kind.FRAME and n == len(rec) - logwire.HEAD.size
    t2, ts2, id2, dlc2, data2, rx2, ext2, err2 = logwire.read_frame(rec[logwire.HEAD.size:])
    assert (t2, id2, dlc2, data2, rx2, ext2, err2) == (t_ns, can_id, dlc, data, rx, ext, err) and _same(ts, ts2)


@given(I64, st.sampled_from(list(EventKind)), st.text(max_size=200), st.text(max_size=80), st.integers(0, 2**32 - 1))
def test_event_round_trip(t_ns: int, kind: EventKind, text: str, file: str, line: int) -> None:
    rec = logwire.make_event(t_ns, kind, text, file, line)
    assert logwire.HEAD.unpack_from(rec)[0] == Kind.EVENT
    t2, kind2, text2, file2, line2 = logwire.read_event(rec[logwire.HEAD.size:])
    assert (t2, kind2, line2) == (t_ns, kind, line)
    assert text2 == text.encode("utf-8", "replace").decode("utf-8", "replace")  # lone surrogates become '?'
    assert file2 == file.encode("utf-8", "replace").decode("utf-8", "replace")


@given(I64, I64, st.lists(F64, min_size=8, max_size=8))
def test_truth_round_trip(t_ns: int, pub: int, values: list[float]) -> None:
    rec = logwire.make_truth(t_ns, pub, values)
    assert rec == struct.pack("<BI", Kind.TRUTH, 80) + struct.pack("<qq8d", t_ns, pub, *values)  # the layout
    assert logwire.HEAD.unpack_from(rec)[0] == Kind.TRUTH
    t2, pub2, back = logwire.read_truth(rec[logwire.HEAD.size:])
    assert (t2, pub2) == (t_ns, pub) and all(_same(a, b) for a, b in zip(values, back, strict=True))


def test_a_value_that_does_not_fit_its_field_is_refused() -> None:
    layout = logwire.cycle_struct(FIELDS)
    values: list[float | int] = [0.0] * len(FIELDS)
    values[FIELDS.index("counts_m")] = 1.5  # an int64 field
    with pytest.raises(struct.error):
        logwire.make_cycle(layout, 0, values)


@given(st.lists(st.data(), min_size=1, max_size=30))
def test_column_block_round_trip(rows: list[st.DataObject]) -> None:
    buf = ColumnBuffer(FIELDS)
    packed = PackedColumns(FIELDS)  # the run log writer's: fed the CYCLE payloads as they came
    layout = logwire.cycle_struct(FIELDS)
    want = []
    for d in rows:
        t_ns, values = d.draw(I64), _values(d.draw)
        buf.append(t_ns, values)
        packed.append(logwire.make_cycle(layout, t_ns, values)[logwire.HEAD.size:])
        want.append((t_ns, values))
    assert buf.rows == packed.rows == len(rows)
    message = buf.encode()
    assert packed.encode() == message  # byte for byte
    cols = decode_columns(message, FIELDS)
    # the same message laid out otherwise (spaces after the separators) takes the JSON path: the same arrays
    spaced = decode_columns(json.dumps(json.loads(message)).encode(), FIELDS)
    assert cols.keys() == spaced.keys()
    assert all(a.dtype == spaced[k].dtype and a.tobytes() == spaced[k].tobytes() for k, a in cols.items())
    some = decode_columns(message, FIELDS[:2])  # the located path with fewer columns
    assert all(some[k].tobytes() == cols[k].tobytes() for k in some)
    assert buf.rows == packed.rows == 0  # encode starts a new block
    assert cols["t_ns"].tolist() == [t for t, _v in want]
    for i, f in enumerate(FIELDS):
        got = cols[f]
        if got.dtype == np.int64:
            assert got.tolist() == [v[i] for _t, v in want]
        else:
            assert all(_same(float(g), v[i]) for g, (_t, v) in zip(got, want, strict=True)), f
