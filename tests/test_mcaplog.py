"""The run log: written through its thread, read back indexed and streaming; truncation, crash, full disk."""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.writer import Writer

from hil.log.columns import BLOCK, TOPIC_COLUMNS, decode_columns
from hil.log.errors import LogError
from hil.log.read import ReadMode, RunLogReader
from hil.log.runlog import RunLog, config_metadata
from hil.log.schemas import CYCLE_HEAD, TOPIC_CYCLE, TOPIC_EVENTS, TOPIC_FRAMES, EventKind, LogLevel
from hil.timing import RunClock

ROOT = Path(__file__).resolve().parents[1]
OBSERVERS = ("proposed", "conventional", "rigid")
N_CYCLES = 3000
FRAMES_PER_CYCLE = 5
BASE_NS = 7_000_000_000_000_000  # a monotonic time far past this machine's: the log takes the run's clock only
OFFSET_NS = 1_234_567_890_123_456_789 - BASE_NS  # epoch − monotonic of that clock
END_NS = BASE_NS + N_CYCLES * 1_000_000  # the run's clock at the close
CLOCK = RunClock(OFFSET_NS, lambda: END_NS)


@dataclass(frozen=True)
class Est:
    theta_l: float
    omega_l: float
    theta_m: float
    omega_m: float


@dataclass(frozen=True)
class Rec:
    """Shaped like drivers.monitor.FrameRecord (bus_timestamp instead of can.Message.timestamp)."""

    t_ns: int
    bus_timestamp: float
    arbitration_id: int
    dlc: int
    data: bytes
    is_rx: bool


@dataclass(frozen=True)
class Written:
    cycles: list[dict[str, float | int]]
    frames: list[tuple[int, float, int, bytes, bool, bool]]  # t_ns, bus_timestamp, id, data, rx, extended
    events: list[tuple[int, EventKind, str]]
    fields: tuple[str, ...]


def _produce(log: RunLog, n: int = N_CYCLES, seed: int = 5) -> Written:
    """n cycles with 5 frames each and an event every 500 cycles; strictly increasing synthetic log times."""
    rng = np.random.default_rng(seed)
    cycles, frames, events = [], [], []
    for k in range(n):
        t_ns = BASE_NS + k * 1_000_000
        vals = [float(v) for v in rng.normal(size=len(CYCLE_HEAD) - 4 + 4 * len(OBSERVERS) + 1)]
        head = (k, k * 1e-3, int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)), *vals[:6])
        if k == 1234:
            head = (*head[:6], math.nan, *head[7:])  # a NaN acc_l survives as null → NaN
        ests = [Est(*vals[6 + 4 * i: 10 + 4 * i]) if i % 2 else tuple(vals[6 + 4 * i: 10 + 4 * i])
                for i in range(len(OBSERVERS))]
        late, compute = int(rng.integers(0, 400_000)), int(rng.integers(0, 300_000))
        log.cycle(t_ns, head, ests, late, compute, (vals[-1],))
        flat = [*head]
        for e in ests:
            flat += [e.theta_l, e.omega_l, e.theta_m, e.omega_m] if isinstance(e, Est) else list(e)
        flat += [late * 1e-3, compute * 1e-3, vals[-1]]
        row = dict(zip(log.fields, flat, strict=True))
        errs = {f"{o}_err": row[f"{o}_theta_l"] - row["theta_l"] for o in OBSERVERS}  # the writer adds these
        cycles.append({"t_ns": t_ns, **row, **errs})
        for i in range(FRAMES_PER_CYCLE):
            f_ns = t_ns + 1000 * (i + 1)
            data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 9)), dtype=np.uint8))
            ext = i == 3
            cob = int(rng.integers(0, 1 << 29 if ext else 0x800))
            ts = float(rng.uniform(0, 1e5))
            rx = bool(i % 2)
            if i == 4:
                log.frame(f_ns, Rec(f_ns, ts, cob, len(data), data, rx), rx)
            else:
                log.frame(f_ns, can.Message(arbitration_id=cob, data=data, is_extended_id=ext, timestamp=ts), rx)
            frames.append((f_ns, ts, cob, data, rx, ext))
        if k % 500 == 0:
            e_ns = t_ns + 9000
            kind = EventKind.STATE if k else EventKind.START
            log.event(e_ns, kind, f"cycle {k} ✓")
            events.append((e_ns, kind, f"cycle {k} ✓"))
        if k % 200 == 0:
            time.sleep(0.002)  # like a loop: let the writer keep up so nothing is dropped
    return Written(cycles, frames, events, log.fields)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Written]:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    meta = {"config": {"yaml": "plant: {J_m: 1}\n"}, "observer": {"gain": "[1, 2, 3, 4]", "certificate": "ok"}}
    with RunLog(path, OBSERVERS, meta, extra_fields=("tau_load",), clock=CLOCK, t0_ns=BASE_NS, chunk_size=32 * 1024,
                flush_interval=10.0) as log:
        w = _produce(log)
        assert log.failed is None
        assert log.dropped == 0
    log.close()  # idempotent
    assert len(log.chunk_close_ns) > 10
    return path, w


def _same(a: float | int, b: float | int) -> bool:
    return (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)) or a == b


@pytest.mark.parametrize("mode", [ReadMode.INDEXED, ReadMode.STREAMING], ids=["indexed", "streaming"])
def test_round_trip_every_message(written: tuple[Path, Written], mode: ReadMode) -> None:
    path, w = written
    r = RunLogReader(path, mode)
    assert r.mode is mode and r.complete and not r.truncated
    assert r.fields() == w.fields
    cycles = list(r.cycles())
    assert len(cycles) == N_CYCLES
    for got, want in zip(cycles, w.cycles, strict=True):
        assert got.keys() == want.keys()
        assert all(_same(got[k], want[k]) for k in want), (got, want)
    assert math.isnan(cycles[1234]["acc_l"])
    assert isinstance(cycles[7]["counts_m"], int) and isinstance(cycles[7]["cycle"], int)
    frames = list(r.frames())
    assert [(f.t_ns, f.bus_timestamp, f.id, f.data, f.rx, f.is_extended) for f in frames] == w.frames
    assert all(f.dlc == len(f.data) and f.t == pytest.approx((f.t_ns - BASE_NS) * 1e-9) for f in frames)
    assert not any(f.is_error for f in frames)
    events = list(r.events())
    assert [(e.t_ns, e.kind, e.message) for e in events[:-1]] == w.events
    assert all((e.level, e.name, e.file) == (LogLevel.INFO, "hil", "tests/test_mcaplog.py") and e.line > 0
               for e in events[:-1])  # foxglove.Log: the process, the source file and line that logged it
    assert events[-1].kind is EventKind.SUMMARY and events[-1].name == "hil.log.writer"
    assert events[-1].t_ns == END_NS  # stamped with the run's clock at the close, not the writer's
    assert events[-1].message == (f"cycles={N_CYCLES} frames={N_CYCLES * FRAMES_PER_CYCLE} "
                                  f"events={len(w.events) + 1} dropped_cycles=0 dropped_frames=0 dropped_events=0")
    meta = r.metadata()
    assert meta["config"] == {"yaml": "plant: {J_m: 1}\n"}
    assert meta["observer"]["certificate"] == "ok"
    assert meta["versions"]["mcap"] and meta["versions"]["python"] == sys.version.split()[0]
    assert meta["host"]["hostname"]
    assert r.summary() == {"cycles": N_CYCLES, "frames": N_CYCLES * FRAMES_PER_CYCLE, "events": len(w.events) + 1,
                           "dropped_cycles": 0, "dropped_frames": 0, "dropped_events": 0}


@pytest.mark.parametrize("mode", [ReadMode.INDEXED, ReadMode.STREAMING], ids=["indexed", "streaming"])
def test_columns_hold_every_cycle_bit_for_bit(written: tuple[Path, Written], mode: ReadMode) -> None:
    """/hil/columns repeats /hil/cycle exactly: the same floats bit for bit (NaN kept), ints as int64, in order."""
    path, w = written
    r = RunLogReader(path, mode)
    blocks = [decode_columns(d, w.fields) for d in r.message_data(TOPIC_COLUMNS)]
    assert [len(b["t_ns"]) for b in blocks] == [BLOCK] * (N_CYCLES // BLOCK) + ([N_CYCLES % BLOCK] if N_CYCLES % BLOCK else [])
    for name in ("t_ns", *w.fields):
        got = np.concatenate([b[name] for b in blocks])
        want = [c[name] for c in w.cycles]
        if got.dtype == np.int64:
            assert got.tolist() == want, name
        else:
            want_a = np.array(want, dtype=np.float64)
            assert np.array_equal(got.view(np.int64), want_a.view(np.int64)), name  # bitwise, NaN included
    assert math.isnan(np.concatenate([b["acc_l"] for b in blocks])[1234])


def test_columns_message_that_does_not_fit_is_refused() -> None:
    with pytest.raises(ValueError, match="rows"):
        decode_columns(b'{"t_ns": ""}', ())
    with pytest.raises(ValueError, match="lacks the column 'cycle'"):
        decode_columns(b'{"rows": 0, "t_ns": ""}', ("cycle",))
    with pytest.raises(ValueError, match="has 1 values, the block 2 rows"):
        decode_columns(b'{"rows": 2, "t_ns": "AAAAAAAAAAA="}', ())


def test_statistics_indexed_equal_a_streaming_count(written: tuple[Path, Written]) -> None:
    path, w = written
    indexed = RunLogReader(path, ReadMode.INDEXED).statistics()
    streamed = RunLogReader(path, ReadMode.STREAMING).statistics()
    assert indexed == streamed
    assert indexed.message_counts == {TOPIC_CYCLE: N_CYCLES, TOPIC_FRAMES: N_CYCLES * FRAMES_PER_CYCLE,
                                      TOPIC_EVENTS: len(w.events) + 1, TOPIC_COLUMNS: -(-N_CYCLES // BLOCK)}
    assert indexed.message_start_time == BASE_NS + OFFSET_NS  # log_time = t_ns + the run clock's offset
    assert indexed.message_end_time == END_NS + OFFSET_NS  # the summary event, at the close
    assert indexed.metadata_count == 6  # log, versions, host, config, observer, summary
    assert indexed.chunk_count > 10


def test_mcap_library_summary_and_schemas(written: tuple[Path, Written]) -> None:
    """The mcap reader's own view: indexed summary complete, JSON Schemas that describe every message."""
    path, _w = written
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
        assert summary is not None and summary.statistics is not None
        assert {c.topic for c in summary.channels.values()} == {TOPIC_CYCLE, TOPIC_FRAMES, TOPIC_EVENTS,
                                                                 TOPIC_COLUMNS}
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)  # message indexes present
        assert sum(summary.statistics.channel_message_counts.values()) == summary.statistics.message_count
    with open(path, "rb") as fh:
        seen: dict[str, int] = {}
        for schema, channel, msg in NonSeekingReader(fh).iter_messages(log_time_order=False):
            assert schema is not None
            doc, sch = json.loads(msg.data), json.loads(schema.data)
            assert set(sch["required"]) <= set(doc) == set(sch["properties"])
            t_ns = decode_columns(msg.data, ())["t_ns"][-1] if channel.topic == TOPIC_COLUMNS else doc["t_ns"]
            assert msg.log_time == msg.publish_time == t_ns + OFFSET_NS  # one clock, on the epoch
            for key, value in doc.items():
                prop = sch["properties"][key]
                if "oneOf" in prop:  # foxglove.Log's level: one of the enumerated constants
                    assert value in [c["const"] for c in prop["oneOf"]], (key, value)
                    continue
                want = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
                got = {bool: "boolean", int: "integer", float: "number", str: "string", type(None): "null",
                       dict: "object", list: "array"}[type(value)]
                assert got in want or (got == "integer" and "number" in want), (key, value, want)
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen[TOPIC_CYCLE] == N_CYCLES
    cycle_schema = next(json.loads(s.data) for s in summary.schemas.values() if s.name == "hil.Cycle")
    for obs in OBSERVERS:
        for part in ("theta_l", "omega_l", "theta_m", "omega_m", "err"):
            assert f"{obs}_{part}" in cycle_schema["properties"]
    assert "estimate - load encoder" in cycle_schema["properties"]["proposed_err"]["description"]


def _chunk_cut(path: Path, j: int) -> tuple[int, int, int]:
    with open(path, "rb") as fh:
        summary = SeekingReader(fh).get_summary()
    assert summary is not None
    ci = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)[j]
    return ci.chunk_start_offset, ci.chunk_length, ci.message_start_time


@pytest.mark.parametrize("where", ["mid-chunk", "chunk-boundary"])
def test_truncated_copy_yields_complete_chunks(written: tuple[Path, Written], tmp_path: Path, where: str) -> None:
    path, w = written
    start, length, first_ns = _chunk_cut(path, 5)
    cut = start + length // 2 if where == "mid-chunk" else start
    bad = tmp_path / "cut.mcap"
    with open(path, "rb") as src, open(bad, "wb") as dst:
        dst.write(src.read(cut))
    with pytest.raises(LogError, match=r"cut\.mcap: truncated"):
        RunLogReader(bad, ReadMode.INDEXED)
    r = RunLogReader(bad)
    assert r.mode is ReadMode.STREAMING and r.truncated and not r.complete
    cycles = list(r.cycles())
    first_ns -= OFFSET_NS  # the chunk index holds log times
    want = [c for c in w.cycles if int(c["t_ns"]) < first_ns]  # chunks 0..4 hold exactly the earlier messages
    assert 0 < len(cycles) == len(want) < N_CYCLES
    assert all(all(_same(g[k], c[k]) for k in c) for g, c in zip(cycles, want, strict=True))
    assert [f.t_ns for f in r.frames()] == [f[0] for f in w.frames if f[0] < first_ns]
    assert r.summary() is None  # never closed
    assert r.metadata()["config"] == {"yaml": "plant: {J_m: 1}\n"}  # written at open, before the chunks
    st = r.statistics()
    assert st.chunk_count == 5 and st.message_counts[TOPIC_CYCLE] == len(want)


def test_reader_errors(tmp_path: Path, written: tuple[Path, Written]) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello, not an mcap file at all")
    with pytest.raises(LogError, match=r"notes\.txt: not an MCAP file"):
        RunLogReader(text)
    with pytest.raises(LogError, match="cannot open"):
        RunLogReader(tmp_path / "missing.mcap")
    only = tmp_path / "only_cycle.mcap"
    with open(only, "wb") as fh:
        wr = Writer(fh)
        wr.start()
        sid = wr.register_schema("x", "jsonschema", b"{}")
        cid = wr.register_channel(TOPIC_CYCLE, "json", sid)
        wr.add_message(cid, 1, b"{}", 1)
        wr.finish()
    for mode in (ReadMode.INDEXED, ReadMode.STREAMING):
        with pytest.raises(LogError, match=r"only_cycle\.mcap: no topic /can/frames"):
            list(RunLogReader(only, mode).frames())
    # a flipped byte inside a chunk of a complete file is corruption, reported (CRC), not a silent stop
    path, _ = written
    start, length, _ = _chunk_cut(path, 2)
    bad = tmp_path / "flipped.mcap"
    shutil.copy(path, bad)
    with open(bad, "r+b") as fh:
        fh.seek(start + length - 100)
        b = fh.read(1)
        fh.seek(start + length - 100)
        fh.write(bytes([b[0] ^ 0xFF]))
    with pytest.raises(LogError, match=r"flipped\.mcap"):
        list(RunLogReader(bad, ReadMode.STREAMING).cycles())


def test_config_metadata_is_json_of_the_resolved_config() -> None:
    from hil.config import load_config

    cfg = load_config(ROOT / "configs" / "paper.yaml")
    rec = config_metadata(cfg)
    doc = json.loads(rec["json"])
    assert rec["source"].endswith("paper.yaml")
    assert doc["plant"]["k1"] == 1.5e6 and doc["loop"]["wait"] == "spin"
    assert doc["controller"]["trajectory"]["kind"] == "sine"


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=40))
def test_any_float_round_trips(tmp_path: Path, values: list[float]) -> None:
    """Finite floats come back bit-identical (JSON via repr); NaN and ±inf, which JSON lacks, come back as NaN."""
    path = tmp_path / f"f{abs(hash(tuple(map(repr, values))))}.mcap"
    with RunLog(path, (), {}, extra_fields=("x",), clock=CLOCK, overwrite=True) as log:
        for k, v in enumerate(values):
            log.cycle(BASE_NS + k, (k, v, 0, 0, v, -v, v, v, v, v), [], 0, 0, (v,))
    got = [c["x"] for c in RunLogReader(path).cycles()]
    assert len(got) == len(values)
    for g, v in zip(got, values, strict=True):
        if math.isfinite(v):
            assert g == v and math.copysign(1.0, g) == math.copysign(1.0, v)  # -0.0 too
        else:
            assert math.isnan(g)
