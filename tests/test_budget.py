"""Bus budget: worst-case stuffed frame lengths and the load of the configured cycle (REFERENCE.md §3)."""

from __future__ import annotations

import warnings

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.budget import BusLoadWarning, bits_per_cycle, budget, check_budget, cycle_frame_sizes, frame_bits, pdo_bytes
from drivers.od import RPDO1_MAPPING, TPDO1_MAPPING
from observer.errors import ConfigError


def stuffed_worst_case(n: int) -> int:
    """Independent count: 1 SOF + 11 ID + RTR + IDE + r0 + 4 DLC + 8n data + 15 CRC = 19 + 8n + 15 bits are
    stuffed (34 + 8n); worst case a stuff bit after the first 5 and then every 4 more: ⌊(L − 1)/4⌋; then CRC
    delimiter, ACK slot, ACK delimiter, 7 EOF, 3 IFS = 13 unstuffed bits."""
    stuffed_region = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15
    return stuffed_region + (stuffed_region - 1) // 4 + 13


def test_frame_bits_reference_values() -> None:
    assert (frame_bits(0), frame_bits(4), frame_bits(8)) == (55, 95, 135)
    assert [frame_bits(n) for n in range(9)] == [stuffed_worst_case(n) for n in range(9)]
    with pytest.raises(ValueError, match="0-8 data bytes"):
        frame_bits(9)


@given(st.integers(0, 7))
def test_frame_bits_grows_by_8_to_10_bits_per_byte(n: int) -> None:
    assert 8 <= frame_bits(n + 1) - frame_bits(n) <= 10


def test_cycle_from_configured_mapping() -> None:
    assert (pdo_bytes(TPDO1_MAPPING), pdo_bytes(RPDO1_MAPPING)) == (8, 4)
    assert cycle_frame_sizes() == (0, 8, 8, 4, 4)
    assert bits_per_cycle() == 515 == 55 + 2 * 135 + 2 * 95


def test_load_and_max_rate() -> None:
    b = budget(1000.0, 1e6)
    assert b.load == pytest.approx(0.515) and b.max_rate == pytest.approx(1e6 / 515)
    assert budget(970.0, 500e3).load == pytest.approx(0.9991, abs=1e-4)


def test_check_budget_quiet_below_70_percent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_budget(1000.0, 1e6).load == pytest.approx(0.515)


def test_check_budget_warns_above_70_percent_with_numbers() -> None:
    with pytest.warns(BusLoadWarning, match=r"515 bits/cycle x 1500 Hz = 772500 bit/s = 77.2 % of 1e\+06 bit/s"):
        check_budget(1500.0, 1e6)


def test_check_budget_refuses_above_100_percent_with_numbers() -> None:
    with pytest.raises(ConfigError, match=r"bus budget exceeded: 515 bits/cycle x 2000 Hz = 1030000 bit/s = "
                                          r"103.0 % of 1e\+06 bit/s \(100 % at 1942 Hz\)"):
        check_budget(2000.0, 1e6)
    with pytest.raises(ConfigError, match="must be positive"):
        check_budget(0.0, 1e6)
