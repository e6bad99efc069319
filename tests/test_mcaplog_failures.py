"""The run log under failure: chunks on disk within the flush interval, a crash, a full disk, an existing file,
bad arguments, a full queue (split from test_mcaplog.py: modules stay under 450 lines)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hil.log.errors import LogError
from hil.log.pipe import HANDOVER_EVERY
from hil.log.read import ReadMode, RunLogReader
from hil.log.runlog import RunLog
from hil.log.schemas import EventKind
from hil.timing import RunClock
from tests.test_mcaplog import BASE_NS, OBSERVERS, ROOT


def test_chunks_reach_the_disk_within_the_flush_interval(tmp_path: Path) -> None:
    """While the log is still open, a reader sees what was handed over more than ~flush_interval ago (crash
    bound): every cycle but those since the last hand-over (the loop hands over every HANDOVER_EVERY cycles)."""
    path = tmp_path / "live.mcap"
    n = 2 * HANDOVER_EVERY + 10
    with RunLog(path, OBSERVERS, {}, flush_interval=0.1, chunk_size=1 << 20) as log:
        est = [(0.0, 0.0, 0.0, 0.0)] * len(OBSERVERS)
        for k in range(n):
            log.cycle(time.monotonic_ns(), (k, 0.0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
        held = len(log._pipe.buf)
        time.sleep(0.5)
        live = RunLogReader(path)
        assert live.truncated
        seen = [c["cycle"] for c in live.cycles()]
        assert seen == list(range(len(seen))) and n - HANDOVER_EVERY < len(seen) < n  # the rest: still held
        assert held > 0


CRASH = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from hil.log.runlog import RunLog
    log = RunLog(Path(sys.argv[1]), ["proposed"], {"config": {"yaml": "x"}}, flush_interval=0.1)
    est = [(0.1, 0.2, 0.3, 0.4)]
    for k in range(1500):
        log.cycle(time.monotonic_ns(), (k, k * 1e-3, k, -k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
        if k % 100 == 0:
            time.sleep(0.005)
    time.sleep(0.5)  # > flush_interval: all of the above is in finished chunks
    for k in range(1500, 1510):
        log.cycle(time.monotonic_ns(), (k, k * 1e-3, k, -k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
    os._exit(3)  # a crash: no close, no finish
""")


def test_crash_leaves_a_readable_file(tmp_path: Path) -> None:
    """The producer dies without closing: the writer process finishes the file with everything it was handed
    (all but the cycles since the loop's last hand-over, fewer than HANDOVER_EVERY), an event that says so, and no
    summary record."""
    path = tmp_path / "crash.mcap"
    proc = subprocess.run([sys.executable, "-c", CRASH, str(path)], cwd=ROOT, capture_output=True, timeout=60)
    assert proc.returncode == 3, proc.stderr.decode()
    end = time.monotonic() + 20
    while not RunLogReader(path).complete and time.monotonic() < end:  # the writer drains the pipe, then finishes
        time.sleep(0.05)
    r = RunLogReader(path)
    assert r.complete and r.mode is ReadMode.INDEXED
    seen = [c["cycle"] for c in r.cycles()]
    assert seen == list(range(len(seen))) and 1510 - HANDOVER_EVERY < len(seen) <= 1510
    assert r.metadata()["config"] == {"yaml": "x"} and r.summary() is None
    last = list(r.events())[-1]
    assert last.kind is EventKind.FAULT and "ended without closing its log" in last.message


FULL_DISK = textwrap.dedent("""
    import json, resource, signal, sys, time
    from pathlib import Path
    from hil.log.runlog import RunLog
    from hil.log.errors import LogError
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit then fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))
    out = {}
    big = Path(sys.argv[1]) / "open_fails.mcap"
    try:
        RunLog(big, ["proposed"], {"config": {"yaml": "x" * 400_000}})
    except LogError as exc:
        out["open_error"] = str(exc)
    out["open_left_file"] = big.exists()
    path = Path(sys.argv[1]) / "full.mcap"
    log = RunLog(path, ["proposed"], {}, chunk_size=16 * 1024)
    est = [(0.1, 0.2, 0.3, 0.4)]
    k = 0
    t_end = time.monotonic() + 20
    while not log.failed and time.monotonic() < t_end:
        log.cycle(time.monotonic_ns(), (k, k * 1e-3, k, -k, 0.5, 0.25, 0.125, 1.0, 2.0, 3.0), est, 0, 0)
        k += 1
        if k % 20 == 0:
            time.sleep(0.001)
    out["failed"] = str(log.failed)
    out["produced"] = k
    for _ in range(10):
        log.cycle(time.monotonic_ns(), (k, 0.0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
    out["dropped"] = log.dropped
    try:
        log.close()
    except LogError as exc:
        out["close_error"] = str(exc)
    log.close()  # idempotent, raises once
    print(json.dumps(out))
""")


def test_full_disk_is_reported_not_a_crash(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], cwd=ROOT, capture_output=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr.decode()
    out = json.loads(proc.stdout)
    assert "open_fails.mcap: cannot write: File too large" in out["open_error"]
    assert out["open_left_file"] is False  # a failed open leaves nothing behind
    assert "full.mcap: write failed: File too large" in out["failed"]
    assert out["close_error"] == out["failed"]
    assert out["dropped"] >= 10
    r = RunLogReader(tmp_path / "full.mcap")  # what reached the disk is readable
    assert r.truncated
    ks = [c["cycle"] for c in r.cycles()]
    assert len(ks) > 100 and ks == list(range(len(ks))) and len(ks) < out["produced"]


def test_dev_full_at_open_is_a_log_error_and_dev_full_survives() -> None:
    with pytest.raises(LogError, match="/dev/full: cannot write: No space left on device"):
        RunLog(Path("/dev/full"), OBSERVERS, {}, overwrite=True)
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_existing_file_is_refused_unless_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "old.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(LogError, match=r"old\.mcap: exists"):
        RunLog(path, OBSERVERS, {})
    assert path.read_bytes() == b"precious"
    with RunLog(path, OBSERVERS, {}, overwrite=True):
        pass
    assert RunLogReader(path).complete


def test_bad_arguments_leave_nothing_behind(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with pytest.raises(LogError, match=r"x\.mcap: metadata 'config': key 'n'"):
        RunLog(path, OBSERVERS, {"config": {"n": 1}})  # type: ignore[dict-item]
    with pytest.raises(LogError, match="reserved"):
        RunLog(path, OBSERVERS, {"summary": {}})
    with pytest.raises(LogError, match="repeat"):
        RunLog(path, ("a", "a"), {})
    assert not path.exists()
    with pytest.raises(LogError, match="cannot create"):
        RunLog(tmp_path / "no" / "such" / "dir.mcap", OBSERVERS, {})
    with RunLog(path, OBSERVERS, {}) as log, pytest.raises(LogError, match="10 head values, 3 estimates"):
        log.cycle(0, (1.0, 2.0), [], 0, 0)


def test_full_queue_drops_and_counts(tmp_path: Path) -> None:
    path = tmp_path / "drop.mcap"
    est = [(0.0, 0.0, 0.0, 0.0)] * len(OBSERVERS)
    with RunLog(path, OBSERVERS, {}, clock=RunClock(0, lambda: BASE_NS + 5000), queue_size=50) as log:
        for k in range(5000):
            log.cycle(BASE_NS + k, (k, 0.0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), est, 0, 0)
        log.event(BASE_NS + 5000, EventKind.FAULT, "still recorded: events have a reserve")
        dropped = log.dropped
    assert dropped > 0
    r = RunLogReader(path)
    n = sum(1 for _ in r.cycles())
    assert n + dropped == 5000
    events = list(r.events())
    assert any(e.kind is EventKind.DROPPED for e in events)
    assert any(e.kind is EventKind.FAULT for e in events)
    assert r.summary()["dropped_cycles"] == dropped  # type: ignore[index]
