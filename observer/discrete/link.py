r"""The link-equation observer (``link``): the link angle from the measured link acceleration through the shaft,
free of the motor side's friction, with the shaft's ratio J_l/k1 tracked online.

Why
---
The paper's observers take y₂ as an input and leave the link side unmodelled, so everything rests on the motor
side's friction: a Coulomb error ΔF makes a square-wave link bias ±ΔF/k1 (1.6e-3 rad per N·m on the soft joint).
The link equation (1) holds no motor friction at all:

.. math:: J_l\dot\omega_l = K(\delta) + D(\omega_m - \omega_l) - G(\theta_l),\qquad \delta = \theta_m - \theta_l,
          \quad K(\delta) = k_1\delta + \phi(\delta)

so a measured ω̇l gives the deflection, and with the motor encoder the link angle θ̂l = θm − δ̂. What it needs is
the link side's own parameters, and to first order only their ratio p = J_l/k1 (the deflection per unit of link
acceleration): with p off by a factor s, δ̂ is off by s. That ratio is tracked from the data.

One step k−1 → k (h = t_k − t_{k−1}; ā_k the interval's acceleration, θm_k the motor sample)
--------------------------------------------------------------------------------------------------
1. **Deflection** (implicit Euler in the damping term; φ and G with the model's ratios k2/k1, m g l/k1):

   .. math:: \delta_k\Big(1 + \frac{d}{h}\Big) + \frac{\phi(\delta_k)}{k_1}
             - \frac{mgl}{k_1}\sin(\theta_{m,k} - \delta_k) = \hat p_{k-1}\,\bar a_k + \frac{d}{h}\,\delta_{k-1},
             \qquad d = D/k_1

   solved by Newton from δ_{k−1} (unique: its derivative 1 + d/h + φ'/k1 + (mgl/k1)cos(·) > 0 is what the design
   checks). Then θ̂l = θm_k − δ_k, θ̂m = θm_k, ω̂m and ω̂l the backward differences of θ̂m and θ̂l.

2. **Tracking of p** (an exponentially weighted least-squares fit with the model's p₀ as its prior). The double
   integral of ā (the interval-mean integrator of :mod:`observer.discrete.measured`,
   θi_k = θi_{k−1} + h vi_{k−1} + h²ā_k/2, vi_k = vi_{k−1} + hā_k) is the link angle up to a drift of two
   constants and the integrated noise; θm − θi is then δ plus that drift. Through one band-pass B (a Butterworth
   high-pass of order 2 at f_lo, which removes the drift's constant and ramp, then a low-pass of order 2 at f_hi,
   where the interval-mean integration is still exact to (ωh)²/12 ≤ 0.8 %), both sides of δ = p·α give

   .. math:: y_k = B[\theta_m - \theta_i]_k,\quad f_k = B[\bar a]_k,\qquad
             S_{ff} \leftarrow \lambda S_{ff} + f_k^2,\quad S_{fy} \leftarrow \lambda S_{fy} + f_k y_k,\quad
             \hat p_k = \frac{w_0\,p_0 + S_{fy}}{w_0 + S_{ff}}

   with λ = exp(−h/T_mem) and w₀ = σ_y²/(u p₀)², σ_y the standard deviation of y's noise per sample (the design
   computes it from the sensor's σ_ā and the encoder's rounding) and u the stated relative uncertainty of p₀:
   the Bayesian weight of the prior against the data. Without excitation in the band p̂ relaxes to p₀. p̂ is
   held inside [p₀/2, 2p₀]. The filters are second-order sections discretised by the trapezoidal rule with the
   step h (the bilinear transform on uniform instants: A-stable, for any h).

A sample without θm_k (a gap) predicts θ̂m = θm_j + ω̂m(t_k − t_j) from the last sample j, and the fit takes no
sample for 1/f_lo after it (the band-pass carries the prediction's error that long), nor for 1/f_lo after the start.
The start is at rest (as every run's: :class:`hil.run.pipeline.EstimationPipeline`); a start at an unknown speed
is a ramp in θm − θi whose high-pass transient outweighs the deflection for several memories.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from observer.discrete.base import Estimate, FloatArray
from observer.discrete.implicit import _estimate
from observer.errors import ObserverDesignError
from observer.model import phi_and_slope_c, phi_coefficients
from observer.params import PlantParams

TRACK_RANGE = 2.0  # p̂ is held within a factor 2 of the model's p₀
_ZETA = math.sqrt(0.5)  # Butterworth sections
_NEWTON_MAX = 8
# Constants (one float64 array, as in observer.discrete.kernel): indices
_P0, _D, _G, _WLO, _WHI, _MEM, _W0, _PMIN, _PMAX, _HOLD, _TRACK = range(11)
_PHI = slice(11, 16)  # observer.model.phi_coefficients with k2 → k2/k1: φ/k1 and its slope
_NK = 16
# State: integrator, four filter sections (q1, q2 each), their previous inputs, the fit, deflection, motor.
(_TI, _VI, _RH1, _RH2, _RL1, _RL2, _AH1, _AH2, _AL1, _AL2, _RPREV, _RHPREV, _APREV, _AHPREV, _SFF, _SFY, _PHAT,
 _DELTA, _TMJ, _AGE, _WM, _HOLDLEFT, _TLPREV) = range(23)
_NS = 23


@dataclass(frozen=True, slots=True)
class LinkDesign:
    """The ``link`` observer's constants, with what the design checked (all SI).

    Attributes
    ----------
    p0 : float
        The model's J_l/k1 [s²] (deflection per unit of link acceleration).
    band : tuple of float
        The tracking band (f_lo, f_hi) [Hz].
    memory : float
        The fit's forgetting time constant T_mem [s] (0: no tracking, p̂ = p₀).
    sigma_y : float
        Standard deviation of the fit's output noise y per sample [rad].
    prior_weight : float
        w₀ = σ_y²/(u p₀)² [(rad/s²)²].
    deflection_noise : float
        p₀·σ_ā: the deflection's noise per sample at the matched model [rad].
    spectral_radii : tuple of float
        The four filter sections' update matrices at h = Δt (each < 1: the recursion is stable).
    constants : numpy.ndarray
        What :func:`link_step` reads.
    """

    p0: float
    band: tuple[float, float]
    memory: float
    sigma_y: float
    prior_weight: float
    deflection_noise: float
    spectral_radii: tuple[float, ...]
    constants: FloatArray


@njit(cache=True)
def _section(s: FloatArray, i: int, u: float, u_prev: float, w: float, h: float, high: bool) -> float:
    """One second-order Butterworth section (state s[i], s[i+1]) by the trapezoidal rule over h:
    q1' = q2, q2' = w²(u − q1) − 2ζw q2; the low-pass is q1, the high-pass u − q1 − (2ζ/w) q2."""
    q1, q2 = s[i], s[i + 1]
    zw = _ZETA * w
    w2 = w * w
    hh = 0.5 * h
    r1 = q1 + hh * q2
    r2 = q2 + hh * (w2 * (u_prev - q1) - 2.0 * zw * q2) + hh * w2 * u
    m22 = 1.0 + h * zw
    m21 = hh * w2
    idet = 1.0 / (m22 + hh * m21)
    n1 = (m22 * r1 + hh * r2) * idet
    n2 = (r2 - m21 * r1) * idet
    s[i] = n1
    s[i + 1] = n2
    if high:
        return u - n1 - (2.0 * _ZETA / w) * n2
    return n1


@njit(cache=True)
def tracking_filters(k: FloatArray, s: FloatArray, r: float, a: float, h: float) -> tuple[float, float]:
    """(y, f) = (B[r], B[ā]) at this sample, the band-pass B of the module docstring; updates the filter states."""
    rh = _section(s, _RH1, r, s[_RPREV], k[_WLO], h, True)
    y = _section(s, _RL1, rh, s[_RHPREV], k[_WHI], h, False)
    ah = _section(s, _AH1, a, s[_APREV], k[_WLO], h, True)
    f = _section(s, _AL1, ah, s[_AHPREV], k[_WHI], h, False)
    s[_RPREV] = r
    s[_RHPREV] = rh
    s[_APREV] = a
    s[_AHPREV] = ah
    return y, f


@njit(cache=True)
def fit_pair(k: FloatArray, s: FloatArray, theta_m: float, acc: float, h: float) -> tuple[float, float]:
    """The fit's (y, f) at this sample: θi and vi advanced by the interval-mean integrator with ā, then
    :func:`tracking_filters` of (θm − θi, ā)."""
    ti = s[_TI] + h * s[_VI] + 0.5 * h * h * acc
    s[_VI] += h * acc
    s[_TI] = ti
    return tracking_filters(k, s, theta_m - ti, acc, h)


@njit(cache=True)
def link_step(k: FloatArray, s: FloatArray, theta_m: float, acc: float, h: float, measured: bool
              ) -> tuple[float, float, float, float]:
    """One step of length h (module docstring) on the state ``s`` (updated in place); returns (θl, ωl, θm, ωm)."""
    # the motor: the sample, or the prediction over a gap
    if measured:
        wm = (theta_m - s[_TMJ]) / (s[_AGE] + h)
        tm = theta_m
        s[_TMJ] = theta_m
        s[_AGE] = 0.0
        s[_WM] = wm
    else:
        wm = s[_WM]
        s[_AGE] += h
        tm = s[_TMJ] + wm * s[_AGE]
        s[_HOLDLEFT] = k[_HOLD]
    # 1. deflection from the link equation, with the ratio of the last step
    p = s[_PHAT]
    dh = k[_D] / h
    d0 = s[_DELTA]
    rhs = p * acc + dh * d0
    g = k[_G]
    pk = k[_PHI]
    delta = d0
    for _ in range(_NEWTON_MAX):
        ph, dph = phi_and_slope_c(pk, delta)
        res = delta * (1.0 + dh) + ph - rhs
        slope = 1.0 + dh + dph
        if g != 0.0:
            res -= g * math.sin(tm - delta)
            slope += g * math.cos(tm - delta)
        step = res / slope
        delta -= step
        if abs(step) <= 1e-15 + 1e-12 * abs(delta):
            break
    s[_DELTA] = delta
    # 2. the fit of p on the band-passed drift-free pair (y, f)
    y, f = fit_pair(k, s, tm, acc, h)
    if k[_TRACK] > 0.0:
        if s[_HOLDLEFT] > 0.0:
            s[_HOLDLEFT] -= h
        else:
            lam = math.exp(-h / k[_MEM])
            s[_SFF] = lam * s[_SFF] + f * f
            s[_SFY] = lam * s[_SFY] + f * y
            p = (k[_W0] * k[_P0] + s[_SFY]) / (k[_W0] + s[_SFF])
            s[_PHAT] = min(max(p, k[_PMIN]), k[_PMAX])
    tl = tm - delta
    wl = (tl - s[_TLPREV]) / h
    s[_TLPREV] = tl
    return tl, wl, tm, wm


@njit(cache=True)
def link_run(k: FloatArray, s: FloatArray, theta_m: FloatArray, acc: FloatArray, h: FloatArray,
             out: FloatArray) -> None:
    """:func:`link_step` over arrays (replay): ``out[i]`` = (θl, ωl, θm, ωm) after sample i, the same bits."""
    for i in range(theta_m.shape[0]):
        tl, wl, tm, wm = link_step(k, s, theta_m[i], acc[i], h[i], True)
        out[i, 0] = tl
        out[i, 1] = wl
        out[i, 2] = tm
        out[i, 3] = wm


def _section_matrix(w: float, h: float) -> FloatArray:
    """The trapezoidal update q_k = M q_{k−1} + (input terms) of :func:`_section`."""
    zw = _ZETA * w
    left = np.array([[1.0, -0.5 * h], [0.5 * h * w * w, 1.0 + h * zw]])
    right = np.array([[1.0, 0.5 * h], [-0.5 * h * w * w, 1.0 - h * zw]])
    return np.asarray(np.linalg.solve(left, right), dtype=np.float64)


def _output_noise(k: FloatArray, dt: float, sigma_acc: float, sigma_theta: float, n: int = 20000) -> float:
    """σ_y of y = B[θm − θi] per sample for white noise of σ_ā on ā and σ_θ on θm: σ² Σ g_j² over the impulse
    responses g of the filter chain (exact for white inputs, the tail past ``n`` samples below 1e-12 of it)."""
    total = 0.0
    for impulse_acc, sigma in ((True, sigma_acc), (False, sigma_theta)):
        s = np.zeros(_NS)
        acc_sq = 0.0
        for j in range(n):
            a = 1.0 if (impulse_acc and j == 0) else 0.0
            th = 1.0 if (not impulse_acc and j == 0) else 0.0
            y, _ = fit_pair(k, s, th, a, dt)
            acc_sq += y * y
        total += sigma * sigma * acc_sq
    return math.sqrt(total)


def design_link(params: PlantParams, dt: float, sigma_acc: float, sigma_theta: float, band: tuple[float, float],
                memory: float, uncertainty: float) -> LinkDesign:
    """The ``link`` observer's design at sample period ``dt`` [s] for acceleration noise ``sigma_acc`` [rad/s²]
    and motor-encoder noise ``sigma_theta`` [rad] per sample, tracking band (f_lo, f_hi) [Hz], memory T_mem [s]
    (0: p not tracked) and the relative uncertainty ``uncertainty`` of p₀ = J_l/k1.

    Raises :class:`ObserverDesignError` naming the condition that fails: J_l, k1 > 0; a unique deflection
    (dK/dδ = k1 + φ' above m g l for every δ); 0 < f_lo ≤ f_hi/2, f_hi ≤ rate/20 (the interval-mean
    integration's error (ωh)²/12 ≤ 0.8 % in the band); T_mem ≥ 2/f_lo; u > 0; every filter section's update
    matrix of spectral radius < 1 at Δt (float64).
    """
    def fail(why: str) -> ObserverDesignError:
        return ObserverDesignError(f"link observer design: {why}")

    jl, k1 = float(params.J_l), float(params.k1)
    if not (math.isfinite(jl) and jl > 0 and math.isfinite(k1) and k1 > 0):
        raise fail(f"the link equation needs J_l > 0 and k1 > 0, got J_l = {jl:g} kg*m^2, k1 = {k1:g} N*m/rad")
    min_slope = k1 + min(0.0, 3.0 * params.k2 * params.theta_B ** 2)
    if not min_slope > abs(params.mgl):
        raise fail(f"dK/dd >= {min_slope:g} N*m/rad does not exceed m*g*l = {abs(params.mgl):g} N*m: the "
                   "deflection is not unique")
    rate = 1.0 / dt
    f_lo, f_hi = float(band[0]), float(band[1])
    if not (0.0 < f_lo <= 0.5 * f_hi):
        raise fail(f"tracking band {f_lo:g}-{f_hi:g} Hz: need 0 < f_lo <= f_hi/2")
    if f_hi > rate / 20.0:
        raise fail(f"tracking band's upper edge {f_hi:g} Hz above rate/20 = {rate / 20:g} Hz (the interval-mean "
                   "integration's error (w*h)^2/12 would exceed 0.8 %)")
    track = memory > 0.0
    if track and memory < 2.0 / f_lo:
        raise fail(f"tracking memory {memory:g} s below 2/f_lo = {2 / f_lo:g} s (two periods of the band's edge)")
    if not uncertainty > 0.0:
        raise fail(f"the uncertainty of J_l/k1 must be > 0, got {uncertainty:g}")
    p0 = jl / k1
    scaled = phi_coefficients(dataclasses.replace(params, k2=params.k2 / k1))  # φ/k1 and its slope
    k = np.zeros(_NK)
    k[_P0], k[_D], k[_G] = p0, params.D / k1, params.mgl / k1
    k[_WLO], k[_WHI] = 2.0 * math.pi * f_lo, 2.0 * math.pi * f_hi
    k[_MEM] = memory if track else 1.0
    k[_PMIN], k[_PMAX] = p0 / TRACK_RANGE, p0 * TRACK_RANGE
    k[_HOLD] = 1.0 / f_lo
    k[_TRACK] = 1.0 if track else 0.0
    k[_PHI] = scaled
    radii = tuple(float(max(abs(np.linalg.eigvals(_section_matrix(w, dt)))))
                  for w in (k[_WLO], k[_WHI], k[_WLO], k[_WHI]))
    if not all(r < 1.0 for r in radii):
        raise fail(f"a filter section's update is not contracting at dt = {dt:g} s (spectral radii {radii})")
    sigma_y = _output_noise(k, dt, sigma_acc, sigma_theta)
    w0 = (sigma_y / (uncertainty * p0)) ** 2 if sigma_y > 0 else (1e-30 / (uncertainty * p0)) ** 2
    k[_W0] = w0
    return LinkDesign(p0, (f_lo, f_hi), memory if track else 0.0, sigma_y, w0, p0 * sigma_acc, radii, k)


class LinkObserver:
    """The ``link`` observer (module docstring); the arithmetic is the compiled :func:`link_step`.

    Parameters
    ----------
    name : str
        Reported name (``link``).
    design : LinkDesign
        From :func:`design_link`.
    dt : float
        Nominal sample period Δt [s].
    """

    __slots__ = ("_h", "_k", "_s", "design", "name")

    def __init__(self, name: str, design: LinkDesign, dt: float) -> None:
        self.name = name
        self.design = design
        self._k = design.constants
        self._h = float(dt)
        self._s = np.zeros(_NS)
        self.reset((0.0, 0.0, 0.0, 0.0))
        link_step(self._k, self._s.copy(), 0.0, 0.0, self._h, True)  # compile/load before the loop

    @property
    def ratio(self) -> float:
        """The tracked J_l/k1 [s²]."""
        return float(self._s[_PHAT])

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm] at t_0 (at rest: the filters in their steady state)."""
        s = np.zeros(_NS)
        s[_TI], s[_VI] = float(x0[0]), float(x0[1])
        s[_TMJ], s[_WM] = float(x0[2]), float(x0[3])
        s[_DELTA] = float(x0[2]) - float(x0[0])
        s[_RPREV] = s[_DELTA]
        s[_RH1] = s[_DELTA]  # the high-pass's low-pass state at its input: no start transient
        s[_PHAT] = self._k[_P0]
        s[_TLPREV] = float(x0[0])
        s[_HOLDLEFT] = self._k[_HOLD]  # the filters' start, as after a gap
        self._s = s

    def snapshot(self) -> FloatArray:
        return self._s.copy()

    def restore(self, snap: FloatArray) -> None:
        self._s = snap.copy()

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance by Δt with θm_k and ā_k (``tau`` is not used: the link equation holds no motor torque)."""
        return _estimate(*link_step(self._k, self._s, theta_m, acc_l, self._h, True))

    def step_at(self, theta_m: float, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h [s] (``h_mid`` is not needed: ā_k is the interval's acceleration)."""
        return _estimate(*link_step(self._k, self._s, theta_m, acc_l, h, True))

    def predict(self, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h without a motor sample (a gap)."""
        return _estimate(*link_step(self._k, self._s, 0.0, acc_l, h, False))

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray, h: FloatArray | None = None,
            h_mid: FloatArray | None = None) -> FloatArray:
        """:meth:`step_at` over arrays: (n, 4), the same bits as n calls."""
        n = theta_m.shape[0]
        out = np.empty((n, 4))
        hs = np.full(n, self._h) if h is None else np.ascontiguousarray(h, dtype=np.float64)
        link_run(self._k, self._s, np.ascontiguousarray(theta_m, dtype=np.float64),
                 np.ascontiguousarray(acc_l, dtype=np.float64), hs, out)
        return out
