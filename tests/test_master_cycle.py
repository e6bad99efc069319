"""The master's cyclic phase in scripted exchanges with exact bytes (see test_master_peer): wrap-around,
duplicate, late, missing, unknown-node and wrong-DLC TPDOs, EMCY, statusword and heartbeat supervision."""

from __future__ import annotations

import itertools
import time

import pytest

from drivers.errors import DriveError, DriveFault, DriveResetError, DriveTimeoutError
from tests.test_master_peer import (
    RESOLUTION,
    Step,
    bringup_script,
    drives_config,
    rpdos,
    session,
    sync,
    tpdo,
)


def test_position_wraparound_is_seamless() -> None:
    # motor: 0x7FFFFFFE, 0x7FFFFFFF, 0x80000000 (= −2^31), 0x80000001; load runs backwards across the wrap.
    motor = ["FE FF FF 7F", "FF FF FF 7F", "00 00 00 80", "01 00 00 80"]
    load = ["01 00 00 80", "00 00 00 80", "FF FF FF 7F", "FE FF FF 7F"]
    steps = list(bringup_script())
    for pm, pl in zip(motor, load, strict=True):
        steps += [sync(tpdo(1, "27 02", pm), tpdo(2, "27 02", pl)), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        samples = []
        for _ in motor:
            samples.append(m.sync_collect())
            m.command(0.0, 0.0)
    assert peer.errors == []
    assert [s.motor.counts for s in samples] == [2**31 - 2, 2**31 - 1, -(2**31), -(2**31) + 1]
    assert [s.motor.position for s in samples] == [2**31 - 2, 2**31 - 1, 2**31, 2**31 + 1]
    assert [s.load.position for s in samples] == [-(2**31) + 1, -(2**31), -(2**31) - 1, -(2**31) - 2]
    theta = [m.scale_motor.counts_to_rad(s.motor.position) for s in samples]
    step = 2 * 3.141592653589793 / RESOLUTION
    assert [b - a for a, b in itertools.pairwise(theta)] == pytest.approx([step] * 3, rel=1e-9)


def test_duplicate_tpdo_is_flagged_and_first_kept() -> None:
    steps = [*bringup_script(),
             sync(tpdo(1, "27 02", "05 00 00 00"), tpdo(1, "27 02", "06 00 00 00"), tpdo(2, "27 02", "07 00 00 00")),
             *rpdos(),
             sync(tpdo(1, "27 02", "08 00 00 00"), tpdo(2, "27 02", "09 00 00 00")), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        s1 = m.sync_collect()
        m.command(0.0, 0.0)
        s2 = m.sync_collect()
        m.command(0.0, 0.0)
    assert peer.errors == []
    assert (s1.motor.duplicate, s1.motor.counts, s1.load.duplicate, s1.duplicate_count) == (True, 5, False, 1)
    assert not s1.motor.missing and not s1.load.missing
    assert (s2.motor.duplicate, s2.motor.counts, s2.duplicate_count) == (False, 8, 1)


def test_frame_after_window_closed_is_late_on_next_sample() -> None:
    """Both TPDO1 are in, the window closes; a second copy queued after it is late (and discarded) next cycle."""
    steps = [*bringup_script(),
             sync(tpdo(1, "27 02", "05 00 00 00"), tpdo(2, "27 02", "07 00 00 00"), tpdo(2, "27 02", "07 00 00 00")),
             *rpdos(), sync(tpdo(1, "27 02", "08 00 00 00"), tpdo(2, "27 02", "09 00 00 00")), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        s1 = m.sync_collect()
        m.command(0.0, 0.0)
        time.sleep(0.02)  # the extra copy is queued before the next SYNC
        s2 = m.sync_collect()
        m.command(0.0, 0.0)
    assert peer.errors == []
    assert (s1.load.counts, s1.load.late, s1.late_count, s1.duplicate_count) == (7, False, 0, 0)
    assert (s2.load.counts, s2.load.late, s2.load.missing, s2.late_count, s2.duplicate_count) == (9, True, False, 1, 0)
    assert not s2.motor.late


def test_tpdo_from_unknown_node_and_wrong_dlc_are_counted_and_ignored() -> None:
    steps = [*bringup_script(),
             sync((0x185, "27 02 AA AA AA AA 00 00"), (0x181, "27 02 01 00 00"),
                  tpdo(1, "27 02", "03 00 00 00"), tpdo(2, "27 02", "04 00 00 00")),
             *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        s = m.sync_collect()
        m.command(0.0, 0.0)
    assert peer.errors == []
    assert (s.unknown_count, s.wrong_dlc_count, s.motor.counts, s.load.counts) == (1, 1, 3, 4)
    assert not (s.motor.missing or s.load.missing or s.motor.duplicate)


def test_missing_then_late_tpdo() -> None:
    steps = [*bringup_script(),
             sync(tpdo(2, "27 02", "04 00 00 00")),                        # node 1 does not answer in time …
             Step(None, (tpdo(1, "27 02", "03 00 00 00"),), delay=0.04),   # … but 40 ms later (deadline 20 ms)
             *rpdos(),
             sync(tpdo(1, "27 02", "05 00 00 00"), tpdo(2, "27 02", "06 00 00 00")), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        t0 = time.monotonic_ns()
        s1 = m.sync_collect()
        waited = time.monotonic_ns() - s1.sync_time_ns
        m.command(0.0, 0.0)
        time.sleep(0.06)
        s2 = m.sync_collect()
        m.command(0.0, 0.0)
    assert peer.errors == []
    assert s1.motor.missing and not s1.load.missing and s1.missing_count == 1
    assert waited >= 20e6 and s1.sync_time_ns >= t0  # waited for the deadline …
    # … and not beyond: had it still been reading when node 1's answer came (40 ms), that answer would be flagged
    # late on this sample; it is found only by the next transaction's drain (whatever the machine's load)
    assert not s1.motor.late and s1.late_count == 0
    assert s2.motor.late and not s2.motor.missing and s2.motor.counts == 5 and s2.late_count == 1


def test_missing_sample_holds_last_values() -> None:
    steps = [*bringup_script(), sync(tpdo(1, "27 02", "03 00 00 00", "0A 00"), tpdo(2, "27 02", "04 00 00 00")),
             *rpdos(), sync(tpdo(2, "27 02", "05 00 00 00")), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        m.sync_collect()
        m.command(0.0, 0.0)
        s = m.sync_collect()
        m.command(0.0, 0.0)
    assert peer.errors == []
    assert (s.motor.missing, s.motor.counts, s.motor.torque_permille, s.load.counts) == (True, 3, 10, 5)


def test_emcy_in_cyclic_phase_raises_drive_fault() -> None:
    steps = [*bringup_script(), sync((0x082, "10 23 03 00 00 00 00 00"), tpdo(1, "27 02", "03 00 00 00"))]
    with pytest.raises(DriveFault) as info, session(steps) as (m, _peer):
        m.bring_up()
        m.sync_collect()
    assert (info.value.node, info.value.error_code, info.value.error_register) == (2, 0x2310, 0x03)
    assert "node 2: EMCY error code 0x2310, error register 0x03" in str(info.value)


def test_statusword_leaving_operation_enabled_raises() -> None:
    steps = [*bringup_script(), sync(tpdo(1, "27 02", "03 00 00 00"), tpdo(2, "08 02", "04 00 00 00"))]
    with pytest.raises(DriveFault, match=r"node 2: statusword 0x0208 \(FAULT\) in cycle 1, expected "
                                         r"OPERATION_ENABLED") as info, session(steps) as (m, _peer):
        m.bring_up()
        m.sync_collect()
    assert info.value.node == 2


def test_heartbeat_consumer_times_out_silent_node() -> None:
    cycles = [[sync((0x701, "05"), tpdo(1, "27 02", "03 00 00 00"), tpdo(2, "27 02", "04 00 00 00")), *rpdos()]
              for _ in range(20)]
    steps = [*bringup_script(), *[s for c in cycles for s in c]]
    with pytest.raises(DriveTimeoutError, match=r"node 2: no heartbeat for \d+ ms \(consumer timeout 100 ms\)"), \
            session(steps, drives_config(heartbeat_timeout=0.1)) as (m, _peer):
        m.bring_up()
        for _ in range(20):
            m.sync_collect()
            m.command(0.0, 0.0)
            time.sleep(0.02)


def test_heartbeat_reporting_pre_operational_raises() -> None:
    steps = [*bringup_script(), sync((0x701, "7F"), tpdo(1, "27 02", "03 00 00 00"))]
    with pytest.raises(DriveResetError, match=r"node 1 left NMT OPERATIONAL: its heartbeat 0x701 \[7f\] shows "
                                              r"PRE_OPERATIONAL"), \
            session(steps) as (m, _peer):
        m.bring_up()
        m.sync_collect()


def test_command_saturates_and_is_once_per_cycle() -> None:
    steps = [*bringup_script(), sync(tpdo(1, "27 02", "03 00 00 00"), tpdo(2, "27 02", "04 00 00 00")),
             *rpdos("88 13", "78 EC")]  # +5000 ‰, −5000 ‰: 10 N·m limit of a 2 N·m rated drive
    with session(steps) as (m, peer):
        with pytest.raises(DriveError, match="after bring_up"):
            _ = m.scale_motor
        with pytest.raises(DriveError, match="expected CYCLIC"):
            m.sync_collect()
        m.bring_up()
        with pytest.raises(DriveError, match="must follow sync_collect"):
            m.command(0.0, 0.0)
        m.sync_collect()
        with pytest.raises(DriveError, match="no command"):
            m.sync_collect()
        assert m.command(1e3, -1e3) == (5000, -5000)
        with pytest.raises(DriveError, match="must follow sync_collect"):
            m.command(0.0, 0.0)
    assert peer.errors == []
