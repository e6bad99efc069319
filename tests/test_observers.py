"""Fixed-rate observers (issue 2): accuracy against the stored Radau reference runs, contraction, determinism.

The reference runs (tests/data/*.npz) come from ``tests/data/make_reference.py``: Table 1 (J_l = J_m) under the
PID kp 20, ki 50, kd 0.5, ±10 N m tracking 1 rad at 0.5 Hz, torque held per period, scipy Radau rtol 1e-10.
The suite re-integrates a random sample of stored periods independently (tighter tolerance), so the stored data
is checked on every run, and then runs the observers on it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.units import TWO_PI, UNITS
from hil.config import load_config
from observer import model
from observer.discrete import Estimate, ImplicitObserver, ObserverKind, make_observer
from observer.discrete.numpy_ref import NumpyObserver
from observer.errors import ConfigError
from observer.kinds import PAPER_KINDS
from observer.params import PlantParams
from tests.data.make_reference import (
    Stored,
    file_name,
    format_table,
    load,
    observer_table,
    quantise,
    run_observer,
    second_difference,
)
from tests.reference import Pid, radau_step

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper.yaml"
RATES = (500.0, 1000.0, 10000.0)


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def runs() -> dict[float, Stored]:
    for rate in RATES:
        assert file_name(rate).exists(), f"{file_name(rate)} missing: run tests/data/make_reference.py"
    return {rate: load(rate) for rate in RATES}


@pytest.fixture(scope="module")
def table_1khz(cfg, runs):  # type: ignore[no-untyped-def]
    rows = observer_table(runs[1000.0], cfg.plant, cfg.observer.gain)
    print("\nlink-position RMSE after the first second, 1 kHz (Table 1, J_l = J_m):")
    print(format_table(rows, runs[1000.0].resolution))
    return {(r.encoder, r.metric): r.rmse for r in rows}


# --- the stored reference data is what it claims to be ------------------------------------------------------


def test_stored_runs_match_the_configuration(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    p = cfg.plant
    expected = [p.J_m, p.J_l, p.D, p.k1, p.k2, p.theta_B, p.f_v, p.f_c, p.mu_k, p.alpha, p.beta, p.mgl]
    for rate, run in runs.items():
        np.testing.assert_array_equal(run.plant, expected)
        assert run.resolution == 1 << 23 and run.rtol <= 1e-9
        assert run.x.shape == (len(run.tau) + 1, 4) and np.all(run.x[0] == 0.0), rate


def test_stored_torque_is_the_pid_on_the_quantised_motor_encoder(runs) -> None:  # type: ignore[no-untyped-def]
    for rate, run in runs.items():
        dt = 1.0 / rate
        pid = Pid()
        th_m = quantise(run.x[:-1, 2], run.resolution)
        ref = np.sin(TWO_PI * 0.5 * np.arange(len(run.tau)) * dt)
        tau = np.array([pid(float(r - t), dt) for r, t in zip(ref, th_m, strict=True)])
        np.testing.assert_array_equal(tau, run.tau)
        assert np.max(np.abs(run.tau)) <= 10.0


def test_stored_periods_reintegrate(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    """A random sample of stored periods, re-integrated from the stored state and torque at rtol 1e-12."""
    rng = np.random.default_rng(20261213)
    for rate, count in ((1000.0, 4), (500.0, 2), (10000.0, 2)):
        run = runs[rate]
        for k in rng.choice(len(run.tau), size=count, replace=False):
            x1 = radau_step(cfg.plant, run.x[k], 1.0 / rate, float(run.tau[k]), 0.0, rtol=1e-12, atol=1e-16)
            stored = run.x[k + 1]
            # positions to 1e-10 rad, the shaft deflection (what the observers feel) to 1e-12 rad
            assert np.max(np.abs(x1[[0, 2]] - stored[[0, 2]])) < 1e-10, (rate, k, x1 - stored)
            assert abs((x1[2] - x1[0]) - (stored[2] - stored[0])) < 1e-12, (rate, k)
            assert np.max(np.abs(x1[[1, 3]] - stored[[1, 3]])) < 1e-7, (rate, k, x1 - stored)


# --- accuracy at 1 kHz: the table --------------------------------------------------------------------


def test_unquantised_row(table_1khz) -> None:  # type: ignore[no-untyped-def]
    r = table_1khz[("unquantised", "true")]
    assert r["proposed"] <= 2e-9
    assert r["proposed"] <= r["rigid"] / 3.0
    assert r["conventional"] / r["proposed"] >= 100.0


def test_quantised_row_vs_load_encoder(table_1khz) -> None:  # type: ignore[no-untyped-def]
    r = table_1khz[("2^23 counts/rev", "load encoder")]
    assert r["proposed"] < r["rigid"]
    assert r["conventional"] / r["proposed"] >= 10.0


def test_quantised_row_vs_true(table_1khz) -> None:  # type: ignore[no-untyped-def]
    r = table_1khz[("2^23 counts/rev", "true")]
    assert r["proposed"] <= 1.05 * r["rigid"]
    assert r["conventional"] / r["proposed"] >= 3.0


def test_luenberger_is_between(table_1khz) -> None:  # type: ignore[no-untyped-def]
    """The linear observer misses the friction too: it is close to the conventional one, far from proposed."""
    r = table_1khz[("unquantised", "true")]
    assert r["luenberger"] > 100.0 * r["proposed"]


@pytest.mark.parametrize("rate", [500.0, 10000.0])
def test_other_rates_stay_stable_and_accurate(cfg, runs, rate: float) -> None:  # type: ignore[no-untyped-def]
    run = runs[rate]
    dt = 1.0 / rate
    th_l = run.x[:, 0]
    k0 = int(0.5 * rate)
    acc = second_difference(th_l, dt)
    out = {}
    for kind in (ObserverKind.PROPOSED, ObserverKind.CONVENTIONAL, ObserverKind.LUENBERGER):
        est = run_observer(make_observer(kind, cfg.plant, cfg.observer.gain, dt), run.x[:, 2], acc, run.tau,
                           run.x[0])
        assert np.all(np.isfinite(est))
        err = est[:, 0] - th_l
        out[kind.name.lower()] = (float(np.sqrt(np.mean(err[k0:] ** 2))), float(np.max(np.abs(err))))
    print(f"\n{rate:g} Hz, unquantised, RMSE after 0.5 s / max |error| [rad]: {out}")
    assert out["proposed"][1] < 1e-7  # bounded over the whole run, start-up included
    assert out["proposed"][0] < 5e-9  # seen: 1.7e-9 at 500 Hz
    assert out["conventional"][0] / out["proposed"][0] > 100.0
    assert out["conventional"][1] < 5e-6


# --- the discrete error map contracts --------------------------------------------------------------------------


def _error_map(obs: ImplicitObserver, x: tuple[float, ...], u: tuple[float, float, float]) -> np.ndarray:
    """∂x_k/∂x_{k−1} of one step at fixed inputs, by central differences."""
    scale = (1e-7, 1e-5, 1e-7, 1e-5)
    cols = []
    for j in range(4):
        out = []
        for sgn in (1.0, -1.0):
            xp = list(x)
            xp[j] += sgn * scale[j]
            obs.set_state(xp)
            obs.step(*u)
            out.append(np.array(obs.state))
        cols.append((out[0] - out[1]) / (2.0 * scale[j]))
    return np.array(cols).T


def _psi_slope_min_speed(p: PlantParams) -> float:
    w = np.linspace(0.0, 5.0, 50001)
    return float(w[np.argmin([model.friction_slope(p, float(v)) for v in w])])


@pytest.mark.parametrize("rate", RATES)
def test_error_map_contracts_at_the_vertices(cfg, rate: float) -> None:  # type: ignore[no-untyped-def]
    """ρ(∂x_k/∂x_{k−1}) < 1 where φ' ∈ {0, 3k2θB²} and ψ' ∈ {ψ'min, ψ'max}; explicit Euler is far outside."""
    p = cfg.plant
    h = 1.0 / rate
    obs = make_observer(ObserverKind.PROPOSED, p, cfg.observer.gain, h)
    assert isinstance(obs, ImplicitObserver)
    w_min = _psi_slope_min_speed(p)
    a, _, c, _ = model.system_matrices(p)
    l_vec = np.array(cfg.observer.gain).reshape(4, 1)
    radii = []
    for delta in (0.0, 2.0 * p.theta_B):
        for w in (0.0, w_min):  # ψ' = max at ω = 0 (≈ 7.506), min at w_min (≈ −0.18)
            tau = model.stiffness(p, delta) + model.friction(p, w)  # the motor holds the vertex over the step
            x = (0.0, w, delta, w)
            m = _error_map(obs, x, (delta + h * w, 0.0, tau))
            radii.append(max(abs(np.linalg.eigvals(m))))
            slopes = np.zeros((4, 4))
            slopes[3, 0] = model.phi_slope(p, delta) / p.J_m
            slopes[3, 2] = -model.phi_slope(p, delta) / p.J_m
            slopes[3, 3] = -model.friction_slope(p, w) / p.J_m
            euler = np.eye(4) + h * (a + slopes - l_vec @ c)
            assert max(abs(np.linalg.eigvals(euler))) > 10.0  # forward Euler diverges at every rate here
    print(f"\n{rate:g} Hz: spectral radius of the error map at the 4 vertices {radii}")
    assert max(radii) < 1.0


@pytest.mark.parametrize("rate", RATES)
def test_discrete_modes_follow_the_continuous_ones(cfg, rate: float) -> None:  # type: ignore[no-untyped-def]
    """At a linear point (δ = 0, ω = 3 rad/s) the slow discrete modes are exp(λh) of eig(A + ΔA − LC)."""
    p = cfg.plant
    h = 1.0 / rate
    obs = make_observer(ObserverKind.PROPOSED, p, cfg.observer.gain, h)
    assert isinstance(obs, ImplicitObserver)
    w = 3.0
    m = _error_map(obs, (0.0, w, 0.0, w), (h * w, 0.0, model.friction(p, w)))
    a, _, c, _ = model.system_matrices(p)
    a[3, 3] -= model.friction_slope(p, w) / p.J_m
    lam = np.sort(np.real(np.linalg.eigvals(a - np.array(cfg.observer.gain).reshape(4, 1) @ c)))[::-1]
    mu = np.sort(np.abs(np.linalg.eigvals(m)))[::-1]
    rates_d = -np.log(mu[:2]) / h
    print(f"\n{rate:g} Hz: continuous {lam[:3]}, discrete -ln|mu|/h {rates_d}, |mu| {mu}")
    assert abs(rates_d[0] / lam[0] + 1.0) < 0.02  # the slowest mode, ≈ −0.935 s⁻¹ for Table 2's L
    assert max(mu) < 1.0


def test_error_map_contracts_along_the_trajectory(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    run = runs[1000.0]
    h = 1e-3
    obs = make_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, h)
    assert isinstance(obs, ImplicitObserver)
    acc = second_difference(run.x[:, 0], h)
    obs.reset(list(run.x[0]))
    worst = 0.0
    for k in range(1, len(run.tau) + 1):
        u = (float(run.x[k, 2]), float(acc[k - 1]), float(run.tau[k - 1]))
        if k % 250 == 0:
            x = obs.state
            worst = max(worst, max(abs(np.linalg.eigvals(_error_map(obs, x, u)))))
            obs.set_state(x)
        obs.step(*u)
    print(f"\nlargest spectral radius along the 1 kHz trajectory: {worst}")
    assert worst < 1.0


def test_converges_from_a_wrong_start(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    """A 1 mrad, 0.1 rad/s initial error decays with the slowest mode (≈ 1.07 s): < 2 % of it after 5 s."""
    run = runs[1000.0]
    h = 1e-3
    acc = second_difference(run.x[:, 0], h)
    x0 = run.x[0] + np.array([1e-3, 0.1, 0.0, 0.0])
    est = run_observer(make_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, h), run.x[:, 2], acc,
                       run.tau, x0)
    err = np.abs(est[:, 0] - run.x[:, 0])
    assert err[5000] < 0.02 * 1e-3 + 1e-8 and np.all(np.isfinite(est))


# --- one implementation, deterministic -------------------------------------------------------------------------


def test_numpy_version_agrees(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    run = runs[1000.0]
    h = 1e-3
    n = 800
    acc = second_difference(run.x[: n + 1, 0], h)
    fast = run_observer(make_observer(ObserverKind.PROPOSED, cfg.plant, cfg.observer.gain, h), run.x[: n + 1, 2],
                        acc, run.tau, run.x[0])
    slow = run_observer(NumpyObserver(cfg.plant, cfg.observer.gain, h), run.x[: n + 1, 2], acc, run.tau, run.x[0])
    np.testing.assert_allclose(fast[:, [0, 2]], slow[:, [0, 2]], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast[:, [1, 3]], slow[:, [1, 3]], rtol=0, atol=1e-8)


def test_bit_identical_replay(cfg, runs) -> None:  # type: ignore[no-untyped-def]
    run = runs[1000.0]
    acc = second_difference(run.x[:1001, 0], 1e-3)
    for kind in PAPER_KINDS:
        a, b = (run_observer(make_observer(kind, cfg.plant, cfg.observer.gain, 1e-3), run.x[:1001, 2], acc,
                             run.tau, run.x[0]) for _ in range(2))
        assert np.array_equal(a, b), kind


def test_rigid_baseline(cfg) -> None:  # type: ignore[no-untyped-def]
    obs = make_observer(ObserverKind.RIGID, cfg.plant, cfg.observer.gain, 1e-3)
    obs.reset([0.0, 0.0, 0.25, 0.0])
    w = (0.251 - 0.25) / 1e-3
    assert obs.step(0.251, 3.0, 1.0) == Estimate(0.251, w, 0.251, w)
    assert obs.name == "rigid"


def test_names_match_the_configuration(cfg) -> None:  # type: ignore[no-untyped-def]
    assert tuple(make_observer(k, cfg.plant, cfg.observer.gain, 1e-3).name for k in PAPER_KINDS) == \
        cfg.observer.run


@pytest.mark.parametrize("dt, gain", [(0.0, (1.0, 1.0, 1.0, 1.0)), (float("nan"), (1.0, 1.0, 1.0, 1.0)),
                                      (1e-3, (1.0, 1.0, 1.0)), (1e-3, (1.0, float("inf"), 1.0, 1.0))])
def test_bad_input_is_a_config_error(cfg, dt: float, gain: tuple[float, ...]) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match="observer: "):
        make_observer(ObserverKind.PROPOSED, cfg.plant, gain, dt)


# --- laws ------------------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=2, max_size=40), st.sampled_from(RATES))
def test_link_side_is_the_exact_inverse_of_the_second_difference(theta: list[float], rate: float) -> None:
    """With L = 0 the link estimate reproduces any load-encoder sequence from its second differences."""
    p = load_config(CONFIG).plant
    h = 1.0 / rate
    th = np.array(theta)
    acc = second_difference(th, h)
    obs = make_observer(ObserverKind.PROPOSED, p, (0.0, 0.0, 0.0, 0.0), h)
    est = run_observer(obs, np.zeros(len(th)), acc, np.zeros(len(th) - 1), np.array([th[0], 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(est[:, 0], th, rtol=0, atol=1e-11 * len(th) ** 2)


@settings(max_examples=25, deadline=None)
@given(st.floats(-50.0, 50.0), st.sampled_from(PAPER_KINDS))
def test_a_common_angle_offset_shifts_every_estimate(offset: float, kind: ObserverKind) -> None:
    """Only δ = θm − θl and the speeds enter the model: adding c to every angle adds c to the angle estimates."""
    cfg = load_config(CONFIG)
    run = load(1000.0)
    n = 200
    acc = second_difference(run.x[: n + 1, 0], 1e-3)
    base = run_observer(make_observer(kind, cfg.plant, cfg.observer.gain, 1e-3), run.x[: n + 1, 2], acc, run.tau,
                        run.x[0])
    x0 = run.x[0] + np.array([offset, 0.0, offset, 0.0])
    moved = run_observer(make_observer(kind, cfg.plant, cfg.observer.gain, 1e-3), run.x[: n + 1, 2] + offset, acc,
                         run.tau, x0)
    np.testing.assert_allclose(moved[:, [0, 2]] - offset, base[:, [0, 2]], rtol=0, atol=1e-11 * (1 + abs(offset)))
    np.testing.assert_allclose(moved[:, [1, 3]], base[:, [1, 3]], rtol=0, atol=1e-6 * (1 + abs(offset)))


def test_units_in_the_printed_table() -> None:
    """rad → arcsec and counts come from drivers.units (one conversion)."""
    assert math.isclose(1.0 / UNITS["arcsec"][1], 206264.80624709636)
    assert math.isclose(TWO_PI / (1 << 23), 7.490140565847157e-07)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e4, 1e4), st.floats(-1e-2, 1e-2))
def test_fused_hot_path_functions_match_the_model(w: float, delta: float) -> None:
    """friction_and_slope / phi_and_slope (used by the step) equal the model's separate functions, no overflow."""
    p = load_config(CONFIG).plant
    f, df = model.friction_and_slope(p, w)
    if max(p.alpha, p.beta) * abs(w) < 700:  # math.cosh in model.friction(_slope) overflows beyond |x| ≈ 710
        assert math.isclose(f, model.friction(p, w), rel_tol=1e-12, abs_tol=1e-15)
        assert math.isclose(df, model.friction_slope(p, w), rel_tol=1e-9, abs_tol=1e-12)
    assert math.isfinite(f) and math.isfinite(df)
    g, dg = model.phi_and_slope(p, delta)
    assert math.isclose(g, model.phi(p, delta), rel_tol=1e-12, abs_tol=1e-18)
    assert math.isclose(dg, model.phi_slope(p, delta), rel_tol=1e-12, abs_tol=1e-12)
