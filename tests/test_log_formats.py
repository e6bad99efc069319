"""Logs written before format 3 still read and replay: tests/data/format2_run.mcap (+ .truth.mcap) is a 0.15 s
lockstep run of configs/paper.yaml written by the format-2 code (commit d368463, monotonic log times, hil.Event
events, hex frame data, no clock offset)."""

from __future__ import annotations

from pathlib import Path

from hil.analysis.replay import replay
from hil.log.read import RunLogReader
from hil.log.schemas import EventKind, LogLevel

DATA = Path(__file__).resolve().parent / "data"
LOG, TRUTH = DATA / "format2_run.mcap", DATA / "format2_run.truth.mcap"
CYCLES = 150


def test_format_2_log_replays_bit_identically() -> None:
    res = replay(LOG, truth=TRUTH, window=(0.0, None))
    assert res.cycles == CYCLES and not res.truncated and res.lockstep
    assert all(i.compared == CYCLES and i.mismatched == 0 for i in res.identity.values())
    assert res.scores.truth_cycles == CYCLES and set(res.scores.vs_truth) == set(res.observers)
    assert res.loop.end == f"completed {CYCLES} cycles" and not res.loop.safe_stop


def test_format_2_events_and_frames_read() -> None:
    r = RunLogReader(LOG)
    assert r.metadata()["log"]["format"] == "2" and r.clock_offset_ns() is None
    events = list(r.events())
    assert [e.kind for e in events] == [EventKind.START, EventKind.STATE, EventKind.STOP, EventKind.SUMMARY]
    assert all(e.level is LogLevel.INFO for e in events)  # the level of each kind, for an old log too
    frames = list(r.frames())
    assert len(frames) > 5 * CYCLES and not any(f.is_extended or f.is_error for f in frames)
    assert sum(f.id == 0x080 for f in frames) == CYCLES + 4
    assert all(f.rx == (f.bus_timestamp > 0) for f in frames)
