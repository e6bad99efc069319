"""Bus and drive settings (frozen, SI units), built by the configuration loader ``hil.config``.

They live in ``drivers`` so that the master depends on nothing in ``hil``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass

from drivers.od import MAPPABLE, Direction, Mapped


class BusInterface(enum.StrEnum):
    """The python-can interfaces the service opens (the value is python-can's name for it)."""

    VIRTUAL = "virtual"  # one process
    UDP_MULTICAST = "udp_multicast"  # across processes on this machine (hop_limit 0)
    SOCKETCAN = "socketcan"  # a real or vcan interface


@dataclass(frozen=True, slots=True)
class BusConfig:
    interface: BusInterface
    channel: str
    bitrate: float  # bit/s
    port: int  # udp_multicast only; 0 = choose one per run


@dataclass(frozen=True, slots=True)
class DriveConfig:
    node_id: int
    rated_torque: float  # N m (object 0x6076)
    torque_limit: float  # N m (object 0x6072 is set from it)
    direction: int  # +1 or −1
    offset: float  # rad


class PdoSetup(enum.IntEnum):
    """``drives.pdo_setup``: what bring-up does with the PDOs of a drive."""

    CONFIGURE = 0  # write the configured mappings by SDO (CiA 301 procedure), disable every other PDO
    VERIFY = 1  # only read them and refuse a drive whose mapping differs (drives with a fixed mapping)


@dataclass(frozen=True, slots=True)
class PdoMapping:
    """One PDO of the cycle: its number (1–4) and the objects it carries, in order."""

    number: int
    objects: tuple[Mapped, ...]

    @property
    def entries(self) -> tuple[int, ...]:
        return tuple(m.entry for m in self.objects)

    def describe(self) -> str:
        return " + ".join(m.name for m in self.objects)


# What the loop needs in its one RPDO and one TPDO per drive (the TPDO may carry more, the RPDO nothing else).
RPDO_NEEDS = (MAPPABLE["controlword"], MAPPABLE["target_torque"])
TPDO_NEEDS = (MAPPABLE["statusword"], MAPPABLE["position_actual"], MAPPABLE["torque_actual"])


@dataclass(frozen=True, slots=True)
class PdoConfig:
    """``drives.pdo`` and ``drives.pdo_setup``; the default is the CST mapping of REFERENCE.md §2 on PDO 1."""

    rpdo: PdoMapping = PdoMapping(1, RPDO_NEEDS)
    tpdo: PdoMapping = PdoMapping(1, TPDO_NEEDS)
    setup: PdoSetup = PdoSetup.CONFIGURE

    def node_pdos(self) -> NodePdos:
        """What a drive must have: this RPDO and this TPDO."""
        return NodePdos({(Direction.RX, self.rpdo.number): self.rpdo, (Direction.TX, self.tpdo.number): self.tpdo},
                        self.setup, "drives.pdo")


@dataclass(frozen=True, slots=True)
class NodePdos:
    """The PDOs one node must have for the cycle (by (direction, number): what each maps), what bring-up may do to
    get them there, and the configuration key that asks for them (in messages); :mod:`drivers.pdo` plans on it.
    A drive's comes from ``drives.pdo`` (:meth:`PdoConfig.node_pdos`), the accelerometer's is fixed."""

    pdos: Mapping[tuple[Direction, int], PdoMapping]
    setup: PdoSetup
    key: str


@dataclass(frozen=True, slots=True)
class DrivesConfig:
    motor: DriveConfig
    load: DriveConfig
    heartbeat: float  # s, producer time written to 0x1017
    heartbeat_timeout: float  # s, consumer: silent longer than this → fault
    boot_timeout: float  # s
    sdo_timeout: float  # s
    state_timeout: float  # s per CiA 402 transition
    watchdog_cycles: int  # emulator RPDO watchdog
    pdo: PdoConfig = PdoConfig()  # frozen: one shared default is safe
    # s: a drive samples its encoder (and applies the RPDO it has) this long after the SYNC is on the wire; the
    # sample instants are the SYNC's wire time plus this
    sample_latency: float = 0.0
