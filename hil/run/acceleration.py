"""Link acceleration from the load encoder, as on the rig (the paper differentiates the load encoder twice)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from observer.errors import ConfigError


class SecondDifference:
    r"""a_k = (θ_k − 2 θ_{k−1} + θ_{k−2}) / Δt².

    The observer's link-side update is the exact inverse of this difference, so nothing is lost or delayed.
    The run starts from rest: before the first sample θ_{−1} = θ_{−2} = θ_0, so a_0 = 0.
    """

    __slots__ = ("_inv_dt2", "_p1", "_p2", "_started")

    def __init__(self, dt: float) -> None:
        self._inv_dt2 = 1.0 / (dt * dt)
        self._p1 = 0.0
        self._p2 = 0.0
        self._started = False

    def reset(self) -> None:
        self._started = False

    def __call__(self, theta: float) -> float:
        if not self._started:
            self._started = True
            self._p1 = self._p2 = theta
        a = (theta - 2.0 * self._p1 + self._p2) * self._inv_dt2
        self._p2, self._p1 = self._p1, theta
        return a

    def block(self, theta: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """:meth:`__call__` over an array of samples: the same operations in the same order (bit-identical)."""
        n = theta.shape[0]
        if n == 0:
            return np.empty(0)
        if not self._started:
            self._started = True
            self._p1 = self._p2 = float(theta[0])
        ext = np.concatenate(([self._p2, self._p1], theta))
        a = (theta - 2.0 * ext[1:n + 1] + ext[:n]) * self._inv_dt2
        self._p2, self._p1 = float(ext[-2]), float(ext[-1])
        return a


class LowPassFir:
    r"""Linear-phase low-pass of the second difference: ã_k = Σ_{j=0}^{2d} w_j a_{k−j}, a delay of exactly d samples.

    The taps are a Hamming-windowed sinc (``scipy.signal.firwin``) of length 2d + 1 at the cutoff f_c, scaled to
    unit DC gain, with d = ⌈f_s / (2 f_c)⌉ (one period of the cutoff across the window). Being symmetric, it passes
    a constant and a ramp of acceleration unchanged but d samples late: ã_k estimates a_{k−d}. Before the first
    sample the history is zero (the run starts from rest). The sum runs in a fixed order, so online and replay
    give the same bits.

    Raises
    ------
    ConfigError
        The cutoff is not below the Nyquist frequency f_s/2.
    """

    __slots__ = ("_hist", "_i", "delay", "taps")

    def __init__(self, dt: float, cutoff: float) -> None:
        from scipy.signal import firwin  # only a low-pass configuration pays for the import

        rate = 1.0 / dt
        if not 0.0 < cutoff < rate / 2:
            raise ConfigError(f"observer.lowpass_cutoff: {cutoff:g} Hz must be below the Nyquist frequency "
                              f"{rate / 2:g} Hz of loop.rate {rate:g} Hz")
        self.delay = max(1, math.ceil(rate / (2.0 * cutoff)))
        w = firwin(2 * self.delay + 1, cutoff, fs=rate)
        self.taps = tuple(float(x) for x in w / w.sum())
        self._hist = [0.0] * len(self.taps)  # ring buffer of a_{k−j}
        self._i = 0

    def __call__(self, a: float) -> float:
        """Push a_k, return ã_k (≈ a_{k−d})."""
        hist, n = self._hist, len(self._hist)
        self._i = i = (self._i + 1) % n
        hist[i] = a
        out = 0.0
        for w in self.taps:  # w_j multiplies a_{k−j}
            out += w * hist[i]
            i = i - 1 if i else n - 1
        return out
