"""The SDO client over python-can ``virtual``: segmented transfers and their errors in exact bytes (a scripted
server), and a round trip of any length through the emulator's SDO server."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.errors import DriveError, DriveTimeoutError, SdoAbortError
from drivers.monitor import Port
from drivers.od import U16, Access, DataType, ObjectEntry
from drivers.sdo_client import SdoClient
from sim_plant.sdo import SdoServer
from tests.test_master_peer import ScriptedPeer, Step


@contextmanager
def client(steps: list[Step], timeout: float = 0.1) -> Iterator[tuple[SdoClient, ScriptedPeer]]:
    channel = f"sdo-test-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = ScriptedPeer(channel, steps)
    peer.start()
    try:
        yield SdoClient(Port(bus, time.monotonic_ns, None), 1, timeout, lambda _m, _t: None), peer
    finally:
        time.sleep(0.05)
        peer.stop()
        bus.shutdown()


def ask(req: str, *answers: str) -> Step:
    return Step((0x601, req), tuple((0x581, a) for a in answers))


NAME_UPLOAD = [  # 0x1008 = "CiA 402 drive" (13 bytes) in two segments
    ask("40 08 10 00 00 00 00 00", "41 08 10 00 0D 00 00 00"),
    ask("60 00 00 00 00 00 00 00", "00 43 69 41 20 34 30 32"),  # 'CiA 402', toggle 0
    ask("70 00 00 00 00 00 00 00", "13 20 64 72 69 76 65 00"),  # ' drive', toggle 1, 1 unused, last
]


def test_segmented_upload_exact_bytes() -> None:
    with client(NAME_UPLOAD) as (sdo, peer):
        assert sdo.read_text(0x1008, 0) == "CiA 402 drive"
    assert peer.errors == [] and peer.done.is_set() and peer.extra == []


def test_segmented_upload_without_size_and_expedited_without_size() -> None:
    steps = [ask("40 09 10 00 00 00 00 00", "40 09 10 00 00 00 00 00"),  # segmented, size not indicated
             ask("60 00 00 00 00 00 00 00", "07 48 57 20 31 00 00 00"),  # "HW 1", 3 unused, last
             ask("40 41 60 00 00 00 00 00", "42 41 60 00 40 02 00 00"),  # statusword, e = 1, s = 0
             ask("40 0A 10 00 00 00 00 00", "42 0A 10 00 76 32 00 00")]  # a short string, s = 0
    with client(steps) as (sdo, peer):
        assert sdo.read_text(0x1009, 0) == "HW 1"
        assert sdo.read(0x6041, 0, U16) == 0x0240
        assert sdo.read_text(0x100A, 0) == "v2"
    assert peer.errors == []


def test_segmented_download_exact_bytes() -> None:
    steps = [ask("21 00 20 00 09 00 00 00", "60 00 20 00 00 00 00 00"),
             ask("00 31 32 33 34 35 36 37", "20 00 00 00 00 00 00 00"),
             ask("1B 38 39 00 00 00 00 00", "30 00 00 00 00 00 00 00")]  # toggle, 5 unused, last
    with client(steps) as (sdo, peer):
        sdo.download(0x2000, 0, b"123456789")
    assert peer.errors == [] and peer.extra == []


def test_toggle_error_sends_abort_and_raises() -> None:
    steps = [ask("40 08 10 00 00 00 00 00", "41 08 10 00 0D 00 00 00"),
             ask("60 00 00 00 00 00 00 00", "00 43 69 41 20 34 30 32"),
             ask("70 00 00 00 00 00 00 00", "03 20 64 72 69 76 65 00")]  # toggle 0 again
    with client(steps) as (sdo, peer), pytest.raises(
            DriveError, match=r"node 1: SDO read 1008:00: segment 2 has toggle bit 0, expected 1 "
                              r"\(sent abort 0x05030000 \(TOGGLE\)\)"):
        sdo.read_text(0x1008, 0)
    assert peer.errors == []
    assert peer.extra == [(0x601, bytes.fromhex("8008100000000305"))]


def test_longer_than_indicated_is_aborted() -> None:
    steps = [ask("40 08 10 00 00 00 00 00", "41 08 10 00 05 00 00 00"),
             ask("60 00 00 00 00 00 00 00", "00 43 69 41 20 34 30 32")]
    with client(steps) as (sdo, peer), pytest.raises(DriveError, match=r"7 bytes received, indicated 5"):
        sdo.read_text(0x1008, 0)
    assert peer.extra == [(0x601, bytes.fromhex("8008100012000706"))]


def test_server_abort_mid_transfer_names_object_and_code() -> None:
    steps = [ask("40 08 10 00 00 00 00 00", "41 08 10 00 0D 00 00 00"),
             ask("60 00 00 00 00 00 00 00", "80 08 10 00 00 00 00 08")]
    with client(steps) as (sdo, _peer), pytest.raises(
            SdoAbortError, match=r"node 1: SDO read 1008:00 aborted with 0x08000000 \(GENERAL\)") as info:
        sdo.read_text(0x1008, 0)
    assert (info.value.index, info.value.code, info.value.absent) == (0x1008, 0x08000000, False)


def test_absent_objects_read_as_none() -> None:
    steps = [ask("40 8F 60 01 00 00 00 00", "80 8F 60 01 00 00 02 06"),
             ask("40 18 10 04 00 00 00 00", "80 18 10 04 11 00 09 06"),
             ask("40 08 10 00 00 00 00 00", "80 08 10 00 00 00 02 06")]
    with client(steps) as (sdo, peer):
        assert sdo.read_optional(0x608F, 1, DataType.UNSIGNED32) is None
        assert sdo.read_optional(0x1018, 4, DataType.UNSIGNED32) is None
        assert sdo.read_text(0x1008, 0) is None
    assert peer.errors == []


def test_timeout_mid_transfer_sends_abort() -> None:
    steps = [ask("40 08 10 00 00 00 00 00", "41 08 10 00 0D 00 00 00"), Step((0x601, "60 00 00 00 00 00 00 00"))]
    with client(steps, timeout=0.05) as (sdo, peer), pytest.raises(
            DriveTimeoutError, match=r"node 1: no SDO answer to read 1008:00 within 50 ms"):
        sdo.read_text(0x1008, 0)
    assert peer.extra == [(0x601, bytes.fromhex("8008100000000405"))]


def test_unexpected_answer_is_a_protocol_error() -> None:
    steps = [ask("40 41 60 00 00 00 00 00", "60 41 60 00 00 00 00 00")]  # a download response to an upload
    with client(steps) as (sdo, peer), pytest.raises(
            DriveError, match=r"SDO read 6041:00: answered with DOWNLOAD_RESPONSE \(sent abort 0x05040001"):
        sdo.read(0x6041, 0, U16)
    assert peer.extra == [(0x601, bytes.fromhex("8041600001000405"))]


# ---- the emulator's server, any length ---------------------------------------------------------------------

class _Served:
    """An :class:`SdoServer` with one writable octet string, answering on a virtual bus in a thread."""

    def __init__(self) -> None:
        channel = f"sdo-rt-{uuid.uuid4().hex}"
        entry = ObjectEntry(0x2000, 0, "Tag", DataType.OCTET_STRING, Access.RW, 0)
        self.server = SdoServer(5, {(0x2000, 0): entry}, {}, lambda _e, _v: None)
        self.server_bus = can.Bus(interface="virtual", channel=channel)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.client = SdoClient(Port(self.bus, time.monotonic_ns, None), 5, 1.0, lambda _m, _t: None)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self.stop.is_set():
            msg = self.server_bus.recv(0.02)
            if msg is not None and msg.arbitration_id == 0x605:
                answer = self.server.handle(bytes(msg.data))
                if answer is not None:
                    self.server_bus.send(can.Message(arbitration_id=answer.arbitration_id, data=answer.data,
                                                     is_extended_id=False))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.server_bus.shutdown()
        self.bus.shutdown()


@pytest.fixture(scope="module")
def served() -> Iterator[_Served]:
    s = _Served()
    yield s
    s.close()


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=1, max_size=255))
def test_round_trip_any_length(served: _Served, value: bytes) -> None:
    """Download then upload through the emulator's server: expedited up to 4 bytes, segmented beyond."""
    served.client.download(0x2000, 0, value)
    assert served.server.strings[(0x2000, 0)] == value
    assert served.client.upload(0x2000, 0, None) == value


def test_an_answer_in_the_queue_is_taken_even_after_a_stall() -> None:
    """The process stalled past the deadline (GC pause, a busy worker) while the answer was already queued: it is
    read, not reported as a timeout."""
    channel = f"sdo-stall-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    ticks = iter(range(0, 10**12, 10**9))  # every reading of the clock is a second later: always past 100 ms
    try:
        peer.send(can.Message(arbitration_id=0x581, data=bytes.fromhex("4b41600037020000"), is_extended_id=False))
        sdo = SdoClient(Port(bus, lambda: next(ticks), None), 1, 0.1, lambda _m, _t: None)
        assert sdo.read(0x6041, 0, U16) == 0x0237
        assert peer.recv(1.0).data == bytes.fromhex("4041600000000000")  # the request went out; no abort after it
        assert peer.recv(0.05) is None
    finally:
        bus.shutdown()
        peer.shutdown()
