"""Drive faults (in-process): leaves operation enabled, EMCY, heartbeat stops, boots in fault; and bus errors."""

from __future__ import annotations

from pathlib import Path

import can

from hil.run.loop import StopReason
from tests.faults.harness import assert_safe_state, campaign_config, run_in_process, safe_stop_event


def test_leaving_operation_enabled_is_a_drive_fault(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0), ["leave_enabled:node=1,at=0.4"])
    assert o.result is not None and o.result.reason is StopReason.DRIVE_FAULT and o.exit_code == 1
    ev = safe_stop_event(o, StopReason.DRIVE_FAULT)
    assert "node 1" in ev.message and "SWITCH_ON_DISABLED" in ev.message
    assert assert_safe_state(o) <= 2
    assert abs(o.cycles()[-1]["t"] - 0.398) < 1e-9


def test_emcy_is_a_drive_fault_naming_the_code(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0), ["emcy:node=2,at=0.4,code=0x2310"])
    assert o.result is not None and o.result.reason is StopReason.DRIVE_FAULT
    ev = safe_stop_event(o, StopReason.DRIVE_FAULT)
    assert "node 2" in ev.message and "0x2310" in ev.message
    assert assert_safe_state(o) <= 2


def test_heartbeat_stops_is_drive_lost(tmp_path: Path) -> None:
    # a silent drive sends nothing at all: no TPDO either, so the hold-over would also stop the run; with a
    # hold-over longer than the heartbeat timeout the heartbeat consumer is what stops it.
    o = run_in_process(tmp_path, campaign_config(2.5, tpdo_holdover=0.010), ["silent:node=2,at=0.3"])
    assert o.result is not None and o.result.reason is StopReason.DRIVE_LOST
    ev = safe_stop_event(o, StopReason.DRIVE_LOST)
    assert "node 2: no heartbeat" in ev.message
    assert assert_safe_state(o, nodes=(1,)) <= 2


def test_boot_in_fault_is_reset_at_bring_up_and_the_run_completes(tmp_path: Path) -> None:
    # the master's bring-up resets a drive that reports fault (fault reset, CiA 402); the run then completes
    o = run_in_process(tmp_path, campaign_config(0.3), ["boot_in_fault:node=1"])
    assert o.result is not None, o
    assert o.result.reason is StopReason.COMPLETED, o.result.message


class FailingBus(can.BusABC):
    """Wraps a bus; from the ``fail_after``-th send on, python-can raises (as for a closed socket)."""

    def __init__(self, inner: can.BusABC, fail_after: int) -> None:
        self.inner, self.left = inner, fail_after
        super().__init__(channel="failing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.left -= 1
        if self.left < 0:
            raise can.CanOperationError("Bad file descriptor (injected)")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()


def test_bus_error_is_typed_and_a_safe_stop(tmp_path: Path) -> None:
    o = run_in_process(tmp_path, campaign_config(1.0), wrap_bus=lambda b: FailingBus(b, 1500))
    assert o.result is not None and o.result.reason is StopReason.BUS_ERROR and o.exit_code == 1
    ev = safe_stop_event(o, StopReason.BUS_ERROR)
    assert "CAN send of" in ev.message and "failed" in ev.message
    # the bus is gone: no zero-torque frame can be sent. The drives' RPDO watchdog is what stops the torque
    # (the emulator expires it when the SYNCs stop): checked in the truth log.
    truth = o.truth_records()
    assert truth[-1]["tau_m"] == 0.0 and truth[-1]["tau_l"] == 0.0


def test_emulator_expires_the_rpdo_watchdog_when_the_syncs_stop(tmp_path: Path) -> None:
    """Lockstep: the plant only moves on SYNC, so once the master is silent the emulator's own clock decides:
    after SILENCE_LOCKSTEP without SYNC it runs watchdog_cycles SYNC-less periods (torque held), then zero."""
    import threading
    import time
    import uuid

    from drivers.codec import Cia402State
    from drivers.master import Master
    from hil.config import EmulatorMode
    from sim_plant.emulator import SILENCE_LOCKSTEP, Emulator

    cfg = campaign_config(1.0)
    channel = f"wd-{uuid.uuid4().hex}"
    ebus, mbus = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    emu = Emulator(cfg, ebus, mode=EmulatorMode.LOCKSTEP)
    stop = threading.Event()
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        master = Master(mbus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, 1.0, lockstep=True)
        master.bring_up()
        for _ in range(50):
            master.sync_collect()
            master.command(0.5, 0.0)
        t_silent = time.monotonic()
        while emu.watchdog_expiries == 0 and time.monotonic() - t_silent < 5.0:
            time.sleep(0.01)
        waited = time.monotonic() - t_silent
        assert emu.watchdog_expiries == 1 and waited >= SILENCE_LOCKSTEP * 0.99
        assert emu.motor.state is Cia402State.FAULT and emu.motor.torque == 0.0 and emu.tau == (0.0, 0.0)
        # 50 SYNCs, then the last RPDO's period and 5 periods without RPDO, all in plant time
        assert emu.t_ns == (50 + cfg.drives.watchdog_cycles + 1) * 1_000_000
        emcy = []
        while (msg := mbus.recv(0.05)) is not None:
            if msg.arbitration_id == 0x081:
                emcy.append(int.from_bytes(msg.data[:2], "little"))
        assert 0x8250 in emcy  # RPDO timeout
    finally:
        stop.set()
        thread.join(5.0)
        emu.close()
        mbus.shutdown()
        ebus.shutdown()
