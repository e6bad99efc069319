"""LMI gain design: infeasibility of (9)/(15) for Table 1, the feasible path on a small system, the structured
vertex design, certify, and the scale invariance of the certificate.

Independent checks: vertex matrices and Lyapunov inequalities rebuilt here by hand and tested with
scipy.linalg.eigh (generalized), the nonlinear error decay simulated with scipy Radau, the H∞ bound of (15)
checked by a frequency sweep.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from hil.config import load_config
from observer.certificate import vertex_certificate
from observer.design import DesignMethod, DesignResult, Scaling, certify_gain, design, design_lipschitz, kernel_margin
from observer.errors import ConfigError, ObserverDesignError
from observer.lipschitz import slope_bounds
from observer.lmi_structured import _scaled, _to_scaled_gain
from observer.model import friction, system_matrices
from observer.params import PlantParams

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TABLE1 = load_config(CONFIGS / "paper.yaml").plant
SOFT = load_config(CONFIGS / "soft_shaft.yaml").plant
TABLE2_L = (324.77, 302.86, 160.21, 667.88)
UNSTABLE_L = (324.77, -302.86, 160.21, 667.88)  # L2 sign flipped: eig(A − LC) ∋ +0.93 1/s

# the small Lipschitz example: ẋ = A x + [0, γ sin x1], y = x1; min over Cv = 0 of |(jωI−A)v| = √2
A2 = np.array([[0.0, 1.0], [-1.0, -1.0]])
C2 = np.array([[1.0, 0.0]])
YD2 = np.array([[0.0], [1.0]])


def _vertices_by_hand(p: PlantParams) -> list[np.ndarray]:
    b = slope_bounds(p)
    out = []
    for kp in (p.k1 + b.phi_min, p.k1 + b.phi_max):
        for dp in (p.D + b.psi_min, p.D + b.psi_max):
            out.append(np.array([[0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [kp, p.D, -kp, -dp]]) / np.array(
                [[1], [1], [1], [p.J_m]]))
    return out


def _check_vertex_lyapunov(p: PlantParams, res: DesignResult) -> None:
    """P > 0 and (A_v − LC)ᵀP + P(A_v − LC) ≤ −2·margin·P at each vertex, by scipy's generalized eigh."""
    L = np.array(res.gain).reshape(4, 1)
    c = np.array([[0.0, 0.0, 1.0, 0.0]])
    t = np.diag([1.0, 1e3, 1.0, 1e3])  # congruence for accuracy only: generalized eigenvalues are invariant
    pt = t @ res.P @ t
    assert np.all(np.linalg.eigvalsh(pt) > 0)
    for av in _vertices_by_hand(p):
        acl = np.linalg.inv(t) @ (av - L @ c) @ t
        lam = scipy.linalg.eigh(acl.T @ pt + pt @ acl, pt, eigvals_only=True)
        assert lam.max() <= -2.0 * res.certificate.margin * (1 - 1e-6)
        assert np.all(np.linalg.eigvals(av - L @ c).real < 0)


# ---------------------------------------------------------------- (9), (15) for Table 1: infeasible


def test_kernel_margin_table1_is_one() -> None:
    a, _, c, _ = system_matrices(TABLE1)
    mu, _ = kernel_margin(a, c)
    assert 0.99 < mu <= 1.0
    # independent: v = e1 − (k1/D) e2 (normalised) at ω = 0 gives |Av|/|v| just below 1
    v = np.array([1.0, -TABLE1.k1 / TABLE1.D, 0.0, 0.0])
    ratio = np.linalg.norm(a @ v) / np.linalg.norm(v)
    assert ratio < 1.0 and mu <= ratio * (1 + 1e-9)
    # a different sweep cannot find a smaller value
    from scipy.linalg import null_space

    n = null_space(c)
    for w in np.concatenate(([0.0], np.logspace(-3, 10, 300))):
        assert np.linalg.svd((1j * w * np.eye(4) - a) @ n, compute_uv=False)[-1] >= mu * (1 - 1e-7)


@pytest.mark.parametrize(("method", "name"), [(DesignMethod.PAPER, "(9)"), (DesignMethod.HINF, "(15)")])
def test_paper_and_hinf_infeasible_for_table1_before_any_solve(method: DesignMethod, name: str,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    def no_solve(self: cp.Problem, *args: object, **kwargs: object) -> None:
        raise AssertionError("the solver must not be called: the necessary condition already fails")

    monkeypatch.setattr(cp.Problem, "solve", no_solve)
    with pytest.raises(ObserverDesignError) as info:
        design(TABLE1, method, epsilon=1e-6)
    msg = str(info.value)
    assert name in msg and "infeasible" in msg and "\n" not in msg
    assert "1.948e+09" in msg  # γ of (10)
    found = re.search(r"minimum is ([0-9.e+-]+)", msg)  # the minimum of |(jωI−A)v|/|v| over Cv = 0
    assert found is not None and 0.99 < float(found.group(1)) <= 1.0


# ---------------------------------------------------------------- (9), (15) on a small feasible system


def _simulate_error(L: np.ndarray, gamma: float, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Plant ẋ = A x + [0, γ sin x1] and observer (7), Radau; returns times and errors e = x − x̂."""

    def f(_t: float, z: np.ndarray) -> np.ndarray:
        x, xh = z[:2], z[2:]
        om = np.array([0.0, gamma * math.sin(x[0])])
        omh = np.array([0.0, gamma * math.sin(xh[0])])
        u = np.array([0.0, math.sin(3.0 * _t)])
        dx = A2 @ x + om + u
        dxh = A2 @ xh + omh + u + (L * (x[0] - xh[0])).ravel()
        return np.concatenate((dx, dxh))

    sol = solve_ivp(f, (0.0, t_end), [1.0, -1.0, -0.5, 2.0], method="Radau", rtol=1e-10, atol=1e-12,
                    dense_output=True)
    ts = np.linspace(0.0, t_end, 200)
    z = sol.sol(ts)
    return ts, (z[:2] - z[2:]).T


@pytest.mark.parametrize("method", [DesignMethod.PAPER, DesignMethod.HINF])
def test_small_system_feasible_and_certified(method: DesignMethod) -> None:
    gamma, eps = 0.5, 0.1
    res = design_lipschitz(A2, C2, gamma, method, epsilon=eps, yd=YD2)
    assert res.certificate.certified and res.certificate.margin > 0
    P = res.P
    L = np.array(res.gain).reshape(2, 1)
    np.testing.assert_allclose(L, np.linalg.solve(P, C2.T) / (2 * eps), rtol=1e-12)  # (8)
    # independent float64 check of (9)'s Schur complement: A_clᵀP + PA_cl + PP + γ²I < 0
    acl = A2 - L @ C2
    extra = 0.0 if method is DesignMethod.PAPER else 1.0
    q = acl.T @ P + P @ acl + P @ P + (gamma**2 + extra) * np.eye(2)
    assert np.linalg.eigvalsh(q).max() < 0
    if method is DesignMethod.HINF:
        assert res.kappa is not None
        # (15) bounds the H∞ norm d → e; on the linear part: max_ω |(jωI − A_cl)⁻¹ Y_d| ≤ κ
        hinf = max(np.linalg.norm(np.linalg.solve(1j * w * np.eye(2) - acl, YD2)) for w in np.logspace(-3, 3, 2000))
        assert hinf <= res.kappa * (1 + 1e-9)
    # the nonlinear error decays at least as fast as certified: ‖e(t)‖_P ≤ e^{−αt} ‖e(0)‖_P
    assert res.decay_rate is not None and res.decay_rate > 0
    ts, e = _simulate_error(L, gamma, 6.0)
    vp = np.sqrt(np.einsum("ti,ij,tj->t", e, P, e))
    assert np.all(vp <= np.exp(-res.decay_rate * ts) * vp[0] * (1 + 1e-6) + 1e-9)
    assert vp[-1] < 0.1 * vp[0]


def test_small_system_necessary_condition() -> None:
    mu, _ = kernel_margin(A2, C2)
    assert mu == pytest.approx(math.sqrt(2.0), rel=1e-9)
    with pytest.raises(ObserverDesignError, match=r"\(9\) is infeasible.*1\.41421"):
        design_lipschitz(A2, C2, 1.5, DesignMethod.PAPER, epsilon=0.1)
    with pytest.raises(ObserverDesignError, match=r"\(15\) is infeasible"):
        design_lipschitz(A2, C2, 1.05, DesignMethod.HINF, epsilon=0.1, yd=YD2)  # needs √(1+γ²) < √2


# ---------------------------------------------------------------- structured


@pytest.mark.parametrize("p", [TABLE1, SOFT], ids=["table1", "soft_shaft"])
def test_structured_succeeds_with_positive_margin(p: PlantParams) -> None:
    res = design(p, DesignMethod.STRUCTURED, rate=1000.0)
    assert res.method is DesignMethod.STRUCTURED
    assert res.certificate.certified and res.certificate.margin > 0
    assert res.decay_rate == res.certificate.margin
    assert len(res.certificate.closed_loop_eigenvalues) == 4 and len(res.certificate.lmi_max_eigenvalues) == 4
    _check_vertex_lyapunov(p, res)
    h = 1e-3
    g = np.array(res.gain) * np.array([h, h * h, h, h * h])
    assert np.linalg.norm(g) <= 1.0 + 1e-9  # per-sample correction bound that suits 1 kHz


def test_soft_shaft_config_gain_is_the_structured_design() -> None:
    res = design(SOFT, DesignMethod.STRUCTURED, rate=1000.0)
    cfg_gain = load_config(CONFIGS / "soft_shaft.yaml").observer.gain
    np.testing.assert_allclose(cfg_gain, res.gain, rtol=2e-4)


def test_structured_error_decays_on_soft_shaft_radau() -> None:
    """The nonlinear plant and observer (7) with the structured gain, integrated by Radau: ‖e‖_P ≤ e^{−αt}‖e0‖_P."""
    p = SOFT
    res = design(p, DesignMethod.STRUCTURED, rate=1000.0)
    a, b, _, _ = system_matrices(p)
    L = np.array(res.gain)

    def phi(x: np.ndarray) -> float:  # (3) minus its linear part, written out here
        d = x[2] - x[0]
        tb = p.theta_B
        return p.k2 * d**3 if abs(d) <= tb else 3 * p.k2 * tb**2 * d - math.copysign(2 * p.k2 * tb**3, d)

    def omega(x: np.ndarray) -> float:
        return -(phi(x) + friction(p, x[3])) / p.J_m

    def f(t: float, z: np.ndarray) -> np.ndarray:
        x, xh = z[:4], z[4:]
        tau = 0.3 * math.sin(2 * math.pi * 2 * t)
        dx = a @ x + b.ravel() * tau
        dx[3] += omega(x)
        acc_l = (p.D * (x[3] - x[1]) + p.k1 * (x[2] - x[0]) + phi(x)) / p.J_l  # no gravity on this rig
        dx[1] = acc_l  # true link acceleration (J_l side); the observer receives it as y2
        dxh = a @ xh + b.ravel() * tau + L * (x[2] - xh[2])
        dxh[3] += omega(xh)
        dxh[1] += acc_l
        return np.concatenate((dx, dxh))

    z0 = np.array([0.0, 0.0, 0.0, 0.0, 2e-3, 0.3, -1e-3, -0.5])
    sol = solve_ivp(f, (0.0, 0.3), z0, method="Radau", rtol=1e-9, atol=1e-12, dense_output=True)
    ts = np.linspace(0.0, 0.3, 120)
    z = sol.sol(ts)
    e = (z[:4] - z[4:]).T
    vp = np.sqrt(np.einsum("ti,ij,tj->t", e, res.P, e))
    assert np.all(vp <= np.exp(-res.certificate.margin * ts) * vp[0] * (1 + 1e-6))
    assert vp[-1] < 0.1 * vp[0]


# ---------------------------------------------------------------- certify


def test_certify_table2_gain() -> None:
    res = design(TABLE1, DesignMethod.CERTIFY, gain=TABLE2_L)
    assert res.certificate.certified and res.gain == TABLE2_L
    # a certified decay cannot beat the slowest mode (≈ −0.935 1/s)
    assert 0 < res.certificate.margin <= 0.9351
    _check_vertex_lyapunov(TABLE1, res)


@pytest.mark.parametrize("gain", [UNSTABLE_L, (0.0, 0.0, 0.0, 0.0)], ids=["unstable", "zero"])
def test_certify_rejects_destabilising_gain(gain: tuple[float, ...]) -> None:
    with pytest.raises(ObserverDesignError, match="not certified"):
        design(TABLE1, DesignMethod.CERTIFY, gain=gain)


def test_certify_rejects_table2_gain_on_soft_shaft() -> None:
    with pytest.raises(ObserverDesignError, match="not certified"):
        design(SOFT, DesignMethod.CERTIFY, gain=TABLE2_L)


@pytest.mark.parametrize("gain", [(1.0, 2.0, 3.0), (1.0, math.nan, 3.0, 4.0)])
def test_certify_bad_gain_is_config_error(gain: tuple[float, ...]) -> None:
    with pytest.raises(ConfigError):
        design(TABLE1, DesignMethod.CERTIFY, gain=gain)


SCALINGS = [
    Scaling(1e3, (1.0, 1e3, 1.0, 1e3)),
    Scaling(1e4, (1.0, 3e2, 2.0, 5e3)),
    Scaling(1e2, (0.5, 1e2, 1.0, 1e2)),
]


@pytest.mark.parametrize(("p", "gain", "verdict"), [
    (TABLE1, TABLE2_L, True),
    (TABLE1, UNSTABLE_L, False),
    (SOFT, (332.71, 3285.0, 735.49, 5.0081e5), True),
    (SOFT, TABLE2_L, False),
], ids=["table1-table2L", "table1-unstable", "soft-structuredL", "soft-table2L"])
def test_certify_verdict_independent_of_scaling(p: PlantParams, gain: tuple[float, ...], verdict: bool) -> None:
    got = []
    margins = []
    for s in SCALINGS:
        try:
            res = certify_gain(p, np.array(gain), scaling=s)
            got.append(res.certificate.certified)
            margins.append(res.certificate.margin)
        except ObserverDesignError:
            got.append(False)
    assert got == [verdict] * len(SCALINGS)
    if verdict:
        assert max(margins) / min(margins) < 1.01  # each finds a ≈ a_max/2; certified α agrees


@settings(max_examples=40, deadline=None)
@given(st.tuples(*[st.floats(-3.0, 3.0)] * 4), st.floats(-2.0, 2.0))
def test_certificate_invariant_under_coordinates(log_t: tuple[float, ...], log_w: float) -> None:
    """λ_v(M_v, P) computed in two coordinate systems from the same P agree (the certificate's law)."""
    base = Scaling(1e3, (1.0, 1e3, 1.0, 1e3))
    res = _CACHE.get("r")
    if res is None:
        res = _CACHE["r"] = certify_gain(TABLE1, np.array(TABLE2_L), scaling=base)
    t1, t2, t3, t4 = (v * 10**lt for v, lt in zip(base.state_scale, log_t, strict=True))
    other = Scaling(1e3 * 10**log_w, (t1, t2, t3, t4))
    av, ct, t = _scaled(TABLE1, other)
    g = np.array(res.gain)
    cert = vertex_certificate(av, _to_scaled_gain(g, t, other.time_scale), ct, t @ res.P @ t, other.time_scale)
    np.testing.assert_allclose(cert.lmi_max_eigenvalues, res.certificate.lmi_max_eigenvalues, rtol=1e-5)
    assert cert.certified


_CACHE: dict[str, DesignResult | None] = {}
