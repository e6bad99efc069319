r"""Observer (7) on the sample instants: exact inverse of the second difference on the link side, Radau IIA on the
motor side, each step as long as the interval between its two samples.

Samples are taken at instants t_0 < t_1 < …, not necessarily Δt apart (a SYNC leaves late, a TPDO is missing);
h_k = t_k − t_{k−1}. One step k−1 → k (inputs θm_k, a_k, τ held over [t_{k−1}, t_k)):

1. **Link side**, the exact inverse of the non-uniform second difference of the load encoder

   .. math::
       a_k = \frac{2}{h_k + h_{k-1}}\left(\frac{\theta_{l,k} - \theta_{l,k-1}}{h_k}
             - \frac{\theta_{l,k-1} - \theta_{l,k-2}}{h_{k-1}}\right)

   (the divided difference: exact for a constant acceleration, on any instants; on uniform instants
   a_k = (θl_k − 2θl_{k−1} + θl_{k−2})/h², see :class:`hil.accel.SecondDifference`). With
   :math:`\bar h_k = (h_k + h_{k-1})/2`, the distance between the midpoints of the two intervals,

   .. math:: v^-_k = v_{k-1} + \bar h_k a_k,\qquad \theta_l^- = \theta_{l,k-1} + h_k v^-_k

   v is the backward-difference velocity (θl_k − θl_{k−1})/h_k, the link speed at the middle of the interval. Fed
   the load encoder, this reproduces it exactly; the observer only has to find the two constants (θl_0, v_0),
   which it does through the motor side. Inside the interval the link moves on the parabola of acceleration a_k
   through θl_{k−1} and θl_k: θl(t_{k−1}+s) = θl_{k−1} + (v_k − a_k h_k/2) s + a_k s²/2, ωl = v_k − a_k h_k/2 + a_k s.

2. **Motor side**, rows 3-4 of (7) without the correction term,

   .. math::
       \dot\theta_m = \omega_m,\qquad
       J_m\dot\omega_m = D(\omega_l - \omega_m) + k_1(\theta_l - \theta_m) - \phi(\theta_m - \theta_l)
                         - \psi(\omega_m) + \tau,

   advanced over [t_{k−1}, t_k] by the implicit 2-stage Radau IIA method with the step h_k (order 3, L-stable,
   stiffly accurate; c = (1/3, 1), A = [[5/12, −1/12], [3/4, 1/4]]). θm is eliminated from the stage equations,
   leaving the two stage increments z_j of ωm, solved by Newton with the analytic slopes φ', ψ' of
   ``observer.model``:

   .. math::
       F_i(z) = z_i - h_k\sum_j a_{ij}\,g\big(t_{k-1} + c_j h_k,\ \theta_{m,k-1} + h_k(c_j\omega_{m,k-1}
       + \textstyle\sum_m a_{jm}z_m),\ \omega_{m,k-1} + z_j\big) = 0,
       \qquad \theta^-_{m,k} = \theta_{m,k-1} + h_k(\omega_{m,k-1} + \textstyle\sum_m a_{2m} z_m),
       \quad \omega^-_{m,k} = \omega_{m,k-1} + z_2

   The motor mode (−D/J_m ≈ −5.8e5 s⁻¹ for Table 1) is damped, not amplified (R(−∞) = 0) for any h_k, and the δ
   mode (−k1/D ≈ −2.5e3 s⁻¹, h·k1/D = 2.5 at 1 kHz) is followed to 3rd order, which backward Euler does not do.

3. **Correction** with the innovation of the same instant, implicit in θm_k (stable for any L3 > 0):

   .. math:: e_k = \frac{\theta_{m,k} - \theta_m^-}{1 + h_kL_3},\qquad x_k = x^-_k + h_kL\,e_k

   A sample without θm_k (a gap: the motor TPDO missing or late) skips the correction: x_k = x⁻_k, a prediction
   (:meth:`ImplicitObserver.predict`). On uniform instants (h_k = Δt) every operation is the one of the fixed-rate
   step, in the same order: the bits are those of :meth:`ImplicitObserver.step`.

Variants (``Nonlinearity``): the proposed observer uses φ and ψ = F_m (2); the conventional one (the paper's
ref. [9] is not available) is the same observer with ψ ≡ 0; the Luenberger observer keeps only the linear part:
φ ≡ 0 and ψ(ω) = f_v ω.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np

from observer import model
from observer.discrete import kernel
from observer.discrete.base import Estimate, FloatArray, FourState
from observer.params import PlantParams

# Slot writers of the (frozen, slotted) Estimate, for the hot path (see _estimate).
_new = object.__new__
_set_theta_l = Estimate.__dict__["theta_l"].__set__
_set_omega_l = Estimate.__dict__["omega_l"].__set__
_set_theta_m = Estimate.__dict__["theta_m"].__set__
_set_omega_m = Estimate.__dict__["omega_m"].__set__


def _estimate(theta_l: float, omega_l: float, theta_m: float, omega_m: float) -> Estimate:
    """Estimate(...) with its slots filled directly: the generated __init__ of a frozen dataclass
    (object.__setattr__ per field) costs about twice as much. Same object, same equality."""
    est = _new(Estimate)
    _set_theta_l(est, theta_l)
    _set_omega_l(est, omega_l)
    _set_theta_m(est, theta_m)
    _set_omega_m(est, omega_m)
    return est


class Nonlinearity(enum.IntEnum):
    """Which nonlinear terms of Ω the motor-side model contains."""

    FULL = kernel.FULL  # φ and ψ = F_m: the proposed observer (7)
    STIFFNESS_ONLY = kernel.STIFFNESS_ONLY  # φ, ψ ≡ 0: the conventional observer
    LINEAR = kernel.LINEAR  # φ ≡ 0, ψ = f_v ω: the linear part only (Luenberger)


class ImplicitObserver(FourState):
    """Observer (7) discretised as described in the module docstring; the arithmetic is the compiled
    :func:`observer.discrete.kernel.implicit_step`.

    Parameters
    ----------
    name : str
        Reported name (``proposed``, ``conventional``, ``luenberger``).
    params : PlantParams
        Uses J_m, D, k1 and the friction/stiffness parameters; never J_l.
    gain : sequence of 4 floats
        L = [L1, L2, L3, L4] in [1/s, 1/s², 1/s, 1/s²].
    dt : float
        Nominal sample period Δt [s]: the step of :meth:`step` and of :meth:`run` without instants.
    nonlinearity : Nonlinearity
        Terms of Ω kept in the model.
    """

    __slots__ = ("_h", "_k", "_mode", "name", "newton_iterations")

    def __init__(self, name: str, params: PlantParams, gain: Sequence[float], dt: float,
                 nonlinearity: Nonlinearity) -> None:
        super().__init__()  # state (θl, v, θm, ωm): v the backward-difference link velocity
        self.name = name
        self._mode = int(nonlinearity)
        self._h = float(dt)
        self.newton_iterations = 0  # total, for diagnostics and the bench
        g = (float(gain[0]), float(gain[1]), float(gain[2]), float(gain[3]))
        self._k = kernel.step_constants(params.J_m, params.D, params.k1, params.f_v, g,
                                        model.friction_coefficients(params), model.phi_coefficients(params))
        # The first call of a compiled function in a process costs ≈ 0.5 s (numba loads its cache and LLVM):
        # pay it here, before bring-up, not in the loop's first cycle.
        kernel.implicit_step(self._mode, self._k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self._h,
                             self._h, True)

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance by the nominal Δt to t_k with θm_k, a_k and the torque held over [t_{k−1}, t_k)."""
        h = self._h
        tl0, v0, tm0, wm0 = self._x
        tl, v, tm, wm, wl, it = kernel.implicit_step(self._mode, self._k, tl0, v0, tm0, wm0,
                                                     theta_m, acc_l, tau, h, h, True)
        self.newton_iterations += it
        self._x = (tl, v, tm, wm)
        return _estimate(tl, wl, tm, wm)

    def step_at(self, theta_m: float, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h = t_k − t_{k−1} [s]; ``h_mid`` = (h_k + h_{k−1})/2 weighs a_k (module docstring)."""
        tl0, v0, tm0, wm0 = self._x
        tl, v, tm, wm, wl, it = kernel.implicit_step(self._mode, self._k, tl0, v0, tm0, wm0,
                                                     theta_m, acc_l, tau, h, h_mid, True)
        self.newton_iterations += it
        self._x = (tl, v, tm, wm)
        return _estimate(tl, wl, tm, wm)

    def predict(self, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h without a motor sample (a gap): steps 1 and 2 of the module docstring, no correction."""
        tl0, v0, tm0, wm0 = self._x
        tl, v, tm, wm, wl, it = kernel.implicit_step(self._mode, self._k, tl0, v0, tm0, wm0,
                                                     0.0, acc_l, tau, h, h_mid, False)
        self.newton_iterations += it
        self._x = (tl, v, tm, wm)
        return _estimate(tl, wl, tm, wm)

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray, h: FloatArray | None = None,
            h_mid: FloatArray | None = None) -> FloatArray:
        """:meth:`step_at` over arrays of inputs (samples k+1..k+n; ``h``/``h_mid`` None: the nominal Δt): an
        (n, 4) array of (θl, ωl, θm, ωm), the same bits as n calls of :meth:`step_at` (or :meth:`step`)."""
        n = theta_m.shape[0]
        out = np.empty((n, 4))
        x = np.array(self._x)
        hs = np.full(n, self._h) if h is None else np.ascontiguousarray(h, dtype=np.float64)
        hm = hs if h_mid is None else np.ascontiguousarray(h_mid, dtype=np.float64)
        self.newton_iterations += kernel.implicit_run(self._mode, self._k, x,
                                                      np.ascontiguousarray(theta_m, dtype=np.float64),
                                                      np.ascontiguousarray(acc_l, dtype=np.float64),
                                                      np.ascontiguousarray(tau, dtype=np.float64), hs, hm, out)
        self._x = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
        return out


class RigidObserver:
    """Rigid baseline: θ̂l = θ̂m = θm_k, ω̂l = ω̂m = (θm_k − θm_j)/(t_k − t_j), j the last sample with θm.

    Across a gap it extrapolates: θ̂ = θm_j + ω̂ (t − t_j).
    """

    __slots__ = ("_age", "_h", "_prev", "_w", "name")

    def __init__(self, name: str, dt: float) -> None:
        self.name = name
        self._h = float(dt)
        self._prev = 0.0  # θm_j
        self._age = 0.0  # t − t_j [s]
        self._w = 0.0

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm]; only θm_0 is used."""
        self._prev = float(x0[2])
        self._age = 0.0
        self._w = 0.0

    def snapshot(self) -> tuple[float, float, float]:
        """The state (θm_j, t − t_j, ω̂), for :meth:`restore`."""
        return self._prev, self._age, self._w

    def restore(self, snap: tuple[float, float, float]) -> None:
        self._prev, self._age, self._w = snap

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """θ̂l = θm; the velocities are the backward difference of θm over Δt (acc_l and tau are not used)."""
        w = (theta_m - self._prev) / (self._age + self._h)
        self._prev = theta_m
        self._age = 0.0
        self._w = w
        return _estimate(theta_m, w, theta_m, w)

    def step_at(self, theta_m: float, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """θ̂l = θm; ω̂ = (θm_k − θm_j)/(t_k − t_j) (on uniform instants (θm_k − θm_{k−1})/Δt, bit for bit)."""
        w = (theta_m - self._prev) / (self._age + h)
        self._prev = theta_m
        self._age = 0.0
        self._w = w
        return _estimate(theta_m, w, theta_m, w)

    def predict(self, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """No θm_k: θ̂ = θm_j + ω̂ (t_k − t_j)."""
        self._age += h
        th = self._prev + self._w * self._age
        return _estimate(th, self._w, th, self._w)

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray, h: FloatArray | None = None,
            h_mid: FloatArray | None = None) -> FloatArray:
        """:meth:`step_at` over an array of samples: (n, 4), bit-identical (IEEE subtraction and division)."""
        tm = np.asarray(theta_m, dtype=np.float64)
        n = tm.shape[0]
        out = np.empty((n, 4))
        if n:
            span = np.full(n, self._h) if h is None else np.array(h, dtype=np.float64)
            span[0] = self._age + span[0]
            prev = np.empty_like(tm)
            prev[0] = self._prev
            prev[1:] = tm[:-1]
            w = (tm - prev) / span
            out[:, 0] = tm
            out[:, 1] = w
            out[:, 2] = tm
            out[:, 3] = w
            self._prev = float(tm[-1])
            self._age = 0.0
            self._w = float(w[-1])
        return out
