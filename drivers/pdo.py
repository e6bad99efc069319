"""The master's side of the PDOs: what a drive has (read by SDO), what bring-up would write, and doing it.

CiA 301 procedure for a PDO the loop uses (REFERENCE.md §2): 1) COB-ID (0x14xx/0x18xx :01) with bit 31 set,
2) mapping count (0x16xx/0x1Axx :00) = 0, 3) the entries :01…, 4) the count, 5) transmission type :02 = 1
(every SYNC), 6) the COB-ID (the predefined connection set's) with bit 31 clear; then everything is read back.
Every other PDO that is valid gets step 1 alone, so that it costs no bus time; those are disabled first, so that
no two valid PDOs share a COB-ID in between. A used PDO that already is exactly as configured is left alone.

The same :func:`plan` serves ``hil doctor`` (which prints it and writes nothing) and bring-up (which executes it),
for a drive (``drives.pdo``) and for the accelerometer (its TPDO1, :data:`drivers.sensor_codec.SENSOR_PDOS`) alike.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from drivers.errors import DriveError, SdoAbortError
from drivers.od import (
    PDO_COUNT,
    PDO_INVALID,
    TRANSMISSION_SYNC,
    U8,
    U32,
    DataType,
    Direction,
    comm_index,
    default_cob_id,
    describe_entries,
    layout_of_mapped,
    mapping_index,
)
from drivers.sdo_client import SdoClient, abort_text
from drivers.settings import RPDO_NEEDS, TPDO_NEEDS, NodePdos, PdoConfig, PdoMapping, PdoSetup


@dataclass(frozen=True, slots=True)
class PdoState:
    """One PDO as read from a drive. ``transmission`` and ``entries`` are None when not read (an invalid PDO)."""

    cob_id: int  # as read, bit 31 = invalid
    transmission: int | None
    entries: tuple[int, ...] | None

    @property
    def valid(self) -> bool:
        return not self.cob_id & PDO_INVALID

    def same(self, other: PdoState) -> bool:
        """Same validity, 11-bit COB-ID, type and mapping (bit 30, "no RTR", is the drive's own business)."""
        return (self.valid, self.cob_id & 0x7FF, self.transmission, self.entries) == (
            other.valid, other.cob_id & 0x7FF, other.transmission, other.entries)

    def describe(self) -> str:
        if not self.valid:
            return "disabled"
        mapped = describe_entries(self.entries) if self.entries is not None else "?"
        return f"{mapped} on 0x{self.cob_id & 0x7FF:03X}, {transmission_text(self.transmission)}"


NO_RTR = 0x4000_0000  # COB-ID bit 30: no remote frames for this PDO
PdoKey = tuple[Direction, int]
PdoStates = Mapping[PdoKey, PdoState | None]  # None: the drive has no such PDO


def transmission_text(t: int | None) -> str:
    if t is None:
        return "transmission ?"
    if t == 0:
        return "acyclic synchronous"
    if t <= 240:
        return "every SYNC" if t == 1 else f"every {t} SYNCs"
    return "event-driven (0xFE)" if t == 0xFE else "event-driven (0xFF)" if t == 0xFF else f"type 0x{t:02X}"


def label(key: PdoKey) -> str:
    return f"{key[0].label}{key[1]}"


def read_pdo(sdo: SdoClient, key: PdoKey, full: bool) -> PdoState | None:
    """The PDO ``key`` of a drive (None if it has none); mapping and type only if valid or ``full``."""
    direction, n = key
    cob = sdo.read_optional(comm_index(direction, n), 1, U32)
    if cob is None:
        return None
    if cob & PDO_INVALID and not full:
        return PdoState(cob, None, None)
    transmission = sdo.read(comm_index(direction, n), 2, U8)
    count = sdo.read(mapping_index(direction, n), 0, U8)
    entries = tuple(sdo.read(mapping_index(direction, n), i, U32) for i in range(1, min(count, 8) + 1))
    return PdoState(cob, transmission, entries)


def read_pdos(sdo: SdoClient, node_pdos: NodePdos, full: bool = False) -> dict[PdoKey, PdoState | None]:
    """Every PDO 1–4 of both directions (the used ones in full, the others as :func:`read_pdo` gives them)."""
    wanted = node_pdos.pdos
    return {(d, n): read_pdo(sdo, (d, n), full or (d, n) in wanted) for d in Direction for n in range(1, PDO_COUNT + 1)}


@dataclass(frozen=True, slots=True)
class SdoWrite:
    """One SDO download of a plan; ``step`` names it in messages ('TPDO1 step 3: mapping entry 2')."""

    index: int
    subindex: int
    dtype: DataType
    value: int
    step: str

    def describe(self) -> str:
        return f"{self.index:04X}:{self.subindex:02X} = 0x{self.value:0{2 * self.dtype.size}X} ({self.step})"


def wanted_state(key: PdoKey, mapping: PdoMapping, node: int) -> PdoState:
    return PdoState(default_cob_id(key[0], key[1], node), TRANSMISSION_SYNC, mapping.entries)


def plan(node_pdos: NodePdos, node: int, states: PdoStates) -> tuple[list[SdoWrite], list[str], list[str]]:
    """(writes, what they do in words, problems that make bring-up impossible) for one node."""
    wanted, setup, key_name = node_pdos.pdos, node_pdos.setup, node_pdos.key
    writes: list[SdoWrite] = []
    lines: list[str] = []
    problems: list[str] = []
    for key in wanted:
        if states.get(key) is None:
            problems.append(f"node {node}: has no {label(key)} (0x{comm_index(*key):04X} absent); "
                            f"{key_name} names {label(key)}")
    for key, state in states.items():
        if key in wanted or state is None or not state.valid:
            continue
        if setup is PdoSetup.VERIFY:
            lines.append(f"leave {label(key)} valid ({state.describe()}): pdo_setup is verify")
            continue
        lines.append(f"disable {label(key)} (was {state.describe()})")
        writes.append(SdoWrite(comm_index(*key), 1, U32, state.cob_id | PDO_INVALID, f"{label(key)}: COB-ID invalid"))
    for key, mapping in wanted.items():
        state, target = states.get(key), wanted_state(key, mapping, node)
        if state is None:
            continue
        text = f"{mapping.describe()} on 0x{target.cob_id:03X}, every SYNC"
        if state.same(target):
            lines.append(f"{label(key)} is already {text}: unchanged")
            continue
        if setup is PdoSetup.VERIFY:
            problems.append(f"node {node}: {label(key)} is {state.describe()}, expected {text} "
                            f"({key_name}_setup: verify)")
            continue
        lines.append(f"map {label(key)} = {text} (was {state.describe()})")
        writes += _procedure(key, mapping, target.cob_id, state.cob_id)
    return writes, lines, problems


def _procedure(key: PdoKey, mapping: PdoMapping, cob: int, seen_cob: int) -> list[SdoWrite]:
    name, comm, mapping_obj = label(key), comm_index(*key), mapping_index(*key)
    cob |= seen_cob & NO_RTR  # many drives refuse to clear bit 30 (they have no RTR): keep what they show
    out = [] if seen_cob & PDO_INVALID else [SdoWrite(comm, 1, U32, cob | PDO_INVALID, f"{name} step 1: COB-ID invalid")]
    out.append(SdoWrite(mapping_obj, 0, U8, 0, f"{name} step 2: mapping count 0"))
    out += [SdoWrite(mapping_obj, i, U32, m.entry, f"{name} step 3: mapping entry {i} ({m.name})")
            for i, m in enumerate(mapping.objects, start=1)]
    out += [SdoWrite(mapping_obj, 0, U8, len(mapping.objects), f"{name} step 4: mapping count {len(mapping.objects)}"),
            SdoWrite(comm, 2, U8, TRANSMISSION_SYNC, f"{name} step 5: transmission type 1 (every SYNC)"),
            SdoWrite(comm, 1, U32, cob, f"{name} step 6: COB-ID 0x{cob & 0x7FF:03X} valid")]
    return out


def execute(sdo: SdoClient, writes: Sequence[SdoWrite]) -> None:
    """Do the writes in order; an abort names the node, the step, the object and the abort code."""
    for w in writes:
        try:
            sdo.write(w.index, w.subindex, w.dtype, w.value)
        except SdoAbortError as exc:
            raise DriveError(f"node {sdo.node}: PDO configuration, {w.step}: {w.index:04X}:{w.subindex:02X} = "
                             f"0x{w.value:X} aborted with {abort_text(exc.code)}") from exc


def configure(sdo: SdoClient, node_pdos: NodePdos) -> tuple[list[SdoWrite], list[str]]:
    """Bring-up's PDO step for one node: read, plan, write, read back. Returns (writes done, their summary)."""
    states = read_pdos(sdo, node_pdos)
    writes, lines, problems = plan(node_pdos, sdo.node, states)
    if problems:
        raise DriveError(problems[0])
    execute(sdo, writes)
    if writes:
        for key, mapping in node_pdos.pdos.items():
            seen, target = read_pdo(sdo, key, True), wanted_state(key, mapping, sdo.node)
            if seen is None or not seen.same(target):
                got = "absent" if seen is None else seen.describe()
                raise DriveError(f"node {sdo.node}: {label(key)} read back as {got}, written "
                                 f"{mapping.describe()} on 0x{target.cob_id:03X}, every SYNC")
    return writes, lines


@dataclass(frozen=True, slots=True)
class CyclicLayout:
    """The two frames of one drive's cycle as configured by ``drives.pdo``.

    ``unpack(data)`` of the TPDO gives (statusword, position actual, torque actual) whatever their order and
    whatever else the TPDO carries; :meth:`pack_rpdo` builds the RPDO from controlword and target torque.
    """

    tpdo_cob: int
    tpdo_size: int
    unpack: Callable[[bytes | bytearray], tuple[int, int, int]]
    rpdo_cob: int
    rpdo: struct.Struct
    controlword_first: bool

    def pack_rpdo(self, controlword: int, torque: int) -> bytes:
        return self.rpdo.pack(controlword, torque) if self.controlword_first else self.rpdo.pack(torque, controlword)


def cyclic_layout(cfg: PdoConfig, node: int) -> CyclicLayout:
    """The :class:`CyclicLayout` of ``node`` (the configuration loader has checked what the PDOs carry)."""
    tx, rx = layout_of_mapped(cfg.tpdo.objects), layout_of_mapped(cfg.rpdo.objects)
    tx_struct, pick = tx.struct, operator.itemgetter(*(tx.position(m.index, m.subindex) for m in TPDO_NEEDS))

    def unpack(data: bytes | bytearray) -> tuple[int, int, int]:
        sw, pos, torque = pick(tx_struct.unpack(data))
        return sw, pos, torque

    cw = RPDO_NEEDS[0]
    return CyclicLayout(default_cob_id(Direction.TX, cfg.tpdo.number, node), tx.size, unpack,
                        default_cob_id(Direction.RX, cfg.rpdo.number, node), rx.struct,
                        rx.keys[0] == (cw.index, cw.subindex))
