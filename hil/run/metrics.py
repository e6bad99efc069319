"""Running statistics for the summary and the replay report: RMSE accumulators, latency histograms, percentiles.

Everything the loop keeps here has a fixed size: a run of hours costs no more memory than one of seconds.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from drivers.units import ARCSEC_PER_RAD


@dataclass
class ErrorStats:
    """RMSE and max |error| of an estimate, accumulated one sample at a time (no arrays kept)."""

    n: int = 0
    sum_sq: float = 0.0
    max_abs: float = 0.0

    def add(self, error: float) -> None:
        self.n += 1
        self.sum_sq += error * error
        a = abs(error)
        if a > self.max_abs:
            self.max_abs = a

    def add_array(self, errors: np.ndarray) -> None:
        """:meth:`add` for every element (NaN errors propagate into the RMSE and are ignored by the max, as there)."""
        if errors.size == 0:
            return
        self.n += int(errors.size)
        self.sum_sq += float(np.dot(errors, errors))
        a = np.abs(errors)
        a = a[~np.isnan(a)]
        if a.size:
            self.max_abs = max(self.max_abs, float(a.max()))

    @property
    def rmse(self) -> float:
        return math.sqrt(self.sum_sq / self.n) if self.n else math.nan

    def as_dict(self, counts_per_rad: float) -> dict[str, float]:
        """RMSE and max in rad, arcsec and encoder counts."""
        r, m = self.rmse, self.max_abs
        return {
            "rmse_rad": r, "rmse_arcsec": r * ARCSEC_PER_RAD, "rmse_counts": r * counts_per_rad,
            "max_rad": m, "max_arcsec": m * ARCSEC_PER_RAD, "max_counts": m * counts_per_rad, "samples": self.n,
        }


def percentiles_us(values_ns: np.ndarray) -> dict[str, float]:
    """p50 / p99 / p99.9 / max of a latency series, in µs."""
    if values_ns.size == 0:
        return {"p50": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    q = np.percentile(values_ns, [50.0, 99.0, 99.9]) * 1e-3
    return {"p50": float(q[0]), "p99": float(q[1]), "p999": float(q[2]), "max": float(values_ns.max()) * 1e-3}


class LatencyHistogram:
    r"""Counts of durations [ns] in fixed log-linear bins: O(1) memory and time per value, whatever the run's length.

    Bin :math:`i` of a value of :math:`u = \lfloor v / 1\,\mu s \rfloor` microseconds is

    .. math:: i = u \quad (u < 2^{11}), \qquad
              i = 2^{11} + 2^{10}(e - 1) + \lfloor u / 2^e \rfloor - 2^{10}, \quad e = \mathrm{bitlen}(u) - 11,

    i.e. 1 µs wide up to 2.048 ms, then 1024 bins per octave (each under 0.1 % of its value) up to 2^17 µs
    ≈ 131 ms; longer values share one overflow bin. 8193 bins of u64 (64 KiB); count, sum, min and max are exact.
    A percentile is the middle of the bin holding its nearest rank (within 0.5 µs below 2 ms), clipped to
    [min, max].
    """

    LINEAR = 1 << 11  # 1-µs bins
    SUB = 1 << 10  # bins per octave above
    OCTAVES = 6
    OVERFLOW = LINEAR + OCTAVES * SUB  # index of the overflow bin
    __slots__ = ("counts", "max_ns", "min_ns", "n", "total_ns")

    def __init__(self) -> None:
        self.counts = array("Q", bytes(8 * (self.OVERFLOW + 1)))
        self.n = 0
        self.total_ns = 0
        self.min_ns = 0
        self.max_ns = 0

    def record(self, ns: int) -> None:
        """Add one value (negative values count as 0 µs; min/max keep them as they are)."""
        us = ns // 1000 if ns > 0 else 0
        if us < 2048:
            i = us
        else:
            e = us.bit_length() - 11
            i = 1024 * e + (us >> e)  # = LINEAR + SUB·(e−1) + (us >> e) − SUB
            if i > 8192:
                i = 8192
        self.counts[i] += 1
        if self.n == 0:
            self.min_ns = self.max_ns = ns
        elif ns > self.max_ns:
            self.max_ns = ns
        elif ns < self.min_ns:
            self.min_ns = ns
        self.n += 1
        self.total_ns += ns

    @classmethod
    def bin_edges_us(cls, i: int) -> tuple[float, float]:
        """[lower, upper) of bin ``i`` in µs (the overflow bin: [2^17, inf))."""
        if i < cls.LINEAR:
            return float(i), float(i + 1)
        if i >= cls.OVERFLOW:
            return float(cls.LINEAR << cls.OCTAVES), math.inf
        j = i - cls.LINEAR
        e = j // cls.SUB + 1
        lo = (cls.SUB + j % cls.SUB) << e
        return float(lo), float(lo + (1 << e))

    def percentile_us(self, q: float) -> float:
        """The ``q``-th percentile (0–100) in µs, NaN when empty."""
        if self.n == 0:
            return math.nan
        rank = max(1, math.ceil(q / 100.0 * self.n))
        i = int(np.searchsorted(np.cumsum(np.frombuffer(self.counts, dtype=np.uint64)), rank))
        lo, hi = self.bin_edges_us(i)
        mid = lo + 0.5 * (hi - lo) if math.isfinite(hi) else self.max_ns * 1e-3
        return min(max(mid, self.min_ns * 1e-3), self.max_ns * 1e-3)

    def percentiles_us(self) -> dict[str, float]:
        """p50 / p99 / p99.9 / max in µs (the keys of :func:`percentiles_us`)."""
        return {"p50": self.percentile_us(50.0), "p99": self.percentile_us(99.0), "p999": self.percentile_us(99.9),
                "max": self.max_ns * 1e-3 if self.n else math.nan}

    def merge(self, other: LatencyHistogram) -> None:
        """Add ``other``'s values (e.g. windows into a run)."""
        if other.n == 0:
            return
        a = np.frombuffer(self.counts, dtype=np.uint64)
        a += np.frombuffer(other.counts, dtype=np.uint64)
        self.min_ns = other.min_ns if self.n == 0 else min(self.min_ns, other.min_ns)
        self.max_ns = other.max_ns if self.n == 0 else max(self.max_ns, other.max_ns)
        self.n += other.n
        self.total_ns += other.total_ns
