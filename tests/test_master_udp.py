"""The master across processes: ``sim-plant`` as a child process on ``udp_multicast`` (hop_limit=0, own port).

Also: opening the rig's SocketCAN bus on this machine (no kernel CAN) fails with one line naming it.
"""

from __future__ import annotations

import dataclasses
import os
import selectors
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from drivers.bus import UDP_RECEIVE_BUFFER, open_bus
from drivers.codec import Cia402State, decode_statusword
from drivers.errors import BusError, DriveFault
from drivers.master import FrameRecord, Master, master_can_ids
from drivers.settings import BusConfig, BusInterface
from hil.config import Config, load_config
from tests.test_master_peer import SHUTDOWN_WIRE

ROOT = Path(__file__).resolve().parents[1]
MASTER_RATE = 1000.0
DEADLINE = 1.0  # lockstep: long, it only has to absorb scheduling stalls of a loaded machine


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def cfg() -> Config:
    c = load_config(ROOT / "configs" / "paper.yaml")
    return dataclasses.replace(c, drives=dataclasses.replace(c.drives, heartbeat_timeout=1.0))


@contextmanager
def sim_plant(port: int, faults: tuple[str, ...] = ()) -> Iterator[subprocess.Popen[str]]:
    """Start ``sim-plant --lockstep`` on ``port``; wait for its 'ready'; SIGTERM it at the end."""
    cmd = [sys.executable, "-m", "sim_plant.cli", "--config", str(ROOT / "configs" / "paper.yaml"),
           "--can-interface", "udp_multicast", "--can-port", str(port), "--lockstep"]
    for f in faults:
        cmd += ["--fault", f]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        if not sel.select(timeout=30.0):
            raise AssertionError("sim-plant did not print 'ready' within 30 s")
        line = proc.stdout.readline().strip()
        assert line == "ready", f"sim-plant said {line!r}, stderr: {proc.stderr.read() if proc.stderr else ''}"
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def test_socketcan_without_kernel_can_is_one_line_bus_error() -> None:
    rig = load_config(ROOT / "configs" / "rig.yaml")
    with pytest.raises(BusError) as info:
        open_bus(rig.bus, can_ids=master_can_ids(rig.drives))
    text = str(info.value)
    assert "\n" not in text
    assert "'socketcan'" in text and "'can0'" in text


def test_udp_multicast_child_process_10000_lockstep_cycles(cfg: Config) -> None:
    port = free_udp_port()
    records: list[FrameRecord] = []
    bus = open_bus(cfg.bus, port, master_can_ids(cfg.drives))
    try:
        with sim_plant(port) as proc:
            with Master(bus, cfg.drives, cfg.encoder.resolution, MASTER_RATE, DEADLINE, lockstep=True,
                        frame_sink=records.append) as m:
                m.bring_up()
                torque, sent = [], []
                for k in range(10_000):
                    s = m.sync_collect()
                    torque.append(s.motor.torque_permille)
                    sent.append(m.command(0.2 if (k // 500) % 2 == 0 else -0.2, 0.0)[0])
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10.0) == 0
    finally:
        bus.shutdown()
    assert (s.cycle, s.missing_count, s.late_count, s.duplicate_count, s.unknown_count) == (10_000, 0, 0, 0, 0)
    assert decode_statusword(s.motor.statusword) is Cia402State.OPERATION_ENABLED
    assert torque[2:] == sent[:-2] and sent[0] == 100 and sent[500] == -100  # one period of actuation delay
    tx = [(r.arbitration_id, r.data) for r in records if not r.is_rx]
    assert tx[-len(SHUTDOWN_WIRE):] == SHUTDOWN_WIRE
    assert all(sw is not None and decode_statusword(sw) is Cia402State.SWITCH_ON_DISABLED
               for sw in m.shutdown_statuswords)
    assert not any(r.is_rx and 0x081 <= r.arbitration_id <= 0x0FF for r in records)  # no EMCY


def test_udp_multicast_child_process_emcy_fault(cfg: Config) -> None:
    port = free_udp_port()
    bus = open_bus(cfg.bus, port, master_can_ids(cfg.drives))
    try:
        with sim_plant(port, ("emcy:node=2,at=0.1,code=0x4210",)), \
                Master(bus, cfg.drives, cfg.encoder.resolution, MASTER_RATE, DEADLINE, lockstep=True) as m:
            m.bring_up()
            done = 0
            with pytest.raises(DriveFault) as info:
                for _ in range(1000):
                    m.sync_collect()
                    m.command(0.0, 0.0)
                    done += 1
    finally:
        bus.shutdown()
    assert (info.value.node, info.value.error_code, info.value.error_register) == (2, 0x4210, 0x09)
    assert done == 99  # the EMCY comes with the answer to SYNC 100 (plant time 0.100 s)


def test_udp_multicast_keeps_frames_queued_while_the_reader_stalls() -> None:
    """A process the host stalls for ~0.3 s at 1 kHz (2,000 datagrams queued, each ~1 KiB of socket buffer) loses
    none of them: open_bus sizes the receive buffer (drivers.bus.UDP_RECEIVE_BUFFER). The kernel's default 208 KiB
    keeps only a few hundred. Without CAP_NET_ADMIN the kernel grants at most net.core.rmem_max: then only the size
    asked for is checked."""
    import can

    bus_cfg = BusConfig(BusInterface.UDP_MULTICAST, "239.74.163.2", 1e6, free_udp_port())
    sender, stalled = open_bus(bus_cfg), open_bus(bus_cfg)
    try:
        with socket.socket(fileno=socket.dup(stalled.fileno())) as sock:
            granted = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)  # Linux doubles what it is asked for
        rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
        assert granted >= 2 * min(UDP_RECEIVE_BUFFER, rmem_max)
        if granted >= 2 * UDP_RECEIVE_BUFFER:
            n = 2000
            for i in range(n):
                sender.send(can.Message(arbitration_id=0x80 + (i % 2), data=i.to_bytes(2, "little"),
                                        is_extended_id=False))
            got = []
            while (msg := stalled.recv(0.5)) is not None:
                got.append(int.from_bytes(bytes(msg.data), "little"))
            assert got == list(range(n))  # all of them, in order
    finally:
        sender.shutdown()
        stalled.shutdown()


def test_udp_multicast_named_by_a_plain_string_stays_on_this_machine() -> None:
    """``interface="udp_multicast"`` as a plain string (a bench, a caller building its own BusConfig) is opened as the
    enum member is: on the given port, with hop_limit 0 (bench/emulator.py's child used to land on python-can's
    default port with the default hop limit, its frames free to leave the machine)."""
    port = free_udp_port()
    bus = open_bus(dataclasses.replace(BusConfig(BusInterface.UDP_MULTICAST, "239.74.163.2", 1e6, 0),
                                       interface="udp_multicast"), port=port)  # type: ignore[arg-type]
    try:
        with socket.socket(fileno=socket.dup(bus.fileno())) as sock:
            assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
            assert sock.getsockname()[1] == port
    finally:
        bus.shutdown()
    with pytest.raises(BusError, match=r"^unknown CAN interface 'can0' "):
        open_bus(dataclasses.replace(BusConfig(BusInterface.VIRTUAL, "x", 1e6, 0), interface="can0"))  # type: ignore[arg-type]
