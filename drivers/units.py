"""Every unit conversion of the project, in one place.

Config strings → SI (``parse_quantity``), encoder counts ↔ rad, torque N·m ↔ per mille of rated torque.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:  # only a type here: drivers.settings imports drivers.od, which imports this module
    from drivers.settings import DriveConfig

TWO_PI = 2.0 * math.pi
PERMILLE_MAX = 32767  # the largest |‰| of the torque objects 0x6071, 0x6072, 0x6077 (int16, u16 ≤ 32767)
PERMILLE_SPAN = PERMILLE_MAX / 1000.0  # 32.767: the largest |τ| a drive can express, in rated torques
INT32_SPAN = 1 << 32
INT32_MIN = -(1 << 31)
INT32_MAX = (1 << 31) - 1
STANDARD_GRAVITY = 9.80665  # m/s^2 per g (CGPM 1901)

# Base dimensions of a unit expression; the angle is one of them (N·m and N·m/rad must not be confused), and so
# are encoder counts, loop cycles and bits.
BASES = ("kg", "m", "s", "rad", "count", "cycle", "bit")
Exponents = tuple[int, int, int, int, int, int, int]

# The dimensions a config key can expect, by name (the name is what an error message says).
DIMENSIONS: dict[str, Exponents] = {
    "dimensionless": (0, 0, 0, 0, 0, 0, 0),
    "inertia": (1, 2, 0, 0, 0, 0, 0),
    "torque": (1, 2, -2, 0, 0, 0, 0),
    "stiffness": (1, 2, -2, -1, 0, 0, 0),
    "cubic_stiffness": (1, 2, -2, -3, 0, 0, 0),
    "damping": (1, 2, -1, -1, 0, 0, 0),  # N·m·s/rad
    "integral_gain": (1, 2, -3, -1, 0, 0, 0),  # N·m/(rad·s)
    "angle": (0, 0, 0, 1, 0, 0, 0),
    "speed": (0, 0, -1, 1, 0, 0, 0),
    "acceleration": (0, 0, -2, 1, 0, 0, 0),
    "inverse_speed": (0, 0, 1, -1, 0, 0, 0),
    "time": (0, 0, 1, 0, 0, 0, 0),
    "frequency": (0, 0, -1, 0, 0, 0, 0),  # Hz = 1/s, also the observer gains L1, L3
    "frequency^2": (0, 0, -2, 0, 0, 0, 0),  # 1/s^2: the observer gains L2, L4
    "bitrate": (0, 0, -1, 0, 0, 0, 1),
    "counts": (0, 0, 0, 0, 1, 0, 0),
    "resolution": (0, 0, 0, -1, 1, 0, 0),  # counts/rev
    "cycles": (0, 0, 0, 0, 0, 1, 0),
    "length": (0, 1, 0, 0, 0, 0, 0),  # an accelerometer's radius
    "linear_acceleration": (0, 1, -2, 0, 0, 0, 0),  # a tangential accelerometer's m/s^2
    "data size": (0, 0, 0, 0, 0, 0, 1),  # in bits (SI value); a byte is 8 of them
    "torque_rate": (1, 2, -3, 0, 0, 0, 0),  # N·m/s: a load-torque trapezoid's ramp
    "torque_rate^2": (1, 2, -4, 0, 0, 0, 0),  # N·m/s^2: its ramp's change
}
_NAMES = {e: n for n, e in DIMENSIONS.items()}


def _dim(**exp: int) -> Exponents:
    e = [exp.get(b, 0) for b in BASES]
    return (e[0], e[1], e[2], e[3], e[4], e[5], e[6])


_RAD = _dim(rad=1)
# Unit symbols → (dimension, factor to SI). SI prefixes (_PREFIXES) apply to those in _PREFIXABLE.
UNITS: dict[str, tuple[Exponents, float]] = {
    "g": (_dim(kg=1), 1e-3),
    "m": (_dim(m=1), 1.0),
    "s": (_dim(s=1), 1.0),
    "min": (_dim(s=1), 60.0),
    "h": (_dim(s=1), 3600.0),
    "N": (_dim(kg=1, m=1, s=-2), 1.0),
    "Hz": (_dim(s=-1), 1.0),
    "rad": (_RAD, 1.0),
    "deg": (_RAD, math.pi / 180.0),
    "°": (_RAD, math.pi / 180.0),
    "arcmin": (_RAD, math.pi / (180.0 * 60.0)),
    "arcsec": (_RAD, math.pi / (180.0 * 3600.0)),
    "rev": (_RAD, TWO_PI),
    "rpm": (_dim(rad=1, s=-1), TWO_PI / 60.0),
    "bit": (_dim(bit=1), 1.0),
    "B": (_dim(bit=1), 8.0),  # byte; kB, MB, GB by the SI prefixes, KiB … by the binary ones below
    "KiB": (_dim(bit=1), 8.0 * 1024),
    "MiB": (_dim(bit=1), 8.0 * 1024**2),
    "GiB": (_dim(bit=1), 8.0 * 1024**3),
    "count": (_dim(count=1), 1.0),
    "counts": (_dim(count=1), 1.0),
    "cycle": (_dim(cycle=1), 1.0),
    "cycles": (_dim(cycle=1), 1.0),
    "permille": (_dim(), 1e-3),
    "‰": (_dim(), 1e-3),
    "%": (_dim(), 1e-2),
    "1": (_dim(), 1.0),
}
_PREFIXES = {"n": 1e-9, "u": 1e-6, "µ": 1e-6, "m": 1e-3, "c": 1e-2, "k": 1e3, "M": 1e6, "G": 1e9}
_PREFIXABLE = frozenset({"g", "m", "s", "N", "Hz", "rad", "bit", "B"})
_TOKEN = re.compile(r"(?P<sym>[A-Za-zµ°‰%]+|1)|(?P<op>[*·/()])|\^(?P<pow>[-+]?\d+)")


def dimension_name(exp: Exponents) -> str:
    """The name of a dimension (``DIMENSIONS``), else its expression in base units (e.g. ``kg*m^-1``)."""
    if exp in _NAMES:
        return _NAMES[exp]
    return "*".join(b if e == 1 else f"{b}^{e}" for b, e in zip(BASES, exp, strict=True) if e)


def _symbol(sym: str, unit: str) -> tuple[Exponents, float]:
    if sym in UNITS:
        return UNITS[sym]
    if len(sym) > 1 and sym[0] in _PREFIXES and sym[1:] in _PREFIXABLE:
        exp, factor = UNITS[sym[1:]]
        return exp, _PREFIXES[sym[0]] * factor
    raise ValueError(f"unknown unit {sym!r}" if sym == unit else f"unknown unit {sym!r} in {unit!r}")


def parse_unit(unit: str) -> tuple[Exponents, float]:
    """Dimension and factor to SI of a unit expression.

    Products are written ``*``, ``·`` or a space, quotients ``/`` (left to right: ``N*m/rad/s`` is N·m/(rad·s)),
    powers ``^n``, groups in parentheses; a symbol may carry one SI prefix (``mN``, ``kHz``, ``us``, ``g*cm^2``).
    """
    # a space between two symbols is a product; around an operator it is nothing
    text = re.sub(r"\s+", "*", re.sub(r"\s*([*·/^()])\s*", r"\1", unit.strip()))
    tokens: list[tuple[str, str]] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise ValueError(f"cannot read the unit {unit!r} at {text[pos:]!r}")
        pos = m.end()
        kind = m.lastgroup or ""
        tokens.append((kind, m.group(kind)))
    at = 0

    def product() -> tuple[list[int], float]:
        nonlocal at
        exp, factor = power()
        while at < len(tokens) and tokens[at] in (("op", "*"), ("op", "·"), ("op", "/")):
            divide = tokens[at] == ("op", "/")
            at += 1
            e2, f2 = power()
            sign = -1 if divide else 1
            exp = [a + sign * b for a, b in zip(exp, e2, strict=True)]
            factor = factor / f2 if divide else factor * f2
        return exp, factor

    def power() -> tuple[list[int], float]:
        nonlocal at
        if at >= len(tokens):
            raise ValueError(f"unit {unit!r} ends early")
        kind, tok = tokens[at]
        at += 1
        if kind == "sym":
            e0, factor = _symbol(tok, unit)
            exp = list(e0)
        elif tok == "(":
            exp, factor = product()
            if at >= len(tokens) or tokens[at] != ("op", ")"):
                raise ValueError(f"unit {unit!r}: unbalanced parenthesis")
            at += 1
        else:
            raise ValueError(f"cannot read the unit {unit!r} at {tok!r}")
        while at < len(tokens) and tokens[at][0] == "pow":
            n = int(tokens[at][1])
            at += 1
            exp = [n * a for a in exp]
            factor = factor ** n
        return exp, factor

    exp, factor = product()
    if at != len(tokens):
        raise ValueError(f"cannot read the unit {unit!r} at {tokens[at][1]!r}")
    return (exp[0], exp[1], exp[2], exp[3], exp[4], exp[5], exp[6]), factor


ARCSEC_PER_RAD = 1.0 / UNITS["arcsec"][1]
# The SI spelling of each named dimension (factor 1: a value computed in SI is written back with it exactly).
SI_UNITS: dict[str, str] = {
    "dimensionless": "1", "inertia": "kg*m^2", "torque": "N*m", "stiffness": "N*m/rad", "cubic_stiffness": "N*m/rad^3",
    "damping": "N*m*s/rad", "integral_gain": "N*m/(rad*s)", "angle": "rad", "speed": "rad/s",
    "acceleration": "rad/s^2", "inverse_speed": "s/rad", "time": "s", "frequency": "1/s", "frequency^2": "1/s^2",
    "bitrate": "bit/s", "counts": "counts", "resolution": "counts/rad", "cycles": "cycles",
    "length": "m", "linear_acceleration": "m/s^2", "data size": "bit", "torque_rate": "N*m/s",
    "torque_rate^2": "N*m/s^2",
}


def format_si(value: float, dimension: str) -> str:
    """An SI value as a config string, ``"1500000.0 N*m/rad"``; :func:`parse_quantity` gives ``value`` back exactly.
    A dimension without a spelling in :data:`SI_UNITS` is written in base units (``kg*m^2*s^-2``)."""
    unit = SI_UNITS.get(dimension)
    if unit is None:
        exp = DIMENSIONS[dimension]
        unit = "*".join(b if e == 1 else f"{b}^{e}" for b, e in zip(BASES, exp, strict=True) if e) or "1"
    return f"{float(value)!r} {unit}"


def counts_per_rad(resolution: int) -> float:
    """Encoder counts per radian for ``resolution`` counts per revolution (to report errors in counts)."""
    return resolution / TWO_PI


def parse_number(text: str) -> float:
    """A finite float from ``text``; ValueError ``"'x' is not a number"`` / ``"'inf' is not finite"`` otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not finite")
    return value


def parse_quantity(text: object) -> tuple[float, str]:
    """Split ``"600 N*m*s/rad"`` into (value in SI, name of its dimension, see :data:`DIMENSIONS`).

    The dimension is derived from the unit expression (:func:`parse_unit`), so ``N m``, ``N·m`` and ``N*m`` are
    one torque and ``N*m/rad/s`` is an integral gain, not a damping.

    Raises
    ------
    ValueError
        With a short reason (the caller adds key and file).
    """
    if isinstance(text, bool) or not isinstance(text, str):
        raise ValueError(f"expected a value with a unit such as '1.5 N*m', got {text!r}")
    parts = text.split(maxsplit=1)
    if len(parts) != 2:
        raise ValueError(f"expected '<number> <unit>', got {text!r}")
    value = parse_number(parts[0])
    exp, factor = parse_unit(parts[1])
    return value * factor, dimension_name(exp)


def wrap_int32(value: int) -> int:
    """Wrap an integer into the int32 range, as a drive's position counter does."""
    return (value - INT32_MIN) % INT32_SPAN + INT32_MIN


@dataclass(frozen=True, slots=True)
class AxisScale:
    """Conversion between a drive's integer units and SI for one axis.

    θ = sign·2π·counts/resolution + offset;  τ_drive = sign·τ;  ‰ = 1000·τ_drive/τ_rated, and back
    τ = ‰·(sign·τ_rated/1000): one factor per ‰, the DBC's rule (``drivers.dbc``), so that a CAN tool decoding the
    frames gets the very torque the master logged.
    """

    resolution: int  # counts per revolution
    rated_torque: float  # N m (0x6076 is in mN m)
    torque_limit: float  # N m, |τ| is saturated here
    sign: int = 1
    offset: float = 0.0  # rad
    # sign·τ_rated/1000 [N·m/‰], formed once: permille_to_torque runs several times a cycle
    newton_metre_per_permille: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "newton_metre_per_permille", self.sign * self.rated_torque / 1000.0)

    @classmethod
    def of_drive(cls, resolution: int, drive: DriveConfig, rated_torque: float | None = None,
                 torque_limit: float | None = None) -> AxisScale:
        """The scale of a configured drive: its direction and offset, its rated torque and torque limit unless
        given (the master uses the rated torque read from 0x6076; an emulated drive saturates only at the ‰ range).
        """
        return cls(resolution, drive.rated_torque if rated_torque is None else rated_torque,
                   drive.torque_limit if torque_limit is None else torque_limit, drive.direction, drive.offset)

    def counts_to_rad(self, counts: int) -> float:
        return self.sign * TWO_PI * counts / self.resolution + self.offset

    def counts_to_rad_array(self, counts: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """:meth:`counts_to_rad` of every element, the same operations in the same order (bit-identical)."""
        return self.sign * TWO_PI * counts.astype(np.float64) / self.resolution + self.offset

    def rad_to_counts(self, theta: float) -> int:
        """Nearest count of θ, *not* wrapped (see :func:`wrap_int32`)."""
        return round((theta - self.offset) * self.sign * self.resolution / TWO_PI)

    def torque_to_permille(self, tau: float) -> int:
        limit = min(self.torque_limit, PERMILLE_SPAN * self.rated_torque)
        t = max(-limit, min(limit, tau))
        return round(1000.0 * self.sign * t / self.rated_torque)

    @property
    def rad_per_count(self) -> float:
        """sign·2π/resolution: :meth:`counts_to_rad` without the offset is counts times this (exactly so when
        the resolution is a power of two)."""
        return self.sign * TWO_PI / self.resolution

    def permille_to_torque(self, permille: int) -> float:
        return permille * self.newton_metre_per_permille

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
    return min(PERMILLE_MAX, int(1000.0 * limit / rated + 1e-9))



def seconds_to_ns(t: float) -> int:
    """A duration in s → integer ns (the master's monotonic clock unit)."""
    return round(t * 1e9)


def seconds_to_us(t: float) -> int:
    """A period in s → whole µs (object 0x1006, communication cycle period, u32)."""
    return round(t * 1e6)


def interpolation_period(t: float) -> tuple[int, int]:
    """A period in s as object 0x60C2: (value u8 1–255, index i8 −6…0) with t = value·10^index.

    The coarsest exact pair (1 ms → (1, −3), 250 µs → (25, −5)); without an exact one, the finest that fits
    (the nearest value at the smallest power of ten).
    """
    if not t > 0:
        raise ValueError(f"a cycle period must be > 0 s, got {t!r}")
    for index in range(0, -7, -1):
        value = t / 10.0**index
        if 1 <= round(value) <= 255 and abs(value - round(value)) <= 1e-9 * value:
            return round(value), index
    for index in range(-6, 1):
        value = round(t / 10.0**index)
        if 1 <= value <= 255:
            return value, index
    raise ValueError(f"a cycle period of {t!r} s is outside what 0x60C2 can hold (1 us to 255 s)")


# Accelerometer units (parse_sensor_quantity): g is standard gravity here, not the gram.
_GRAVITY = {"g": STANDARD_GRAVITY, "mg": 1e-3 * STANDARD_GRAVITY, "ug": 1e-6 * STANDARD_GRAVITY,
            "µg": 1e-6 * STANDARD_GRAVITY}
_PER_ROOT_HZ = ("/rtHz", "/√Hz")


def parse_sensor_quantity(text: object) -> tuple[float, str]:
    """An accelerometer's quantity: ``"16 g"``, ``"0.5 mg"``, ``"0.01 m/s^2"``, ``"2 rad/s^2"``, or a noise density
    per √Hz: ``"100 ug/rtHz"`` (also ``/√Hz``), ``"0.01 rad/s^2/rtHz"``. Here g is standard gravity
    g_n = 9.80665 m/s² (accelerometer datasheets' g), never the gram.

    Returns
    -------
    (value in SI, dimension)
        ``linear_acceleration`` [m/s²] or ``acceleration`` [rad/s²], with ``_density`` appended for a value per √Hz.
    """
    if isinstance(text, bool) or not isinstance(text, str) or len(text.split()) != 2:
        raise ValueError(f"expected '<number> <unit>' such as '16 g' or '100 ug/rtHz', got {text!r}")
    number, unit = text.split()
    suffix = next((s for s in _PER_ROOT_HZ if unit.endswith(s)), "")
    base = unit[: len(unit) - len(suffix)]
    tail = "_density" if suffix else ""
    if base in _GRAVITY:  # parse_unit would read a mass (the gram)
        return parse_number(number) * _GRAVITY[base], "linear_acceleration" + tail
    si, dim = parse_quantity(f"{number} {base}")
    return si, dim + tail


def lowpass_noise_std(density: float, bandwidth: float) -> float:
    r"""Standard deviation of white noise of one-sided density ``density`` [unit/√Hz] behind a first-order low-pass
    of -3 dB bandwidth ``bandwidth`` [Hz]: its noise-equivalent bandwidth is π/2 · f_b, so

    .. math:: \sigma = n_d \sqrt{\pi f_b / 2}

    (100 µg/√Hz at 1 kHz: 3.96 mg, 0.389 rad/s² tangential at r = 0.1 m). It is the standard deviation of every
    sample, whatever the sampling rate; consecutive samples Δt apart correlate by exp(−2π f_b Δt).
    """
    return density * math.sqrt(0.5 * math.pi * bandwidth)


@dataclass(frozen=True, slots=True)
class AccelScale:
    """Conversion between an accelerometer's i32 counts and the link's angular acceleration.

    a = counts·scale (the sensor's own unit: m/s² for a tangential sensor, rad/s² for an angular one);
    ω̇l = sign·a / r, with r the radius of a tangential sensor (1 for an angular one).
    """

    scale: float  # sensor unit per count
    radius: float = 1.0  # m (tangential); 1.0 for an angular sensor
    sign: int = 1

    def counts_to_angular(self, counts: int) -> float:
        """Counts → ω̇l [rad/s²]."""
        return self.sign * (counts * self.scale) / self.radius

    def counts_to_angular_array(self, counts: npt.NDArray[np.int64]) -> npt.NDArray[np.float64]:
        """:meth:`counts_to_angular` of every element, the same operations in the same order (bit-identical)."""
        return self.sign * (counts.astype(np.float64) * self.scale) / self.radius

    def angular_to_sensor(self, alpha: float) -> float:
        """ω̇l [rad/s²] → what the sensor measures, in its own unit (m/s² or rad/s²)."""
        return self.sign * alpha * self.radius

    def sensor_to_counts(self, value: float) -> int:
        """A value in the sensor's unit → the nearest count (not clamped)."""
        return round(value / self.scale)


def bits_to_bytes(bits: float) -> float:
    """A data size in bits (the SI value of ``"64 MB"``: the bit is the base dimension) → bytes."""
    return bits / 8.0
