r"""Observer (7) at a fixed rate: exact inverse of the second difference on the link side, Radau IIA on the motor side.

One step k−1 → k (Δt = h, inputs θm_k, a_k, τ held over [t_{k−1}, t_k)):

1. **Link side**, the exact inverse of a_k = (θl_k − 2θl_{k−1} + θl_{k−2})/h²:

   .. math:: v^-_k = v_{k-1} + h a_k,\qquad \theta_l^- = \theta_{l,k-1} + h v^-_k

   v is the backward-difference velocity (θl_k − θl_{k−1})/h. Fed the load encoder, this reproduces it exactly;
   the observer only has to find the two constants (θl_0, v_0), which it does through the motor side. Inside the
   interval the link moves on the parabola of acceleration a_k through θl_{k−1} and θl_k:
   θl(t_{k−1}+s) = θl_{k−1} + (v_k − a_k h/2) s + a_k s²/2, ωl = v_k − a_k h/2 + a_k s.

2. **Motor side**, rows 3-4 of (7) without the correction term,

   .. math::
       \dot\theta_m = \omega_m,\qquad
       J_m\dot\omega_m = D(\omega_l - \omega_m) + k_1(\theta_l - \theta_m) - \phi(\theta_m - \theta_l)
                         - \psi(\omega_m) + \tau,

   advanced over [t_{k−1}, t_k] by the 2-stage Radau IIA method (order 3, L-stable, stiffly accurate;
   c = (1/3, 1), A = [[5/12, −1/12], [3/4, 1/4]]). θm is eliminated from the stage equations, leaving the two
   stage increments z_j of ωm, solved by Newton with the analytic slopes φ', ψ' of ``observer.model``:

   .. math::
       F_i(z) = z_i - h\sum_j a_{ij}\,g(t_j, \theta_{m,0} + h(c_j\omega_{m,0} + \textstyle\sum_m a_{jm}z_m),
       \omega_{m,0} + z_j) = 0

   The motor mode (−D/J_m ≈ −5.8e5 s⁻¹ for Table 1) is damped, not amplified (R(−∞) = 0), and the δ mode
   (−k1/D ≈ −2.5e3 s⁻¹, h·k1/D = 2.5 at 1 kHz) is followed to 3rd order, which backward Euler does not do.

3. **Correction** with the innovation of the same instant, implicit in θm_k (stable for any L3 > 0):

   .. math:: e_k = \frac{\theta_{m,k} - \theta_m^-}{1 + hL_3},\qquad x_k = x^-_k + hL\,e_k

Variants (``Nonlinearity``): the proposed observer uses φ and ψ = F_m (2); the conventional one (the paper's
ref. [9] is not available) is the same observer with ψ ≡ 0; the Luenberger observer keeps only the linear part:
φ ≡ 0 and ψ(ω) = f_v ω.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

from observer import model
from observer.discrete.base import Estimate
from observer.params import PlantParams

# Radau IIA, 2 stages.
_C1 = 1.0 / 3.0
_A11, _A12, _A21, _A22 = 5.0 / 12.0, -1.0 / 12.0, 3.0 / 4.0, 1.0 / 4.0
_NEWTON_MAX = 8
_NEWTON_RTOL = 1e-12  # on |Δz| relative to 1 + |ωm|: the float floor of the residual is ~1e-13


class Nonlinearity(enum.IntEnum):
    """Which nonlinear terms of Ω the motor-side model contains."""

    FULL = 0  # φ and ψ = F_m: the proposed observer (7)
    STIFFNESS_ONLY = 1  # φ, ψ ≡ 0: the conventional observer
    LINEAR = 2  # φ ≡ 0, ψ = f_v ω: the linear part only (Luenberger)


class ImplicitObserver:
    """Observer (7) discretised as described in the module docstring (pure Python floats).

    Parameters
    ----------
    name : str
        Reported name (``proposed``, ``conventional``, ``luenberger``).
    params : PlantParams
        Uses J_m, D, k1 and the friction/stiffness parameters; never J_l.
    gain : sequence of 4 floats
        L = [L1, L2, L3, L4] in [1/s, 1/s², 1/s, 1/s²].
    dt : float
        Sample period h [s].
    nonlinearity : Nonlinearity
        Terms of Ω kept in the model.
    """

    __slots__ = ("_h", "_l1", "_l2", "_l3", "_l4", "_mode", "_p", "_x", "name", "newton_iterations")

    def __init__(self, name: str, params: PlantParams, gain: Sequence[float], dt: float,
                 nonlinearity: Nonlinearity) -> None:
        self.name = name
        self._p = params
        self._h = float(dt)
        self._l1, self._l2, self._l3, self._l4 = (float(g) for g in gain)
        self._mode = nonlinearity
        self._x = (0.0, 0.0, 0.0, 0.0)  # θl, v (backward-difference link velocity), θm, ωm
        self.newton_iterations = 0  # total, for diagnostics and the bench

    @property
    def state(self) -> tuple[float, float, float, float]:
        """Internal state (θl, v, θm, ωm) after the last step; v is the backward-difference link velocity."""
        return self._x

    def set_state(self, x: Sequence[float]) -> None:
        """Overwrite the internal state (θl, v, θm, ωm); used to linearise the step map."""
        self._x = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm] at t_0 (v_0 = ωl_0, exact from rest)."""
        self.set_state(x0)

    def _forces(self, delta: float, w: float) -> tuple[float, float, float, float]:
        """φ(δ), φ'(δ), ψ(ω), ψ'(ω) of the configured variant."""
        p = self._p
        mode = self._mode
        if mode == Nonlinearity.LINEAR:
            return 0.0, 0.0, p.f_v * w, p.f_v
        f, df = model.phi_and_slope(p, delta)
        if mode == Nonlinearity.STIFFNESS_ONLY:
            return f, df, 0.0, 0.0
        s, ds = model.friction_and_slope(p, w)
        return f, df, s, ds

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance to t_k with θm_k, a_k and the torque held over [t_{k−1}, t_k); see the module docstring."""
        p = self._p
        h = self._h
        tl0, v0, tm0, wm0 = self._x
        # 1. link side: exact inverse of the second difference, and the parabola inside the interval
        v = v0 + h * acc_l
        tl = tl0 + h * v
        w_start = v - 0.5 * h * acc_l
        s1 = _C1 * h
        tl1 = tl0 + s1 * (w_start + 0.5 * acc_l * s1)
        wl1 = w_start + acc_l * s1
        wl2 = v + 0.5 * h * acc_l
        # 2. motor side: Radau IIA, Newton on the stage increments z1, z2 of ωm
        inv_j = 1.0 / p.J_m
        k1 = p.k1
        d = p.D
        z1 = acc_l * s1  # initial guess: the motor accelerates with the link
        z2 = acc_l * h
        tm2 = tm0
        for it in range(_NEWTON_MAX):
            tm1 = tm0 + h * (_C1 * wm0 + _A11 * z1 + _A12 * z2)
            tm2 = tm0 + h * (wm0 + _A21 * z1 + _A22 * z2)
            wm1 = wm0 + z1
            wm2 = wm0 + z2
            f1, df1, s_1, ds1 = self._forces(tm1 - tl1, wm1)
            f2, df2, s_2, ds2 = self._forces(tm2 - tl, wm2)
            g1 = (d * (wl1 - wm1) + k1 * (tl1 - tm1) - f1 - s_1 + tau) * inv_j
            g2 = (d * (wl2 - wm2) + k1 * (tl - tm2) - f2 - s_2 + tau) * inv_j
            r1 = z1 - h * (_A11 * g1 + _A12 * g2)
            r2 = z2 - h * (_A21 * g1 + _A22 * g2)
            # dg_j/dz_m = gθ_j h a_jm + gω_j δ_jm with gθ = −(k1 + φ')/J_m, gω = −(D + ψ')/J_m
            p1 = -(k1 + df1) * inv_j * h
            p2 = -(k1 + df2) * inv_j * h
            q1 = -(d + ds1) * inv_j
            q2 = -(d + ds2) * inv_j
            m11 = p1 * _A11 + q1
            m12 = p1 * _A12
            m21 = p2 * _A21
            m22 = p2 * _A22 + q2
            j11 = 1.0 - h * (_A11 * m11 + _A12 * m21)
            j12 = -h * (_A11 * m12 + _A12 * m22)
            j21 = -h * (_A21 * m11 + _A22 * m21)
            j22 = 1.0 - h * (_A21 * m12 + _A22 * m22)
            det = j11 * j22 - j12 * j21
            dz1 = (j22 * r1 - j12 * r2) / det
            dz2 = (j11 * r2 - j21 * r1) / det
            z1 -= dz1
            z2 -= dz2
            if abs(dz1) + abs(dz2) <= _NEWTON_RTOL * (1.0 + abs(wm0)):
                self.newton_iterations += it + 1
                break
        else:
            self.newton_iterations += _NEWTON_MAX
        tm = tm0 + h * (wm0 + _A21 * z1 + _A22 * z2)
        wm = wm0 + z2
        # 3. correction with the innovation of the same instant (implicit in θm_k)
        he = h * (theta_m - tm) / (1.0 + h * self._l3)
        tl += self._l1 * he
        v += self._l2 * he
        tm += self._l3 * he
        wm += self._l4 * he
        self._x = (tl, v, tm, wm)
        return Estimate(tl, v + 0.5 * h * acc_l, tm, wm)


class RigidObserver:
    """Rigid baseline: θ̂l = θ̂m = θm_k, ω̂l = ω̂m = (θm_k − θm_{k−1})/Δt (backward difference)."""

    __slots__ = ("_h", "_prev", "name")

    def __init__(self, name: str, dt: float) -> None:
        self.name = name
        self._h = float(dt)
        self._prev = 0.0

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm]; only θm_0 is used."""
        self._prev = float(x0[2])

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """θ̂l = θm; the velocities are the backward difference of θm (acc_l and tau are not used)."""
        w = (theta_m - self._prev) / self._h
        self._prev = theta_m
        return Estimate(theta_m, w, theta_m, w)
