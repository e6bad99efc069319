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
from observer.model import friction_and_slope_c, phi_and_slope_c
from observer.params import PlantParams

# Radau IIA, 2 stages.
_C1 = 1.0 / 3.0
_A11, _A12, _A21, _A22 = 5.0 / 12.0, -1.0 / 12.0, 3.0 / 4.0, 1.0 / 4.0
_NEWTON_MAX = 8
_NEWTON_RTOL = 1e-12  # on |Δz| relative to 1 + |ωm|: the float floor of the residual is ~1e-13
_REFRESH_RATE = 1e-3  # simplified Newton: a new Jacobian when |Δz| shrinks by less than this factor
# Slot writers of the (frozen, slotted) Estimate, for the hot path; see the end of ImplicitObserver.step.
_new = object.__new__
_set_theta_l = Estimate.__dict__["theta_l"].__set__
_set_omega_l = Estimate.__dict__["omega_l"].__set__
_set_theta_m = Estimate.__dict__["theta_m"].__set__
_set_omega_m = Estimate.__dict__["omega_m"].__set__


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

    __slots__ = ("_k", "_mode", "_p", "_x", "name", "newton_iterations")

    def __init__(self, name: str, params: PlantParams, gain: Sequence[float], dt: float,
                 nonlinearity: Nonlinearity) -> None:
        self.name = name
        self._p = params
        self._mode = nonlinearity
        self._x = (0.0, 0.0, 0.0, 0.0)  # θl, v (backward-difference link velocity), θm, ωm
        self.newton_iterations = 0  # total, for diagnostics and the bench
        # Everything parameter-derived, computed once: the step unpacks this tuple into locals.
        h = float(dt)
        l1, l2, l3, l4 = (float(g) for g in gain)
        inv_j = 1.0 / params.J_m
        self._k = (nonlinearity == Nonlinearity.FULL, nonlinearity == Nonlinearity.LINEAR,
                   model.friction_coefficients(params), model.phi_coefficients(params),
                   h, _C1 * h, h * _A11, h * _A12, h * _A21, h * _A22, h * _A11 * inv_j, h * _A12 * inv_j,
                   h * _A21 * inv_j, h * _A22 * inv_j, params.D, params.k1, params.f_v, h * l1, h * l2, h * l3,
                   h * l4, 1.0 / (1.0 + h * l3))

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

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance to t_k with θm_k, a_k and the torque held over [t_{k−1}, t_k); see the module docstring.

        Newton: the first iteration with the Jacobian at the initial guess, the next ones reuse it (simplified
        Newton, the slopes hardly change over one correction) unless |Δz| shrank by less than 10⁻³ (then the
        Jacobian is re-evaluated). It stops when |Δz|₁ ≤ tol = 10⁻¹²(1 + |ωm|), or,
        from the second iteration on, when the observed contraction rate θ = |Δz|/|Δz_prev| < 1 bounds the
        remaining error: θ/(1 − θ)·|Δz| ≤ tol (Hairer & Wanner's test, as in RADAU5).
        """
        full, linear, fk, pk, h, s1, b11, b12, b21, b22, c11, c12, c21, c22, d, k1, f_v, hl1, hl2, hl3, hl4, c3 = \
            self._k
        fs = friction_and_slope_c
        ps = phi_and_slope_c
        tl0, v0, tm0, wm0 = self._x
        # 1. link side: exact inverse of the second difference, and the parabola inside the interval
        ha = h * acc_l
        v = v0 + ha
        tl = tl0 + h * v
        w_start = v - 0.5 * ha
        tl1 = tl0 + s1 * (w_start + 0.5 * acc_l * s1)
        wl1 = w_start + acc_l * s1
        wl2 = v + 0.5 * ha
        # 2. motor side: Radau IIA on the stage increments z1, z2 of ωm. With δ_j = θm_j − θl_j and
        #    G_j = J_m g_j, the residual is r = z − (hA/J_m) G; c_jm = h a_jm / J_m.
        e1 = tm0 - tl1 + s1 * wm0
        e2 = tm0 - tl + h * wm0
        u1 = d * (wl1 - wm0) + tau  # the parts of G_j that do not depend on z
        u2 = d * (wl2 - wm0) + tau
        z1 = acc_l * s1  # initial guess: the motor accelerates with the link
        z2 = ha
        tol = _NEWTON_RTOL * (1.0 + abs(wm0))
        i11 = i12 = i21 = i22 = 0.0
        jacobian = True
        last = 0.0
        it = 0
        while it < _NEWTON_MAX:
            it += 1
            dl1 = e1 + b11 * z1 + b12 * z2
            dl2 = e2 + b21 * z1 + b22 * z2
            if full:
                f1, df1 = ps(pk, dl1)
                f2, df2 = ps(pk, dl2)
                s_1, ds1 = fs(fk, wm0 + z1)
                s_2, ds2 = fs(fk, wm0 + z2)
            elif linear:
                f1 = df1 = f2 = df2 = 0.0
                s_1 = f_v * (wm0 + z1)
                s_2 = f_v * (wm0 + z2)
                ds1 = ds2 = f_v
            else:
                f1, df1 = ps(pk, dl1)
                f2, df2 = ps(pk, dl2)
                s_1 = ds1 = s_2 = ds2 = 0.0
            g1 = u1 - d * z1 - k1 * dl1 - f1 - s_1
            g2 = u2 - d * z2 - k1 * dl2 - f2 - s_2
            r1 = z1 - (c11 * g1 + c12 * g2)
            r2 = z2 - (c21 * g1 + c22 * g2)
            if jacobian:
                # J = I + (hA/J_m) M, M_jm = (k1 + φ'_j) h a_jm + (D + ψ'_j) δ_jm; kept while Newton contracts fast
                jacobian = False
                p1 = k1 + df1
                p2 = k1 + df2
                m11 = p1 * b11 + d + ds1
                m12 = p1 * b12
                m21 = p2 * b21
                m22 = p2 * b22 + d + ds2
                j11 = 1.0 + (c11 * m11 + c12 * m21)
                j12 = c11 * m12 + c12 * m22
                j21 = c21 * m11 + c22 * m21
                j22 = 1.0 + (c21 * m12 + c22 * m22)
                idet = 1.0 / (j11 * j22 - j12 * j21)
                i11 = j22 * idet
                i12 = -j12 * idet
                i21 = -j21 * idet
                i22 = j11 * idet
            dz1 = i11 * r1 + i12 * r2
            dz2 = i21 * r1 + i22 * r2
            z1 -= dz1
            z2 -= dz2
            dz = abs(dz1) + abs(dz2)
            if dz <= tol or (dz < last and dz * dz <= tol * (last - dz)):  # θ/(1−θ)·|Δz| ≤ tol
                break
            jacobian = dz > _REFRESH_RATE * last > 0.0  # slow contraction (start-up): refresh the Jacobian
            last = dz
        self.newton_iterations += it
        tm = tm0 + h * wm0 + b21 * z1 + b22 * z2
        # 3. correction with the innovation of the same instant (implicit in θm_k)
        e = (theta_m - tm) * c3
        tl += hl1 * e
        v += hl2 * e
        tm += hl3 * e
        wm = wm0 + z2 + hl4 * e
        self._x = (tl, v, tm, wm)
        # Estimate(tl, v + h a/2, tm, wm), filling the slots directly: the generated __init__ of a frozen
        # dataclass (object.__setattr__ per field) costs about twice as much. Same object, same equality.
        est = _new(Estimate)
        _set_theta_l(est, tl)
        _set_omega_l(est, v + 0.5 * ha)
        _set_theta_m(est, tm)
        _set_omega_m(est, wm)
        return est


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
        est = _new(Estimate)  # Estimate(theta_m, w, theta_m, w), slots filled directly as in ImplicitObserver.step
        _set_theta_l(est, theta_m)
        _set_omega_l(est, w)
        _set_theta_m(est, theta_m)
        _set_omega_m(est, w)
        return est
