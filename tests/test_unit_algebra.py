"""The unit algebra of config values: dimensions derived from the unit expression (``drivers.units.parse_unit``)."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.units import BASES, DIMENSIONS, UNITS, dimension_name, parse_quantity, parse_unit
from hil.config.section import Section
from observer.errors import ConfigError

SYMBOLS = sorted(UNITS)
PREFIXABLE = ("g", "m", "s", "N", "Hz", "rad", "bit")
PREFIX = {"n": 1e-9, "u": 1e-6, "m": 1e-3, "c": 1e-2, "k": 1e3, "M": 1e6}


@pytest.mark.parametrize(("text", "si", "dim"), [
    ("5 N*m/rad/s", 5.0, "integral_gain"),  # N·m/(rad·s): once parsed as a damping
    ("5 N*m/(rad*s)", 5.0, "integral_gain"),
    ("600 N*m*s/rad", 600.0, "damping"),
    ("2 N m", 2.0, "torque"), ("2 N·m", 2.0, "torque"), ("2 N*m", 2.0, "torque"), ("250 mN*m", 0.25, "torque"),
    ("3 N m / rad", 3.0, "stiffness"), ("1 N*m/rad^3", 1.0, "cubic_stiffness"),
    ("90 deg/s", math.pi / 2, "speed"), ("60 rpm", 2 * math.pi, "speed"), ("2 rad/s^2", 2.0, "acceleration"),
    ("10 Hz", 10.0, "frequency"), ("10 1/s", 10.0, "frequency"), ("4 1/s^2", 4.0, "frequency^2"),
    ("2 kHz", 2000.0, "frequency"), ("5 ms", 5e-3, "time"), ("100 us", 1e-4, "time"), ("1 min", 60.0, "time"),
    ("1 Mbit/s", 1e6, "bitrate"), ("0.5 s/rad", 0.5, "inverse_speed"), ("1.5 kg*m^2", 1.5, "inertia"),
    ("3 arcmin", 3 * math.pi / (180 * 60), "angle"), ("1 rev", 2 * math.pi, "angle"), ("7 counts", 7.0, "counts"),
    ("5 cycles", 5.0, "cycles"), ("2 1", 2.0, "dimensionless"),
])
def test_common_spellings(text: str, si: float, dim: str) -> None:
    got, name = parse_quantity(text)
    assert name == dim and got == pytest.approx(si, rel=1e-15)


@pytest.mark.parametrize(("text", "why"), [
    ("2 furlongs", "unknown unit 'furlongs'"), ("2 N*furlongs", "unknown unit 'furlongs' in 'N*furlongs'"),
    ("2 N*(m", "unbalanced parenthesis"), ("2 N/", "ends early"), ("2 N*m)", "at ')'"), ("2 kdeg", "unknown unit"),
])
def test_unreadable_units_are_refused(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=re.escape(why)):
        parse_quantity(text)


def test_a_wrong_dimension_names_the_expected_one() -> None:
    with pytest.raises(ConfigError, match=r"c\.yaml: kd: unit of '5 N\*m/rad/s' is a integral_gain, expected a damping"):
        Section("c.yaml", "", {"kd": "5 N*m/rad/s"}).quantity("kd", "damping")
    assert Section("c.yaml", "", {"f": "50 Hz", "g": "50 1/s"}).quantity("f", "frequency") == 50.0
    assert Section("c.yaml", "", {"r": "8388608 counts/rev"}).integer("r") == 8388608
    with pytest.raises(ConfigError, match="whole number"):
        Section("c.yaml", "", {"r": "1000.5 counts/rev"}).integer("r")


def test_every_named_dimension_is_distinct_and_named_back() -> None:
    assert len(set(DIMENSIONS.values())) == len(DIMENSIONS)
    for name, exp in DIMENSIONS.items():
        assert dimension_name(exp) == name
    assert dimension_name((1, 1, 0, 0, 0, 0, 0)) == "kg*m"  # unnamed: the base units


@given(st.sampled_from(PREFIXABLE), st.sampled_from(sorted(PREFIX)), st.floats(-1e6, 1e6, allow_nan=False))
def test_a_prefixed_unit_round_trips(sym: str, prefix: str, x: float) -> None:
    """x p·U in SI, divided by the prefix, is x U in SI: same dimension."""
    si, dim = parse_quantity(f"{x!r} {prefix}{sym}")
    base, bdim = parse_quantity(f"{x!r} {sym}")
    assert dim == bdim and si / PREFIX[prefix] == pytest.approx(base, rel=1e-12, abs=1e-300)


@given(st.sampled_from(SYMBOLS), st.sampled_from(SYMBOLS), st.sampled_from(SYMBOLS), st.integers(-3, 3))
def test_products_and_quotients_add_and_subtract_exponents(a: str, b: str, c: str, n: int) -> None:
    """dim(A*B) = dim A + dim B, dim(A/B/C) = dim(A/(B*C)), dim(A^n) = n·dim A; factors multiply likewise."""
    (ea, fa), (eb, fb), (ec, _fc) = parse_unit(a), parse_unit(b), parse_unit(c)
    e, f = parse_unit(f"{a}*{b}")
    assert e == tuple(x + y for x, y in zip(ea, eb, strict=True)) and f == pytest.approx(fa * fb, rel=1e-12)
    assert parse_unit(f"{a} {b}") == parse_unit(f"{a}·{b}") == (e, f)
    e1, f1 = parse_unit(f"{a}/{b}/{c}")
    e2, f2 = parse_unit(f"{a}/({b}*{c})")
    assert e1 == e2 == tuple(x - y - z for x, y, z in zip(ea, eb, ec, strict=True))
    assert f1 == pytest.approx(f2, rel=1e-12)
    en, fn = parse_unit(f"({a})^{n}")
    assert en == tuple(n * x for x in ea) and fn == pytest.approx(fa ** n, rel=1e-12)
    assert len(e) == len(BASES)
