"""The observers on a measured link acceleration (issue 15): the low-pass inverse and the link side as laws, then
accuracy against the stored Radau reference runs with the sensor's low-pass integrated alongside the plant.

Reference files: ``tests/data/make_accel_reference.py`` (Table 1 and the soft shaft, 3 s at 1 kHz under the PID of
``tests/reference.py``; the sensor's low-pass state y is a fifth state of the same Radau integration).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import load_config
from observer.discrete import Nonlinearity, ObserverKind
from observer.discrete.measured import LowPassInverse, MeasuredObserver, inverse_noise_std, make_measured_observer
from observer.kinds import PAPER_KINDS
from observer.lmi_noise import vertex_hinf_norms
from tests.data.make_accel_reference import file_name, load
from tests.data.make_reference import quantise, run_observer, second_difference

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
H = 1e-3
NOISE_GAIN_PAPER = (515.537, 451859.0, 514.451, 451613.0)  # hil design --method structured --noise, 1 kHz


def _filter_exact(y0: float, a: float, h: float, tf: float) -> float:
    """T y' = a − y over h from y0, a constant: the closed form."""
    return a + (y0 - a) * math.exp(-h / tf)


# --- laws ---------------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=30), st.sampled_from([1e-5, 1.6e-4, 1.6e-3, 2e-2]))
def test_inverse_recovers_a_held_acceleration(accels: list[float], tf: float) -> None:
    """For α constant over each interval, ā_k is that constant (to rounding), whatever the bandwidth."""
    y = [0.0]
    for a in accels:
        y.append(_filter_exact(y[-1], a, H, tf))
    inv = LowPassInverse(H, tf)
    out = [inv(v) for v in y]
    rho = math.exp(-H / tf)
    scale = 1.0 + max(abs(a) for a in accels)
    np.testing.assert_allclose(out[1:], accels, rtol=0, atol=1e-12 * scale / (1.0 - rho))
    inv2 = LowPassInverse(H, tf)
    assert np.array_equal(inv2.block(np.array(y)), np.array(out))  # the block form gives the same bits


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-100.0, 100.0), min_size=2, max_size=30), st.floats(-5.0, 5.0), st.floats(-3.0, 3.0))
def test_link_side_integrates_a_held_acceleration_exactly(accels: list[float], th0: float, w0: float) -> None:
    """With L = 0 the link estimate is the exact double integral of a piecewise-constant acceleration."""
    p = load_config(CONFIGS / "paper.yaml").plant
    obs = MeasuredObserver("proposed", p, (0.0, 0.0, 0.0, 0.0), H, Nonlinearity.FULL)
    obs.reset([th0, w0, 0.0, 0.0])
    th, w = th0, w0
    for a in accels:
        e = obs.step(0.0, a, 0.0)
        th, w = th + H * w + 0.5 * H * H * a, w + H * a
        assert math.isclose(e.theta_l, th, rel_tol=0, abs_tol=1e-12 * (1 + abs(th)))
        assert math.isclose(e.omega_l, w, rel_tol=0, abs_tol=1e-11 * (1 + abs(w)))


def test_inverted_noise_is_white_of_the_predicted_spread() -> None:
    """An OU sequence through the inverse: white, σ√((1+ρ)/(1−ρ))."""
    rng = np.random.default_rng(7)
    tf, sigma, n = 1.6e-3, 0.4, 200_000
    rho = math.exp(-H / tf)
    w = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = sigma * w[0]
    for k in range(1, n):
        x[k] = rho * x[k - 1] + sigma * math.sqrt(1 - rho * rho) * w[k]
    a = LowPassInverse(H, tf).block(x)[1:]
    assert abs(a.std() / inverse_noise_std(sigma, rho) - 1.0) < 0.01
    assert abs(np.corrcoef(a[1:], a[:-1])[0, 1]) < 0.01


def test_step_and_run_are_bit_identical() -> None:
    cfg = load_config(CONFIGS / "accelerometer.yaml")
    rng = np.random.default_rng(3)
    tm = np.cumsum(rng.normal(0, 1e-4, 500))
    acc = rng.normal(0, 10.0, 500)
    tau = rng.normal(0, 1.0, 500)
    for kind in PAPER_KINDS:
        a = make_measured_observer(kind, cfg.plant, cfg.observer.gain, H)
        b = make_measured_observer(kind, cfg.plant, cfg.observer.gain, H)
        a.reset([0.0, 0.0, 0.0, 0.0])
        b.reset([0.0, 0.0, 0.0, 0.0])
        one = np.array([[e.theta_l, e.omega_l, e.theta_m, e.omega_m] for e in
                        (a.step(float(x), float(y), float(z)) for x, y, z in zip(tm, acc, tau, strict=True))])
        block = np.concatenate((b.run(tm[:200], acc[:200], tau[:200]), b.run(tm[200:], acc[200:], tau[200:])))
        assert np.array_equal(one, block), kind


def test_step_at_the_nominal_period_is_step_and_predict_skips_the_correction() -> None:
    cfg = load_config(CONFIGS / "accelerometer.yaml")
    a = make_measured_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, H)
    b = make_measured_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, H)
    c = make_measured_observer(ObserverKind.PROPOSED, cfg.plant, (0.0, 0.0, 0.0, 0.0), H)
    d = make_measured_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, H)
    for o in (a, b, c, d):
        o.reset([0.1, 0.2, 0.1, 0.2])
    assert a.step(0.1003, 5.0, 0.3) == b.step_at(0.1003, 5.0, 0.3, H, H)  # type: ignore[attr-defined]
    # a gap: the gain's observer predicts what a gain-free one steps to, whatever θm that one was given
    assert d.predict(5.0, 0.3, 2 * H, 2 * H) == c.step_at(12.0, 5.0, 0.3, 2 * H, 2 * H)  # type: ignore[attr-defined]
    inv1, inv2 = LowPassInverse(H, 1.6e-4), LowPassInverse(H, 1.6e-4)
    assert [inv1(v) for v in (1.0, 2.0, -3.0)] == [inv2.at(v, H) for v in (1.0, 2.0, -3.0)]


# --- accuracy against the Radau reference --------------------------------------------------------------------


def _rmse(name: str, bandwidth: float, gain: tuple[float, ...] | None = None, skip: float = 1.0
          ) -> dict[str, float]:
    run = load(name, bandwidth)
    cfg = load_config(CONFIGS / ("paper.yaml" if name == "paper" else "soft_shaft.yaml"))
    tf = 1.0 / (2.0 * math.pi * bandwidth)
    abar = LowPassInverse(H, tf).block(run.y)
    mm = quantise(run.x[:, 2], 1 << 23)
    k0 = round(skip / H)
    out = {}
    for kind in PAPER_KINDS:
        est = run_observer(make_measured_observer(kind, cfg.plant, gain or cfg.observer.gain, H), mm, abar[1:],
                           run.tau, run.x[0])
        out[kind.name.lower()] = float(np.sqrt(np.mean((est[k0:, 0] - run.x[k0:, 0]) ** 2)))
    return out


@pytest.fixture(scope="module")
def references() -> None:
    for name, bw in (("paper", 1000.0), ("soft", 1000.0), ("soft", 100.0)):
        assert file_name(name, bw).exists(), f"{file_name(name, bw)} missing: run tests/data/make_accel_reference.py"


def test_stored_low_pass_is_the_filtered_link_acceleration(references: None) -> None:
    """y of the reference obeys its own filter: ā recovered from y is close to the true ω̇l averaged."""
    run = load("soft", 1000.0)
    dw = np.diff(run.x[:, 1]) / H  # the interval's mean acceleration, exactly
    abar = LowPassInverse(H, 1.0 / (2 * math.pi * 1000.0)).block(run.y)[1:]
    err = abar - dw
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(dw**2))  # weights near t_k, not uniform
    assert abs(run.alpha[-1] - run.y[-1]) < 0.2 * (1 + abs(run.alpha[-1]))


def test_soft_shaft_accelerometer_beats_the_rigid_baseline(references: None) -> None:
    r = _rmse("soft", 1000.0)
    print(f"\nsoft shaft, noise-free 1 kHz sensor, link-angle RMSE vs true [rad]: {r}")
    assert r["proposed"] < r["rigid"] / 3.0
    assert r["conventional"] > 50.0 * r["proposed"]


def test_a_lower_sensor_bandwidth_carries_more_of_the_transient(references: None) -> None:
    """Inverted exactly, a 100 Hz low-pass averages more of each period than a 1 kHz one."""
    fast, slow = _rmse("soft", 1000.0), _rmse("soft", 100.0)
    print(f"\nsoft shaft proposed RMSE: 1 kHz sensor {fast['proposed']:.3e}, 100 Hz {slow['proposed']:.3e} rad")
    assert slow["proposed"] < fast["proposed"] / 3.0


def test_table_1_needs_the_noise_design(references: None) -> None:
    """On the stiff Table 1 shaft the sampled acceleration misses the sub-millisecond transients; Table 2's gain
    passes them to the link angle (its vertex H∞ norms ≈ 3.1e-3 s²), the noise-designed one ≈ 1000× less."""
    p = load_config(CONFIGS / "paper.yaml").plant
    table2, noise = _rmse("paper", 1000.0), _rmse("paper", 1000.0, NOISE_GAIN_PAPER)
    print(f"\nTable 1, noise-free 1 kHz sensor: Table 2 gain {table2}, noise design {noise}")
    assert noise["proposed"] < table2["proposed"] / 30.0
    cfg = load_config(CONFIGS / "paper.yaml")
    assert max(vertex_hinf_norms(p, np.array(NOISE_GAIN_PAPER))) < 2e-3 * min(
        vertex_hinf_norms(p, np.array(cfg.observer.gain)))
    # the encoder path on the same reference run stays far better: the accelerometer is not free
    run = load("paper", 1000.0)
    ml, mm = quantise(run.x[:, 0], 1 << 23), quantise(run.x[:, 2], 1 << 23)
    from observer.discrete import make_observer

    est = run_observer(make_observer(ObserverKind.PROPOSED, p, cfg.observer.gain, H), mm, second_difference(ml, H),
                       run.tau, run.x[0])
    enc = float(np.sqrt(np.mean((est[1000:, 0] - run.x[1000:, 0]) ** 2)))
    assert enc < noise["proposed"]
