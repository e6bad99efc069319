"""The master against the emulated rig (``sim_plant.Emulator`` in a thread) in lockstep over python-can ``virtual``.

Lockstep: the emulator advances its plant by exactly 1/rate per SYNC, so the master may wait long for the TPDOs
(a generous ``tpdo_deadline``) without changing the result; a healthy run must then have no missing frame.
Every emulator fault shows up as its typed event on the master side.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from drivers.codec import Cia402State, NmtState, decode_statusword
from drivers.errors import DriveFault, DriveTimeoutError
from drivers.master import CycleSample, FrameRecord, Master
from hil.config import Config, load_config
from hil.config.faults import parse_faults
from sim_plant.emulator import Emulator
from tests.test_master_peer import SHUTDOWN_WIRE

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
# Lockstep: the plant steps 1/rate per SYNC whatever the wall time; the long deadline and heartbeat timeout
# absorb scheduling stalls of a loaded machine (tens of ms seen, > 200 ms once).
MASTER_RATE = 1000.0
DEADLINE = 1.0
SHORT_DEADLINE = 0.2  # for the faults that make frames miss: each one costs a whole window
HEARTBEAT_TIMEOUT = 1.0


@pytest.fixture(scope="module")
def cfg() -> Config:
    c = load_config(CONFIG)
    return dataclasses.replace(c, drives=dataclasses.replace(c.drives, heartbeat_timeout=HEARTBEAT_TIMEOUT))


@contextmanager
def rig(cfg: Config, faults: tuple[str, ...] = (), records: list[FrameRecord] | None = None,
        deadline: float = DEADLINE) -> Iterator[tuple[Master, Emulator]]:
    """Emulator thread + master on a fresh virtual channel; the emulator keeps serving until the master is down."""
    channel = f"emu-{uuid.uuid4().hex}"
    mbus = can.Bus(interface="virtual", channel=channel)
    ebus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    emu = Emulator(cfg, ebus, faults=parse_faults(faults))
    emu.start(time.monotonic_ns())  # power on here, not whenever the thread gets to it: tests look at the drives
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        with Master(mbus, cfg.drives, cfg.encoder.resolution, MASTER_RATE, deadline, lockstep=True,
                    frame_sink=None if records is None else records.append) as master:
            yield master, emu
    finally:
        time.sleep(0.1)  # let the emulator act on the last frames of the shutdown
        stop.set()
        thread.join(5.0)
        emu.close()
        mbus.shutdown()
        ebus.shutdown()


def run_cycles(m: Master, n: int, permille: int = 50) -> list[CycleSample]:
    out = []
    for _ in range(n):
        out.append(m.sync_collect())
        m.command(permille * 2e-3, 0.0)
    return out


def test_lockstep_10000_cycles_no_missing_frame_and_clean_shutdown(cfg: Config) -> None:
    records: list[FrameRecord] = []
    sent: list[int] = []
    samples: list[CycleSample] = []
    with rig(cfg, records=records) as (m, emu):
        m.bring_up()
        assert m.scale_motor.rated_torque == pytest.approx(cfg.drives.motor.rated_torque)
        slowest = 0
        for k in range(10_000):
            t0 = time.monotonic_ns()
            s = m.sync_collect()
            slowest = max(slowest, time.monotonic_ns() - t0)
            samples.append(s)
            if k % 1000 == 999:  # the master's counts are the drive's, bit for bit
                assert s.motor.counts == emu.motor.values[(0x6064, 0)]
                assert s.load.counts == emu.load.values[(0x6064, 0)]
            tau = 0.2 if (k // 500) % 2 == 0 else -0.2  # a square wave: the motor moves back and forth
            sent.append(m.command(tau, -0.5 * tau)[0])
        syncs_before_shutdown = emu.syncs
    last = samples[-1]
    assert (last.cycle, last.missing_count, last.late_count, last.duplicate_count) == (10_000, 0, 0, 0), \
        f"slowest transaction {slowest / 1e6:.1f} ms"
    assert (last.unknown_count, last.wrong_dlc_count) == (0, 0)
    assert all(decode_statusword(s.motor.statusword) is Cia402State.OPERATION_ENABLED for s in samples)
    # One period of actuation delay: the torque reported at SYNC k+1 is the command sent after SYNC k−1.
    assert [s.motor.torque_permille for s in samples[2:]] == sent[:-2]
    assert sent[0] == 100 and sent[500] == -100
    # Clean shutdown on the wire and in the drives.
    tx = [(r.arbitration_id, r.data) for r in records if not r.is_rx]
    assert tx[-len(SHUTDOWN_WIRE):] == SHUTDOWN_WIRE
    assert sum(1 for r in tx if r[0] == 0x080) == 10_000 + 4 == syncs_before_shutdown + 4
    assert m.shutdown_statuswords is not None
    assert all(decode_statusword(sw) is Cia402State.SWITCH_ON_DISABLED for sw in m.shutdown_statuswords
               if sw is not None)
    assert None not in m.shutdown_statuswords
    for drive in (emu.motor, emu.load):
        assert drive.state is Cia402State.SWITCH_ON_DISABLED and drive.nmt is NmtState.STOPPED
    assert not any(r.is_rx and 0x081 <= r.arbitration_id <= 0x0FF for r in records)  # no EMCY at all


def test_emcy_fault_is_a_drive_fault_with_code_and_register(cfg: Config) -> None:
    with pytest.raises(DriveFault) as info, rig(cfg, ("emcy:node=1,at=0.05,code=0x2300",)) as (m, _emu):
        m.bring_up()
        run_cycles(m, 200)
    assert (info.value.node, info.value.error_code, info.value.error_register) == (1, 0x2300, 0x03)


def test_leave_enabled_is_a_drive_fault(cfg: Config) -> None:
    with pytest.raises(DriveFault, match=r"node 2: statusword 0x0240 \(SWITCH_ON_DISABLED\)") as info, \
            rig(cfg, ("leave_enabled:node=2,at=0.05",)) as (m, _emu):
        m.bring_up()
        run_cycles(m, 200)
    assert info.value.node == 2


def test_silent_drive_is_missing_then_heartbeat_timeout(cfg: Config) -> None:
    samples: list[CycleSample] = []
    with pytest.raises(DriveTimeoutError, match=r"node 1: no heartbeat for \d+ ms \(consumer timeout 1000 ms\)"), \
            rig(cfg, ("silent:node=1,at=0.05",), deadline=SHORT_DEADLINE) as (m, emu):
        m.bring_up()
        for _ in range(1000):
            samples.append(m.sync_collect())
            m.command(0.0, 0.0)
    # the dead drive did not keep the other one from being disabled and stopped
    assert m.shutdown_statuswords[0] is None
    assert emu.load.state is Cia402State.SWITCH_ON_DISABLED and emu.load.nmt is NmtState.STOPPED
    assert len(samples) > 50
    assert not any(s.motor.missing for s in samples[:49])
    assert all(s.motor.missing and not s.load.missing for s in samples[51:])


def test_dropped_tpdos_are_flagged_missing(cfg: Config) -> None:
    with rig(cfg, ("drop_tpdo:node=1,at=0.05,count=5",), deadline=SHORT_DEADLINE) as (m, _emu):
        m.bring_up()
        samples = run_cycles(m, 100)
    missing = [s.cycle for s in samples if s.motor.missing]
    assert len(missing) == 5 and missing == list(range(missing[0], missing[0] + 5))
    assert samples[-1].missing_count == 5 and not any(s.load.missing for s in samples)
    assert samples[missing[0] - 1].motor.counts == samples[missing[0] - 2].motor.counts  # held over


def test_wrong_dlc_is_counted_and_ignored(cfg: Config) -> None:
    with rig(cfg, ("wrong_dlc:node=2,at=0.05",), deadline=SHORT_DEADLINE) as (m, _emu):
        m.bring_up()
        samples = run_cycles(m, 100)
    assert samples[-1].wrong_dlc_count == 1 and samples[-1].missing_count == 1
    assert sum(s.load.missing for s in samples) == 1


def test_duplicate_tpdo_is_flagged(cfg: Config) -> None:
    with rig(cfg, ("duplicate_tpdo:node=1,at=0.05",)) as (m, _emu):
        m.bring_up()
        samples = run_cycles(m, 100)
    assert samples[-1].duplicate_count == 1 and samples[-1].missing_count == 0
    assert sum(s.motor.duplicate for s in samples) == 1


def test_delayed_tpdo_is_missing_then_late(cfg: Config) -> None:
    samples: list[CycleSample] = []
    with rig(cfg, ("delay_tpdo:node=1,at=0.05,us=250000,count=1",), deadline=SHORT_DEADLINE) as (m, _emu):
        m.bring_up()
        for _ in range(100):
            samples.append(m.sync_collect())
            m.command(0.0, 0.0)
            if samples[-1].motor.missing:
                time.sleep(0.1)  # the delayed frame (250 ms after its SYNC) comes in before the next SYNC
    k = next(i for i, s in enumerate(samples) if s.motor.missing)
    assert samples[-1].missing_count == 1 and samples[-1].late_count == 1 and samples[-1].duplicate_count == 0
    assert samples[k + 1].motor.late and not samples[k + 1].motor.missing
    assert sum(s.motor.late for s in samples) == 1


def test_drive_booting_in_fault_is_reset_during_bring_up(cfg: Config) -> None:
    with rig(cfg, ("boot_in_fault:node=1",)) as (m, emu):
        assert emu.motor.state in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE)
        m.bring_up()
        samples = run_cycles(m, 20)
    assert all(decode_statusword(s.motor.statusword) is Cia402State.OPERATION_ENABLED for s in samples)
    assert samples[-1].missing_count == 0
