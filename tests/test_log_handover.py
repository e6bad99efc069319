"""The loop hands its records to the log's writer process once every ``HANDOVER_EVERY`` cycles, not every cycle
(each write wakes the writer's CPU: bench/stalls.py --alone), an event at once; nothing is lost either way."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hil.log import pipe
from hil.log.read import RunLogReader
from hil.log.runlog import RunLog
from hil.log.schemas import CYCLE_HEAD, EventKind
from hil.timing import RunClock

OBSERVERS = ("proposed",)


def _cycle(log: RunLog, k: int) -> None:
    head = (k, k * 1e-3, k, -k, *(0.5 * k,) * (len(CYCLE_HEAD) - 4))
    log.cycle(1_000_000_000 + k * 1_000_000, head, [(0.1 * k, 0.2, 0.3, 0.4)], 0, 0)


def test_a_write_every_handover_every_cycles_and_an_event_at_once(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "run.mcap"
    n = 10 * pipe.HANDOVER_EVERY
    with RunLog(path, OBSERVERS, {}, clock=RunClock.start(), t0_ns=1_000_000_000) as log:
        fd = log._pipe._proc.stdin.fileno()  # type: ignore[union-attr]
        writes: list[int] = []
        real = os.write

        def counting(f: int, data: bytes) -> int:
            if f == fd:
                writes.append(len(data))
            return real(f, data)

        monkeypatch.setattr(pipe.os, "write", counting)
        start = log._pipe._handovers
        for k in range(n):
            _cycle(log, k)
            if (start + k + 1) % pipe.HANDOVER_EVERY:
                assert log._pipe.buf, k  # held back between two writes
        assert 9 <= len(writes) <= 11  # not one per cycle
        assert max(writes) < pipe.HANDOVER_BYTES + 1024  # a cycle record is ~0.3 kB: the count decides here
        _cycle(log, n)
        assert log._pipe.buf
        log.event(2_000_000_000, EventKind.STATE, "handed over at once")
        assert not log._pipe.buf
        assert len(writes) <= 12
        monkeypatch.undo()
    reader = RunLogReader(path)
    assert [c["cycle"] for c in reader.cycles()] == list(range(n + 1))  # all of them, in order
    assert any(e.message == "handed over at once" for e in reader.events())


def test_a_buffer_of_wide_records_is_written_before_its_turn(tmp_path: Path) -> None:
    extra = tuple(f"x{i}" for i in range(200))  # ~1.7 kB a cycle: HANDOVER_BYTES within HANDOVER_EVERY cycles
    with RunLog(tmp_path / "run.mcap", OBSERVERS, {}, extra_fields=extra, clock=RunClock.start(),
                t0_ns=1_000_000_000) as log:
        p = log._pipe
        sizes = []
        for k in range(4 * pipe.HANDOVER_EVERY):
            head = (k, k * 1e-3, k, -k, *(0.5 * k,) * (len(CYCLE_HEAD) - 4))
            log.cycle(1_000_000_000 + k * 1_000_000, head, [(0.1, 0.2, 0.3, 0.4)], 0, 0, (1.0,) * len(extra))
            sizes.append(len(p.buf))
        record = sizes[0]
        assert record > 1500
        assert max(sizes) < pipe.HANDOVER_BYTES  # written once it reached the size, not held for its turn
        assert sizes.count(0) >= 4 * pipe.HANDOVER_EVERY * record // pipe.HANDOVER_BYTES - 1
    assert len(list(RunLogReader(tmp_path / "run.mcap").cycles())) == 4 * pipe.HANDOVER_EVERY


def test_the_writer_process_runs_this_checkouts_module(tmp_path: Path) -> None:
    """``python -m hil.log.writer`` is started from the directory that holds this hil/ (it was hil/ itself after
    the layout of issue 12: ``-m`` then found an installed copy, whichever checkout that was)."""
    with RunLog(tmp_path / "run.mcap", OBSERVERS, {}, clock=RunClock.start(), t0_ns=1_000_000_000) as log:
        cwd = Path(os.readlink(f"/proc/{log._pipe._proc.pid}/cwd"))
    assert cwd == pipe.PROJECT_ROOT
    assert (cwd / "hil" / "log" / "writer.py").samefile(Path(pipe.__file__).with_name("writer.py"))
