"""python-can ``socketcan`` on a real Linux ``vcan0``: frames between buses, kernel filters, a raw AF_CAN socket."""

from __future__ import annotations

import os
import socket
import struct
import time
from collections.abc import Iterator

import pytest

if not os.path.exists("/sys/class/net/vcan0"):
    pytest.skip("no vcan0 on this kernel (run through tests/vcan/run.sh)", allow_module_level=True)

import can
from can.interfaces.socketcan import SocketcanBus

CHANNEL = "vcan0"
#: struct can_frame: 32-bit can_id, 8-bit len, 3 bytes pad/reserved, 8 data bytes.
CAN_FRAME = struct.Struct("=IB3x8s")


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two independent socketcan buses on vcan0 (own frames are not looped back to the sender by default)."""
    a = can.Bus(interface="socketcan", channel=CHANNEL)
    b = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def test_frames_cross_between_two_buses(pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = pair
    _drain(b)
    sent = [can.Message(arbitration_id=0x180 + i, data=bytes([i, 0xA5, i ^ 0xFF]), is_extended_id=False) for i in range(50)]
    for msg in sent:
        a.send(msg)
    got = [b.recv(timeout=2.0) for _ in sent]
    assert all(m is not None for m in got)
    assert [(m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id) for m in got if m] == [
        (m.arbitration_id, bytes(m.data), m.dlc, False) for m in sent
    ]
    assert all(m.channel == CHANNEL for m in got if m)
    # Timestamps come from the kernel and increase.
    stamps = [m.timestamp for m in got if m]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60.0
    assert _drain(a) == []  # the sender does not receive its own frames


def test_kernel_filter_drops_other_ids() -> None:
    tx = can.Bus(interface="socketcan", channel=CHANNEL)
    rx = SocketcanBus(channel=CHANNEL, can_filters=[{"can_id": 0x181, "can_mask": 0x7FF, "extended": False}])
    try:
        # The filter sits in the kernel socket (id, mask with the EFF bit so 29-bit 0x181 does not match).
        installed = struct.unpack("=2I", rx.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 8))
        assert installed == (0x181, 0x7FF | socket.CAN_EFF_FLAG)
        for can_id, ext in ((0x182, False), (0x181, False), (0x281, False), (0x181, True), (0x081, False), (0x181, False)):
            tx.send(can.Message(arbitration_id=can_id, data=[can_id & 0xFF, ext], is_extended_id=ext))
        got = []
        while (msg := rx.recv(timeout=0.5)) is not None:
            got.append(msg)
        assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [(0x181, False, b"\x81\x00")] * 2
        # Bypassing python-can's software check: the socket itself holds nothing more.
        rx.socket.setblocking(False)
        with pytest.raises(BlockingIOError):
            rx.socket.recv(CAN_FRAME.size)
    finally:
        tx.shutdown()
        rx.shutdown()


def test_raw_socket_frame_is_read_by_python_can() -> None:
    rx = can.Bus(interface="socketcan", channel=CHANNEL)
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        raw.bind((CHANNEL,))
        raw.send(CAN_FRAME.pack(0x701, 1, b"\x05".ljust(8, b"\x00")))  # NMT heartbeat, node 1, operational
        raw.send(CAN_FRAME.pack(0x7FF, 0, bytes(8)))  # highest ID, zero-length frame
        raw.send(CAN_FRAME.pack(0x1234567 | socket.CAN_EFF_FLAG, 8, bytes(range(8))))  # extended frame
        got = [rx.recv(timeout=2.0) for _ in range(3)]
        assert all(m is not None for m in got)
        assert [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)) for m in got if m] == [
            (0x701, False, 1, b"\x05"),
            (0x7FF, False, 0, b""),
            (0x1234567, True, 8, bytes(range(8))),
        ]
        # And the other way: python-can's frame arrives on the raw socket with the same bytes.
        raw.settimeout(2.0)
        rx.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))  # SYNC
        can_id, dlc, data = CAN_FRAME.unpack(raw.recv(CAN_FRAME.size))
        assert (can_id, dlc, data) == (0x080, 0, bytes(8))
    finally:
        raw.close()
        rx.shutdown()


def test_error_frames_reach_the_master_through_python_cans_socketcan() -> None:
    """A raw socket writes error frames (CAN_ERR_FLAG in the id, the class bits and linux/can/error.h's data) on
    vcan0; the master's bus, opened as ``hil run`` opens it (kernel filters for its own ids), gets them past those
    filters (python-can sets CAN_RAW_ERR_FILTER) and its Port takes them: a warning counted and noted, a bus-off
    raised."""
    from drivers.bus import open_bus
    from drivers.errors import BusOffError
    from drivers.monitor import Port
    from drivers.settings import BusConfig, BusInterface

    bus = open_bus(BusConfig(BusInterface.SOCKETCAN, CHANNEL, 1_000_000.0, 0), None, (0x181, 0x182, 0x701, 0x702))
    raw = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    try:
        raw.bind((CHANNEL,))
        port = Port(bus, time.monotonic_ns, None)
        err = 0x20000000  # CAN_ERR_FLAG
        raw.send(CAN_FRAME.pack(err | 0x204, 8, bytes([0, 0x08, 0, 0, 0, 0, 96, 0])))  # CRTL|CNT: tx warning
        raw.send(CAN_FRAME.pack(0x181, 8, bytes(8)))
        got = port.recv(2.0)
        assert got is not None and got[0].arbitration_id == 0x181 and not got[0].is_error_frame
        assert port.health.error_frames == 1 and port.health.warnings == 1
        assert port.health.last_counters == (96, 0)
        raw.send(CAN_FRAME.pack(err | 0x040, 8, bytes(8)))  # CAN_ERR_BUSOFF
        with pytest.raises(BusOffError, match="bus-off"):
            port.recv(2.0)
    finally:
        raw.close()
        bus.shutdown()
