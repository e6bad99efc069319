"""Bus and drive settings (frozen, SI units), built by the configuration loader ``hil.config``.

They live in ``drivers`` so that the master depends on nothing in ``hil``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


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
