"""Unit conversions of the master: counts ↔ rad with int32 wrap-around, torque N·m ↔ ‰ with saturation."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.units import (
    INT32_MAX,
    INT32_MIN,
    AxisScale,
    CountUnwrapper,
    seconds_to_ns,
    torque_limit_permille,
    wrap_int32,
)

RES = 1 << 23


def test_wrap_int32_edges() -> None:
    assert wrap_int32(INT32_MAX + 1) == INT32_MIN
    assert wrap_int32(INT32_MIN - 1) == INT32_MAX
    assert wrap_int32(5) == 5 and wrap_int32(-5) == -5
    assert wrap_int32(1 << 32) == 0


@given(st.integers(INT32_MIN, INT32_MAX), st.lists(st.integers(-(1 << 30), 1 << 30), min_size=1, max_size=50))
def test_unwrap_of_wrapped_counter_is_the_true_count(start: int, steps: list[int]) -> None:
    """A drive counter that wraps at int32 unwraps into the unbounded count, whatever it crosses."""
    unwrap = CountUnwrapper()
    true = start
    assert unwrap(start) == start
    for d in steps:
        true += d
        assert unwrap(wrap_int32(true)) == true


def test_run_across_the_wrap_point_is_seamless_in_rad() -> None:
    scale = AxisScale(RES, 2.0, 10.0, sign=-1, offset=0.25)
    unwrap = CountUnwrapper()
    raw = [wrap_int32(INT32_MAX - 2 + i) for i in range(6)]
    theta = [scale.counts_to_rad(unwrap(c)) for c in raw]
    assert raw[3] == INT32_MIN
    step = -2 * math.pi / RES
    assert [b - a for a, b in itertools.pairwise(theta)] == pytest.approx([step] * 5, rel=1e-6)


@given(st.integers(-(1 << 40), 1 << 40), st.sampled_from([1, -1]), st.floats(-3.0, 3.0))
def test_counts_rad_round_trip(counts: int, sign: int, offset: float) -> None:
    scale = AxisScale(RES, 2.0, 10.0, sign=sign, offset=offset)
    assert scale.rad_to_counts(scale.counts_to_rad(counts)) == counts


def test_counts_to_rad_values() -> None:
    s = AxisScale(RES, 2.0, 10.0, sign=1, offset=0.0)
    assert s.counts_to_rad(RES) == pytest.approx(2 * math.pi)
    assert s.counts_to_rad(-RES // 4) == pytest.approx(-math.pi / 2)


def test_torque_saturates_at_the_configured_limit() -> None:
    s = AxisScale(RES, 2.0, 4.0, sign=1)
    assert s.torque_to_permille(1.0) == 500
    assert s.torque_to_permille(4.0) == 2000
    assert s.torque_to_permille(100.0) == 2000 and s.torque_to_permille(-100.0) == -2000
    assert AxisScale(RES, 2.0, 4.0, sign=-1).torque_to_permille(1.0) == -500
    # the i16 range caps a limit above 32.767 × rated
    assert AxisScale(RES, 0.1, 10.0).torque_to_permille(10.0) == 32767


@given(st.floats(-1e6, 1e6), st.floats(0.01, 100.0), st.floats(0.01, 100.0), st.sampled_from([1, -1]))
def test_torque_permille_law(tau: float, rated: float, limit_factor: float, sign: int) -> None:
    limit = min(rated * limit_factor, 32.767 * rated)
    s = AxisScale(RES, rated, limit, sign=sign)
    p = s.torque_to_permille(tau)
    assert -32767 <= p <= 32767
    assert abs(p) <= round(1000 * limit / rated) + 1
    expected = max(-limit, min(limit, tau))
    assert abs(s.permille_to_torque(p) - expected) <= 0.5e-3 * rated + 1e-12
    if tau != 0 and abs(p) > 0:
        assert (p > 0) == ((tau > 0) == (sign > 0))


def test_torque_limit_permille_for_0x6072() -> None:
    assert torque_limit_permille(10.0, 2.0) == 5000
    assert torque_limit_permille(4.0, 3.0) == 1333  # rounded down: never above the limit
    assert torque_limit_permille(1e3, 1.0) == 32767


def test_seconds_to_ns() -> None:
    assert seconds_to_ns(500e-6) == 500_000 and seconds_to_ns(0.35) == 350_000_000


def test_the_scale_of_a_configured_drive() -> None:
    """AxisScale.of_drive takes direction and offset from the drive, rated torque and limit unless given."""
    from drivers.settings import DriveConfig
    from drivers.units import PERMILLE_MAX, PERMILLE_SPAN

    d = DriveConfig(node_id=1, rated_torque=2.0, torque_limit=3.0, direction=-1, offset=0.25)
    assert AxisScale.of_drive(RES, d) == AxisScale(RES, 2.0, 3.0, -1, 0.25)
    assert AxisScale.of_drive(RES, d, rated_torque=1.5) == AxisScale(RES, 1.5, 3.0, -1, 0.25)
    full = AxisScale.of_drive(RES, d, torque_limit=PERMILLE_SPAN * 2.0)
    assert full.torque_to_permille(1e9) == -PERMILLE_MAX and PERMILLE_SPAN == 32.767


@pytest.mark.parametrize(("period", "pair"), [
    (1e-3, (1, -3)), (250e-6, (25, -5)), (500e-6, (5, -4)), (2e-3, (2, -3)), (10e-3, (1, -2)), (1e-6, (1, -6)),
    (1 / 3000, (33, -5)),  # no exact pair: the finest that fits in a u8
])
def test_interpolation_period(period: float, pair: tuple[int, int]) -> None:
    from drivers.units import interpolation_period, seconds_to_us

    assert interpolation_period(period) == pair
    assert seconds_to_us(1e-3) == 1000


def test_every_dimension_has_an_si_spelling_of_factor_one() -> None:
    """format_si writes a value computed in SI back into a config string (hil study's drawn values)."""
    from drivers.units import DIMENSIONS, SI_UNITS, format_si, parse_quantity, parse_unit

    for name, unit in SI_UNITS.items():
        assert parse_unit(unit) == (DIMENSIONS[name], 1.0), name
    for name in DIMENSIONS:  # a dimension without a readable spelling is written in base units
        for v in (0.1 + 0.2, 1.5e6, -3.0e-9):
            assert parse_quantity(format_si(v, name)) == (v, name)
    del SI_UNITS["torque"]  # the fallback: base units
    try:
        assert format_si(1.5, "torque") == "1.5 kg*m^2*s^-2" and parse_quantity("1.5 kg*m^2*s^-2") == (1.5, "torque")
    finally:
        SI_UNITS["torque"] = "N*m"
