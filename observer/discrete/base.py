"""The fixed-rate observer interface and its sampling semantics.

Sampling semantics (followed by the HIL loop and by replay alike)
------------------------------------------------------------------
Samples are taken at t_k = t_0 + kΔt. :meth:`Observer.reset` is called once with the state at t_0; then, for
k = 1, 2, ..., :meth:`Observer.step` is called once with

* ``theta_m`` = θm(t_k), the motor encoder at t_k [rad];
* ``acc_l``   = a_k = (θl_k − 2θl_{k−1} + θl_{k−2})/Δt², the second difference of the load encoder [rad/s²]
  (for k = 1 the loop uses θl_{−1} := θl_0 − Δt·ωl_0, i.e. θl_{−1} = θl_0 from rest);
* ``tau``     = the motor torque that was applied over [t_{k−1}, t_k) [N m] (the one commanded one period
  earlier, not the one about to be sent).

It returns the estimate at t_k. The step is deterministic IEEE float64 arithmetic (compiled without fastmath, see
:mod:`observer.discrete.kernel`): the same sequence of inputs gives bit-identical estimates online, one
:meth:`Observer.step` per cycle, and in replay, one :meth:`Observer.run` per block of cycles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Estimate:
    """State estimate at a sample instant t_k (SI units)."""

    theta_l: float
    omega_l: float
    theta_m: float
    omega_m: float


class Observer(Protocol):
    """A fixed-rate state estimator; see the module docstring for the sampling semantics."""

    name: str

    def reset(self, x0: Sequence[float]) -> None:
        """Start from the state x0 = [θl, ωl, θm, ωm] at t_0."""
        ...

    def step(self, theta_m: float, acc_l: float, tau: float) -> Estimate:
        """Advance from t_{k−1} to t_k and return the estimate at t_k."""
        ...

    def snapshot(self) -> Any:
        """The internal state, opaque, for :meth:`restore`."""
        ...

    def restore(self, snap: Any) -> None:
        """Return to a :meth:`snapshot`: the next step computes exactly what it would have then."""
        ...

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray) -> FloatArray:
        """:meth:`step` over n samples at once (replay): an (n, 4) array of (θl, ωl, θm, ωm), bit-identical to
        n calls of :meth:`step`."""
        ...
