"""The replay's block path is the loop's cycle path: the same estimates, bit for bit, however the cycles are cut."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.analysis.replay import scales
from hil.config import load_config
from hil.run.acceleration import SecondDifference
from hil.run.pipeline import EstimationPipeline, build_observers

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config(ROOT / "configs/paper.yaml")
N = 1500


def _inputs(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A PID-like run: a 0.5 Hz sine of 1 rad in counts, the load lagging with a few counts of noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 1e-3
    cm = np.round(np.sin(np.pi * t) * 2**23 / (2 * np.pi)).astype(np.int64) + rng.integers(-3, 4, N)
    cl = cm + rng.integers(-40, 41, N)
    tau = np.round(rng.normal(scale=2.0, size=N) * 1000) / 1000
    return cm, cl, tau


def _cycle_by_cycle(cm: np.ndarray, cl: np.ndarray, tau: np.ndarray) -> np.ndarray:
    sm, sl = scales(CFG)
    p = EstimationPipeline(build_observers(CFG), sm, sl, 1e-3)
    rows = []
    for i in range(cm.shape[0]):
        est = p.estimate(int(cm[i]), int(cl[i]))[4]
        rows.append([(e.theta_l, e.omega_l, e.theta_m, e.omega_m) for e in est])
        p.commanded(float(tau[i]))
    return np.array(rows)


REF_INPUTS = _inputs(11)
REF = _cycle_by_cycle(*REF_INPUTS)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(min_value=1, max_value=N - 1), max_size=6, unique=True))
def test_blocks_are_bit_identical_to_cycles(cuts: list[int]) -> None:
    cm, cl, tau = REF_INPUTS
    sm, sl = scales(CFG)
    p = EstimationPipeline(build_observers(CFG), sm, sl, 1e-3)
    edges = [0, *sorted(cuts), N]
    parts = []
    for lo, hi in itertools.pairwise(edges):
        _tm, _tl, est = p.estimate_block(cm[lo:hi], cl[lo:hi], tau[lo:hi])
        parts.append(np.stack(est, axis=1))
    got = np.concatenate(parts)
    assert got.shape == REF.shape == (N, len(CFG.observer.run), 4)
    assert np.array_equal(got.view(np.int64), REF.view(np.int64))


def test_the_observers_move() -> None:
    """The control for the identity: the estimates are not trivial (they follow the ≈1 rad sine)."""
    assert np.ptp(REF[:, 0, 0]) > 0.9 and np.all(np.isfinite(REF))
    assert not np.array_equal(REF[:, 0], REF[:, 1])  # proposed ≠ conventional


@pytest.mark.parametrize("n", [1, 2, 3, 50])
def test_second_difference_block_equals_calls(n: int) -> None:
    theta = np.random.default_rng(n).normal(size=n)
    a, b = SecondDifference(1e-3), SecondDifference(1e-3)
    want = np.array([a(float(x)) for x in np.concatenate((theta, theta))])
    got = np.concatenate((b.block(theta), b.block(theta)))
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_counts_to_rad_array_equals_the_scalar_conversion() -> None:
    sm, _sl = scales(CFG)
    counts = np.random.default_rng(2).integers(-2**45, 2**45, 10_000)
    want = np.array([sm.counts_to_rad(int(c)) for c in counts])
    assert np.array_equal(sm.counts_to_rad_array(counts).view(np.int64), want.view(np.int64))
