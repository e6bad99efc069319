"""Issue 17: the estimation on the real sample instants and across gaps, against scipy Radau on jittered instants.

The reference (tests/data/paper_pid_sine_1000hz_jitter.npz, ``tests/data/make_reference.py``): Table 1 (J_l = J_m)
under the PID of the stored 1 kHz runs, but sampled — and its torque switched — at SYNC instants that leave late
(20 µs·|N(0,1)|, 2 % up to 400 µs more; h_k in (0.5, 1.5) ms), integrated by scipy Radau over each real interval.
The suite re-integrates a sample of its periods (tighter tolerance) before using it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.units import TWO_PI
from hil.analysis.replay import scales
from hil.config import load_config
from hil.run.acceleration import SecondDifference
from hil.run.pipeline import EstimationPipeline, Gap, build_observers
from observer.discrete import ObserverKind, make_observer
from observer.kinds import PAPER_KINDS
from tests.data.make_reference import JITTER_FILE, quantise
from tests.reference import Pid, radau_step

CFG = load_config(Path(__file__).resolve().parent.parent / "configs" / "paper.yaml")
NAMES = CFG.observer.run
P = NAMES.index("proposed")
C = NAMES.index("conventional")
R = NAMES.index("rigid")
K0 = 1000  # errors after the first second (the slowest error mode is ≈ 1 s)


@pytest.fixture(scope="module")
def jit() -> dict[str, np.ndarray]:
    assert JITTER_FILE.exists(), f"{JITTER_FILE} missing: run tests/data/make_reference.py jitter"
    with np.load(JITTER_FILE) as z:
        return {k: z[k] for k in ("t", "x", "tau", "resolution")}


def divided_second_difference(theta: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a_k = 2/(h_k + h_{k−1})·((θ_k − θ_{k−1})/h_k − (θ_{k−1} − θ_{k−2})/h_{k−1}), k = 1..N, from rest; written
    here independently of hil.run.acceleration. Returns (a, h̄)."""
    v = np.diff(theta) / h
    v_prev = np.concatenate(([0.0], v[:-1]))
    h_prev = np.concatenate(([h[0]], h[:-1]))
    h_mid = 0.5 * (h + h_prev)
    return (v - v_prev) / h_mid, h_mid


# --- the stored reference is what it claims -------------------------------------------------------------------


def test_jittered_instants_are_jittered(jit) -> None:  # type: ignore[no-untyped-def]
    h = np.diff(jit["t"])
    assert 0.5e-3 < h.min() < 0.9e-3 and 1.1e-3 < h.max() < 1.5e-3 and np.std(h) > 1e-5


def test_jittered_torque_is_the_pid_on_the_quantised_motor_encoder(jit) -> None:  # type: ignore[no-untyped-def]
    pid = Pid()
    th_m = quantise(jit["x"][:-1, 2], int(jit["resolution"]))
    ref = np.sin(TWO_PI * 0.5 * np.arange(len(jit["tau"])) * 1e-3)
    np.testing.assert_array_equal(np.array([pid(float(r - t), 1e-3) for r, t in zip(ref, th_m, strict=True)]),
                                  jit["tau"])


def test_jittered_periods_reintegrate(jit) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(17)
    t, x, tau = jit["t"], jit["x"], jit["tau"]
    for k in rng.choice(len(tau), size=4, replace=False):
        x1 = radau_step(CFG.plant, x[k], float(t[k + 1] - t[k]), float(tau[k]), 0.0, rtol=1e-12, atol=1e-16)
        assert np.max(np.abs(x1[[0, 2]] - x[k + 1, [0, 2]])) < 1e-10, k
        assert abs((x1[2] - x1[0]) - (x[k + 1, 2] - x[k + 1, 0])) < 1e-12, k


# --- the step on the instants --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", PAPER_KINDS)
def test_nominal_instants_give_the_fixed_rate_bits(jit, kind: ObserverKind) -> None:  # type: ignore[no-untyped-def]
    """step_at(h = h̄ = Δt) is step, bit for bit; run with h arrays is step_at (and predict leaves θm out)."""
    x, tau = jit["x"][:400], jit["tau"][:400]
    a = np.diff(x[:, 0], 2) * 1e6
    one, two, three = (make_observer(kind, CFG.plant, CFG.observer.gain, 1e-3) for _ in range(3))
    for o in (one, two, three):
        o.reset(list(x[0]))
    h = np.diff(jit["t"][:400])
    h_mid = np.concatenate(([h[0]], 0.5 * (h[1:] + h[:-1])))
    block = three.run(x[1:399, 2], a, tau[:398], h[:398], h_mid[:398])
    for k in range(398):
        e1 = one.step(float(x[k + 1, 2]), float(a[k]), float(tau[k]))
        e2 = two.step_at(float(x[k + 1, 2]), float(a[k]), float(tau[k]), 1e-3, 1e-3)
        assert e1 == e2, k
    four = make_observer(kind, CFG.plant, CFG.observer.gain, 1e-3)
    four.reset(list(x[0]))
    got = np.array([(e.theta_l, e.omega_l, e.theta_m, e.omega_m) for e in
                    (four.step_at(float(x[k + 1, 2]), float(a[k]), float(tau[k]), float(h[k]), float(h_mid[k]))
                     for k in range(398))])
    assert np.array_equal(got.view(np.int64), block.view(np.int64))
    if kind is not ObserverKind.RIGID:  # a prediction ignores θm entirely
        five, six = (make_observer(kind, CFG.plant, CFG.observer.gain, 1e-3) for _ in range(2))
        five.reset(list(x[0]))
        six.reset(list(x[0]))
        assert five.predict(1.0, 0.1, 1e-3, 1e-3) == six.predict(1.0, 0.1, 1e-3, 1e-3)
        assert five.step_at(0.5, 1.0, 0.1, 1e-3, 1e-3) != six.predict(1.0, 0.1, 1e-3, 1e-3)


def test_observers_on_the_jittered_instants_against_radau(jit) -> None:  # type: ignore[no-untyped-def]
    """Unquantised encoders: the steps of the real intervals keep the paper's result; taking the samples as Δt
    apart (the fixed-rate step and second difference) loses it — the proposed observer is then no better than the
    rigid baseline θ̂l = θm."""
    t, x, tau = jit["t"], jit["x"], jit["tau"]
    h = np.diff(t)
    a, h_mid = divided_second_difference(x[:, 0], h)
    a_fixed = np.diff(np.concatenate(([x[0, 0]], x[:, 0])), 2) * 1e6
    out: dict[str, tuple[float, float]] = {}
    for kind in PAPER_KINDS:
        rms = []
        for inputs in ((a, h, h_mid), (a_fixed, None, None)):
            o = make_observer(kind, CFG.plant, CFG.observer.gain, 1e-3)
            o.reset(list(x[0]))
            est = o.run(x[1:, 2], inputs[0], tau, inputs[1], inputs[2])
            rms.append(float(np.sqrt(np.mean((est[K0 - 1:, 0] - x[K0:, 0]) ** 2))))
        out[kind.name.lower()] = (rms[0], rms[1])
    print(f"\nRMSE vs true θl after 1 s, jittered instants, unquantised (on the instants, as if Δt apart): {out}")
    assert out["proposed"][0] < 5e-9  # seen 2.4e-9
    assert out["conventional"][0] / out["proposed"][0] > 100.0  # seen 320
    assert out["proposed"][0] < out["rigid"][0] / 3.0  # seen 6.9x
    assert out["proposed"][1] > 5.0 * out["proposed"][0]  # the instants matter: seen 7.8x
    assert out["proposed"][1] > 0.9 * out["rigid"][1]  # as if Δt apart: nothing left of the friction model


# --- the second difference on instants and across gaps ----------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(-5.0, 5.0), st.floats(-50.0, 50.0), st.integers(0, 2**32 - 1),
       st.lists(st.integers(0, 1), min_size=12, max_size=30))
def test_second_difference_is_exact_for_a_constant_acceleration(c0: float, c1: float, c2: float, seed: int,
                                                                missing: list[int]) -> None:
    """θ = c0 + c1 t + c2 t² on jittered instants, with samples missing anywhere (not the first two): every
    acceleration — of a sample, and of a gap spanned by the parabola — is 2c2, and the observer's link side (L = 0)
    lands on every real sample."""
    rng = np.random.default_rng(seed)
    n = len(missing)
    h = 1e-3 + rng.uniform(-4e-4, 4e-4, n)
    t = np.concatenate(([0.0], np.cumsum(h)))
    theta = c0 + c1 * t + c2 * t * t
    sd = SecondDifference(1e-3)
    sd.at(float(theta[0]), 1e-3)
    sd.at(float(theta[1]), float(h[0]))
    obs = make_observer(ObserverKind.PROPOSED, CFG.plant, (0.0, 0.0, 0.0, 0.0), 1e-3)
    v1 = (theta[1] - theta[0]) / h[0]
    obs.reset([float(theta[1]), float(v1), 0.0, 0.0])
    gaps: list[float] = []
    for k in range(1, n):
        if missing[k] and k < n - 1:
            gaps.append(float(h[k]))
            continue
        steps = sd.span(gaps, float(theta[k + 1]), float(h[k])) if gaps else [sd.at(float(theta[k + 1]), float(h[k]))]
        for (acc, h_mid), hk in zip(steps, [*gaps, float(h[k])], strict=True):
            assert math.isclose(acc, 2.0 * c2, rel_tol=1e-6, abs_tol=1e-5), (acc, c2)
            est = obs.step_at(0.0, acc, 0.0, hk, h_mid)
        gaps = []
        assert math.isclose(est.theta_l, float(theta[k + 1]), rel_tol=0.0, abs_tol=1e-10), k


# --- gaps through the pipeline, against the reference ------------------------------------------------------------


def _pipeline_run(jit, gaps: dict[int, Gap], *, held: bool = False) -> np.ndarray:  # type: ignore[no-untyped-def]
    """θ̂l of every observer at every sample through EstimationPipeline on the 2^23 encoders and the instants; at a
    gap the axis' last counts are passed (what the loop holds over) with the gap mark — or, ``held``, without it
    (the estimation before issue 17: the repeated value taken for a sample)."""
    t, x, tau = jit["t"], jit["x"], jit["tau"]
    sm, sl = scales(CFG)
    cm = [sm.rad_to_counts(float(v)) for v in x[:, 2]]
    cl = [sl.rad_to_counts(float(v)) for v in x[:, 0]]
    h = np.concatenate(([1e-3], np.diff(t)))
    p = EstimationPipeline(build_observers(CFG), sm, sl, 1e-3)
    out = np.empty((len(t), len(NAMES)))
    last_m, last_l = cm[0], cl[0]
    for k in range(len(t)):
        g = gaps.get(k, Gap.NONE)
        last_m = last_m if g & Gap.MOTOR else cm[k]
        last_l = last_l if g & Gap.LOAD else cl[k]
        est = p.estimate(last_m, last_l, float(h[k]), Gap.NONE if held else g)[4]
        p.commanded(float(tau[k + 1]) if k + 1 < len(tau) else 0.0)  # the torque over [t_k, t_k+1) is used at k+1
        out[k] = [e.theta_l for e in est]
    return out


@pytest.fixture(scope="module")
def no_gap(jit) -> np.ndarray:  # type: ignore[no-untyped-def]
    return _pipeline_run(jit, {})


def _reversal(jit) -> int:  # type: ignore[no-untyped-def]
    w = jit["x"][:, 1]
    return int(np.flatnonzero((np.sign(w[1:]) != np.sign(w[:-1])) & (np.arange(1, len(w)) > 1500))[0])


CASES = {
    "one load gap": lambda k_rev: {2000: Gap.LOAD},
    "four load gaps": lambda k_rev: {k: Gap.LOAD for k in range(2500, 2504)},
    "three load gaps at a velocity reversal": lambda k_rev: {k: Gap.LOAD for k in range(k_rev - 1, k_rev + 2)},
    "one motor gap": lambda k_rev: {2200: Gap.MOTOR},
    "three gaps of both": lambda k_rev: {k: Gap.MOTOR | Gap.LOAD for k in range(3000, 3003)},
}


@pytest.mark.parametrize("case", list(CASES))
def test_gaps_are_bridged(jit, no_gap, case: str) -> None:  # type: ignore[no-untyped-def]
    """After a gap the proposed observer is back on the reference within a few µrad (the parabola through the real
    samples cannot follow the PID's sub-millisecond torque steps exactly) and that decays; the repeated value taken
    for a sample instead kicks it by up to mrad. On the gap's own cycles the estimate is a prediction (seen up to
    8.6e-6 rad: the link's acceleration held while the torque steps); over the rest of the run the RMSE against the
    truth stays what it was."""
    gaps = CASES[case](_reversal(jit))
    x = jit["x"]
    got = _pipeline_run(jit, gaps)
    lo, hi = min(gaps), max(gaps) + 1
    after = slice(hi, hi + 300)
    err = np.abs(got[after, P] - x[after, 0])
    base = np.abs(no_gap[after, P] - x[after, 0])
    at_gap = np.abs(got[lo:hi, P] - x[lo:hi, 0]).max()
    keep = np.ones(len(x), dtype=bool)
    keep[:K0] = False
    keep[lo:hi] = False  # the gap's own cycles are predictions (at_gap)
    rms = math.sqrt(float(np.mean((got[keep, P] - x[keep, 0]) ** 2)))
    rms0 = math.sqrt(float(np.mean((no_gap[keep, P] - x[keep, 0]) ** 2)))
    held = _pipeline_run(jit, gaps, held=True)
    kick = np.abs(held[lo:hi + 300, P] - x[lo:hi + 300, 0]).max()
    print(f"\n{case}: at the gap {at_gap:.2e} rad, after it max {err.max():.2e} (no gap {base.max():.2e}), "
          f"30 cycles later {err[30]:.2e}; held-over value: max {kick:.2e}; RMSE {rms:.3e} (no gap {rms0:.3e})")
    assert err.max() < base.max() + 2.5e-6
    assert err[30:].max() < base.max() + 1e-7  # decayed within 30 ms
    assert at_gap < 2e-5
    assert rms < 1.05 * rms0
    if gaps[lo] & Gap.LOAD and "reversal" not in case:  # at a reversal the held value is nearly right
        assert kick > 100.0 * (err.max() - base.max())
    if not any(g & Gap.LOAD for g in gaps.values()):  # a motor gap only: the link is known
        assert np.abs(got[lo:, P] - no_gap[lo:, P]).max() < 2e-8
    assert np.abs(got[lo:, C] - x[lo:, 0]).max() < 1e-4 and np.all(np.isfinite(got))


def test_block_with_instants_and_gaps_equals_cycles(jit) -> None:  # type: ignore[no-untyped-def]
    """Replay's block path on the instants and gap marks gives the bits of the cycle-by-cycle path."""
    gaps = {**CASES["four load gaps"](0), **CASES["one motor gap"](0), **CASES["three gaps of both"](0), 7: Gap.LOAD}
    t, x, tau = jit["t"], jit["x"], jit["tau"]
    n = 3200
    sm, sl = scales(CFG)
    cm = np.array([sm.rad_to_counts(float(v)) for v in x[:n, 2]])
    cl = np.array([sl.rad_to_counts(float(v)) for v in x[:n, 0]])
    g = np.array([int(gaps.get(k, 0)) for k in range(n)])
    h = np.concatenate(([1e-3], np.diff(t[:n])))
    cmd = np.concatenate((tau[1:n], [0.0]))
    a = EstimationPipeline(build_observers(CFG), sm, sl, 1e-3)
    want = []
    for k in range(n):
        want.append([(e.theta_l, e.omega_l, e.theta_m, e.omega_m)
                     for e in a.estimate(int(cm[k]), int(cl[k]), float(h[k]), Gap(int(g[k])))[4]])
        a.commanded(float(cmd[k]))
    b = EstimationPipeline(build_observers(CFG), sm, sl, 1e-3)
    parts = [np.stack(b.estimate_block(cm[lo:lo + 700], cl[lo:lo + 700], cmd[lo:lo + 700], h[lo:lo + 700],
                                       g[lo:lo + 700])[2], axis=1) for lo in range(0, n, 700)]
    got = np.concatenate(parts)
    assert np.array_equal(got.view(np.int64), np.array(want).view(np.int64))
