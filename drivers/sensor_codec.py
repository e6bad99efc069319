"""The accelerometer node: its settings, object dictionary and TPDO, shared by the master and the emulated sensor.

A CiA 301 device with the analogue-input objects of CiA 404 (measuring devices): the acceleration is
``AI process value`` 0x9130:01 (INTEGER32, in counts of the configured scale) and its ``AI status`` 0x6150:01
(UNSIGNED8: bit 0 not valid, bit 1 positive overload, bit 2 negative overload). The master maps both into TPDO1
(5 bytes, transmission type 1: every SYNC) by the drives' PDO code (:mod:`drivers.pdo`: the CiA 301 procedure,
:data:`SENSOR_PDOS`); the emulated node checks those writes with the drives' rules too (:mod:`sim_plant.pdo`). Its
factory default is a real device's: TPDO1 holds the process value only and is asynchronous (type 0xFF, not sent on
SYNC), there are no other PDOs, the heartbeat is off.

Scale, range, resolution, noise and bandwidth are properties of the sensor that no vendor-neutral object
describes: they are configured (``sensors.accelerometer``), not read from the device.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from drivers.codec import Frame, FunctionCode, cob_id
from drivers.od import (
    I32,
    SENSOR_MAPPABLE,
    TRANSMISSION_ASYNC,
    U8,
    Access,
    Direction,
    Obj,
    ObjectEntry,
    PdoDefault,
    node_entries,
    pdo_entries,
)
from drivers.settings import NodePdos, PdoMapping, PdoSetup


class AccelMeasures(enum.IntEnum):
    """What the sensor measures: tangential acceleration a_t at a radius r (ω̇l = a_t/r), or ω̇l itself."""

    TANGENTIAL = 0
    ANGULAR = 1


@dataclass(frozen=True, slots=True)
class AccelerometerConfig:
    """``sensors.accelerometer`` in SI units; every acceleration in the sensor's own unit (m/s² for a tangential
    sensor, rad/s² for an angular one).

    The noise is white of one-sided density ``noise_density`` [unit/√Hz] behind the sensor's first-order low-pass
    of -3 dB ``bandwidth`` [Hz] (its standard deviation per sample: :func:`drivers.units.lowpass_noise_std`).
    """

    node_id: int
    measures: AccelMeasures
    radius: float  # m, tangential only (1.0 for an angular sensor)
    direction: int  # +1 or -1: the sensor's positive axis against the link's positive rotation
    scale: float  # unit per count of the i32 process value
    range: float  # unit, |a| is saturated here (the status byte says so)
    resolution: float  # unit, the quantisation step of the sensor's converter
    noise_density: float  # unit/√Hz
    bias: float  # unit
    bandwidth: float  # Hz, first-order low-pass
    vendor_id: int | None = None  # 0x1018:01 checked at bring-up when given
    product_code: int | None = None  # 0x1018:02 checked at bring-up when given

    @property
    def time_constant(self) -> float:
        """T = 1/(2π f_b) [s] of the low-pass."""
        return 1.0 / (2.0 * math.pi * self.bandwidth)


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """``sensors``: the nodes on the bus besides the two drives."""

    accelerometer: AccelerometerConfig | None = None


class AiStatus(enum.IntFlag):
    """CiA 404 AI status 0x6150."""

    OK = 0
    NOT_VALID = 0x01
    POSITIVE_OVERLOAD = 0x02
    NEGATIVE_OVERLOAD = 0x04


_PV, _STATUS = SENSOR_MAPPABLE["ai_process_value"], SENSOR_MAPPABLE["ai_status"]
AI_PV, AI_STATUS = _PV.entry, _STATUS.entry  # mapping values
SENSOR_TPDO1 = PdoMapping(1, (_PV, _STATUS))  # what the master configures
FACTORY_TPDO1_MAPPING = (AI_PV,)  # what the emulated node has after power-on
SENSOR_TPDO1_FORMAT = struct.Struct("<iB")  # AI PV i32 [counts], AI status u8


SENSOR_PDOS = NodePdos({(Direction.TX, 1): SENSOR_TPDO1}, PdoSetup.CONFIGURE, "sensors.accelerometer")

VENDOR_ID = 0x00000F1E  # the emulator's own (drivers.od); not a registered CiA vendor ID
PRODUCT_CODE = 0x00000404
DEVICE_TYPE_MEASURING = 0x00020194  # CiA 404 (0x0194); the upper word: an analogue input (the emulator's choice)


@dataclass(frozen=True, slots=True)
class SensorTpdo:
    value: int  # counts
    status: AiStatus


def make_sensor_tpdo(node: int, value: int, status: int) -> Frame:
    """TPDO1 of the accelerometer in the configured mapping (:data:`SENSOR_TPDO1_MAPPING`)."""
    return Frame(cob_id(FunctionCode.TPDO1, node), SENSOR_TPDO1_FORMAT.pack(value, status))


def parse_sensor_tpdo(data: bytes) -> SensorTpdo:
    if len(data) != SENSOR_TPDO1_FORMAT.size:
        raise ValueError(f"accelerometer TPDO1 must have {SENSOR_TPDO1_FORMAT.size} bytes, got {len(data)}")
    value, status = SENSOR_TPDO1_FORMAT.unpack(data)
    return SensorTpdo(value, AiStatus(status & 0x07))


def build_sensor_dictionary() -> dict[tuple[int, int], ObjectEntry]:
    """The accelerometer's object dictionary with its factory defaults (TPDO1 only: :func:`drivers.od.pdo_entries`)."""
    entries = [
        *node_entries(DEVICE_TYPE_MEASURING, VENDOR_ID, PRODUCT_CODE),
        *pdo_entries((), (PdoDefault(True, TRANSMISSION_ASYNC, FACTORY_TPDO1_MAPPING),)),
        ObjectEntry(Obj.AI_STATUS, 0, "AI status number of entries", U8, Access.CONST, 1),
        ObjectEntry(Obj.AI_STATUS, 1, "AI status 1", U8, Access.RO, 0, pdo_mappable=True),
        ObjectEntry(Obj.AI_PROCESS_VALUE, 0, "AI process value number of entries", U8, Access.CONST, 1),
        ObjectEntry(Obj.AI_PROCESS_VALUE, 1, "AI process value 1", I32, Access.RO, 0, pdo_mappable=True),
    ]
    return {(e.index, e.subindex): e for e in entries}
