"""Bring-up, shutdown and error paths of the master in scripted exchanges with exact bytes (see test_master_peer)."""

from __future__ import annotations

import signal
import time
import uuid

import can
import pytest

from drivers.errors import BusError, DriveError, DriveTimeoutError
from drivers.master import Master, master_can_ids
from observer.errors import ConfigError
from tests.test_master_peer import (
    RESOLUTION,
    SHUTDOWN_WIRE,
    Step,
    boot,
    bringup_script,
    configure,
    controlword,
    drives_config,
    enable_steps,
    frames_after_script,
    nmt,
    rpdos,
    session,
    statusword,
    sync,
    tpdo,
    write,
)


def test_bring_up_cycle_and_shutdown_exact_frames() -> None:
    steps = [*bringup_script(),
             sync(tpdo(1, "27 02", "10 00 00 00", "F4 01"), tpdo(2, "27 02", "F6 FF FF FF", "0C FE")),
             *rpdos("F4 01", "0C FE")]
    with session(steps) as (m, peer):
        m.bring_up()
        assert m.scale_motor.rated_torque == pytest.approx(2.0)
        assert m.scale_load.resolution == RESOLUTION
        s = m.sync_collect()
        assert (s.motor.counts, s.motor.position, s.motor.statusword, s.motor.torque_permille) == (16, 16, 0x0227, 500)
        assert (s.load.counts, s.load.torque_permille) == (-10, -500)
        assert not (s.motor.missing or s.load.missing or s.motor.late or s.motor.duplicate)
        assert s.cycle == 1 and s.missing_count == 0
        assert s.motor.rx_time_ns >= s.sync_time_ns
        assert m.command(1.0, -1.0) == (500, -500)
    assert peer.errors == []
    assert peer.done.is_set()
    assert frames_after_script(peer) == SHUTDOWN_WIRE


def test_sdo_abort_names_node_object_and_code() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), write(1, "2F", "60 60 00", "0A 00 00 00"),
             Step((0x601, "40 76 60 00 00 00 00 00"), ((0x581, "80 76 60 00 00 00 02 06"),))]
    with pytest.raises(DriveError, match=r"node 1: SDO read 6076:00 aborted with 0x06020000 \(NO_OBJECT\)"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []
    assert frames_after_script(peer) == SHUTDOWN_WIRE  # bring-up failed: the drives are still told to stop


def test_drive_that_never_answers_sdo() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), Step((0x601, "2F 60 60 00 0A 00 00 00"))]
    t0 = time.monotonic()
    with pytest.raises(DriveTimeoutError, match=r"node 1: no SDO answer to write of 10 6060:00 within 100 ms"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert time.monotonic() - t0 < 2.0
    assert peer.errors == []


def test_missing_node_gets_reset_communication_then_timeout() -> None:
    steps = [boot(1), nmt("82", 2)]
    t0 = time.monotonic()
    with pytest.raises(DriveTimeoutError, match=r"node 2: no boot-up or heartbeat within 0.4 s \(NMT reset"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert 0.35 < time.monotonic() - t0 < 2.0
    assert peer.errors == []


def test_reset_communication_brings_a_running_node_back() -> None:
    """A drive that had booted before the master started answers the reset with a boot-up."""
    steps = [boot(1), Step((0x000, "82 02"), ((0x702, "00"),)), *bringup_script()[1:]]
    with session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_drive_boots_in_fault_is_reset() -> None:
    enable = enable_steps(initial=("08 02", "40 02"))
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), *configure(1), *configure(2), nmt("01", 1), nmt("01", 2),
             enable[0],
             controlword(1, "00 00"), controlword(1, "80 00"),      # rising edge of bit 7
             statusword(1, "40 02"),                                # → switch on disabled
             *enable[1:]]
    with session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_fault_that_will_not_reset_times_out_naming_state() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), *configure(1), *configure(2), nmt("01", 1), nmt("01", 2),
             statusword(1, "08 02"), controlword(1, "00 00"), controlword(1, "80 00"),
             *[statusword(1, "08 02")] * 200]
    with pytest.raises(DriveTimeoutError, match=r"node 1: after FAULT_RESET \(0x0080\) expected CiA 402 "
                                                r"SWITCH_ON_DISABLED, statusword 0x0208 \(FAULT\)"), \
            session(steps) as (m, _peer):
        m.bring_up()


def test_wrong_pdo_mapping_names_expected_and_seen() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), *configure(1, mapping_tpdo3="08 00 77 60")[:11]]
    with pytest.raises(DriveError, match=r"node 1: PDO mapping 0x1A00 is \[0x60410010, 0x60640020, 0x60770008\], "
                                         r"expected \[0x60410010, 0x60640020, 0x60770010\]"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_encoder_resolution_mismatch_is_a_config_error() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), *configure(1, increments="00 00 10 00")[:4]]
    with pytest.raises(ConfigError, match=r"node 1: encoder resolution 0x608F is 1048576 increments / 1 rev, "
                                          r"configured 8388608"), session(steps) as (m, _peer):
        m.bring_up()


def test_shutdown_is_idempotent_and_silent_before_bring_up() -> None:
    with session([]) as (m, peer):
        m.shutdown()
        m.shutdown()
    assert frames_after_script(peer) == []


def test_deadline_must_lie_inside_the_period() -> None:
    bus = can.Bus(interface="virtual", channel=f"master-test-{uuid.uuid4().hex}")
    try:
        with pytest.raises(ConfigError, match="tpdo_deadline 1000 us must lie inside the period 1000 us"):
            Master(bus, drives_config(), RESOLUTION, 1000.0, 1e-3)
        Master(bus, drives_config(), RESOLUTION, 1000.0, 1.0, lockstep=True)  # lockstep: the master may wait
        with pytest.raises(ConfigError, match="tpdo_deadline"):
            Master(bus, drives_config(), RESOLUTION, 1000.0, 0.0, lockstep=True)
    finally:
        bus.shutdown()


def test_sigint_in_the_loop_still_shuts_the_drives_down() -> None:
    steps = [*bringup_script(), sync(tpdo(1, "27 02", "03 00 00 00"), tpdo(2, "27 02", "04 00 00 00"))]
    with pytest.raises(KeyboardInterrupt), session(steps) as (m, peer):
        m.bring_up()
        m.sync_collect()
        signal.raise_signal(signal.SIGINT)  # default handler: KeyboardInterrupt inside the with block
    assert peer.errors == []
    assert frames_after_script(peer) == SHUTDOWN_WIRE


def test_python_can_errors_become_bus_errors() -> None:
    channel = f"master-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    master = Master(bus, drives_config(), RESOLUTION, 40.0, 0.02)
    bus.shutdown()
    with pytest.raises(BusError, match=r"CAN receive failed") as info:
        master.bring_up()
    assert isinstance(info.value.__cause__, can.CanError)
    master.shutdown()  # logs, does not raise
    master.shutdown()


def test_master_can_ids_are_exactly_what_the_master_consumes() -> None:
    assert master_can_ids(drives_config()) == (0x181, 0x081, 0x581, 0x701, 0x182, 0x082, 0x582, 0x702)


def test_rated_torque_is_read_from_the_drive(caplog: pytest.LogCaptureFixture) -> None:
    """0x6076 = 2500 mN·m although 2 N·m is configured: the drive's value scales ‰ and sets 0x6072 (4000 ‰)."""
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), *configure(1, rated="C4 09 00 00", max_torque="A0 0F 00 00"),
             *configure(2), nmt("01", 1), nmt("01", 2), *enable_steps(),
             sync(tpdo(1, "27 02", "00 00 00 00"), tpdo(2, "27 02", "00 00 00 00")), *rpdos("90 01", "F4 01")]
    with caplog.at_level("WARNING", logger="drivers.bringup"), session(steps) as (m, peer):
        m.bring_up()
        assert m.scale_motor.rated_torque == pytest.approx(2.5)
        m.sync_collect()
        assert m.command(1.0, 1.0) == (400, 500)
    assert peer.errors == []
    assert "node 1: rated torque 0x6076 is 2.5 N*m, configured 2 N*m" in caplog.text
