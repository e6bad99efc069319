"""``hil doctor`` against the emulated drives (both profiles) on python-can ``virtual`` in one process: it reports
them, plans bring-up, and changes nothing — no NMT, no SYNC, no PDO, no SDO download on the wire, and the drives'
object dictionaries exactly as before."""

from __future__ import annotations

import copy
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from drivers import codec
from drivers.codec import Frame, NmtCommand
from drivers.od import DriveProfile
from hil.cli.main import main
from hil.config import Config, load_config
from sim_plant.emulator import Emulator
from tests.drive_master import PAPER, ROOT, paper_config

ACCEL = ROOT / "configs" / "accelerometer.yaml"

SDO_READS = {0x40, 0x60, 0x70}  # upload initiate, upload segment (toggle 0 / 1)


@contextmanager
def emulated(profile: DriveProfile, setup: Sequence[Frame] = (),
             cfg: Config | None = None) -> Iterator[tuple[str, Emulator, list[can.Message]]]:
    """The emulator (of ``cfg``, default paper.yaml) serving a fresh virtual channel in a thread, and every frame seen
    on that channel after the ``setup`` frames (sent first, by the test)."""
    channel = f"doctor-{uuid.uuid4().hex}"
    ebus = can.Bus(interface="virtual", channel=channel)
    emu = Emulator(cfg or paper_config(), ebus, profile=profile)
    emu.start(0)
    stop = threading.Event()
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    if setup:
        with can.Bus(interface="virtual", channel=channel) as tester:
            for f in setup:
                tester.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
            time.sleep(0.2)
    spy = can.Bus(interface="virtual", channel=channel)
    seen: list[can.Message] = []
    try:
        yield channel, emu, seen
    finally:
        stop.set()
        thread.join(5.0)
        while (m := spy.recv(0)) is not None:
            seen.append(m)
        emu.close()
        ebus.shutdown()
        spy.shutdown()


def doctor(channel: str, *extra: str, config: Path = PAPER) -> int:
    return main(["doctor", "--config", str(config), "-i", "virtual", "-c", channel, *extra])


def assert_read_only(seen: list[can.Message], silent: int | None = None) -> None:
    """Only SDO uploads; an SDO abort (the client's, after a timeout) only to the ``silent`` node."""
    sent = [m for m in seen if 0x601 <= m.arbitration_id <= 0x67F]
    assert sent, "doctor sent no SDO request at all"
    assert not [m for m in seen if m.arbitration_id in (0x000, 0x080)], "NMT or SYNC on the wire"
    assert not [m for m in seen if 0x181 <= m.arbitration_id <= 0x57F], "a PDO on the wire"
    aborts = {m.arbitration_id - 0x600 for m in sent if m.data[0] == 0x80}
    assert aborts <= ({silent} if silent is not None else set()), "an SDO abort to a drive that answers"
    assert {m.data[0] for m in sent} <= SDO_READS | {0x80}, "an SDO download on the wire"


@pytest.mark.parametrize("profile", list(DriveProfile))
def test_doctor_reports_and_changes_nothing(profile: DriveProfile, capsys: pytest.CaptureFixture[str]) -> None:
    with emulated(profile) as (channel, emu, seen):
        before = [(copy.deepcopy(d.values), d.nmt, d.state) for d in emu.drives]
        code = doctor(channel)
        after = [(copy.deepcopy(d.values), d.nmt, d.state) for d in emu.drives]
    out = capsys.readouterr().out
    assert code == 0, out
    assert after == before
    assert_read_only(seen)
    assert "bring-up would succeed" in out
    assert "bus load of the configured cycle: 515 bits/cycle x 1000 Hz" in out
    assert out.count("device type (0x1000)     0x00020192") == 2
    if profile is DriveProfile.CIA402_DEFAULT:
        assert '"sim_plant CiA 402 drive (factory defaults)"' in out
        assert "would disable TPDO2 (was position_actual on 0x281, every SYNC)" in out
        assert ("would map TPDO1 = statusword + position_actual + torque_actual on 0x182, every SYNC (was statusword "
                "on 0x182, event-driven (0xFF))") in out
        assert "would write 0x1006:00 = 1000 (communication cycle period 1000 us)" in out
        assert "warning: node 1: 0x608F absent" in out
        assert "would send NMT reset communication (no boot-up or heartbeat heard)" in out
    else:
        assert "TPDO1 is already statusword + position_actual + torque_actual on 0x181, every SYNC: unchanged" in out
        assert "would skip interpolation period value 1: 0x60C2:01 absent" in out
        assert "encoder (0x608F)         8388608 increments / 1 rev" in out


def test_doctor_lists_problems_and_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = PAPER.read_text(encoding="utf-8").replace("load:  {node_id: 2,", "load:  {node_id: 3,")
    text = text.replace("pdo_setup: configure", "pdo_setup: verify")
    assert "node_id: 3" in text and "pdo_setup: verify" in text
    cfg = tmp_path / "wrong.yaml"
    cfg.write_text(text, encoding="utf-8")
    with emulated(DriveProfile.CIA402_DEFAULT) as (channel, _emu, seen):
        code = doctor(channel, "--scan", config=cfg)
    out = capsys.readouterr().out
    assert code == 1, out
    assert_read_only(seen, silent=3)
    assert "nodes answering an SDO read of 0x1000: 1, 2" in out
    assert "bring-up would fail (3 problems):" in out
    assert "  - node 3 (load): no SDO answer" in out
    assert ("  - node 1: RPDO1 is controlword on 0x201, event-driven (0xFF), expected controlword + target_torque on "
            "0x201, every SYNC (drives.pdo_setup: verify)") in out
    assert "leave TPDO2 valid" in out


def test_doctor_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["doctor", "--config", str(PAPER)]) == 2  # udp_multicast, no port
    assert "--port: udp_multicast needs the port" in capsys.readouterr().err
    assert main(["doctor", "--config", str(PAPER), "-i", "virtual", "-c", "x", "-b", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "-b/--bitrate: must be > 0" in err


def test_a_stopped_drive_is_named_as_such(capsys: pytest.CaptureFixture[str]) -> None:
    """After a run the drives are in NMT stopped (heartbeat on): doctor says so instead of "no answer"."""
    setup = [codec.make_sdo_download(1, 0x1017, 0, (50).to_bytes(2, "little")), codec.make_nmt(NmtCommand.STOP, 1)]
    with emulated(DriveProfile.PROJECT, setup) as (channel, _emu, seen):
        code = doctor(channel)
    out = capsys.readouterr().out
    assert code == 1, out
    assert_read_only(seen, silent=1)
    assert "  - node 1 (motor): in NMT stopped (its heartbeat says so), where it answers no SDO" in out
    assert "bring-up would fail (1 problem):" in out


def test_doctor_checks_the_accelerometer_like_a_drive(capsys: pytest.CaptureFixture[str]) -> None:
    """Identity, the objects its TPDO maps, the TPDO1 plan (drivers.pdo, as bring-up), heartbeat; nothing written."""
    with emulated(DriveProfile.PROJECT, cfg=load_config(ACCEL)) as (channel, emu, seen):
        assert emu.sensor is not None
        before = (copy.deepcopy(emu.sensor.values), emu.sensor.nmt)
        code = doctor(channel, config=ACCEL)
        after = (copy.deepcopy(emu.sensor.values), emu.sensor.nmt)
    out = capsys.readouterr().out
    assert code == 0, out
    assert after == before
    assert_read_only(seen)
    assert any(m.arbitration_id == 0x603 for m in seen)  # it was asked
    sensor = out[out.index("sensor accelerometer, node 3"):]
    for line in ("device type (0x1000)     0x00020194", "product code (0x1018:2)  0x00000404",
                 "AI value (0x9130:1)      0 counts = 0 m/s^2", "AI status (0x6150:1)     0x00 (valid)",
                 "heartbeat (0x1017)       0 (none)", "TPDO1 (0x1800)           ai_process_value on 0x183, "
                 "event-driven (0xFF)", "RPDO1 (0x1400)           absent",
                 "would map TPDO1 = ai_process_value + ai_status on 0x183, every SYNC (was ai_process_value on 0x183, "
                 "event-driven (0xFF))", "would write 0x1017 = 100 ms", "would send NMT start\n"):
        assert line in sensor, line
    assert "bus load of the configured cycle: 620 bits/cycle x 1000 Hz" in out  # the sensor's TPDO counted
    assert "bring-up would succeed" in out


def test_doctor_names_a_wrong_or_missing_accelerometer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = ACCEL.read_text(encoding="utf-8")
    wrong, missing = tmp_path / "wrong.yaml", tmp_path / "missing.yaml"
    wrong.write_text(text.replace("    node_id: 3\n", "    node_id: 3\n    product_code: 0x00000999\n"), encoding="utf-8")
    missing.write_text(text.replace("    node_id: 3\n", "    node_id: 5\n"), encoding="utf-8")
    assert "0x00000999" in wrong.read_text() and "node_id: 5" in missing.read_text()
    with emulated(DriveProfile.PROJECT, cfg=load_config(ACCEL)) as (channel, _emu, seen):
        codes = doctor(channel, config=wrong), doctor(channel, config=missing)
    out = capsys.readouterr().out
    assert codes == (1, 1), out
    assert_read_only(seen, silent=5)
    assert ("  - node 3: product code 0x1018:02 is 0x00000404, configured 0x00000999 (sensors.accelerometer: is this "
            "the accelerometer?)") in out
    assert "  - node 5 (accelerometer): no SDO answer" in out
