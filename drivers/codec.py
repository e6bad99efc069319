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
    BAD_COMMAND = 0x05040001
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    LENGTH_MISMATCH = 0x06070010
    NO_SUBINDEX = 0x06090011
    OUT_OF_RANGE = 0x06090030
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


# ---- SDO, expedited only -------------------------------------------------------------------------------------

class SdoKind(enum.IntEnum):
    DOWNLOAD_REQUEST = 1
    DOWNLOAD_RESPONSE = 2
    UPLOAD_REQUEST = 3
    UPLOAD_RESPONSE = 4
    ABORT = 5


_SIZE_BITS = {4: 0x0, 3: 0x4, 2: 0x8, 1: 0xC}
SDO_DOWNLOAD_RESPONSE = 0x60
SDO_UPLOAD_REQUEST = 0x40
SDO_ABORT = 0x80


@dataclass(frozen=True, slots=True)
class Sdo:
    """One decoded SDO frame. ``data`` holds the expedited payload (``size`` bytes), or the abort code LE."""

    kind: SdoKind
    index: int
    subindex: int
    data: bytes = b""

    @property
    def abort_code(self) -> int:
        return int.from_bytes(self.data[:4], "little")


def _sdo(node: int, server: bool, command: int, index: int, subindex: int, payload: bytes) -> Frame:
    base = FunctionCode.SDO_TX if server else FunctionCode.SDO_RX
    return Frame(cob_id(base, node), struct.pack("<BHB", command, index, subindex) + payload.ljust(4, b"\x00"))


def make_sdo_download(node: int, index: int, subindex: int, data: bytes) -> Frame:
    """Client → server expedited download (write) of 1–4 bytes: command 0x2F/0x2B/0x27/0x23."""
    if len(data) not in _SIZE_BITS:
        raise ValueError(f"expedited SDO carries 1-4 bytes, got {len(data)}")
    return _sdo(node, False, 0x23 | _SIZE_BITS[len(data)], index, subindex, data)


def make_sdo_download_response(node: int, index: int, subindex: int) -> Frame:
    return _sdo(node, True, SDO_DOWNLOAD_RESPONSE, index, subindex, b"")


def make_sdo_upload_request(node: int, index: int, subindex: int) -> Frame:
    return _sdo(node, False, SDO_UPLOAD_REQUEST, index, subindex, b"")


def make_sdo_upload_response(node: int, index: int, subindex: int, data: bytes) -> Frame:
    """Server → client expedited upload of 1–4 bytes: command 0x4F/0x4B/0x47/0x43."""
    if len(data) not in _SIZE_BITS:
        raise ValueError(f"expedited SDO carries 1-4 bytes, got {len(data)}")
    return _sdo(node, True, 0x43 | _SIZE_BITS[len(data)], index, subindex, data)


def make_sdo_abort(node: int, index: int, subindex: int, code: int, server: bool = True) -> Frame:
    return _sdo(node, server, SDO_ABORT, index, subindex, struct.pack("<I", code))


def parse_sdo(data: bytes, server: bool) -> Sdo:
    """Decode an SDO frame. ``server=True`` for frames a server *receives* (client → server, 0x600+n).

    Raises
    ------
    ValueError
        Wrong length or a command this expedited-only codec does not know (the server answers 0x05040001).
    """
    if len(data) != 8:
        raise ValueError(f"SDO frame must have 8 bytes, got {len(data)}")
    command, index, subindex = struct.unpack_from("<BHB", data)
    payload = bytes(data[4:8])
    if command == SDO_ABORT:
        return Sdo(SdoKind.ABORT, index, subindex, payload)
    ccs = command >> 5
    expedited_size = 4 - ((command >> 2) & 0x3) if command & 0x1 else 4
    if server:
        if ccs == 1 and command & 0x2:  # expedited download request
            return Sdo(SdoKind.DOWNLOAD_REQUEST, index, subindex, payload[:expedited_size])
        if command == SDO_UPLOAD_REQUEST:
            return Sdo(SdoKind.UPLOAD_REQUEST, index, subindex)
    else:
        if command == SDO_DOWNLOAD_RESPONSE:
            return Sdo(SdoKind.DOWNLOAD_RESPONSE, index, subindex)
        if ccs == 2 and command & 0x2:  # expedited upload response
            return Sdo(SdoKind.UPLOAD_RESPONSE, index, subindex, payload[:expedited_size])
    raise ValueError(f"unsupported SDO command 0x{command:02X}")
