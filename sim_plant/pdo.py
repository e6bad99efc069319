"""The PDOs of one emulated drive: CiA 301 checks on writes to their objects, and what they carry at run time.

Write rules (the order of REFERENCE.md §2, "PDO configuration"; aborts as real drives give them):

- PDO objects change only in NMT *pre-operational* (0x08000022 otherwise; stricter than CiA 301 requires, as
  many drives are);
- COB-ID (0x14xx/0x18xx :01): setting bit 31 (invalid) is always allowed; a valid PDO's COB-ID may not change
  (0x06090030); extended (bit 29) IDs are not supported (0x06090030);
- transmission type (:02): 0–240 and 0xFE/0xFF (RTR-only types are not supported: 0x06090030);
- mapping count (0x16xx/0x1Axx :00) changes only while the PDO is invalid (0x06040043); the entries it enables
  must be mappable (0x06040041) and fit 8 bytes (0x06040042);
- a mapping entry changes only while the count is 0 (0x06040043) and must name a mappable object with its bit
  length (0x06040041; an RPDO may map only writable objects), or be 0.

Transmission: a TPDO of type 1–240 goes out on every n-th SYNC; type 0 on a SYNC after its data changed; 0xFE/0xFF
whenever its data changes (checked after every event). An RPDO of type 0–240 is applied at the next SYNC; of
0xFE/0xFF at once.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from drivers.codec import Frame, SdoAbort
from drivers.od import (
    MAX_MAPPED,
    PDO_COUNT,
    PDO_INVALID,
    Access,
    DataType,
    Direction,
    ObjectEntry,
    PdoLayout,
    comm_index,
    layout_of,
    mapping_index,
)

SYNC_MAX = 240  # highest synchronous transmission type
_EXTENDED = 1 << 29


def _pdo_of(index: int) -> tuple[Direction, int, bool] | None:
    """(direction, number, is mapping) of a PDO object index, else None."""
    for direction in Direction:
        for n in range(1, PDO_COUNT + 1):
            if index == comm_index(direction, n):
                return direction, n, False
            if index == mapping_index(direction, n):
                return direction, n, True
    return None


PDO_INDICES = frozenset(i for d in Direction for n in range(1, PDO_COUNT + 1)
                        for i in (comm_index(d, n), mapping_index(d, n)))


@dataclass(slots=True)
class RuntimePdo:
    """A valid PDO as it runs: COB-ID, transmission type, layout; ``last`` = data last sent (TPDO)."""

    direction: Direction
    number: int
    cob_id: int
    transmission: int
    layout: PdoLayout
    last: bytes | None = None
    syncs: int = 0
    # made once per view (every SYNC packs and every RPDO unpacks): the mapped values of the dictionary, in order
    pick: Callable[[Mapping[tuple[int, int], int]], tuple[Any, ...]] = field(init=False, repr=False, compare=False)
    synchronous: bool = field(init=False, repr=False, compare=False)  # type 0–240: acts on (or answers) a SYNC
    size: int = field(init=False, repr=False, compare=False)  # bytes (the DLC it needs)

    def __post_init__(self) -> None:
        keys = self.layout.keys
        if len(keys) == 1:  # itemgetter of one key gives the value, not a 1-tuple
            key = keys[0]
            self.pick = lambda values: (values[key],)
        else:
            self.pick = operator.itemgetter(*keys) if keys else (lambda values: ())
        self.synchronous = self.transmission <= SYNC_MAX
        self.size = self.layout.struct.size

    def pack(self, values: Mapping[tuple[int, int], int]) -> bytes:
        """The PDO's data from the dictionary ``values``."""
        return self.layout.struct.pack(*self.pick(values))


class _View(NamedTuple):
    rx: dict[int, RuntimePdo]  # by COB-ID
    sync_tx: tuple[RuntimePdo, ...]
    event_tx: tuple[RuntimePdo, ...]


class PdoTable:
    """The drive's PDO objects in its ``values``; :meth:`check_write` vetoes, :meth:`runtime` is the live view."""

    def __init__(self, entries: Mapping[tuple[int, int], ObjectEntry], values: dict[tuple[int, int], int]) -> None:
        self.entries = entries
        self.values = values
        self._types: dict[tuple[int, int], DataType] = {
            k: e.dtype for k, e in entries.items() if e.pdo_mappable and not e.dtype.is_string}
        self._writable = frozenset(k for k, e in entries.items() if e.access in (Access.RW, Access.WO))
        self._view: _View | None = None

    def invalidate(self) -> None:
        """The PDO objects changed (a write, a reset): rebuild the runtime view when next asked."""
        self._view = None

    def write(self, entry: ObjectEntry, value: int, operational: bool) -> SdoAbort | None:
        """An SDO write of ``value`` to the PDO object ``entry``: refused while the node is operational (its PDOs
        change in pre-operational only), else :meth:`check_write`'s veto or, taken, the runtime view rebuilt."""
        if operational:
            return SdoAbort.DEVICE_STATE
        veto = self.check_write(entry, value)
        if veto is None:
            self.invalidate()
        return veto

    def check_write(self, entry: ObjectEntry, value: int) -> SdoAbort | None:
        """The abort code for writing ``value`` to the PDO object ``entry``, or None (see the module docstring)."""
        where = _pdo_of(entry.index)
        assert where is not None
        direction, n, is_mapping = where
        cob = self.values[(comm_index(direction, n), 1)]
        valid = not cob & PDO_INVALID
        if not is_mapping:
            if entry.subindex == 1:
                if value & _EXTENDED or not value & 0x7FF:
                    return SdoAbort.OUT_OF_RANGE
                if valid and not value & PDO_INVALID and value & 0x7FF != cob & 0x7FF:
                    return SdoAbort.OUT_OF_RANGE  # the COB-ID of a valid PDO may not change
            elif entry.subindex == 2 and SYNC_MAX < value < 0xFE:
                return SdoAbort.OUT_OF_RANGE
            return None
        index = mapping_index(direction, n)
        if entry.subindex == 0:
            if valid and value != self.values[(index, 0)]:
                return SdoAbort.INCOMPATIBLE  # CiA 301: make the PDO invalid before changing its mapping
            bits = 0
            for i in range(1, value + 1):
                e = self.values[(index, i)]
                if not e or self._mapping_abort(direction, e) is not None:
                    return SdoAbort.NOT_MAPPABLE
                bits += e & 0xFF
            return SdoAbort.PDO_TOO_LONG if bits > 64 else None
        if self.values[(index, 0)] != 0:
            return SdoAbort.INCOMPATIBLE  # CiA 301: set the count to 0 before changing the entries
        return None if value == 0 else self._mapping_abort(direction, value)

    def _mapping_abort(self, direction: Direction, entry: int) -> SdoAbort | None:
        key, bits = (entry >> 16, (entry >> 8) & 0xFF), entry & 0xFF
        dtype = self._types.get(key)
        if dtype is None:
            return SdoAbort.NO_OBJECT if key[0] not in {i for i, _ in self.entries} else SdoAbort.NOT_MAPPABLE
        if 8 * dtype.size != bits or (direction is Direction.RX and key not in self._writable):
            return SdoAbort.NOT_MAPPABLE
        return None

    def runtime(self) -> _View:
        """The valid PDOs (rebuilt after a change of the PDO objects): the hot path reads only this."""
        if self._view is None:
            rx: dict[int, RuntimePdo] = {}
            sync_tx: list[RuntimePdo] = []
            event_tx: list[RuntimePdo] = []
            for direction in Direction:
                for n in range(1, PDO_COUNT + 1):
                    cob = self.values.get((comm_index(direction, n), 1))
                    if cob is None or cob & PDO_INVALID:  # a node without this PDO (the accelerometer has TPDO1 only)
                        continue
                    index = mapping_index(direction, n)
                    count = min(self.values[(index, 0)], MAX_MAPPED)
                    layout = layout_of([self.values[(index, i)] for i in range(1, count + 1)], self._types)
                    pdo = RuntimePdo(direction, n, cob & 0x7FF, self.values[(comm_index(direction, n), 2)], layout)
                    if direction is Direction.RX:
                        rx.setdefault(pdo.cob_id, pdo)
                    else:
                        (sync_tx if pdo.synchronous else event_tx).append(pdo)
            self._view = _View(rx, tuple(sync_tx), tuple(event_tx))
        return self._view

    def rpdo(self, cob_id: int) -> RuntimePdo | None:
        """The valid RPDO received on ``cob_id``, if any."""
        view = self._view if self._view is not None else self.runtime()
        return view.rx.get(cob_id)

    def sync_frames(self) -> list[Frame]:
        """The synchronous TPDOs due at this SYNC (type n: every n-th; type 0: when the data changed)."""
        frames = []
        view = self._view if self._view is not None else self.runtime()
        values = self.values
        for pdo in view.sync_tx:
            data = pdo.pack(values)
            transmission = pdo.transmission
            if transmission == 0:
                if data == pdo.last:
                    continue
            elif transmission > 1:
                pdo.syncs += 1
                if pdo.syncs % transmission:
                    continue
            pdo.last = data
            frames.append(Frame(pdo.cob_id, data))
        return frames

    def event_frames(self) -> list[Frame]:
        """The event-driven TPDOs (0xFE/0xFF) whose data changed since they were last sent."""
        frames = []
        for pdo in self.runtime().event_tx:
            data = pdo.pack(self.values)
            if data != pdo.last:
                pdo.last = data
                frames.append(Frame(pdo.cob_id, data))
        return frames

    def forget_sent(self) -> None:
        """Entering NMT operational: every event-driven TPDO sends its data once."""
        for pdo in self.runtime().event_tx:
            pdo.last = None
