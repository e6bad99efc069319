"""The master's side of the accelerometer node: bring-up (identity, PDO configuration, heartbeat) and its TPDO
in every cycle (:class:`SensorReceiver`, driven by :class:`drivers.cycle.CycleCollector`).

Bring-up, with the node in NMT *pre-operational* (the drives' sequence where it applies, :mod:`drivers.bringup`):

1. identity: device type 0x1000 and 0x1018:01–04 are read (into the run's events); ``vendor_id`` /
   ``product_code``, when configured, must match;
2. TPDO1 = AI process value 0x9130:01 (i32) + AI status 0x6150:01 (u8), every SYNC, by the drives' PDO code
   (:func:`drivers.pdo.configure` on :data:`drivers.sensor_codec.SENSOR_PDOS`: the CiA 301 procedure, every other
   valid PDO disabled, read back);
3. heartbeat producer time 0x1017 (the drives' ``drives.heartbeat``), consumed like a drive's.

In the cyclic phase the sensor's TPDO1 is collected in the same window as the drives' TPDOs; a sample flagged
*not valid* (AI status bit 0) counts as missing, one flagged overload is used (the value is the range) and counted.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from drivers import pdo
from drivers.codec import FunctionCode, cob_id
from drivers.errors import DriveError
from drivers.od import U16, U32, Obj
from drivers.sdo_client import SdoClient
from drivers.sensor_codec import SENSOR_PDOS, SENSOR_TPDO1_FORMAT, AccelerometerConfig, AiStatus
from drivers.units import seconds_to_ms


@dataclass(frozen=True, slots=True)
class SensorIdentity:
    node: int
    device_type: int
    vendor_id: int
    product_code: int
    revision: int
    serial: int

    def describe(self) -> str:
        return (f"node {self.node}: accelerometer, device type 0x{self.device_type:08X}, vendor 0x{self.vendor_id:08X}"
                f", product 0x{self.product_code:08X}, revision 0x{self.revision:08X}, serial {self.serial}")


def read_identity(sdo: SdoClient) -> SensorIdentity:
    """0x1000 and 0x1018:01–04 (all mandatory for this node)."""
    return SensorIdentity(sdo.node, sdo.read(Obj.DEVICE_TYPE, 0, U32),
                          *(sdo.read(Obj.IDENTITY, i, U32) for i in range(1, 5)))


def check_identity(ident: SensorIdentity, cfg: AccelerometerConfig) -> str | None:
    """What is wrong with this node as the configured accelerometer (``vendor_id`` / ``product_code``), or None."""
    for name, want, seen in (("vendor ID 0x1018:01", cfg.vendor_id, ident.vendor_id),
                             ("product code 0x1018:02", cfg.product_code, ident.product_code)):
        if want is not None and want != seen:
            return (f"node {ident.node}: {name} is 0x{seen:08X}, configured 0x{want:08X} "
                    "(sensors.accelerometer: is this the accelerometer?)")
    return None


def configure(sdo: SdoClient, cfg: AccelerometerConfig, heartbeat: float) -> tuple[SensorIdentity, list[str]]:
    """Bring-up steps 1–3 of one accelerometer (module docstring); the node must be pre-operational. Returns its
    identity and what the PDO step did, in words (:func:`drivers.pdo.configure`)."""
    ident = read_identity(sdo)
    problem = check_identity(ident, cfg)
    if problem is not None:
        raise DriveError(problem)
    _writes, lines = pdo.configure(sdo, SENSOR_PDOS)
    sdo.write(Obj.HEARTBEAT_TIME, 0, U16, seconds_to_ms(heartbeat))
    return ident, lines


@dataclass(frozen=True, slots=True)
class SensorSample:
    """The accelerometer's TPDO of one cycle; ``missing`` also when the sensor flagged it not valid."""

    counts: int  # AI process value [counts of the configured scale]
    status: AiStatus
    rx_time_ns: int
    missing: bool
    late: bool
    duplicate: bool


class Reception(enum.IntEnum):
    """What became of one TPDO1 frame of the sensor (:meth:`SensorReceiver.accept`)."""

    TAKEN = 0
    LATE = 1
    DUPLICATE = 2
    WRONG_DLC = 3


class SensorReceiver:
    """Receive state of the accelerometer's TPDO1 within one cycle (see :mod:`drivers.cycle` for the flags)."""

    __slots__ = ("_t", "counts", "data", "duplicate", "got", "late", "node", "overloads", "rx_ns", "stamp", "status",
                 "tpdo_id", "valid")

    def __init__(self, node: int) -> None:
        self.node = node
        self.tpdo_id = cob_id(FunctionCode.TPDO1, node)
        self.counts = self.rx_ns = self._t = 0
        self.status = AiStatus.NOT_VALID
        self.got = self.valid = self.late = self.duplicate = False  # got: answered this SYNC (valid or not)
        self.data = b""  # this cycle's TPDO, decoded once the window is closed (:meth:`take`)
        self.stamp = 0.0  # its bus timestamp [s]
        self.overloads = 0  # samples the range clipped, since bring-up

    def accept(self, data: bytes | bytearray, t_ns: int, in_window: bool, stamp: float) -> Reception:
        """Take one TPDO1 frame (``in_window``: it belongs to this cycle's SYNC, :mod:`drivers.cycle` decides);
        anything but TAKEN is for the caller to count."""
        if len(data) != SENSOR_TPDO1_FORMAT.size:
            return Reception.WRONG_DLC
        if not in_window:
            self.late = True
            return Reception.LATE
        if self.got:
            self.duplicate = True
            return Reception.DUPLICATE
        self.got = True
        self.data = bytes(data)
        self.stamp = stamp
        self._t = t_ns
        return Reception.TAKEN

    def drop_before(self, stamp: float) -> bool:
        """The SYNC's echo, stamped ``stamp``, came after the TPDO taken: that was an earlier SYNC's (late)."""
        if self.got and self.stamp < stamp:
            self.got = False
            self.late = True
            return True
        return False

    def take(self) -> None:
        """The window is closed: decode the TPDO accepted for this cycle (a not-valid one counts as missing)."""
        self.valid = False
        if not self.got:
            return
        counts, status = SENSOR_TPDO1_FORMAT.unpack(self.data)
        self.status = AiStatus(status & 0x07)
        self.valid = not self.status & AiStatus.NOT_VALID
        if self.valid:
            self.counts = counts
            self.rx_ns = self._t
            if self.status & (AiStatus.POSITIVE_OVERLOAD | AiStatus.NEGATIVE_OVERLOAD):
                self.overloads += 1

    def sample(self) -> SensorSample:
        return SensorSample(self.counts, self.status, self.rx_ns, not self.valid, self.late, self.duplicate)
