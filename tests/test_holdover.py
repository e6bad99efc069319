"""``safety.tpdo_holdover`` is a time that resolves to a count of missing cycles: on jittered sample instants the
stop comes at the same missing cycle every time (5 ms at 1 kHz: the 6th), and a loop that is itself late still
counts its lateness. (In-process runs with dropped TPDOs: tests/faults/test_tpdo.py and tests/test_safety.py.)"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.log.runlog import NullLog
from hil.run.loop import SafeStop, StopReason, _HoldOver, tolerated_age_ns

MS = 1_000_000


def missing_until_stop(limit_ns: int, period_ns: int, intervals: list[int]) -> int | None:
    """Feed a fresh sample, then one missing cycle per interval h [ns]; the missing cycle that stops, or None."""
    hold = _HoldOver[int]("motor", limit_ns, period_ns)
    hold.fresh(0, period_ns)
    for n, h in enumerate(intervals, start=1):
        try:
            assert hold.held(n, h, n * period_ns, NullLog()) == 0
        except SafeStop as stop:
            assert stop.reason is StopReason.TPDO_LOST
            return n
    return None


@pytest.mark.parametrize(("limit_ms", "rate", "cycles"), [
    (5.0, 1000.0, 5), (5.0, 500.0, 2), (5.0, 2000.0, 10), (0.0, 1000.0, 0), (0.9, 1000.0, 0), (35.0, 100.0, 3),
])
def test_the_holdover_is_a_count_of_whole_periods(limit_ms: float, rate: float, cycles: int) -> None:
    period = round(1e9 / rate)
    limit = round(limit_ms * MS)
    assert tolerated_age_ns(limit, period) == cycles * period + period // 2
    assert missing_until_stop(limit, period, [period] * 20) == cycles + 1


def test_five_jittered_periods_hold_over_the_sixth_stops() -> None:
    # 5 periods of 1.004 ms (5.02 ms) once stopped a 5 ms hold-over, 5 of 0.996 ms did not: the SYNC's jitter decided
    assert missing_until_stop(5 * MS, MS, [1_004_000] * 5) is None
    assert missing_until_stop(5 * MS, MS, [996_000] * 5) is None
    assert missing_until_stop(5 * MS, MS, [1_004_000] * 6) == 6


def test_a_late_loop_counts_its_lateness() -> None:
    # the cycle after a 3 ms stall of the loop itself: its interval is 4 ms; 2 more missing make 6 ms
    assert missing_until_stop(5 * MS, MS, [4 * MS, MS, MS]) == 3
    assert missing_until_stop(5 * MS, MS, [6 * MS]) == 1


def test_the_stop_names_the_axis_the_age_and_the_holdover() -> None:
    hold = _HoldOver[int]("load", 5 * MS, MS)
    hold.fresh(0, MS)
    for n in range(1, 6):
        hold.held(n, 1_004_000, n * MS, NullLog())
    with pytest.raises(SafeStop, match=r"load TPDO missing for 6\.02 ms \(hold-over 5 ms\)"):
        hold.held(6, 1_000_000, 6 * MS, NullLog())


@given(rate=st.sampled_from([250.0, 500.0, 1000.0, 2000.0, 4000.0]),
       limit_periods=st.floats(0.0, 12.0),
       jitter=st.lists(st.floats(-0.24, 0.24), min_size=40, max_size=40))
def test_jitter_under_a_quarter_period_never_moves_the_stop(rate: float, limit_periods: float,
                                                             jitter: list[float]) -> None:
    """Instants t_i = (i + δ_i)·T with |δ_i| < T/4: the age's error is under T/2, so the stop is at the
    ⌊L/T⌋+1-th missing cycle, as on the nominal grid."""
    period = round(1e9 / rate)
    limit = round(limit_periods * period)
    instants = [round((i + d) * period) for i, d in enumerate(jitter)]
    intervals = [b - a for a, b in itertools.pairwise(instants)]
    assert missing_until_stop(limit, period, intervals) == limit // period + 1
