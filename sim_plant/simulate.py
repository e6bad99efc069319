"""The emulator's plant over a recorded torque sequence: the simulation that ``hil identify``'s grey-box fit
compares with the recorded encoders.

It is :func:`sim_plant.rodas4.advance_period` — the same compiled RODAS4 sub-steps, tolerances and equations
(1)-(3) as :class:`sim_plant.plant.Plant` — run over many periods in one compiled call, segment by segment: each
segment starts from a given state and is driven by the torques held over its periods (CiA 402 cyclic
synchronous torque: the torque of [t_k, t_{k+1}) is the one commanded in cycle k−1).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from observer.params import PlantParams
from sim_plant import rodas4
from sim_plant.plant import Tolerance, kernel_constants

FloatArray = rodas4.FloatArray
IntArray = np.ndarray
EMULATOR_TOLERANCE = Tolerance()  # the emulator's own


@njit(cache=True)
def _segments(c: FloatArray, fk: FloatArray, pk: FloatArray, starts: IntArray, lengths: IntArray,
              x0s: FloatArray, tau_m: FloatArray, tau_l: FloatArray, dt: float, out: FloatArray) -> int:
    failed = 0
    for s in range(starts.shape[0]):
        i0 = starts[s]
        x0, x1, x2, x3 = x0s[s, 0], x0s[s, 1], x0s[s, 2], x0s[s, 3]
        h_next = 0.0
        ok = True
        for j in range(lengths[s]):
            i = i0 + j
            if ok:
                x0, x1, x2, x3, h_next, _a, _r, _d, _h, status = rodas4.advance_period(
                    c, fk, pk, x0, x1, x2, x3, h_next, dt, tau_m[i], tau_l[i])
                ok = status == rodas4.OK
            if ok:
                out[i + 1, 0] = x0
                out[i + 1, 1] = x2
            else:
                out[i + 1, 0] = np.nan
                out[i + 1, 1] = np.nan
        if not ok:
            failed += 1
    return failed


def simulate_segments(p: PlantParams, starts: IntArray, lengths: IntArray, x0s: FloatArray, tau_m: FloatArray,
                      tau_l: FloatArray, dt: float, tolerance: Tolerance = EMULATOR_TOLERANCE) -> tuple[FloatArray, int]:
    r"""Simulate each segment s from the state ``x0s[s]`` = (θl, ωl, θm, ωm) at sample ``starts[s]`` over
    ``lengths[s]`` periods of ``dt`` [s], the torques ``tau_m[i]``, ``tau_l[i]`` [N m] held over [t_i, t_{i+1}).

    Returns
    -------
    out : (N + 1, 2) array
        (θl, θm) [rad] at each sample the segments reach (index i + 1 after period i); NaN elsewhere, and from
        where a segment's integration failed.
    failed : int
        Segments whose integration failed (a runaway parameter set).
    """
    c, fk, pk = kernel_constants(p, tolerance)
    n = tau_m.shape[0]
    out = np.full((n + 1, 2), np.nan)
    failed = _segments(c, fk, pk, np.ascontiguousarray(starts, dtype=np.int64),
                       np.ascontiguousarray(lengths, dtype=np.int64), np.ascontiguousarray(x0s, dtype=np.float64),
                       np.ascontiguousarray(tau_m, dtype=np.float64), np.ascontiguousarray(tau_l, dtype=np.float64),
                       float(dt), out)
    return out, int(failed)
