"""Trajectories: peak values, continuity, steps reaching their levels, trapezoid limits (finite differences)."""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import TrajectoryConfig, TrajectoryKind, parse_config
from hil.run.trajectory import Constant, Sines, Steps, Trapezoid, make_trajectory, quintic
from observer.errors import ConfigError

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"


def _grid(t_end: float, h: float) -> list[float]:
    return [i * h for i in range(round(t_end / h) + 1)]


def _from_yaml(traj: dict[str, object]) -> TrajectoryConfig:
    data = yaml.safe_load(PAPER.read_text())
    data = copy.deepcopy(data)
    data["controller"]["trajectory"] = traj
    return parse_config(data, "test.yaml").controller.trajectory


# ------------------------------------------------------------------ quintic


def test_quintic_ends_and_peak_slope() -> None:
    assert quintic(0.0) == (0.0, 0.0) and quintic(1.0) == (1.0, 0.0)
    assert quintic(-1.0) == (0.0, 0.0) and quintic(2.0) == (1.0, 0.0)
    s, ds = quintic(0.5)
    assert s == pytest.approx(0.5, abs=1e-15) and ds == pytest.approx(15 / 8, rel=1e-15)
    # s'' = 60τ − 180τ² + 120τ³ vanishes at both ends: second differences near the ends are O(h)
    h = 1e-4
    assert abs(quintic(h)[0] - 2 * quintic(0.0)[0] + quintic(-h)[0]) / h**2 < 1e-3
    assert abs(quintic(1 + h)[0] - 2 * quintic(1.0)[0] + quintic(1 - h)[0]) / h**2 < 1e-3


@given(st.floats(0.0, 1.0))
def test_quintic_slope_is_the_derivative(tau: float) -> None:
    h = 1e-6
    fd = (quintic(tau + h)[0] - quintic(tau - h)[0]) / (2 * h)
    assert quintic(tau)[1] == pytest.approx(fd, abs=1e-5)


# ------------------------------------------------------------------ sines


def test_sine_from_paper_config() -> None:
    cfg = parse_config(yaml.safe_load(PAPER.read_text()), str(PAPER)).controller.trajectory
    tr = make_trajectory(cfg)
    assert isinstance(tr, Sines)
    assert tr.value(0.0) == 0.0
    assert tr.value(0.5) == pytest.approx(1.0, abs=1e-15)  # quarter period of 0.5 Hz
    assert tr.value(1.5) == pytest.approx(-1.0, abs=1e-15)
    assert tr.velocity(0.0) == pytest.approx(math.pi, rel=1e-15)  # a·2πf = 1·π
    vals = [tr.value(t) for t in _grid(2.0, 1e-3)]
    assert max(vals) == pytest.approx(1.0, abs=1e-12) and min(vals) == pytest.approx(-1.0, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.floats(-2.0, 2.0), st.floats(0.05, 20.0)), min_size=1, max_size=4),
       st.floats(-1.0, 1.0), st.floats(0.0, 10.0))
def test_multisine_bound_and_velocity(parts: list[tuple[float, float]], offset: float, t: float) -> None:
    amps = tuple(a for a, _ in parts)
    freqs = tuple(f for _, f in parts)
    tr = make_trajectory(TrajectoryConfig(TrajectoryKind.MULTISINE, offset, amplitudes=amps, frequencies=freqs))
    assert abs(tr.value(t) - offset) <= sum(abs(a) for a in amps) + 1e-12
    h = 1e-6
    fd = (tr.value(t + h) - tr.value(t - h)) / (2 * h)
    vmax = sum(abs(a) * 2 * math.pi * f for a, f in parts)
    assert tr.velocity(t) == pytest.approx(fd, abs=1e-5 * (1 + vmax))


def test_multisine_from_yaml() -> None:
    cfg = _from_yaml({"kind": "multisine", "amplitudes": ["0.5 rad", "0.25 rad"], "frequencies": ["1 Hz", "3 Hz"],
                      "offset": "0.1 rad"})
    tr = make_trajectory(cfg)
    t = 0.123
    assert tr.value(t) == pytest.approx(0.1 + 0.5 * math.sin(2 * math.pi * t) + 0.25 * math.sin(6 * math.pi * t),
                                        rel=1e-15)


# ------------------------------------------------------------------ steps


def test_steps_reach_levels_and_are_smooth() -> None:
    cfg = _from_yaml({"kind": "steps", "levels": ["0 rad", "1 rad", "-0.5 rad"], "dwell": "0.4 s",
                      "transition": "0.1 s", "offset": "0.2 rad"})
    tr = make_trajectory(cfg)
    assert isinstance(tr, Steps)
    seg = 0.5
    for cycle in range(2):
        for i, level in enumerate((0.0, 1.0, -0.5)):
            t0 = (cycle * 3 + i) * seg
            for u in (0.0, 0.1, 0.2, 0.3999):  # the whole dwell holds the level exactly
                assert tr.value(t0 + u) == 0.2 + level
                assert tr.velocity(t0 + u) == 0.0
    # continuity: every jump on a fine grid is bounded by the peak quintic slope 15/8·ΔL/T
    h = 2e-5
    grid = _grid(3.0, h)
    vals = [tr.value(t) for t in grid]
    max_slope = 15 / 8 * 1.5 / 0.1
    assert max(abs(b - a) for a, b in itertools.pairwise(vals)) <= max_slope * h * (1 + 1e-9)
    # the velocity is continuous and is the derivative of the value
    vels = [tr.velocity(t) for t in grid]
    assert max(abs(v) for v in vels) == pytest.approx(max_slope, rel=1e-6)
    max_accel = 10 / math.sqrt(3) * 1.5 / 0.1**2  # max |s''| = 10/√3 at τ = (3 − √3)/6
    assert max(abs(b - a) for a, b in itertools.pairwise(vels)) <= max_accel * h * (1 + 1e-6)
    for t in (0.42, 0.45, 0.47, 0.93, 1.46):
        fd = (tr.value(t + 1e-7) - tr.value(t - 1e-7)) / 2e-7
        assert tr.velocity(t) == pytest.approx(fd, abs=1e-5)
    # monotone inside a transition, the midpoint halfway
    assert tr.value(0.45) == pytest.approx(0.2 + 0.5, abs=1e-12)
    assert tr.value(t=-1.0) == 0.2 and tr.velocity(-1.0) == 0.0


# ------------------------------------------------------------------ trapezoid


def _check_trapezoid(tr: Trapezoid, periods: float = 2.0, n: int = 20000) -> tuple[float, float]:
    span = periods * 2 * (tr.move_time + tr.dwell)
    h = span / n
    grid = [i * h for i in range(n + 1)]
    x = [tr.value(t) for t in grid]
    v_fd = [(b - a) / h for a, b in itertools.pairwise(x)]
    a_fd = [(x[i + 1] - 2 * x[i] + x[i - 1]) / h**2 for i in range(1, len(x) - 1)]
    # first differences are means of v over an interval, second differences means of a: exact bounds hold
    assert max(abs(v) for v in v_fd) <= tr.v_max * (1 + 1e-9) + 1e-9
    assert max(abs(a) for a in a_fd) <= tr.a_max * (1 + 1e-6) + 1e-6
    return max(abs(v) for v in v_fd), max(abs(a) for a in a_fd)


def test_trapezoid_from_yaml_cruises_and_returns() -> None:
    cfg = _from_yaml({"kind": "trapezoid", "distance": "1 rad", "v_max": "2 rad/s", "a_max": "10 rad/s^2",
                      "dwell": "0.3 s", "offset": "-0.25 rad"})
    tr = make_trajectory(cfg)
    assert isinstance(tr, Trapezoid)
    assert tr.peak_speed == 2.0 and tr.move_time == pytest.approx(1 / 2 + 2 / 10, rel=1e-15)
    v_seen, a_seen = _check_trapezoid(tr)
    assert v_seen == pytest.approx(2.0, rel=1e-3)  # reaches v_max
    assert a_seen == pytest.approx(10.0, rel=1e-3)  # uses a_max
    big_t = tr.move_time
    assert tr.value(0.0) == -0.25
    assert tr.value(big_t) == pytest.approx(0.75, abs=1e-15)
    assert tr.value(big_t + 0.29) == pytest.approx(0.75, abs=1e-15)  # dwell at the far end
    assert tr.value(2 * big_t + 0.3) == pytest.approx(-0.25, abs=1e-12)  # back
    assert tr.value(2 * big_t + 0.59) == pytest.approx(-0.25, abs=1e-12)
    assert tr.velocity(big_t / 2) == 2.0 and tr.velocity(big_t + 0.3 + big_t / 2) == -2.0


@settings(max_examples=40, deadline=None)
@given(st.floats(-3.0, 3.0).filter(lambda d: abs(d) > 1e-3), st.floats(0.1, 5.0), st.floats(0.5, 50.0),
       st.floats(0.0, 0.5))
def test_trapezoid_limits_property(distance: float, v_max: float, a_max: float, dwell: float) -> None:
    tr = Trapezoid(0.0, distance, v_max, a_max, dwell)
    _check_trapezoid(tr, periods=1.0, n=4000)
    big_t = tr.move_time
    assert tr.value(big_t) == pytest.approx(distance, abs=1e-12)
    assert tr.value(2 * big_t + dwell) == pytest.approx(0.0, abs=1e-12)
    # triangular when the distance is too short to reach v_max
    if abs(distance) < v_max**2 / a_max:
        # (<=: at |distance| = v_max²/a_max to rounding, the triangle just reaches v_max)
        assert tr.peak_speed == pytest.approx(math.sqrt(a_max * abs(distance)), rel=1e-12) and tr.peak_speed <= v_max
    for t in (0.3 * big_t, 0.7 * big_t, big_t + dwell + 0.5 * big_t):
        fd = (tr.value(t + 1e-7) - tr.value(t - 1e-7)) / 2e-7
        assert tr.velocity(t) == pytest.approx(fd, abs=1e-5 * (1 + v_max))


# ------------------------------------------------------------------ construction


def test_none_and_bad_configs() -> None:
    tr = make_trajectory(TrajectoryConfig(TrajectoryKind.NONE, 0.3))
    assert isinstance(tr, Constant) and tr.value(5.0) == 0.3 and tr.velocity(5.0) == 0.0
    with pytest.raises(ConfigError, match="steps: levels"):
        make_trajectory(TrajectoryConfig(TrajectoryKind.STEPS, dwell=1.0, transition=0.1))
    with pytest.raises(ConfigError, match="transition"):
        make_trajectory(TrajectoryConfig(TrajectoryKind.STEPS, levels=(0.0, 1.0), dwell=1.0, transition=0.0))
    with pytest.raises(ConfigError, match="trapezoid"):
        make_trajectory(TrajectoryConfig(TrajectoryKind.TRAPEZOID, distance=1.0, v_max=0.0, a_max=1.0))
    with pytest.raises(ConfigError, match="equal length"):
        make_trajectory(TrajectoryConfig(TrajectoryKind.MULTISINE, amplitudes=(1.0,), frequencies=()))
