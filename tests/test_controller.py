"""The PID: bit-identical to tests.reference.Pid, hand-computed steps, clamping anti-windup, and in closed loop."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import parse_config
from hil.run.controller import Pid, make_load_torque
from observer.errors import ConfigError
from observer.params import PlantParams
from tests import reference

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
finite = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 100.0), st.floats(0.0, 200.0), st.floats(0.0, 2.0), st.floats(0.1, 20.0),
       st.sampled_from([1e-3, 5e-4, 2e-3]), st.lists(st.tuples(finite, finite), min_size=1, max_size=60))
def test_matches_reference_pid_exactly(kp: float, ki: float, kd: float, limit: float, dt: float,
                                       samples: list[tuple[float, float]]) -> None:
    ours = Pid(kp, ki, kd, limit, dt)
    ref = reference.Pid(kp=kp, ki=ki, kd=kd, limit=limit)
    for r, y in samples:
        u = ours.update(r, y)
        assert u == ref(r - y, dt)  # bit-identical for the same inputs
        assert ours.integral == ref.integral
        assert abs(u) <= limit


def test_hand_computed_steps_and_reset() -> None:
    pid = Pid(kp=2.0, ki=10.0, kd=0.5, torque_limit=100.0, dt=0.01)
    # e = 1: ė = 0 (first update), I* = 0.01 → u = 2 + 0.1 + 0
    assert pid.update(1.0, 0.0) == pytest.approx(2.1, rel=1e-15)
    # e = 0.5: ė = −50, I* = 0.015 → u = 1 + 0.15 − 25
    assert pid.update(0.75, 0.25) == pytest.approx(-23.85, rel=1e-15)
    assert pid.integral == pytest.approx(0.015, rel=1e-15)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.update(1.0, 0.0) == pytest.approx(2.1, rel=1e-15)  # ė = 0 again after reset


def test_clamping_anti_windup() -> None:
    pid = Pid(kp=1.0, ki=100.0, kd=0.0, torque_limit=1.0, dt=1e-3)
    for _ in range(2000):  # a large error for 2 s: saturated throughout
        assert pid.update(5.0, 0.0) == 1.0
    # the integral stopped growing when the output saturated: u = e + 100·I ≤ 1 with e = 5 → I never grew
    assert pid.integral == 0.0
    # the error reverses: the output leaves saturation at once (no wound-up integral to unwind)
    u = pid.update(-0.5, 0.0)
    assert u == pytest.approx(-0.5 + 100 * (-0.5e-3), rel=1e-12)
    assert pid.update(-5.0, 0.0) == -1.0


def test_non_finite_measurement_gives_zero_and_keeps_state() -> None:
    pid = Pid(20.0, 50.0, 0.5, 10.0, 1e-3)
    pid.update(0.1, 0.0)
    integral = pid.integral
    assert pid.update(0.1, math.nan) == 0.0
    assert pid.update(math.inf, 0.0) == 0.0
    assert pid.integral == integral
    # the derivative still refers to the last good error
    assert pid.update(0.1, 0.0) == pytest.approx(20 * 0.1 + 50 * (integral + 1e-4), rel=1e-12)


@pytest.mark.parametrize(("args", "key"), [
    ((-1.0, 0.0, 0.0, 1.0, 1e-3), "kp"), ((1.0, math.nan, 0.0, 1.0, 1e-3), "ki"),
    ((1.0, 0.0, -0.1, 1.0, 1e-3), "kd"), ((1.0, 0.0, 0.0, 0.0, 1e-3), "torque_limit"),
    ((1.0, 0.0, 0.0, 1.0, 0.0), "dt"),
])
def test_bad_gains_are_config_errors(args: tuple[float, float, float, float, float], key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        Pid(*args)


def test_from_config_and_load_torque() -> None:
    data = yaml.safe_load(PAPER.read_text())
    data["controller"]["load_torque"] = {"kind": "sine", "amplitude": "0.5 N*m", "frequency": "2 Hz"}
    cfg = parse_config(data, "test.yaml")
    pid = Pid.from_config(cfg.controller, 1.0 / cfg.loop.rate)
    assert (pid.kp, pid.ki, pid.kd, pid.torque_limit, pid.dt) == (20.0, 50.0, 0.5, 10.0, 1e-3)
    load = make_load_torque(cfg.controller)
    assert load.value(0.125) == pytest.approx(0.5, rel=1e-15)  # quarter period of 2 Hz, N m
    none = make_load_torque(parse_config(yaml.safe_load(PAPER.read_text()), "p.yaml").controller)
    assert none.value(3.0) == 0.0


def test_closed_loop_against_reference_radau_run() -> None:
    """0.1 s of the reference PID-sine run: our Pid reproduces its torque sequence exactly, on the same plant."""
    cfg = parse_config(yaml.safe_load(PAPER.read_text()), str(PAPER))
    p: PlantParams = cfg.plant
    run = reference.pid_sine_run(p, duration=0.1)
    pid = Pid(20.0, 50.0, 0.5, 10.0, 1e-3)
    res = 1 << 23
    for k in range(len(run.tau)):
        th_m = round(run.x[k, 2] * res / (2 * math.pi)) * 2 * math.pi / res
        assert pid.update(math.sin(2 * math.pi * 0.5 * k * 1e-3), th_m) == run.tau[k]
    assert np.max(np.abs(run.tau)) > 0.0
