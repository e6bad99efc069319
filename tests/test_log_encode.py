"""The run log writer's fast paths write exactly what the slow ones did: the per-cycle JSON byte for byte as
``json.dumps`` (NaN and ±inf as null), and :class:`hil.log.mcapfast.FastWriter` the stock mcap writer's file."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, IndexType, Writer

from hil.log.encode import CycleJson, dumps, frame_doc, frame_json
from hil.log.mcapfast import UNBOUNDED_CHUNK, FastWriter, supported

floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-300, 1.5e16, 0.1])
ints = st.integers(min_value=-(2**63), max_value=2**63 - 1)


def _reference(doc: dict) -> bytes:
    """What the writer wrote before: compact json.dumps, non-finite floats as null."""
    clean = {k: None if (isinstance(v, float) and v != v) or v in (float("inf"), float("-inf")) else v
             for k, v in doc.items()}
    return json.dumps(clean, separators=(",", ":")).encode()


@settings(max_examples=300, deadline=None)
@given(floats, ints, floats, st.integers(0, 0x1FFFFFFF), st.integers(0, 15), st.binary(max_size=8), st.booleans(),
       st.booleans(), st.booleans())
def test_frame_json_is_json_dumps(t: float, t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool,
                                  ext: bool, err: bool) -> None:
    doc = frame_doc(t, t_ns, ts, can_id, dlc, data, rx, ext, err)
    got = frame_json(t, t_ns, ts, can_id, dlc, data, rx, ext, err)
    assert got == dumps(doc) == _reference(doc)
    assert json.loads(got)["data"] == list(data)


FIELDS = ("cycle", "t", "theta_l", "gap", "proposed_theta_l", "rigid_theta_l", "sync_wire")


@settings(max_examples=300, deadline=None)
@given(ints, ints, floats, floats, ints, floats, floats, floats)
def test_cycle_json_is_json_dumps(t_ns: int, cycle: int, t: float, theta: float, gap: int, prop: float, rigid: float,
                                  wire: float) -> None:
    enc = CycleJson(FIELDS, (("proposed_err", 4, 2), ("rigid_err", 5, 2)))
    values = (cycle, t, theta, gap, prop, rigid, wire)
    doc = {"t_ns": t_ns, **dict(zip(FIELDS, values, strict=True)), "proposed_err": prop - theta,
           "rigid_err": rigid - theta}
    assert enc.keys == ("t_ns", *FIELDS, "proposed_err", "rigid_err")
    assert enc.encode(t_ns, values) == dumps(doc) == _reference(doc)


def _file(writer_cls: type, messages: list[tuple[int, int, bytes]]) -> bytes:
    out = io.BytesIO()
    if writer_cls is FastWriter:
        w = FastWriter(out, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        assert w._fast
    else:
        w = Writer(out, chunk_size=UNBOUNDED_CHUNK, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
    w.start(profile="", library="test")
    sid = w.register_schema("s", SchemaEncoding.JSONSchema, b"{}")
    channels = [w.register_channel(f"/c{i}", MessageEncoding.JSON, sid) for i in range(3)]
    w.add_metadata("m", {"k": "v"})
    for i, (ch, t, data) in enumerate(messages):
        w.add_message(channels[ch], t, data, t, i)
        if i % 7 == 6:
            w.flush()  # a chunk closed, as the writer process's Chunks does
    w.finish()
    return out.getvalue()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2**63 - 1), st.binary(max_size=64)), max_size=40))
def test_the_fast_writer_writes_the_stock_writers_file(messages: list[tuple[int, int, bytes]]) -> None:
    fast, stock = _file(FastWriter, messages), _file(Writer, messages)
    assert fast == stock
    read = [(m.channel_id, m.log_time, m.data) for _s, _c, m in make_reader(io.BytesIO(fast)).iter_messages(
        log_time_order=False)]
    assert [(t, d) for _c, t, d in read] == [(t, d) for _ch, t, d in messages]


def test_the_stock_state_is_where_the_fast_writer_reads_it() -> None:
    w = Writer(io.BytesIO(), chunk_size=UNBOUNDED_CHUNK)
    assert supported(w)


@settings(max_examples=200, deadline=None)
@given(st.lists(floats | ints, min_size=1, max_size=6))
def test_object_json_is_json_dumps(values: list) -> None:
    """A decoded frame's signals: fixed keys, ints and floats (NaN and ±inf as null)."""
    from hil.log.encode import ObjectJson

    # keys that hold the letters of a non-finite value's repr: only the values are replaced
    keys = tuple(f"{('nan', 'inf', '-inf', 'signal')[i % 4]}_{i}" for i in range(len(values)))
    doc = dict(zip(keys, values, strict=True))
    assert ObjectJson(keys).encode(values) == dumps(doc) == _reference(doc)


def test_object_json_refuses_a_key_with_a_colon() -> None:
    """Keys are plain names: one with a colon is refused, as it always was."""
    from hil.log.encode import ObjectJson

    with pytest.raises(ValueError, match="colon"):
        ObjectJson(("t", "a:nan"))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_decoded_json_is_what_cantools_decodes(data: st.DataObject) -> None:
    """The writer's /can/decoded/<frame> message: the values cantools gives for the DBC of the same frames (an
    independent decoder), of the same types, in json.dumps's JSON."""
    import cantools

    from drivers.dbc import config_frames, render_dbc
    from hil.config import load_config
    from hil.log.writer import DecodedJson

    cfg = load_config(Path(__file__).resolve().parent.parent / "configs" / "paper.yaml")
    specs = [f for f in config_frames(cfg.drives, cfg.encoder.resolution) if f.signals]
    db = cantools.database.load_string(render_dbc(specs, "test"), database_format="dbc")
    spec = data.draw(st.sampled_from(specs))
    frame = data.draw(st.binary(min_size=spec.dlc, max_size=spec.dlc))
    want = db.decode_message(spec.can_id, frame, decode_choices=False)
    enc = DecodedJson(spec)
    assert enc.values(frame) == tuple(want.values())
    assert [type(v) for v in enc.values(frame)] == [type(v) for v in want.values()]
    assert enc.encode(frame) == dumps(dict(want))


@settings(max_examples=300, deadline=None)
@given(st.lists(floats, min_size=8, max_size=8))
def test_truth_json_is_json_dumps(values: list[float]) -> None:
    """The truth writer's /plant/truth message: json.dumps's own bytes (default separators; NaN stays NaN)."""
    from hil.log.truth import FIELDS
    from hil.log.truthproc import truth_json

    assert truth_json(tuple(values)) == json.dumps(dict(zip(FIELDS, values, strict=True))).encode()


@settings(max_examples=300, deadline=None)
@given(st.lists(floats, min_size=8, max_size=8))
def test_the_aligners_theta_l_is_json_loads(values: list[float]) -> None:
    """align_truth reads θl of each /plant/truth message without json.loads: the same float (NaN as NaN)."""
    from hil.log.truthproc import truth_json
    from hil.log.truthsync import _theta_l

    data = truth_json(tuple(values))
    want = json.loads(data)["theta_l"]
    got = _theta_l(data)
    assert got == want or (got != got and want != want)
    assert _theta_l(json.dumps({"theta_l": values[1]}, separators=(",", ":")).encode()) == want or want != want


# Both sides of each boundary of the two notations: [1e-5, 1e-4) is fixed in orjson and an exponent in Python;
# one-digit exponents are padded in Python; 1e16 is where Python's exponent starts for large numbers.
near_boundaries = st.tuples(st.floats(1e-6, 2e-4) | st.floats(1e15, 1e17) | st.floats(1e-10, 1e-6)
                            | st.floats(0.0, 1e-300), st.booleans()).map(lambda p: -p[0] if p[1] else p[0])


def _python_array(values: list) -> bytes:
    """The reference: each value as json.dumps writes it, a non-finite float as null."""
    return ("[" + ",".join("null" if isinstance(v, float) and not math.isfinite(v) else json.dumps(v)
                           for v in values) + "]").encode()


@settings(max_examples=500, deadline=None)
@given(st.lists(floats | ints | near_boundaries, max_size=40))
def test_number_array_writes_pythons_text(values: list) -> None:
    """orjson's digits with Python's notation: json.dumps's text for every int and float, null for NaN and ±inf."""
    from hil.log.encode import FAST, number_array

    assert FAST  # the pinned orjson passes the import-time check: the fast way is the one in use
    got = number_array(values)
    assert got == _python_array(values)
    assert json.loads(got) == [None if isinstance(v, float) and not math.isfinite(v) else v
                                            for v in values]


def test_number_array_at_the_notations_boundaries() -> None:
    from hil.log.encode import number_array

    values = [1e-4, 9.999999999999999e-05, 1e-05, 9.999999999999999e-06, 1.5e-05, -2e-05, 1e-07, -1e-09, 1e-10,
              5e-324, 10.00001, 100.00001, 9999999999999998.0, 1e16, -1e16, 1.2345678901234568e17, 0.0, -0.0]
    assert number_array(values) == _python_array(values)
    assert number_array([2**64]) is None  # beyond orjson's ints: the callers write it with %r


def test_without_the_fast_way_the_messages_are_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """Another orjson that fails the import-time check: the %r templates write the same bytes."""
    from hil.log import encode
    from hil.log.encode import ObjectJson
    from hil.log.truth import FIELDS
    from hil.log.truthproc import truth_json

    values = (0.1, 1.5e-05, -1e-07, math.nan, 2**70, 1e16, 3, -0.0)
    frame = (1.5e-05, 12, 9345.557857982123, 0x181, 8, bytes(range(8)), True, False, True)
    keys = tuple(f"k{i}" for i in range(len(values)))
    fast = (ObjectJson(keys).encode(values), truth_json(values[:3] + values[5:] + (0.5, 0.25)), frame_json(*frame))
    monkeypatch.setattr(encode, "FAST", False)
    assert encode.number_array(values) is None
    slow = (ObjectJson(keys).encode(values), truth_json(values[:3] + values[5:] + (0.5, 0.25)), frame_json(*frame))
    assert fast == slow
    assert slow[0] == _reference(dict(zip(keys, values, strict=True)))
    assert slow[1] == json.dumps(dict(zip(FIELDS, values[:3] + values[5:] + (0.5, 0.25), strict=True))).encode()
    assert slow[2] == dumps(frame_doc(*frame))
