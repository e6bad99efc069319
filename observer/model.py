"""The paper's model: friction (2), stiffness (3), and the Lipschitz form (6).

One implementation, shared by the observers and by the plant emulator.

Notes
-----
Viscous friction is counted **once**. The paper's A has ``-(D + f_v)/J_m`` in row 4 *and* ψ contains ``f_v x4``;
here ψ holds the whole friction F_m of (2) (viscous term included) and row 4 of A has ``-D/J_m`` only.
Ω is 4-dimensional (the paper prints a 3-vector); only its 4th row is non-zero.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from numba import njit

from observer.params import PlantParams

FloatArray = npt.NDArray[np.float64]
Coefficients = Sequence[float] | FloatArray  # of friction_coefficients / phi_coefficients


def friction(p: PlantParams, omega: float) -> float:
    r"""Motor friction F_m of (2) [N m].

    .. math:: F_m(\omega) = f_v\,\omega + f_c\,\big(\mu_k + (1-\mu_k)\,\mathrm{sech}(\beta\omega)\big)\tanh(\alpha\omega)
    """
    return friction_and_slope(p, omega)[0]


def friction_slope(p: PlantParams, omega: float) -> float:
    r"""dF_m/dω [N m s/rad].

    .. math::
        \psi'(\omega) = f_v + f_c\mu_k\alpha\,\mathrm{sech}^2(\alpha\omega)
        + f_c(1-\mu_k)\,\mathrm{sech}(\beta\omega)\big(\alpha\,\mathrm{sech}^2(\alpha\omega)
        - \beta\tanh(\beta\omega)\tanh(\alpha\omega)\big)
    """
    return friction_and_slope(p, omega)[1]


def psi(p: PlantParams, omega: float) -> float:
    """ψ(x4) of (6): the whole motor friction, ψ = F_m (viscous term included, counted once)."""
    return friction(p, omega)


def phi(p: PlantParams, delta: float) -> float:
    r"""Nonlinear part φ(δ) of the stiffness, δ = θm − θl [N m].

    .. math::
        \phi(\delta) = \begin{cases}
            k_2\delta^3 & |\delta| \le \theta_B \\
            3k_2\theta_B^2\,\delta - 2k_2\theta_B^3\,\mathrm{sign}(\delta) & |\delta| > \theta_B
        \end{cases}
    """
    return phi_and_slope(p, delta)[0]


def phi_slope(p: PlantParams, delta: float) -> float:
    """dφ/dδ = 3 k2 min(δ², θB²) [N m/rad]."""
    return phi_and_slope(p, delta)[1]


def stiffness(p: PlantParams, delta: float) -> float:
    r"""Shaft torque K of (3) as a function of δ = θm − θl: K = k1 δ + φ(δ) [N m]."""
    return p.k1 * delta + phi(p, delta)


def stiffness_slope(p: PlantParams, delta: float) -> float:
    """dK/dδ = k1 + φ'(δ) [N m/rad]."""
    return p.k1 + phi_slope(p, delta)


def gravity(p: PlantParams, theta_l: float) -> float:
    """G(θl) = m g l sin θl [N m]."""
    return p.mgl * math.sin(theta_l)


def gravity_slope(p: PlantParams, theta_l: float) -> float:
    """dG/dθl = m g l cos θl [N m/rad]."""
    return p.mgl * math.cos(theta_l)


def omega_nl(p: PlantParams, x: FloatArray, with_friction: bool = True) -> FloatArray:
    r"""Ω(x) of (6), 4-dimensional, only row 4 non-zero.

    .. math:: \Omega_4(x) = -\big(\phi(x_3 - x_1) + \psi(x_4)\big)/J_m

    ``with_friction=False`` gives the conventional observer's Ω (ψ ≡ 0).
    """
    f = psi(p, float(x[3])) if with_friction else 0.0
    out = np.zeros(4)
    out[3] = -(phi(p, float(x[2] - x[0])) + f) / p.J_m
    return out


def system_matrices(p: PlantParams) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    r"""A, B, C, Y_d of (6)/(14), viscous friction counted once (in ψ, not in A).

    .. math::
        A = \begin{bmatrix} 0&1&0&0\\ 0&0&0&0\\ 0&0&0&1\\ k_1/J_m & D/J_m & -k_1/J_m & -D/J_m \end{bmatrix},\quad
        B = \begin{bmatrix}0\\0\\0\\1/J_m\end{bmatrix},\quad
        C = \begin{bmatrix}0&0&1&0\end{bmatrix},\quad
        Y_d = \begin{bmatrix}0\\1\\0\\0\end{bmatrix}

    Row 2 of A is zero: the measured link acceleration y2 enters through Y = [0, y2, 0, 0]ᵀ and replaces the
    whole link-side model (J_l, G, C of (1) are not needed).

    Returns
    -------
    A : (4, 4), B : (4, 1), C : (1, 4), Y_d : (4, 1)
    """
    a = np.zeros((4, 4))
    a[0, 1] = 1.0
    a[2, 3] = 1.0
    a[3] = [p.k1 / p.J_m, p.D / p.J_m, -p.k1 / p.J_m, -p.D / p.J_m]
    b = np.array([[0.0], [0.0], [0.0], [1.0 / p.J_m]])
    c = np.array([[0.0, 0.0, 1.0, 0.0]])
    yd = np.array([[0.0], [1.0], [0.0], [0.0]])
    return a, b, c, yd


def plant_rhs(p: PlantParams, x: FloatArray, tau_m: float, tau_l: float) -> FloatArray:
    r"""Right-hand side of the full plant (4) with the load motor's torque on the link side.

    .. math::
        \dot\omega_l = \big(D(\omega_m-\omega_l) + K(\delta) - G(\theta_l) + \tau_l\big)/J_l,\qquad
        \dot\omega_m = \big(D(\omega_l-\omega_m) - K(\delta) - F_m(\omega_m) + \tau_m\big)/J_m
    """
    th_l, w_l, th_m, w_m = (float(v) for v in x)
    shaft = p.D * (w_m - w_l) + stiffness(p, th_m - th_l)
    return np.array(
        [
            w_l,
            (shaft - gravity(p, th_l) + tau_l) / p.J_l,
            w_m,
            (-shaft - friction(p, w_m) + tau_m) / p.J_m,
        ]
    )


def friction_coefficients(p: PlantParams) -> tuple[float, float, float, float, float, float, float, float]:
    """Parameter constants of :func:`friction_and_slope_c`, computed once per parameter set:
    (α, β, f_v, f_c, μk, 1 − μk, f_c μk α, f_c (1 − μk))."""
    one_minus = 1.0 - p.mu_k
    return (float(p.alpha), float(p.beta), float(p.f_v), float(p.f_c), float(p.mu_k), float(one_minus),
            float(p.f_c * p.mu_k * p.alpha), float(p.f_c * one_minus))


@njit(cache=True)
def friction_and_slope_c(k: Coefficients, omega: float) -> tuple[float, float]:
    r"""(F_m(ω), F_m'(ω)) of (2) from the constants ``k = friction_coefficients(p)``: the one implementation.

    .. math::
        F_m = f_v\omega + f_c\big(\mu_k + (1-\mu_k)\,\mathrm{sech}\,\beta\omega\big)\tanh\alpha\omega,\quad
        F_m' = f_v + f_c\mu_k\alpha\,\mathrm{sech}^2\alpha\omega + f_c(1-\mu_k)\,\mathrm{sech}\,\beta\omega
               \big(\alpha\,\mathrm{sech}^2\alpha\omega - \beta\tanh\beta\omega\tanh\alpha\omega\big)

    sech and tanh are shared between value and slope; sech x = 2e^{-|x|}/(1 + e^{-2|x|}) does not overflow, so
    the result is finite for every finite ω. ``k`` is a tuple or a float64 array (the compiled observer and plant
    kernels pass arrays); compiled with numba, so the kernels call it without Python overhead.
    """
    alpha, beta, f_v, f_c, mu_k, one_minus, fc_mu_alpha, fc_one_minus = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7]
    xa = alpha * omega
    xb = beta * omega
    ea = math.exp(-abs(xa))
    eb = math.exp(-abs(xb))
    sa = 2.0 * ea / (1.0 + ea * ea)
    sb = 2.0 * eb / (1.0 + eb * eb)
    ta = math.tanh(xa)
    tb = math.tanh(xb)
    c = f_c * (mu_k + one_minus * sb)
    slope = f_v + fc_mu_alpha * sa * sa + fc_one_minus * sb * (alpha * sa * sa - beta * tb * ta)
    return f_v * omega + c * ta, slope


def friction_and_slope(p: PlantParams, omega: float) -> tuple[float, float]:
    """(F_m(ω), F_m'(ω)) of (2): :func:`friction_and_slope_c` with the constants of ``p`` (behind
    :func:`friction` and :func:`friction_slope`). Finite for every finite ω."""
    return friction_and_slope_c(friction_coefficients(p), omega)


def phi_coefficients(p: PlantParams) -> tuple[float, float, float, float, float]:
    """Parameter constants of :func:`phi_and_slope_c`: (θB, k2, 3k2, 3k2θB², 2k2θB³)."""
    tb = float(p.theta_B)
    k2 = float(p.k2)
    return (tb, k2, 3.0 * k2, 3.0 * k2 * tb * tb, 2.0 * k2 * tb**3)


@njit(cache=True)
def phi_and_slope_c(k: Coefficients, delta: float) -> tuple[float, float]:
    """(φ(δ), φ'(δ)) of (3) from the constants ``k = phi_coefficients(p)`` (a tuple or a float64 array): the one
    implementation (see :func:`phi` for the formula); compiled with numba like :func:`friction_and_slope_c`."""
    tb, k2, k3, k3tb2, k2tb3 = k[0], k[1], k[2], k[3], k[4]
    if delta > tb:
        return k3tb2 * delta - k2tb3, k3tb2
    if delta < -tb:
        return k3tb2 * delta + k2tb3, k3tb2
    return k2 * delta**3, k3 * delta * delta


def phi_and_slope(p: PlantParams, delta: float) -> tuple[float, float]:
    """(φ(δ), φ'(δ)): :func:`phi_and_slope_c` with the constants of ``p`` (behind :func:`phi`, :func:`phi_slope`)."""
    return phi_and_slope_c(phi_coefficients(p), delta)
