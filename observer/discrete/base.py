"""The observer interface and its sampling semantics.

Sampling semantics (followed by the HIL loop and by replay alike)
------------------------------------------------------------------
Samples are taken at instants t_0 < t_1 < … (the drives sample at the SYNC; in lockstep t_k = t_0 + kΔt exactly),
h_k = t_k − t_{k−1}. :meth:`Observer.reset` is called once with the state at t_0; then, for k = 1, 2, ...,
:meth:`Observer.step_at` is called once with

* ``theta_m`` = θm(t_k), the motor encoder at t_k [rad];
* ``acc_l``   = a_k, the second difference of the load encoder on the instants [rad/s²] (see
  :mod:`observer.discrete.implicit`; for k = 1 the loop uses θl_{−1} := θl_0 and h_0 := h_1, i.e. from rest);
* ``tau``     = the motor torque that was applied over [t_{k−1}, t_k) [N m] (the one commanded one period
  earlier, not the one about to be sent);
* ``h`` = h_k and ``h_mid`` = (h_k + h_{k−1})/2 [s].

A sample without θm_k (a gap) is :meth:`Observer.predict` instead: the same step without the correction.
:meth:`Observer.step` is :meth:`Observer.step_at` with h = h_mid = Δt (bit for bit).

It returns the estimate at t_k. The step is deterministic IEEE float64 arithmetic (compiled without fastmath, see
:mod:`observer.discrete.kernel`): the same sequence of inputs gives bit-identical estimates online, one
:meth:`Observer.step_at` per cycle, and in replay, one :meth:`Observer.run` per block of cycles.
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
        """Advance from t_{k−1} to t_k = t_{k−1} + Δt and return the estimate at t_k."""
        ...

    def step_at(self, theta_m: float, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h [s] to t_k with the motor sample θm_k and return the estimate at t_k."""
        ...

    def predict(self, acc_l: float, tau: float, h: float, h_mid: float) -> Estimate:
        """Advance by h [s] without a motor sample (a gap): the prediction, no correction."""
        ...

    def snapshot(self) -> Any:
        """The internal state, opaque, for :meth:`restore`."""
        ...

    def restore(self, snap: Any) -> None:
        """Return to a :meth:`snapshot`: the next step computes exactly what it would have then."""
        ...

    def run(self, theta_m: FloatArray, acc_l: FloatArray, tau: FloatArray, h: FloatArray | None = None,
            h_mid: FloatArray | None = None) -> FloatArray:
        """:meth:`step_at` over n samples at once (replay; ``h``/``h_mid`` None: Δt): an (n, 4) array of
        (θl, ωl, θm, ωm), bit-identical to n calls of :meth:`step_at`."""
        ...


class FourState:
    """An observer whose internal state is four floats (what they are is the subclass's: (θl, ωl, θm, ωm), or with
    the backward-difference link velocity v for ωl): :attr:`state`, :meth:`set_state`, :meth:`reset`,
    :meth:`snapshot` and :meth:`restore` of :class:`Observer`, once."""

    __slots__ = ("_x",)

    def __init__(self) -> None:
        self._x = (0.0, 0.0, 0.0, 0.0)

    @property
    def state(self) -> tuple[float, float, float, float]:
        """The internal state after the last step."""
        return self._x

    def set_state(self, x: Sequence[float]) -> None:
        """Overwrite the internal state (used to linearise the step map)."""
        self._x = (float(x[0]), float(x[1]), float(x[2]), float(x[3]))

    def reset(self, x0: Sequence[float]) -> None:
        """Start from x0 = [θl, ωl, θm, ωm] at t_0 (for v: v_0 = ωl_0, exact from rest)."""
        self.set_state(x0)

    def snapshot(self) -> tuple[float, float, float, float]:
        """The state, for :meth:`restore` (a prediction steps ahead and comes back)."""
        return self._x

    def restore(self, snap: tuple[float, float, float, float]) -> None:
        self._x = snap
