"""The estimation path of one cycle — counts → rad → link acceleration → every observer — shared by the online
loop and by replay, so that replay with the recorded configuration is bit-identical to the run.

Torque timing (CiA 402 synchronous semantics): the command sent after SYNC j is applied from SYNC j+1 to j+2, so
the torque that acted over [t_{k−1}, t_k) — what the observers take at sample k — is the command of cycle k−2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from drivers.units import AxisScale
from hil.accel import SecondDifference
from hil.config import Config
from observer.discrete import Estimate, Observer, ObserverKind, make_observer


def build_observers(cfg: Config, names: Sequence[str] | None = None,
                    gains: dict[str, tuple[float, float, float, float]] | None = None) -> list[Observer]:
    """The configured observers (``observer.run``), each with the configured gain unless ``gains`` names one."""
    dt = 1.0 / cfg.loop.rate
    gains = gains or {}
    return [make_observer(ObserverKind[n.upper()], cfg.plant, gains.get(n, cfg.observer.gain), dt)
            for n in (names if names is not None else cfg.observer.run)]


class EstimationPipeline:
    """Per cycle: :meth:`estimate` with the unwrapped encoder counts, then :meth:`commanded` with the torque sent.

    The first sample resets every observer to [θl_0, 0, θm_0, 0] (the run starts from rest) and returns that
    state; every later sample steps them (see :mod:`observer.discrete.base` for the sampling semantics).
    """

    __slots__ = ("_accel", "_delay", "_obs", "_sl", "_sm", "_started")

    def __init__(self, observers: Sequence[Observer], scale_motor: AxisScale, scale_load: AxisScale,
                 dt: float) -> None:
        self._obs = tuple(observers)
        self._sm = scale_motor
        self._sl = scale_load
        self._accel = SecondDifference(dt)
        self._delay = [0.0, 0.0]  # motor torque commanded in cycles k−1 and k−2 [N m]
        self._started = False

    def estimate(self, counts_m: int, counts_l: int) -> tuple[float, float, float, float, list[Estimate]]:
        """(θm, θl, a_l, τ used, estimates) at this sample."""
        theta_m = self._sm.counts_to_rad(counts_m)
        theta_l = self._sl.counts_to_rad(counts_l)
        acc_l = self._accel(theta_l)
        tau = self._delay[1]
        if not self._started:
            self._started = True
            x0 = (theta_l, 0.0, theta_m, 0.0)
            for o in self._obs:
                o.reset(x0)
            est = Estimate(theta_l, 0.0, theta_m, 0.0)
            return theta_m, theta_l, acc_l, tau, [est] * len(self._obs)
        return theta_m, theta_l, acc_l, tau, [o.step(theta_m, acc_l, tau) for o in self._obs]

    def estimate_block(self, counts_m: npt.NDArray[np.int64], counts_l: npt.NDArray[np.int64],
                       tau_cmd: npt.NDArray[np.float64]
                       ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], list[npt.NDArray[np.float64]]]:
        """:meth:`estimate` then :meth:`commanded` for each of n cycles, at once (replay): (θm, θl, estimates),
        one (n, 4) array of (θl, ωl, θm, ωm) per observer; bit-identical to the cycle-by-cycle calls."""
        n = counts_m.shape[0]
        theta_m = self._sm.counts_to_rad_array(counts_m)
        theta_l = self._sl.counts_to_rad_array(counts_l)
        if n == 0:
            return theta_m, theta_l, [np.empty((0, 4)) for _ in self._obs]
        acc_l = self._accel.block(theta_l)
        seq = np.concatenate(([self._delay[1], self._delay[0]], tau_cmd))  # the torque used at i is seq[i]
        self._delay = [float(seq[-1]), float(seq[-2])]
        first = 0
        if not self._started:
            self._started = True
            first = 1
            for o in self._obs:
                o.reset((float(theta_l[0]), 0.0, float(theta_m[0]), 0.0))
        out = []
        for o in self._obs:
            est = o.run(theta_m[first:], acc_l[first:], seq[first:n])
            if first:
                est = np.concatenate(([[theta_l[0], 0.0, theta_m[0], 0.0]], est))
            out.append(est)
        return theta_m, theta_l, out

    def commanded(self, tau_motor: float) -> None:
        """Record the motor torque [N m] actually sent this cycle (after saturation and ‰ quantisation)."""
        self._delay[1] = self._delay[0]
        self._delay[0] = tau_motor
