"""The estimation path of one cycle — counts → rad → link acceleration → every observer — shared by the online
loop and by replay, so that replay with the recorded configuration is bit-identical to the run.

Torque timing (CiA 402 synchronous semantics): the command sent after SYNC j is applied from SYNC j+1 to j+2, so
the torque that acted over [t_{k−1}, t_k) — what the observers take at sample k — is the command of cycle k−2.

Acceleration (``observer.acceleration``): the plain second difference a_k, whose inverse the observers' link side
is; or :class:`hil.run.acceleration.LowPassFir`, whose output ã_k estimates a_{k−d}. The delay is accounted for, not
ignored: the observers run d samples behind, stepping sample j = k − d with θm_j, ã_k and the torque of sample j
(inputs of one instant), and the estimate at t_k is that state carried forward over samples j+1..k with the
measured θm_i, their torques and ã_k held (a prediction; the observers' own state stays at sample j).
"""

from __future__ import annotations

import collections
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from drivers.units import AxisScale
from hil.config import AccelFilter, Config
from hil.run.acceleration import LowPassFir, SecondDifference
from observer.discrete import Estimate, Observer, ObserverKind, make_observer


def build_observers(cfg: Config, names: Sequence[str] | None = None,
                    gains: dict[str, tuple[float, float, float, float]] | None = None) -> list[Observer]:
    """The configured observers (``observer.run``), each with the configured gain unless ``gains`` names one."""
    dt = 1.0 / cfg.loop.rate
    gains = gains or {}
    return [make_observer(ObserverKind[n.upper()], cfg.plant, gains.get(n, cfg.observer.gain), dt)
            for n in (names if names is not None else cfg.observer.run)]


def make_lowpass(cfg: Config) -> LowPassFir | None:
    """The configured acceleration low-pass, None for the plain second difference."""
    if cfg.observer.acceleration is AccelFilter.LOWPASS:
        return LowPassFir(1.0 / cfg.loop.rate, cfg.observer.lowpass_cutoff)
    return None


class EstimationPipeline:
    """Per cycle: :meth:`estimate` with the unwrapped encoder counts, then :meth:`commanded` with the torque sent.

    The first sample resets every observer to [θl_0, 0, θm_0, 0] (the run starts from rest) and returns that
    state; every later sample steps them (see :mod:`observer.discrete.base` for the sampling semantics, and the
    module docstring for the low-pass ``lowpass``).
    """

    __slots__ = ("_accel", "_delay", "_lag", "_lp", "_obs", "_sl", "_sm", "_started")

    def __init__(self, observers: Sequence[Observer], scale_motor: AxisScale, scale_load: AxisScale,
                 dt: float, lowpass: LowPassFir | None = None) -> None:
        self._obs = tuple(observers)
        self._sm = scale_motor
        self._sl = scale_load
        self._accel = SecondDifference(dt)
        self._lp = lowpass
        self._lag: collections.deque[tuple[float, float]] = collections.deque()  # (θm_i, τ_i), i = j+1..k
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
        if self._lp is None:
            return theta_m, theta_l, acc_l, tau, [o.step(theta_m, acc_l, tau) for o in self._obs]
        return theta_m, theta_l, *self._delayed(theta_m, self._lp(acc_l), tau)

    def _delayed(self, theta_m: float, acc_f: float, tau: float) -> tuple[float, float, list[Estimate]]:
        """(ã_k, τ used, estimates at t_k) with the low-pass: step sample k − d, predict to k (module docstring)."""
        lag = self._lag
        lag.append((theta_m, tau))
        if len(lag) > self._lp.delay:  # type: ignore[union-attr]
            tm_j, tau_j = lag.popleft()
            for o in self._obs:
                o.step(tm_j, acc_f, tau_j)
        out = []
        for o in self._obs:
            snap = o.snapshot()
            for tm_i, tau_i in lag:
                est = o.step(tm_i, acc_f, tau_i)
            o.restore(snap)
            out.append(est)
        return acc_f, tau, out

    def estimate_block(self, counts_m: npt.NDArray[np.int64], counts_l: npt.NDArray[np.int64],
                       tau_cmd: npt.NDArray[np.float64]
                       ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], list[npt.NDArray[np.float64]]]:
        """:meth:`estimate` then :meth:`commanded` for each of n cycles, at once (replay): (θm, θl, estimates),
        one (n, 4) array of (θl, ωl, θm, ωm) per observer; bit-identical to the cycle-by-cycle calls."""
        n = counts_m.shape[0]
        if self._lp is not None:  # the low-pass path steps and predicts per cycle: run it as such
            return self._block_by_cycles(counts_m, counts_l, tau_cmd)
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

    def _block_by_cycles(self, counts_m: npt.NDArray[np.int64], counts_l: npt.NDArray[np.int64],
                         tau_cmd: npt.NDArray[np.float64]
                         ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], list[npt.NDArray[np.float64]]]:
        n = counts_m.shape[0]
        theta_m, theta_l = np.empty(n), np.empty(n)
        out = [np.empty((n, 4)) for _ in self._obs]
        for i, (cm, cl, tau) in enumerate(zip(counts_m.tolist(), counts_l.tolist(), tau_cmd.tolist(), strict=True)):
            theta_m[i], theta_l[i], _a, _t, est = self.estimate(cm, cl)
            self.commanded(tau)
            for o, e in zip(out, est, strict=True):
                o[i] = (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
        return theta_m, theta_l, out

    def commanded(self, tau_motor: float) -> None:
        """Record the motor torque [N m] actually sent this cycle (after saturation and ‰ quantisation)."""
        self._delay[1] = self._delay[0]
        self._delay[0] = tau_motor
