"""SocketCAN error frames (``linux/can/error.h``): decoded into what they mean for the run, and built for the
emulator, side by side.

A CAN controller reports bus trouble as *error frames*: python-can delivers them as ``Message.is_error_frame``
(SocketCAN asks for all of them with ``CAN_RAW_ERR_FILTER``), the error class as bits of the identifier and the
details in the eight data bytes:

===========  ==========================================================================================
``data[1]``  controller status (``CAN_ERR_CRTL``): rx/tx warning (error counter ≥ 96), rx/tx passive (≥ 128),
             back to error active, rx/tx overflow
``data[2]``  protocol violation type (``CAN_ERR_PROT``: bit, form, stuff error …)
``data[3]``  protocol violation location
``data[6]``  transmit error counter (with ``CAN_ERR_CNT``)
``data[7]``  receive error counter (with ``CAN_ERR_CNT``)
===========  ==========================================================================================

A bus-off (``CAN_ERR_BUSOFF``: the transmit error counter passed 255) takes the controller off the bus: nothing the
master sends arrives until it restarts (SocketCAN's ``restart-ms``, which then reports ``CAN_ERR_RESTARTED``).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

from drivers.codec import Frame


class ErrorClass(enum.IntFlag):
    """The error classes of the identifier (``CAN_ERR_*``)."""

    TX_TIMEOUT = 0x001
    LOST_ARBITRATION = 0x002
    CONTROLLER = 0x004
    PROTOCOL = 0x008
    TRANSCEIVER = 0x010
    NO_ACK = 0x020
    BUS_OFF = 0x040
    BUS_ERROR = 0x080
    RESTARTED = 0x100
    COUNTERS = 0x200  # data[6], data[7] hold the error counters


class ControllerStatus(enum.IntFlag):
    """``data[1]`` with ``CAN_ERR_CRTL`` (``CAN_ERR_CRTL_*``)."""

    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40  # back to error active


class Severity(enum.IntEnum):
    """What an error frame means for a run, in increasing order."""

    BUS_ERROR = 0  # one corrupted frame, retransmitted by the controller
    WARNING = 1  # an error counter reached 96
    PASSIVE = 2  # an error counter reached 128: the node may no longer signal errors actively
    BUS_OFF = 3  # off the bus


class ErrorFrame(NamedTuple):
    """One decoded error frame; ``tx_errors``/``rx_errors`` are None where the interface does not report them."""

    classes: ErrorClass
    controller: ControllerStatus
    protocol_type: int
    protocol_location: int
    tx_errors: int | None
    rx_errors: int | None

    @property
    def severity(self) -> Severity:
        if self.classes & ErrorClass.BUS_OFF:
            return Severity.BUS_OFF
        if self.controller & (ControllerStatus.RX_PASSIVE | ControllerStatus.TX_PASSIVE):
            return Severity.PASSIVE
        if self.controller & (ControllerStatus.RX_WARNING | ControllerStatus.TX_WARNING):
            return Severity.WARNING
        return Severity.BUS_ERROR

    def describe(self) -> str:
        """'bus-off (classes BUS_OFF), tx errors 256, rx errors 0' — one line for ``/hil/events``."""
        what = {Severity.BUS_OFF: "bus-off", Severity.PASSIVE: "error-passive", Severity.WARNING: "error warning",
                Severity.BUS_ERROR: "bus error"}[self.severity]
        parts = [f"{what} (classes {_names(self.classes)}"
                 + (f", controller {_names(self.controller)}" if self.controller else "") + ")"]
        if self.classes & ErrorClass.PROTOCOL:
            parts.append(f"protocol type 0x{self.protocol_type:02X} location 0x{self.protocol_location:02X}")
        if self.tx_errors is not None:
            parts.append(f"tx errors {self.tx_errors}, rx errors {self.rx_errors}")
        return ", ".join(parts)


def _names(flags: enum.IntFlag) -> str:
    return "|".join(f.name or hex(f.value) for f in type(flags) if f in flags) or "none"


def parse_error_frame(arbitration_id: int, data: bytes | bytearray) -> ErrorFrame:
    """Decode an error frame's identifier (its class bits, ``CAN_ERR_FLAG`` already stripped) and data.

    Short data (an interface that sends fewer than eight bytes) reads as zeros beyond its end.
    """
    d = bytes(data[:8]).ljust(8, b"\x00")
    classes = ErrorClass(arbitration_id & 0x3FF)
    counters = bool(classes & ErrorClass.COUNTERS)
    controller = ControllerStatus(d[1] & 0x7F) if classes & ErrorClass.CONTROLLER else ControllerStatus(0)
    return ErrorFrame(classes, controller, d[2], d[3], d[6] if counters else None, d[7] if counters else None)


NO_STATUS = ControllerStatus(0)


def make_error_frame(classes: ErrorClass, controller: ControllerStatus = NO_STATUS, tx_errors: int = 0,
                     rx_errors: int = 0) -> Frame:
    """The frame a SocketCAN controller reports (identifier = class bits; the error counters always given)."""
    classes |= ErrorClass.COUNTERS
    if controller:
        classes |= ErrorClass.CONTROLLER
    data = bytes([0, int(controller), 0, 0, 0, 0, min(255, tx_errors), min(255, rx_errors)])
    return Frame(int(classes), data)


# What the emulator's ``error_frames`` fault sends for each class name (with typical error counters).
ERROR_FRAMES: dict[str, Frame] = {
    "bus_error": make_error_frame(ErrorClass.PROTOCOL | ErrorClass.BUS_ERROR, tx_errors=8),
    "warning": make_error_frame(ErrorClass.CONTROLLER, ControllerStatus.TX_WARNING, tx_errors=96),
    "passive": make_error_frame(ErrorClass.CONTROLLER, ControllerStatus.TX_PASSIVE, tx_errors=128),
}
BUS_OFF_FRAME = make_error_frame(ErrorClass.BUS_OFF, tx_errors=255)
