"""Every unit conversion of the project, in one place.

Config strings → SI (``parse_quantity``), encoder counts ↔ rad, torque N·m ↔ per mille of rated torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

TWO_PI = 2.0 * math.pi
INT32_SPAN = 1 << 32
INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1

# Each accepted unit spelling → (dimension, factor to SI). Dimensions are plain names so that a config key can
# say which one it expects.
UNITS: dict[str, tuple[str, float]] = {
    "kg*m^2": ("inertia", 1.0),
    "g*cm^2": ("inertia", 1e-7),
    "N*m*s/rad": ("damping", 1.0),
    "N*m/rad": ("stiffness", 1.0),
    "N*m/rad^3": ("cubic_stiffness", 1.0),
    "N*m": ("torque", 1.0),
    "mN*m": ("torque", 1e-3),
    "rad": ("angle", 1.0),
    "mrad": ("angle", 1e-3),
    "urad": ("angle", 1e-6),
    "deg": ("angle", math.pi / 180.0),
    "arcmin": ("angle", math.pi / (180.0 * 60.0)),
    "arcsec": ("angle", math.pi / (180.0 * 3600.0)),
    "rev": ("angle", TWO_PI),
    "s/rad": ("inverse_speed", 1.0),
    "rad/s": ("speed", 1.0),
    "rad/s^2": ("acceleration", 1.0),
    "Hz": ("frequency", 1.0),
    "kHz": ("frequency", 1e3),
    "s": ("time", 1.0),
    "ms": ("time", 1e-3),
    "us": ("time", 1e-6),
    "bit/s": ("bitrate", 1.0),
    "kbit/s": ("bitrate", 1e3),
    "Mbit/s": ("bitrate", 1e6),
    "counts/rev": ("resolution", 1.0),
    "counts": ("counts", 1.0),
    "cycles": ("cycles", 1.0),
    "permille": ("permille", 1.0),
    "1": ("dimensionless", 1.0),
    "1/s": ("rate", 1.0),
    "1/s^2": ("rate2", 1.0),
    "N*m/rad/s": ("damping", 1.0),
    "N*m/(rad*s)": ("integral_gain", 1.0),
}


ARCSEC_PER_RAD = 1.0 / UNITS["arcsec"][1]


def counts_per_rad(resolution: int) -> float:
    """Encoder counts per radian for ``resolution`` counts per revolution (to report errors in counts)."""
    return resolution / TWO_PI


def parse_quantity(text: object) -> tuple[float, str]:
    """Split ``"600 N*m*s/rad"`` into (value in SI, dimension).

    Raises
    ------
    ValueError
        With a short reason (the caller adds key and file).
    """
    if isinstance(text, bool) or not isinstance(text, str):
        raise ValueError(f"expected a value with a unit such as '1.5 N*m', got {text!r}")
    parts = text.split()
    if len(parts) != 2:
        raise ValueError(f"expected '<number> <unit>', got {text!r}")
    try:
        value = float(parts[0])
    except ValueError:
        raise ValueError(f"{parts[0]!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{parts[0]!r} is not finite")
    unit = parts[1]
    if unit not in UNITS:
        raise ValueError(f"unknown unit {unit!r}")
    dim, factor = UNITS[unit]
    return value * factor, dim


def wrap_int32(value: int) -> int:
    """Wrap an integer into the int32 range, as a drive's position counter does."""
    return (value - INT32_MIN) % INT32_SPAN + INT32_MIN


@dataclass(frozen=True, slots=True)
class AxisScale:
    """Conversion between a drive's integer units and SI for one axis.

    θ = sign·2π·counts/resolution + offset;  τ_drive = sign·τ;  ‰ = 1000·τ_drive/τ_rated.
    """

    resolution: int  # counts per revolution
    rated_torque: float  # N m (0x6076 is in mN m)
    torque_limit: float  # N m, |τ| is saturated here
    sign: int = 1
    offset: float = 0.0  # rad

    def counts_to_rad(self, counts: int) -> float:
        return self.sign * TWO_PI * counts / self.resolution + self.offset

    def counts_to_rad_array(self, counts: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """:meth:`counts_to_rad` of every element, the same operations in the same order (bit-identical)."""
        return self.sign * TWO_PI * counts.astype(np.float64) / self.resolution + self.offset

    def rad_to_counts(self, theta: float) -> int:
        """Nearest count of θ, *not* wrapped (see :func:`wrap_int32`)."""
        return round((theta - self.offset) * self.sign * self.resolution / TWO_PI)

    def torque_to_permille(self, tau: float) -> int:
        limit = min(self.torque_limit, 32.767 * self.rated_torque)
        t = max(-limit, min(limit, tau))
        return round(1000.0 * self.sign * t / self.rated_torque)

    def permille_to_torque(self, permille: int) -> float:
        return self.sign * permille * self.rated_torque / 1000.0

    def speed_to_counts(self, omega: float) -> int:
        """Speed [rad/s] → nearest counts/s in the drive's direction (0x606C), offset-free."""
        return round(omega * self.sign * self.resolution / TWO_PI)


class CountUnwrapper:
    """Unwraps an int32 counter into an unbounded integer: a run across the wrap point is seamless.

    Assumes less than half the int32 span between two samples.
    """

    __slots__ = ("_last", "_total")

    def __init__(self) -> None:
        self._last: int | None = None
        self._total = 0

    def reset(self) -> None:
        self._last = None
        self._total = 0

    def __call__(self, raw: int) -> int:
        if self._last is None:
            self._total = raw
        else:
            self._total += wrap_int32(raw - self._last)
        self._last = raw
        return self._total


def newton_metre_to_mnm(tau: float) -> int:
    """N·m → whole mN·m (object 0x6076, rated torque)."""
    return round(tau * 1000.0)


def mnm_to_newton_metre(mnm: int) -> float:
    """mN·m (object 0x6076) → N·m."""
    return mnm / 1000.0


def seconds_to_ms(seconds: float) -> int:
    """s → whole ms (object 0x1017, heartbeat producer time)."""
    return round(seconds * 1000.0)


def ms_to_ns(ms: int) -> int:
    """ms (object 0x1017) → ns of the monotonic clock."""
    return ms * 1_000_000


def torque_limit_permille(limit: float, rated: float) -> int:
    """A torque limit [N·m] as per mille of the rated torque (object 0x6072, u16), rounded down, ≤ 32767."""
    return min(32767, int(1000.0 * limit / rated + 1e-9))



def seconds_to_ns(t: float) -> int:
    """A duration in s → integer ns (the master's monotonic clock unit)."""
    return round(t * 1e9)
