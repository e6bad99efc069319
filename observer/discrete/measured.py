r"""Observer (7) on a measured link acceleration: an accelerometer, sampled at the SYNC behind its first-order low-pass.

The load encoder's second difference has an exact inverse (:mod:`observer.discrete.implicit`); an accelerometer
has none. Its sample y_k at t_k is the output of a low-pass of time constant T = 1/(2π f_b) driven by the link
acceleration α(t) = ω̇l(t) between the samples, plus noise:

.. math:: T\,\dot y = \alpha - y \quad\Rightarrow\quad
          y_k = \rho_k\,y_{k-1} + \int_{t_{k-1}}^{t_k} \frac{e^{-(t_k - s)/T}}{T}\,\alpha(s)\,ds,\qquad
          \rho_k = e^{-h_k/T}

1. **The low-pass, inverted exactly** (:class:`LowPassInverse`, in the estimation pipeline):

   .. math:: \bar a_k = \frac{y_k - \rho_k\,y_{k-1}}{1 - \rho_k} = \int_{t_{k-1}}^{t_k} w(s)\,\alpha(s)\,ds,
             \qquad w(s) = \frac{e^{-(t_k - s)/T}}{T\,(1 - \rho_k)},\quad \int w = 1

   — an identity, no model of α: ā_k is a weighted mean of the link acceleration over the interval, the weights
   rising towards t_k (uniform as T → ∞, all at t_k as T → 0, where ā_k = y_k). Sensor noise n_k (an
   Ornstein-Uhlenbeck sequence of standard deviation σ, the sensor's white noise behind its own low-pass) comes out
   white, of standard deviation σ√((1+ρ)/(1−ρ)) (:func:`inverse_noise_std`): never more than the white noise of
   the sensor's density over the Nyquist band when f_b ≤ f_s/π.

2. **Link side**: ā_k is taken as the acceleration over [t_{k−1}, t_k) — exact when α is constant there, as it
   nearly is once the torque, held over the period, has settled the shaft. With the true link speed ωl at the
   sample instants as the state (not the backward difference of the encoder path),

   .. math:: \omega^-_{l,k} = \omega_{l,k-1} + h_k\,\bar a_k,\qquad
             \theta^-_{l,k} = \theta_{l,k-1} + h_k\,\omega_{l,k-1} + \tfrac12 h_k^2\,\bar a_k

   and inside the interval θl(t_{k−1}+s) = θl_{k−1} + ωl_{k−1}s + ā_k s²/2, ωl = ωl_{k−1} + ā_k s. What is lost is
   the part of α that the weights w do not average as a uniform mean would: the transient a torque step sets off
   at t_{k−1} (≈ D/k1 = 0.4 ms on Table 1) is seen by a 1 kHz sensor only through its tail, and the smaller f_b
   the more of it ā_k carries (``tests/test_measured_observer.py`` measures both).

3. **Motor side** and **correction**: as in :mod:`observer.discrete.implicit` — the 2-stage Radau IIA step of
   rows 3-4 of (7) with the link at the stage instants from step 2, then

   .. math:: e_k = \frac{\theta_{m,k} - \theta^-_{m,k}}{1 + h_kL_3},\qquad x_k = x^-_k + h_kL\,e_k,
             \qquad x = (\theta_l, \omega_l, \theta_m, \omega_m)

   A sample without θm_k (``measured`` false) is the prediction x_k = x⁻_k.

The variants (proposed, conventional, Luenberger: :class:`observer.discrete.implicit.Nonlinearity`) are the same
as on the encoder path; the rigid baseline needs no acceleration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from observer import model
from observer.discrete import _NONLINEARITY, kind_gain, make_observer
from observer.discrete.base import Estimate, FloatArray, FourState, Observer
from observer.discrete.implicit import Nonlinearity, _estimate
from observer.discrete.kernel import motor_stages
from observer.errors import ConfigError
from observer.kinds import ObserverKind
from observer.params import PlantParams

# Radau IIA, 2 stages: the motor side is observer.discrete.kernel's (motor_stages).
_C1 = 1.0 / 3.0
_A21, _A22 = 3.0 / 4.0, 1.0 / 4.0


def inverse_noise_std(sigma: float, rho: float) -> float:
    r"""Standard deviation of the inverted noise :math:`(n_k - \rho n_{k-1})/(1-\rho)` of an OU sequence of
    standard deviation σ and lag-one correlation ρ: :math:`\sigma\sqrt{(1+\rho)/(1-\rho)}` (white)."""
    return sigma * math.sqrt((1.0 + rho) / (1.0 - rho))


def measured_constants(params: PlantParams, gain: Sequence[float]) -> FloatArray:
    """1/J_m, D, k1, f_v, L1..L4: what :func:`measured_step` reads besides friction and stiffness."""
    return np.array([1.0 / params.J_m, params.D, params.k1, params.f_v, *(float(g) for g in gain)], dtype=np.float64)


@njit(cache=True)
def measured_step(mode: int, k: FloatArray, fk: FloatArray, pk: FloatArray, tl0: float, wl0: float, tm0: float,
                  wm0: float, theta_m: float, acc: float, tau: float, h: float, measured: bool
                  ) -> tuple[float, float, float, float, int]:
    """One step k−1 → k of length h with the interval's mean acceleration ``acc`` = ā_k (module docstring);
    returns (θl, ωl, θm, ωm, Newton iterations)."""
    inv_j, d, k1, f_v = k[0], k[1], k[2], k[3]
    s1 = _C1 * h
    ha = h * acc
    tl = tl0 + h * wl0 + 0.5 * h * ha
    wl = wl0 + ha
    tl1 = tl0 + s1 * wl0 + 0.5 * acc * s1 * s1
    wl1 = wl0 + acc * s1
    z1, z2, it = motor_stages(mode, inv_j, d, k1, f_v, fk, pk, h, tm0, wm0, tl1, wl1, tl, wl, tau, acc * s1, ha)
    tm = tm0 + h * wm0 + (h * _A21) * z1 + (h * _A22) * z2
    wm = wm0 + z2
    if measured:
        e = (theta_m - tm) / (1.0 + h * k[6])
        tl += h * k[4] * e
        wl += h * k[5] * e
        tm += h * k[6] * e
        wm += h * k[7] * e
    return tl, wl, tm, wm, it


@njit(cache=True)
def measured_run(mode: int, k: FloatArray, fk: FloatArray, pk: FloatArray, x0: FloatArray, theta_m: FloatArray,
                 acc: FloatArray, tau: FloatArray, h: FloatArray, out: FloatArray) -> int:
    """:func:`measured_step` over arrays (replay): ``out[i]`` = (θl, ωl, θm, ωm) after sample i; ``x0`` becomes the
    final state. Returns the Newton iterations in all."""
    tl, wl, tm, wm = x0[0], x0[1], x0[2], x0[3]
    total = 0
    for i in range(theta_m.shape[0]):
        tl, wl, tm, wm, it = measured_step(mode, k, fk, pk, tl, wl, tm, wm, theta_m[i], acc[i], tau[i], h[i], True)
        total += it
        out[i, 0] = tl
        out[i, 1] = wl
        out[i, 2] = tm
        out[i, 3] = wm
    x0[0] = tl
    x0[1] = wl
    x0[2] = tm
    x0[3] = wm
    return total


class LowPassInverse:
    r"""ā_k = (y_k − ρ y_{k−1})/(1 − ρ), ρ = exp(−Δt/T): the exact inverse of the sensor's low-pass (module
    docstring, step 1). Before the first sample y_{−1} := y_0 (the sensor at rest on its first reading). ``T`` = 0
    (no low-pass) gives ā_k = y_k."""

    __slots__ = ("_g", "_prev", "_rho", "_started", "_tf")

    def __init__(self, dt: float, time_constant: float) -> None:
        if not (time_constant >= 0.0 and math.isfinite(time_constant)) or not dt > 0.0:
            raise ConfigError(f"accelerometer: low-pass time constant {time_constant!r} s and period {dt!r} s "
                              "must be finite, >= 0 and > 0")
        self._tf = time_constant
        self._rho = math.exp(-dt / time_constant) if time_constant > 0.0 else 0.0
        self._g = 1.0 / (1.0 - self._rho)
        self._prev = 0.0
        self._started = False

    @property
    def rho(self) -> float:
        return self._rho

    def __call__(self, y: float) -> float:
        if not self._started:
            self._started = True
            self._prev = y
        a = (y - self._rho * self._prev) * self._g
        self._prev = y
        return a

    def at(self, y: float, h: float) -> float:
        """:meth:`__call__` for a sample ``h`` [s] after the previous one (ρ = exp(−h/T) of that interval)."""
        if self._tf <= 0.0:
            return self(y)
        if not self._started:
            self._started = True
            self._prev = y
        rho = math.exp(-h / self._tf)
        a = (y - rho * self._prev) * (1.0 / (1.0 - rho))  # as __call__'s gain: the same bits when h = Δt
        self._prev = y
        return a

    def block(self, y: FloatArray) -> FloatArray:
        """:meth:`__call__` over an array, the same operations in the same order (bit-identical)."""
        n = y.shape[0]
        if n == 0:
            return np.empty(0)
        if not self._started:
            self._started = True
            self._prev = float(y[0])
        prev = np.concatenate(([self._prev], y[:-1]))
        self._prev = float(y[-1])
        return (y - self._rho * prev) * self._g


class MeasuredObserver(FourState):
    """Observer (7) on the measured link acceleration (module docstring); the arithmetic is the compiled
    :func:`measured_step`. ``step``'s ``acc_l`` is ā_k of :class:`LowPassInverse`, not the raw sample.

    Parameters are those of :class:`observer.discrete.implicit.ImplicitObserver`.
    """

    __slots__ = ("_fk", "_h", "_k", "_mode", "_pk", "name", "newton_iterations")

    def __init__(self, name: str, params: PlantParams, gain: Sequence[float], dt: float,
                 nonlinearity: Nonlinearity) -> None:
        super().__init__()  # state (θl, ωl, θm, ωm)
        self.name = name
        self._mode = int(nonlinearity)
        self._h = float(dt)
        self.newton_iterations = 0
        self._k = measured_constants(params, gain)
        self._fk = np.array(model.friction_coefficients(params), dtype=np.float64)
        self._pk = np.array(model.phi_coefficients(params), dtype=np.float64)
        measured_step(self._mode, self._k, self._fk, self._pk, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._h, True)

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance by Δt with θm_k, ā_k and the torque held over [t_{k−1}, t_k)."""
        return self._advance(theta_m, acc_l, tau, self._h, True)

    def step_at(self, theta_m: float, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h = t_k − t_{k−1} [s] (ā_k is the mean over that interval: ``h_mid`` is not needed)."""
        return self._advance(theta_m, acc_l, tau, h, True)

    def predict(self, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h without a motor sample (a gap): no correction."""
        return self._advance(0.0, acc_l, tau, h, False)

    def _advance(self, theta_m: float, acc_l: float, tau: float, h: float, measured: bool) -> Estimate:
        tl0, wl0, tm0, wm0 = self._x
        tl, wl, tm, wm, it = measured_step(self._mode, self._k, self._fk, self._pk, tl0, wl0, tm0, wm0, theta_m,
                                           acc_l, tau, h, measured)
        self.newton_iterations += it
        self._x = (tl, wl, tm, wm)
        return _estimate(tl, wl, tm, wm)

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray, h: FloatArray | None = None,
            h_mid: FloatArray | None = None) -> FloatArray:
        """:meth:`step_at` over arrays of inputs (``h`` None: Δt; ``h_mid`` is not needed): (n, 4), the same bits as
        n calls of :meth:`step_at` (or :meth:`step`)."""
        n = theta_m.shape[0]
        out = np.empty((n, 4))
        x = np.array(self._x)
        hs = np.full(n, self._h) if h is None else np.ascontiguousarray(h, dtype=np.float64)
        self.newton_iterations += measured_run(self._mode, self._k, self._fk, self._pk, x,
                                               np.ascontiguousarray(theta_m, dtype=np.float64),
                                               np.ascontiguousarray(acc_l, dtype=np.float64),
                                               np.ascontiguousarray(tau, dtype=np.float64), hs, out)
        self._x = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
        return out


def make_measured_observer(kind: ObserverKind, params: PlantParams, gain: Sequence[float],
                           dt: float) -> Observer:
    """:func:`observer.discrete.make_observer` for an accelerometer: :class:`MeasuredObserver` (the rigid baseline,
    which needs no acceleration, as on the encoder path)."""
    obs = make_observer(kind, params, gain, dt)  # validates gain and period
    if kind == ObserverKind.RIGID:
        return obs
    return MeasuredObserver(obs.name, params, kind_gain(kind, gain), dt, _NONLINEARITY[ObserverKind(kind)])
