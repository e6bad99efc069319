"""The real bus's faults in the campaign: error frames, bus-off, a full transmit queue, a drive that reboots, a
drive that quick-stops on its own — in lockstep and on the clock (in process), and through ``hil run --emulate
--fault`` (processes, udp_multicast). Each stop is checked on the wire and in the truth log (harness)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from hil.config import Config, EmulatorMode
from hil.log.schemas import EventKind
from hil.run.loop import StopReason
from tests.faults.harness import (
    Outcome,
    assert_safe_state,
    campaign_config,
    hil_run,
    run_in_process,
    safe_stop_event,
)


def _wall_config() -> Config:
    """100 Hz on the clock with a gentle controller (tests/faults/test_tpdo.py's rig). A TPDO this 2-core VM's
    scheduling delays is bridged up to 50 ms (test_wallclock_e2e.py): here the bus's faults are under test, and a
    cycle without its SYNC (a full queue) must reach tx_full_cycles before the hold-over ends it."""
    c = campaign_config(1.0, rate=100.0, following_error=2.0, tpdo_holdover=0.05)
    return dataclasses.replace(c, controller=dataclasses.replace(c.controller, kp=0.5, ki=0.0, kd=0.02))


def _run(tmp: Path, fault: str, mode: EmulatorMode) -> Outcome:
    if mode is EmulatorMode.LOCKSTEP:
        return run_in_process(tmp, campaign_config(1.0), [fault])
    return run_in_process(tmp, _wall_config(), [fault], mode=EmulatorMode.WALL_CLOCK, deadline=0.004)


MODES = [EmulatorMode.LOCKSTEP, EmulatorMode.WALL_CLOCK]


@pytest.mark.parametrize("mode", MODES, ids=["lockstep", "wall"])
def test_bus_off_is_a_safe_stop_in_the_cycle_of_its_frame(tmp_path: Path, mode: EmulatorMode) -> None:
    o = _run(tmp_path, "bus_off:at=0.4", mode)
    assert o.result is not None and o.result.reason is StopReason.BUS_OFF and o.exit_code == 1, o.result
    ev = safe_stop_event(o, StopReason.BUS_OFF)
    assert "the CAN controller went bus-off (bus-off (classes BUS_OFF|COUNTERS), tx errors 255" in ev.message
    # the error frame is in /can/frames and its note in /hil/events (ERROR level: a FAULT event), before the stop
    faults = [e for e in o.events() if e.kind is EventKind.FAULT and e.message.startswith("CAN error frame: bus-off")]
    assert len(faults) == 1 and faults[0].t_ns <= ev.t_ns
    assert any(f.is_error for f in o.frames())
    if mode is EmulatorMode.LOCKSTEP:  # the frame came with the SYNC at plant time 0.4 s: no cycle after it logged
        assert o.cycles()[-1]["t"] == pytest.approx(0.398, abs=1e-9)  # as leave_enabled at 0.4 (test_drive.py)
    assert o.result.stats.bus["bus_off"] == 1
    assert assert_safe_state(o) <= 2


@pytest.mark.parametrize("mode", MODES, ids=["lockstep", "wall"])
def test_a_drive_that_reboots_is_named(tmp_path: Path, mode: EmulatorMode) -> None:
    o = _run(tmp_path, "reboot:node=2,at=0.4", mode)
    assert o.result is not None and o.result.reason is StopReason.DRIVE_RESET and o.exit_code == 1, o.result
    ev = safe_stop_event(o, StopReason.DRIVE_RESET)
    assert "node 2 rebooted: boot-up message 0x702 [00] during the run" in ev.message
    # the other drive is disabled and stopped; the rebooted one is pre-operational at zero torque
    assert assert_safe_state(o, nodes=(1,)) <= 2
    assert o.drive_states[1][0].name == "SWITCH_ON_DISABLED"


@pytest.mark.parametrize("mode", MODES, ids=["lockstep", "wall"])
def test_a_drive_that_quick_stops_on_its_own_is_named(tmp_path: Path, mode: EmulatorMode) -> None:
    o = _run(tmp_path, "quick_stop:node=1,at=0.4", mode)
    assert o.result is not None and o.result.reason is StopReason.DRIVE_FAULT, o.result
    ev = safe_stop_event(o, StopReason.DRIVE_FAULT)
    assert "node 1: statusword 0x0217 (QUICK_STOP_ACTIVE)" in ev.message
    assert assert_safe_state(o) <= 2


@pytest.mark.parametrize("mode", MODES, ids=["lockstep", "wall"])
def test_error_frames_are_noted_counted_and_the_run_goes_on(tmp_path: Path, mode: EmulatorMode) -> None:
    o = _run(tmp_path, "error_frames:at=0.3,rate=100Hz,class=passive", mode)
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result
    bus = o.result.stats.bus
    # from 0.3 s to the end at 100 Hz: 71 frames in lockstep; on the clock the plant's time runs a little longer
    assert bus["error_frames"] == bus["error_passive"] and 68 <= bus["error_frames"] <= 76, bus
    notes = [e for e in o.events() if e.message.startswith("CAN error frame: error-passive")]
    assert notes and all(e.kind is EventKind.WARNING for e in notes) and len(notes) <= 2  # one a second
    assert "tx errors 128" in notes[0].message
    assert sum(f.is_error for f in o.frames()) == bus["error_frames"]


def test_a_transient_full_queue_is_retried_and_costs_no_stop(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0), ["tx_full:at=0.4,duration=0.3ms"])
    assert o.result is not None and o.result.reason is StopReason.COMPLETED, o.result
    bus = o.result.stats.bus
    assert bus["tx_retries"] >= 1 and bus["tx_missed"] == 0, bus
    assert len(o.cycles()) == 1000


@pytest.mark.parametrize(("mode", "duration"), [(EmulatorMode.LOCKSTEP, "20ms"), (EmulatorMode.WALL_CLOCK, "50ms")],
                         ids=["lockstep", "wall"])
def test_a_lasting_full_queue_stops_naming_the_transmit_queue(tmp_path: Path, mode: EmulatorMode,
                                                              duration: str) -> None:
    # on the clock at 100 Hz a period is 10 ms: 50 ms outlasts safety.tx_full_cycles (3) cycles of retries
    o = _run(tmp_path, f"tx_full:at=0.4,duration={duration}", mode)
    assert o.result is not None and o.result.reason is StopReason.TX_QUEUE_FULL and o.exit_code == 1, o.result
    ev = safe_stop_event(o, StopReason.TX_QUEUE_FULL)
    assert "the CAN transmit queue stayed full (ENOBUFS) for 3 cycles in a row (safety.tx_full_cycles 3)" in ev.message
    missed = [e for e in o.events() if e.kind is EventKind.WARNING and ("RPDO missed" in e.message
                                                                      or "SYNC not sent" in e.message)]
    assert missed and o.result.stats.bus["tx_missed"] >= 3
    # the shutdown waits for the queue (100 ms a frame): zero torque still reaches both drives
    assert assert_safe_state(o) <= 2


def test_a_full_queue_that_outlasts_the_holdover_is_named_as_the_cause(tmp_path: Path) -> None:
    # a 5 ms hold-over at 100 Hz: the first cycle without its SYNC ends the hold-over before tx_full_cycles (3)
    # is reached; the stop still names the transmit queue, not a drive's TPDO
    c = dataclasses.replace(_wall_config(), safety=dataclasses.replace(_wall_config().safety, tpdo_holdover=0.005))
    o = run_in_process(tmp_path, c, ["tx_full:at=0.4,duration=50ms"], mode=EmulatorMode.WALL_CLOCK, deadline=0.004)
    assert o.result is not None and o.result.reason is StopReason.TX_QUEUE_FULL and o.exit_code == 1, o.result
    ev = safe_stop_event(o, StopReason.TX_QUEUE_FULL)
    assert "TPDO missing for" in ev.message and "the CAN transmit queue stayed full (ENOBUFS)" in ev.message
    assert assert_safe_state(o) <= 2


@pytest.mark.parametrize(("mode", "fault", "reason"), [
    ("--lockstep", "tx_full:at=1,duration=20ms", StopReason.TX_QUEUE_FULL),
    ("--wall-clock", "bus_off:at=1", StopReason.BUS_OFF),
])
def test_hil_run_emulate_fault_as_a_user_types_it(tmp_path: Path, mode: str, fault: str, reason: StopReason) -> None:
    summary = tmp_path / "summary.json"
    o = hil_run(tmp_path, mode, "--duration", "2", "--fault", fault, "--summary-json", str(summary))
    assert o.exit_code == 1, o.stderr
    s = json.loads(summary.read_text())
    assert s["stop"] == reason.name, s["message"]
    assert f"hil run: safe stop: {reason.name}:" in o.stderr
    if reason is StopReason.BUS_OFF:  # the summary's bus line (stdout; the outcome holds both streams)
        assert "CAN bus  error frames 1  error warning 0  error passive 0  bus off 1" in o.stderr
    else:
        assert s["bus"]["tx_missed"] >= 3 and "tx missed" in o.stderr
    assert assert_safe_state(o) <= 2
