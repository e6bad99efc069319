"""The ``link`` observer (link equation, J_l/k1 tracked) and the ``integrated`` baseline (issue 28): the filters
against scipy's bilinear Butterworth sections, the link side against a Radau integration of the link equation
driven by a prescribed motor motion, the design's refusals, bit-identity of block and step, and a lockstep run of
the accelerometer configuration replayed bit for bit."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.integrate import solve_ivp

from hil.analysis.replay import replay
from hil.config import load_config
from hil.run.acceleration import SecondDifference
from observer.discrete import ObserverKind, kind_gain, make_observer
from observer.discrete.link import LinkObserver, design_link, tracking_filters
from observer.errors import ConfigError, ObserverDesignError
from observer.params import PlantParams

ROOT = Path(__file__).resolve().parent.parent
H = 1e-3
SOFT = load_config(ROOT / "configs/accelerometer_soft.yaml").plant


def _design(params: PlantParams = SOFT, memory: float = 5.0, uncertainty: float = 0.2, sigma: float = 0.39,
            band: tuple[float, float] = (5.0, 30.0)):  # type: ignore[no-untyped-def]
    return design_link(params, H, sigma, 2.2e-7, band, memory, uncertainty)


# --- the tracking band ---------------------------------------------------------------------------------------


def test_band_pass_is_the_bilinear_butterworth_cascade() -> None:
    """y = B[r]: the trapezoidal sections equal scipy's bilinear transform of the analog Butterworth high-pass
    (5 Hz) then low-pass (30 Hz), both of order 2, sample for sample."""
    d = _design()
    n = 3000
    rng = np.random.default_rng(3)
    r = rng.standard_normal(n)
    s = np.zeros(23)
    y = np.array([tracking_filters(d.constants, s, float(r[i]), 0.0, H)[0] for i in range(n)])
    bh, ah = signal.butter(2, 2 * math.pi * 5.0, "high", analog=True)
    bl, al = signal.butter(2, 2 * math.pi * 30.0, "low", analog=True)
    ref = signal.lfilter(*signal.bilinear(bl, al, 1 / H), signal.lfilter(*signal.bilinear(bh, ah, 1 / H), r))
    np.testing.assert_allclose(y, ref, rtol=1e-9, atol=1e-12)


def test_design_noise_and_certificate() -> None:
    """σ_y against a direct simulation of the filter chain on white noise; every section contracts."""
    d = _design()
    assert all(0.0 < r < 1.0 for r in d.spectral_radii)
    rng = np.random.default_rng(5)
    n = 200_000
    noise_a = 0.39 * rng.standard_normal(n)
    noise_t = 2.2e-7 * rng.standard_normal(n)
    s = np.zeros(23)
    ti = vi = 0.0
    ys = np.empty(n)
    for i in range(n):
        ti = ti + H * vi + 0.5 * H * H * noise_a[i]
        vi += H * noise_a[i]
        ys[i] = tracking_filters(d.constants, s, float(noise_t[i] - ti), float(noise_a[i]), H)[0]
    assert float(np.std(ys[20_000:])) == pytest.approx(d.sigma_y, rel=0.05)
    assert d.prior_weight == pytest.approx((d.sigma_y / (0.2 * d.p0)) ** 2)
    assert d.deflection_noise == pytest.approx(SOFT.J_l / SOFT.k1 * 0.39)


# --- the link side against an independent integration --------------------------------------------------------


def _link_reference(p: PlantParams, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """θm(t) prescribed from rest (a slow cosine and two tones in the tracking band); the link equation
    J_l θl'' = k1 δ + φ(δ) + D δ' (δ = θm − θl) integrated by Radau. Returns the instants' θm, θl and the
    intervals' mean accelerations ā_k = (ωl_k − ωl_{k−1})/h (exact), and δ."""
    amp = ((0.2, 0.5), (2e-4, 7.0), (1e-4, 13.0))

    def motor(t: float) -> tuple[float, float]:
        return (sum(a * (1.0 - math.cos(2 * math.pi * f * t)) for a, f in amp),
                sum(a * 2 * math.pi * f * math.sin(2 * math.pi * f * t) for a, f in amp))

    def rhs(t: float, x: np.ndarray) -> list[float]:
        tm, wm = motor(t)
        dl = tm - x[0]
        tb = p.theta_B
        phi = p.k2 * dl**3 if abs(dl) <= tb else 3 * p.k2 * tb**2 * dl - 2 * p.k2 * tb**3 * math.copysign(1, dl)
        return [x[1], (p.k1 * dl + phi + p.D * (wm - x[1])) / p.J_l]

    n = round(duration / H) + 1
    t = np.arange(n) * H
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0], method="Radau", t_eval=t, rtol=1e-10, atol=1e-14)  # at rest
    assert sol.success
    theta_m = np.array([motor(float(x))[0] for x in t])
    abar = np.empty(n)
    abar[0] = 0.0
    abar[1:] = np.diff(sol.y[1]) / H
    return theta_m, sol.y[0], abar, theta_m - sol.y[0]


@pytest.fixture(scope="module")
def reference() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return _link_reference(SOFT, 12.0)


def _run(obs: LinkObserver, theta_m: np.ndarray, theta_l: np.ndarray, abar: np.ndarray) -> np.ndarray:
    obs.reset((theta_l[0], 0.0, theta_m[0], 0.0))
    return obs.run(theta_m[1:], abar[1:], abar[1:])


def test_matched_model_recovers_the_link_angle(reference) -> None:  # type: ignore[no-untyped-def]
    theta_m, theta_l, abar, delta = reference
    obs = LinkObserver("link", _design(sigma=1e-3), H)
    out = _run(obs, theta_m, theta_l, abar)
    late = slice(2000, None)
    err = out[late, 0] - theta_l[1:][late]
    rms_delta = float(np.sqrt(np.mean(delta[1:][late] ** 2)))
    # the interval mean stands for α at t_k: an error of about α'·h/2·p, far below the deflection itself
    assert float(np.sqrt(np.mean(err**2))) < 0.03 * rms_delta
    assert obs.ratio == pytest.approx(SOFT.J_l / SOFT.k1, rel=0.02)


@pytest.mark.parametrize("scale", [0.7, 1.35])
def test_tracking_corrects_a_wrong_ratio(reference, scale: float) -> None:  # type: ignore[no-untyped-def]
    """The model's J_l off by ``scale``: untracked, the deflection is off by the same factor; tracked, p̂ comes to
    within 3 % of the plant's J_l/k1 and the link-angle error drops at least fivefold."""
    theta_m, theta_l, abar, delta = reference
    model = dataclasses.replace(SOFT, J_l=SOFT.J_l * scale)
    late = slice(6000, None)
    rms_delta = float(np.sqrt(np.mean(delta[1:][late] ** 2)))
    fixed = _run(LinkObserver("link", _design(model, memory=0.0, sigma=1e-3), H), theta_m, theta_l, abar)
    e_fixed = float(np.sqrt(np.mean((fixed[late, 0] - theta_l[1:][late]) ** 2)))
    assert e_fixed == pytest.approx(abs(scale - 1.0) * rms_delta, rel=0.1)
    obs = LinkObserver("link", _design(model, sigma=1e-3), H)
    tracked = _run(obs, theta_m, theta_l, abar)
    e_tracked = float(np.sqrt(np.mean((tracked[late, 0] - theta_l[1:][late]) ** 2)))
    assert obs.ratio == pytest.approx(SOFT.J_l / SOFT.k1, rel=0.03)
    assert e_tracked < e_fixed / 5


def test_without_excitation_the_ratio_stays_at_the_model() -> None:
    obs = LinkObserver("link", _design(dataclasses.replace(SOFT, J_l=2 * SOFT.J_l)), H)
    obs.reset((0.0, 0.0, 0.0, 0.0))
    for _ in range(5000):
        est = obs.step(0.0, 0.0, 0.0)
    assert obs.ratio == 2 * SOFT.J_l / SOFT.k1
    assert est.theta_l == 0.0


# --- steps, blocks, gaps --------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-50.0, 50.0), st.floats(5e-4, 2e-3), st.booleans()),
                min_size=1, max_size=40))
def test_run_is_step_at_bit_for_bit_and_restore_replays(samples: list[tuple[float, float, float, bool]]) -> None:
    obs = LinkObserver("link", _design(), H)
    obs.reset((0.01, 0.0, 0.011, 0.0))
    snap = obs.snapshot()
    steps = [obs.step_at(tm, a, 0.0, h, h) if m else obs.predict(a, 0.0, h, h) for tm, a, h, m in samples]
    obs.restore(snap)
    again = [obs.step_at(tm, a, 0.0, h, h) if m else obs.predict(a, 0.0, h, h) for tm, a, h, m in samples]
    assert steps == again
    measured = [s for s in samples if s[3]]
    if measured:
        obs.restore(snap)
        one = [obs.step_at(tm, a, 0.0, h, h) for tm, a, h, _ in measured]
        obs.restore(snap)
        block = obs.run(np.array([s[0] for s in measured]), np.array([s[1] for s in measured]),
                        np.zeros(len(measured)), np.array([s[2] for s in measured]))
        assert [(e.theta_l, e.omega_l, e.theta_m, e.omega_m) for e in one] == [tuple(r) for r in block]


def test_a_gap_predicts_the_motor_and_pauses_the_fit() -> None:
    obs = LinkObserver("link", _design(), H)
    obs.reset((0.0, 0.0, 0.0, 0.0))
    obs.step(1e-3, 0.0, 0.0)
    obs.step(2e-3, 0.0, 0.0)  # ωm = 1 rad/s
    est = obs.predict(0.0, 0.0, H, H)
    assert est.theta_m == pytest.approx(3e-3, rel=1e-12)
    assert est.omega_m == pytest.approx(1.0, rel=1e-12)
    ratio = obs.ratio
    for i in range(150):  # within 1/f_lo = 0.2 s: the fit takes no sample
        obs.step(3e-3 + i * 1e-3, 5.0 * math.sin(i * 0.3), 0.0)
    assert obs.ratio == ratio


# --- the design refuses ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("change", "kw", "words"), [
    ({"J_l": 0.0}, {}, "J_l > 0 and k1 > 0"),
    ({"k1": -1.0}, {}, "J_l > 0 and k1 > 0"),
    ({"k2": -1e9}, {}, "deflection is not unique"),
    ({"mgl": 1e4}, {}, "deflection is not unique"),
    ({}, {"band": (5.0, 60.0)}, "above rate/20 = 50 Hz"),
    ({}, {"band": (20.0, 30.0)}, "f_lo <= f_hi/2"),
    ({}, {"memory": 0.2}, "below 2/f_lo = 0.4 s"),
    ({}, {"uncertainty": 0.0}, "uncertainty of J_l/k1 must be > 0"),
])
def test_design_refuses_naming_the_condition(change: dict[str, float], kw: dict[str, object], words: str) -> None:
    with pytest.raises(ObserverDesignError, match="link observer design") as info:
        _design(dataclasses.replace(SOFT, **change), **kw)  # type: ignore[arg-type]
    assert words in str(info.value)
    assert "\n" not in str(info.value)


def test_make_observer_does_not_build_link_without_its_design() -> None:
    with pytest.raises(ConfigError, match="design_link"):
        make_observer(ObserverKind.LINK, SOFT, (1.0, 1.0, 1.0, 1.0), H)


# --- integrated ----------------------------------------------------------------------------------------------


def test_integrated_reproduces_the_load_encoder() -> None:
    """L1 = L2 = 0: fed the load encoder's second difference, the link side is its exact inverse: θ̂l is the
    encoder (to rounding), whatever the motor side does; the motor gains are the configured ones."""
    assert kind_gain(ObserverKind.INTEGRATED, (1.0, 2.0, 3.0, 4.0)) == (0.0, 0.0, 3.0, 4.0)
    assert kind_gain(ObserverKind.PROPOSED, (1.0, 2.0, 3.0, 4.0)) == (1.0, 2.0, 3.0, 4.0)
    obs = make_observer(ObserverKind.INTEGRATED, SOFT, (332.71, 3285.0, 735.49, 5.0081e5), H)
    rng = np.random.default_rng(7)
    t = np.arange(3000) * H
    theta_l = np.round((0.2 * np.sin(np.pi * t) + 1e-4 * rng.standard_normal(t.size)) * 2**23 / (2 * np.pi))
    theta_l *= 2 * np.pi / 2**23
    theta_m = theta_l + 1e-3 * np.sin(40 * t)
    sd = SecondDifference(H)
    sd.at(float(theta_l[0]), H)
    obs.reset((float(theta_l[0]), 0.0, float(theta_m[0]), 0.0))
    est = [obs.step(float(theta_m[k]), sd.at(float(theta_l[k]), H)[0], 0.0).theta_l for k in range(1, t.size)]
    np.testing.assert_allclose(est, theta_l[1:], rtol=0, atol=1e-12)


# --- a lockstep run of the accelerometer configuration --------------------------------------------------------


def test_accelerometer_run_replays_bit_for_bit_and_link_beats_rigid(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config",
                           str(ROOT / "configs/accelerometer_soft.yaml"), "--emulate", "--lockstep", "--duration", "3",
                           "--log", str(log)], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "torque at the controller's limit in 0.0 % of cycles" in proc.stdout
    assert "integrated: y2 integrated twice" in proc.stdout
    res = replay(log, truth=log.with_name("run.truth.mcap"))
    for name in ("link", "integrated", "proposed"):
        assert res.identity[name].mismatched == 0 and res.identity[name].compared == 3000, name
    truth = res.scores.vs_truth
    assert truth["rigid"].rmse / truth["link"].rmse > 15.0  # 3 s: the fit has had 2 s (bench/soft.py: 10 s)
    assert truth["proposed"].rmse < truth["rigid"].rmse


def test_observer_link_config_keys(tmp_path: Path) -> None:
    cfg = load_config(ROOT / "configs/accelerometer_soft.yaml")
    assert cfg.observer.link.uncertainty == pytest.approx(0.2)
    assert cfg.observer.link.band_low == 5.0 and cfg.observer.link.band_high == 30.0
    assert cfg.observer.link.memory == 5.0
    text = (ROOT / "configs/accelerometer_soft.yaml").read_text().replace("band_low: 5 Hz", "band_low: 20 Hz")
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=r"observer\.link\.band_low.*at most half of band_high"):
        load_config(bad)


def test_a_refused_design_stops_hil_run_before_anything_is_written(tmp_path: Path) -> None:
    """--rate 500 puts the 30 Hz band's edge above rate/20: one line naming it, exit 1 (an infeasible design), and
    neither the run log nor the emulator's truth log exists."""
    log = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--config",
                           str(ROOT / "configs/accelerometer_soft.yaml"), "--emulate", "--lockstep", "--duration", "1",
                           "--rate", "500", "--log", str(log)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        "hil run: link observer design: tracking band's upper edge 30 Hz above rate/20 = 25 Hz (the interval-mean "
        "integration's error (w*h)^2/12 would exceed 0.8 %)"]
    assert list(tmp_path.iterdir()) == []
