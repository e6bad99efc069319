"""The emulated drive's position encoder: quantised, int32-wrapped counts with optional noise."""

from __future__ import annotations

import numpy as np

from drivers.units import AxisScale, wrap_int32


class Encoder:
    r"""Position actual value (0x6064) of one axis.

    .. math:: c = \mathrm{wrap}_{32}\big(\mathrm{round}(\mathrm{sign}\cdot(\theta - \theta_0)\,N/2\pi)
              + \mathrm{round}(\sigma\,n) + g\big), \quad n \sim \mathcal N(0, 1)

    with N counts per revolution, σ the noise [counts] and g a one-sample glitch [counts] (fault injection).
    """

    __slots__ = ("_glitch", "_rng", "noise", "scale")

    def __init__(self, scale: AxisScale, noise: float, rng: np.random.Generator) -> None:
        self.scale = scale
        self.noise = noise
        self._rng = rng
        self._glitch = 0

    def glitch(self, counts: int) -> None:
        """Add ``counts`` to the next sample only."""
        self._glitch += counts

    def sample(self, theta: float) -> int:
        """Counts for the true angle ``theta`` [rad], wrapped into int32 like a real drive's counter."""
        counts = self.scale.rad_to_counts(theta)
        if self.noise > 0.0:
            counts += round(self.noise * float(self._rng.standard_normal()))
        counts += self._glitch
        self._glitch = 0
        return wrap_int32(counts)
