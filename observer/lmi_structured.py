r"""Slope-bounded vertex LMIs for the joint: the ``structured`` design and ``certify``.

Error dynamics. With e = x − x̂ and the mean-value theorem on φ (argument δ = x₃ − x₁) and ψ (argument x₄),

.. math::
    \dot e = (A + \Delta A(s_\phi, s_\psi) - LC)\,e,\qquad
    \Delta A = -\frac{1}{J_m} e_4\,[-s_\phi,\ 0,\ s_\phi,\ s_\psi],\quad
    s_\phi \in [\phi'_{\min}, \phi'_{\max}],\ s_\psi \in [\psi'_{\min}, \psi'_{\max}],

affine in (s_φ, s_ψ), so ΔA(t) stays in the convex hull of the 4 vertex matrices A_v. A common P with

.. math:: (A_v - LC)^\top P + P(A_v - LC) \le -2aP - \delta I \quad (v = 1..4),\qquad Y = PL

proves ‖e(t)‖_P ≤ e^{−at}‖e(0)‖_P for the nonlinear observer.

Scaling (exact congruence + time scaling, undone in the result): time unit 1/ω₀, e = Tz, so
Ã_v = T⁻¹A_vT/ω₀, C̃ = CT, L̃ = T⁻¹L/ω₀, P̃ = TPT. Default ω₀ = rate, T = diag(1, rate, 1, rate): angles in rad,
speeds in rad per sample, and L̃ = (L₁h, L₂h², L₃h, L₄h²) is the correction applied per sample (h = 1/rate).

Gain bound that suits the loop rate. The correction applied per sample is g = (L₁h, L₂h², L₃h, L₄h²)
(h = 1/rate); ``structured`` minimises ρ = ‖g‖ for a decay target a and accepts the result only if ρ ≤ 1 (no
correction larger than the innovation per sample; the poles that L places then satisfy |λ|h ≲ ρ and the
fixed-rate observer resolves its own error dynamics). A pole-radius bound cannot be used: the motor mode
−D/J_m ≈ −5.8e5 s⁻¹ of Table 1 is physical and far outside any disk that suits 1 kHz. As LMIs,
[[P̃, Ỹ], [Ỹᵀ, r]] ⪰ 0 gives L̃ᵀP̃L̃ ≤ r and P̃ ⪰ G² with G = ω₀·T·diag(h, h², h, h²) gives ‖g‖² = ‖GL̃‖² ≤ r;
minimise r. The decay target is a = rate/100 (10 s⁻¹ at 1 kHz, ten times faster than Table 2's slowest error
mode), then rate/1000 if that fails. Strictness comes from the 2aP term (a > 0, relative to P, so independent
of the scaling) plus a small −δI; the float64 certificate then decides.

Certify. Given L, the necessary bound a_max = min_v(−max Re eig(A_v − LC)) is computed first (a_max ≤ 0: a
vertex is unstable, no common P exists, reject). Otherwise solve P̃ ⪰ I, M_v + 2aP̃ ⪯ 0 with a = a_max/2 (then
a_max/10), minimise tr P̃, and certify in float64.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from observer.certificate import Certificate, DesignMethod, DesignResult, FloatArray, vertex_certificate
from observer.errors import ObserverDesignError
from observer.lipschitz import SlopeBounds, slope_bounds
from observer.model import system_matrices
from observer.params import PlantParams

if TYPE_CHECKING:
    import cvxpy as cp

SOLVERS = ("CLARABEL", "SCS")
CORRECTION_BOUND = 1.0  # ρ_max: accepted per-sample correction ‖g‖ (module notes)
DECAY_TARGETS = (1.0 / 100.0, 1.0 / 1000.0)  # decay targets a, as fractions of the loop rate, tried in order
CERTIFY_FRACTIONS = (0.5, 0.1)  # certify: a as fractions of the necessary bound a_max
_STRICT = 1e-6  # structured: extra −δI besides 2aP; without it CLARABEL fails on Table 1 at a = 10 1/s


@dataclass(frozen=True, slots=True)
class Scaling:
    """Numerical coordinates: time unit 1/``time_scale`` s, e = diag(``state_scale``)·z."""

    time_scale: float
    state_scale: tuple[float, float, float, float]

    def matrix(self) -> FloatArray:
        return np.diag(np.asarray(self.state_scale, dtype=np.float64))


def default_scaling(rate: float) -> Scaling:
    """ω₀ = rate, T = diag(1, rate, 1, rate) (see module notes)."""
    return Scaling(rate, (1.0, rate, 1.0, rate))


def vertex_matrices(p: PlantParams, bounds: SlopeBounds | None = None) -> list[FloatArray]:
    """The 4 vertex matrices A + ΔA(s_φ, s_ψ), s_φ ∈ {φ'min, φ'max}, s_ψ ∈ {ψ'min, ψ'max} (SI)."""
    b = slope_bounds(p) if bounds is None else bounds
    a, _, _, _ = system_matrices(p)
    out = []
    for s_phi in (b.phi_min, b.phi_max):
        for s_psi in (b.psi_min, b.psi_max):
            d = np.zeros((4, 4))
            d[3] = np.array([s_phi, 0.0, -s_phi, -s_psi]) / p.J_m
            out.append(a + d)
    return out


def _scaled(p: PlantParams, scaling: Scaling) -> tuple[list[FloatArray], FloatArray, FloatArray]:
    t = scaling.matrix()
    t_inv = np.diag(1.0 / np.diag(t))
    _, _, c, _ = system_matrices(p)
    av = [t_inv @ v @ t / scaling.time_scale for v in vertex_matrices(p)]
    return av, c @ t, t


def _to_scaled_gain(gain: FloatArray, t: FloatArray, w0: float) -> FloatArray:
    return np.diag(1.0 / np.diag(t)) @ gain.reshape(4, 1) / w0


def _gain_of(p_value: object, y_value: object, t: FloatArray, w0: float, h: float
             ) -> tuple[FloatArray, FloatArray, float]:
    r"""The design's answer in SI: (P symmetrised, L = w0·T·P⁻¹Y, ρ = ‖L ∘ (h, h², h, h²)‖) from the scaled
    solution (P, Y) of the LMI (time scale w0, state scaling T)."""
    pt = np.asarray(p_value, dtype=np.float64)
    pt = 0.5 * (pt + pt.T)
    lt = np.linalg.solve(pt, np.asarray(y_value, dtype=np.float64))
    g = (w0 * t @ lt).reshape(4)
    return pt, g, float(np.linalg.norm(g * np.array([h, h * h, h, h * h])))


def _solve(prob: cp.Problem) -> tuple[str, str]:
    """CLARABEL, then SCS if CLARABEL returned no point. Returns (solver, status); status '' = no point."""
    import cvxpy as cp  # here: checking a stored P (:func:`check_certificate`) needs no solver (0.2 s to import)

    for solver in SOLVERS:
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the float64 certificate decides
                warnings.simplefilter("ignore", UserWarning)
                if solver == "SCS":
                    prob.solve(solver=solver, max_iters=20000, eps=1e-9)
                else:
                    prob.solve(solver=solver)
        except cp.error.SolverError:
            continue
        if prob.status not in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, cp.UNBOUNDED) and all(
            v.value is not None for v in prob.variables()
        ):
            return solver, str(prob.status)
        if prob.status in (cp.INFEASIBLE, cp.UNBOUNDED):
            return solver, ""
    return SOLVERS[-1], ""


def _closed_loop_si(p: PlantParams, g: FloatArray) -> list[npt.NDArray[np.complex128]]:
    _, _, c, _ = system_matrices(p)
    return [np.linalg.eigvals(v - g.reshape(4, 1) @ c).astype(np.complex128) for v in vertex_matrices(p)]


def _result(method: DesignMethod, g: FloatArray, pt: FloatArray, t: FloatArray, solver: str, status: str,
            cert: Certificate) -> DesignResult:
    t_inv = np.diag(1.0 / np.diag(t))
    p_si = t_inv @ (0.5 * (pt + pt.T)) @ t_inv  # V = zᵀP̃z = eᵀ T⁻¹P̃T⁻¹ e
    return DesignResult(method, tuple(float(v) for v in g), p_si, solver, status, cert, decay_rate=cert.margin,
                        scaled_P=pt)


def check_certificate(p: PlantParams, gain: FloatArray, pt: FloatArray, *, rate: float = 1000.0, solver: str = "",
                      status: str = "") -> DesignResult | None:
    """The certify result of L = ``gain`` [SI] proved by ``pt``, P̃ in the default scaling of ``rate`` (what
    :func:`certify_gain` found and returned as ``scaled_P``), or None if ``pt`` proves nothing.

    The same float64 :func:`observer.certificate.vertex_certificate` on the same vertices as :func:`certify_gain`
    makes of a solver's point, so a P found before gives the same result to the last bit, without a solve.
    """
    s = default_scaling(rate)
    g = np.asarray(gain, dtype=np.float64).reshape(4)
    pt = np.asarray(pt, dtype=np.float64)
    if pt.shape != (4, 4) or not (np.all(np.isfinite(pt)) and np.all(np.isfinite(g))):
        return None
    av, ct, t = _scaled(p, s)
    cert = vertex_certificate(av, _to_scaled_gain(g, t, s.time_scale), ct, pt, s.time_scale)
    return _result(DesignMethod.CERTIFY, g, pt, t, solver, status, cert) if cert.certified else None


def certify_gain(p: PlantParams, gain: FloatArray, *, scaling: Scaling | None = None,
                 rate: float = 1000.0) -> DesignResult:
    """Find P proving that L = ``gain`` [SI] stabilises every vertex, hence the nonlinear error dynamics.

    Raises
    ------
    ObserverDesignError
        "not certified", with the reason (an unstable vertex, or the solver/float64 check that failed).
    """
    import cvxpy as cp

    s = default_scaling(rate) if scaling is None else scaling
    g = np.asarray(gain, dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(g)):
        raise ObserverDesignError(f"gain {g.tolist()} not certified: non-finite entries")
    a_max = min(-float(np.max(ev.real)) for ev in _closed_loop_si(p, g))
    if not a_max > 0:
        raise ObserverDesignError(
            f"gain {g.tolist()} not certified: a slope vertex A+ΔA_v−LC has an eigenvalue with real part "
            f"{-a_max:.4g} 1/s >= 0, so no common Lyapunov P exists"
        )
    av, ct, t = _scaled(p, s)
    lt = _to_scaled_gain(g, t, s.time_scale)
    acl = [v - lt @ ct for v in av]
    pv = cp.Variable((4, 4), symmetric=True)
    a_par = cp.Parameter(nonneg=True)
    cons = [pv >> np.eye(4)]
    for m in acl:
        lmi = m.T @ pv + pv @ m + 2.0 * a_par * pv
        cons.append((lmi + lmi.T) / 2 << 0)
    prob = cp.Problem(cp.Minimize(cp.trace(pv)), cons)
    reasons: list[str] = []
    for frac in CERTIFY_FRACTIONS:
        a_par.value = frac * a_max / s.time_scale
        solver, status = _solve(prob)
        if not status or pv.value is None:
            reasons.append(f"a = {frac * a_max:.3g} 1/s: {solver} {prob.status}")
            continue
        pt = np.asarray(pv.value, dtype=np.float64)
        cert = vertex_certificate(av, lt, ct, pt, s.time_scale)
        if cert.certified:
            return _result(DesignMethod.CERTIFY, g, pt, t, solver, status, cert)
        reasons.append(f"a = {frac * a_max:.3g} 1/s: {solver} {status}, float64 decay {cert.margin:.3g} 1/s")
    raise ObserverDesignError(
        f"gain {g.tolist()} not certified: no common Lyapunov P found for the 4 slope vertices "
        f"(vertex decay bound {a_max:.4g} 1/s; " + "; ".join(reasons) + ")"
    )


def design_structured(p: PlantParams, *, rate: float = 1000.0, scaling: Scaling | None = None) -> DesignResult:
    """Vertex design with Y = PL free: the smallest per-sample correction for the decay target (module notes).

    Raises
    ------
    ObserverDesignError
        No certified gain with ‖g‖ ≤ ``CORRECTION_BOUND`` for any decay target.
    """
    import cvxpy as cp

    if not (rate > 0 and np.isfinite(rate)):
        raise ObserverDesignError(f"rate must be a positive number, got {rate}")
    s = default_scaling(rate) if scaling is None else scaling
    av, ct, t = _scaled(p, s)
    h = 1.0 / rate
    g_w = s.time_scale * np.diag(t) * np.array([h, h * h, h, h * h])
    pv = cp.Variable((4, 4), symmetric=True)
    yv = cp.Variable((4, 1))
    rv = cp.Variable((1, 1))
    a_par = cp.Parameter(nonneg=True)
    strict = _STRICT * float(np.min(g_w**2))  # relative to the normalisation P̃ ⪰ G²
    cons = [pv >> np.diag(g_w**2), cp.bmat([[pv, yv], [yv.T, rv]]) >> 0]
    for v in av:
        lmi = v.T @ pv + pv @ v - ct.T @ yv.T - yv @ ct + 2.0 * a_par * pv
        cons.append((lmi + lmi.T) / 2 << -strict * np.eye(4))
    prob = cp.Problem(cp.Minimize(rv[0, 0]), cons)
    reasons: list[str] = []
    for frac in DECAY_TARGETS:
        a_par.value = frac * rate / s.time_scale
        solver, status = _solve(prob)
        if not status or pv.value is None or yv.value is None:
            reasons.append(f"a = {frac * rate:.3g} 1/s: {solver} {prob.status}")
            continue
        pt, g, rho = _gain_of(pv.value, yv.value, t, s.time_scale, h)
        cert = vertex_certificate(av, _to_scaled_gain(g, t, s.time_scale), ct, pt, s.time_scale)
        if not cert.certified:
            reasons.append(f"a = {frac * rate:.3g} 1/s: {solver} {status}, float64 decay {cert.margin:.3g} 1/s")
        elif rho > CORRECTION_BOUND:
            reasons.append(f"a = {frac * rate:.3g} 1/s needs a per-sample correction ‖g‖ = {rho:.3g} > "
                           f"{CORRECTION_BOUND:g}")
        else:
            return _result(DesignMethod.STRUCTURED, g, pt, t, solver, status, cert)
    raise ObserverDesignError(f"structured design infeasible at {rate:g} Hz: " + "; ".join(reasons))
