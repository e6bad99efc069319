r"""Lipschitz constant (10) of Ω and the true slope bounds of φ and ψ.

Ω of (6) has one non-zero row, Ω₄(x) = −(φ(x₃ − x₁) + ψ(x₄))/J_m. By the mean-value theorem, for any x, x̂,

.. math::
    \Omega_4(x) - \Omega_4(\hat x) = -\big(s_\phi\,(e_3 - e_1) + s_\psi\,e_4\big)/J_m,\qquad
    s_\phi \in [\phi'_{\min}, \phi'_{\max}],\; s_\psi \in [\psi'_{\min}, \psi'_{\max}],

with e = x − x̂. Cauchy–Schwarz then gives the tight constant

.. math:: \gamma_\text{slope} = \sqrt{2\,\bar\phi^2 + \bar\psi^2}\,/J_m,\qquad
    \bar\phi = \max|\phi'|,\; \bar\psi = \max|\psi'|,

whereas the paper's (10) is γ = (6 k₂ θ_B² + α f_c)/J_m. (10) bounds ψ' by α f_c and misses f_v and the
Stribeck dip; it is still a valid constant whenever it is ≥ γ_slope (true for Table 1, where the stiffness
term dominates), see :func:`paper_gamma_is_valid`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from observer.brent import bounded_minimum
from observer.model import friction_slope, phi_slope
from observer.params import PlantParams

# ψ' is even in ω; it settles to f_v once sech(αω), sech(βω) vanish. 40 time constants of the slower of the
# two shapes leaves < 1e-30 of the transient (sech(40) ≈ 8e-18, squared or times tanh).
_SPAN_TIME_CONSTANTS = 40.0
_GRID_POINTS = 20001


@dataclass(frozen=True, slots=True)
class SlopeBounds:
    """Slopes of the two nonlinearities over the whole real line.

    Attributes
    ----------
    phi_min, phi_max : float
        Range of dφ/dδ [N m/rad]; analytically [min(0, 3k₂θ_B²), max(0, 3k₂θ_B²)].
    psi_min, psi_max : float
        Range of dψ/dω [N m s/rad], computed numerically (ψ is the whole friction, f_v included).
    """

    phi_min: float
    phi_max: float
    psi_min: float
    psi_max: float


def paper_gamma(p: PlantParams) -> float:
    r"""Lipschitz constant (10) as printed: γ = (6 k₂ θ_B² + α f_c)/J_m [s⁻²]."""
    return (6.0 * p.k2 * p.theta_B**2 + p.alpha * p.f_c) / p.J_m


def _psi_slope_range(p: PlantParams) -> tuple[float, float]:
    """Min and max of ψ'(ω) over ω ∈ ℝ: a dense grid on ω ≥ 0, then Brent refinement around the extremes."""
    scales = [1.0 / p.alpha] + ([1.0 / p.beta] if p.beta > 0 else [])
    w_max = _SPAN_TIME_CONSTANTS * max(scales)
    grid = np.linspace(0.0, w_max, _GRID_POINTS)
    vals = np.array([friction_slope(p, float(w)) for w in grid])
    step = grid[1] - grid[0]
    out: list[float] = []
    for sign in (1.0, -1.0):  # +1: minimum, -1: maximum
        i = int(np.argmin(sign * vals))
        lo, hi = max(0.0, grid[i] - step), min(w_max, grid[i] + step)
        best = float(vals[i])
        if hi > lo:
            def signed(w: float, s: float = sign) -> float:
                return s * friction_slope(p, w)

            cand = friction_slope(p, bounded_minimum(signed, lo, hi, xatol=1e-12 * max(1.0, hi)))
            best = min(best, cand) if sign > 0 else max(best, cand)
        # the limit ω → ∞ is f_v; include it so the range always covers the tail
        best = min(best, p.f_v) if sign > 0 else max(best, p.f_v)
        out.append(best)
    return out[0], out[1]


def slope_bounds(p: PlantParams) -> SlopeBounds:
    r"""True slope ranges of φ and ψ.

    .. math::
        \phi'(\delta) = 3k_2\min(\delta^2, \theta_B^2) \in [0, 3k_2\theta_B^2],\qquad
        \psi'(\omega) = f_v + f_c\mu_k\alpha\,\mathrm{sech}^2\alpha\omega
          + f_c(1-\mu_k)\,\mathrm{sech}\,\beta\omega\,(\alpha\,\mathrm{sech}^2\alpha\omega
          - \beta\tanh\beta\omega\tanh\alpha\omega)

    For Table 1, ψ' ∈ ≈ [−0.1815, 7.506] N m s/rad.
    """
    top = phi_slope(p, p.theta_B)  # 3 k2 θB², evaluated as the model does (same rounding)
    psi_lo, psi_hi = _psi_slope_range(p)
    return SlopeBounds(phi_min=min(0.0, top), phi_max=max(0.0, top), psi_min=psi_lo, psi_max=psi_hi)


def slope_gamma(p: PlantParams, bounds: SlopeBounds | None = None) -> float:
    r"""Tight Lipschitz constant from the slope bounds: γ = √(2 φ̄² + ψ̄²)/J_m [s⁻²] (see module notes)."""
    b = slope_bounds(p) if bounds is None else bounds
    phi_bar = max(abs(b.phi_min), abs(b.phi_max))
    psi_bar = max(abs(b.psi_min), abs(b.psi_max))
    return math.sqrt(2.0 * phi_bar**2 + psi_bar**2) / p.J_m


def paper_gamma_is_valid(p: PlantParams) -> bool:
    """True when (10) is a Lipschitz constant of Ω, i.e. (10) ≥ the tight γ from the true slopes."""
    return paper_gamma(p) >= slope_gamma(p)
