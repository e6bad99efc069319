"""hil identify's parts against independent references: the multisine's RMS and crest factor, the FRF estimator
against scipy's exact zero-order-hold discretisation, the friction fit against the scalar friction of the model,
the record simulation against a scipy Radau integration, the grey-box fit recovering a known plant, the cluster
sandwich against its closed form, the identifiability verdicts on Table 1, and the configuration's new keys."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.signal import cont2discrete

from hil.config import PLANT_KEYS, differing_keys, emulated_plant, load_config, parse_config, with_plant_file
from hil.identify import greybox
from hil.identify.design import ExperimentKind, design, frf_lines, schroeder_multisine
from hil.identify.frf import analytic, estimate, features
from hil.identify.friction import FrictionMap, fit_friction, friction_curve
from hil.identify.identifiability import structural
from hil.identify.pipeline import HORIZON_EFOLDS, VALIDATION_SEGMENT, validation_horizon
from hil.identify.record import Record
from hil.identify.stats import cluster_covariance
from observer.errors import ConfigError
from observer.model import friction, friction_slope, plant_rhs
from sim_plant.plant import Plant
from sim_plant.simulate import simulate_segments

ROOT = Path(__file__).resolve().parents[1]
SOFT = load_config(ROOT / "configs" / "soft_shaft.yaml")
TABLE1 = load_config(ROOT / "configs" / "paper.yaml")


def _doc(path: Path) -> dict:
    import yaml

    return yaml.safe_load(path.read_text(encoding="utf-8"))


# ------------------------------------------------------------------ configuration


def test_emulator_plant_overrides_only_the_emulated_plant() -> None:
    doc = _doc(ROOT / "configs" / "soft_shaft.yaml")
    doc["emulator"]["plant"] = {"k1": "400 N*m/rad", "f_c": "1.2 N*m", "mu_k": 0.4}
    doc["emulator"]["torque_noise"] = "0.01 N*m"
    cfg = parse_config(doc, "x.yaml")
    assert cfg.plant == SOFT.plant  # the observers' model is plant:
    emu = emulated_plant(cfg)
    assert (emu.k1, emu.f_c, emu.mu_k, emu.J_m) == (400.0, 1.2, 0.4, SOFT.plant.J_m)
    assert differing_keys(cfg.plant, emu) == ("k1", "f_c", "mu_k")
    assert cfg.emulator.torque_noise == 0.01


@pytest.mark.parametrize(("plant", "message"), [
    ({"k4": "1 N*m/rad"}, "x.yaml: emulator.plant.k4: unknown plant key"),
    ({"k1": "1 N*m"}, "x.yaml: emulator.plant.k1: unit of '1 N*m' is a torque, expected a stiffness"),
    ({"mu_k": 1.5}, "x.yaml: emulator.plant.mu_k: must be in (0, 1), got 1.5"),
    ({"J_m": "0 kg*m^2"}, "x.yaml: emulator.plant.J_m: must be > 0, got '0 kg*m^2'"),
])
def test_emulator_plant_bad_input_is_one_line(plant: dict, message: str) -> None:
    doc = _doc(ROOT / "configs" / "soft_shaft.yaml")
    doc["emulator"]["plant"] = plant
    with pytest.raises(ConfigError) as exc:
        parse_config(doc, "x.yaml")
    assert str(exc.value) == message


def test_plant_file_merges_over_the_config_and_keeps_the_emulated_plant(tmp_path: Path) -> None:
    f = tmp_path / "identified.yaml"
    f.write_text("# a comment\nplant:\n  k1: 450.5 N*m/rad   # 95 %: ...\n  f_c: 1.4 N*m\n", encoding="utf-8")
    cfg = with_plant_file(SOFT, f)
    assert (cfg.plant.k1, cfg.plant.f_c, cfg.plant.J_m) == (450.5, 1.4, SOFT.plant.J_m)
    assert emulated_plant(cfg) == SOFT.plant  # what the emulator simulates does not move with the model
    assert cfg.plant_file is not None and dict(cfg.plant_file.keys) == {"k1": 450.5, "f_c": 1.4}
    f.write_text("plant: {}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"identified\.yaml: plant: sets no key"):
        with_plant_file(SOFT, f)
    f.write_text("plant:\n  k1: 450 N*m\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"identified.yaml: plant.k1: unit of '450 N\*m' is a torque"):
        with_plant_file(SOFT, f)


def test_identify_section_bad_input() -> None:
    doc = _doc(ROOT / "configs" / "soft_shaft.yaml")
    doc["identify"] = {"torque_limit": "20 N*m"}
    with pytest.raises(ConfigError, match=r"identify\.torque_limit: 20 N\*m exceeds controller\.torque_limit"):
        parse_config(doc, "x.yaml")
    doc["identify"] = {"frf": {"resolution": "0.3 Hz"}}
    with pytest.raises(ConfigError, match=r"identify\.frf\.resolution: the multisine's period"):
        parse_config(doc, "x.yaml")
    doc["identify"] = {"window": "2 rad"}
    with pytest.raises(ConfigError, match=r"identify\.window: 2 rad leaves no plateau"):
        design(parse_config(doc, "x.yaml"), ExperimentKind.FRICTION)


# ------------------------------------------------------------------ designs


def test_schroeder_multisine_rms_lines_and_crest() -> None:
    lines, period = frf_lines(SOFT)
    one = schroeder_multisine(lines, period, 0.5, 1e-3)
    assert math.isclose(float(np.sqrt(np.mean(one**2))), 0.5, rel_tol=1e-12)
    spec = np.abs(np.fft.rfft(one)) / period * 2
    on = np.rint(lines * period * 1e-3).astype(int)
    assert np.allclose(spec[on], 0.5 * math.sqrt(2 / lines.shape[0]), rtol=1e-9)
    off = np.setdiff1d(np.arange(spec.shape[0]), on)
    assert spec[off].max() < 1e-12
    assert np.abs(one).max() / 0.5 < 2.0  # Schroeder phases: a crest factor near √2·… (random phases: ~3–4)


def test_friction_design_returns_to_its_start_inside_the_window() -> None:
    d = design(SOFT, ExperimentKind.FRICTION)
    assert abs(d.reference[-1]) < 1e-9
    assert np.abs(d.reference).max() <= 0.8 * SOFT.identify.window + 1e-9
    speeds = np.array([p.speed for p in d.plateaus])
    assert np.allclose(speeds[0::2], -speeds[1::2])
    v = np.diff(d.reference) / d.dt
    for p in d.plateaus:  # on the averaging window the reference moves at the plateau's speed
        assert np.allclose(v[p.start:p.stop - 1], p.speed, rtol=1e-9)


# ------------------------------------------------------------------ friction


@settings(max_examples=50, deadline=None)
@given(st.floats(0.1, 3.0), st.floats(0.0, 0.05), st.floats(0.05, 0.95), st.floats(0.5, 20.0), st.floats(0.0, 3.0),
       st.floats(-40.0, 40.0))
def test_friction_curve_is_the_models_friction(fc: float, fv: float, mu: float, a: float, b: float, w: float) -> None:
    p = dataclasses.replace(SOFT.plant, f_c=fc, f_v=fv, mu_k=mu, alpha=a, beta=b)
    assert math.isclose(float(friction_curve(p, np.array([w]))[0]), friction(p, w), rel_tol=1e-12, abs_tol=1e-15)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.1, 3.0), st.floats(0.0, 0.05), st.floats(0.05, 0.95), st.floats(0.5, 20.0), st.floats(0.0, 3.0),
       st.floats(-40.0, 40.0))
def test_friction_slope_is_the_curves_derivative(fc: float, fv: float, mu: float, a: float, b: float, w: float) -> None:
    """The model's F_m' (what the validation horizon's λ is made of) against central differences of its F_m."""
    p = dataclasses.replace(SOFT.plant, f_c=fc, f_v=fv, mu_k=mu, alpha=a, beta=b)
    h = 1e-6
    num = (friction(p, w + h) - friction(p, w - h)) / (2 * h)
    assert math.isclose(friction_slope(p, w), num, rel_tol=1e-5, abs_tol=1e-6 * (fc * a + 1))


def test_validation_horizon_is_efolds_of_the_open_loop_divergence() -> None:
    p = SOFT.plant  # Stribeck: the slope is most negative, −0.1815 N m s/rad, at ±1.763 rad/s
    n = 2001
    through = np.concatenate([[0.0], np.cumsum(np.linspace(-3.0, 3.0, n - 1)) * 1e-3])
    rec = Record(ExperimentKind.VALIDATION, "synthetic", 1e-3, 0, through, through, np.zeros(n), np.ones(n, dtype=bool),
                 1 << 23)
    horizon, lam = validation_horizon(p, rec)
    assert lam == pytest.approx(0.18150 / (p.J_m + p.J_l), rel=1e-3)
    assert horizon == pytest.approx(HORIZON_EFOLDS / lam)
    fast = 15.0 * np.arange(n) * 1e-3  # friction rises with speed there: the open loop does not diverge
    horizon, lam = validation_horizon(p, dataclasses.replace(rec, theta_m=fast, theta_l=fast))
    assert lam == 0.0 and horizon == VALIDATION_SEGMENT


def test_friction_fit_recovers_the_parameters_from_a_noisy_map() -> None:
    truth = SOFT.plant
    rng = np.random.default_rng(3)
    speed = np.concatenate([s * np.geomspace(0.02, 30, 14) for s in (1, -1)])
    se = np.full(speed.shape, 2e-3)
    torque = np.array([friction(truth, w) for w in speed]) + rng.normal(0, 2e-3, speed.shape)
    fmap = FrictionMap(speed, torque, se, np.zeros_like(speed), tuple(np.array([w]) for w in speed),
                       np.zeros(speed.shape, dtype=bool))
    prior = dataclasses.replace(truth, f_c=1.0, f_v=0.009, mu_k=0.35, alpha=7.0, beta=0.7)
    fit = fit_friction(fmap, prior, 3)
    for e in fit.estimates:
        assert abs(e.value - getattr(truth, e.name)) < 4 * e.se + 1e-12, e
    assert abs(fit.value("f_c") / truth.f_c - 1) < 0.005


# ------------------------------------------------------------------ FRF


def _linear_record(p, d, dt: float) -> Record:  # type: ignore[no-untyped-def]
    """The linear two-mass plant's exact ZOH response (scipy) to the design's feed-forward, as a record."""
    a = np.array([[0, 1, 0, 0], [-p.k1 / p.J_l, -p.D / p.J_l, p.k1 / p.J_l, p.D / p.J_l], [0, 0, 0, 1],
                  [p.k1 / p.J_m, p.D / p.J_m, -p.k1 / p.J_m, -p.D / p.J_m]])
    b = np.array([[0], [0], [0], [1 / p.J_m]])
    ad, bd, *_ = cont2discrete((a, b, np.eye(4), np.zeros((4, 1))), dt, "zoh")
    n = d.feedforward.shape[0]
    u = np.concatenate([[0.0], d.feedforward[:-1]])  # applied one period after the command, as on the rig
    x = np.zeros(4)
    th_l, th_m = np.empty(n), np.empty(n)
    for k in range(n):
        th_l[k], th_m[k] = x[0], x[2]
        x = ad @ x + bd[:, 0] * u[k]
    return Record(ExperimentKind.FRF, "synthetic", dt, 0, th_m, th_l, u, np.ones(n, dtype=bool), 1 << 23)


def test_frf_estimate_is_the_exact_discrete_response_and_its_features_the_analytic_ones() -> None:
    p = dataclasses.replace(SOFT.plant, D=0.2, k2=0.0)  # a linear shaft whose transients settle within a leg
    d = design(SOFT, ExperimentKind.FRF)
    rec = _linear_record(p, d, 1e-3)
    fr = estimate(rec, d)
    a = np.array([[0, 1, 0, 0], [-p.k1 / p.J_l, -p.D / p.J_l, p.k1 / p.J_l, p.D / p.J_l], [0, 0, 0, 1],
                  [p.k1 / p.J_m, p.D / p.J_m, -p.k1 / p.J_m, -p.D / p.J_m]])
    ad, bd, *_ = cont2discrete((a, np.array([[0], [0], [0], [1 / p.J_m]]), np.eye(4), np.zeros((4, 1))), 1e-3, "zoh")
    z = np.exp(2j * np.pi * fr.f * 1e-3)
    exact = np.array([np.linalg.solve(zz * np.eye(4) - ad, bd)[:, 0] for zz in z])
    assert np.allclose(fr.motor, exact[:, 2], rtol=2e-3)
    assert np.allclose(fr.load, exact[:, 0], rtol=2e-3, atol=1e-12)
    assert fr.coherence_motor.min() > 0.999
    ft = features(fr)
    f_a, f_r = analytic(p)
    assert ft.anti_resonance is not None and ft.resonance is not None
    assert abs(ft.anti_resonance / f_a - 1) < 5e-3 and abs(ft.resonance / f_r - 1) < 5e-3
    assert abs(ft.j_total / (p.J_m + p.J_l) - 1) < 5e-3


def test_frf_leaves_out_a_period_whose_speed_left_the_drifts_side() -> None:
    p = dataclasses.replace(SOFT.plant, D=0.2, k2=0.0)
    d = design(SOFT, ExperimentKind.FRF)
    rec = _linear_record(p, d, 1e-3)
    clean = estimate(rec, d)
    assert clean.periods == len(d.windows) and clean.dropped == ()
    # a friction-induced vibration in the fourth leg: its speed swings by ±20 rad/s at 130 Hz around the drift
    w = d.windows[3]
    t = np.arange(d.period + 1) * 1e-3
    th = rec.theta_m.copy()
    th[w:w + d.period + 1] += 20.0 / (2 * np.pi * 130.0) * np.sin(2 * np.pi * 130.0 * t)
    fr = estimate(dataclasses.replace(rec, theta_m=th), d)
    assert fr.dropped == (3,) and fr.periods == len(d.windows) - 1
    assert np.allclose(fr.motor, clean.motor, rtol=2e-3)
    assert fr.coherence_motor.min() > 0.999
    for i in range(len(d.windows)):  # every leg vibrating: one line, naming the cause and the keys
        th[d.windows[i]:d.windows[i] + d.period + 1] += 20.0 / (2 * np.pi * 130.0) * np.sin(2 * np.pi * 130.0 * t)
    with pytest.raises(ConfigError, match=r"left the drift's side of zero in \d+ of the 8 .*identify\.frf\.drift"):
        estimate(dataclasses.replace(rec, theta_m=th), d)


# ------------------------------------------------------------------ simulation and grey-box fit


def test_segment_simulation_against_radau() -> None:
    p = SOFT.plant
    dt, n = 1e-3, 200
    tau = np.sin(np.arange(n) * 0.05) * 2.0 + 0.5
    x0 = np.array([[0.01, 0.3, 0.012, 0.2]])
    out, failed = simulate_segments(p, np.array([0]), np.array([n]), x0, tau, np.zeros(n), dt)
    assert failed == 0
    x = x0[0].copy()
    for k in range(n):
        sol = solve_ivp(lambda _t, y, u=tau[k]: plant_rhs(p, y, u, 0.0), (0, dt), x, method="Radau", rtol=1e-11,
                        atol=1e-13)
        x = sol.y[:, -1]
        assert abs(out[k + 1, 0] - x[0]) < 2e-8 and abs(out[k + 1, 1] - x[2]) < 2e-8


def _plant_record(p, n: int, seed: int) -> Record:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    dt, q = 1e-3, 2 * np.pi / (1 << 23)
    tau = np.repeat(rng.normal(0.0, 1.0, n // 20 + 1), 20)[:n] + 2.0 * np.sin(np.arange(n) * 0.013)
    plant = Plant(p)
    th_l, th_m = np.empty(n), np.empty(n)
    for k in range(n):
        s = plant.state
        th_l[k], th_m[k] = np.round(s[0] / q) * q, np.round(s[2] / q) * q
        plant.advance(dt, tau[k], 0.0)
    return Record(ExperimentKind.FRF, "synthetic", dt, 0, th_m, th_l, tau, np.ones(n, dtype=bool), 1 << 23)


def test_greybox_fit_recovers_a_known_plant_from_30_percent_off() -> None:
    truth = SOFT.plant
    rec = _plant_record(truth, 3000, 1)
    seg = greybox.segments([rec], 0.02)
    start = dataclasses.replace(truth, J_m=truth.J_m * 1.1, J_l=truth.J_l * 0.9, D=truth.D * 1.3, k1=truth.k1 * 0.93)
    fit = greybox.fit(seg, start, ("J_m", "J_l", "D", "k1"), 1)
    assert fit.converged and fit.rms_counts < 1.0  # rounding alone: 0.29 counts RMS
    for e in fit.estimates:
        assert abs(e.value / getattr(truth, e.name) - 1) < 2e-3, e
        assert abs(e.value - getattr(truth, e.name)) < 4 * e.se + 1e-3 * abs(e.value), e


def test_cluster_covariance_is_the_sandwich() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 2))
    r = rng.normal(size=60)
    groups = np.arange(60).reshape(12, 5)
    scores = np.array([x[g].T @ r[g] for g in groups])
    v = cluster_covariance(x.T @ x, scores)
    inv = np.linalg.inv(x.T @ x)
    meat = sum(np.outer(x[g].T @ r[g], x[g].T @ r[g]) for g in groups)
    assert np.allclose(v, 12 / 11 * inv @ meat @ inv, rtol=1e-12)


# ------------------------------------------------------------------ identifiability


def test_table1_stiffness_is_named_not_determined_with_numbers() -> None:
    p = TABLE1.plant
    rec = _plant_record(p, 2000, 2)
    verdicts = {v.name: v for v in structural([rec], p, None, 1000.0)}
    assert not verdicts["k1"].determined
    assert "the resonance (8.6 kHz, the configured model's: the FRF has none below Nyquist) is above Nyquist (500 Hz)" \
        in verdicts["k1"].reason
    assert not verdicts["D"].determined and "D/k1 = 0.4 ms against a period of 1 ms" in verdicts["D"].reason
    assert not verdicts["J_m/J_l"].determined
    assert "counts: k1 is known to ±" in verdicts["k1"].reason
    assert not verdicts["k2"].determined and "of the shaft torque" in verdicts["k2"].reason
    assert not verdicts["theta_B"].determined


def test_plant_keys_cover_the_dataclass() -> None:
    assert set(PLANT_KEYS) == {f.name for f in dataclasses.fields(SOFT.plant)}
