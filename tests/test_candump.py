"""The candump trace of a run, read back with python-can's log reader, matches /can/frames frame for frame."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from drivers.monitor import FrameRecord
from hil.log.candump import export_candump
from hil.log.read import RunLogReader
from hil.log.runlog import RunLog


@pytest.fixture
def log(tmp_path: Path) -> Path:
    path = tmp_path / "run.mcap"
    with RunLog(path, ["proposed"], {}) as rl:
        t0 = 1_000_000_000
        rl.frame(t0, FrameRecord(t0, 0.0, 0x080, 0, b"", False), False)
        for k in range(200):
            t = t0 + k * 1_000_000
            rl.frame(t + 10_000, FrameRecord(t + 10_000, 5000.0 + k * 1e-3, 0x181, 8,
                                             bytes([0x37, 0x02, k & 0xFF, 0, 0, 0, 0x10, 0]), True), True)
            rl.frame(t + 20_000, FrameRecord(t + 20_000, 0.0, 0x201, 4, bytes([0x0F, 0, k & 0xFF, 0]), False), False)
        rl.frame(t0 + 300_000_000, FrameRecord(t0 + 300_000_000, 0.0, 0x000, 2, b"\x02\x01", False), False)
    return path


def test_trace_matches_frames(log: Path, tmp_path: Path) -> None:
    out = tmp_path / "run.log"
    n = export_candump(log, out)
    frames = list(RunLogReader(log).frames())
    assert n == len(frames) == 402
    read = list(can.CanutilsLogReader(out))
    assert len(read) == len(frames)
    for f, m in zip(frames, read, strict=True):
        assert (m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id) == (f.id, f.data, f.dlc, False)
        if f.rx:
            assert m.timestamp == pytest.approx(f.bus_timestamp, abs=1e-6)
    # one clock: timestamps follow the order of the log
    ts = [m.timestamp for m in read]
    assert ts == sorted(ts)
    # candump -l layout: "(seconds) can0 ID#DATA" (python-can appends R/T for the direction)
    assert out.read_text().splitlines()[1].split()[1:3] == ["can0", "181#3702000000001000"]
