"""The object dictionary of the servo drive, shared by the master and the emulated drive.

The emulator's SDO server serves these entries; the master uses their types to encode SDO values and to lay out
the PDOs it configures; the EDS file in ``configs/`` is generated from them (``python -m drivers.eds``).

Two dictionaries (:class:`DriveProfile`): ``PROJECT`` is configured as the master used to expect (RPDO1 / TPDO1
already the CST mapping, every SYNC); ``CIA402_DEFAULT`` holds what an off-the-shelf CiA 402 drive has out of the
box (REFERENCE.md §2): RPDO1 = controlword, TPDO1 = statusword sent on change (0xFF), TPDO2 = position actual
every SYNC, no 0x608F, 0x60C2 present.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Mapping, Sequence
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
    VISIBLE_STRING = 0x0009
    OCTET_STRING = 0x000A

    @property
    def is_string(self) -> bool:
        """Variable length (no fixed size, no value range): carried as bytes, often by segmented SDO."""
        return self in (DataType.VISIBLE_STRING, DataType.OCTET_STRING)

    @property
    def size(self) -> int:
        """Bytes of a numeric type (a string type has no fixed size: KeyError)."""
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
    """One sub-index. Numeric types hold ``default``; string types hold ``text`` (``default`` unused)."""

    index: int
    subindex: int
    name: str
    dtype: DataType
    access: Access
    default: int
    low: int | None = None
    high: int | None = None
    pdo_mappable: bool = False
    text: bytes = b""


class Obj(enum.IntEnum):
    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    CYCLE_PERIOD = 0x1006  # communication cycle period, u32 µs
    DEVICE_NAME = 0x1008
    HARDWARE_VERSION = 0x1009
    SOFTWARE_VERSION = 0x100A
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
    INTERPOLATION_PERIOD = 0x60C2  # :01 u8 value, :02 i8 power of ten (s)
    EMULATOR_CLOCK = 0x2F00  # manufacturer-specific (vendor VENDOR_ID only): how the emulator keeps time
    AI_STATUS = 0x6150  # CiA 404 analogue input status (the accelerometer, drivers.sensor_codec)
    AI_PROCESS_VALUE = 0x9130  # CiA 404 analogue input process value


class Direction(enum.IntEnum):
    """A PDO seen from the drive: RX = RPDO (master → drive), TX = TPDO (drive → master)."""

    RX = 0
    TX = 1

    @property
    def label(self) -> str:
        return "RPDO" if self is Direction.RX else "TPDO"


PDO_COUNT = 4  # PDOs 1–4 of each direction: the predefined connection set of CiA 301
PDO_INVALID = 0x8000_0000  # COB-ID bit 31: the PDO does not exist / is not valid
MAX_MAPPED = 8  # mapping entries per PDO (sub-indices 1–8)
TRANSMISSION_SYNC = 1  # transmission type: every SYNC
TRANSMISSION_ASYNC = 0xFF  # asynchronous, device profile specific (a TPDO sent on change)


def comm_index(direction: Direction, number: int) -> int:
    """0x1400 + n − 1 (RPDO) or 0x1800 + n − 1 (TPDO): the communication parameter of PDO ``number``."""
    return (0x1400 if direction is Direction.RX else 0x1800) + number - 1


def mapping_index(direction: Direction, number: int) -> int:
    """0x1600 + n − 1 (RPDO) or 0x1A00 + n − 1 (TPDO): the mapping parameter of PDO ``number``."""
    return comm_index(direction, number) + 0x200


def default_cob_id(direction: Direction, number: int, node: int) -> int:
    """The predefined connection set: TPDOn 0x180/0x280/0x380/0x480 + node, RPDOn 0x200/0x300/0x400/0x500 + node."""
    return (0x180 if direction is Direction.TX else 0x200) + 0x100 * (number - 1) + node


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping value: index << 16 | subindex << 8 | bit length."""
    return (index << 16) | (subindex << 8) | bits


@dataclass(frozen=True, slots=True)
class Mapped:
    """An object a PDO may carry, by the name the configuration uses (``drives.pdo``)."""

    name: str
    index: int
    subindex: int
    dtype: DataType

    @property
    def entry(self) -> int:
        return mapping_entry(self.index, self.subindex, 8 * self.dtype.size)


U8, U16, U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32
I8, I16, I32 = DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32
VSTR = DataType.VISIBLE_STRING

# The CiA 402 objects a PDO of this project may map (standard types: every CiA 402 drive has these).
MAPPABLE: dict[str, Mapped] = {m.name: m for m in (
    Mapped("controlword", Obj.CONTROLWORD, 0, U16),
    Mapped("statusword", Obj.STATUSWORD, 0, U16),
    Mapped("modes_of_operation", Obj.MODES_OF_OPERATION, 0, I8),
    Mapped("modes_display", Obj.MODES_DISPLAY, 0, I8),
    Mapped("position_actual", Obj.POSITION_ACTUAL, 0, I32),
    Mapped("velocity_actual", Obj.VELOCITY_ACTUAL, 0, I32),
    Mapped("target_torque", Obj.TARGET_TORQUE, 0, I16),
    Mapped("max_torque", Obj.MAX_TORQUE, 0, U16),
    Mapped("torque_actual", Obj.TORQUE_ACTUAL, 0, I16),
)}
# The accelerometer's (drivers.sensor_codec): its TPDO maps these; named here so that PDO descriptions read well.
SENSOR_MAPPABLE: dict[str, Mapped] = {m.name: m for m in (
    Mapped("ai_process_value", Obj.AI_PROCESS_VALUE, 1, I32),
    Mapped("ai_status", Obj.AI_STATUS, 1, U8),
)}
_BY_ENTRY = {m.entry: m for m in (*MAPPABLE.values(), *SENSOR_MAPPABLE.values())}


def mapped_by_entry(entry: int) -> Mapped | None:
    """The :data:`MAPPABLE` object of a mapping value (index, subindex and bit length must all match)."""
    return _BY_ENTRY.get(entry)


def describe_entries(entries: Sequence[int]) -> str:
    """'statusword + position_actual' (unknown entries in hex), or 'nothing'."""
    names = [m.name if (m := mapped_by_entry(e)) is not None else f"0x{e:08X}" for e in entries]
    return " + ".join(names) if names else "nothing"


# The CST mapping of REFERENCE.md §2 (the default of ``drives.pdo``).
RPDO1_MAPPING = (mapping_entry(Obj.CONTROLWORD, 0, 16), mapping_entry(Obj.TARGET_TORQUE, 0, 16))
TPDO1_MAPPING = (
    mapping_entry(Obj.STATUSWORD, 0, 16),
    mapping_entry(Obj.POSITION_ACTUAL, 0, 32),
    mapping_entry(Obj.TORQUE_ACTUAL, 0, 16),
)

VENDOR_ID = 0x00000F1E  # emulator's own; not a registered CiA vendor ID
PRODUCT_CODE = 0x00000402
DEVICE_TYPE_SERVO = 0x00020192  # CiA 402 drive, servo (0x0192 profile, 0x0002 servo type)


class EmulatorClock(enum.IntEnum):
    """0x2F00 of the emulator's drives (vendor :data:`VENDOR_ID`): whether it waits for each SYNC (lockstep) or keeps
    the bus's time. A master reads it only from a node whose identity is the emulator's (no other drive has it)."""

    UNKNOWN = 0
    LOCKSTEP = 1
    WALL_CLOCK = 2


class DriveProfile(enum.IntEnum):
    """Which dictionary (and, in the emulator, which behaviour) a drive has; see the module docstring."""

    PROJECT = 0
    CIA402_DEFAULT = 1


@dataclass(frozen=True, slots=True)
class PdoDefault:
    """Factory setting of one PDO: COB-ID valid or not, transmission type, mapped entries."""

    valid: bool
    transmission: int
    entries: tuple[int, ...]


_OFF = PdoDefault(False, TRANSMISSION_ASYNC, ())
_CW, _SW = mapping_entry(Obj.CONTROLWORD, 0, 16), mapping_entry(Obj.STATUSWORD, 0, 16)
_PROFILE_PDOS: dict[DriveProfile, dict[Direction, tuple[PdoDefault, ...]]] = {
    DriveProfile.PROJECT: {
        Direction.RX: (PdoDefault(True, TRANSMISSION_SYNC, RPDO1_MAPPING), _OFF, _OFF, _OFF),
        Direction.TX: (PdoDefault(True, TRANSMISSION_SYNC, TPDO1_MAPPING), _OFF, _OFF, _OFF),
    },
    # The CiA 402 predefined mapping as drives ship it; TPDO2 (position) already valid, every SYNC.
    DriveProfile.CIA402_DEFAULT: {
        Direction.RX: (PdoDefault(True, TRANSMISSION_ASYNC, (_CW,)),
                       PdoDefault(False, TRANSMISSION_ASYNC, (_CW, mapping_entry(Obj.MODES_OF_OPERATION, 0, 8))),
                       PdoDefault(False, TRANSMISSION_ASYNC, (_CW, mapping_entry(Obj.TARGET_TORQUE, 0, 16))),
                       _OFF),
        Direction.TX: (PdoDefault(True, TRANSMISSION_ASYNC, (_SW,)),
                       PdoDefault(True, TRANSMISSION_SYNC, (mapping_entry(Obj.POSITION_ACTUAL, 0, 32),)),
                       PdoDefault(False, TRANSMISSION_ASYNC, (_SW, mapping_entry(Obj.VELOCITY_ACTUAL, 0, 32))),
                       _OFF),
    },
}
_NAMES = {
    DriveProfile.PROJECT: (b"sim_plant CiA 402 drive", b"emulated 1.0", b"sim_plant 1.0"),
    DriveProfile.CIA402_DEFAULT: (b"sim_plant CiA 402 drive (factory defaults)", b"emulated 1.0", b"sim_plant 1.0"),
}


def pdo_defaults(profile: DriveProfile, direction: Direction) -> tuple[PdoDefault, ...]:
    return _PROFILE_PDOS[profile][direction]


def pdo_entries(rx: Sequence[PdoDefault], tx: Sequence[PdoDefault]) -> list[ObjectEntry]:
    """The communication and mapping objects of RPDO 1..len(rx) and TPDO 1..len(tx) with these factory settings
    (COB-IDs without the node ID, which the node adds at run time)."""
    out: list[ObjectEntry] = []
    for direction, defaults in ((Direction.RX, rx), (Direction.TX, tx)):
        label = direction.label
        for n, d in enumerate(defaults, start=1):
            comm, mapping = comm_index(direction, n), mapping_index(direction, n)
            cob = default_cob_id(direction, n, 0) | (0 if d.valid else PDO_INVALID)
            out += [ObjectEntry(comm, 0, f"{label}{n} highest sub-index", U8, Access.CONST, 2),
                    ObjectEntry(comm, 1, f"{label}{n} COB-ID", U32, Access.RW, cob),
                    ObjectEntry(comm, 2, f"{label}{n} transmission type", U8, Access.RW, d.transmission),
                    ObjectEntry(mapping, 0, f"{label}{n} mapping number of entries", U8, Access.RW, len(d.entries),
                                0, MAX_MAPPED)]
            out += [ObjectEntry(mapping, i, f"{label}{n} mapping entry {i}", U32, Access.RW,
                                d.entries[i - 1] if i <= len(d.entries) else 0) for i in range(1, MAX_MAPPED + 1)]
    return out


def node_entries(device_type: int, vendor_id: int, product_code: int) -> list[ObjectEntry]:
    """The CiA 301 objects of every node here, drive or sensor: device type (0x1000), error register (0x1001),
    producer heartbeat time (0x1017, off) and identity (0x1018: vendor, product, revision 1.0, serial 0)."""
    return [
        ObjectEntry(Obj.DEVICE_TYPE, 0, "Device type", U32, Access.CONST, device_type),
        ObjectEntry(Obj.ERROR_REGISTER, 0, "Error register", U8, Access.RO, 0),
        ObjectEntry(Obj.HEARTBEAT_TIME, 0, "Producer heartbeat time", U16, Access.RW, 0),
        ObjectEntry(Obj.IDENTITY, 0, "Identity number of entries", U8, Access.CONST, 4),
        ObjectEntry(Obj.IDENTITY, 1, "Vendor-ID", U32, Access.CONST, vendor_id),
        ObjectEntry(Obj.IDENTITY, 2, "Product code", U32, Access.CONST, product_code),
        ObjectEntry(Obj.IDENTITY, 3, "Revision number", U32, Access.CONST, 0x00010000),
        ObjectEntry(Obj.IDENTITY, 4, "Serial number", U32, Access.CONST, 0),
    ]


def build_dictionary(rated_torque_mnm: int, max_torque_permille: int, resolution: int,
                     profile: DriveProfile = DriveProfile.PROJECT) -> dict[tuple[int, int], ObjectEntry]:
    """The drive's object dictionary with its defaults for one configured axis."""
    name, hardware, software = _NAMES[profile]
    entries: list[ObjectEntry] = [
        *node_entries(DEVICE_TYPE_SERVO, VENDOR_ID, PRODUCT_CODE),
        ObjectEntry(Obj.CYCLE_PERIOD, 0, "Communication cycle period", U32, Access.RW, 0),
        ObjectEntry(Obj.DEVICE_NAME, 0, "Manufacturer device name", VSTR, Access.CONST, 0, text=name),
        ObjectEntry(Obj.HARDWARE_VERSION, 0, "Manufacturer hardware version", VSTR, Access.CONST, 0, text=hardware),
        ObjectEntry(Obj.SOFTWARE_VERSION, 0, "Manufacturer software version", VSTR, Access.CONST, 0, text=software),
        *pdo_entries(pdo_defaults(profile, Direction.RX), pdo_defaults(profile, Direction.TX)),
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
        ObjectEntry(Obj.EMULATOR_CLOCK, 0, "Emulator clock (sim_plant)", U8, Access.RO, EmulatorClock.UNKNOWN),
    ]
    if profile is DriveProfile.PROJECT:
        entries += [
            ObjectEntry(Obj.ENCODER_RESOLUTION, 0, "Position encoder resolution number of entries", U8, Access.CONST, 2),
            ObjectEntry(Obj.ENCODER_RESOLUTION, 1, "Encoder increments", U32, Access.RW, resolution, 1, None),
            ObjectEntry(Obj.ENCODER_RESOLUTION, 2, "Motor revolutions", U32, Access.RW, 1, 1, None),
        ]
    else:  # no 0x608F (optional in CiA 402); an interpolation time period of 1 ms
        entries += [
            ObjectEntry(Obj.INTERPOLATION_PERIOD, 0, "Interpolation time period highest sub-index", U8, Access.CONST, 2),
            ObjectEntry(Obj.INTERPOLATION_PERIOD, 1, "Interpolation time period value", U8, Access.RW, 1),
            ObjectEntry(Obj.INTERPOLATION_PERIOD, 2, "Interpolation time index", I8, Access.RW, -3, -6, 0),
        ]
    return {(e.index, e.subindex): e for e in entries}


@dataclass(frozen=True, slots=True)
class PdoLayout:
    """The byte layout of one PDO: its mapped objects in order, packed little-endian without gaps."""

    keys: tuple[tuple[int, int], ...]  # (index, subindex) of each mapped object
    struct: struct.Struct

    @property
    def size(self) -> int:
        return self.struct.size

    def position(self, index: int, subindex: int = 0) -> int:
        """Where ``index:subindex`` sits among the unpacked values (ValueError if not mapped)."""
        return self.keys.index((index, subindex))


def layout_of(entries: Sequence[int], types: Mapping[tuple[int, int], DataType]) -> PdoLayout:
    """The layout of mapping values ``entries`` whose objects have the types ``types``.

    Raises
    ------
    ValueError
        An entry names an object without a type here, or a bit length other than its type's.
    """
    keys, fmt = [], "<"
    for e in entries:
        key, bits = (e >> 16, (e >> 8) & 0xFF), e & 0xFF
        dtype = types.get(key)
        if dtype is None or dtype.is_string or 8 * dtype.size != bits:
            raise ValueError(f"mapping entry 0x{e:08X}: no {bits}-bit object {key[0]:04X}:{key[1]:02X}")
        keys.append(key)
        fmt += _FORMATS[dtype][1:]
    return PdoLayout(tuple(keys), struct.Struct(fmt))


def layout_of_mapped(objects: Sequence[Mapped]) -> PdoLayout:
    """The layout of a PDO carrying ``objects`` (names of :data:`MAPPABLE`) in that order."""
    return layout_of([m.entry for m in objects], {(m.index, m.subindex): m.dtype for m in objects})
