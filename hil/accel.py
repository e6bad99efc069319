"""Link acceleration from the load encoder, as on the rig (the paper differentiates the load encoder twice)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


class SecondDifference:
    r"""a_k = (θ_k − 2 θ_{k−1} + θ_{k−2}) / Δt².

    The observer's link-side update is the exact inverse of this difference, so nothing is lost or delayed.
    The run starts from rest: before the first sample θ_{−1} = θ_{−2} = θ_0, so a_0 = 0.
    """

    __slots__ = ("_inv_dt2", "_p1", "_p2", "_started")

    def __init__(self, dt: float) -> None:
        self._inv_dt2 = 1.0 / (dt * dt)
        self._p1 = 0.0
        self._p2 = 0.0
        self._started = False

    def reset(self) -> None:
        self._started = False

    def __call__(self, theta: float) -> float:
        if not self._started:
            self._started = True
            self._p1 = self._p2 = theta
        a = (theta - 2.0 * self._p1 + self._p2) * self._inv_dt2
        self._p2, self._p1 = self._p1, theta
        return a

    def block(self, theta: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """:meth:`__call__` over an array of samples: the same operations in the same order (bit-identical)."""
        n = theta.shape[0]
        if n == 0:
            return np.empty(0)
        if not self._started:
            self._started = True
            self._p1 = self._p2 = float(theta[0])
        ext = np.concatenate(([self._p2, self._p1], theta))
        a = (theta - 2.0 * ext[1:n + 1] + ext[:n]) * self._inv_dt2
        self._p2, self._p1 = float(ext[-2]), float(ext[-1])
        return a
