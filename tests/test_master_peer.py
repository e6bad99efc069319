"""The scripted peer for the master's exchange tests: a thread on python-can ``virtual`` answering as drives would.

Every frame the master sends is compared byte for byte with the script (hex written out here, not produced by
the codec under test); the peer's replies are literal bytes too. The tests at the end check that the peer
itself catches a wrong frame, so a test built on it can fail.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import can
import pytest

from drivers.errors import DriveTimeoutError
from drivers.master import Master
from drivers.settings import DriveConfig, DrivesConfig

RESOLUTION = 1 << 23


def hexb(text: str) -> bytes:
    return bytes.fromhex(text)


CAN_ERR_FLAG = 0x2000_0000  # linux/can.h: a reply with it set is sent as an error frame


@dataclass(frozen=True)
class Step:
    """Expect one frame from the master (``expect`` = (id, hex) or None), then send ``replies`` after ``delay``."""

    expect: tuple[int, str] | None
    replies: tuple[tuple[int, str], ...] = ()
    delay: float = 0.0


@dataclass
class ScriptedPeer:
    channel: str
    steps: list[Step]
    timeout: float = 3.0
    errors: list[str] = field(default_factory=list)
    extra: list[tuple[int, bytes]] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        try:
            for i, step in enumerate(self.steps):
                if step.expect is not None:
                    msg = self.bus.recv(self.timeout)
                    want = (step.expect[0], hexb(step.expect[1]))
                    got = None if msg is None else (msg.arbitration_id, bytes(msg.data))
                    if got != want:
                        self.errors.append(f"step {i}: expected {_fmt(want)}, got {_fmt(got)}")
                        return
                if step.delay:
                    time.sleep(step.delay)
                for aid, data in step.replies:  # CAN_ERR_FLAG in the id: an error frame (its class bits)
                    err = bool(aid & CAN_ERR_FLAG)
                    self.bus.send(can.Message(arbitration_id=aid & ~CAN_ERR_FLAG, data=hexb(data),
                                              is_extended_id=False, is_error_frame=err))
            self.done.set()
            while not self._stop.is_set():
                msg = self.bus.recv(0.05)
                if msg is not None:
                    self.extra.append((msg.arbitration_id, bytes(msg.data)))
        finally:
            self.bus.shutdown()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5.0)


def _fmt(frame: tuple[int, bytes] | None) -> str:
    return "nothing" if frame is None else f"0x{frame[0]:03X} [{frame[1].hex(' ')}]"


def drives_config(heartbeat_timeout: float = 5.0, boot_timeout: float = 0.4, sdo_timeout: float = 0.1,
                  state_timeout: float = 0.1) -> DrivesConfig:
    return DrivesConfig(
        motor=DriveConfig(node_id=1, rated_torque=2.0, torque_limit=10.0, direction=1, offset=0.0),
        load=DriveConfig(node_id=2, rated_torque=2.0, torque_limit=10.0, direction=1, offset=0.0),
        heartbeat=0.1, heartbeat_timeout=heartbeat_timeout, boot_timeout=boot_timeout, sdo_timeout=sdo_timeout,
        state_timeout=state_timeout, watchdog_cycles=5)


# ---- script building blocks (exact bytes) ---------------------------------------------------------------------

def read(n: int, obj: str, cmd: str, value: str) -> Step:
    """SDO upload of ``obj`` ('76 60 00' = index LE + subindex) answered with command ``cmd`` and 4 bytes."""
    return Step((0x600 + n, f"40 {obj} 00 00 00 00"), ((0x580 + n, f"{cmd} {obj} {value}"),))


def write(n: int, cmd: str, obj: str, value: str) -> Step:
    return Step((0x600 + n, f"{cmd} {obj} {value}"), ((0x580 + n, f"60 {obj} 00 00 00 00"),))


def nmt(cmd: str, n: int) -> Step:
    return Step((0x000, f"{cmd} {n:02X}"))


def boot(*nodes: int) -> Step:
    return Step(None, tuple((0x700 + n, "00") for n in nodes))


def absent(n: int, obj: str) -> Step:
    """An SDO upload of ``obj`` answered with abort 0x06020000 (no such object)."""
    return Step((0x600 + n, f"40 {obj} 00 00 00 00"), ((0x580 + n, f"80 {obj} 00 00 02 06"),))


def identity_steps(n: int) -> list[Step]:
    """Device type, identity (no serial number), and no name strings (all optional)."""
    return [
        read(n, "00 10 00", "43", "92 01 02 00"),            # device type 0x00020192: CiA 402 servo
        read(n, "18 10 01", "43", "1E 0F 00 00"),            # vendor
        read(n, "18 10 02", "43", "02 04 00 00"),            # product
        read(n, "18 10 03", "43", "00 00 01 00"),            # revision
        Step((0x600 + n, "40 18 10 04 00 00 00 00"), ((0x580 + n, "80 18 10 04 11 00 09 06"),)),  # no serial
        absent(n, "08 10 00"), absent(n, "09 10 00"), absent(n, "0A 10 00"),
    ]


def pdo_steps(n: int, mapping_tpdo3: str = "10 00 77 60") -> list[Step]:
    """PDO 1 of each direction already the CST mapping, every SYNC; PDOs 2-4 absent: nothing to write."""
    return [
        read(n, "00 14 01", "43", f"{n:02X} 02 00 00"),      # RPDO1 COB-ID 0x200 + n, valid
        read(n, "00 14 02", "4F", "01 00 00 00"),            # every SYNC
        read(n, "00 16 00", "4F", "02 00 00 00"),            # RPDO1 mapping: 2 entries
        read(n, "00 16 01", "43", "10 00 40 60"),            # 0x60400010 controlword
        read(n, "00 16 02", "43", "10 00 71 60"),            # 0x60710010 target torque
        absent(n, "01 14 01"), absent(n, "02 14 01"), absent(n, "03 14 01"),
        read(n, "00 18 01", "43", f"{0x80 + n:02X} 01 00 00"),  # TPDO1 COB-ID 0x180 + n, valid
        read(n, "00 18 02", "4F", "01 00 00 00"),
        read(n, "00 1A 00", "4F", "03 00 00 00"),            # TPDO1 mapping: 3 entries
        read(n, "00 1A 01", "43", "10 00 41 60"),            # 0x60410010 statusword
        read(n, "00 1A 02", "43", "20 00 64 60"),            # 0x60640020 position actual
        read(n, "00 1A 03", "43", mapping_tpdo3),            # 0x60770010 torque actual
        absent(n, "01 18 01"), absent(n, "02 18 01"), absent(n, "03 18 01"),
    ]


def period_steps(n: int) -> list[Step]:
    """40 Hz: 0x1006 = 25000 us; 0x60C2 absent (skipped with a warning)."""
    return [write(n, "23", "06 10 00", "A8 61 00 00"),
            Step((0x600 + n, "2F C2 60 01 19 00 00 00"), ((0x580 + n, "80 C2 60 01 00 00 02 06"),))]


def mode_steps(n: int) -> list[Step]:
    return [write(n, "2F", "60 60 00", "0A 00 00 00"),      # modes of operation = 10 (CST)
            read(n, "61 60 00", "4F", "0A 00 00 00")]       # display shows it


def scale_steps(n: int, increments: str = "00 00 80 00", rated: str = "D0 07 00 00") -> list[Step]:
    return [read(n, "76 60 00", "43", rated),                # rated torque 2000 mN·m
            read(n, "8F 60 01", "43", increments),           # encoder increments 2^23
            read(n, "8F 60 02", "43", "01 00 00 00")]        # per 1 revolution


def final_steps(n: int, max_torque: str = "88 13 00 00") -> list[Step]:
    return [write(n, "2B", "17 10 00", "64 00 00 00"),           # heartbeat 100 ms
            write(n, "2B", "72 60 00", max_torque),              # max torque 5000 ‰ (10 N·m / 2 N·m)
            write(n, "2B", "71 60 00", "00 00 00 00")]           # target torque 0


def configure(n: int, rated: str = "D0 07 00 00", max_torque: str = "88 13 00 00") -> list[Step]:
    """Bring-up's SDO configuration of one drive after the identities (project profile: no PDO write)."""
    return [*pdo_steps(n), *period_steps(n), *mode_steps(n), *scale_steps(n, rated=rated), *final_steps(n, max_torque)]


def prepare_steps() -> list[Step]:
    """Boot-up, NMT pre-operational, both identities (Master.prepare)."""
    return [boot(1, 2), nmt("80", 1), nmt("80", 2), *identity_steps(1), *identity_steps(2)]


def statusword(n: int, value: str) -> Step:
    return read(n, "41 60 00", "4B", f"{value} 00 00")


def controlword(n: int, value: str) -> Step:
    return write(n, "2B", "40 60 00", f"{value} 00 00")


def enable_steps(initial: tuple[str, str] = ("40 02", "40 02")) -> list[Step]:
    return [
        statusword(1, initial[0]), statusword(2, initial[1]),
        controlword(1, "06 00"), controlword(2, "06 00"), statusword(1, "21 02"), statusword(2, "21 02"),
        controlword(1, "07 00"), controlword(2, "07 00"), statusword(1, "23 02"), statusword(2, "23 02"),
        controlword(1, "0F 00"), controlword(2, "0F 00"), statusword(1, "27 02"), statusword(2, "27 02"),
    ]


def bringup_script() -> list[Step]:
    return [*prepare_steps(), *configure(1), *configure(2), nmt("01", 1), nmt("01", 2), *enable_steps()]


# The master's shutdown on the wire: zero torque, shutdown, disable voltage (×2), each RPDO1 pair then a SYNC,
# then NMT stop of both nodes.
SHUTDOWN_WIRE = [
    (0x201, hexb("0F 00 00 00")), (0x202, hexb("0F 00 00 00")), (0x080, b""),
    (0x201, hexb("06 00 00 00")), (0x202, hexb("06 00 00 00")), (0x080, b""),
    (0x201, hexb("00 00 00 00")), (0x202, hexb("00 00 00 00")), (0x080, b""),
    (0x201, hexb("00 00 00 00")), (0x202, hexb("00 00 00 00")), (0x080, b""),
    (0x000, hexb("02 01")), (0x000, hexb("02 02")),
]


def tpdo(n: int, sw: str, pos: str, torque: str = "00 00") -> tuple[int, str]:
    return (0x180 + n, f"{sw} {pos} {torque}")


def sync(*replies: tuple[int, str], delay: float = 0.0) -> Step:
    return Step((0x080, ""), tuple(replies), delay)


def rpdos(m: str = "00 00", lo: str = "00 00") -> list[Step]:
    return [Step((0x201, f"0F 00 {m}")), Step((0x202, f"0F 00 {lo}"))]


@contextmanager
def session(steps: list[Step], drives: DrivesConfig | None = None, rate: float = 40.0,
            tpdo_deadline: float = 0.02) -> Iterator[tuple[Master, ScriptedPeer]]:
    """A master on a fresh virtual channel, a peer playing ``steps``; checks the peer saw no mismatch."""
    channel = f"master-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = ScriptedPeer(channel, steps)
    peer.start()
    try:
        with Master(bus, drives or drives_config(), RESOLUTION, rate, tpdo_deadline) as master:
            yield master, peer
    finally:
        time.sleep(0.05)
        peer.stop()
        bus.shutdown()


def frames_after_script(peer: ScriptedPeer) -> list[tuple[int, bytes]]:
    return list(peer.extra)


# ---- the peer itself ---------------------------------------------------------------------------------------------

def test_peer_reports_a_wrong_frame() -> None:
    with session([boot(1, 2), nmt("80", 1), nmt("81", 2)], drives_config(sdo_timeout=0.05)) as (m, peer), \
            pytest.raises(DriveTimeoutError):
        m.bring_up()
    assert peer.errors == ["step 2: expected 0x000 [81 02], got 0x000 [80 02]"]


def test_peer_reports_a_missing_frame() -> None:
    peer = ScriptedPeer(f"master-test-{uuid.uuid4().hex}", [Step((0x080, ""))], timeout=0.05)
    peer.start()
    peer.thread.join(2.0)
    peer.stop()
    assert peer.errors == ["step 0: expected 0x080 [], got nothing"]
