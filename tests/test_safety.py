"""The loop's own safety functions (issue 5), in-process against the emulator over ``virtual`` (lockstep):
torque limit, following-error limit, TPDO hold-over, a stop request in the loop. Checked in the truth log."""

from __future__ import annotations

import dataclasses
import signal
from pathlib import Path

from hil.run.loop import StopReason
from hil.run.signals import SignalGuard
from tests.faults.harness import assert_safe_state, campaign_config, run_in_process, safe_stop_event


def test_controller_torque_limit_holds_on_the_plant(tmp_path: Path) -> None:
    c = campaign_config(0.6, following_error=100.0)  # the limited motor cannot beat Coulomb friction (1.5 N m)
    c = dataclasses.replace(c, controller=dataclasses.replace(c.controller, torque_limit=0.05))
    o = run_in_process(tmp_path, c)
    assert o.result is not None
    assert o.result.reason is StopReason.COMPLETED, o.result.message
    cmd = [abs(r["tau_cmd"]) for r in o.cycles()]
    assert max(cmd) <= 0.05 + 1e-12 and max(cmd) > 0.049  # saturated, at the limit
    truth = o.truth_records()
    assert max(abs(r["tau_m"]) for r in truth) <= 0.05 + 1e-12


def test_drive_torque_limit_saturates_what_is_sent(tmp_path: Path) -> None:
    c = campaign_config(0.6, following_error=100.0)  # the limited motor cannot beat Coulomb friction (1.5 N m)
    motor = dataclasses.replace(c.drives.motor, torque_limit=0.04)
    c = dataclasses.replace(c, drives=dataclasses.replace(c.drives, motor=motor))
    o = run_in_process(tmp_path, c)
    assert o.result is not None
    assert o.result.reason is StopReason.COMPLETED, o.result.message
    truth = o.truth_records()
    peak = max(abs(r["tau_m"]) for r in truth)
    assert 0.038 <= peak <= 0.04 + 1e-12  # 20 ‰ of the 2 N m rated torque


def test_following_error_limit_stops_a_runaway(tmp_path: Path) -> None:
    # The paper's PID (tuned for 1 kHz) is unstable at 100 Hz: the limit must catch the runaway.
    o = run_in_process(tmp_path, campaign_config(1.0, rate=100.0, following_error=0.05))
    assert o.result is not None and o.result.reason is StopReason.FOLLOWING_ERROR and o.exit_code == 1
    ev = safe_stop_event(o, StopReason.FOLLOWING_ERROR)
    assert "exceeds 0.0500 rad" in ev.message
    assert assert_safe_state(o) <= 2
    cycles = o.cycles()
    assert all(abs(r["reference"] - r["theta_m"]) <= 0.05 for r in cycles)  # no cycle ran beyond the limit


def test_holdover_zero_stops_at_the_first_missing_tpdo(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0, tpdo_holdover=0.0), ["drop_tpdo:node=1,at=0.3,count=1"])
    assert o.result is not None and o.result.reason is StopReason.TPDO_LOST
    assert "motor TPDO missing for 1 ms (hold-over 0 ms)" in safe_stop_event(o, StopReason.TPDO_LOST).message
    assert assert_safe_state(o) <= 2


def test_stop_request_in_the_loop_is_a_safe_stop_on_the_next_cycle(tmp_path: Path) -> None:
    def request(guard: SignalGuard, k: int) -> None:
        if k >= 1000:  # progress is reported once a second
            guard.received = signal.SIGTERM

    o = run_in_process(tmp_path, campaign_config(2.0), on_progress=request)
    assert o.result is not None and o.result.reason is StopReason.SIGTERM and o.exit_code == 143
    assert o.result.stats.cycles == 1000
    assert assert_safe_state(o) <= 2
