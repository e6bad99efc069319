r"""Design result types and the float64 a-posteriori certificates.

A solver's status is never trusted: every design is re-checked here in float64 at the returned point.

Structured model (slope-bounded vertices, see :mod:`observer.lmi_structured`): with A_v the 4 vertex matrices,
A_cl,v = A_v − LC and M_v = A_cl,vᵀP + P A_cl,v, the certificate is the generalized eigenvalue

.. math:: \lambda_v = \lambda_{\max}(M_v, P) = \lambda_{\max}(R^{-1} M_v R^{-\top}),\quad P = RR^\top,

so that V = eᵀPe obeys V̇ ≤ λ_v V at every vertex, hence along every trajectory of the error dynamics (the
nonlinear error system stays in the convex hull of the vertices). ``margin`` is the certified decay rate
α = −½ max_v λ_v [s⁻¹]: ‖e(t)‖_P ≤ e^{−αt}‖e(0)‖_P. λ_v is invariant under any change of state coordinates
(M and P transform by the same congruence), so the verdict does not depend on the numerical scaling; it is
evaluated in the scaled coordinates only because there the float64 arithmetic is accurate.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# A float64 eigenvalue of a symmetric matrix K is exact to about n·eps·‖K‖; require the certified quantity to
# clear that by a wide factor before calling it a proof.
_EIG_TOL = 1e3 * float(np.finfo(np.float64).eps)


class DesignMethod(enum.IntEnum):
    """Gain design method (``hil design --method``)."""

    PAPER = 1  # LMI (9) as printed, L = P⁻¹Cᵀ/(2ε)
    HINF = 2  # LMI (15), minimising κ
    STRUCTURED = 3  # slope-bounded vertex LMIs, Y = PL free
    CERTIFY = 4  # find P for a given gain on the structured model


@dataclass(frozen=True)
class Certificate:
    """Float64 check at the returned point.

    Attributes
    ----------
    certified : bool
        P > 0 and every LMI block negative definite, each by more than float64 rounding.
    margin : float
        Structured/certify: the certified decay rate α [s⁻¹] (see module notes). Paper/hinf: −λ_max of the
        LMI block matrix as printed (paper coordinates).
    p_eigenvalues : tuple of float
        Eigenvalues of P as checked: structured/certify after Jacobi equilibration D P D (unit diagonal,
        identical for every diagonal state scaling); paper/hinf in the paper's coordinates.
    lmi_max_eigenvalues : tuple of float
        Per LMI block: λ_v [s⁻¹] for structured/certify (one per vertex), λ_max of the printed block otherwise.
    closed_loop_eigenvalues : tuple of tuple of complex
        eig(A + ΔA_v − LC) [s⁻¹] at every vertex (one entry, eig(A − LC), for paper/hinf).
    """

    certified: bool
    margin: float
    p_eigenvalues: tuple[float, ...]
    lmi_max_eigenvalues: tuple[float, ...]
    closed_loop_eigenvalues: tuple[tuple[complex, ...], ...]


@dataclass(frozen=True)
class DesignResult:
    """A designed (or certified) observer gain.

    Attributes
    ----------
    gain : tuple of float
        L in SI units, [1/s, 1/s², 1/s, 1/s²] for the joint (4 entries); n entries for a generic system.
    P : ndarray
        Lyapunov matrix in SI state coordinates (V = eᵀPe).
    solver, status : str
        The cvxpy solver used and the status it reported (informative only; see ``certificate``).
    kappa : float or None
        H∞ bound of (15) (hinf only).
    decay_rate : float or None
        Certified decay rate α [s⁻¹] of V = eᵀPe (V̇ ≤ −2αV).
    noise_bound : float or None
        Certified H∞ bound γ [s²] from link-acceleration noise to the link-angle error over every slope vertex
        (structured with the noise channel, :mod:`observer.lmi_noise`).
    noise_norms : tuple of float
        The exact H∞ norm of each vertex's closed loop from that noise to the link-angle error [s²].
    scaled_P : ndarray or None
        Structured/certify: P̃ = TPT as the solver gave it and the certificate checked it, in the default scaling
        of the rate (:mod:`observer.lmi_structured`); ``check_certificate`` of it gives this result again.
    """

    method: DesignMethod
    gain: tuple[float, ...]
    P: FloatArray
    solver: str
    status: str
    certificate: Certificate
    kappa: float | None = None
    decay_rate: float | None = None
    noise_bound: float | None = None
    noise_norms: tuple[float, ...] = ()
    scaled_P: FloatArray | None = None

    @property
    def margin(self) -> float:
        """The certificate margin (shortcut for ``certificate.margin``)."""
        return self.certificate.margin


def _sym(m: FloatArray) -> FloatArray:
    return 0.5 * (m + m.T)


def _eigs(m: FloatArray) -> tuple[tuple[complex, ...], ...]:
    ev = np.linalg.eigvals(m)
    return (tuple(complex(v) for v in ev[np.argsort(ev.real)]),)


def vertex_certificate(a_vertices: list[FloatArray], l_gain: FloatArray, c: FloatArray, p: FloatArray,
                       time_scale: float) -> Certificate:
    r"""Certificate of a common quadratic Lyapunov function for the vertex systems A_v − LC.

    All matrices in one (scaled) coordinate system whose time unit is 1/``time_scale`` seconds; the returned
    rates are in s⁻¹. See the module notes for λ_v and the margin α = −½ max_v λ_v.
    """
    # Jacobi equilibration D P D (unit diagonal): the check then sees the same matrices for every diagonal
    # state scaling, so the verdict cannot depend on it; D M D keeps λ_v (a congruence).
    d = 1.0 / np.sqrt(np.abs(np.diag(p)))
    if not np.all(np.isfinite(d)) or np.any(np.diag(p) <= 0):
        d = np.ones(p.shape[0])
    ps = _sym(d[:, None] * p * d[None, :])
    p_eig = np.linalg.eigvalsh(ps)
    closed = tuple(
        tuple(complex(v) * time_scale for v in sorted(np.linalg.eigvals(av - l_gain @ c), key=lambda z: z.real))
        for av in a_vertices
    )
    try:
        r = np.linalg.cholesky(ps)
    except np.linalg.LinAlgError:
        return Certificate(False, -np.inf, tuple(map(float, p_eig)), (), closed)
    r_inv = np.linalg.inv(r)
    lam: list[float] = []
    ok = bool(p_eig[0] > _EIG_TOL * p_eig[-1])
    for av in a_vertices:
        acl = av - l_gain @ c
        m = acl.T @ p + p @ acl
        k = _sym(r_inv @ (d[:, None] * m * d[None, :]) @ r_inv.T)
        ev = np.linalg.eigvalsh(k)
        lam.append(float(ev[-1]) * time_scale)
        ok = ok and bool(ev[-1] < -_EIG_TOL * np.abs(ev).max())
    margin = -0.5 * max(lam)
    return Certificate(ok and margin > 0, margin, tuple(map(float, p_eig)), tuple(lam), closed)


def block_certificate(blocks: list[FloatArray], p: FloatArray, a_cl: FloatArray) -> Certificate:
    """Certificate of LMIs as printed: P > 0 and each symmetric block matrix negative definite."""
    ps = _sym(p)
    p_eig = np.linalg.eigvalsh(ps)
    ok = bool(p_eig[0] > _EIG_TOL * p_eig[-1])
    lam: list[float] = []
    for b in blocks:
        ev = np.linalg.eigvalsh(_sym(b))
        lam.append(float(ev[-1]))
        ok = ok and bool(ev[-1] < -_EIG_TOL * np.abs(ev).max())
    return Certificate(ok, -max(lam), tuple(map(float, p_eig)), tuple(lam), _eigs(a_cl))


def decay_rate(a_cl: FloatArray, p: FloatArray) -> float:
    r"""α = −½ λ_max(A_clᵀP + PA_cl, P) [1/time unit of a_cl]; −inf if P is not positive definite."""
    try:
        r = np.linalg.cholesky(_sym(p))
    except np.linalg.LinAlgError:
        return -np.inf
    r_inv = np.linalg.inv(r)
    return -0.5 * float(np.linalg.eigvalsh(_sym(r_inv @ (a_cl.T @ p + p @ a_cl) @ r_inv.T))[-1])
