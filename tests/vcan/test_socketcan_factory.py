"""Bring-up of two factory-default CiA 402 drives (``sim-plant`` with ``drive_profile: cia402_default`` in a
subprocess) over a real ``vcan0``, then a short lockstep run and the shutdown: the socketcan code path of what
``tests/test_master_factory.py`` checks on python-can ``virtual``. One test: the guest is slow.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

if not os.path.exists("/sys/class/net/vcan0"):
    pytest.skip("no vcan0 on this kernel (run through tests/vcan/run.sh)", allow_module_level=True)

from drivers.bus import open_bus
from drivers.codec import Cia402State, decode_statusword
from drivers.master import FrameRecord, Master, master_can_ids
from hil.config import load_config
from tests.test_master_factory import FACTORY_WRITES_NODE1
from tests.test_master_peer import SHUTDOWN_WIRE

REPO = Path(__file__).resolve().parents[2]
CHANNEL = "vcan0"
RATE = 1000.0  # written to 0x1006 / 0x60C2 (as in the host test); lockstep: the plant waits for each SYNC
DEADLINE = 2.0
CYCLES = 200
READY_TIMEOUT = 900.0  # s: the emulator starts slowly in the guest (70 s seen idle; far more on a busy host)


def test_factory_default_bring_up_on_vcan(tmp_path: Path) -> None:
    text = (REPO / "configs" / "paper.yaml").read_text(encoding="utf-8")
    text = text.replace("interface: udp_multicast", "interface: socketcan").replace(
        "channel: 239.74.163.2", f"channel: {CHANNEL}").replace("drive_profile: project", "drive_profile: cia402_default")
    assert "cia402_default" in text and "socketcan" in text
    config = tmp_path / "factory.yaml"
    config.write_text(text, encoding="utf-8")
    c = load_config(config)
    cfg = dataclasses.replace(c, drives=dataclasses.replace(c.drives, heartbeat_timeout=10.0, sdo_timeout=5.0,
                                                            state_timeout=10.0, boot_timeout=30.0))
    log = tmp_path / "sim-plant.log"
    bus = open_bus(cfg.bus, can_ids=master_can_ids(cfg.drives))
    records: list[FrameRecord] = []
    emu: subprocess.Popen[bytes] | None = None
    try:
        with log.open("wb") as out:
            emu = subprocess.Popen([sys.executable, "-m", "sim_plant.cli", "--config", str(config),
                                    "--lockstep"], stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                                   env=dict(os.environ, PYTHONUNBUFFERED="1"))
        deadline = time.monotonic() + READY_TIMEOUT
        while b"ready" not in log.read_bytes():
            assert emu.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        with Master(bus, cfg.drives, cfg.encoder.resolution, RATE, DEADLINE, lockstep=True,
                    frame_sink=records.append) as master:
            master.bring_up()
            for k in range(CYCLES):
                s = master.sync_collect()
                master.command(0.2 if k < CYCLES // 2 else -0.2, 0.0)
        time.sleep(0.5)
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(60.0) == 0, log.read_text()
    finally:
        if emu is not None and emu.poll() is None:
            emu.kill()
            emu.wait()
        bus.shutdown()
    tx = [(r.arbitration_id, r.data) for r in records if not r.is_rx]
    assert [d.hex(" ") for i, d in tx if i == 0x601 and d[0] & 0xE0 == 0x20] == FACTORY_WRITES_NODE1
    assert tx[-len(SHUTDOWN_WIRE):] == SHUTDOWN_WIRE
    assert (s.cycle, s.missing_count, s.late_count, s.wrong_dlc_count) == (CYCLES, 0, 0, 0)
    assert decode_statusword(s.motor.statusword) is Cia402State.OPERATION_ENABLED
    assert all(sw is not None and decode_statusword(sw) is Cia402State.SWITCH_ON_DISABLED
               for sw in master.shutdown_statuswords)
