"""The object dictionary of the servo drive, shared by the master and the emulated drive.

The emulator's SDO server serves these entries; the master uses their types to encode SDO values; the EDS file
in ``configs/`` is generated from them (``python -m drivers.eds``).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from drivers.units import PERMILLE_MAX


class DataType(enum.IntEnum):
    """CiA 301 data type indices."""

    BOOLEAN = 0x0001
    INTEGER8 = 0x0002
    INTEGER16 = 0x0003
    INTEGER32 = 0x0004
    UNSIGNED8 = 0x0005
    UNSIGNED16 = 0x0006
    UNSIGNED32 = 0x0007

    @property
    def size(self) -> int:
        return struct.calcsize(_FORMATS[self])

    def encode(self, value: int) -> bytes:
        return struct.pack(_FORMATS[self], value)

    def decode(self, data: bytes) -> int:
        return int(struct.unpack(_FORMATS[self], data)[0])

    def limits(self) -> tuple[int, int]:
        bits = 8 * self.size
        if self in (DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32):
            return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return 0, (1 << bits) - 1


_FORMATS = {
    DataType.BOOLEAN: "<B",
    DataType.INTEGER8: "<b",
    DataType.INTEGER16: "<h",
    DataType.INTEGER32: "<i",
    DataType.UNSIGNED8: "<B",
    DataType.UNSIGNED16: "<H",
    DataType.UNSIGNED32: "<I",
}


class Access(enum.IntEnum):
    RO = 0  # read only, may change (e.g. statusword)
    WO = 1
    RW = 2
    CONST = 3


@dataclass(frozen=True, slots=True)
class ObjectEntry:
    index: int
    subindex: int
    name: str
    dtype: DataType
    access: Access
    default: int
    low: int | None = None
    high: int | None = None
    pdo_mappable: bool = False


class Obj(enum.IntEnum):
    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    HEARTBEAT_TIME = 0x1017
    IDENTITY = 0x1018
    RPDO1_COMM = 0x1400
    RPDO1_MAPPING = 0x1600
    TPDO1_COMM = 0x1800
    TPDO1_MAPPING = 0x1A00
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    MODES_OF_OPERATION = 0x6060
    MODES_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_TORQUE = 0x6071
    MAX_TORQUE = 0x6072
    RATED_TORQUE = 0x6076
    TORQUE_ACTUAL = 0x6077
    ENCODER_RESOLUTION = 0x608F


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping value: index << 16 | subindex << 8 | bit length."""
    return (index << 16) | (subindex << 8) | bits


# The CST mapping both sides expect (REFERENCE.md §2).
RPDO1_MAPPING = (mapping_entry(Obj.CONTROLWORD, 0, 16), mapping_entry(Obj.TARGET_TORQUE, 0, 16))
TPDO1_MAPPING = (
    mapping_entry(Obj.STATUSWORD, 0, 16),
    mapping_entry(Obj.POSITION_ACTUAL, 0, 32),
    mapping_entry(Obj.TORQUE_ACTUAL, 0, 16),
)

VENDOR_ID = 0x00000F1E  # emulator's own; not a registered CiA vendor ID
PRODUCT_CODE = 0x00000402
DEVICE_TYPE_SERVO = 0x00020192  # CiA 402 drive, servo (0x0192 profile, 0x0002 servo type)

U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32


def _mapping(index: int, name: str, entries: tuple[int, ...]) -> list[ObjectEntry]:
    out = [ObjectEntry(index, 0, f"{name} number of entries", U8, Access.RW, len(entries), 0, 8)]
    for i in range(8):
        out.append(ObjectEntry(index, i + 1, f"{name} entry {i + 1}", U32, Access.RW, entries[i] if i < len(entries) else 0))
    return out


def build_dictionary(rated_torque_mnm: int, max_torque_permille: int, resolution: int) -> dict[tuple[int, int], ObjectEntry]:
    """The drive's object dictionary with its defaults for one configured axis."""
    entries: list[ObjectEntry] = [
        ObjectEntry(Obj.DEVICE_TYPE, 0, "Device type", U32, Access.CONST, DEVICE_TYPE_SERVO),
        ObjectEntry(Obj.ERROR_REGISTER, 0, "Error register", U8, Access.RO, 0),
        ObjectEntry(Obj.HEARTBEAT_TIME, 0, "Producer heartbeat time", U16, Access.RW, 0),
        ObjectEntry(Obj.IDENTITY, 0, "Identity number of entries", U8, Access.CONST, 4),
        ObjectEntry(Obj.IDENTITY, 1, "Vendor-ID", U32, Access.CONST, VENDOR_ID),
        ObjectEntry(Obj.IDENTITY, 2, "Product code", U32, Access.CONST, PRODUCT_CODE),
        ObjectEntry(Obj.IDENTITY, 3, "Revision number", U32, Access.CONST, 0x00010000),
        ObjectEntry(Obj.IDENTITY, 4, "Serial number", U32, Access.CONST, 0),
        ObjectEntry(Obj.RPDO1_COMM, 0, "RPDO1 highest sub-index", U8, Access.CONST, 2),
        ObjectEntry(Obj.RPDO1_COMM, 1, "RPDO1 COB-ID", U32, Access.RW, 0x200),  # + node ID at run time
        ObjectEntry(Obj.RPDO1_COMM, 2, "RPDO1 transmission type", U8, Access.RW, 1),
        ObjectEntry(Obj.TPDO1_COMM, 0, "TPDO1 highest sub-index", U8, Access.CONST, 2),
        ObjectEntry(Obj.TPDO1_COMM, 1, "TPDO1 COB-ID", U32, Access.RW, 0x180),
        ObjectEntry(Obj.TPDO1_COMM, 2, "TPDO1 transmission type", U8, Access.RW, 1),
        *_mapping(Obj.RPDO1_MAPPING, "RPDO1 mapping", RPDO1_MAPPING),
        *_mapping(Obj.TPDO1_MAPPING, "TPDO1 mapping", TPDO1_MAPPING),
        ObjectEntry(Obj.CONTROLWORD, 0, "Controlword", U16, Access.RW, 0, pdo_mappable=True),
        ObjectEntry(Obj.STATUSWORD, 0, "Statusword", U16, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.MODES_OF_OPERATION, 0, "Modes of operation", I8, Access.RW, 0, pdo_mappable=True),
        ObjectEntry(Obj.MODES_DISPLAY, 0, "Modes of operation display", I8, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.POSITION_ACTUAL, 0, "Position actual value", I32, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.VELOCITY_ACTUAL, 0, "Velocity actual value", I32, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.TARGET_TORQUE, 0, "Target torque", I16, Access.RW, 0, pdo_mappable=True),
        ObjectEntry(Obj.MAX_TORQUE, 0, "Max torque", U16, Access.RW, max_torque_permille, 0, PERMILLE_MAX,
                    pdo_mappable=True),
        ObjectEntry(Obj.RATED_TORQUE, 0, "Motor rated torque", U32, Access.RW, rated_torque_mnm, 1, None),
        ObjectEntry(Obj.TORQUE_ACTUAL, 0, "Torque actual value", I16, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.ENCODER_RESOLUTION, 0, "Position encoder resolution number of entries", U8, Access.CONST, 2),
        ObjectEntry(Obj.ENCODER_RESOLUTION, 1, "Encoder increments", U32, Access.RW, resolution, 1, None),
        ObjectEntry(Obj.ENCODER_RESOLUTION, 2, "Motor revolutions", U32, Access.RW, 1, 1, None),
    ]
    return {(e.index, e.subindex): e for e in entries}
