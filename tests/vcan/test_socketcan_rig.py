"""Master and emulator in two processes over a real ``vcan0`` (python-can ``socketcan``), in lockstep.

One session (module fixture) does everything once, because the guest is slow to start Python: ``sim-plant`` in
a subprocess, the master here with the kernel receive filters of :func:`drivers.master.master_can_ids`, a third
socketcan bus recording the wire, and a raw ``AF_CAN`` socket injecting frames the master must ignore (other
nodes and objects: dropped by the kernel filter) or flag (TPDO1 with a wrong DLC: counted, not used). The tests
below check the recorded session from different sides.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

if not os.path.exists("/sys/class/net/vcan0"):
    pytest.skip("no vcan0 on this kernel (run through tests/vcan/run.sh)", allow_module_level=True)

import can
from can.interfaces.socketcan import SocketcanBus

from drivers.bus import open_bus
from drivers.codec import Cia402State, decode_statusword
from drivers.cycle import CycleSample
from drivers.master import FrameRecord, Master, master_can_ids
from hil.config import Config, load_config

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "configs" / "paper.yaml"
CHANNEL = "vcan0"
CYCLES = 2000
# Lockstep: the plant steps 1 ms per SYNC whatever the wall clock does, so the master may wait long for TPDOs.
# The nominal rate only bounds the deadline and paces the shutdown; the guest (TCG, one vCPU) is slow.
MASTER_RATE = 2.0
DEADLINE = 0.45
READY_TIMEOUT = 180.0  # s: the emulator's imports take tens of seconds in the guest
CAN_FRAME = struct.Struct("=IB3x8s")  # struct can_frame
# Injected by the raw socket after cycle INJECT_AT (between a command and the next SYNC).
INJECT_AT = 1000
# Not for the master: TPDO1, EMCY, SDO answer and heartbeat of a node 5 that is not on the bus, TPDO2/TPDO3 of
# node 1 (not mapped), an LSS answer. Passed by no kernel filter of the master's socket.
FOREIGN = (
    (0x185, bytes(8)),
    (0x085, bytes(8)),
    (0x585, bytes(8)),
    (0x705, b"\x05"),
    (0x281, bytes(8)),
    (0x381, bytes(8)),
    (0x7E5, b"\x04"),
)
WRONG_DLC = ((0x181, bytes(6)), (0x182, bytes(3)))
SO_RCVBUFFORCE = 33  # <asm-generic/socket.h>; not exported by Python's socket module
# Shutdown by RPDO1 (controlword, target torque 0) then SYNC each: enable operation with zero torque, shutdown
# (0x0006), disable voltage (0x0000) twice (the last SYNC reads the final statusword); then NMT stop to each node.
SHUTDOWN_WIRE = [
    (0x201, bytes.fromhex("0F000000")), (0x202, bytes.fromhex("0F000000")), (0x080, b""),
    (0x201, bytes.fromhex("06000000")), (0x202, bytes.fromhex("06000000")), (0x080, b""),
    (0x201, bytes.fromhex("00000000")), (0x202, bytes.fromhex("00000000")), (0x080, b""),
    (0x201, bytes.fromhex("00000000")), (0x202, bytes.fromhex("00000000")), (0x080, b""),
    (0x000, bytes.fromhex("0201")), (0x000, bytes.fromhex("0202")),
]  # fmt: skip
MASTER_TX_IDS = {0x000, 0x080, 0x201, 0x202, 0x601, 0x602}


@dataclasses.dataclass(frozen=True)
class Session:
    samples: tuple[CycleSample, ...]
    sent_permille: tuple[int, ...]
    master_rx: tuple[FrameRecord, ...]
    master_tx: tuple[FrameRecord, ...]
    wire: tuple[can.Message, ...]
    installed_filters: tuple[tuple[int, int], ...]
    shutdown_statuswords: tuple[int | None, int | None]
    emulator_rc: int
    emulator_log: str
    seconds: dict[str, float]  # wall time of each phase


def _config() -> Config:
    c = load_config(CONFIG)
    drives = dataclasses.replace(c.drives, heartbeat_timeout=10.0, sdo_timeout=5.0, state_timeout=10.0, boot_timeout=30.0)
    return dataclasses.replace(c, bus=dataclasses.replace(c.bus, interface="socketcan", channel=CHANNEL), drives=drives)


def _start_emulator(log_path: Path) -> subprocess.Popen[bytes]:
    exe = Path(sys.executable).with_name("sim-plant")
    cmd = [str(exe), "--config", str(CONFIG), "--can-interface", "socketcan", "--can-channel", CHANNEL, "--lockstep"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with log_path.open("wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    deadline = time.monotonic() + READY_TIMEOUT
    while b"ready" not in log_path.read_bytes():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise AssertionError(f"sim-plant did not print 'ready' (exit {proc.returncode}): {log_path.read_text()}")
        time.sleep(0.05)
    return proc


class Recorder(threading.Thread):
    """A third socketcan bus on vcan0, no filters: every frame on the wire, with its kernel timestamp."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.bus = SocketcanBus(channel=CHANNEL)
        # Room for a few seconds of traffic should this thread be starved (root may exceed rmem_max).
        try:
            self.bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 1 << 23)
        except PermissionError:
            self.bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.frames: list[can.Message] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.frames.append(msg)

    def finish(self) -> list[can.Message]:
        self.stop.set()
        self.join(10.0)
        while (msg := self.bus.recv(timeout=0.2)) is not None:
            self.frames.append(msg)
        self.bus.shutdown()
        return self.frames


def _raw_send(raw: socket.socket, frames: tuple[tuple[int, bytes], ...]) -> None:
    for can_id, data in frames:
        raw.send(CAN_FRAME.pack(can_id, len(data), data.ljust(8, b"\x00")))


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory, pytestconfig: pytest.Config) -> Iterator[Session]:
    t0 = time.monotonic()
    seconds: dict[str, float] = {}

    def lap(name: str) -> None:
        seconds[name] = time.monotonic() - t0 - sum(seconds.values())

    cfg = _config()
    log_path = tmp_path_factory.mktemp("rig") / "sim-plant.log"
    # The master's bus first, so that it hears the drives' boot-up messages.
    bus = open_bus(cfg.bus, can_ids=master_can_ids(cfg.drives))
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    raw.bind((CHANNEL,))
    recorder = Recorder()
    recorder.start()
    records: list[FrameRecord] = []
    samples: list[CycleSample] = []
    sent: list[int] = []
    emu: subprocess.Popen[bytes] | None = None
    try:
        emu = _start_emulator(log_path)
        lap("emulator start")
        sock = bus.socket  # type: ignore[attr-defined]
        n = len(master_can_ids(cfg.drives))
        flat = struct.unpack(f"={2 * n}I", sock.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8 * n))
        installed = tuple(zip(flat[::2], flat[1::2], strict=True))
        with Master(bus, cfg.drives, cfg.encoder.resolution, MASTER_RATE, DEADLINE, frame_sink=records.append) as master:
            master.bring_up()
            lap("bring-up")
            for k in range(CYCLES):
                samples.append(master.sync_collect())
                tau = 0.2 if (k // 250) % 2 == 0 else -0.2  # square wave: the motor moves back and forth
                sent.append(master.command(tau, -0.5 * tau)[0])
                if k + 1 == INJECT_AT:
                    _raw_send(raw, FOREIGN + WRONG_DLC)
            lap(f"{CYCLES} cycles")
        time.sleep(0.5)  # the emulator acts on the last shutdown frames
        emu.send_signal(signal.SIGTERM)
        emulator_rc = emu.wait(60.0)
        lap("shutdown + emulator exit")
    finally:
        if emu is not None and emu.poll() is None:
            emu.kill()
            emu.wait()
        wire = recorder.finish()
        raw.close()
        bus.shutdown()
    reporter = pytestconfig.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        rate = CYCLES / seconds[f"{CYCLES} cycles"]
        reporter.write_line("")
        reporter.write_line(
            f"vcan rig on {CHANNEL}, kernel {os.uname().release}: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())
            + f" ({rate:.0f} cycles/s)"
        )
    yield Session(
        tuple(samples),
        tuple(sent),
        tuple(r for r in records if r.is_rx),
        tuple(r for r in records if not r.is_rx),
        tuple(wire),
        installed,
        master.shutdown_statuswords,
        emulator_rc,
        log_path.read_text(),
        seconds,
    )


def test_kernel_filters_are_the_masters_ids(session: Session) -> None:
    # Exact 11-bit IDs (mask 0x7FF plus the EFF bit, so 29-bit frames never match): TPDO1, EMCY, SDO, heartbeat.
    assert session.installed_filters == tuple(
        (i, 0x7FF | socket.CAN_EFF_FLAG) for i in (0x181, 0x081, 0x581, 0x701, 0x182, 0x082, 0x582, 0x702)
    )


def test_lockstep_cycles_without_a_missing_frame(session: Session) -> None:
    s = session.samples
    assert len(s) == CYCLES
    last = s[-1]
    assert (last.cycle, last.missing_count, last.late_count, last.duplicate_count) == (CYCLES, 0, 0, 0)
    assert all(decode_statusword(x.motor.statusword) is Cia402State.OPERATION_ENABLED for x in s)
    assert all(decode_statusword(x.load.statusword) is Cia402State.OPERATION_ENABLED for x in s)
    # One period of actuation delay: the torque reported at SYNC k+1 is the command sent after SYNC k−1.
    assert [x.motor.torque_permille for x in s[2:]] == list(session.sent_permille[:-2])
    assert session.sent_permille[0] == 100 and session.sent_permille[250] == -100
    # The square wave moved the motor: position goes up during the first half-period, down in the second.
    assert s[249].motor.position > s[10].motor.position and s[499].motor.position < s[249].motor.position
    assert session.emulator_rc == 0, session.emulator_log


def test_wire_has_both_tpdos_after_every_sync(session: Session) -> None:
    # Kernel time order (the stamp is set once per frame, when it is sent): a third socket may see frames of
    # different senders out of causal order when the senders run on different CPUs (seen with -smp 2).
    ordered = sorted(session.wire, key=lambda m: m.timestamp)
    wire = [(m.arbitration_id, bytes(m.data)) for m in ordered if not m.is_extended_id]
    syncs = [i for i, (aid, _) in enumerate(wire) if aid == 0x080]
    assert len(syncs) == CYCLES + 4  # the run, then the four shutdown steps
    # Every cycle on the wire: one TPDO1 of each drive with 8 bytes between this SYNC and the next.
    for a, b in itertools.pairwise(syncs[: CYCLES + 1]):
        tpdos = sorted(aid for aid, data in wire[a:b] if aid in (0x181, 0x182) and len(data) == 8)
        assert tpdos == [0x181, 0x182], (a, wire[a:b])
    # The master saw exactly what the wire carried for its TPDOs, in the same order.
    master_tpdo = [(r.arbitration_id, r.data) for r in session.master_rx if r.arbitration_id in (0x181, 0x182)]
    wire_tpdo = [(aid, data) for aid, data in wire if aid in (0x181, 0x182)]
    assert master_tpdo == wire_tpdo


def test_shutdown_sequence_on_the_wire(session: Session) -> None:
    tx = [(m.arbitration_id, bytes(m.data)) for m in session.wire if m.arbitration_id in MASTER_TX_IDS]
    assert tx[-len(SHUTDOWN_WIRE) :] == SHUTDOWN_WIRE
    assert [(r.arbitration_id, r.data) for r in session.master_tx][-len(SHUTDOWN_WIRE) :] == SHUTDOWN_WIRE
    assert all(sw is not None and decode_statusword(sw) is Cia402State.SWITCH_ON_DISABLED for sw in session.shutdown_statuswords)


def test_foreign_frames_are_not_delivered_and_wrong_dlc_is_flagged(session: Session) -> None:
    on_wire = [(m.arbitration_id, bytes(m.data)) for m in session.wire]
    for frame in FOREIGN + WRONG_DLC:
        assert on_wire.count(frame) == 1, frame  # the raw socket's frames were on the bus
    foreign_ids = {aid for aid, _ in FOREIGN}
    assert not any(r.arbitration_id in foreign_ids for r in session.master_rx)  # dropped by the kernel filter
    rx_wrong = [(r.arbitration_id, r.data) for r in session.master_rx if r.dlc != 8 and r.arbitration_id in (0x181, 0x182)]
    assert rx_wrong == list(WRONG_DLC)
    s = session.samples
    assert s[INJECT_AT - 1].wrong_dlc_count == 0 and s[INJECT_AT].wrong_dlc_count == 2
    assert s[-1].wrong_dlc_count == 2 and s[-1].unknown_count == 0
    assert not s[INJECT_AT].motor.missing and not s[INJECT_AT].load.missing
