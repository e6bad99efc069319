r"""The compiled arithmetic of :class:`sim_plant.plant.Plant` (numba): f(x), rows 2 and 4 of J, one RODAS4 step,
the error norm and the sub-step loop of one period. The equations are in :mod:`sim_plant.plant`'s docstring.

Friction (2) and stiffness (3) are :func:`observer.model.friction_and_slope_c` and
:func:`observer.model.phi_and_slope_c`, the implementations the observer's kernel uses. Everything
parameter-derived travels in float64 arrays (:func:`plant_constants`; numba types an array argument in ~0.1 µs, a
tuple of many floats in microseconds). Compiled without ``fastmath``: IEEE arithmetic in source order, no FMA
contraction, so the compiled step is the pure-Python step to rounding.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

from observer.model import friction_and_slope_c, phi_and_slope_c

FloatArray = npt.NDArray[np.float64]

# RODAS4 in the transformed (u) variables, as in Hairer's rodas.f (coefficients of Hairer & Wanner 1996).
_GAMMA = 0.25
_A21 = 1.544
_A31, _A32 = 0.9466785280815826, 0.2557011698983284
_A41, _A42, _A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
_A51, _A52, _A53, _A54 = 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950
_C21 = -5.6688
_C31, _C32 = -2.430093356833875, -0.2063599157091915
_C41, _C42, _C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
_C51, _C52, _C53, _C54 = 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160
_C61, _C62, _C63, _C64, _C65 = (
    8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054,
)

_SAFETY = 0.9
_FAC_MIN = 0.2
_FAC_MAX = 5.0

# Status of :func:`advance_period`.
OK = 0
FAILED = 1  # step size underflow or max_steps exceeded

# Indices into the constants array of :func:`plant_constants`.
_D, _K1, _INV_JL, _INV_JM, _MGL, _TOL_THETA, _TOL_DEFLECTION, _TOL_OMEGA, _RTOL, _MAX_STEPS = range(10)


def plant_constants(d: float, k1: float, j_l: float, j_m: float, mgl: float, tol_theta: float,
                    tol_deflection: float, tol_omega: float, rtol: float, max_steps: int) -> FloatArray:
    """(D, k1, 1/J_l, 1/J_m, m g l, tolerances θ, δ, ω, rtol, max_steps) as the float64 array the kernels read."""
    return np.array([d, k1, 1.0 / j_l, 1.0 / j_m, mgl, tol_theta, tol_deflection, tol_omega, rtol, float(max_steps)],
                    dtype=np.float64)


@njit(cache=True)
def rhs(c: FloatArray, fk: FloatArray, pk: FloatArray, th_l: float, w_l: float, th_m: float, w_m: float,
        tau_m: float, tau_l: float) -> tuple[float, float, float, float]:
    r"""f(x) of (1): :math:`(\omega_l,\ (D(\omega_m-\omega_l)+K(\delta)-G(\theta_l)+\tau_l)/J_l,\ \omega_m,\
    (D(\omega_l-\omega_m)-K(\delta)-F_m(\omega_m)+\tau_m)/J_m)`, K = k1 δ + φ(δ), G = m g l sin θl."""
    delta = th_m - th_l
    phi, _dphi = phi_and_slope_c(pk, delta)
    fric, _dfric = friction_and_slope_c(fk, w_m)
    shaft = c[_D] * (w_m - w_l) + (c[_K1] * delta + phi)
    return (w_l, (shaft - c[_MGL] * math.sin(th_l) + tau_l) * c[_INV_JL],
            w_m, (-shaft - fric + tau_m) * c[_INV_JM])


@njit(cache=True)
def jac_rows(c: FloatArray, fk: FloatArray, pk: FloatArray, th_l: float, th_m: float, w_m: float
             ) -> tuple[float, float, float, float, float, float, float, float]:
    r"""Rows 2 and 4 of ∂f/∂x: :math:`\tfrac{1}{J_l}[-K'-G', -D, K', D]`, :math:`\tfrac{1}{J_m}[K', D, -K', -D-F_m']`."""
    _phi, dphi = phi_and_slope_c(pk, th_m - th_l)
    _fric, dfric = friction_and_slope_c(fk, w_m)
    dk = c[_K1] + dphi
    d, inv_l, inv_m = c[_D], c[_INV_JL], c[_INV_JM]
    return (-(dk + c[_MGL] * math.cos(th_l)) * inv_l, -d * inv_l, dk * inv_l, d * inv_l,
            dk * inv_m, d * inv_m, -dk * inv_m, -(d + dfric) * inv_m)


@njit(cache=True)
def _solve(g: float, g21: float, g23: float, g41: float, g43: float, m11: float, m12: float, m21: float,
           m22: float, inv_det: float, r0: float, r1: float, r2: float, r3: float
           ) -> tuple[float, float, float, float]:
    # (I/(γh) − J) u = r  ⇔  (I − γhJ) u = γh r; rows 1 and 3 eliminated.
    s1, s2, s3, s4 = g * r0, g * r1, g * r2, g * r3
    b2 = s2 + g21 * s1 + g23 * s3
    b4 = s4 + g41 * s1 + g43 * s3
    u2 = (b2 * m22 - m12 * b4) * inv_det
    u4 = (m11 * b4 - m21 * b2) * inv_det
    return s1 + g * u2, u2, s3 + g * u4, u4


@njit(cache=True)
def step(c: FloatArray, fk: FloatArray, pk: FloatArray, x0: float, x1: float, x2: float, x3: float, h: float,
         tau_m: float, tau_l: float, j21: float, j22: float, j23: float, j24: float, j41: float, j42: float,
         j43: float, j44: float) -> tuple[float, float, float, float, float, float, float, float]:
    """One RODAS4 step of size h from x with the Jacobian rows j at x; returns (x1[0..3], u6[0..3])."""
    g = _GAMMA * h
    gg = g * g
    m11 = 1.0 - g * j22 - gg * j21
    m12 = -g * j24 - gg * j23
    m21 = -g * j42 - gg * j41
    m22 = 1.0 - g * j44 - gg * j43
    inv_det = 1.0 / (m11 * m22 - m12 * m21)
    g21, g23, g41, g43 = g * j21, g * j23, g * j41, g * j43
    ih = 1.0 / h

    f0, f1, f2, f3 = rhs(c, fk, pk, x0, x1, x2, x3, tau_m, tau_l)
    a0, a1, a2, a3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det, f0, f1, f2, f3)

    f0, f1, f2, f3 = rhs(c, fk, pk, x0 + _A21 * a0, x1 + _A21 * a1, x2 + _A21 * a2, x3 + _A21 * a3, tau_m, tau_l)
    ca = _C21 * ih
    b0, b1, b2, b3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det,
                            f0 + ca * a0, f1 + ca * a1, f2 + ca * a2, f3 + ca * a3)

    f0, f1, f2, f3 = rhs(c, fk, pk, x0 + _A31 * a0 + _A32 * b0, x1 + _A31 * a1 + _A32 * b1,
                         x2 + _A31 * a2 + _A32 * b2, x3 + _A31 * a3 + _A32 * b3, tau_m, tau_l)
    ca, cb = _C31 * ih, _C32 * ih
    c0, c1, c2, c3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det,
                            f0 + ca * a0 + cb * b0, f1 + ca * a1 + cb * b1,
                            f2 + ca * a2 + cb * b2, f3 + ca * a3 + cb * b3)

    f0, f1, f2, f3 = rhs(c, fk, pk, x0 + _A41 * a0 + _A42 * b0 + _A43 * c0, x1 + _A41 * a1 + _A42 * b1 + _A43 * c1,
                         x2 + _A41 * a2 + _A42 * b2 + _A43 * c2, x3 + _A41 * a3 + _A42 * b3 + _A43 * c3, tau_m, tau_l)
    ca, cb, cc = _C41 * ih, _C42 * ih, _C43 * ih
    d0, d1, d2, d3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det,
                            f0 + ca * a0 + cb * b0 + cc * c0, f1 + ca * a1 + cb * b1 + cc * c1,
                            f2 + ca * a2 + cb * b2 + cc * c2, f3 + ca * a3 + cb * b3 + cc * c3)

    y0 = x0 + _A51 * a0 + _A52 * b0 + _A53 * c0 + _A54 * d0
    y1 = x1 + _A51 * a1 + _A52 * b1 + _A53 * c1 + _A54 * d1
    y2 = x2 + _A51 * a2 + _A52 * b2 + _A53 * c2 + _A54 * d2
    y3 = x3 + _A51 * a3 + _A52 * b3 + _A53 * c3 + _A54 * d3
    f0, f1, f2, f3 = rhs(c, fk, pk, y0, y1, y2, y3, tau_m, tau_l)
    ca, cb, cc, cd = _C51 * ih, _C52 * ih, _C53 * ih, _C54 * ih
    e0, e1, e2, e3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det,
                            f0 + ca * a0 + cb * b0 + cc * c0 + cd * d0, f1 + ca * a1 + cb * b1 + cc * c1 + cd * d1,
                            f2 + ca * a2 + cb * b2 + cc * c2 + cd * d2, f3 + ca * a3 + cb * b3 + cc * c3 + cd * d3)

    y0, y1, y2, y3 = y0 + e0, y1 + e1, y2 + e2, y3 + e3  # embedded (order 3) solution
    f0, f1, f2, f3 = rhs(c, fk, pk, y0, y1, y2, y3, tau_m, tau_l)
    ca, cb, cc, cd, ce = _C61 * ih, _C62 * ih, _C63 * ih, _C64 * ih, _C65 * ih
    u0, u1, u2, u3 = _solve(g, g21, g23, g41, g43, m11, m12, m21, m22, inv_det,
                            f0 + ca * a0 + cb * b0 + cc * c0 + cd * d0 + ce * e0,
                            f1 + ca * a1 + cb * b1 + cc * c1 + cd * d1 + ce * e1,
                            f2 + ca * a2 + cb * b2 + cc * c2 + cd * d2 + ce * e2,
                            f3 + ca * a3 + cb * b3 + cc * c3 + cd * d3 + ce * e3)
    return y0 + u0, y1 + u1, y2 + u2, y3 + u3, u0, u1, u2, u3


@njit(cache=True)
def error_norm(c: FloatArray, x0: float, x1: float, x2: float, x3: float, y0: float, y1: float, y2: float,
               y3: float, e0: float, e1: float, e2: float, e3: float) -> float:
    """Max over components of |e| / (atol + rtol·max(|x|, |y|)), the deflection e2 − e0 included.

    The max is taken as Python's ``max`` does (keep the current value unless the next is greater), so a NaN in the
    first place propagates and is rejected by the caller."""
    rt = c[_RTOL]
    s_l = c[_TOL_THETA] + rt * max(abs(x0), abs(y0))
    s_m = c[_TOL_THETA] + rt * max(abs(x2), abs(y2))
    s_wl = c[_TOL_OMEGA] + rt * max(abs(x1), abs(y1))
    s_wm = c[_TOL_OMEGA] + rt * max(abs(x3), abs(y3))
    err = abs(e0) / s_l
    v = abs(e2) / s_m
    if v > err:
        err = v
    v = abs(e1) / s_wl
    if v > err:
        err = v
    v = abs(e3) / s_wm
    if v > err:
        err = v
    v = abs(e2 - e0) / c[_TOL_DEFLECTION]
    if v > err:
        err = v
    return err


@njit(cache=True)
def advance_period(c: FloatArray, fk: FloatArray, pk: FloatArray, x0: float, x1: float, x2: float, x3: float,
                   h_next: float, dt: float, tau_m: float, tau_l: float
                   ) -> tuple[float, float, float, float, float, int, int, float, float, int]:
    """The sub-steps of one period ``dt`` with constant torques (the loop of :meth:`sim_plant.plant.Plant.advance`).

    Returns
    -------
    (x0, x1, x2, x3, h_next, accepted, rejected, done, h, status)
        The state at the end of the period (``status == OK``) or at the last accepted sub-step (``FAILED``), the
        first-sub-step memory, the sub-step counts of this call, the time reached within the period and the last
        step size (for the error message).
    """
    max_steps = c[_MAX_STEPS]
    done = 0.0
    # A torque step at every period boundary excites the stiff modes again: start from the first sub-step that
    # worked last period rather than from the (larger) step the smooth end of the period allowed.
    h = min(h_next, dt) if h_next > 0.0 else min(dt, 1e-5)
    first = True
    j21, j22, j23, j24, j41, j42, j43, j44 = jac_rows(c, fk, pk, x0, x2, x3)
    tries = 0
    accepted = 0
    rejected = 0
    while True:
        remaining = dt - done
        last = h >= remaining * (1.0 - 1e-9)
        if last:
            h = remaining
        y0, y1, y2, y3, e0, e1, e2, e3 = step(c, fk, pk, x0, x1, x2, x3, h, tau_m, tau_l,
                                              j21, j22, j23, j24, j41, j42, j43, j44)
        err = error_norm(c, x0, x1, x2, x3, y0, y1, y2, y3, e0, e1, e2, e3)
        tries += 1
        if err <= 1.0:
            fac = _FAC_MAX if err == 0.0 else min(_FAC_MAX, max(_FAC_MIN, _SAFETY * err**-0.25))
            accepted += 1
            if first:
                h_next = h * fac
                first = False
            x0, x1, x2, x3 = y0, y1, y2, y3
            if last:
                return x0, x1, x2, x3, h_next, accepted, rejected, done, h, OK
            done += h
            h *= fac
            j21, j22, j23, j24, j41, j42, j43, j44 = jac_rows(c, fk, pk, x0, x2, x3)
        else:
            rejected += 1
            # NaN compares False above and lands here; shrink hard.
            fac = _FAC_MIN if not err < math.inf else max(_FAC_MIN, _SAFETY * err**-0.25)
            h *= min(fac, 1.0)
            if first:
                h_next = h
        if tries >= max_steps or h <= 1e-14 * dt:
            return x0, x1, x2, x3, h_next, accepted, rejected, done, h, FAILED
