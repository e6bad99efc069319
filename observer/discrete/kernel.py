r"""The compiled step of observer (7) (numba), one sample or a whole record: one function, so online and replay agree.

:func:`implicit_step` is the arithmetic of :class:`observer.discrete.implicit.ImplicitObserver` (the equations are
in that module's docstring); :func:`implicit_run` loops it over arrays of inputs for replay. Both are compiled
without ``fastmath`` (no reassociation, no contraction into FMA), so a step gives the same bits whether it is called
from the loop one sample at a time or from :func:`implicit_run` — the replay's bit-identity rests on this and is
asserted by the tests.

Constants (:func:`step_constants`) travel as one float64 array — the observer's, friction (2) and stiffness (3) in
one: numba types each argument of a call (≈ 30 ns a scalar, more for an array, microseconds for a tuple of twenty
floats), so the step h and its gap flag cost no more than the two arrays they replace.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from numba import njit

from observer.model import friction_and_slope_c, phi_and_slope_c

FloatArray = npt.NDArray[np.float64]

# Radau IIA, 2 stages.
_C1 = 1.0 / 3.0
_A11, _A12, _A21, _A22 = 5.0 / 12.0, -1.0 / 12.0, 3.0 / 4.0, 1.0 / 4.0
NEWTON_MAX = 8
_NEWTON_RTOL = 1e-12  # on |Δz| relative to 1 + |ωm|: the float floor of the residual is ~1e-13
_REFRESH_RATE = 1e-3  # simplified Newton: a new Jacobian when |Δz| shrinks by less than this factor

# Modes (values of observer.discrete.implicit.Nonlinearity).
FULL = 0
STIFFNESS_ONLY = 1
LINEAR = 2


_FRICTION = slice(8, 16)  # observer.model.friction_coefficients
_PHI = slice(16, 21)  # observer.model.phi_coefficients


def step_constants(j_m: float, d: float, k1: float, f_v: float, gain: tuple[float, float, float, float],
                   friction: Sequence[float], phi: Sequence[float]) -> FloatArray:
    """The parameter-derived constants a step reads: 1/J_m, D, k1, f_v, L1..L4, then ``friction``
    (:func:`observer.model.friction_coefficients`, 8) and ``phi`` (:func:`observer.model.phi_coefficients`, 5).

    Nothing here depends on the step h: the products with h are formed in the step itself, operand for operand as
    they were precomputed before h became an input (``h * a_ij``, then ``· 1/J_m``), so a step with h = Δt gives
    the bits it gave then.
    """
    l1, l2, l3, l4 = gain
    if len(friction) != _FRICTION.stop - _FRICTION.start or len(phi) != _PHI.stop - _PHI.start:
        raise ValueError(f"step_constants: 8 friction and 5 stiffness coefficients, got {len(friction)}, {len(phi)}")
    return np.array([1.0 / j_m, d, k1, f_v, l1, l2, l3, l4, *friction, *phi], dtype=np.float64)


@njit(cache=True)
def motor_stages(mode: int, inv_j: float, d: float, k1: float, f_v: float, fk: FloatArray, pk: FloatArray, h: float,
                 tm0: float, wm0: float, tl1: float, wl1: float, tl2: float, wl2: float, tau: float, z1: float,
                 z2: float) -> tuple[float, float, int]:
    """Radau IIA stage increments (z1, z2) of ωm over one step with the link at the stage instants (tl1, wl1) at
    t + h/3 and (tl2, wl2) at t + h; simplified Newton from the guess (z1, z2), as in
    :func:`observer.discrete.kernel.implicit_step`. Returns (z1, z2, iterations)."""
    s1 = _C1 * h
    b11, b12, b21, b22 = h * _A11, h * _A12, h * _A21, h * _A22
    c11, c12, c21, c22 = b11 * inv_j, b12 * inv_j, b21 * inv_j, b22 * inv_j
    e1 = tm0 - tl1 + s1 * wm0
    e2 = tm0 - tl2 + h * wm0
    u1 = d * (wl1 - wm0) + tau
    u2 = d * (wl2 - wm0) + tau
    tol = _NEWTON_RTOL * (1.0 + abs(wm0))
    i11 = i12 = i21 = i22 = 0.0
    jacobian = True
    last = 0.0
    it = 0
    while it < NEWTON_MAX:
        it += 1
        dl1 = e1 + b11 * z1 + b12 * z2
        dl2 = e2 + b21 * z1 + b22 * z2
        if mode == FULL:
            f1, df1 = phi_and_slope_c(pk, dl1)
            f2, df2 = phi_and_slope_c(pk, dl2)
            s_1, ds1 = friction_and_slope_c(fk, wm0 + z1)
            s_2, ds2 = friction_and_slope_c(fk, wm0 + z2)
        elif mode == LINEAR:
            f1 = df1 = f2 = df2 = 0.0
            s_1 = f_v * (wm0 + z1)
            s_2 = f_v * (wm0 + z2)
            ds1 = ds2 = f_v
        else:
            f1, df1 = phi_and_slope_c(pk, dl1)
            f2, df2 = phi_and_slope_c(pk, dl2)
            s_1 = ds1 = s_2 = ds2 = 0.0
        g1 = u1 - d * z1 - k1 * dl1 - f1 - s_1
        g2 = u2 - d * z2 - k1 * dl2 - f2 - s_2
        r1 = z1 - (c11 * g1 + c12 * g2)
        r2 = z2 - (c21 * g1 + c22 * g2)
        if jacobian:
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
        if dz <= tol or (dz < last and dz * dz <= tol * (last - dz)):
            break
        jacobian = dz > _REFRESH_RATE * last > 0.0
        last = dz
    return z1, z2, it


@njit(cache=True)
def implicit_step(mode: int, k: FloatArray, tl0: float, v0: float, tm0: float, wm0: float, theta_m: float,
                  acc_l: float, tau: float, h: float, h_mid: float, measured: bool
                  ) -> tuple[float, float, float, float, float, int]:
    r"""One step k−1 → k of length h; returns (θl, v, θm, ωm, ωl, Newton iterations), v the backward-difference
    link velocity.

    ``h_mid`` = (h_k + h_{k−1})/2 is the distance between the midpoints of the two intervals of the non-uniform
    second difference, the weight of a_k in v (see :mod:`observer.discrete.implicit`); h_mid = h on uniform
    instants. ``measured`` False: no θm_k (a gap) — the step predicts, without the correction.

    Newton: the Jacobian at the initial guess, then reused (simplified Newton) unless |Δz| shrank by less than
    10⁻³; it stops when |Δz|₁ ≤ tol = 10⁻¹²(1 + |ωm|) or, from the second iteration on, when the contraction rate
    θ = |Δz|/|Δz_prev| < 1 bounds the remaining error, θ/(1 − θ)·|Δz| ≤ tol (Hairer & Wanner, as in RADAU5).
    """
    inv_j, d, k1, f_v = k[0], k[1], k[2], k[3]
    fk = k[_FRICTION]
    pk = k[_PHI]
    s1 = _C1 * h
    b21 = h * _A21
    b22 = h * _A22
    # 1. link side: exact inverse of the non-uniform second difference, and the parabola inside the interval
    hb = h * acc_l  # the parabola's change of speed over [t_{k−1}, t_k]
    ha = h_mid * acc_l  # the change of the backward-difference velocity (= hb on uniform instants)
    v = v0 + ha
    tl = tl0 + h * v
    w_start = v - 0.5 * hb
    tl1 = tl0 + s1 * (w_start + 0.5 * acc_l * s1)
    wl1 = w_start + acc_l * s1
    wl2 = v + 0.5 * hb
    # 2. motor side: Radau IIA on the stage increments z1, z2 of ωm; with δ_j = θm_j − θl_j and G_j = J_m g_j
    #    the residual is r = z − (hA/J_m) G, c_jm = h a_jm / J_m.
    #    (motor_stages: simplified Newton from the guess that the motor accelerates with the link)
    z1, z2, it = motor_stages(mode, inv_j, d, k1, f_v, fk, pk, h, tm0, wm0, tl1, wl1, tl, wl2, tau, acc_l * s1, hb)
    tm = tm0 + h * wm0 + b21 * z1 + b22 * z2
    if not measured:  # a gap: the prediction is the estimate
        return tl, v, tm, wm0 + z2, v + 0.5 * hb, it
    # 3. correction with the innovation of the same instant (implicit in θm_k)
    l1, l2, l3, l4 = k[4], k[5], k[6], k[7]
    e = (theta_m - tm) * (1.0 / (1.0 + h * l3))
    tl += (h * l1) * e
    v += (h * l2) * e
    tm += (h * l3) * e
    wm = wm0 + z2 + (h * l4) * e
    return tl, v, tm, wm, v + 0.5 * hb, it


@njit(cache=True)
def implicit_run(mode: int, k: FloatArray, x0: FloatArray, theta_m: FloatArray,
                 acc_l: FloatArray, tau: FloatArray, h: FloatArray, h_mid: FloatArray, out: FloatArray) -> int:
    """Steps 1..n from the state x0 = (θl, v, θm, ωm): ``out[i]`` = (θl, ωl, θm, ωm) after the measured step with
    the inputs ``theta_m[i]``, ``acc_l[i]``, ``tau[i]``, ``h[i]``, ``h_mid[i]``; ``x0`` is overwritten with the
    final state. Returns the Newton iterations in all."""
    tl, v, tm, wm = x0[0], x0[1], x0[2], x0[3]
    total = 0
    for i in range(theta_m.shape[0]):
        tl, v, tm, wm, wl, it = implicit_step(mode, k, tl, v, tm, wm, theta_m[i], acc_l[i], tau[i], h[i],
                                              h_mid[i], True)
        total += it
        out[i, 0] = tl
        out[i, 1] = wl
        out[i, 2] = tm
        out[i, 3] = wm
    x0[0] = tl
    x0[1] = v
    x0[2] = tm
    x0[3] = wm
    return total
