"""After a SYNC sent late the loop's schedule moves on: the next SYNC one period after it, never a burst of SYNCs
to catch up on the old schedule (a SYNC producer keeps its communication cycle period, CiA 301 0x1006).

In process, wall-clock, 100 Hz (``tests/faults/test_tpdo.py``'s rig): the loop's thread sleeps 60 ms (six periods)
between waking for cycle 100 and sending its SYNC, as a host stall would.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from hil.config import EmulatorMode
from hil.log.schemas import EventKind
from hil.run.loop import RESCHEDULE_AFTER, StopReason
from hil.run.signals import SignalGuard
from tests.faults.harness import replay_ok, run_in_process
from tests.faults.test_tpdo import WALL_DEADLINE, WALL_RATE, wall_config

STALL = 0.06  # s
STALLED = 100  # the cycle whose SYNC goes out late (progress is called once a second, before the SYNC)


def test_a_late_sync_moves_the_schedule_on_without_a_burst(tmp_path: Path) -> None:
    def stall(_guard: SignalGuard, k: int) -> None:
        if k == STALLED:
            time.sleep(STALL)

    cfg = wall_config()
    # a hold-over past the stall: one answer the emulator thread misses on a loaded machine must not end the run
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, duration=2.0),
                              safety=dataclasses.replace(cfg.safety, tpdo_holdover=0.2))
    o = run_in_process(tmp_path, cfg, on_progress=stall, mode=EmulatorMode.WALL_CLOCK, deadline=WALL_DEADLINE)
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result.message
    cycles = o.cycles()
    number = np.array([c["cycle"] for c in cycles])
    assert (np.diff(number) == 1).all()  # (cycle 0 is not logged when the drives' first answers came late)
    sent = np.array([c["t_ns"] for c in cycles], dtype=np.int64)  # each SYNC's hand-over, epoch ns
    period_ns = 1e9 / WALL_RATE
    gaps = np.diff(sent) / period_ns  # SYNC to SYNC, in periods
    i = int(np.flatnonzero(number == STALLED)[0]) - 1  # the interval that ends with the late SYNC
    assert gaps[i] > 1 + 0.9 * STALL * WALL_RATE  # the stall itself: one long interval
    after = np.delete(gaps, i)
    # every other interval is a period (a sleeping loop wakes up to ~1 ms late here): none shorter than the
    # threshold, where catching up on the old schedule sent the six missed SYNCs back to back
    assert after.min() > RESCHEDULE_AFTER, (after.argmin(), after.min())
    assert gaps[i + 1] >= 0.999  # the next deadline is a period after the late SYNC (woken then or later)
    moved = [e.message for e in o.events() if e.kind is EventKind.OVERRUN and e.message.startswith(f"cycle {STALLED}:")]
    assert len(moved) == 1 and "the schedule moves on from it" in moved[0], moved
    # the reference resumes where the stall left it: k·Δt, no jump
    t = np.array([c["t"] for c in cycles])
    assert np.allclose(np.diff(t), 1.0 / WALL_RATE)
    assert replay_ok(o, tmp_path / "replay") == 0
