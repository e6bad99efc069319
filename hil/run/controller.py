"""The paper's "pre-installed PID" on motor position, and the load-torque profile.

Pure Python floats: one :meth:`Pid.update` is a handful of float operations in the 1 kHz loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hil.config import ControllerConfig
from hil.run.trajectory import Trajectory, make_trajectory
from observer.errors import ConfigError


class Pid:
    """Discrete PID with derivative on the error difference, clamping anti-windup and a saturated output.

    With e_k = r_k − y_k and period Δt, one update computes

        ė_k = (e_k − e_{k−1}) / Δt      (0 on the first update after construction or :meth:`reset`)
        I*  = I_{k−1} + e_k·Δt
        u   = kp·e_k + ki·I* + kd·ė_k + u_ff
        if |u| ≤ u_max:  I_k = I*                         (integrate)
        else:            I_k = I_{k−1},  u = u_max·sign(u)   (clamp: freeze the integral while saturated)

    exactly as ``tests.reference.Pid`` does. A non-finite error (a NaN/inf measurement) returns 0 N m and leaves
    the state untouched: a safe output; detecting the bad measurement is the loop's safety check's job.

    Parameters
    ----------
    kp, ki, kd : float
        Gains [N m/rad], [N m/(rad s)], [N m s/rad], all ≥ 0.
    torque_limit : float
        u_max [N m], > 0.
    dt : float
        Control period Δt [s], > 0.
    """

    __slots__ = ("_e_prev", "_integral", "dt", "kd", "ki", "kp", "torque_limit")

    def __init__(self, kp: float, ki: float, kd: float, torque_limit: float, dt: float) -> None:
        for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"controller.{name}: must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(torque_limit) and torque_limit > 0.0):
            raise ConfigError(f"controller.torque_limit: must be > 0, got {torque_limit!r}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"controller: period dt must be > 0, got {dt!r}")
        self.kp = float(kp)
        self.ki = float(ki)
        self.kd = float(kd)
        self.torque_limit = float(torque_limit)
        self.dt = float(dt)
        self._integral = 0.0
        self._e_prev: float | None = None

    @classmethod
    def from_config(cls, cfg: ControllerConfig, dt: float) -> Pid:
        """The controller of a configuration, for loop period ``dt`` [s]."""
        return cls(cfg.kp, cfg.ki, cfg.kd, cfg.torque_limit, dt)

    @property
    def integral(self) -> float:
        """I_k = Σ e·Δt over the unsaturated updates [rad s]."""
        return self._integral

    def reset(self) -> None:
        """Forget the integral and the previous error (the next update has ė = 0)."""
        self._integral = 0.0
        self._e_prev = None

    def update(self, reference: float, measured: float, feedforward: float = 0.0) -> float:
        """Torque command u [N m] for reference r and measured motor position y [rad], plus a feed-forward torque
        u_ff [N m] (``hil identify``'s excitation) inside the same limit."""
        e = reference - measured
        if not math.isfinite(e):
            return 0.0
        dt = self.dt
        de = 0.0 if self._e_prev is None else (e - self._e_prev) / dt
        self._e_prev = e
        trial = self._integral + e * dt
        u = self.kp * e + self.ki * trial + self.kd * de + feedforward
        lim = self.torque_limit
        if abs(u) <= lim:
            self._integral = trial
            return u
        return lim if u > 0.0 else -lim


def make_load_torque(cfg: ControllerConfig) -> Trajectory:
    """The load-motor torque profile τ_l(t) [N m] of ``controller.load_torque`` (a constant 0 for kind NONE)."""
    return make_trajectory(cfg.load_torque)


@dataclass(frozen=True, slots=True)
class Envelope:
    """The bounds of an identification experiment (``hil identify``): the motor stays within ``window`` [rad] of
    its position at the first cycle, and the controller's demand never reaches ``torque_limit`` [N m] (the PID's
    limit in such a run). Leaving either is a safe stop (:attr:`hil.run.loop.StopReason.ENVELOPE`)."""

    window: float
    torque_limit: float


@dataclass(frozen=True, slots=True)
class Experiment:
    """What an identification experiment changes in a session (:func:`hil.run.session.run_session`): its own
    controller and reference, a feed-forward torque added to the controller's output, and its envelope. The
    loop, the master and the log are those of any run."""

    pid: Pid
    reference: Trajectory
    feedforward: Trajectory
    envelope: Envelope
