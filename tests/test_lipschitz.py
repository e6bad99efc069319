"""Lipschitz constant (10), true slope bounds of φ and ψ, and ‖Ω(x) − Ω(x̂)‖ ≤ γ‖x − x̂‖ on random pairs.

The slope ranges are checked against tests/reference.py (written from the paper, not through observer.model).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import load_config
from observer.lipschitz import paper_gamma, paper_gamma_is_valid, slope_bounds, slope_gamma
from observer.model import friction_slope, omega_nl, phi_slope
from observer.params import PlantParams
from tests.reference import dfm_paper, dk_paper, fm_paper, k_paper

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TABLE1 = load_config(CONFIGS / "paper.yaml").plant
SOFT = load_config(CONFIGS / "soft_shaft.yaml").plant


def test_paper_gamma_table1() -> None:
    theta_b = 2.0 / 60.0 * math.pi / 180.0
    expected = (6 * 9.85e11 * theta_b**2 + 5 * 1.5) / 0.001027
    assert paper_gamma(TABLE1) == pytest.approx(expected, rel=1e-12)
    assert paper_gamma(TABLE1) == pytest.approx(1.948e9, rel=1e-3)


def test_slope_bounds_table1_match_reference() -> None:
    b = slope_bounds(TABLE1)
    assert b.psi_min == pytest.approx(-0.1815, abs=1e-4)
    assert b.psi_max == pytest.approx(7.506, abs=1e-6)  # f_v + α f_c at ω = 0: not ≤ α f_c = 7.5
    assert b.phi_min == 0.0
    assert b.phi_max == pytest.approx(3 * 9.85e11 * TABLE1.theta_B**2, rel=1e-12)
    # independent: central differences of the paper's F_m, dense grid (ψ' is even)
    w = np.linspace(0.0, 20.0, 40001)
    ref = np.array([dfm_paper(TABLE1, float(v)) for v in w])
    assert ref.min() == pytest.approx(b.psi_min, abs=1e-6)
    assert ref.max() == pytest.approx(b.psi_max, abs=1e-6)
    d = np.linspace(-3 * TABLE1.theta_B, 3 * TABLE1.theta_B, 2001)
    dk = np.array([dk_paper(TABLE1, 0.0, float(v)) for v in d]) - TABLE1.k1
    assert dk.min() >= b.phi_min and dk.max() == pytest.approx(b.phi_max, rel=1e-12)


@pytest.mark.parametrize("p", [TABLE1, SOFT], ids=["table1", "soft_shaft"])
def test_paper_gamma_valid_and_slope_gamma_tight(p: PlantParams) -> None:
    """(10) is a valid constant here, and √(2φ̄² + ψ̄²)/J_m is attained (so no smaller constant exists)."""
    assert paper_gamma_is_valid(p)
    g = slope_gamma(p)
    b = slope_bounds(p)
    # beyond the break-point φ' = φ̄; at ω = 0 ψ' = ψ'max: the ratio approaches γ along (−φ̄, 0, φ̄, ψ̄)
    x = np.array([0.0, 0.0, 2.0 * p.theta_B, 0.0])
    direction = np.array([-b.phi_max, 0.0, b.phi_max, b.psi_max])
    e = 1e-9 * direction / np.linalg.norm(direction)
    ratio = np.linalg.norm(omega_nl(p, x + e) - omega_nl(p, x)) / np.linalg.norm(e)
    assert ratio == pytest.approx(g, rel=1e-4)


def _near(points: list[float], width: float) -> st.SearchStrategy[float]:
    return st.sampled_from(points).flatmap(lambda c: st.floats(c - width, c + width))


def _pair_strategy(p: PlantParams) -> st.SearchStrategy[tuple[np.ndarray, np.ndarray]]:
    tb = p.theta_B
    delta = st.one_of(st.floats(-5 * tb, 5 * tb), _near([-tb, tb], 0.05 * tb))
    omega = st.one_of(st.floats(-20.0, 20.0), _near([0.0], 0.5), st.floats(-1e3, 1e3))
    base = st.floats(-10.0, 10.0)

    def state(th_l: float, w_l: float, d: float, w_m: float) -> np.ndarray:
        return np.array([th_l, w_l, th_l + d, w_m])

    one = st.builds(state, base, base, delta, omega)
    return st.tuples(one, one)


@pytest.mark.parametrize("p", [TABLE1, SOFT], ids=["table1", "soft_shaft"])
def test_omega_lipschitz_property(p: PlantParams) -> None:
    gammas = (slope_gamma(p), paper_gamma(p))

    @settings(max_examples=400, deadline=None)
    @given(_pair_strategy(p))
    def check(pair: tuple[np.ndarray, np.ndarray]) -> None:
        x, xh = pair
        dx = float(np.linalg.norm(x - xh))
        d_omega = float(np.linalg.norm(omega_nl(p, x) - omega_nl(p, xh)))
        for g in gammas:
            assert d_omega <= g * dx * (1 + 1e-9) + 1e-12 * g
        # independent: the paper's K and F_m give the same Ω₄ (φ = K − k1 δ, ψ = F_m)
        for s in (x, xh):
            phi_ref = k_paper(p, s[0], s[2]) - p.k1 * (s[2] - s[0])
            assert omega_nl(p, s)[3] == pytest.approx(-(phi_ref + fm_paper(p, s[3])) / p.J_m, rel=1e-9, abs=1e-6)

    check()


TABLE1_BOUNDS = slope_bounds(TABLE1)


@settings(max_examples=300, deadline=None)
@given(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0), st.floats(-1e-2, 1e-2))
def test_slopes_inside_bounds(w1: float, w2: float, d: float) -> None:
    b = TABLE1_BOUNDS
    assert b.psi_min - 1e-12 <= friction_slope(TABLE1, w1) <= b.psi_max + 1e-12
    assert b.phi_min <= phi_slope(TABLE1, d) <= b.phi_max
    if abs(w1 - w2) > 1e-6:  # mean-value theorem: secant slopes lie in the same range
        sec = (fm_paper(TABLE1, w1) - fm_paper(TABLE1, w2)) / (w1 - w2)
        assert b.psi_min - 1e-9 <= sec <= b.psi_max + 1e-9
