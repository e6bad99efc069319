r"""The three experiments of ``hil identify`` as sampled references and excitations (pure: no I/O).

Each is a table of samples at the loop's instants t_k = kΔt, which the loop reads as it reads any reference
(:class:`hil.run.trajectory.Sampled`), so the signal the rig got is known exactly from the configuration.

- **Friction map**: for each speed v of a log-spaced set from ``speed_min`` to ``speed_max``, the motor position
  reference runs at +v for a plateau, then at −v for as long, and comes back to where it started; the speed
  changes along quintic blends at the configured acceleration. The plateau is ``plateau`` long, or shorter where
  the window is the limit: v·(T_p + T_blend) ≤ 0.8·window.
- **Frequency response**: a multisine torque with Schroeder phases on the lines k·f₀ of the band,

  .. math:: u(t) = A\sqrt{2/K}\sum_{k=1}^{K}\cos(2\pi f_k t + \varphi_k),\qquad \varphi_k = -\pi k(k-1)/K,

  of RMS A, periodic with 1/f₀, added to a PD loop whose reference moves back and forth at ±``drift``: each leg
  settles for ``settle`` and then holds one period that is measured. Through zero speed the motor's friction
  jumps by 2f_c within 0.2 rad/s: a multisine around a standing motor spread that jump over every line (on the
  soft shaft the FRF was 0.6–2.2× the linear plant's above 100 Hz, at a coherence of 1), where at a constant
  speed friction is a small slope.
- **Validation**: a position reference of four incommensurate sines (largest excursion ``amplitude``) under the
  configured PID, with a random-phase multisine torque of half the FRF's RMS on top, so the record also moves the
  shaft; no fit reads it.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from hil.config import Config
from hil.run.controller import Envelope, Experiment, Pid
from hil.run.trajectory import Sampled

VALIDATION_FREQUENCIES = (0.31, 0.73, 1.37, 2.91)  # Hz, incommensurate
VALIDATION_WEIGHTS = (0.4, 0.3, 0.2, 0.1)  # of the amplitude
WINDOW_SHARE = 0.8  # of identify.window a plateau's excursion may use


class ExperimentKind(enum.IntEnum):
    FRICTION = 0
    FRF = 1
    VALIDATION = 2

    @property
    def label(self) -> str:
        return self.name.lower()


@dataclass(frozen=True, slots=True)
class Plateau:
    """One constant-velocity plateau of the friction map: samples [start, stop) at speed ``speed`` [rad/s]."""

    speed: float
    start: int
    stop: int


@dataclass(frozen=True, slots=True)
class Design:
    """An experiment's signals, sampled at the loop's instants."""

    kind: ExperimentKind
    dt: float
    reference: np.ndarray  # rad: the motor position reference
    feedforward: np.ndarray  # N m: added to the controller's torque
    plateaus: tuple[Plateau, ...] = ()  # FRICTION: the averaging windows (after the settling time)
    lines: np.ndarray | None = None  # FRF: the excited frequencies [Hz]
    period: int = 0  # FRF: samples per multisine period
    windows: tuple[int, ...] = ()  # FRF: the first sample of each measured period
    excitation: np.ndarray | None = None  # FRF: the multisine part of the feed-forward [N m]

    @property
    def duration(self) -> float:
        return self.reference.shape[0] * self.dt


def _blend(v0: float, v1: float, accel: float, dt: float) -> np.ndarray:
    """Velocities of a quintic blend from v0 to v1 whose peak acceleration is ``accel`` (15/8 of the mean)."""
    t_b = max(dt, 1.875 * abs(v1 - v0) / accel)
    n = max(1, math.ceil(t_b / dt))
    tau = np.arange(1, n + 1) / n
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    return v0 + (v1 - v0) * s


def friction_design(cfg: Config) -> Design:
    """The friction map's reference (see the module docstring) and the averaging window of each plateau."""
    f = cfg.identify.friction
    dt = 1.0 / cfg.loop.rate
    speeds = np.geomspace(f.speed_min, f.speed_max, f.levels)
    velocity: list[np.ndarray] = [np.zeros(round(0.2 / dt))]  # at rest first
    plateaus: list[Plateau] = []
    n_total = velocity[0].shape[0]
    for v in speeds:
        blend_time = 1.875 * v / f.acceleration
        hold = min(f.plateau, WINDOW_SHARE * cfg.identify.window / v - 2 * blend_time)
        if hold < f.settle + 0.05:
            raise_window(cfg, v, f.settle + 0.05 + 2 * blend_time)
        n_hold = round(hold / dt)
        n_settle = round(f.settle / dt)
        for v0, v1 in ((0.0, v), (v, -v), (-v, 0.0)):
            b = _blend(v0, v1, f.acceleration, dt)
            velocity.append(b)
            n_total += b.shape[0]
            if v1 != 0.0:
                velocity.append(np.full(n_hold, v1))
                plateaus.append(Plateau(float(v1), n_total + n_settle, n_total + n_hold))
                n_total += n_hold
        # the forward and backward plateaus are as long: the motor is back near its start
    velocity.append(np.zeros(round(0.2 / dt)))
    vel = np.concatenate(velocity)
    ref = np.concatenate([[0.0], np.cumsum(vel[:-1]) * dt])  # position at t_k from the velocities before it
    # the inertia's torque as feed-forward (the configured J_m + J_l): the PD loop then only holds the lag F_m/k_p
    accel = np.concatenate([np.diff(vel), [0.0]]) / dt
    return Design(ExperimentKind.FRICTION, dt, ref, (cfg.plant.J_m + cfg.plant.J_l) * accel, tuple(plateaus))


FRICTION_DAMPING = 0.2  # the damping ratio of the friction map's loop on the rigid-body mode


def friction_loop(cfg: Config, dt: float) -> Pid:
    r"""The friction map's PD loop on the rigid-body mode of the configured plant, J_Σ = J_m + J_l:

    .. math:: k_p = J_\Sigma\,\omega_b^2,\qquad k_d = 2\zeta J_\Sigma\,\omega_b,\qquad \omega_b = 2\pi f_b,\ \zeta = 0.3,

    at ``identify.friction.bandwidth`` f_b. No integral: on a plateau the position lags by F_m/k_p and stays there,
    so the speed is constant, where an integral would keep changing it while it winds up. The damping is light on
    purpose: through the loop's delay (a command acts one period later) a larger k_d destabilises a soft shaft's
    resonance (on ``configs/soft_shaft.yaml``, k_d = 0.32 N m s/rad made the motor swing ±9 rad/s at ~130 Hz on
    every plateau above 2 rad/s; 0.1 holds 9.3 and 20 rad/s to 0.1 %).
    """
    j = cfg.plant.J_m + cfg.plant.J_l
    w = 2 * math.pi * cfg.identify.friction.bandwidth
    return Pid(j * w * w, 0.0, 2 * FRICTION_DAMPING * j * w, cfg.identify.torque_limit, dt)


def raise_window(cfg: Config, speed: float, needed: float) -> None:
    from observer.errors import ConfigError

    raise ConfigError(f"{cfg.source}: identify.window: {cfg.identify.window:g} rad leaves no plateau at "
                      f"{speed:.3g} rad/s (it needs {needed * speed / WINDOW_SHARE:.3g} rad); widen it or lower "
                      f"identify.friction.speed_max")


def schroeder_multisine(lines: np.ndarray, period: int, rms: float, dt: float, phases: np.ndarray | None = None
                        ) -> np.ndarray:
    """One period (``period`` samples) of a multisine of RMS ``rms`` on ``lines`` [Hz] (Schroeder phases unless
    ``phases`` are given)."""
    k = lines.shape[0]
    if phases is None:
        idx = np.arange(1, k + 1)
        phases = -np.pi * idx * (idx - 1) / k
    t = np.arange(period) * dt
    amp = rms * math.sqrt(2.0 / k)
    return amp * np.cos(2 * np.pi * np.outer(t, lines) + phases).sum(axis=1)


def frf_lines(cfg: Config) -> tuple[np.ndarray, int]:
    """The excited lines [Hz] and the samples per period."""
    r = cfg.identify.frf
    period = round(cfg.loop.rate / r.resolution)
    k_lo = math.ceil(r.band_low / r.resolution - 1e-9)
    k_hi = math.floor(r.band_high / r.resolution + 1e-9)
    return np.arange(k_lo, k_hi + 1) * r.resolution, period


def frf_design(cfg: Config) -> Design:
    r = cfg.identify.frf
    dt = 1.0 / cfg.loop.rate
    lines, period = frf_lines(cfg)
    one = schroeder_multisine(lines, period, r.amplitude, dt)
    n_settle = round(r.settle / dt)
    leg = n_settle + period
    if r.drift * leg * dt > WINDOW_SHARE * cfg.identify.window * (1 + 1e-9):
        from observer.errors import ConfigError

        raise ConfigError(f"{cfg.source}: identify.frf.drift: a leg of {leg * dt:g} s at {r.drift:g} rad/s moves "
                          f"{r.drift * leg * dt:.3g} rad, more than {WINDOW_SHARE:g} x identify.window")
    pieces: list[np.ndarray] = [np.zeros(round(0.2 / dt))]
    windows: list[int] = []
    n = pieces[0].shape[0]
    v_prev = 0.0
    for i in range(r.periods):
        v = r.drift if i % 2 == 0 else -r.drift
        if v != v_prev:
            b = _blend(v_prev, v, cfg.identify.friction.acceleration, dt)
            pieces.append(b)
            n += b.shape[0]
        pieces.append(np.full(leg, v))
        windows.append(n + n_settle)
        n += leg
        v_prev = v
    if v_prev != 0.0:
        b = _blend(v_prev, 0.0, cfg.identify.friction.acceleration, dt)
        pieces.append(b)
    pieces.append(np.zeros(round(0.2 / dt)))
    vel = np.concatenate(pieces)
    ref = np.concatenate([[0.0], np.cumsum(vel[:-1]) * dt])
    accel = np.concatenate([np.diff(vel), [0.0]]) / dt
    excitation = np.resize(one, vel.shape[0])
    return Design(ExperimentKind.FRF, dt, ref, excitation + (cfg.plant.J_m + cfg.plant.J_l) * accel, lines=lines,
                  period=period, windows=tuple(windows), excitation=excitation)


def validation_design(cfg: Config) -> Design:
    v = cfg.identify.validation
    dt = 1.0 / cfg.loop.rate
    n = round(v.duration / dt)
    t = np.arange(n) * dt
    ramp = np.minimum(1.0, t / 1.0)  # the sines fade in over 1 s: no step in the reference
    ref = ramp * sum(w * v.amplitude * np.sin(2 * np.pi * f * t)
                     for w, f in zip(VALIDATION_WEIGHTS, VALIDATION_FREQUENCIES, strict=True))
    lines, period = frf_lines(cfg)
    phases = np.asarray(np.random.default_rng(12345).uniform(0.0, 2 * np.pi, lines.shape[0]))
    one = schroeder_multisine(lines, period, 0.5 * cfg.identify.frf.amplitude, dt, phases)
    u = np.resize(one, n) * ramp
    return Design(ExperimentKind.VALIDATION, dt, ref, u)


def design(cfg: Config, kind: ExperimentKind) -> Design:
    return {ExperimentKind.FRICTION: friction_design, ExperimentKind.FRF: frf_design,
            ExperimentKind.VALIDATION: validation_design}[kind](cfg)


def experiment(cfg: Config, d: Design) -> Experiment:
    """What the session runs for design ``d``: the friction map and the validation under the configured PID, the
    FRF under its low-gain PD loop; all limited to ``identify.torque_limit`` and bounded by ``identify.window``."""
    c = cfg.controller
    limit = cfg.identify.torque_limit
    if d.kind is ExperimentKind.FRF:
        pid = Pid(cfg.identify.frf.kp, 0.0, cfg.identify.frf.kd, limit, d.dt)
    elif d.kind is ExperimentKind.FRICTION:
        pid = friction_loop(cfg, d.dt)
    else:
        pid = Pid(c.kp, c.ki, c.kd, limit, d.dt)
    return Experiment(pid, Sampled(d.dt, tuple(d.reference.tolist())), Sampled(d.dt, tuple(d.feedforward.tolist())),
                      Envelope(cfg.identify.window, limit))
