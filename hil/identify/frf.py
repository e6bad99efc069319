r"""The frequency response from the multisine experiment, and what it says about the two-mass model.

The excitation r is periodic (one period of P samples, lines k·f₀ on exact FFT bins), so each measured period of
the steady response (one per leg of the experiment, after the leg has settled) is a Welch segment with a
rectangular window and no leakage. A leg moves at its drift, so the positions are not periodic but their
differences over each period are: the FFT is taken of those and divided by e^{jωT} − 1 (exact on the lines).
The loop runs closed (a PD moves the motor along its legs), so the torque u is correlated with the encoders'
noise and S_yu/S_uu would be biased; the FRFs are taken from the reference, which is not:

.. math:: \hat H = \frac{\hat S_{yr}}{\hat S_{ur}},\qquad \hat S_{yr} = \frac1M\sum_{m=1}^{M} Y_m R_m^*,\qquad
          \gamma^2 = \frac{|\hat S_{yr}|^2}{\hat S_{yy}\hat S_{rr}},

for y the motor and the load encoder (both H₁ estimates of the plant against the excitation). u is the torque
applied over each period, r the excitation applied with it (both one period after the command).
A period whose motor speed came within ``SIDE`` of the drift of zero is left out of the averages (and listed): friction
crossed its steep part there, or the leg broke into a friction-induced vibration, and the period is not the plant's
linear response.

The plant's FRF from a torque held over each period (zero-order hold) to the sampled position is the continuous
one folded by sampling; for a double integrator it is exactly

.. math:: G_0(\omega) = -\frac{T^2\cos(\omega T/2)}{4\sin^2(\omega T/2)}\,e^{-j\omega T/2},

so N(ω) = H_m(ω)/G_0(ω) is 1/J for a rigid body (the starting values are read off it).

Friction blurs the FRF: on ``configs/soft_shaft.yaml`` the motor's Coulomb friction (f_c = 1.5 N m under a
multisine of 2 N m RMS) acts like a damper of ≈ 0.5 N m s/rad that dominates J_Σω² below ~20 Hz and, where the
motor nearly sticks, like a clamp: a linear model fitted to the raw FRF put J_Σ 17 % and the resonance 10 % off.
The friction map comes first, so its fit is taken out of the torque before the FRF is estimated: the torque that
moved the shaft over period k is τ_k − F̂_m(v_k), v_k the motor's mean speed over it (its encoder's difference).
Then the two-mass model with a viscous damper c on the motor (what remains of friction),

.. math:: H_m(s) = \Big(J_m s^2 + c s + \frac{Z(s)\,J_l s^2}{J_l s^2 + Z(s)}\Big)^{-1},\qquad
          H_l(s) = H_m(s)\,\frac{Z(s)}{J_l s^2 + Z(s)},\qquad Z(s) = D s + k_1,

is fitted to both FRFs at once — sampled exactly (the zero-order hold through the matrix exponential), its complex
logarithm against the measured one, each line weighted by its coherence (a soft-L1 loss for lines a nonlinearity
bent), by ``scipy.optimize.least_squares`` over log(J_m, J_l, k1, D, c) — from a start read off |N|: the mass
line at the lowest lines above ``MASS_FROM``, the anti-resonance at the minimum of |N| and the resonance at its
maximum above it. The mass line is then J_Σ = J_m + J_l; the anti-resonance √(k1/J_l) and the resonance
√(k1(1/J_m + 1/J_l)) are the fitted model's, given where they lie below Nyquist. Without a resonance below Nyquist
(|N| has no peak: Table 1's shaft) only the rigid body J_Σ s² + c s is fitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from hil.identify.design import Design
from hil.identify.friction import friction_curve
from hil.identify.record import Record
from observer.errors import ConfigError
from observer.params import PlantParams

MASS_FROM = 5.0  # Hz: friction bends the low lines (the motor sticks at reversals)
PEAK = 2.0  # |N| at the resonance over its mass-line value, at least, for a resonance to be taken as seen
SIDE = 0.25  # of the drift: a period whose motor speed came nearer zero than this is left out


@dataclass(frozen=True, slots=True)
class FrequencyResponse:
    f: np.ndarray  # Hz, the excited lines
    motor: np.ndarray  # rad/(N m): motor torque → motor position
    load: np.ndarray  # rad/(N m): motor torque → load position
    coherence_motor: np.ndarray
    coherence_load: np.ndarray
    dt: float
    periods: int  # averaged
    dropped: tuple[int, ...] = ()  # the measured periods left out (their speed left the drift's side of zero)


@dataclass(frozen=True, slots=True)
class Features:
    j_total: float  # kg m^2
    damping: float  # N m s/rad, the low-frequency damping of the mass-line fit
    anti_resonance: float | None  # Hz
    resonance: float | None  # Hz
    j_m: float | None
    j_l: float | None
    k1: float | None
    nyquist: float


def zoh_double_integrator(f: np.ndarray, dt: float) -> np.ndarray:
    """G₀(ω) of the module docstring."""
    wt = 2 * np.pi * f * dt
    return -(dt**2) * np.cos(wt / 2) / (4 * np.sin(wt / 2) ** 2) * np.exp(-0.5j * wt)


def estimate(rec: Record, d: Design, friction: PlantParams | None = None) -> FrequencyResponse:
    """The H₁ estimates from the reference over the steady periods of the FRF record; with ``friction`` (the
    friction map's fit), of the plant without its friction (see the module docstring)."""
    p = d.period
    assert d.lines is not None
    c0 = rec.first_cycle
    # r applied over [t_k, t_{k+1}) is the excitation of cycle k − 1, as the torque
    assert d.excitation is not None
    r_full = np.concatenate([[0.0], d.excitation[:-1]])
    tau = rec.tau.copy()
    if friction is not None:  # the friction the motor met over each period, at its mean speed over the period
        speed = np.diff(rec.theta_m, append=np.nan) / rec.dt
        tau[:-1] -= friction_curve(friction, speed[:-1])
    idx = []
    for w in d.windows:
        if w - c0 < 0 or w - c0 + p + 1 > rec.theta_m.shape[0]:
            raise ConfigError(f"{rec.source}: the FRF record ends before its measured periods")
        if not rec.valid[w - c0:w - c0 + p + 1].all():
            raise ConfigError(f"{rec.source}: the FRF record has gaps in a measured period (a missing TPDO)")
        idx.append(np.arange(w, w + p))
    # friction stays on one side of zero speed through a period, or the period is not the plant's linear response:
    # a leg's speed swings by ±3.5 rad/s and, near friction's negative slope, may break into a friction-induced
    # vibration (at a 12 rad/s drift one leg in eight swung between 0 and 25 rad/s, and the anti-resonance of all
    # eight came out 4 % low)
    at = np.asarray(idx)
    drift = (d.reference[at[:, -1] + 1] - d.reference[at[:, 0]]) / (p * rec.dt)
    speed_m = (rec.theta_m[at - c0 + 1] - rec.theta_m[at - c0]) / rec.dt
    keep = (drift == 0.0) | ((np.sign(drift)[:, None] * speed_m).min(axis=1) > SIDE * np.abs(drift))
    if keep.sum() < 2:
        raise ConfigError(f"{rec.source}: the motor's speed left the drift's side of zero in {int((~keep).sum())} of "
                          f"the {len(idx)} measured periods (a friction-induced vibration?): raise identify.frf.drift "
                          "or lower identify.frf.amplitude")
    dropped = tuple(int(i) for i in np.flatnonzero(~keep))
    at = at[keep]
    r = r_full[at]
    u = tau[at - c0]
    # each leg moves at its drift: the positions' differences over a period are periodic, the positions are not
    ym = rec.theta_m[at - c0 + 1] - rec.theta_m[at - c0]
    yl = rec.theta_l[at - c0 + 1] - rec.theta_l[at - c0]
    bins = np.rint(d.lines * p * rec.dt).astype(int)
    fr, fu, fm, fl = (np.fft.rfft(x - x.mean(axis=1, keepdims=True), axis=1)[:, bins] for x in (r, u, ym, yl))
    s_ur = np.mean(fu * np.conj(fr), axis=0)
    s_rr = np.mean(np.abs(fr) ** 2, axis=0)

    integrate = 1.0 / (np.exp(2j * np.pi * d.lines * rec.dt) - 1.0)  # Δθ → θ on the lines

    def h(fy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fy = fy * integrate
        s_yr = np.mean(fy * np.conj(fr), axis=0)
        s_yy = np.mean(np.abs(fy) ** 2, axis=0)
        return s_yr / s_ur, np.abs(s_yr) ** 2 / np.maximum(s_yy * s_rr, 1e-300)

    hm, cm = h(fm)
    hl, cl = h(fl)
    return FrequencyResponse(d.lines.copy(), hm, hl, cm, cl, rec.dt, at.shape[0], dropped)


def _refine(f: np.ndarray, y: np.ndarray, i: int) -> float:
    """The extremum of a parabola through (f, log y) at i − 1, i, i + 1."""
    if i <= 0 or i >= f.shape[0] - 1:
        return float(f[i])
    a, b, c = np.log(y[i - 1:i + 2])
    den = a - 2 * b + c
    if den == 0:
        return float(f[i])
    return float(f[i] + 0.5 * (a - c) / den * (f[i + 1] - f[i]))


def _sampled_response(a: np.ndarray, b: np.ndarray, rows: tuple[int, ...], f: np.ndarray, dt: float
                      ) -> list[np.ndarray]:
    """The exact sampled FRFs C (zI − A_d)⁻¹ B_d of ẋ = Ax + Bu under a zero-order hold, for the state ``rows``."""
    n = a.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n], m[:n, n] = a * dt, b * dt
    e = expm(m)
    ad, bd = e[:n, :n], e[:n, n]
    z = np.exp(2j * np.pi * f * dt)
    rhs = np.broadcast_to(bd.astype(complex), (f.shape[0], n))[..., None]
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - ad, rhs)[..., 0]
    return [x[:, r] for r in rows]


def two_mass(f: np.ndarray, dt: float, j_m: float, j_l: float, k1: float, d: float, c: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """(H_m, H_l) of the two-mass model with a motor damper c at ``f`` [Hz], sampled exactly (zero-order hold)."""
    a = np.array([[0.0, 1.0, 0.0, 0.0], [-k1 / j_l, -d / j_l, k1 / j_l, d / j_l], [0.0, 0.0, 0.0, 1.0],
                  [k1 / j_m, d / j_m, -k1 / j_m, -(d + c) / j_m]])
    hm, hl = _sampled_response(a, np.array([0.0, 0.0, 0.0, 1.0 / j_m]), (2, 0), f, dt)
    return hm, hl


def rigid(f: np.ndarray, dt: float, j: float, c: float) -> np.ndarray:
    """The rigid body J s² + c s, sampled exactly."""
    return _sampled_response(np.array([[0.0, 1.0], [0.0, -c / j]]), np.array([0.0, 1.0 / j]), (0,), f, dt)[0]


def _log_residual(model: np.ndarray, measured: np.ndarray, weight: np.ndarray) -> np.ndarray:
    d = np.log(model) - np.log(measured)
    d = d.real + 1j * ((d.imag + np.pi) % (2 * np.pi) - np.pi)  # the phase difference in (−π, π]
    return np.concatenate([d.real * weight, d.imag * weight])


def features(fr: FrequencyResponse) -> Features:
    """Mass line, anti-resonance and resonance (see the module docstring)."""
    from scipy.optimize import least_squares

    n = fr.motor / zoh_double_integrator(fr.f, fr.dt)  # 1/J for a rigid body
    mag = np.abs(n)
    nyquist = 0.5 / fr.dt
    low = fr.f >= MASS_FROM
    if low.sum() < 5:
        raise ConfigError(f"the FRF has fewer than 5 lines above {MASS_FROM:g} Hz")
    j0 = float(np.median(1.0 / mag[low][:10]))
    i_min = int(np.argmin(np.where(low, mag, np.inf)))
    after = np.arange(mag.shape[0]) > i_min
    i_max = int(np.argmax(np.where(after, mag, -np.inf))) if after.any() else i_min
    seen = mag[i_min] * j0 < 1.0 / PEAK and after.any() and mag[i_max] * j0 > PEAK
    f = fr.f[low]
    wm = np.sqrt(np.clip(fr.coherence_motor[low], 0.0, 1.0))
    wl = np.sqrt(np.clip(fr.coherence_load[low], 0.0, 1.0))
    hm_meas, hl_meas = fr.motor[low], fr.load[low]
    if seen:
        fa, fres = _refine(fr.f, mag, i_min), _refine(fr.f, 1.0 / mag, i_max)
        wa, wr = 2 * np.pi * fa, 2 * np.pi * fres
        jm0 = j0 * wa**2 / wr**2
        jl0 = j0 - jm0
        k10 = wa**2 * jl0
        d0 = 0.1 * math.sqrt(k10 * jm0 * jl0 / j0)  # a damping ratio of 5 %
        z0 = np.log([jm0, jl0, k10, d0, max(j0 * 2 * np.pi * MASS_FROM, 1e-9)])

        def resid(z: np.ndarray) -> np.ndarray:
            hm, hl = two_mass(f, fr.dt, *np.exp(z))
            return np.concatenate([_log_residual(hm, hm_meas, wm), _log_residual(hl, hl_meas, wl)])

        r = least_squares(resid, z0, method="trf", x_scale="jac", loss="soft_l1", f_scale=0.05)
        j_m, j_l, k1, _d, c = (float(v) for v in np.exp(r.x))
        anti = math.sqrt(k1 / j_l) / (2 * math.pi)
        res = math.sqrt(k1 * (1 / j_m + 1 / j_l)) / (2 * math.pi)
        return Features(j_m + j_l, c, anti, res, j_m, j_l, k1, nyquist)

    def resid_rigid(z: np.ndarray) -> np.ndarray:
        j, c = np.exp(z)
        return _log_residual(rigid(f, fr.dt, j, c), hm_meas, wm)

    r = least_squares(resid_rigid, np.log([j0, max(j0 * 2 * np.pi * MASS_FROM, 1e-9)]), method="trf", x_scale="jac",
                      loss="soft_l1", f_scale=0.05)
    j, c = (float(v) for v in np.exp(r.x))
    return Features(j, c, None, None, None, None, None, nyquist)


def model_response(p: PlantParams, c: float, f: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The sampled FRFs (motor, load) of the two-mass model of ``p`` with a motor damper ``c`` (the report's
    overlay of the identified model)."""
    return two_mass(f, dt, p.J_m, p.J_l, p.k1, p.D, c)


def analytic(p: PlantParams) -> tuple[float, float]:
    """(anti-resonance, resonance) [Hz] of the two-mass model of ``p``."""
    return (math.sqrt(p.k1 / p.J_l) / (2 * math.pi), math.sqrt(p.k1 * (1 / p.J_m + 1 / p.J_l)) / (2 * math.pi))
