"""The cyclic frames of the two drives as a CAN database (DBC), generated from the object dictionary and node IDs.

One description, :func:`drive_frames`, serves three readers: ``hil export dbc`` renders it as a DBC file
(``configs/drive.dbc`` for ``configs/paper.yaml``) for cantools, SavvyCAN and the like; the run-log writer decodes
``/can/frames`` with it into ``/can/decoded/<frame name>`` (:class:`FrameDecoder`); and the tests check that
cantools, reading the DBC, decodes a run's candump export to the positions and torques of ``/hil/cycle``.

The frames: NMT (0x000), SYNC (0x080), and per drive the cycle's RPDO and TPDO (``drives.pdo``: by default RPDO1
at 0x200 + n and TPDO1 at 0x180 + n), heartbeat (0x700 + n) and EMCY (0x080 + n); SDO traffic is not described.
The PDO signals are the configured mapped objects (``drivers.od.MAPPABLE``) in mapping order, little-endian as
CANopen sends them; each is scaled to SI by the DBC rule

.. math:: v = r \\cdot \\mathrm{factor} + \\mathrm{offset},

position actual (0x6064): factor = sign·2π/resolution [rad/count], offset = the axis offset [rad] (velocity actual
0x606C likewise, without the offset, in rad/s);
target torque (0x6071) and torque actual (0x6077): factor = sign·τ_rated/1000 [N·m/‰] — exactly the conversions of
:class:`drivers.units.AxisScale`, so a decoded value equals the one the master logged (bit for bit where
resolution is a power of two, as in every shipped configuration: dividing by 2^k is exact). The rated torque is
the configured one; the master uses the drive's 0x6076 and warns when the two differ.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from drivers.codec import EmcyCode, FunctionCode, NmtCommand, NmtState, cob_id
from drivers.od import DataType, Direction, Mapped, Obj, default_cob_id
from drivers.settings import DrivesConfig, PdoConfig
from drivers.units import AxisScale

MASTER = "master"  # the DBC node that sends SYNC and the RPDOs
_SIGNED = (DataType.INTEGER8, DataType.INTEGER16, DataType.INTEGER32)
_TORQUE_OBJECTS = (Obj.TARGET_TORQUE, Obj.TORQUE_ACTUAL)


@dataclass(frozen=True, slots=True)
class Signal:
    """One DBC signal: ``length`` bits from bit ``start`` (little-endian), value = raw·factor + offset [unit]."""

    name: str
    start: int
    length: int
    signed: bool
    factor: float = 1.0
    offset: float = 0.0
    unit: str = ""
    comment: str = ""
    choices: tuple[tuple[int, str], ...] = ()

    @property
    def scaled(self) -> bool:
        return not (self.factor == 1.0 and self.offset == 0.0)

    def raw_range(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, (1 << self.length) - 1

    def value_range(self) -> tuple[float, float]:
        lo, hi = (r * self.factor + self.offset for r in self.raw_range())
        return min(lo, hi), max(lo, hi)


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """One DBC message: a frame of ``dlc`` bytes with identifier ``can_id`` from ``sender`` to ``receivers``."""

    name: str
    can_id: int
    dlc: int
    sender: str
    receivers: tuple[str, ...]
    signals: tuple[Signal, ...]
    comment: str
    cyclic: bool  # sent every cycle (SYNC, RPDO1, TPDO1), else on an event (heartbeat, EMCY)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (for a writer process); :meth:`from_dict` gives back an equal spec."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FrameSpec:
        signals = tuple(Signal(**{**s, "choices": tuple((int(v), str(n)) for v, n in s["choices"])})
                        for s in d["signals"])
        return cls(d["name"], d["can_id"], d["dlc"], d["sender"], tuple(d["receivers"]), signals, d["comment"],
                   d["cyclic"])


def _pdo_signals(objects: Sequence[Mapped], scale: AxisScale) -> tuple[Signal, ...]:
    """The mapped objects of one PDO as signals, in mapping order, in SI units where they have one."""
    out, bit = [], 0
    for obj in objects:
        bits = 8 * obj.dtype.size
        signed = obj.dtype in _SIGNED
        what = f"0x{obj.index:04X}:{obj.subindex:02X} {obj.name}"
        if obj.index in (Obj.POSITION_ACTUAL, Obj.VELOCITY_ACTUAL):
            offset = scale.offset if obj.index == Obj.POSITION_ACTUAL else 0.0
            unit = "rad" if obj.index == Obj.POSITION_ACTUAL else "rad/s"
            sig = Signal(obj.name, bit, bits, signed, scale.rad_per_count, offset, unit,
                         f"{what} [counts{'' if unit == 'rad' else '/s'}] in {unit}: sign*2*pi/{scale.resolution} "
                         f"per count{' + offset' if offset else ''}")
        elif obj.index in _TORQUE_OBJECTS:
            sig = Signal(obj.name, bit, bits, signed, scale.newton_metre_per_permille, 0.0, "N*m",
                         f"{what} [per mille of {scale.rated_torque:g} N*m rated] in N*m")
        elif obj.index == Obj.MAX_TORQUE:  # a magnitude: no direction
            sig = Signal(obj.name, bit, bits, signed, scale.rated_torque / 1000.0, 0.0, "N*m",
                         f"{what} [per mille of {scale.rated_torque:g} N*m rated] in N*m")
        else:
            sig = Signal(obj.name, bit, bits, signed, comment=what)
        out.append(sig)
        bit += bits
    return tuple(out)


def drive_frames(axes: Sequence[tuple[str, int, AxisScale]], pdo: PdoConfig | None = None) -> tuple[FrameSpec, ...]:
    """The frames of NMT, SYNC and of each axis ``(name, node ID, scale)``, in identifier order; the cyclic PDOs
    are ``pdo``'s (``drives.pdo``, default the CST mapping on PDO 1: which RPDO and TPDO, carrying which objects),
    at their predefined COB-IDs."""
    pdo = PdoConfig() if pdo is None else pdo
    drives = tuple(name for name, _n, _s in axes)
    frames = [FrameSpec("SYNC", int(FunctionCode.SYNC), 0, MASTER, drives, (), "SYNC: the drives sample and send "
                        f"TPDO{pdo.tpdo.number}", True),
              FrameSpec("NMT", int(FunctionCode.NMT), 2, MASTER, drives,
                        (Signal("command", 0, 8, False, comment="NMT command",
                                choices=tuple((int(c), c.name.lower()) for c in NmtCommand)),
                         Signal("node", 8, 8, False, comment="addressed node ID (0: all)")),
                        "NMT node control", False)]
    nmt = tuple((int(s), s.name.lower()) for s in NmtState)
    emcy = tuple((int(c), c.name.lower()) for c in EmcyCode)
    to_master = (MASTER,)
    rx, tx = pdo.rpdo, pdo.tpdo
    for name, node, scale in axes:
        rpdo, tpdo = _pdo_signals(rx.objects, scale), _pdo_signals(tx.objects, scale)
        frames += [
            FrameSpec(f"RPDO{rx.number}_{name}", default_cob_id(Direction.RX, rx.number, node),
                      sum(s.length for s in rpdo) // 8, MASTER, (name,), rpdo,
                      f"{name} drive (node {node}) RPDO{rx.number}, applied at the next SYNC", True),
            FrameSpec(f"TPDO{tx.number}_{name}", default_cob_id(Direction.TX, tx.number, node),
                      sum(s.length for s in tpdo) // 8, name, to_master, tpdo,
                      f"{name} drive (node {node}) TPDO{tx.number}, sampled at SYNC", True),
            FrameSpec(f"HEARTBEAT_{name}", cob_id(FunctionCode.HEARTBEAT, node), 1, name, to_master,
                      (Signal("nmt_state", 0, 7, False, comment="NMT state", choices=nmt),),
                      f"{name} drive (node {node}) heartbeat", False),
            FrameSpec(f"EMCY_{name}", cob_id(FunctionCode.EMCY, node), 8, name, to_master,
                      (Signal("error_code", 0, 16, False, comment="CiA 301/402 error code", choices=emcy),
                       Signal("error_register", 16, 8, False, comment="0x1001 error register"),
                       Signal("manufacturer", 24, 40, False, comment="manufacturer-specific bytes")),
                      f"{name} drive (node {node}) emergency", False),
        ]
    return tuple(sorted(frames, key=lambda f: f.can_id))


def config_frames(drives: DrivesConfig, resolution: int) -> tuple[FrameSpec, ...]:
    """:func:`drive_frames` of a configuration's two drives (the configured rated torques)."""
    return drive_frames([(name, d.node_id, AxisScale.of_drive(resolution, d))
                         for name, d in (("motor", drives.motor), ("load", drives.load))], drives.pdo)


def _number(x: float) -> str:
    """A float as the DBC text that reads back as the same double."""
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return repr(float(x))


def _quote(text: str) -> str:
    return text.replace('"', "'")


def render_dbc(frames: Sequence[FrameSpec], title: str) -> str:
    """The DBC text of ``frames`` (Vector DBC syntax, as cantools reads and writes it)."""
    nodes = [MASTER]
    for f in frames:
        nodes += [n for n in (f.sender, *f.receivers) if n not in nodes]
    out = [f'VERSION "{_quote(title)}"', "", "NS_ :", "\tCM_", "\tVAL_", "", "BS_:", "", f"BU_: {' '.join(nodes)}", ""]
    for f in frames:
        out.append(f"BO_ {f.can_id} {f.name}: {f.dlc} {f.sender}")
        receivers = ",".join(f.receivers) or "Vector__XXX"
        for s in f.signals:
            lo, hi = s.value_range()
            out.append(f" SG_ {s.name} : {s.start}|{s.length}@1{'-' if s.signed else '+'} "
                       f"({_number(s.factor)},{_number(s.offset)}) [{_number(lo)}|{_number(hi)}] \"{s.unit}\" "
                       f"{receivers}")
        out.append("")
    for f in frames:
        out.append(f'CM_ BO_ {f.can_id} "{_quote(f.comment)}";')
        out += [f'CM_ SG_ {f.can_id} {s.name} "{_quote(s.comment)}";' for s in f.signals if s.comment]
    for f in frames:
        for s in f.signals:
            if s.choices:
                out.append(f"VAL_ {f.can_id} {s.name} " + " ".join(f'{v} "{n}"' for v, n in s.choices) + " ;")
    return "\n".join(out) + "\n"


class FrameValues:
    r"""The signal values of one frame's data, in the order of its signals (:attr:`names`).

    Each signal is ``length`` bits from bit ``start`` of the data read as one little-endian integer p, two's
    complement when signed, then scaled when it has a factor or offset:

    .. math:: r = \lfloor p / 2^{\mathrm{start}} \rfloor \bmod 2^{\mathrm{length}},\qquad
              r \leftarrow r - 2^{\mathrm{length}} \ \text{if signed and}\ r \ge 2^{\mathrm{length}-1},\qquad
              v = r \cdot \mathrm{factor} + \mathrm{offset}\ \text{(else the int } r\text{)}

    The masks and sign bits are made once per frame: the run-log writer decodes four frames a cycle.
    """

    __slots__ = ("_signals", "names")

    def __init__(self, spec: FrameSpec) -> None:
        self.names = tuple(sg.name for sg in spec.signals)
        self._signals = tuple((sg.start, (1 << sg.length) - 1, (1 << (sg.length - 1)) if sg.signed else 0,
                               1 << sg.length, sg.factor, sg.offset, sg.scaled) for sg in spec.signals)

    def __call__(self, data: bytes) -> tuple[float | int, ...]:
        payload = int.from_bytes(data, "little")
        out: list[float | int] = []
        for start, mask, sign_bit, span, factor, offset, scaled in self._signals:
            raw = (payload >> start) & mask
            if sign_bit and raw & sign_bit:
                raw -= span
            out.append(raw * factor + offset if scaled else raw)
        return tuple(out)


class FrameDecoder:
    """Frames by identifier → their signals in SI units (what cantools gives for the DBC of the same frames)."""

    __slots__ = ("_by_id",)

    def __init__(self, frames: Sequence[FrameSpec]) -> None:
        self._by_id: Mapping[int, tuple[FrameSpec, FrameValues]] = {f.can_id: (f, FrameValues(f)) for f in frames}

    def decode(self, can_id: int, data: bytes) -> tuple[FrameSpec, dict[str, float | int]] | None:
        """The frame's spec and signal values; None for an identifier not described or a DLC that does not fit."""
        found = self._by_id.get(can_id)
        if found is None or len(data) != found[0].dlc:
            return None
        spec, values = found
        return spec, dict(zip(values.names, values(data), strict=True))
