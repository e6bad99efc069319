"""The issue's "done when": two factory-default drives emulated by ``sim-plant`` in another process on
``udp_multicast`` (hop_limit=0, a port of its own); ``hil doctor`` reports them and changes nothing; then
``hil run --config <that config> --yes`` brings them up, runs, and shuts down cleanly. Without ``--yes`` and
without a terminal the run refuses; a terminal answer other than 'yes' starts nothing.
"""

from __future__ import annotations

import os
import pty
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.log.read import ReadMode, RunLogReader
from hil.log.schemas import EventKind
from hil.run.emulate import free_udp_port
from tests import processes
from tests.test_master_factory import FACTORY_WRITES_NODE1
from tests.test_master_peer import SHUTDOWN_WIRE

ROOT = Path(__file__).resolve().parents[1]
DURATION = 1.0


def factory_config(tmp: Path, port: int) -> Path:
    text = (ROOT / "configs" / "paper.yaml").read_text(encoding="utf-8")
    text = text.replace("  port: 0 ", f"  port: {port} ").replace("drive_profile: project", "drive_profile: cia402_default")
    assert f"port: {port}" in text and "cia402_default" in text
    path = tmp / "factory.yaml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """``sim-plant`` on the config's own port (it takes the port from the configuration)."""
    tmp = tmp_path_factory.mktemp("factory")
    cfg = factory_config(tmp, free_udp_port())
    with processes.sim_plant(cfg, cwd=tmp, clean_exit=True):
        yield cfg, tmp


def hil(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return processes.hil(*args, cwd=cwd)


def test_doctor_then_run_with_yes(rig: tuple[Path, Path]) -> None:
    cfg, tmp = rig
    doc = hil("doctor", "--config", str(cfg), cwd=tmp)
    assert doc.returncode == 0, doc.stdout + doc.stderr
    assert "would map TPDO1 = statusword + position_actual + torque_actual on 0x181" in doc.stdout
    assert "bring-up would succeed" in doc.stdout

    log = tmp / "run.mcap"
    run = hil("run", "--config", str(cfg), "--yes", "--duration", str(DURATION), "--log", str(log), cwd=tmp)
    assert run.returncode == 0, run.stderr
    assert "about to move a real rig: bus udp_multicast 239.74.163.2 port" in run.stderr
    assert '  motor: node 1: "sim_plant CiA 402 drive (factory defaults)" vendor 0x00000F1E' in run.stderr
    assert "confirmed by --yes" in run.stderr
    assert "cycles 1000  missed 0" in run.stdout
    assert 'drive motor node 1: "sim_plant CiA 402 drive (factory defaults)"' in run.stdout

    r = RunLogReader(log, ReadMode.INDEXED)
    meta = r.metadata()
    assert meta["drive_load"]["name"] == "sim_plant CiA 402 drive (factory defaults)"
    assert meta["drive_motor"]["vendor_id"] == "0x00000F1E" and meta["drive_motor"]["role"] == "motor"
    events = list(r.events())
    assert any(e.kind is EventKind.INFO and e.message.startswith("identity node 2:") for e in events)
    assert any(e.kind is EventKind.INFO and e.message == "node 1 PDO: disable TPDO2 (was position_actual on 0x281, "
               "every SYNC)" for e in events)
    assert [e.message for e in events if e.kind is EventKind.WARNING] == [
        f"node {n}: position encoder resolution 0x608F absent: using the configured 8388608 counts/rev "
        f"(encoder.resolution)" for n in (1, 2)]
    assert events[-2].kind is EventKind.STOP
    frames = list(r.frames())
    tx = [(f.id, f.data) for f in frames if not f.rx]
    assert [d.hex(" ") for i, d in tx if i == 0x601 and d[0] & 0xE0 == 0x20] == FACTORY_WRITES_NODE1
    assert tx[-len(SHUTDOWN_WIRE):] == SHUTDOWN_WIRE


def test_no_terminal_without_yes_refuses_in_one_line(rig: tuple[Path, Path]) -> None:
    cfg, tmp = rig
    proc = hil("run", "--config", str(cfg), "--duration", "1", "--no-log", cwd=tmp)
    assert proc.returncode == 2
    assert proc.stderr == ("hil run: refusing to move a real rig without confirmation: no terminal (give --yes)\n")


def test_terminal_answer_no_starts_nothing(rig: tuple[Path, Path]) -> None:
    cfg, tmp = rig
    master_fd, slave_fd = pty.openpty()
    try:
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", "--config", str(cfg), "--duration", "1",
                                 "--log", str(tmp / "declined.mcap")], cwd=tmp, stdin=slave_fd,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        os.write(master_fd, b"no\n")
        out, err = proc.communicate(timeout=120)
    finally:
        os.close(master_fd)
        os.close(slave_fd)
    assert proc.returncode == 2, err
    assert "about to move a real rig" in err and err.endswith("hil run: not confirmed: nothing was started\n")
    assert "type 'yes' to start" in out
    assert not (tmp / "declined.mcap").exists()


def test_emulator_bus_without_emulate_asks_if_emulate_was_meant(tmp_path: Path) -> None:
    proc = hil("run", "--config", str(ROOT / "configs" / "paper.yaml"), "--yes", cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "did you mean --emulate?" in proc.stderr
