"""Bring-up of two factory-default CiA 402 drives (the emulator's ``cia402_default`` profile, in a thread on
python-can ``virtual``): exactly what is written, in order, then a run and a clean shutdown."""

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
from drivers.errors import DriveError
from drivers.master import FrameRecord, Master
from drivers.od import MAPPABLE, DriveProfile
from drivers.settings import PdoConfig, PdoMapping, PdoSetup
from hil.config import Config, load_config
from sim_plant.emulator import Emulator
from tests.test_master_peer import SHUTDOWN_WIRE

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
FACTORY = DriveProfile.CIA402_DEFAULT

# What bring-up writes to a factory-default drive, node 1 (REFERENCE.md §2: CiA 301 PDO procedure), in order.
FACTORY_WRITES_NODE1 = [
    "23 01 18 01 81 02 00 80",  # TPDO2 (position, every SYNC): COB-ID invalid — disabled
    "23 00 14 01 01 02 00 80",  # RPDO1 step 1: COB-ID 0x201 invalid
    "2f 00 16 00 00 00 00 00",  # step 2: mapping count 0
    "23 00 16 01 10 00 40 60",  # step 3: entry 1 controlword
    "23 00 16 02 10 00 71 60",  # step 3: entry 2 target torque
    "2f 00 16 00 02 00 00 00",  # step 4: count 2
    "2f 00 14 02 01 00 00 00",  # step 5: transmission type 1 (every SYNC)
    "23 00 14 01 01 02 00 00",  # step 6: COB-ID 0x201 valid
    "23 00 18 01 81 01 00 80",  # TPDO1 step 1
    "2f 00 1a 00 00 00 00 00",  # step 2
    "23 00 1a 01 10 00 41 60",  # step 3: statusword
    "23 00 1a 02 20 00 64 60",  # step 3: position actual
    "23 00 1a 03 10 00 77 60",  # step 3: torque actual
    "2f 00 1a 00 03 00 00 00",  # step 4
    "2f 00 18 02 01 00 00 00",  # step 5
    "23 00 18 01 81 01 00 00",  # step 6
    "23 06 10 00 e8 03 00 00",  # 0x1006 = 1000 us
    "2f c2 60 01 01 00 00 00",  # 0x60C2:01 = 1
    "2f c2 60 02 fd 00 00 00",  # 0x60C2:02 = -3 (1 ms)
    "2f 60 60 00 0a 00 00 00",  # modes of operation = 10 (CST); then 0x6061 is polled until it shows 10
    "2b 17 10 00 64 00 00 00",  # heartbeat 100 ms
    "2b 72 60 00 88 13 00 00",  # max torque 5000 per mille (10 N*m of 2 N*m rated)
    "2b 71 60 00 00 00 00 00",  # target torque 0
    "2b 40 60 00 06 00 00 00",  # (after NMT start) shutdown
    "2b 40 60 00 07 00 00 00",  # switch on
    "2b 40 60 00 0f 00 00 00",  # enable operation
]
NMT = [("82", 1), ("82", 2), ("80", 1), ("80", 2), ("01", 1), ("01", 2), ("02", 1), ("02", 2)]


@pytest.fixture(scope="module")
def cfg() -> Config:
    c = load_config(CONFIG)
    return dataclasses.replace(c, drives=dataclasses.replace(c.drives, heartbeat_timeout=1.0))


@contextmanager
def rig(cfg: Config, records: list[FrameRecord]) -> Iterator[tuple[Master, Emulator]]:
    channel = f"factory-{uuid.uuid4().hex}"
    mbus = can.Bus(interface="virtual", channel=channel)
    ebus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    emu = Emulator(cfg, ebus, profile=FACTORY)
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        with Master(mbus, cfg.drives, cfg.encoder.resolution, 1000.0, 1.0, lockstep=True,
                    frame_sink=records.append) as master:
            yield master, emu
    finally:
        time.sleep(0.1)
        stop.set()
        thread.join(5.0)
        emu.close()
        mbus.shutdown()
        ebus.shutdown()


def test_factory_default_drives_are_configured_run_and_stop(cfg: Config) -> None:
    records: list[FrameRecord] = []
    with rig(cfg, records) as (m, emu):
        m.bring_up()
        statuswords = set()
        for k in range(2000):
            s = m.sync_collect()
            statuswords.add(s.load.statusword)
            m.command(0.1 if k < 1000 else -0.1, 0.0)
    tx = [(r.arbitration_id, r.data) for r in records if not r.is_rx]
    downloads = [d.hex(" ") for i, d in tx if i == 0x601 and d[0] & 0xE0 == 0x20]
    assert downloads == FACTORY_WRITES_NODE1
    assert [(d[:1].hex(), d[1]) for i, d in tx if i == 0x000] == NMT
    assert tx[-len(SHUTDOWN_WIRE):] == SHUTDOWN_WIRE
    assert not any(r.is_rx and r.arbitration_id in (0x281, 0x282) for r in records)  # TPDO2 disabled in pre-op
    assert (s.cycle, s.missing_count, s.late_count, s.duplicate_count) == (2000, 0, 0, 0)
    assert len(statuswords) > 1 and {decode_statusword(sw) for sw in statuswords} == {Cia402State.OPERATION_ENABLED}
    assert all(decode_statusword(sw) is Cia402State.SWITCH_ON_DISABLED for sw in m.shutdown_statuswords
               if sw is not None)
    for drive in (emu.motor, emu.load):
        assert drive.state is Cia402State.SWITCH_ON_DISABLED and drive.nmt is NmtState.STOPPED
    ident = m.report.identities[1]
    assert (ident.name, ident.vendor_id, ident.is_cia402) == ("sim_plant CiA 402 drive (factory defaults)", 0xF1E,
                                                              True)
    assert [w for _t, w in m.report.warnings] == [
        f"node {n}: position encoder resolution 0x608F absent: using the configured 8388608 counts/rev "
        f"(encoder.resolution)" for n in (1, 2)]


def test_verify_refuses_the_factory_mapping_and_writes_no_pdo(cfg: Config) -> None:
    verify = dataclasses.replace(cfg, drives=dataclasses.replace(cfg.drives, pdo=PdoConfig(setup=PdoSetup.VERIFY)))
    records: list[FrameRecord] = []
    with pytest.raises(DriveError, match=r"node 1: RPDO1 is controlword on 0x201, event-driven \(0xFF\), expected "
                                         r"controlword \+ target_torque on 0x201, every SYNC"), rig(verify, records) as (m, _):
        m.bring_up()
    assert not [d for i, d in ((r.arbitration_id, r.data) for r in records if not r.is_rx)
                if i == 0x601 and d[0] & 0xE0 == 0x20]


def test_another_mapping_on_other_pdos(cfg: Config) -> None:
    """drives.pdo on RPDO2 (torque first) and TPDO3 (torque actual first): bring-up disables RPDO1, TPDO1 and
    TPDO2, configures those two, and the cycle runs on 0x30n / 0x38n with the torque one period late."""
    pdo = PdoConfig(PdoMapping(2, (MAPPABLE["target_torque"], MAPPABLE["controlword"])),
                    PdoMapping(3, (MAPPABLE["torque_actual"], MAPPABLE["statusword"], MAPPABLE["position_actual"])))
    other = dataclasses.replace(cfg, drives=dataclasses.replace(cfg.drives, pdo=pdo))
    records: list[FrameRecord] = []
    with rig(other, records) as (m, _emu):
        m.bring_up()
        sent, seen = [], []
        for k in range(300):
            s = m.sync_collect()
            seen.append(s.motor.torque_permille)
            sent.append(m.command(0.2 if k % 100 < 50 else -0.2, 0.0)[0])
    assert (s.missing_count, s.unknown_count, s.wrong_dlc_count) == (0, 0, 0)
    assert seen[2:] == sent[:-2] and {100, -100} <= set(sent)
    assert m.report.pdo_lines[1] == [
        "disable RPDO1 (was controlword on 0x201, event-driven (0xFF))",
        "disable TPDO1 (was statusword on 0x181, event-driven (0xFF))",
        "disable TPDO2 (was position_actual on 0x281, every SYNC)",
        "map RPDO2 = target_torque + controlword on 0x301, every SYNC (was disabled)",
        "map TPDO3 = torque_actual + statusword + position_actual on 0x381, every SYNC (was disabled)"]
    rx_ids = {r.arbitration_id for r in records if r.is_rx}
    tx_ids = {r.arbitration_id for r in records if not r.is_rx}
    assert {0x381, 0x382} <= rx_ids and not rx_ids & {0x181, 0x182, 0x281, 0x282}
    assert {0x301, 0x302} <= tx_ids and not tx_ids & {0x201, 0x202}
