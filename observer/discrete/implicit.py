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

import numpy as np

from observer import model
from observer.discrete import kernel
from observer.discrete.base import Estimate, FloatArray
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


class ImplicitObserver:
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
        Sample period h [s].
    nonlinearity : Nonlinearity
        Terms of Ω kept in the model.
    """

    __slots__ = ("_fk", "_k", "_mode", "_pk", "_x", "name", "newton_iterations")

    def __init__(self, name: str, params: PlantParams, gain: Sequence[float], dt: float,
                 nonlinearity: Nonlinearity) -> None:
        self.name = name
        self._mode = int(nonlinearity)
        self._x = (0.0, 0.0, 0.0, 0.0)  # θl, v (backward-difference link velocity), θm, ωm
        self.newton_iterations = 0  # total, for diagnostics and the bench
        g = (float(gain[0]), float(gain[1]), float(gain[2]), float(gain[3]))
        self._k = kernel.step_constants(float(dt), params.J_m, params.D, params.k1, params.f_v, g)
        self._fk = np.array(model.friction_coefficients(params), dtype=np.float64)
        self._pk = np.array(model.phi_coefficients(params), dtype=np.float64)
        # The first call of a compiled function in a process costs ≈ 0.5 s (numba loads its cache and LLVM):
        # pay it here, before bring-up, not in the loop's first cycle.
        kernel.implicit_step(self._mode, self._k, self._fk, self._pk, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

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

    def snapshot(self) -> tuple[float, float, float, float]:
        """The state, for :meth:`restore` (a prediction steps ahead and comes back)."""
        return self._x

    def restore(self, snap: tuple[float, float, float, float]) -> None:
        self._x = snap

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance to t_k with θm_k, a_k and the torque held over [t_{k−1}, t_k); see the module docstring."""
        tl0, v0, tm0, wm0 = self._x
        tl, v, tm, wm, wl, it = kernel.implicit_step(self._mode, self._k, self._fk, self._pk, tl0, v0, tm0, wm0,
                                                     theta_m, acc_l, tau)
        self.newton_iterations += it
        self._x = (tl, v, tm, wm)
        return _estimate(tl, wl, tm, wm)

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray) -> FloatArray:
        """:meth:`step` over arrays of inputs (samples k+1..k+n): an (n, 4) array of (θl, ωl, θm, ωm), the same
        bits as n calls of :meth:`step`."""
        out = np.empty((theta_m.shape[0], 4))
        x = np.array(self._x)
        self.newton_iterations += kernel.implicit_run(self._mode, self._k, self._fk, self._pk, x,
                                                      np.ascontiguousarray(theta_m, dtype=np.float64),
                                                      np.ascontiguousarray(acc_l, dtype=np.float64),
                                                      np.ascontiguousarray(tau, dtype=np.float64), out)
        self._x = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))
        return out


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

    def snapshot(self) -> float:
        """The state (the previous θm), for :meth:`restore`."""
        return self._prev

    def restore(self, snap: float) -> None:
        self._prev = snap

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """θ̂l = θm; the velocities are the backward difference of θm (acc_l and tau are not used)."""
        w = (theta_m - self._prev) / self._h
        self._prev = theta_m
        return _estimate(theta_m, w, theta_m, w)

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray) -> FloatArray:
        """:meth:`step` over an array of samples: (n, 4), bit-identical (IEEE subtraction and division)."""
        tm = np.asarray(theta_m, dtype=np.float64)
        out = np.empty((tm.shape[0], 4))
        if tm.shape[0]:
            prev = np.empty_like(tm)
            prev[0] = self._prev
            prev[1:] = tm[:-1]
            w = (tm - prev) / self._h
            out[:, 0] = tm
            out[:, 1] = w
            out[:, 2] = tm
            out[:, 3] = w
            self._prev = float(tm[-1])
        return out
