r"""The emulated accelerometer's physics: its low-pass of the true link acceleration, noise, bias, range and converter.

Filter
------
The sensor's first-order low-pass of -3 dB bandwidth f_b (T = 1/(2π f_b)) acts on the true link acceleration
α(t) = ω̇l(t), which the plant integrates but does not sample between SYNCs:

.. math:: T\,\dot y = \alpha(t) - y

:func:`advance_filtered` advances the plant over the period in ``sub`` sub-intervals (each by
:func:`sim_plant.rodas4.advance_period`, its own error control inside), ending at dt·(i/sub)² — short ones first,
where a torque step sets off the shaft's transients (≈ 1 µs, 3 µs, … at 1 kHz and 32 sub-intervals) —, takes α at
every boundary from the plant's f(x) and, on each sub-interval of length d, models α as the derivative of the cubic
Hermite interpolant of ωl (values and slopes at both ends): the quadratic

.. math:: \alpha(u) = a_0 + (a_1 - a_0)\frac{u}{d} + b\,\frac{u}{d}\Big(1 - \frac{u}{d}\Big),\qquad
          b = \frac{6}{d}\Big(\omega_1 - \omega_0 - d\,\frac{a_0 + a_1}{2}\Big)

whose integral is exactly ω1 − ω0 (no velocity is lost, however fast the transient after a torque step). The
filter's response to a polynomial input is exact: with :math:`y_p = \alpha - T\alpha' + T^2\alpha''`,
:math:`y(d) = y_p(d) + (y(0) - y_p(0))\,e^{-d/T}`, evaluated with expm1 so that T ≫ d loses no digits.

Noise, bias, range, converter
-----------------------------
White noise of density n_d behind the same low-pass is an Ornstein-Uhlenbeck process of standard deviation
σ = n_d √(π f_b/2) (:func:`drivers.units.lowpass_noise_std`), sampled exactly over an interval Δt:

.. math:: n_k = \rho\,n_{k-1} + \sigma\sqrt{1-\rho^2}\,w_k,\qquad \rho = e^{-\Delta t/T},\quad w_k\sim\mathcal N(0,1)

(n_0 ~ N(0, σ²): stationary from the start). The sample in the sensor's unit is
a = sat_{±range}(sign·r·y + bias + n), quantised to the converter's resolution q (q·round(a/q)), then sent as
round(a/scale) counts; the status byte flags a value the range clipped.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from drivers.sensor_codec import AccelerometerConfig, AccelMeasures, AiStatus
from drivers.units import AccelScale, lowpass_noise_std
from sim_plant import rodas4

FloatArray = rodas4.FloatArray


@njit(cache=True)
def filter_quadratic(y0: float, a0: float, a1: float, dw: float, d: float, tf: float) -> float:
    """y(d) of T y' = α − y from y(0) = y0, α the area-exact quadratic of the module docstring (T = ``tf``)."""
    b = 6.0 * (dw - d * 0.5 * (a0 + a1)) / d
    p1 = (a1 - a0 + b) / d
    p2 = -b / (d * d)
    if tf <= 0.0:
        return a1
    one_minus_e = -math.expm1(-d / tf)
    # y(d) = E y0 + [a1 − T(p1 + 2 p2 d) + 2 T² p2] − E [a0 − T p1 + 2 T² p2], regrouped so the O(T) terms cancel
    # exactly when T ≫ d
    return (y0 - a0) * (1.0 - one_minus_e) + a1 - tf * (p1 * one_minus_e + 2.0 * p2 * d) \
        + 2.0 * tf * tf * p2 * one_minus_e


@njit(cache=True)
def advance_filtered(c: FloatArray, fk: FloatArray, pk: FloatArray, x0: float, x1: float, x2: float, x3: float,
                     h_next: float, dt: float, tau_m: float, tau_l: float, sub: int, tf: float, y: float
                     ) -> tuple[float, float, float, float, float, int, int, float, float, int, float]:
    """:func:`sim_plant.rodas4.advance_period` over ``dt`` in ``sub`` graded sub-intervals, with the sensor's low-pass
    state ``y`` [rad/s²] carried along (module docstring). Returns advance_period's tuple and the new ``y``.

    The first sub-interval's step memory is kept for the next period (it starts after a torque step, as the
    next period will).
    """
    a0 = rodas4.rhs(c, fk, pk, x0, x1, x2, x3, tau_m, tau_l)[1]
    keep = h_next
    accepted = rejected = 0
    h = 0.0
    t_prev = 0.0
    for i in range(sub):
        t_next = dt if i == sub - 1 else dt * ((i + 1) / sub) ** 2
        d = t_next - t_prev
        t_prev = t_next
        w0 = x1
        x0, x1, x2, x3, h_next, acc, rej, done, h, status = rodas4.advance_period(
            c, fk, pk, x0, x1, x2, x3, h_next, d, tau_m, tau_l)
        accepted += acc
        rejected += rej
        if i == 0:
            keep = h_next
        if status != rodas4.OK:
            return x0, x1, x2, x3, keep, accepted, rejected, t_next - d + done, h, status, y
        a1 = rodas4.rhs(c, fk, pk, x0, x1, x2, x3, tau_m, tau_l)[1]
        y = filter_quadratic(y, a0, a1, x1 - w0, d, tf)
        a0 = a1
    return x0, x1, x2, x3, keep, accepted, rejected, dt, h, rodas4.OK, y


class AccelerometerModel:
    """Noise, bias, range and converter of the emulated sensor, sampled once per SYNC (module docstring).

    Parameters
    ----------
    cfg : AccelerometerConfig
    rng : numpy Generator
        The node's own stream (seeded from ``emulator.seed``).
    """

    __slots__ = ("_n", "_rng", "cfg", "scale", "sigma", "tf")

    def __init__(self, cfg: AccelerometerConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        radius = cfg.radius if cfg.measures is AccelMeasures.TANGENTIAL else 1.0
        self.scale = AccelScale(cfg.scale, radius, cfg.direction)
        self.sigma = lowpass_noise_std(cfg.noise_density, cfg.bandwidth)
        self.tf = cfg.time_constant
        self._rng = rng
        self._n: float | None = None  # the noise process, drawn stationary at the first sample

    def noise(self, dt: float) -> float:
        """The next value of the noise process, ``dt`` [s] after the previous one."""
        w = float(self._rng.standard_normal())
        if self._n is None:
            self._n = self.sigma * w
        else:
            rho = math.exp(-dt / self.tf)
            self._n = rho * self._n + self.sigma * math.sqrt(-math.expm1(-2.0 * dt / self.tf)) * w
        return self._n

    def sample(self, filtered: float, dt: float) -> tuple[int, AiStatus]:
        """(counts, status) for the low-passed link acceleration ``filtered`` [rad/s²], ``dt`` after the last."""
        cfg = self.cfg
        a = self.scale.angular_to_sensor(filtered) + cfg.bias + self.noise(dt)
        status = AiStatus.OK
        if a > cfg.range:
            a, status = cfg.range, AiStatus.POSITIVE_OVERLOAD
        elif a < -cfg.range:
            a, status = -cfg.range, AiStatus.NEGATIVE_OVERLOAD
        if cfg.resolution > 0.0:
            a = cfg.resolution * round(a / cfg.resolution)
        return self.scale.sensor_to_counts(a), status
