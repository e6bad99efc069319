"""Pure CANopen (CiA 301) and CiA 402 frame codec, shared by the master (``drivers``) and the emulator.

Every ``make_*`` function builds a :class:`Frame` and sends nothing; every ``parse_*`` function takes the data
bytes of a received frame. Byte layouts follow CiA 301 (little-endian).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Frame:
    """A classic CAN data frame with an 11-bit identifier."""

    arbitration_id: int
    data: bytes


class FunctionCode(enum.IntEnum):
    """COB-ID bases (node ID is added except for NMT and SYNC)."""

    NMT = 0x000
    SYNC = 0x080
    EMCY = 0x080
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580  # server → client
    SDO_RX = 0x600  # client → server
    HEARTBEAT = 0x700


class NmtCommand(enum.IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """Heartbeat state byte."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class SdoAbort(enum.IntEnum):
    TOGGLE = 0x05030000  # toggle bit not alternated
    TIMEOUT = 0x05040000  # SDO protocol timed out
    BAD_COMMAND = 0x05040001
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    LENGTH_MISMATCH = 0x06070010
    NO_SUBINDEX = 0x06090011
    OUT_OF_RANGE = 0x06090030
    NOT_MAPPABLE = 0x06040041  # object cannot be mapped to the PDO
    PDO_TOO_LONG = 0x06040042  # number and length of the mapped objects exceed the PDO
    INCOMPATIBLE = 0x06040043  # general parameter incompatibility (e.g. a write out of the CiA 301 order)
    TOO_LONG = 0x06070012  # data type does not match, length too high
    TOO_SHORT = 0x06070013  # data type does not match, length too low
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022


class ControlWord(enum.IntEnum):
    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class Cia402State(enum.IntEnum):
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# (mask, value) of the statusword for each state (CiA 402).
STATUSWORD_PATTERN: dict[Cia402State, tuple[int, int]] = {
    Cia402State.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    Cia402State.SWITCH_ON_DISABLED: (0x4F, 0x40),
    Cia402State.READY_TO_SWITCH_ON: (0x6F, 0x21),
    Cia402State.SWITCHED_ON: (0x6F, 0x23),
    Cia402State.OPERATION_ENABLED: (0x6F, 0x27),
    Cia402State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    Cia402State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    Cia402State.FAULT: (0x4F, 0x08),
}


class OperationMode(enum.IntEnum):
    NONE = 0
    PROFILE_POSITION = 1
    PROFILE_VELOCITY = 3
    PROFILE_TORQUE = 4
    CYCLIC_SYNC_POSITION = 8
    CYCLIC_SYNC_VELOCITY = 9
    CYCLIC_SYNC_TORQUE = 10


class EmcyCode(enum.IntEnum):
    """CiA 301 / CiA 402 emergency error codes used here."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000
    CURRENT = 0x2300
    VOLTAGE = 0x3200
    TEMPERATURE = 0x4200
    DEVICE_HARDWARE = 0x5000
    PARAMETER = 0x6320  # CiA 402 parameter error (e.g. a cyclic mode without a cycle period)
    POSITION_SENSOR = 0x7305
    COMMUNICATION = 0x8100
    RPDO_TIMEOUT = 0x8250  # CiA 301: RPDO timeout
    HEARTBEAT = 0x8130  # life guard / heartbeat error
    PDO_LENGTH = 0x8210  # PDO not processed due to length error


class ErrorRegister(enum.IntFlag):
    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


def cob_id(function: FunctionCode, node: int = 0) -> int:
    return int(function) + node


def split_cob_id(arbitration_id: int) -> tuple[int, int]:
    """(function base, node ID) of an identifier; NMT and SYNC have node 0."""
    if arbitration_id in (FunctionCode.NMT, FunctionCode.SYNC):
        return arbitration_id, 0
    return arbitration_id & 0x780, arbitration_id & 0x07F


def decode_statusword(statusword: int) -> Cia402State:
    """CiA 402 state from a statusword (masks of REFERENCE.md §2). Unknown patterns read as *not ready*."""
    for state, (mask, value) in STATUSWORD_PATTERN.items():
        if statusword & mask == value:
            return state
    return Cia402State.NOT_READY_TO_SWITCH_ON


# ---- NMT, SYNC, heartbeat, EMCY ----------------------------------------------------------------------------

def make_nmt(command: NmtCommand, node: int) -> Frame:
    """NMT command ``[cmd, node]`` on COB-ID 0x000 (node 0 addresses all nodes)."""
    return Frame(0x000, bytes((int(command), node)))


def parse_nmt(data: bytes) -> tuple[NmtCommand, int]:
    if len(data) != 2:
        raise ValueError(f"NMT frame must have 2 bytes, got {len(data)}")
    return NmtCommand(data[0]), data[1]


def make_sync() -> Frame:
    """SYNC without counter: COB-ID 0x080, no data."""
    return Frame(0x080, b"")


def make_heartbeat(node: int, state: NmtState) -> Frame:
    return Frame(cob_id(FunctionCode.HEARTBEAT, node), bytes((int(state),)))


def parse_heartbeat(data: bytes) -> NmtState:
    if len(data) != 1:
        raise ValueError(f"heartbeat must have 1 byte, got {len(data)}")
    return NmtState(data[0] & 0x7F)


@dataclass(frozen=True, slots=True)
class Emcy:
    error_code: int
    error_register: int
    manufacturer: bytes = bytes(5)


def make_emcy(node: int, error_code: int, error_register: int, manufacturer: bytes = bytes(5)) -> Frame:
    """EMCY: error code u16 LE, error register u8, 5 manufacturer bytes."""
    if len(manufacturer) != 5:
        raise ValueError("EMCY manufacturer field is 5 bytes")
    return Frame(cob_id(FunctionCode.EMCY, node), struct.pack("<HB", error_code, error_register) + manufacturer)


def parse_emcy(data: bytes) -> Emcy:
    if len(data) != 8:
        raise ValueError(f"EMCY must have 8 bytes, got {len(data)}")
    code, reg = struct.unpack_from("<HB", data)
    return Emcy(code, reg, bytes(data[3:8]))


# ---- PDO (the CST mapping of REFERENCE.md §2) ----------------------------------------------------------------

RPDO1_FORMAT = struct.Struct("<Hh")  # controlword u16, target torque i16 [‰]
TPDO1_FORMAT = struct.Struct("<Hih")  # statusword u16, position actual i32 [counts], torque actual i16 [‰]


@dataclass(frozen=True, slots=True)
class Tpdo1:
    statusword: int
    position: int
    torque: int


@dataclass(frozen=True, slots=True)
class Rpdo1:
    controlword: int
    target_torque: int


def make_rpdo1(node: int, controlword: int, target_torque: int) -> Frame:
    return Frame(cob_id(FunctionCode.RPDO1, node), RPDO1_FORMAT.pack(controlword, target_torque))


def parse_rpdo1(data: bytes) -> Rpdo1:
    if len(data) != RPDO1_FORMAT.size:
        raise ValueError(f"RPDO1 must have {RPDO1_FORMAT.size} bytes, got {len(data)}")
    return Rpdo1(*RPDO1_FORMAT.unpack(data))


def make_tpdo1(node: int, statusword: int, position: int, torque: int) -> Frame:
    return Frame(cob_id(FunctionCode.TPDO1, node), TPDO1_FORMAT.pack(statusword, position, torque))


def parse_tpdo1(data: bytes) -> Tpdo1:
    if len(data) != TPDO1_FORMAT.size:
        raise ValueError(f"TPDO1 must have {TPDO1_FORMAT.size} bytes, got {len(data)}")
    return Tpdo1(*TPDO1_FORMAT.unpack(data))


# ---- SDO: expedited and segmented (CiA 301 §7.2.4.3) ---------------------------------------------------------

class SdoKind(enum.IntEnum):
    """What an SDO frame is; the side it travels to decides (``parse_sdo(server=…)``)."""

    DOWNLOAD_REQUEST = 1  # client: expedited download (1–4 bytes, size indicated or not)
    DOWNLOAD_RESPONSE = 2  # server: initiate download response (0x60)
    UPLOAD_REQUEST = 3  # client: initiate upload (0x40)
    UPLOAD_RESPONSE = 4  # server: expedited upload (size indicated or not)
    ABORT = 5  # either side (0x80)
    DOWNLOAD_INITIATE = 6  # client: segmented download initiate (0x21 with size, 0x20 without)
    DOWNLOAD_SEGMENT = 7  # client: one segment of up to 7 bytes
    DOWNLOAD_SEGMENT_RESPONSE = 8  # server: 0x20 / 0x30
    UPLOAD_INITIATE_RESPONSE = 9  # server: segmented upload follows (0x41 with size, 0x40 without)
    UPLOAD_SEGMENT_REQUEST = 10  # client: 0x60 / 0x70
    UPLOAD_SEGMENT_RESPONSE = 11  # server: one segment of up to 7 bytes


_SIZE_BITS = {4: 0x0, 3: 0x4, 2: 0x8, 1: 0xC}
SDO_DOWNLOAD_RESPONSE = 0x60
SDO_UPLOAD_REQUEST = 0x40
SDO_ABORT = 0x80
SEGMENT_BYTES = 7  # data bytes per segment
TOGGLE = 0x10  # bit 4 of a segment's command byte


@dataclass(frozen=True, slots=True)
class Sdo:
    """One decoded SDO frame.

    ``data``: the expedited payload (``size`` bytes, or all 4 when the size is not indicated), a segment's bytes,
    or the abort code LE. ``size``: bytes of an expedited payload or of a whole segmented transfer, ``None`` when
    the frame does not indicate it. Segment frames carry no index (0, 0), only ``toggle`` (0/1) and ``last``.
    """

    kind: SdoKind
    index: int
    subindex: int
    data: bytes = b""
    size: int | None = None
    toggle: int = 0
    last: bool = False

    @property
    def abort_code(self) -> int:
        return int.from_bytes(self.data[:4], "little")


def _sdo(node: int, server: bool, command: int, index: int, subindex: int, payload: bytes) -> Frame:
    base = FunctionCode.SDO_TX if server else FunctionCode.SDO_RX
    return Frame(cob_id(base, node), struct.pack("<BHB", command, index, subindex) + payload.ljust(4, b"\x00"))


def _segment(node: int, server: bool, command: int, data: bytes) -> Frame:
    base = FunctionCode.SDO_TX if server else FunctionCode.SDO_RX
    return Frame(cob_id(base, node), bytes((command,)) + data.ljust(SEGMENT_BYTES, b"\x00"))


def _expedited(data: bytes) -> int:
    if len(data) not in _SIZE_BITS:
        raise ValueError(f"expedited SDO carries 1-4 bytes, got {len(data)}")
    return _SIZE_BITS[len(data)]


def make_sdo_download(node: int, index: int, subindex: int, data: bytes) -> Frame:
    """Client → server expedited download (write) of 1–4 bytes: command 0x2F/0x2B/0x27/0x23."""
    return _sdo(node, False, 0x23 | _expedited(data), index, subindex, data)


def make_sdo_download_response(node: int, index: int, subindex: int) -> Frame:
    return _sdo(node, True, SDO_DOWNLOAD_RESPONSE, index, subindex, b"")


def make_sdo_upload_request(node: int, index: int, subindex: int) -> Frame:
    return _sdo(node, False, SDO_UPLOAD_REQUEST, index, subindex, b"")


def make_sdo_upload_response(node: int, index: int, subindex: int, data: bytes, size_indicated: bool = True) -> Frame:
    """Server → client expedited upload of 1–4 bytes: 0x4F/0x4B/0x47/0x43, or 0x42 (size not indicated:
    4 bytes, the client takes the length from the object's type)."""
    command = 0x43 | _expedited(data) if size_indicated else 0x42
    return _sdo(node, True, command, index, subindex, data)


def make_sdo_download_initiate(node: int, index: int, subindex: int, size: int) -> Frame:
    """Client → server: a segmented download of ``size`` bytes follows (0x21, size in bytes 4–7)."""
    return _sdo(node, False, 0x21, index, subindex, struct.pack("<I", size))


def make_sdo_upload_initiate_response(node: int, index: int, subindex: int, size: int) -> Frame:
    """Server → client: the value comes in segments, ``size`` bytes in all (0x41, size in bytes 4–7)."""
    return _sdo(node, True, 0x41, index, subindex, struct.pack("<I", size))


def _segment_command(toggle: int, data: bytes, last: bool) -> int:
    if not 0 <= len(data) <= SEGMENT_BYTES:
        raise ValueError(f"an SDO segment carries 0-7 bytes, got {len(data)}")
    return (toggle & 1) << 4 | (SEGMENT_BYTES - len(data)) << 1 | int(last)


def make_sdo_download_segment(node: int, toggle: int, data: bytes, last: bool) -> Frame:
    """Client → server segment: toggle in bit 4, unused bytes in bits 1–3, bit 0 on the last one."""
    return _segment(node, False, _segment_command(toggle, data, last), data)


def make_sdo_download_segment_response(node: int, toggle: int) -> Frame:
    """Server → client: segment received (0x20, or 0x30 with the toggle bit)."""
    return _segment(node, True, 0x20 | (toggle & 1) << 4, b"")


def make_sdo_upload_segment_request(node: int, toggle: int) -> Frame:
    """Client → server: send the next segment (0x60, or 0x70 with the toggle bit)."""
    return _segment(node, False, 0x60 | (toggle & 1) << 4, b"")


def make_sdo_upload_segment_response(node: int, toggle: int, data: bytes, last: bool) -> Frame:
    """Server → client segment: toggle in bit 4, unused bytes in bits 1–3, bit 0 on the last one."""
    return _segment(node, True, _segment_command(toggle, data, last), data)


def make_sdo_abort(node: int, index: int, subindex: int, code: int, server: bool = True) -> Frame:
    return _sdo(node, server, SDO_ABORT, index, subindex, struct.pack("<I", code))


def segments(data: bytes) -> list[bytes]:
    """``data`` cut into the 7-byte pieces of a segmented transfer (one empty segment for no data)."""
    return [data[i:i + SEGMENT_BYTES] for i in range(0, len(data), SEGMENT_BYTES)] or [b""]


def _initiate(kind_expedited: SdoKind, kind_segmented: SdoKind, command: int, index: int, subindex: int,
              payload: bytes) -> Sdo:
    """An initiate frame (download request or upload response): e = bit 1, s = bit 0, n = bits 2–3."""
    indicated = bool(command & 0x1)
    if command & 0x2:  # expedited
        size = 4 - ((command >> 2) & 0x3) if indicated else None
        return Sdo(kind_expedited, index, subindex, payload[:size] if size else payload, size)
    return Sdo(kind_segmented, index, subindex, size=int.from_bytes(payload, "little") if indicated else None)


def _segment_frame(kind: SdoKind, data: bytes) -> Sdo:
    command = data[0]
    unused = (command >> 1) & 0x7
    return Sdo(kind, 0, 0, bytes(data[1:8 - unused]), toggle=(command >> 4) & 1, last=bool(command & 1))


def parse_sdo(data: bytes, server: bool) -> Sdo:
    """Decode an SDO frame. ``server=True`` for frames a server *receives* (client → server, 0x600+n).

    Raises
    ------
    ValueError
        Wrong length, or a command not known here (block transfer; the server answers 0x05040001).
    """
    if len(data) != 8:
        raise ValueError(f"SDO frame must have 8 bytes, got {len(data)}")
    command, index, subindex = struct.unpack_from("<BHB", data)
    payload = bytes(data[4:8])
    if command == SDO_ABORT:
        return Sdo(SdoKind.ABORT, index, subindex, payload)
    cs = command >> 5
    if server:
        if cs == 1:
            return _initiate(SdoKind.DOWNLOAD_REQUEST, SdoKind.DOWNLOAD_INITIATE, command, index, subindex, payload)
        if cs == 0:
            return _segment_frame(SdoKind.DOWNLOAD_SEGMENT, data)
        if cs == 2 and command & 0x1F == 0:
            return Sdo(SdoKind.UPLOAD_REQUEST, index, subindex)
        if cs == 3 and command & 0x0F == 0:
            return Sdo(SdoKind.UPLOAD_SEGMENT_REQUEST, 0, 0, toggle=(command >> 4) & 1)
    else:
        if command == SDO_DOWNLOAD_RESPONSE:
            return Sdo(SdoKind.DOWNLOAD_RESPONSE, index, subindex)
        if cs == 2:
            return _initiate(SdoKind.UPLOAD_RESPONSE, SdoKind.UPLOAD_INITIATE_RESPONSE, command, index, subindex,
                             payload)
        if cs == 0:
            return _segment_frame(SdoKind.UPLOAD_SEGMENT_RESPONSE, data)
        if cs == 1 and command & 0x0F == 0:
            return Sdo(SdoKind.DOWNLOAD_SEGMENT_RESPONSE, 0, 0, toggle=(command >> 4) & 1)
    raise ValueError(f"unsupported SDO command 0x{command:02X}")
