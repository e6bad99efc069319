r"""The paper's LMIs (9) and (15), solved as printed, with a necessary condition checked first.

(9):  [[AᵀP + PA + γ²I − CᵀC/ε, P], [P, −I]] < 0,  L = P⁻¹Cᵀ/(2ε).
(15): [[AᵀP + PA + (1+γ²)I − CᵀC/ε, P, PY_d], [P, −I, 0], [Y_dᵀP, 0, −κ²I]] < 0, κ minimised.

Necessary condition. With L = P⁻¹Cᵀ/(2ε), PLC = CᵀC/(2ε), so the Schur complement of (9) reads
A_clᵀP + PA_cl + PP + γ²I < 0 with A_cl = A − LC: the bounded-real lemma for γ(sI − A_cl)⁻¹, hence
σ_min(jωI − A_cl) > γ for every ω. For v with Cv = 0, (jωI − A_cl)v = (jωI − A)v, so (9) needs

.. math:: \mu := \min_{\omega \ge 0,\; Cv = 0,\; |v| = 1} |(j\omega I - A)v| > \gamma,

and (15) needs μ > √(1 + γ²) (its (1,1) block has (1+γ²)I). μ is computed by a frequency sweep of the
smallest singular value of (jωI − A)N, N a basis of ker C, refined by Brent's method; for Table 1 μ ≈ 1.0
against γ ≈ 1.9e9, so neither LMI is ever handed to a solver there.
"""

from __future__ import annotations

import math
import warnings

import cvxpy as cp
import numpy as np
from scipy.linalg import null_space
from scipy.optimize import minimize_scalar

from observer.certificate import DesignMethod, DesignResult, FloatArray, block_certificate
from observer.errors import ObserverDesignError

SOLVERS = ("CLARABEL", "SCS")


def kernel_margin(a: FloatArray, c: FloatArray) -> tuple[float, float]:
    """μ = min over ω ≥ 0 and unit v ∈ ker C of |(jωI − A)v|, and the minimising ω [rad/s].

    Returns
    -------
    mu : float
    omega : float
    """
    n = a.shape[0]
    basis = null_space(c)
    if basis.shape[1] == 0:
        return math.inf, 0.0

    def smin(w: float) -> float:
        return float(np.linalg.svd((1j * w * np.eye(n) - a) @ basis, compute_uv=False)[-1])

    top = max(1.0, float(np.linalg.norm(a, 2)))
    # σ_min((jωI − A)N) ≥ ω − ‖A‖, so ω beyond 2‖A‖ + 1 cannot beat ω = 0 (whose value is ≤ ‖A‖).
    grid = np.concatenate(([0.0], np.logspace(-6, math.log10(2.0 * top + 1.0), 600)))
    vals = np.array([smin(float(w)) for w in grid])
    i = int(np.argmin(vals))
    best_w, best = float(grid[i]), float(vals[i])
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    if hi > lo:
        res = minimize_scalar(smin, bounds=(lo, hi), method="bounded", options={"xatol": 1e-9 * max(hi, 1e-12)})
        if float(res.fun) < best:
            best_w, best = float(res.x), float(res.fun)
    return best, best_w


def check_necessary(a: FloatArray, c: FloatArray, gamma: float, method: DesignMethod) -> None:
    """Raise :class:`ObserverDesignError` if the necessary condition of (9)/(15) fails (see module notes)."""
    mu, w = kernel_margin(a, c)
    need = gamma if method is DesignMethod.PAPER else math.sqrt(1.0 + gamma * gamma)
    name = "(9)" if method is DesignMethod.PAPER else "(15)"
    bound = "γ" if method is DesignMethod.PAPER else "√(1+γ²)"
    if not mu > need:
        raise ObserverDesignError(
            f"LMI {name} is infeasible: it needs min over Cv=0, ω of |(jωI−A)v|/|v| > {bound}, but that minimum "
            f"is {mu:.8g} (at ω = {w:.3g} rad/s) against {bound} = {need:.4g} (SI units), short by a factor "
            f"{need / mu:.3g}"
        )


def _blocks_paper(a: FloatArray, c: FloatArray, p: FloatArray, gamma: float, eps: float) -> FloatArray:
    n = a.shape[0]
    top = a.T @ p + p @ a + gamma**2 * np.eye(n) - c.T @ c / eps
    return np.block([[top, p], [p, -np.eye(n)]])


def _blocks_hinf(a: FloatArray, c: FloatArray, yd: FloatArray, p: FloatArray, gamma: float, eps: float,
                 kappa: float) -> FloatArray:
    n, m = a.shape[0], yd.shape[1]
    top = a.T @ p + p @ a + (1.0 + gamma**2) * np.eye(n) - c.T @ c / eps
    return np.block([
        [top, p, p @ yd],
        [p, -np.eye(n), np.zeros((n, m))],
        [yd.T @ p, np.zeros((m, n)), -(kappa**2) * np.eye(m)],
    ])


def _problem(a: FloatArray, c: FloatArray, yd: FloatArray | None, gamma: float, eps: float,
             method: DesignMethod) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
    n = a.shape[0]
    p = cp.Variable((n, n), symmetric=True)
    top = a.T @ p + p @ a + (gamma**2 + (0.0 if yd is None else 1.0)) * np.eye(n) - c.T @ c / eps
    if method is DesignMethod.PAPER:
        t = cp.Variable()
        lmi = cp.bmat([[top, p], [p, -np.eye(n)]])
        cons = [(lmi + lmi.T) / 2 << -t * np.eye(2 * n), p >> t * np.eye(n)]
        return cp.Problem(cp.Maximize(t), cons), p, t
    assert yd is not None
    m = yd.shape[1]
    s = cp.Variable(nonneg=True)  # κ²
    # a fixed strictness margin relative to the data: cvxpy has no strict inequalities
    tol = 1e-6 * max(1.0, gamma**2, float(np.linalg.norm(a, 2)))
    lmi = cp.bmat([[top, p, p @ yd], [p, -np.eye(n), np.zeros((n, m))], [yd.T @ p, np.zeros((m, n)), -s * np.eye(m)]])
    cons = [(lmi + lmi.T) / 2 << -tol * np.eye(2 * n + m), p >> tol * np.eye(n)]
    return cp.Problem(cp.Minimize(s), cons), p, s


def nonlinear_decay_rate(a_cl: FloatArray, p: FloatArray, gamma: float) -> float:
    r"""Certified decay α of V = eᵀPe for ė = A_cl e + ΔΩ, ‖ΔΩ‖ ≤ γ‖e‖ (d = 0).

    V̇ ≤ eᵀ(A_clᵀP + PA_cl + PP + γ²I)e ≤ −2αV with α = −½ λ_max(A_clᵀP + PA_cl + PP + γ²I, P).
    """
    n = a_cl.shape[0]
    r = np.linalg.cholesky(0.5 * (p + p.T))
    r_inv = np.linalg.inv(r)
    q = a_cl.T @ p + p @ a_cl + p @ p + gamma**2 * np.eye(n)
    return -0.5 * float(np.linalg.eigvalsh(r_inv @ (0.5 * (q + q.T)) @ r_inv.T)[-1])


def design_lipschitz(a: FloatArray, c: FloatArray, gamma: float, method: DesignMethod, *, epsilon: float,
                     yd: FloatArray | None = None) -> DesignResult:
    """Solve (9) (``PAPER``) or (15) (``HINF``, needs ``yd``) for a generic (A, C, γ) and certify the answer.

    Raises
    ------
    ObserverDesignError
        The necessary condition fails (checked before any solve), or no solver returned a certified point.
    """
    if method not in (DesignMethod.PAPER, DesignMethod.HINF):
        raise ValueError(f"design_lipschitz handles PAPER and HINF, not {method.name}")
    if method is DesignMethod.HINF and yd is None:
        raise ValueError("HINF needs the noise input matrix yd")
    if not epsilon > 0:
        raise ObserverDesignError(f"epsilon must be > 0, got {epsilon}")
    check_necessary(a, c, gamma, method)
    tried: list[str] = []
    for solver in SOLVERS:
        prob, p_var, aux = _problem(a, c, yd, gamma, epsilon, method)
        try:
            with warnings.catch_warnings():  # "may be inaccurate": the float64 certificate decides
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=solver)
        except cp.error.SolverError as exc:
            tried.append(f"{solver}: {exc}")
            continue
        if p_var.value is None or aux.value is None:
            tried.append(f"{solver}: {prob.status}")
            continue
        p = np.asarray(p_var.value, dtype=np.float64)
        p = 0.5 * (p + p.T)
        try:
            l_gain = np.linalg.solve(p, c.T) / (2.0 * epsilon)
        except np.linalg.LinAlgError:
            tried.append(f"{solver}: {prob.status}, singular P")
            continue
        a_cl = a - l_gain @ c
        kappa: float | None = None
        if method is DesignMethod.PAPER:
            block = _blocks_paper(a, c, p, gamma, epsilon)
        else:
            assert yd is not None
            kappa = math.sqrt(max(float(aux.value), 0.0))
            block = _blocks_hinf(a, c, yd, p, gamma, epsilon, kappa)
        cert = block_certificate([block], p, a_cl)
        if not cert.certified:
            tried.append(f"{solver}: {prob.status} but the float64 check fails (λ_max = {-cert.margin:.3g})")
            continue
        return DesignResult(method, tuple(float(v) for v in l_gain.ravel()), p, solver, str(prob.status), cert,
                            kappa=kappa, decay_rate=nonlinear_decay_rate(a_cl, p, gamma))
    name = "(9)" if method is DesignMethod.PAPER else "(15)"
    raise ObserverDesignError(f"LMI {name} not certified: " + "; ".join(tried))
