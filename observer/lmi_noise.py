r"""The structured design with a noise channel: an H∞ bound from the link-acceleration noise to the link-angle error.

With an accelerometer, y₂ = ω̇l + d carries the sensor noise d, which enters the error dynamics through Y_d
(:func:`observer.model.system_matrices`, the ωl row):

.. math:: \dot e = (A_v - LC)\,e + Y_d\,d,\qquad z = C_z e = e_1 \ (\text{the link-angle error}),

A_v the 4 slope vertices of :mod:`observer.lmi_structured`. A common P with Y = PL and, at every vertex, the
bounded-real inequality

.. math::
    \begin{bmatrix} A_v^\top P + PA_v - C^\top Y^\top - YC & PY_d & C_z^\top \\ Y_d^\top P & -\gamma I & 0 \\
    C_z & 0 & -\gamma I \end{bmatrix} \preceq 0

give V̇ + zᵀz/γ − γdᵀd ≤ 0 along every trajectory in the convex hull of the vertices, hence ‖z‖₂ ≤ γ‖d‖₂ and,
for stationary signals, RMS(e₁) ≤ γ·RMS(d) — the induced power gain: with the accelerometer's noise at the
observer input, σ_ā per sample (:func:`observer.discrete.measured.inverse_noise_std`), the link-angle error it
causes has an RMS of at most γσ_ā (continuous-time bound for the sampled observer; a bias b gives at most γ|b|).

:func:`design_structured_noise` minimises γ under the constraints of the structured design (decay target a on
every vertex, per-sample correction ‖g‖ ≤ 1; same scaling: the noise is taken per sample, d = rate²·d̃, so
γ̃ = γ·rate² is what the solver sees) and :func:`noise_certificate` re-checks every block in float64 at the
returned point; :func:`vertex_hinf_norms` computes each vertex's exact H∞ norm independently (a frequency sweep
refined by Brent's method), a lower bound the certified γ must not undercut.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from scipy.optimize import minimize_scalar

from observer.certificate import _EIG_TOL, DesignMethod, DesignResult, FloatArray, vertex_certificate
from observer.errors import ObserverDesignError
from observer.lmi_structured import (
    _STRICT,
    CORRECTION_BOUND,
    DECAY_TARGETS,
    _gain_of,
    _result,
    _scaled,
    _solve,
    _to_scaled_gain,
    default_scaling,
    vertex_matrices,
)
from observer.model import system_matrices
from observer.params import PlantParams

NOISE_OUTPUT = np.array([[1.0, 0.0, 0.0, 0.0]])  # C_z: the link-angle error


@dataclass(frozen=True, slots=True)
class NoiseCertificate:
    """Float64 check of the bounded-real blocks at the returned point.

    ``bound`` γ [s²: rad of link-angle error per rad/s² of acceleration noise]; ``lmi_max_eigenvalues`` the
    largest eigenvalue of each vertex block (scaled, equilibrated); ``vertex_norms`` the exact H∞ norm of each
    vertex's closed loop [s²], each ≤ γ if the certificate holds.
    """

    certified: bool
    bound: float
    lmi_max_eigenvalues: tuple[float, ...]
    vertex_norms: tuple[float, ...]


def _brl(acl: FloatArray, pt: FloatArray, bd: FloatArray, cz: FloatArray, gamma: float) -> FloatArray:
    n, m = acl.shape[0], bd.shape[1]
    top = acl.T @ pt + pt @ acl
    return np.block([[top, pt @ bd, cz.T], [bd.T @ pt, -gamma * np.eye(m), np.zeros((m, 1))],
                     [cz, np.zeros((1, m)), -gamma * np.eye(1)]]) if n else top


def vertex_hinf_norms(p: PlantParams, gain: FloatArray) -> tuple[float, ...]:
    """sup_ω |C_z (jωI − A_v + LC)⁻¹ Y_d| of every slope vertex [s²] (a frequency sweep, refined by Brent's
    method); inf for an unstable vertex."""
    _, _, c, yd = system_matrices(p)
    out = []
    for av in vertex_matrices(p):
        acl = av - np.asarray(gain, dtype=np.float64).reshape(4, 1) @ c
        if np.max(np.linalg.eigvals(acl).real) >= 0:
            out.append(math.inf)
            continue

        def mag(w: float, acl: FloatArray = acl) -> float:
            return float(abs((NOISE_OUTPUT @ np.linalg.solve(1j * w * np.eye(4) - acl, yd))[0, 0]))

        grid = np.concatenate(([0.0], np.logspace(-3, 8, 1100)))
        vals = np.array([mag(float(w)) for w in grid])
        i = int(np.argmax(vals))
        best = float(vals[i])
        lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
        if hi > lo:
            res = minimize_scalar(lambda w: -mag(w), bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-10 * max(hi, 1e-12)})
            best = max(best, -float(res.fun))
        out.append(best)
    return tuple(out)


def noise_certificate(p: PlantParams, gain: FloatArray, pt: FloatArray, gamma_scaled: float, rate: float
                      ) -> NoiseCertificate:
    """Check the bounded-real blocks of every vertex in float64 at (P̃, L, γ̃) in the default scaling."""
    s = default_scaling(rate)
    av, ct, t = _scaled(p, s)
    lt = _to_scaled_gain(np.asarray(gain, dtype=np.float64), t, s.time_scale)
    bd = np.diag(1.0 / np.diag(t)) @ system_matrices(p)[3] * (rate * rate / s.time_scale)
    cz = NOISE_OUTPUT @ t
    d = 1.0 / np.sqrt(np.abs(np.diag(pt)))  # Jacobi equilibration of the state block, as vertex_certificate does
    e = np.concatenate((d, [1.0, 1.0]))
    ok = bool(np.all(np.diag(pt) > 0) and np.linalg.eigvalsh(0.5 * (pt + pt.T))[0] > 0)
    lam = []
    for v in av:
        k = _brl(v - lt @ ct, pt, bd, cz, gamma_scaled)
        k = e[:, None] * (0.5 * (k + k.T)) * e[None, :]
        ev = np.linalg.eigvalsh(k)
        lam.append(float(ev[-1]))
        ok = ok and bool(ev[-1] < -_EIG_TOL * np.abs(ev).max())
    bound = gamma_scaled / (rate * rate)
    norms = vertex_hinf_norms(p, np.asarray(gain, dtype=np.float64))
    ok = ok and all(nm <= bound * (1.0 + 1e-9) for nm in norms)
    return NoiseCertificate(ok, bound, tuple(lam), norms)


def _certified_bound(p: PlantParams, gain: FloatArray, pt: FloatArray, gamma_scaled: float, rate: float
                     ) -> NoiseCertificate:
    """The smallest γ̃ on a 1 % ladder up from the solver's (at most twice it) whose blocks certify in float64:
    the solver's own value often misses by rounding (λ_max ≈ +1e-8); the blocks only grow more negative with γ̃
    as long as the decay part holds."""
    cert = noise_certificate(p, gain, pt, gamma_scaled, rate)
    factor = 1.0
    while not cert.certified and factor < 2.0:
        factor *= 1.01
        cert = noise_certificate(p, gain, pt, gamma_scaled * factor, rate)
    return cert


def design_structured_noise(p: PlantParams, *, rate: float = 1000.0) -> tuple[DesignResult, NoiseCertificate]:
    """The structured design (decay target, per-sample correction ≤ 1) minimising the noise bound γ.

    Raises
    ------
    ObserverDesignError
        No point certified in float64 for any decay target.
    """
    if not (rate > 0 and np.isfinite(rate)):
        raise ObserverDesignError(f"rate must be a positive number, got {rate}")
    s = default_scaling(rate)
    av, ct, t = _scaled(p, s)
    h = 1.0 / rate
    g_w = s.time_scale * np.diag(t) * np.array([h, h * h, h, h * h])
    bd = np.diag(1.0 / np.diag(t)) @ system_matrices(p)[3] * (rate * rate / s.time_scale)
    cz = NOISE_OUTPUT @ t
    pv = cp.Variable((4, 4), symmetric=True)
    yv = cp.Variable((4, 1))
    rv = cp.Variable((1, 1))
    gv = cp.Variable(nonneg=True)  # γ̃
    a_par = cp.Parameter(nonneg=True)
    strict = _STRICT * float(np.min(g_w**2))
    cons = [pv >> np.diag(g_w**2), cp.bmat([[pv, yv], [yv.T, rv]]) >> 0, rv[0, 0] <= CORRECTION_BOUND**2]
    for v in av:
        m = v.T @ pv + pv @ v - ct.T @ yv.T - yv @ ct
        decay = m + 2.0 * a_par * pv
        cons.append((decay + decay.T) / 2 << -strict * np.eye(4))
        brl = cp.bmat([[m, pv @ bd, cz.T], [bd.T @ pv, -gv * np.eye(1), np.zeros((1, 1))],
                       [cz, np.zeros((1, 1)), -gv * np.eye(1)]])
        cons.append((brl + brl.T) / 2 << -strict * np.eye(6))
    prob = cp.Problem(cp.Minimize(gv), cons)
    reasons: list[str] = []
    for frac in DECAY_TARGETS:
        a_par.value = frac * rate / s.time_scale
        solver, status = _solve(prob)
        if not status or pv.value is None or yv.value is None or gv.value is None:
            reasons.append(f"a = {frac * rate:.3g} 1/s: {solver} {prob.status}")
            continue
        pt, g, rho = _gain_of(pv.value, yv.value, t, s.time_scale, h)
        cert = vertex_certificate(av, _to_scaled_gain(g, t, s.time_scale), ct, pt, s.time_scale)
        noise = _certified_bound(p, g, pt, float(gv.value), rate)
        if not cert.certified or not noise.certified:
            reasons.append(f"a = {frac * rate:.3g} 1/s: {solver} {status}, float64 decay {cert.margin:.3g} 1/s, "
                           f"noise bound {'holds' if noise.certified else 'fails'}")
        elif rho > CORRECTION_BOUND * (1.0 + 1e-6):
            reasons.append(f"a = {frac * rate:.3g} 1/s needs a per-sample correction ‖g‖ = {rho:.3g}")
        else:
            res = _result(DesignMethod.STRUCTURED, g, pt, t, solver, status, cert)
            return res, noise
    raise ObserverDesignError(f"structured design with a noise bound infeasible at {rate:g} Hz: " + "; ".join(reasons))
