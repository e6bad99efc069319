"""The link acceleration from an accelerometer (``observer.acceleration: accelerometer``): counts → ω̇l → ā.

Per cycle the sensor's TPDO gives y_k in counts of its scale; :class:`SensorInput` converts it to the link's
angular acceleration (:class:`drivers.units.AccelScale`: a_t/r for a tangential sensor) and inverts the sensor's
first-order low-pass exactly (:class:`observer.discrete.measured.LowPassInverse`), giving ā_k, the weighted mean of
ω̇l over [t_{k−1}, t_k] that the observers' link side takes (:mod:`observer.discrete.measured`). y_k is what
``/hil/cycle`` logs as ``acc_l``; the load encoder's second difference goes beside it (``acc_l_encoder``) and
the raw counts as ``counts_a``, which replay reads back.
"""

from __future__ import annotations

from drivers.sensor_codec import AccelerometerConfig, AccelMeasures
from drivers.units import STANDARD_GRAVITY, AccelScale
from hil.config import AccelFilter, Config
from hil.config.sensors import observer_noise_std
from observer.discrete.measured import LowPassInverse

# The extra /hil/cycle fields of a run on an accelerometer (integer counts, then the encoder's second difference).
SENSOR_FIELDS = ("counts_a", "acc_l_encoder")


def accel_scale(a: AccelerometerConfig) -> AccelScale:
    """counts → ω̇l [rad/s²] of the configured sensor."""
    return AccelScale(a.scale, a.radius if a.measures is AccelMeasures.TANGENTIAL else 1.0, a.direction)


class SensorInput:
    """counts_k → (y_k, ā_k) [rad/s²]; see the module docstring. One per pipeline (it keeps y_{k−1})."""

    __slots__ = ("_inv", "scale")

    def __init__(self, a: AccelerometerConfig, dt: float) -> None:
        self.scale = accel_scale(a)
        self._inv = LowPassInverse(dt, a.time_constant)

    def at(self, counts: int, h: float) -> tuple[float, float]:
        """(y_k, ā_k) [rad/s²] for the sample ``h`` [s] after the previous one."""
        y = self.scale.counts_to_angular(counts)
        return y, self._inv.at(y, h)


def make_sensor_input(cfg: Config) -> SensorInput | None:
    """The configured accelerometer input, None when y₂ comes from the load encoder."""
    a = cfg.sensors.accelerometer
    if cfg.observer.acceleration is AccelFilter.ACCELEROMETER and a is not None:
        return SensorInput(a, 1.0 / cfg.loop.rate)
    return None


def describe_source(cfg: Config) -> str:
    """Where y₂ came from, in one line (the run summary and the replay report say it)."""
    o, a = cfg.observer, cfg.sensors.accelerometer
    if o.acceleration is AccelFilter.ACCELEROMETER and a is not None:
        where = (f"tangential at r = {a.radius:g} m" if a.measures is AccelMeasures.TANGENTIAL else "angular")
        density = (f"{a.noise_density / (1e-6 * STANDARD_GRAVITY):.3g} ug/rtHz" if a.measures is AccelMeasures.TANGENTIAL
                   else f"{a.noise_density:.3g} rad/s^2/rtHz")
        sigma = observer_noise_std(a, cfg.loop.rate)[1]
        return (f"accelerometer (node {a.node_id}, {where}, {density}, {a.bandwidth:g} Hz "
                f"low-pass inverted, sigma {sigma:.3g} rad/s^2 per sample); the load encoder is only the reference")
    if o.acceleration is AccelFilter.LOWPASS:
        return (f"load encoder, second difference through a {o.lowpass_cutoff:g} Hz linear-phase FIR (its delay "
                "accounted for)")
    return "load encoder, second difference"
