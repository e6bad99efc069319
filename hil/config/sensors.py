"""``sensors``: the nodes on the bus besides the two drives (an accelerometer on the link), parsed into
:class:`drivers.sensor_codec.SensorsConfig`.

Example (``configs/accelerometer.yaml``)::

    sensors:
      accelerometer:
        node_id: 3                    # default 3
        measures: tangential          # a_t at radius r on the link, ω̇l = a_t / r; or angular (ω̇l itself, rad/s^2)
        radius: 0.1 m                 # tangential only
        direction: 1                  # the sensor's axis against the link's positive rotation
        scale: 1 ug                   # per count of the i32 in its TPDO
        range: 16 g                   # saturation
        resolution: 0.48828125 mg     # converter step (16 bits over ±16 g)
        noise_density: 100 ug/rtHz    # white, behind the low-pass: σ = n_d √(π f_b / 2) per sample
        bias: 0 mg
        bandwidth: 1 kHz              # first-order low-pass, -3 dB
        vendor_id: 0x00000F1E         # optional: 0x1018:01 checked at bring-up
        product_code: 0x00000404      # optional: 0x1018:02

Accelerations are in g (standard gravity, 9.80665 m/s²), mg, ug, m/s^2 for a tangential sensor, rad/s^2 for an
angular one (:func:`drivers.units.parse_sensor_quantity`).
"""

from __future__ import annotations

import math

from drivers.sensor_codec import AccelerometerConfig, AccelMeasures, SensorsConfig
from drivers.settings import DrivesConfig
from drivers.units import INT32_MAX, lowpass_noise_std, parse_sensor_quantity
from hil.config.section import Section
from observer.discrete.measured import inverse_noise_std

_UNITS = {AccelMeasures.TANGENTIAL: ("linear_acceleration", "g, mg, ug or m/s^2"),
          AccelMeasures.ANGULAR: ("acceleration", "rad/s^2")}


def _accel(s: Section, name: str, measures: AccelMeasures, default: str | None = None, *, density: bool = False,
           positive: bool = False, nonneg: bool = False) -> float:
    value = s.raw(name, ... if default is None else default)
    dim, spelled = _UNITS[measures]
    if density:
        dim, spelled = dim + "_density", spelled.replace(", ", "/rtHz, ").replace(" or ", "/rtHz or ") + "/rtHz"
    try:
        si, got = parse_sensor_quantity(value)
    except ValueError as exc:
        s.fail(s.key(name), str(exc))
    if got != dim:
        s.fail(s.key(name), f"unit of {value!r} is a {got}, expected a {dim} ({spelled}) for a "
                            f"{measures.name.lower()} accelerometer")
    if positive and not si > 0:
        s.fail(s.key(name), f"must be > 0, got {value!r}")
    if nonneg and si < 0:
        s.fail(s.key(name), f"must be >= 0, got {value!r}")
    return si


def _optional_id(s: Section, name: str) -> int | None:
    value = s.raw(name, None)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFFFFFF:
        s.fail(s.key(name), f"expected an unsigned 32-bit integer, got {value!r}")
    return value


def parse_accelerometer(s: Section, drives: DrivesConfig) -> AccelerometerConfig:
    measures = s.choice("measures", AccelMeasures)
    if measures is AccelMeasures.TANGENTIAL:
        radius = s.quantity("radius", "length", positive=True)
    elif s.has("radius"):
        s.fail(s.key("radius"), "an angular accelerometer has no radius (measures: angular)")
    else:
        radius = 1.0
    a = AccelerometerConfig(
        node_id=s.integer("node_id", default=3, lo=1, hi=127),
        measures=measures,
        radius=radius,
        direction=s.integer("direction", default=1),
        scale=_accel(s, "scale", measures, positive=True),
        range=_accel(s, "range", measures, positive=True),
        resolution=_accel(s, "resolution", measures, "0 m/s^2" if measures is AccelMeasures.TANGENTIAL
                          else "0 rad/s^2", nonneg=True),
        noise_density=_accel(s, "noise_density", measures, density=True, nonneg=True),
        bias=_accel(s, "bias", measures, "0 m/s^2" if measures is AccelMeasures.TANGENTIAL else "0 rad/s^2"),
        bandwidth=s.quantity("bandwidth", "frequency", positive=True),
        vendor_id=_optional_id(s, "vendor_id"),
        product_code=_optional_id(s, "product_code"),
    )
    if a.direction not in (1, -1):
        s.fail(s.key("direction"), f"must be 1 or -1, got {a.direction}")
    if a.node_id in (drives.motor.node_id, drives.load.node_id):
        s.fail(s.key("node_id"), f"{a.node_id} is a drive's node ID")
    if a.range / a.scale > INT32_MAX:
        s.fail(s.key("scale"), f"the range {a.range:g} is {a.range / a.scale:.4g} counts, beyond the i32 process value")
    if abs(a.bias) >= a.range:
        s.fail(s.key("bias"), "must lie inside the range")
    s.done()
    return a


def parse_sensors(s: Section, drives: DrivesConfig) -> SensorsConfig:
    """The ``sensors`` section (absent: no sensors)."""
    acc = parse_accelerometer(s.section("accelerometer"), drives) if s.has("accelerometer") else None
    s.done()
    return SensorsConfig(accelerometer=acc)


def angular(a: AccelerometerConfig, value: float) -> float:
    """A value in the sensor's unit (m/s² or rad/s²) as link angular acceleration [rad/s²] (|value| / r)."""
    return value / a.radius if a.measures is AccelMeasures.TANGENTIAL else value


def observer_noise_std(a: AccelerometerConfig, rate: float) -> tuple[float, float]:
    """(σ_y, σ_ā) [rad/s²]: the standard deviation of one sensor sample (:func:`drivers.units.lowpass_noise_std`)
    and of the observers' input ā after the exact inverse of the low-pass at ``rate`` [Hz]
    (:func:`observer.discrete.measured.inverse_noise_std`), the converter's rounding (q²/12, through the same
    inverse) included."""
    sigma_y = lowpass_noise_std(angular(a, a.noise_density), a.bandwidth)
    rho = math.exp(-1.0 / (rate * a.time_constant))
    q = angular(a, a.resolution)
    var_q = q * q / 12.0 * (1.0 + rho * rho) / (1.0 - rho) ** 2
    return sigma_y, math.sqrt(inverse_noise_std(sigma_y, rho) ** 2 + var_q)
