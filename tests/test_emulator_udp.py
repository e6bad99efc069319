"""``sim-plant`` as a child process over udp_multicast (hop_limit=0, a port of its own), and its bad-input exits."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from drivers import codec
from drivers.bus import open_bus
from drivers.codec import Frame, NmtCommand
from drivers.settings import BusConfig, BusInterface
from sim_plant.cli import main
from tests.drive_master import PAPER, ROOT
from tests.scoring_ref import read_truth

GROUP = "239.74.163.2"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_ready(proc: subprocess.Popen[bytes], timeout: float) -> None:
    assert proc.stdout is not None
    fd, buf, end = proc.stdout.fileno(), b"", time.monotonic() + timeout
    while b"ready" not in buf:
        r, _, _ = select.select([fd], [], [], max(0.0, end - time.monotonic()))
        assert r, "sim-plant printed no 'ready' line"
        chunk = os.read(fd, 1024)
        assert chunk, "sim-plant exited before 'ready'"
        buf += chunk


class Master:
    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    def send(self, frame: Frame) -> None:
        self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))

    def expect(self, ids: set[int], timeout: float = 2.0) -> dict[int, bytes]:
        got: dict[int, bytes] = {}
        end = time.monotonic() + timeout
        while set(got) != ids:
            m = self.bus.recv(max(0.0, end - time.monotonic()))
            assert m is not None, f"timeout waiting for {sorted(hex(i) for i in ids - set(got))}"
            if m.arbitration_id in ids:
                got[m.arbitration_id] = bytes(m.data)
        return got


def test_sim_plant_child_process_over_udp_multicast(tmp_path: Path) -> None:
    port = free_port()
    truth = tmp_path / "truth.mcap"
    bus = open_bus(BusConfig(BusInterface.UDP_MULTICAST, GROUP, 1e6, 0), port=port)
    cmd = [sys.executable, "-m", "sim_plant.cli", "--config", str(PAPER), "--can-interface", "udp_multicast",
           "--can-channel", GROUP, "--can-port", str(port), "--lockstep", "--truth-log", str(truth)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_ready(proc, 20.0)
        m = Master(bus)
        assert m.expect({0x701, 0x702}) == {0x701: b"\x00", 0x702: b"\x00"}
        for n in (1, 2):
            m.send(codec.make_sdo_download(n, 0x6060, 0, b"\x0a"))
            assert m.expect({0x580 + n})[0x580 + n] == bytes.fromhex("6060600000000000")
        m.send(codec.make_nmt(NmtCommand.START, 0))
        syncs = 0
        positions = []
        for k in range(200):
            cw = (0x06, 0x07)[k] if k < 2 else 0x0F
            m.send(codec.make_sync())
            syncs += 1
            got = m.expect({0x181, 0x182})
            positions.append(codec.parse_tpdo1(got[0x181]).position)
            m.send(codec.make_rpdo1(1, cw, 100))
            m.send(codec.make_rpdo1(2, cw, 0))
        assert codec.parse_tpdo1(got[0x181]).statusword == 0x0237
        assert codec.parse_tpdo1(got[0x181]).torque == 100
        assert positions[-1] > positions[-2] > 0  # the motor turns
    finally:
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=10)
        bus.shutdown()
    assert proc.returncode == 0, err.decode()
    records = read_truth(truth)
    # SIGTERM with the drives still enabled: the emulator runs its RPDO watchdog out without SYNC (6 periods)
    assert len(records) == syncs + 6
    assert records[syncs - 1]["t"] == pytest.approx(syncs * 1e-3, abs=1e-12)
    assert records[syncs - 1]["tau_m"] == 0.2 and records[0]["tau_m"] == 0.0
    assert records[-1]["tau_m"] == 0.0 and records[-1]["tau_l"] == 0.0


@pytest.mark.parametrize(("args", "message"), [
    (["--config", "/nonexistent.yaml"], "cannot read"),
    (["--config", str(PAPER), "--fault", "bogus:node=1", "--can-interface", "virtual"], "unknown kind 'bogus'"),
    (["--config", str(PAPER)], "udp_multicast needs a port"),
    (["--config", str(PAPER), "--can-interface", "virtual", "--rate", "-5"], "--rate"),
    (["--config", str(PAPER), "--can-interface", "virtual", "--truth-log", "/nonexistent/x.mcap"], "does not exist"),
    (["--config", str(PAPER), "--lockstep", "--wall-clock"], "not allowed with"),
    (["--config", str(PAPER), "--port", "70000"], "--port: must be in [0, 65535], got 70000"),
    (["--config", str(PAPER), "-i", "virtual", "-b", "0"], "-b/--bitrate: must be > 0 bit/s"),
    (["--config", str(PAPER), "-i", "pcan"], "invalid choice: 'pcan'"),
    (["--config", str(PAPER), "-i", "virtual", "--cpu", "4096"], "--cpu: CPU 4096 is not available to this process"),
])
def test_bad_input_exits_2_with_one_line(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(args)
    except SystemExit as exc:  # argparse usage errors
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert out == ""


def test_bad_input_as_a_process() -> None:
    proc = subprocess.run([sys.executable, "-m", "sim_plant.cli", "--config", "/nonexistent.yaml"], cwd=ROOT,
                          capture_output=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.decode().strip() == "sim-plant: /nonexistent.yaml: cannot read: No such file or directory"


def test_sigint_closes_the_truth_log(tmp_path: Path) -> None:
    truth = tmp_path / "t.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "sim_plant.cli", "--config", str(PAPER), "--can-interface",
                             "virtual", "--can-channel", "sigint-test", "--truth-log", str(truth)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_ready(proc, 20.0)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err.decode()
    assert read_truth(truth) == []  # a valid, finished MCAP file (no SYNC came)
