"""Bring-up, shutdown and error paths of the master in scripted exchanges with exact bytes (see test_master_peer)."""

from __future__ import annotations

import dataclasses
import signal
import time
import uuid

import can
import pytest

from drivers.errors import BusError, DriveError, DriveTimeoutError
from drivers.master import Master, master_can_ids
from drivers.settings import PdoConfig, PdoSetup
from observer.errors import ConfigError
from tests.test_master_peer import (
    RESOLUTION,
    SHUTDOWN_WIRE,
    Step,
    absent,
    boot,
    bringup_script,
    configure,
    controlword,
    drives_config,
    enable_steps,
    frames_after_script,
    identity_steps,
    mode_steps,
    nmt,
    pdo_steps,
    period_steps,
    prepare_steps,
    read,
    rpdos,
    scale_steps,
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
    steps = [*prepare_steps(), *pdo_steps(1), *period_steps(1), write(1, "2F", "60 60 00", "0A 00 00 00"),
             Step((0x601, "40 61 60 00 00 00 00 00"), ((0x581, "80 61 60 00 00 00 00 08"),))]
    with pytest.raises(DriveError, match=r"node 1: SDO read 6061:00 aborted with 0x08000000 \(GENERAL\)"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []
    assert frames_after_script(peer) == SHUTDOWN_WIRE  # bring-up failed: the drives are still told to stop


def test_drive_that_never_answers_sdo() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), Step((0x601, "40 00 10 00 00 00 00 00"))]  # no answer
    t0 = time.monotonic()
    with pytest.raises(DriveTimeoutError, match=r"node 1: no SDO answer to read 1000:00 within 100 ms"), \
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
    steps = [*prepare_steps(), *configure(1), *configure(2), nmt("01", 1), nmt("01", 2),
             enable[0],
             controlword(1, "00 00"), controlword(1, "80 00"),      # rising edge of bit 7
             statusword(1, "40 02"),                                # → switch on disabled
             *enable[1:]]
    with session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_fault_that_will_not_reset_times_out_naming_state() -> None:
    steps = [*prepare_steps(), *configure(1), *configure(2), nmt("01", 1), nmt("01", 2),
             statusword(1, "08 02"), controlword(1, "00 00"), controlword(1, "80 00"),
             *[statusword(1, "08 02")] * 200]
    with pytest.raises(DriveTimeoutError, match=r"node 1: after FAULT_RESET \(0x0080\) expected CiA 402 "
                                                r"SWITCH_ON_DISABLED, statusword 0x0208 \(FAULT\)"), \
            session(steps) as (m, _peer):
        m.bring_up()


def test_wrong_pdo_mapping_names_expected_and_seen() -> None:
    """pdo_setup: verify (a drive with a fixed mapping): a mapping that differs is refused, nothing written."""
    steps = [*prepare_steps(), *pdo_steps(1, mapping_tpdo3="08 00 77 60")]
    drives = dataclasses.replace(drives_config(), pdo=PdoConfig(setup=PdoSetup.VERIFY))
    with pytest.raises(DriveError, match=r"node 1: TPDO1 is statusword \+ position_actual \+ 0x60770008 on 0x181, "
                                         r"every SYNC, expected statusword \+ position_actual \+ torque_actual on "
                                         r"0x181, every SYNC \(drives.pdo_setup: verify\)"), \
            session(steps, drives) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_encoder_resolution_mismatch_is_a_config_error() -> None:
    steps = [*prepare_steps(), *pdo_steps(1), *period_steps(1), *mode_steps(1),
             *scale_steps(1, increments="00 00 10 00")]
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
    # Python's own handler, also in a suite started as a background job (which inherits SIGINT ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt), session(steps) as (m, peer):
            m.bring_up()
            m.sync_collect()
            signal.raise_signal(signal.SIGINT)  # KeyboardInterrupt inside the with block
    finally:
        signal.signal(signal.SIGINT, previous)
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
    steps = [*prepare_steps(), *configure(1, rated="C4 09 00 00", max_torque="A0 0F 00 00"),
             *configure(2), nmt("01", 1), nmt("01", 2), *enable_steps(),
             sync(tpdo(1, "27 02", "00 00 00 00"), tpdo(2, "27 02", "00 00 00 00")), *rpdos("90 01", "F4 01")]
    with caplog.at_level("WARNING", logger="drivers.bringup"), session(steps) as (m, peer):
        m.bring_up()
        assert m.scale_motor.rated_torque == pytest.approx(2.5)
        m.sync_collect()
        assert m.command(1.0, 1.0) == (400, 500)
    assert peer.errors == []
    assert "node 1: rated torque 0x6076 is 2.5 N*m, configured 2 N*m" in caplog.text


def test_optional_objects_absent_are_warnings(caplog: pytest.LogCaptureFixture) -> None:
    """No 0x1006, no 0x6076 (the configured rated torque scales), no 0x608F, no 0x6072: warned, not refused."""
    def drive(n: int) -> list[Step]:
        return [*pdo_steps(n),
                Step((0x600 + n, "23 06 10 00 A8 61 00 00"), ((0x580 + n, "80 06 10 00 00 00 02 06"),)),
                Step((0x600 + n, "2F C2 60 01 19 00 00 00"), ((0x580 + n, "80 C2 60 01 00 00 02 06"),)),
                write(n, "2F", "60 60 00", "0A 00 00 00"),
                read(n, "61 60 00", "4F", "00 00 00 00"), read(n, "61 60 00", "4F", "00 00 00 00"),  # mode lags
                read(n, "61 60 00", "4F", "0A 00 00 00"),
                absent(n, "76 60 00"), absent(n, "8F 60 01"),
                write(n, "2B", "17 10 00", "64 00 00 00"),
                Step((0x600 + n, "2B 72 60 00 88 13 00 00"), ((0x580 + n, "80 72 60 00 00 00 02 06"),)),
                write(n, "2B", "71 60 00", "00 00 00 00")]

    steps = [*prepare_steps(), *drive(1), *drive(2), nmt("01", 1), nmt("01", 2), *enable_steps()]
    with caplog.at_level("WARNING", logger="drivers.bringup"), session(steps) as (m, peer):
        m.bring_up()
        assert m.scale_motor.rated_torque == 2.0 and m.scale_load.resolution == RESOLUTION
    assert peer.errors == []
    assert [w for _t, w in m.report.warnings][:5] == [
        "node 1: 0x1006:00 absent, communication cycle period 25000 us not written",
        "node 1: 0x60C2:01 absent, interpolation period value 25 not written",
        "node 1: rated torque 0x6076 absent: using the configured 2 N*m (drives.*.rated_torque) for the per-mille "
        "torques",
        "node 1: position encoder resolution 0x608F absent: using the configured 8388608 counts/rev "
        "(encoder.resolution)",
        "node 1: max torque 0x6072 absent: the torque limit is the master's saturation only"]
    assert len(m.report.warnings) == 10 and "node 2: max torque 0x6072 absent" in caplog.text


def test_pdo_abort_names_step_object_and_code() -> None:
    """A drive that cannot map torque actual: the abort names the step of the CiA 301 procedure."""
    pdos = pdo_steps(1)
    tpdo1_old = [read(1, "00 18 01", "43", "81 01 00 00"), read(1, "00 18 02", "4F", "FF 00 00 00"),
                 read(1, "00 1A 00", "4F", "01 00 00 00"), read(1, "00 1A 01", "43", "10 00 41 60")]
    steps = [*prepare_steps(), *pdos[:8], *tpdo1_old, *pdos[14:],
             write(1, "23", "00 18 01", "81 01 00 80"), write(1, "2F", "00 1A 00", "00 00 00 00"),
             write(1, "23", "00 1A 01", "10 00 41 60"), write(1, "23", "00 1A 02", "20 00 64 60"),
             Step((0x601, "23 00 1A 03 10 00 77 60"), ((0x581, "80 00 1A 03 41 00 04 06"),))]
    with pytest.raises(DriveError, match=r"node 1: PDO configuration, TPDO1 step 3: mapping entry 3 \(torque_actual\): "
                                         r"1A00:03 = 0x60770010 aborted with 0x06040041 \(NOT_MAPPABLE\)"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_not_a_cia402_device_is_refused() -> None:
    steps = [boot(1, 2), nmt("80", 1), nmt("80", 2), read(1, "00 10 00", "43", "91 01 00 00"),
             *identity_steps(1)[1:], *identity_steps(2)]
    with pytest.raises(DriveError, match=r"node 1: device type 0x1000 is 0x00000191, not a CiA 402 drive"), \
            session(steps) as (m, peer):
        m.bring_up()
    assert peer.errors == []


def test_a_boot_up_queued_in_time_is_taken_though_read_after_the_deadline() -> None:
    """The master's process was kept from running past the boot timeout while the boot-ups were on the bus:
    they are in its queue, and one last look finds them (a clock that jumps past the deadline at once)."""
    from drivers.bringup import wait_for_nodes
    from drivers.monitor import Monitor, Port

    channel = f"late-boot-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as master_bus, \
            can.Bus(interface="virtual", channel=channel) as drives:
        for node in (1, 2):
            drives.send(can.Message(arbitration_id=0x700 + node, data=b"\x00", is_extended_id=False))
        ticks = iter(range(0, 10**12, 10**10))  # 10 s a reading: the first check is already past a 3 s timeout
        monitor = Monitor((1, 2), 10**9)
        wait_for_nodes(Port(master_bus, lambda: next(ticks), None), monitor, 3.0)
        assert all(w.heard for w in monitor.watch.values())
        monitor = Monitor((1, 2, 3), 10**9)  # node 3 never answers: still the timeout, naming it
        drives.send(can.Message(arbitration_id=0x701, data=b"\x00", is_extended_id=False))
        with pytest.raises(DriveTimeoutError, match=r"node 2, 3: no boot-up or heartbeat within 3 s"):
            wait_for_nodes(Port(master_bus, lambda: next(ticks), None), monitor, 3.0)
