"""TPDO faults (in-process, lockstep, 200 ms window): dropped once, dropped past the hold-over, delayed past the
window, duplicated, wrong DLC, a frame from an unknown node."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import can

from hil.config import Config, EmulatorMode
from hil.log.schemas import EventKind, LogLevel
from hil.run.loop import StopReason
from tests.faults.harness import assert_safe_state, campaign_config, replay_ok, run_in_process, safe_stop_event


def test_dropped_once_is_held_over_counted_and_the_run_completes(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.2), ["drop_tpdo:node=1,at=0.5,count=1"])
    assert o.result is not None and o.result.reason is StopReason.COMPLETED and o.exit_code == 0
    # (a machine stalled for longer than the window adds held-over cycles of its own: only ours is asserted)
    assert o.result.stats.held_over >= 1 and o.result.stats.cycles == 1200
    held = [e for e in o.events() if "held over" in e.message]
    assert "cycle 499: motor TPDO missing, held over (1 ms of 5 ms)" in [e.message for e in held]
    assert all((e.kind, e.level, e.file) == (EventKind.HELD_OVER, LogLevel.WARNING, "hil/run/loop.py") for e in held)
    assert len(o.cycles()) == 1200  # the held-over cycle is logged too
    assert replay_ok(o, tmp_path / "replay") == 0


def test_dropped_longer_than_the_holdover_is_a_safe_stop(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.5), ["drop_tpdo:node=2,at=0.5,count=10"])
    assert o.result is not None and o.result.reason is StopReason.TPDO_LOST and o.exit_code == 1
    assert o.result.stats.held_over >= 6  # 5 held over (5 ms), the 6th stops
    ev = safe_stop_event(o, StopReason.TPDO_LOST)
    assert "load TPDO missing for 6 ms (hold-over 5 ms)" in ev.message and ev.level is LogLevel.ERROR
    assert assert_safe_state(o) <= 2
    cycles = o.cycles()
    assert abs(cycles[-1]["t"] - 0.503) < 1e-9  # logged up to the last cycle run (0.499 first missing, 4 more held)
    assert [c["gap"] for c in cycles[-5:]] == [2] * 5  # marked as load gaps
    assert replay_ok(o, tmp_path / "replay") == 0


# A TPDO delayed past its window is meaningful only in wall-clock mode: there the window (4 ms) ends well before
# the next SYNC (10 ms at 100 Hz), and the frame that arrives in between is drained as *late*. In lockstep the
# loop sends the next SYNC at once, so a delayed frame lands in the next window and — with no SYNC counter in
# TPDO1 — cannot be told from that cycle's answer: the master would just run one cycle behind.
WALL_RATE, WALL_DEADLINE = 100.0, 0.004


def wall_config() -> Config:
    """100 Hz: the paper's PID (tuned for 1 kHz) is unstable there, so a softer one (ω ≈ 16 rad/s, ζ ≈ 0.3)."""
    c = campaign_config(1.0, rate=WALL_RATE, following_error=2.0, tpdo_holdover=0.035)  # 3 periods and a margin for jitter
    return dataclasses.replace(c, controller=dataclasses.replace(c.controller, kp=0.5, ki=0.0, kd=0.02))


def test_delayed_past_the_window_is_late_then_a_safe_stop(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, wall_config(), ["delay_tpdo:node=1,at=0.5,us=6000"],
                       mode=EmulatorMode.WALL_CLOCK, deadline=WALL_DEADLINE)
    assert o.result is not None and o.result.reason is StopReason.TPDO_LOST, o.result
    assert o.result.stats.late >= 1
    assert any("late TPDO" in e.message for e in o.events())
    # 3 missing periods ≈ 30 ms are held over; the 4th (≈ 40 ms > 35 ms) stops
    assert re.search(r"motor TPDO missing for (3[5-9]|4\d)(\.\d)? ms \(hold-over 35 ms\)",
                     safe_stop_event(o, StopReason.TPDO_LOST).message)
    assert assert_safe_state(o) <= 2


def test_delayed_once_is_held_over_and_counted_late(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, wall_config(), ["delay_tpdo:node=1,at=0.5,us=6000,count=1"],
                       mode=EmulatorMode.WALL_CLOCK, deadline=WALL_DEADLINE)
    assert o.result is not None
    assert o.result.reason is StopReason.COMPLETED, o.result.message
    assert o.result.stats.held_over >= 1 and o.result.stats.late >= 1


def test_duplicate_and_wrong_dlc_are_counted_ignored_and_logged(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0),
                       ["duplicate_tpdo:node=1,at=0.3,count=2", "wrong_dlc:node=2,at=0.6,count=1"])
    assert o.result is not None and o.result.reason is StopReason.COMPLETED
    st = o.result.stats
    assert st.duplicate >= 2 and st.wrong_dlc == 1
    assert st.held_over >= 1  # the wrong-DLC TPDO was the load axis' only one of that cycle
    texts = [e.message for e in o.events() if e.kind.name == "FAULT"]
    assert any("duplicate TPDO" in t for t in texts) and any("wrong DLC" in t for t in texts)


def test_frames_from_an_unknown_node_are_counted_and_ignored(tmp_path: Path) -> None:
    def inject(bus: can.BusABC, k: int) -> None:
        if k == 0:  # progress is called once a second: at cycle 0
            for aid in (0x183, 0x703, 0x083):  # TPDO1, heartbeat, EMCY of node 3
                bus.send(can.Message(arbitration_id=aid, data=bytes(8 if aid == 0x183 else 1), is_extended_id=False))

    o = run_in_process(tmp_path, campaign_config(0.5), extra_frames=inject)
    assert o.result is not None and o.result.reason is StopReason.COMPLETED
    assert o.result.stats.unknown >= 1
