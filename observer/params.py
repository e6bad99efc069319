"""Plant parameters in SI units (frozen)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Parameters of the elastic joint (1)-(3), SI units.

    Attributes
    ----------
    J_m, J_l : float
        Motor and link inertia [kg m^2]. ``J_l`` is not given by the paper; the observer never uses it.
    D : float
        Shaft damping [N m s/rad].
    k1, k2 : float
        Linear [N m/rad] and cubic [N m/rad^3] stiffness coefficients of (3).
    theta_B : float
        Break-point deflection of (3) [rad].
    f_v, f_c : float
        Viscous [N m s/rad] and Coulomb [N m] friction coefficients of (2).
    mu_k : float
        Kinetic-to-static friction ratio of (2), in (0, 1).
    alpha, beta : float
        Shape parameters of (2) [s/rad].
    mgl : float
        Gravity torque amplitude m g l of G(θl) = m g l sin θl [N m]; 0 for the two-inertia rig.
    """

    J_m: float
    J_l: float
    D: float
    k1: float
    k2: float
    theta_B: float
    f_v: float
    f_c: float
    mu_k: float
    alpha: float
    beta: float
    mgl: float = 0.0
