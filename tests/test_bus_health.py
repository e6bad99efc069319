"""The real bus's troubles at the master, in exact bytes: SocketCAN error frames (linux/can/error.h) decoded and
built, a bus-off raised in the window it arrives in, a full transmit queue retried within the cycle's slack and
counted, the statusword's warning and internal-limit bits noted, a drive's boot-up message mid-run, and the
emulator's 0x2F00 read only from the emulator's own identity."""

from __future__ import annotations

import errno
import time

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.codec import Frame
from drivers.errframe import (
    BUS_OFF_FRAME,
    ERROR_FRAMES,
    ControllerStatus,
    ErrorClass,
    Severity,
    make_error_frame,
    parse_error_frame,
)
from drivers.errors import BusError, BusOffError, DriveFault, DriveResetError, TxQueueFullError
from drivers.faultbus import FullQueueBus
from drivers.identity import DriveIdentity, emulator_clock
from drivers.monitor import NoteLevel, Port, queue_full
from drivers.od import PRODUCT_CODE, VENDOR_ID, EmulatorClock
from tests.test_master_peer import CAN_ERR_FLAG, bringup_script, rpdos, session, sync, tpdo

# ---- the codec --------------------------------------------------------------------------------------------------


def _pair(f: Frame) -> tuple[int, bytes]:
    return f.arbitration_id, f.data


def test_error_frames_have_the_kernels_bytes() -> None:
    # CAN_ERR_BUSOFF | CAN_ERR_CNT; data[6], data[7] the error counters
    assert BUS_OFF_FRAME.arbitration_id == 0x240 and BUS_OFF_FRAME.data == bytes.fromhex("00 00 00 00 00 00 FF 00")
    # CAN_ERR_CRTL | CAN_ERR_CNT, data[1] = CAN_ERR_CRTL_TX_WARNING (0x08) / _TX_PASSIVE (0x20)
    assert _pair(ERROR_FRAMES["warning"]) == (0x204, bytes.fromhex("00 08 00 00 00 00 60 00"))
    assert _pair(ERROR_FRAMES["passive"]) == (0x204, bytes.fromhex("00 20 00 00 00 00 80 00"))
    assert _pair(ERROR_FRAMES["bus_error"]) == (0x288, bytes.fromhex("00 00 00 00 00 00 08 00"))


def test_a_kernel_bus_off_without_counters() -> None:
    ef = parse_error_frame(0x040, bytes(8))
    assert ef.severity is Severity.BUS_OFF and ef.tx_errors is None and ef.rx_errors is None
    assert ef.describe() == "bus-off (classes BUS_OFF)"
    prot = parse_error_frame(0x088, bytes.fromhex("00 00 04 0A 00 00 00 00"))  # stuff error at the SRTR bit
    assert prot.severity is Severity.BUS_ERROR
    assert prot.describe() == "bus error (classes PROTOCOL|BUS_ERROR), protocol type 0x04 location 0x0A"
    short = parse_error_frame(0x004, b"\x00\x10")  # an interface that sends two bytes: rx passive
    assert short.severity is Severity.PASSIVE and short.controller is ControllerStatus.RX_PASSIVE


@given(classes=st.integers(0, 0x3FF), controller=st.integers(0, 0x7F), tx=st.integers(0, 255),
       rx=st.integers(0, 255))
def test_make_then_parse_is_the_identity(classes: int, controller: int, tx: int, rx: int) -> None:
    frame = make_error_frame(ErrorClass(classes), ControllerStatus(controller), tx, rx)
    ef = parse_error_frame(frame.arbitration_id, frame.data)
    want = ErrorClass(classes) | ErrorClass.COUNTERS | (ErrorClass.CONTROLLER if controller else ErrorClass(0))
    assert ef.classes == want and ef.controller == ControllerStatus(controller)
    assert (ef.tx_errors, ef.rx_errors) == (tx, rx)
    assert ef.severity is (Severity.BUS_OFF if classes & 0x40 else Severity.PASSIVE if controller & 0x30
                           else Severity.WARNING if controller & 0x0C else Severity.BUS_ERROR)


# ---- the port -----------------------------------------------------------------------------------------------------


class _Refusing(can.BusABC):
    """Refuses the first ``n`` sends with ``exc``; records the ones that went out."""

    def __init__(self, n: int, exc: Exception) -> None:
        self.n, self.exc, self.sent = n, exc, []
        super().__init__(channel="refusing")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.n > 0:
            self.n -= 1
            raise self.exc
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, True


ENOBUFS = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)


def test_what_counts_as_a_full_queue() -> None:
    assert queue_full(ENOBUFS) and queue_full(can.CanOperationError("Transmit buffer full"))  # python-can's timeout
    assert queue_full(OSError(errno.ENOBUFS, "No buffer space available"))
    assert not queue_full(can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN))
    assert not queue_full(OSError(errno.EBADF, "Bad file descriptor"))


def test_a_full_queue_is_retried_within_the_slack_and_counted() -> None:
    bus = _Refusing(3, ENOBUFS)
    port = Port(bus, time.monotonic_ns, None)
    port.tx_until_ns = time.monotonic_ns() + 50_000_000
    port.send(0x201, b"\x0f\x00\x00\x00")
    assert [bytes(m.data) for m in bus.sent] == [b"\x0f\x00\x00\x00"]
    assert (port.health.tx_retries, port.health.tx_missed) == (3, 0)


def test_a_frame_the_queue_keeps_past_its_deadline_is_missed() -> None:
    port = Port(_Refusing(10**9, ENOBUFS), time.monotonic_ns, None)
    port.tx_until_ns = time.monotonic_ns() + 2_000_000
    t0 = time.monotonic()
    with pytest.raises(TxQueueFullError, match=r"transmit queue full \(ENOBUFS\): 0x202 \[0f 00 00 00\] not sent"):
        port.send(0x202, b"\x0f\x00\x00\x00")
    assert time.monotonic() - t0 < 0.5  # gives up at the deadline (2 ms; generous for a loaded machine)
    assert port.health.tx_missed == 1 and port.health.tx_retries >= 1
    assert isinstance(TxQueueFullError("x"), OSError)


def test_any_other_send_error_is_a_bus_error_at_once() -> None:
    port = Port(_Refusing(1, can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)),
                time.monotonic_ns, None)
    with pytest.raises(BusError, match="Network is down") as info:
        port.send(0x080, b"")
    assert not isinstance(info.value, TxQueueFullError) and port.health.tx_retries == 0


def test_the_full_queue_fault_opens_after_its_syncs_and_lasts_its_wall_time() -> None:
    inner = can.Bus(interface="virtual", channel="fullq-test")
    bus = FullQueueBus(inner, [(0.002, 0.02)], 1000.0)  # after the 2nd SYNC at 1 kHz, for 20 ms
    try:
        for _ in range(2):
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        t0 = time.monotonic()
        with pytest.raises(can.CanOperationError) as info:
            bus.send(can.Message(arbitration_id=0x201, data=b"\x0f\x00", is_extended_id=False))
        assert info.value.error_code == errno.ENOBUFS and queue_full(info.value)
        while True:
            try:
                bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
                break
            except can.CanOperationError:
                time.sleep(0.001)
        assert 0.02 <= time.monotonic() - t0 < 0.5 and bus.refused >= 2 and bus.syncs == 3
    finally:
        bus.shutdown()
        bus.shutdown()
        inner.shutdown()


# ---- the cycle --------------------------------------------------------------------------------------------------


def _ok(n: int) -> tuple[int, str]:
    return tpdo(n, "27 02", "00 00 00 00")


def test_an_error_frame_is_noted_and_the_cycle_goes_on() -> None:
    warning = (CAN_ERR_FLAG | 0x204, "00 08 00 00 00 00 60 00")
    steps = [*bringup_script(), sync(warning, _ok(1), _ok(2)), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        m.notes.clear()
        s = m.sync_collect()
        m.command(0.0, 0.0)
        notes = list(m.notes)
    assert peer.errors == [] and not s.motor.missing and not s.load.missing and s.unknown_count == 0
    assert [(lv, text) for _t, lv, text in notes] == [
        (NoteLevel.WARNING, "CAN error frame: error warning (classes CONTROLLER|COUNTERS, controller TX_WARNING), "
                            "tx errors 96, rx errors 0")]
    assert m.port.health.as_dict() == {"error_frames": 1, "error_warning": 1, "error_passive": 0, "bus_off": 0,
                                       "tx_retries": 0, "tx_missed": 0}


def test_a_bus_off_is_raised_in_the_window_it_arrives_in() -> None:
    # BUS_ERROR (0x080) is also SYNC's COB-ID: an error frame is never routed as a frame
    steps = [*bringup_script(), sync((CAN_ERR_FLAG | 0x080, "00 00 00 00 00 00 00 00"), _ok(1), _ok(2)), *rpdos(),
             sync((CAN_ERR_FLAG | 0x040, "00 00 00 00 00 00 00 00"), _ok(1), _ok(2))]
    with pytest.raises(BusOffError, match=r"the CAN controller went bus-off \(bus-off \(classes BUS_OFF\)\)"), \
            session(steps) as (m, _peer):
        m.bring_up()
        s = m.sync_collect()
        assert not s.motor.missing and s.unknown_count == 0 and m.port.health.error_frames == 1
        m.command(0.0, 0.0)
        m.sync_collect()


def test_statusword_warning_and_internal_limit_are_noted_when_they_change() -> None:
    steps = [*bringup_script(), sync(tpdo(1, "A7 0A", "00 00 00 00"), _ok(2)), *rpdos(),
             sync(tpdo(1, "A7 0A", "00 00 00 00"), _ok(2)), *rpdos(), sync(_ok(1), _ok(2)), *rpdos()]
    with session(steps) as (m, peer):
        m.bring_up()
        m.notes.clear()
        for _ in range(3):
            m.sync_collect()
            m.command(0.0, 0.0)
        notes = [(lv, text) for _t, lv, text in m.notes]
    assert peer.errors == []
    assert notes == [
        (NoteLevel.WARNING, "node 1: statusword 0x0AA7 in cycle 1: warning (bit 7) set, internal limit active "
                            "(bit 11) set"),
        (NoteLevel.INFO, "node 1: statusword 0x0227 in cycle 3: warning (bit 7) cleared, internal limit active "
                         "(bit 11) cleared")]


@pytest.mark.parametrize(("sw", "state"), [("07 02", "QUICK_STOP_ACTIVE"), ("0F 02", "FAULT_REACTION_ACTIVE"),
                                           ("08 02", "FAULT")])
def test_the_state_a_statusword_shows_is_named(sw: str, state: str) -> None:
    steps = [*bringup_script(), sync(tpdo(1, sw, "00 00 00 00"), _ok(2))]
    with pytest.raises(DriveFault, match=rf"node 1: statusword 0x02{sw[:2]} \({state}\) in cycle 1"), \
            session(steps) as (m, _peer):
        m.bring_up()
        m.sync_collect()


def test_a_boot_up_message_mid_run_is_a_drive_reset() -> None:
    steps = [*bringup_script(), sync((0x702, "00"), _ok(1), _ok(2))]
    with pytest.raises(DriveResetError, match=r"^node 2 rebooted: boot-up message 0x702 \[00\] during the run"), \
            session(steps) as (m, _peer):
        m.bring_up()
        m.sync_collect()


# ---- who is at the far end ----------------------------------------------------------------------------------------


class _NoSdo:
    node = 1

    def read_optional(self, index: int, subindex: int, dtype: object) -> int | None:
        raise AssertionError(f"an SDO upload of 0x{index:04X} to a drive that is not the emulator")


def test_only_the_emulators_identity_is_asked_for_its_clock() -> None:
    other = DriveIdentity(1, 0x00020192, 0x0000009A, 0x00030924, 1, 7, "someone's servo", None, None)
    assert emulator_clock(_NoSdo(), other) is EmulatorClock.UNKNOWN  # type: ignore[arg-type]

    class _Ours(_NoSdo):
        def read_optional(self, index: int, subindex: int, dtype: object) -> int | None:
            assert (index, subindex) == (0x2F00, 0)
            return 1

    ours = DriveIdentity(1, 0x00020192, VENDOR_ID, PRODUCT_CODE, 0x10000, 0, "sim_plant CiA 402 drive", None, None)
    assert emulator_clock(_Ours(), ours) is EmulatorClock.LOCKSTEP  # type: ignore[arg-type]
