"""observer.brent is scipy's bounded Brent minimiser operation for operation: the same x, bit for bit, on the
friction slope it serves (observer.lipschitz) and on arbitrary smooth functions; slope_bounds is what it was with
scipy."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from hil.config import load_config
from observer import lipschitz
from observer.brent import bounded_minimum
from observer.model import friction_slope

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
PLANTS = [load_config(CONFIGS / name).plant for name in ("paper.yaml", "soft_shaft.yaml")]


def _scipy(f, lo: float, hi: float, xatol: float) -> float:  # type: ignore[no-untyped-def]
    return float(minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": xatol}).x)


@settings(max_examples=300, deadline=None)
@given(st.floats(-5.0, 5.0), st.floats(0.1, 30.0), st.floats(-3.0, 3.0), st.floats(-10.0, 10.0),
       st.floats(1e-6, 20.0), st.sampled_from([1e-5, 1e-9, 1e-12]))
def test_the_same_minimum_as_scipy(a: float, b: float, c: float, lo: float, width: float, xatol: float) -> None:
    def f(x: float) -> float:
        return (x - c) ** 2 + a * math.cos(b * x)

    hi = lo + width
    assert bounded_minimum(f, lo, hi, xatol) == _scipy(f, lo, hi, xatol)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(PLANTS), st.floats(0.3, 3.0), st.floats(0.3, 3.0), st.floats(0.0, 0.95),
       st.floats(0.0, 8.0), st.sampled_from([1.0, -1.0]))
def test_the_same_minimum_as_scipy_on_the_friction_slope(p, alpha: float, beta: float, mu_k: float,  # type: ignore[no-untyped-def]
                                                         w0: float, sign: float) -> None:
    q = dataclasses.replace(p, alpha=p.alpha * alpha, beta=p.beta * beta, mu_k=mu_k)

    def f(w: float) -> float:
        return sign * friction_slope(q, w)

    lo, hi = w0, w0 + 0.5
    xatol = 1e-12 * max(1.0, hi)
    assert bounded_minimum(f, lo, hi, xatol) == _scipy(f, lo, hi, xatol)


@pytest.mark.parametrize("p", PLANTS, ids=["table1", "soft_shaft"])
def test_slope_bounds_are_those_found_with_scipy(p, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    ours = lipschitz.slope_bounds(p)
    monkeypatch.setattr(lipschitz, "bounded_minimum", lambda f, lo, hi, xatol: _scipy(f, lo, hi, xatol))
    assert lipschitz.slope_bounds(p) == ours


def test_bad_bounds() -> None:
    with pytest.raises(ValueError, match="finite lo <= hi"):
        bounded_minimum(abs, 1.0, 0.0)
    with pytest.raises(ValueError, match="finite lo <= hi"):
        bounded_minimum(abs, 0.0, math.inf)
