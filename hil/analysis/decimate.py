r"""Min/max decimation of a trace to the pixel columns it is drawn on.

A 10-minute log at 1 kHz is 600,000 points a trace; a plot 10 inches wide at 110 dpi has 1,100 pixel columns.
Drawing every point costs seconds per figure and shows nothing more than the extremes of each column. The trace is
cut into ``columns`` runs of equal length; of each run the smallest and the largest sample are kept, in their
order in time:

.. math:: \{\,\arg\min_{i \in c} y_i,\ \arg\max_{i \in c} y_i\,\} \quad\text{for every run } c

so the drawn envelope — every peak and every trough, hence every spike — is the full trace's at that width. A run
of NaN only (a gap) stays one NaN, which breaks the line as the full trace does.
"""

from __future__ import annotations

import numpy as np

COLUMNS = 2000  # above the pixel width of every figure here (≤ 14 in × 110 dpi)


def minmax(x: np.ndarray, y: np.ndarray, columns: int = COLUMNS) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) reduced to at most ``2 · columns`` points that keep each run's minimum and maximum (see module)."""
    n = y.shape[0]
    if n <= 2 * columns:
        return x, y
    width = -(-n // columns)
    rows = -(-n // width)
    pad = rows * width - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(rows, width)
    empty = np.isnan(yy).all(axis=1)
    lo = np.nanargmin(np.where(empty[:, None], 0.0, yy), axis=1)
    hi = np.nanargmax(np.where(empty[:, None], 0.0, yy), axis=1)
    base = np.arange(rows) * width
    first, second = base + np.minimum(lo, hi), base + np.maximum(lo, hi)
    idx = np.stack([first, second], axis=1).ravel()
    keep = np.ones(idx.shape[0], dtype=bool)
    keep[1::2] = second != first  # a flat run: one point
    idx = np.minimum(idx[keep], n - 1)
    out_y = y[idx].astype(float, copy=True)
    out_y[np.repeat(empty, 2)[keep]] = np.nan
    return x[idx], out_y
