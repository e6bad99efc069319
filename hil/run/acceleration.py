"""Link acceleration from the load encoder, as on the rig (the paper differentiates the load encoder twice)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from observer.errors import ConfigError


class SecondDifference:
    r"""The second difference of the load encoder on its sample instants, h_k = t_k − t_{k−1}:

    .. math::
        a_k = \frac{2}{h_k + h_{k-1}}\left(\frac{\theta_k - \theta_{k-1}}{h_k}
              - \frac{\theta_{k-1} - \theta_{k-2}}{h_{k-1}}\right),
        \qquad \bar h_k = \frac{h_k + h_{k-1}}{2}

    — twice the divided difference [θ_{k−2}, θ_{k−1}, θ_k], exact for a constant acceleration on any instants. On
    uniform instants (h_k = h_{k−1}) it is computed as a_k = (θ_k − 2θ_{k−1} + θ_{k−2})/h², the fixed-rate formula,
    operation for operation (lockstep stays bit-identical). The observers' link side is its exact inverse,
    v_k = v_{k−1} + h̄_k a_k, θ_k = θ_{k−1} + h_k v_k (:mod:`observer.discrete.implicit`), so nothing is lost or
    delayed. The run starts from rest: before the first sample θ_{−1} = θ_{−2} = θ_0 and h_0 = h_1, so a_0 = 0.

    **Gaps.** A sample that did not come (its TPDO missing or late) is not a sample: :meth:`skip` leaves the
    difference where it is. When the next sample θ_n comes, after the gap intervals h_{g1}, …, h_{gm}, the
    difference spans the gap on its real instants (:meth:`span`): the parabola through θ_{k−2}, θ_{k−1} and θ_n on
    their instants (s from t_{k−1}, H = Σh_g + h_n, the Newton form of the interpolating quadratic)

    .. math::
        q(s) = \theta_{k-1} + s\,\frac{\theta_n - \theta_{k-1}}{H} + s(s - H)\,c,\qquad
        c = \frac{(\theta_n - \theta_{k-1})/H - (\theta_{k-1} - \theta_{k-2})/h_{k-1}}{H + h_{k-1}}

    gives the gap's instants virtual samples q(s_j); the differences over them and θ_n are then the parabola's
    acceleration 2c, every one — the link side lands on θ_n exactly and moves on that parabola in between.
    """

    __slots__ = ("_dt", "_h1", "_inv_dt2", "_mid", "_p1", "_p2", "_started")

    def __init__(self, dt: float) -> None:
        self._dt = float(dt)
        self._inv_dt2 = 1.0 / (dt * dt)
        self._p1 = 0.0
        self._p2 = 0.0
        self._h1 = 0.0  # the interval from θ_{k−2} to θ_{k−1} [s]; 0: none yet (take the next one)
        self._mid = 0.0  # h̄ of the last sample
        self._started = False

    def reset(self) -> None:
        self._started = False

    @property
    def started(self) -> bool:
        return self._started

    @property
    def last_mid(self) -> float:
        """h̄_k of the last sample [s]."""
        return self._mid

    def __call__(self, theta: float) -> float:
        """a_k of the next sample at the nominal Δt after the last one."""
        return self.at(theta, self._dt)[0]

    def at(self, theta: float, h: float) -> tuple[float, float]:
        """(a_k, h̄_k) of the sample θ_k taken h = h_k [s] after the last one."""
        if not self._started:
            self._started = True
            self._p1 = self._p2 = theta
            self._h1 = 0.0
        h1 = self._h1
        if h == h1 or h1 == 0.0:
            inv = self._inv_dt2 if h == self._dt else 1.0 / (h * h)
            a = (theta - 2.0 * self._p1 + self._p2) * inv
            h_mid = h
        else:
            h_mid = 0.5 * (h + h1)
            a = ((theta - self._p1) / h - (self._p1 - self._p2) / h1) / h_mid
        self._p2, self._p1 = self._p1, theta
        self._h1 = h
        self._mid = h_mid
        return a, h_mid

    def span(self, gaps: Sequence[float], theta: float, h: float) -> list[tuple[float, float]]:
        """(a, h̄) for each gap interval ``gaps`` (h of the cycles without a sample) and then for θ_n, ``h`` after
        the last gap: the differences over the virtual samples q(s_j) of the class docstring."""
        if not self._started:  # no sample before the gap: the first sample starts the difference
            return [(0.0, g) for g in gaps] + [self.at(theta, h)]
        p1, p2 = self._p1, self._p2
        h1 = self._h1 or (gaps[0] if gaps else h)
        big = math.fsum((*gaps, h))
        slope = (theta - p1) / big
        c = (slope - (p1 - p2) / h1) / (big + h1)
        out = []
        s = 0.0
        for g in gaps:
            s += g
            out.append(self.at(p1 + s * slope + s * (s - big) * c, g))
        out.append(self.at(theta, h))
        return out

    def block(self, theta: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """:meth:`__call__` over an array of samples: the same operations in the same order (bit-identical)."""
        return self.block_at(theta, np.full(theta.shape[0], self._dt))[0]

    def block_at(self, theta: npt.NDArray[np.float64], h: npt.NDArray[np.float64]
                 ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """:meth:`at` over arrays of samples and their intervals: (a, h̄), the same operations per element in the
        same order as the scalar call (bit-identical)."""
        n = theta.shape[0]
        if n == 0:
            return np.empty(0), np.empty(0)
        if not self._started:
            self._started = True
            self._p1 = self._p2 = float(theta[0])
            self._h1 = 0.0
        ext = np.concatenate(([self._p2, self._p1], theta))
        p1, p2 = ext[1:n + 1], ext[:n]
        h1 = np.concatenate(([self._h1], h[:-1]))
        uniform = (h == h1) | (h1 == 0.0)
        inv = np.where(h == self._dt, self._inv_dt2, 1.0 / (h * h))
        h1 = np.where(uniform, h, h1)  # no division by the 0 of "none yet" in the branch not taken
        h_mid = np.where(uniform, h, 0.5 * (h + h1))
        a = np.where(uniform, (theta - 2.0 * p1 + p2) * inv, ((theta - p1) / h - (p1 - p2) / h1) / h_mid)
        self._p2, self._p1 = float(ext[-2]), float(ext[-1])
        self._h1 = float(h[-1])
        self._mid = float(h_mid[-1])
        return a, h_mid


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
