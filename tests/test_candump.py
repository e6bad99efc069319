"""The candump trace of a run: one clock with the run log, time order, the bus's channel; python-can reads it back."""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import pytest

from drivers.monitor import FrameRecord
from hil.log.candump import EMULATED, channel_name, export_candump
from hil.log.read import RunLogReader
from hil.log.runlog import RunLog
from hil.timing import RunClock

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_000_000_000
OFFSET = 1_797_000_000_123_456_789 - T0


@pytest.fixture
def log(tmp_path: Path) -> Path:
    """SYNC, a TPDO1 whose interface timestamp jitters against the master's clock, an RPDO1, per cycle."""
    path = tmp_path / "run.mcap"
    with RunLog(path, ["proposed"], {}, clock=RunClock(OFFSET, lambda: T0 + 400_000_000), can_channel="vcan0") as rl:
        rl.frame(T0, FrameRecord(T0, 0.0, 0x080, 0, b"", False), False)
        for k in range(200):
            t = T0 + k * 1_000_000
            jitter = 3e-3 if k % 2 else -3e-3  # the bus clock: ms off, either way (the old trace stepped back)
            rl.frame(t + 10_000, FrameRecord(t + 10_000, (t + OFFSET) * 1e-9 + jitter, 0x181, 8,
                                             bytes([0x37, 0x02, k & 0xFF, 0, 0, 0, 0x10, 0]), True), True)
            rl.frame(t + 20_000, FrameRecord(t + 20_000, 0.0, 0x201, 4, bytes([0x0F, 0, k & 0xFF, 0]), False), False)
        rl.frame(t0 := T0 + 300_000_000, FrameRecord(t0, 0.0, 0x000, 2, b"\x02\x01", False), False)
        rl.frame(t0 + 1, FrameRecord(t0 + 1, (t0 + OFFSET) * 1e-9, 0x1234567, 1, b"\xaa", True, is_extended=True), True)
    return path


def test_trace_is_the_run_clock_in_time_order(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.log"
    n = export_candump(log, out)
    frames = list(RunLogReader(log).frames())
    assert n == len(frames) == 403
    read = list(can.CanutilsLogReader(out))
    assert len(read) == len(frames)
    for f, m in zip(frames, read, strict=True):
        assert (m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id, m.is_rx) == (
            f.id, f.data, f.dlc, f.is_extended, f.rx)
        assert m.channel == "vcan0"  # the channel the log was opened with
    # every frame, sent or received, at its log_time (t_ns + the clock's offset), truncated to µs as candump does
    lines = out.read_text().splitlines()
    stamps = [line.split()[0].strip("()") for line in lines]
    assert stamps == [f"{(f.t_ns + OFFSET) // 10**9}.{(f.t_ns + OFFSET) % 10**9 // 1000:06d}" for f in frames]
    ts = [int(s.replace(".", "")) for s in stamps]
    assert all(b >= a for a, b in itertools.pairwise(ts))  # never a backward step
    assert lines[1].split()[1:] == ["vcan0", "181#3702000000001000", "R"]
    assert lines[-1].split()[1:] == ["vcan0", "01234567#AA", "R"]  # 29-bit identifiers as 8 hex digits


def test_a_format_2_log_gets_one_clock_too(tmp_path: Path) -> None:
    """A log written before the run's clock existed: the offset comes from its first received frame."""
    old = ROOT / "tests" / "data" / "format2_run.mcap"
    out = tmp_path / "old.log"
    frames = list(RunLogReader(old).frames())
    assert export_candump(old, out) == len(frames) > 500
    first = next(f for f in frames if f.rx)
    read = list(can.CanutilsLogReader(out))
    ts = [m.timestamp for m in read]
    assert ts == sorted(ts)
    assert read[frames.index(first)].timestamp == pytest.approx(first.bus_timestamp, abs=1e-6)
    assert {m.channel for m in read} == {EMULATED}


@pytest.mark.parametrize(("interface", "channel", "name"), [
    ("socketcan", "can0", "can0"), ("socketcan", "vcan0", "vcan0"), ("udp_multicast", "239.74.163.2", EMULATED),
    ("virtual", "test", EMULATED), ("socketcan", "can 0", EMULATED)])
def test_channel_name(interface: str, channel: str, name: str) -> None:
    assert channel_name(interface, channel) == name
