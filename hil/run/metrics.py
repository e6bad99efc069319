"""Running statistics for the summary and the replay report: RMSE accumulators and latency percentiles."""

from __future__ import annotations

import math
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
