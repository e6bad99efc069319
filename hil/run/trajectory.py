"""Reference trajectories for the motor position (and load-torque profiles), in pure Python floats.

They run in the 1 kHz loop, so every evaluation is a few ``math`` calls on floats: no numpy.
Built from :class:`hil.config.TrajectoryConfig` by :func:`make_trajectory`. Units are whatever the
configuration's are (rad for a position reference, N m for a load torque); times in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil.config import TrajectoryConfig, TrajectoryKind
from observer.errors import ConfigError

_TWO_PI = 2.0 * math.pi


class Trajectory:
    """A scalar reference r(t) with its time derivative ṙ(t)."""

    def value(self, t: float) -> float:
        """r(t)."""
        raise NotImplementedError

    def velocity(self, t: float) -> float:
        """ṙ(t) = dr/dt."""
        raise NotImplementedError


@dataclass(frozen=True, slots=True)
class Constant(Trajectory):
    """r(t) = offset."""

    offset: float

    def value(self, t: float) -> float:
        return self.offset

    def velocity(self, t: float) -> float:
        return 0.0


@dataclass(frozen=True, slots=True)
class Sines(Trajectory):
    """r(t) = offset + Σᵢ aᵢ·sin(2π fᵢ t);  ṙ(t) = Σᵢ 2π fᵢ aᵢ·cos(2π fᵢ t).

    Peak |r − offset| ≤ Σ|aᵢ| (attained for one sine, approached for incommensurate ones).
    """

    offset: float
    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]  # Hz

    def value(self, t: float) -> float:
        r = self.offset
        for a, f in zip(self.amplitudes, self.frequencies, strict=True):
            r += a * math.sin(_TWO_PI * f * t)
        return r

    def velocity(self, t: float) -> float:
        v = 0.0
        for a, f in zip(self.amplitudes, self.frequencies, strict=True):
            w = _TWO_PI * f
            v += a * w * math.cos(w * t)
        return v


def quintic(tau: float) -> tuple[float, float]:
    """Smooth-step s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and ds/dτ = 30τ²(1 − τ)², τ clipped to [0, 1].

    s(0) = 0, s(1) = 1, and s', s'' vanish at both ends (position, velocity and acceleration continuous).
    The peak slope is s'(½) = 15/8.
    """
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * t2 * (1.0 - tau) ** 2


@dataclass(frozen=True, slots=True)
class Steps(Trajectory):
    """Cyclic steps: hold ``levels[i]`` for ``dwell``, then move to ``levels[i+1]`` (wrapping) in ``transition``.

    With T = dwell + transition and n levels, the period is n·T. In segment i, for local time u ∈ [0, T):
    r = offset + Lᵢ for u < dwell, else r = offset + Lᵢ + (Lᵢ₊₁ − Lᵢ)·s((u − dwell)/transition) with the
    quintic s. It starts at offset + levels[0] at t = 0 (choose levels[0] = 0 to start from rest at 0);
    for t < 0 it holds that value.
    """

    offset: float
    levels: tuple[float, ...]
    dwell: float
    transition: float

    def __post_init__(self) -> None:
        if not self.levels:
            raise ConfigError("trajectory steps: levels must not be empty")
        if not (self.dwell > 0.0 and self.transition > 0.0):
            raise ConfigError(f"trajectory steps: dwell and transition must be > 0, got {self.dwell}, "
                              f"{self.transition}")

    def _segment(self, t: float) -> tuple[int, float]:
        seg = self.dwell + self.transition
        k = math.floor(max(t, 0.0) / seg)
        return k % len(self.levels), max(t, 0.0) - k * seg

    def value(self, t: float) -> float:
        i, u = self._segment(t)
        lo = self.levels[i]
        if u < self.dwell:
            return self.offset + lo
        hi = self.levels[(i + 1) % len(self.levels)]
        s, _ = quintic((u - self.dwell) / self.transition)
        return self.offset + lo + (hi - lo) * s

    def velocity(self, t: float) -> float:
        if t < 0.0:
            return 0.0
        i, u = self._segment(t)
        if u < self.dwell:
            return 0.0
        lo = self.levels[i]
        hi = self.levels[(i + 1) % len(self.levels)]
        _, ds = quintic((u - self.dwell) / self.transition)
        return (hi - lo) * ds / self.transition


@dataclass(frozen=True, slots=True)
class Trapezoid(Trajectory):
    """Point-to-point moves of ``distance`` with a trapezoidal velocity profile, back and forth.

    One move of length d = |distance| under |v| ≤ v_max, |a| ≤ a_max: if d ≥ v_max²/a_max the cruise speed is
    v_p = v_max and the move takes T = d/v_max + v_max/a_max; otherwise it is triangular with
    v_p = √(a_max·d), T = 2·v_p/a_max. With t_a = v_p/a_max the travelled fraction is
    x(τ) = ½ a τ² (τ < t_a), v_p(τ − t_a/2) (cruise), d − ½ a (T − τ)² (decel).
    The cycle is: out (offset → offset + distance), dwell, back, dwell; period 2(T + dwell); starts moving at
    t = 0 from offset, holds offset for t < 0.
    """

    offset: float
    distance: float
    v_max: float
    a_max: float
    dwell: float
    peak_speed: float = field(init=False)  # v_p = min(v_max, √(a_max·|distance|))
    move_time: float = field(init=False)  # T, the duration of one move

    def __post_init__(self) -> None:
        if not (self.v_max > 0.0 and self.a_max > 0.0 and self.dwell >= 0.0 and math.isfinite(self.distance)):
            raise ConfigError(f"trajectory trapezoid: need v_max > 0, a_max > 0, dwell >= 0, got "
                              f"{self.v_max}, {self.a_max}, {self.dwell}")
        vp = min(self.v_max, math.sqrt(self.a_max * abs(self.distance)))
        object.__setattr__(self, "peak_speed", vp)  # derived once: value() runs every cycle
        object.__setattr__(self, "move_time", abs(self.distance) / vp + vp / self.a_max if vp > 0.0 else 0.0)

    def _move(self, tau: float) -> tuple[float, float]:
        """Distance travelled and speed (both ≥ 0) at time τ ∈ [0, T] into a move."""
        d, vp, a, big_t = abs(self.distance), self.peak_speed, self.a_max, self.move_time
        ta = vp / a
        if tau <= 0.0:
            return 0.0, 0.0
        if tau >= big_t:
            return d, 0.0
        if tau < ta:
            return 0.5 * a * tau * tau, a * tau
        if tau <= big_t - ta:
            return vp * (tau - 0.5 * ta), vp
        rem = big_t - tau
        return d - 0.5 * a * rem * rem, a * rem

    def _phase(self, t: float) -> tuple[float, float]:
        """(position relative to offset, velocity) at t."""
        if self.distance == 0.0 or t <= 0.0:
            return 0.0, 0.0
        half = self.move_time + self.dwell
        u = math.fmod(t, 2.0 * half)
        sign = 1.0 if self.distance > 0.0 else -1.0
        if u < half:  # out and dwell at the far end
            x, v = self._move(u)
            return sign * x, sign * v
        x, v = self._move(u - half)  # back and dwell at offset
        return sign * (abs(self.distance) - x), -sign * v

    def value(self, t: float) -> float:
        return self.offset + self._phase(t)[0]

    def velocity(self, t: float) -> float:
        return self._phase(t)[1]


@dataclass(frozen=True, slots=True)
class Sampled(Trajectory):
    """r(t) from a table of samples r_k = r(k Δt) (``hil identify``'s designed references and excitations): the
    loop asks at t = kΔt, so the table is the signal exactly, with no per-cycle arithmetic. Past its end the table
    repeats (``periodic``) or holds its last value; ṙ is the backward difference.
    """

    dt: float
    values: tuple[float, ...]
    periodic: bool = False

    def _index(self, t: float) -> int:
        k = round(t / self.dt)
        n = len(self.values)
        return k % n if self.periodic else min(max(k, 0), n - 1)

    def value(self, t: float) -> float:
        return self.values[self._index(t)]

    def velocity(self, t: float) -> float:
        k = self._index(t)
        return 0.0 if k == 0 else (self.values[k] - self.values[k - 1]) / self.dt


def make_trajectory(cfg: TrajectoryConfig) -> Trajectory:
    """The trajectory a :class:`TrajectoryConfig` describes (see its docstring for the kinds).

    Raises :class:`ConfigError` (one line, naming the field) for a configuration the loader would not produce,
    e.g. STEPS without levels or a non-positive transition.
    """
    kind = cfg.kind
    if kind is TrajectoryKind.NONE:
        return Constant(cfg.offset)
    if kind in (TrajectoryKind.SINE, TrajectoryKind.MULTISINE):
        if not cfg.amplitudes or len(cfg.amplitudes) != len(cfg.frequencies):
            raise ConfigError(f"trajectory {kind.name.lower()}: amplitudes and frequencies must be non-empty "
                              f"and of equal length, got {len(cfg.amplitudes)} and {len(cfg.frequencies)}")
        return Sines(cfg.offset, tuple(cfg.amplitudes), tuple(cfg.frequencies))
    if kind is TrajectoryKind.STEPS:
        return Steps(cfg.offset, tuple(cfg.levels), cfg.dwell, cfg.transition)
    if kind is TrajectoryKind.TRAPEZOID:
        return Trapezoid(cfg.offset, cfg.distance, cfg.v_max, cfg.a_max, cfg.dwell)
    raise ConfigError(f"trajectory: unknown kind {kind!r}")
