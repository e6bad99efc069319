"""The emulator's plant integrator against the independent scipy-Radau reference (tests/reference.py)."""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.config import load_config
from observer.model import friction_slope, gravity_slope, plant_rhs, stiffness_slope
from observer.params import PlantParams
from sim_plant.plant import Plant, PlantError, Tolerance, derivatives, jacobian_rows, rodas4_step
from tests.reference import pid_sine_track, radau_step_deflection

ROOT = Path(__file__).resolve().parents[1]
PAPER = load_config(ROOT / "configs" / "paper.yaml").plant
SOFT = load_config(ROOT / "configs" / "soft_shaft.yaml").plant
CONFIGS = {"paper": PAPER, "soft_shaft": SOFT}

LINK_LIMIT = 1e-9  # rad, per period
DEFLECTION_SHARE = 0.01  # of the peak shaft deflection, per period

finite = st.floats(allow_nan=False, allow_infinity=False)
states = st.tuples(
    st.floats(-10.0, 10.0), st.floats(-20.0, 20.0), st.floats(-1e-3, 1e-3), st.floats(-20.0, 20.0)
).map(lambda s: (s[0], s[1], s[0] + s[2], s[1] + s[3] * 1e-3))  # (θl, ωl, θm = θl + δ, ωm ≈ ωl)


def _period_errors(p: PlantParams, x: np.ndarray, x_next: np.ndarray, dt: float, tau_m: float,
                   tau_l: float = 0.0) -> tuple[float, float]:
    """|Δθl| and |Δδ| between the plant's next state and Radau started from the plant's own state."""
    ref, delta = radau_step_deflection(p, x, dt, tau_m, tau_l)
    return abs(float(x_next[0] - ref[0])), abs(float(x_next[2] - x_next[0]) - delta)


@settings(max_examples=200, deadline=None)
@given(x=states, tau_m=st.floats(-10, 10), tau_l=st.floats(-10, 10), soft=st.booleans(), mgl=st.floats(0, 2))
def test_derivatives_are_observer_plant_rhs(x: tuple[float, float, float, float], tau_m: float, tau_l: float,
                                            soft: bool, mgl: float) -> None:
    p = dataclasses.replace(SOFT if soft else PAPER, mgl=mgl)
    np.testing.assert_allclose(derivatives(p, x, tau_m, tau_l), plant_rhs(p, np.array(x), tau_m, tau_l),
                               rtol=1e-13, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(x=states, soft=st.booleans(), mgl=st.floats(0, 2))
def test_jacobian_rows_match_central_differences(x: tuple[float, float, float, float], soft: bool,
                                                 mgl: float) -> None:
    p = dataclasses.replace(SOFT if soft else PAPER, mgl=mgl)
    j = jacobian_rows(p, x)
    analytic = np.array([[0, 1, 0, 0], j[0:4], [0, 0, 0, 1], j[4:8]])
    numeric = np.zeros((4, 4))
    for i in range(4):
        h = 1e-9 if i in (0, 2) else 1e-7  # angles: stay inside one branch of (3)
        step = [h if j == i else 0.0 for j in range(4)]
        up = (x[0] + step[0], x[1] + step[1], x[2] + step[2], x[3] + step[3])
        dn = (x[0] - step[0], x[1] - step[1], x[2] - step[2], x[3] - step[3])
        numeric[:, i] = (np.subtract(derivatives(p, up, 0.0, 0.0), derivatives(p, dn, 0.0, 0.0))) / (2 * h)
    scale = np.abs(analytic).max(axis=1, keepdims=True)
    assert np.all(np.abs(analytic - numeric) <= 1e-5 * scale + 1e-6)


def test_rodas4_is_fourth_order() -> None:
    """Fixed steps h, h/2, h/4 on the (smooth, oscillating) soft shaft: the error falls by ≈2^4 per halving."""
    x = (0.3, 2.0, 0.3 + 2e-3, 1.5)
    ref, _ = radau_step_deflection(SOFT, np.array(x), 1e-3, 1.0, 0.3)
    errors = []
    for n in (16, 32, 64):
        y = x
        for _ in range(n):
            y, _e = rodas4_step(SOFT, y, 1e-3 / n, 1.0, 0.3)
        errors.append(float(np.abs(np.array(y) - ref).max()))
    orders = [math.log2(errors[0] / errors[1]), math.log2(errors[1] / errors[2])]
    assert all(3.6 < q < 4.5 for q in orders), (errors, orders)


# RODAS4 (Hairer & Wanner 1996, rodas.f) in the u variables, row i = stage i + 1: a_ij and c_ij for j < i.
_RODAS4_A = np.array([
    [1.544, 0, 0, 0],
    [0.9466785280815826, 0.2557011698983284, 0, 0],
    [3.314825187068521, 2.896124015972201, 0.9986419139977817, 0],
    [1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950],
])
_RODAS4_C = np.array([
    [-5.6688, 0, 0, 0, 0],
    [-2.430093356833875, -0.2063599157091915, 0, 0, 0],
    [-0.1073529058151375, -9.594562251023355, -20.47028614809616, 0, 0],
    [7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160, 0],
    [8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054],
])


def _rodas4_reference(p: PlantParams, x: np.ndarray, h: float, tau_m: float, tau_l: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One RODAS4 step written plainly: observer.model's f and J, a dense 4×4 solve per stage, no 2×2 reduction.

    Returns x1, u6 and their rounding scales: Σ|terms| of the final sum, and γh·Σ|terms| of the last stage's
    right-hand side (the cancellation in these sums, not x1 or u6, sets how far two correct codes may differ),
    each plus 1e-9 (u6: 1e-8) of the stages' |M⁻¹|(Σ|terms| + |J||arg|): through the stiff coupling the solve carries one
    component's rounding into another (at x = (1, 0, 1, 0), τ = 0 a velocity of 1e-10 differed by 6e-14).
    """
    d = x[2] - x[0]
    dk = stiffness_slope(p, d)
    jac = np.array([
        [0, 1, 0, 0],
        [-(dk + gravity_slope(p, x[0])) / p.J_l, -p.D / p.J_l, dk / p.J_l, p.D / p.J_l],
        [0, 0, 0, 1],
        [dk / p.J_m, p.D / p.J_m, -dk / p.J_m, -(p.D + friction_slope(p, x[3])) / p.J_m],
    ])
    m = np.eye(4) / (0.25 * h) - jac
    m_inv_abs = np.abs(np.linalg.inv(m))
    u: list[np.ndarray] = []
    mixed: list[np.ndarray] = []
    r_scale = np.zeros(4)
    for i in range(6):
        # stages 5 and 6 are evaluated at the embedded solution and at x1 (stiffly accurate)
        arg = x + sum((_RODAS4_A[min(i, 4) - 1, j] * u[j] for j in range(min(i, 4))), np.zeros(4))
        if i == 5:
            arg = arg + u[4]
        f = plant_rhs(p, arg, tau_m, tau_l)
        terms = [_RODAS4_C[i - 1, j] * u[j] / h for j in range(i)]
        rhs_abs = np.abs(f) + sum((np.abs(t) for t in terms), np.zeros(4))
        r_scale = 0.25 * h * rhs_abs
        # the solve mixes the components: a stiff coupling carries the rounding of one into another
        mixed.append(m_inv_abs @ (rhs_abs + np.abs(jac) @ np.abs(arg)))
        u.append(np.linalg.solve(m, f + sum(terms, np.zeros(4))))
    parts = [x] + [_RODAS4_A[3, j] * u[j] for j in range(4)] + [u[4], u[5]]
    weights = [abs(_RODAS4_A[3, j]) for j in range(4)] + [1.0, 1.0]
    spread = sum((w * q for w, q in zip(weights, mixed, strict=True)), np.zeros(4))
    s_x = sum((np.abs(q) for q in parts), np.zeros(4)) + 1e-9 * spread
    return sum(parts, np.zeros(4)), u[5], s_x, r_scale + 1e-8 * mixed[5]


@settings(max_examples=100, deadline=None)
@given(x=states, tau_m=st.floats(-10, 10), tau_l=st.floats(-10, 10), soft=st.booleans(), mgl=st.floats(0, 2),
       log_h=st.floats(-7.0, -3.0))
def test_compiled_step_matches_plain_rodas4(x: tuple[float, float, float, float], tau_m: float, tau_l: float,
                                           soft: bool, mgl: float, log_h: float) -> None:
    """The compiled, unrolled step (2×2 elimination) equals the plain dense-solve step to rounding.

    Rounding is measured against the sums each result cancels out of (see :func:`_rodas4_reference`): x1 and its
    deflection to 1e-7 of Σ|terms|, u6 to 1e-6 of its stage's γh·Σ|terms| (seen when written, on 3000 random
    cases: ≤ 9e-10 and ≤ 4e-9). A wrong tableau digit or elimination term shows at 1e-4 and more.
    """
    p = dataclasses.replace(SOFT if soft else PAPER, mgl=mgl)
    h = 10.0**log_h
    x1, err = rodas4_step(p, x, h, tau_m, tau_l)
    ref_x1, ref_err, s_x, s_e = _rodas4_reference(p, np.array(x), h, tau_m, tau_l)
    x1a, erra = np.array(x1), np.array(err)
    assert np.all(np.abs(x1a - ref_x1) <= 1e-7 * s_x), (x1a - ref_x1, s_x)
    assert abs((x1a[2] - x1a[0]) - (ref_x1[2] - ref_x1[0])) <= 1e-7 * (s_x[0] + s_x[2])
    assert np.all(np.abs(erra - ref_err) <= 1e-6 * s_e), (erra - ref_err, s_e)
    assert abs((erra[2] - erra[0]) - (ref_err[2] - ref_err[0])) <= 1e-6 * (s_e[0] + s_e[2])


def test_advance_matches_the_stepwise_loop() -> None:
    """advance() is the documented loop over rodas4_step: replaying its sub-step rule in Python from the same
    state gives the same state, counts and first-sub-step memory (two periods, a torque step between them)."""
    tol = Tolerance()
    plant = Plant(PAPER, (0.2, 1.0, 0.2 + 1e-7, 1.0))
    x, h_next, accepted, rejected = plant.state, 0.0, 0, 0
    for tau in (3.0, -2.0):
        plant.advance(1e-3, tau, 0.5)
        done, first = 0.0, True
        h = min(h_next, 1e-3) if h_next > 0.0 else 1e-5
        while True:
            last = h >= (1e-3 - done) * (1.0 - 1e-9)
            if last:
                h = 1e-3 - done
            y, e = rodas4_step(PAPER, x, h, tau, 0.5)
            err = max(abs(e[0]) / (tol.theta + tol.rtol * max(abs(x[0]), abs(y[0]))),
                      abs(e[2]) / (tol.theta + tol.rtol * max(abs(x[2]), abs(y[2]))),
                      abs(e[1]) / (tol.omega + tol.rtol * max(abs(x[1]), abs(y[1]))),
                      abs(e[3]) / (tol.omega + tol.rtol * max(abs(x[3]), abs(y[3]))),
                      abs(e[2] - e[0]) / tol.deflection)
            if err <= 1.0:
                fac = min(5.0, max(0.2, 0.9 * err**-0.25))
                accepted += 1
                if first:
                    h_next, first = h * fac, False
                x = y
                if last:
                    break
                done += h
                h *= fac
            else:
                rejected += 1
                h *= max(0.2, 0.9 * err**-0.25)
                if first:
                    h_next = h
        assert plant.state == x
        assert (plant.steps, plant.rejected) == (accepted, rejected)
        assert plant.snapshot()[1] == h_next
    assert rejected > 0  # the torque steps from a deflected shaft exercise the rejection branch


def _hard_windows(run_x: np.ndarray, n_hard: int) -> tuple[list[int], list[int]]:
    """Periods of the first 50 ms and ±20 ms around each motor velocity reversal before period ``n_hard``."""
    w_m = run_x[:, 3]
    reversals = [k for k in range(1, n_hard) if w_m[k - 1] * w_m[k] < 0.0]
    hard = set(range(50))
    for r in reversals:
        hard.update(range(r - 20, r + 20))
    return reversals, sorted(hard)


def _check_period(args: tuple[str, np.ndarray, np.ndarray, float]) -> tuple[float, float]:
    name, x, x_next, tau = args
    return _period_errors(CONFIGS[name], x, x_next, 1e-3, tau)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_every_period_agrees_with_radau_in_the_hard_windows(name: str) -> None:
    """Issue 3's accuracy rule: per period, from the plant's own state, |Δθl| ≤ 1e-9 rad, |Δδ| ≤ 1 % of peak δ.

    10 s of the PID-tracked 1 rad 0.5 Hz sine from rest; every period of the first 50 ms and of ±20 ms around the
    motor's velocity reversals in the first 2.5 s, and every 1000th period elsewhere (bench/plant_accuracy.py checks
    all of them). Radau costs ≈0.3 s per period here, so the checks run on two worker processes.
    """
    p = CONFIGS[name]
    run = pid_sine_track(Plant(p), 10_000)
    peak = float(np.abs(run.x[:, 2] - run.x[:, 0]).max())
    reversals, hard = _hard_windows(run.x, 2500)
    assert len(reversals) == 2, reversals  # the sine turns at ≈0.59 s and ≈1.59 s
    periods = sorted(set(hard) | set(range(0, 10_000, 1000)))
    jobs = [(name, run.x[k], run.x[k + 1], float(run.tau[k])) for k in periods]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        errors = list(pool.map(_check_period, jobs, chunksize=4))
    for k, (e_l, e_d) in zip(periods, errors, strict=True):
        assert e_l <= LINK_LIMIT, f"{name}: period {k}: link error {e_l:.3g} rad"
        assert e_d <= DEFLECTION_SHARE * peak, f"{name}: period {k}: deflection error {e_d:.3g} rad (peak {peak:.3g})"
    # Margins seen when this was written: ≥ 13× (link, where Radau's own 1e-11·|θl| is part of it) and ≥ 100×.
    assert max(e[0] for e in errors) < LINK_LIMIT / 10.0
    assert max(e[1] for e in errors) < DEFLECTION_SHARE * peak / 10.0


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_torque_steps_from_rest_and_off_the_slow_manifold(name: str) -> None:
    """L-stability in practice: full-scale torque steps, and a 1 rad/s motor-link speed mismatch (the −5.8e5 s⁻¹
    mode on Table 1), each in one 1 ms advance, agree with Radau and need few sub-steps."""
    p = CONFIGS[name]
    cases = [
        ((0.0, 0.0, 0.0, 0.0), 10.0, 0.0),
        ((0.2, -1.0, 0.2, -1.0), -10.0, 10.0),
        ((0.1, 0.0, 0.1 + 1e-6, 1.0), 0.0, 0.0),
    ]
    for x0, tau_m, tau_l in cases:
        plant = Plant(p, x0)
        plant.advance(1e-3, tau_m, tau_l)
        assert all(math.isfinite(v) for v in plant.state)
        assert plant.steps + plant.rejected < 200
        ref, delta = radau_step_deflection(p, np.array(x0), 1e-3, tau_m, tau_l)
        assert abs(plant.state[0] - ref[0]) <= LINK_LIMIT
        assert abs((plant.state[2] - plant.state[0]) - delta) <= 1e-2 * abs(delta) + 1e-12
        np.testing.assert_allclose(plant.state[1::2], ref[1::2], rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("dt", [1e-4, 2e-3])
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_other_periods(name: str, dt: float) -> None:
    """dt = 0.1 ms (10 periods) and 2 ms (3 periods) under changing torques, each period checked against Radau."""
    p = CONFIGS[name]
    plant = Plant(p, (0.5, 3.0, 0.5, 3.0))
    for k in range(10 if dt < 1e-3 else 3):
        x = np.array(plant.state)
        tau = 2.0 * math.sin(k) - 1.0
        plant.advance(dt, tau, 0.0)
        e_l, e_d = _period_errors(p, x, np.array(plant.state), dt, tau)
        assert e_l <= LINK_LIMIT
        assert e_d <= 1e-9 if p is PAPER else e_d <= 1e-7
    assert plant.t == pytest.approx(dt * (10 if dt < 1e-3 else 3), rel=1e-12)


def _energy(p: PlantParams, x: tuple[float, float, float, float]) -> float:
    r"""½J_lω_l² + ½J_mω_m² + ∫₀^δ K + m g l (1 − cos θl), written from (1)-(3) independently of the plant."""
    th_l, w_l, th_m, w_m = x
    d = th_m - th_l
    tb, k2 = p.theta_B, p.k2
    if abs(d) <= tb:
        phi_int = k2 * d**4 / 4.0
    else:
        phi_int = 1.5 * k2 * tb**2 * d**2 - 2.0 * k2 * tb**3 * abs(d) + 0.75 * k2 * tb**4
    return 0.5 * p.J_l * w_l**2 + 0.5 * p.J_m * w_m**2 + 0.5 * p.k1 * d**2 + phi_int + p.mgl * (1 - math.cos(th_l))


@settings(max_examples=40, deadline=None)
@given(x=states, mgl=st.floats(0, 1))
def test_unforced_energy_never_grows(x: tuple[float, float, float, float], mgl: float) -> None:
    """dE/dt = −D(ωm−ωl)² − F_m(ωm)ωm ≤ 0 without torques: over 1 ms the energy must not rise."""
    p = dataclasses.replace(SOFT, mgl=mgl)
    plant = Plant(p, x)
    e0 = _energy(p, plant.state)
    plant.advance(1e-3, 0.0, 0.0)
    assert _energy(p, plant.state) <= e0 * (1 + 1e-9) + 1e-12


@settings(max_examples=20, deadline=None)
@given(x=states)
def test_lossless_shaft_conserves_energy(x: tuple[float, float, float, float]) -> None:
    """No damping, no friction: the energy is invariant; 10 ms of free oscillation keep it to 1e-9 relative."""
    p = dataclasses.replace(SOFT, D=0.0, f_v=0.0, f_c=0.0)
    plant = Plant(p, x)
    e0 = _energy(p, plant.state)
    for _ in range(10):
        plant.advance(1e-3, 0.0, 0.0)
    # 1e-12 J: the energy resolution of the absolute tolerances (k1·δ·1e-10 rad per sub-step) on near-rest states.
    assert abs(_energy(p, plant.state) - e0) <= 1e-9 * e0 + 1e-12


def test_time_and_counters() -> None:
    plant = Plant(PAPER)
    for _ in range(100):
        plant.advance(1e-3, 0.5, 0.0)
    assert plant.t == pytest.approx(0.1, rel=1e-12)
    assert plant.steps >= 100
    assert plant.params is PAPER


@pytest.mark.parametrize(
    ("dt", "tau_m", "tau_l", "match"),
    [(0.0, 0.0, 0.0, "dt"), (-1e-3, 0.0, 0.0, "dt"), (math.nan, 0.0, 0.0, "dt"), (math.inf, 0.0, 0.0, "dt"),
     (1e-3, math.nan, 0.0, "torques"), (1e-3, 0.0, math.inf, "torques")],
)
def test_bad_arguments(dt: float, tau_m: float, tau_l: float, match: str) -> None:
    plant = Plant(PAPER)
    with pytest.raises(ValueError, match=match):
        plant.advance(dt, tau_m, tau_l)
    assert plant.state == (0.0, 0.0, 0.0, 0.0) and plant.t == 0.0


@pytest.mark.parametrize("x0", [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0), (0.0, math.nan, 0.0, 0.0)])
def test_bad_initial_state(x0: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="x0"):
        Plant(PAPER, x0)


def test_step_budget_exhausted_raises_plant_error() -> None:
    plant = Plant(PAPER, tolerance=Tolerance(max_steps=3))
    with pytest.raises(PlantError, match="integration failed"):
        plant.advance(1e-3, 10.0, 0.0)
