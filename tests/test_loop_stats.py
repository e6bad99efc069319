"""The loop's statistics in fixed memory: log-linear latency histograms (against numpy on the raw values) and the
whole per-cycle stats path of :class:`hil.run.loop.HilLoop` across 100,000 cycles under tracemalloc."""

from __future__ import annotations

import gc
import itertools
import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.run.loop import LoopStats
from hil.run.metrics import ErrorStats, LatencyHistogram
from observer.discrete import Estimate

NAMES = ("proposed", "conventional", "rigid", "luenberger")
H = LatencyHistogram


def test_every_bin_holds_exactly_the_values_between_its_edges() -> None:
    edges = [H.bin_edges_us(i) for i in range(H.OVERFLOW + 1)]
    assert edges[0] == (0.0, 1.0) and edges[H.LINEAR - 1] == (2047.0, 2048.0)
    assert edges[H.OVERFLOW] == (131072.0, math.inf)
    for (lo, hi), (lo2, _hi2) in itertools.pairwise(edges):
        assert hi == lo2 and hi > lo  # contiguous, no gap, no overlap
        assert (hi - lo) / lo <= 1 / 1024 if lo >= H.LINEAR else hi - lo == 1.0
    for i in (0, 1, 2047, 2048, 3071, 3072, 5000, H.OVERFLOW - 1, H.OVERFLOW):
        lo, hi = edges[i]
        for ns in (round(lo * 1000), round(min(hi, 1e9) * 1000) - 1):
            h = H()
            h.record(ns)
            assert h.counts[i] == 1 and sum(h.counts) == 1, (i, ns)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=300_000_000), min_size=1, max_size=3000),
       st.sampled_from([50.0, 99.0, 99.9]))
def test_percentiles_lie_in_the_bin_of_the_exact_nearest_rank(values: list[int], q: float) -> None:
    h = H()
    for v in values:
        h.record(v)
    x = np.sort(np.array(values))
    exact = int(x[math.ceil(q / 100 * len(x)) - 1])  # the nearest rank [ns]
    lo, hi = H.bin_edges_us(_bin(exact))
    got = h.percentile_us(q)
    assert lo <= got <= hi, (got, exact, lo, hi)
    assert x[0] * 1e-3 <= got <= x[-1] * 1e-3
    if hi <= H.LINEAR:
        assert abs(got - exact * 1e-3) <= 1.0  # 1-µs bins up to 2.048 ms
    assert h.n == len(values) and h.max_ns == x[-1] and h.min_ns == x[0] and h.total_ns == int(x.sum())
    assert h.percentiles_us()["max"] == x[-1] * 1e-3


def _bin(ns: int) -> int:
    h = H()
    h.record(ns)
    return int(np.flatnonzero(np.frombuffer(h.counts, dtype=np.uint64))[0])


def test_merge_equals_recording_both() -> None:
    rng = np.random.default_rng(3)
    a, b, both = H(), H(), H()
    for v in (rng.lognormal(4.0, 1.0, 5000) * 1000).astype(int).tolist():
        a.record(v)
        both.record(v)
    for v in (rng.lognormal(6.0, 1.5, 5000) * 1000).astype(int).tolist():
        b.record(v)
        both.record(v)
    a.merge(b)
    assert bytes(a.counts) == bytes(both.counts)
    assert (a.n, a.min_ns, a.max_ns, a.total_ns) == (both.n, both.min_ns, both.max_ns, both.total_ns)
    assert a.percentiles_us() == both.percentiles_us()


def test_empty_histogram_says_nan() -> None:
    assert all(math.isnan(v) for v in H().percentiles_us().values())


def _cycles(stats: LoopStats, n: int, start: int, est: list[Estimate]) -> None:
    """The loop's per-cycle bookkeeping, ``n`` times, with lateness/compute spread over every range of bins."""
    record = stats.record
    for k in range(start, start + n):
        late = (k * 7919) % 3_000_000 if k % 1000 else 200_000_000  # now and then a long stall (overflow bin)
        compute = 20_000 + (k * 104_729) % 400_000
        record(late, compute, est if k % 3 else None, 1e-3 * (k % 997))


def test_the_stats_path_does_not_allocate_per_cycle() -> None:
    """100,000 cycles of LoopStats.record — everything the loop keeps per cycle — leave the traced memory as it was
    (the lists this replaced grew by ≈ 72 bytes a cycle: checked below to be visible to the same measurement)."""
    stats = LoopStats(vs_encoder={n: ErrorStats() for n in NAMES})
    est = [Estimate(1e-3 * i, 0.0, 2e-3 * i, 0.0) for i in range(len(NAMES))]
    _cycles(stats, 2000, 0, est)  # warm-up: every code path taken, every lazily made object made
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        _cycles(stats, 100_000, 2000, est)
        gc.collect()
        grown = tracemalloc.get_traced_memory()[0] - before
        kept: list[int] = []  # the old way, for scale
        before_list = tracemalloc.get_traced_memory()[0]
        for k in range(100_000):
            kept.append(k * 1000 + 7)
        list_grown = tracemalloc.get_traced_memory()[0] - before_list
    finally:
        tracemalloc.stop()
    assert grown < 4096, f"the stats path kept {grown} bytes over 100,000 cycles"
    assert list_grown > 100_000 * 8  # the measurement sees a list that grows
    assert stats.cycles == 102_000 and stats.lateness.n == stats.compute.n == 102_000
    assert stats.vs_encoder["rigid"].n == sum(1 for k in range(102_000) if k % 3)
    assert stats.lateness.max_ns == 200_000_000 and stats.lateness.counts[H.OVERFLOW] == 102


def test_stats_errors_equal_a_direct_computation() -> None:
    stats = LoopStats(vs_encoder={n: ErrorStats() for n in NAMES})
    rng = np.random.default_rng(5)
    rows = rng.normal(0.0, 1e-6, (500, len(NAMES) + 1))
    for r in rows:
        stats.record(1000, 2000, [Estimate(float(v), 0.0, 0.0, 0.0) for v in r[1:]], float(r[0]))
    for i, n in enumerate(NAMES):
        e = rows[:, i + 1] - rows[:, 0]
        assert stats.vs_encoder[n].rmse == pytest.approx(math.sqrt(np.mean(e * e)), rel=1e-12)
        assert stats.vs_encoder[n].max_abs == np.abs(e).max()
