"""Min/max decimation of the replay's plots: the envelope of every pixel column is the full trace's."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hil.analysis.decimate import minmax


@given(y=arrays(np.float64, st.integers(1, 3000), elements=st.floats(-1e6, 1e6) | st.just(np.nan)),
       columns=st.integers(1, 400))
def test_each_runs_extremes_are_kept_in_time_order(y: np.ndarray, columns: int) -> None:
    x = np.arange(y.size, dtype=float) * 1e-3
    xd, yd = minmax(x, y, columns)
    assert xd.size <= max(y.size if y.size <= 2 * columns else 0, 2 * columns)
    assert np.all(np.diff(xd) > 0)  # a subsequence of the trace, in its order
    if y.size <= 2 * columns:
        assert xd is x and yd is y
        return
    width = -(-y.size // columns)
    for start in range(0, y.size, width):
        run = y[start:start + width]
        inside = (xd >= x[start]) & (xd <= x[min(start + width, y.size) - 1])
        if np.isnan(run).all():
            assert np.isnan(yd[inside]).all() and inside.sum() >= 1
        else:
            assert np.nanmin(yd[inside]) == np.nanmin(run) and np.nanmax(yd[inside]) == np.nanmax(run)
            assert set(yd[inside][np.isfinite(yd[inside])]) <= set(run[np.isfinite(run)])


def test_a_spike_survives_and_the_size_is_the_pixels() -> None:
    t = np.arange(600_000) / 1000.0
    y = np.sin(t)
    y[123_457] = 50.0  # one cycle's spike in a 10-minute log
    xd, yd = minmax(t, y, 2000)
    assert yd.size <= 4000 and yd.max() == 50.0 and xd[np.argmax(yd)] == t[123_457]
    assert yd.min() == y.min()
