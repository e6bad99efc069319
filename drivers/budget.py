"""Classic-CAN bus budget of one control cycle, from the frames actually configured (REFERENCE.md §3).

Worst-case length of a standard-ID data frame with n data bytes, bit stuffing included::

    bits(n) = 8n + 47 + ⌊(34 + 8n − 1) / 4⌋

(47 fixed bits; of these, 34 + 8n lie in the stuffed region, worst case one stuff bit per 4 after the first).
One cycle is SYNC + the cyclic TPDO and RPDO of each drive (``drives.pdo``); with the default CST mapping
55 + 2·135 + 2·95 = 515 bits; an accelerometer's TPDO1 (5 bytes) adds 105: 620 bits, 62.0 % of 1 Mbit/s
at 1 kHz.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.settings import PdoConfig
from observer.errors import ConfigError

WARN_FRACTION = 0.70
DRIVES = 2


class BusLoadWarning(UserWarning):
    """The configured cycle uses more than 70 % of the bitrate (SDO/EMCY/heartbeat need the rest)."""


def frame_bits(n_bytes: int) -> int:
    """Worst-case bits on the wire of a standard (11-bit) data frame with ``n_bytes`` data bytes (0–8)."""
    if not 0 <= n_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0-8 data bytes, got {n_bytes}")
    return 8 * n_bytes + 47 + (34 + 8 * n_bytes - 1) // 4


def pdo_bytes(mapping: Sequence[int]) -> int:
    """Data bytes of a PDO from its mapping entries (index << 16 | subindex << 8 | bit length)."""
    bits = sum(entry & 0xFF for entry in mapping)
    if bits % 8 or bits > 64:
        raise ValueError(f"PDO mapping of {bits} bits is not a whole frame of at most 8 bytes")
    return bits // 8


def cycle_frame_sizes(pdo: PdoConfig | None = None, sensor_tpdos: Sequence[int] = ()) -> tuple[int, ...]:
    """Data bytes of every frame of one cycle: SYNC, then the TPDO and the RPDO of each drive (``drives.pdo``),
    then the TPDOs of the sensor nodes (``sensor_tpdos``, data bytes each: an accelerometer's is 5)."""
    cfg = PdoConfig() if pdo is None else pdo
    return ((0,) + (pdo_bytes(cfg.tpdo.entries),) * DRIVES + (pdo_bytes(cfg.rpdo.entries),) * DRIVES
            + tuple(sensor_tpdos))


def bits_per_cycle(sizes: Sequence[int] | None = None) -> int:
    """Σ bits(n) over the frames of one cycle (default: :func:`cycle_frame_sizes`)."""
    return sum(frame_bits(n) for n in (cycle_frame_sizes() if sizes is None else sizes))


@dataclass(frozen=True, slots=True)
class Budget:
    """Bus load of the cyclic traffic: ``load = bits·rate / bitrate``; ``max_rate = bitrate / bits``."""

    bits_per_cycle: int
    rate: float  # Hz
    bitrate: float  # bit/s
    load: float  # fraction of the bitrate
    max_rate: float  # Hz at 100 %

    def describe(self) -> str:
        return (f"{self.bits_per_cycle} bits/cycle x {self.rate:g} Hz = {self.bits_per_cycle * self.rate:.0f} bit/s"
                f" = {100 * self.load:.1f} % of {self.bitrate:g} bit/s (100 % at {self.max_rate:.0f} Hz)")


def budget(rate: float, bitrate: float, pdo: PdoConfig | None = None, sensor_tpdos: Sequence[int] = ()) -> Budget:
    """The :class:`Budget` of ``rate`` [Hz] cycles on a bus of ``bitrate`` [bit/s]; no warning, no check."""
    if not (rate > 0 and bitrate > 0):
        raise ConfigError(f"bus budget: rate {rate!r} Hz and bitrate {bitrate!r} bit/s must be positive")
    bits = bits_per_cycle(cycle_frame_sizes(pdo, sensor_tpdos))
    return Budget(bits, rate, bitrate, bits * rate / bitrate, bitrate / bits)


def check_budget(rate: float, bitrate: float, pdo: PdoConfig | None = None,
                 sensor_tpdos: Sequence[int] = ()) -> Budget:
    """Check the cyclic load before any bus I/O.

    Warns (:class:`BusLoadWarning`) above 70 % of the bitrate, raises :class:`ConfigError` above 100 %,
    both with the numbers in the message.
    """
    b = budget(rate, bitrate, pdo, sensor_tpdos)
    if b.load > 1.0:
        raise ConfigError(f"bus budget exceeded: {b.describe()}")
    if b.load > WARN_FRACTION:
        warnings.warn(f"bus load above {100 * WARN_FRACTION:.0f} %: {b.describe()}", BusLoadWarning, stacklevel=2)
    return b
