"""The low-pass acceleration option: a linear-phase FIR whose d-sample delay the pipeline accounts for.

The stored 1 kHz Radau run (tests/data) with a 2^23-count encoder is the reference. Finding, asserted below so the
docs (guide/running.md) stay true: on this rig the plain second difference is better — the observers' link side is its exact
inverse, and the link acceleration under a per-period torque is real signal, not noise — but with the delay
accounted for the low-pass is > 10× better than the same filter with its delay ignored.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from hil.analysis.replay import scales
from hil.config import AccelFilter, Config, load_config, parse_config, with_overrides
from hil.run.acceleration import LowPassFir, SecondDifference
from hil.run.pipeline import EstimationPipeline, build_observers, make_lowpass
from observer.errors import ConfigError
from tests.data.make_reference import load

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config(ROOT / "configs/paper.yaml")


def _lowpass(cutoff: float = 200.0) -> Config:
    return dataclasses.replace(CFG, observer=dataclasses.replace(CFG.observer, acceleration=AccelFilter.LOWPASS,
                                                                 lowpass_cutoff=cutoff))


def test_taps_are_symmetric_unit_gain_and_delay_a_ramp_by_d() -> None:
    f = LowPassFir(1e-3, 200.0)
    assert f.delay == 3 and len(f.taps) == 7
    assert math.fsum(f.taps) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(f.taps, f.taps[::-1], rtol=0, atol=1e-16)
    out = [f(2.5 * k - 1.0) for k in range(40)]
    for k in range(2 * f.delay, 40):
        assert out[k] == pytest.approx(2.5 * (k - f.delay) - 1.0, abs=1e-12)


def test_nyquist_is_stopped_and_the_history_starts_at_rest() -> None:
    f = LowPassFir(1e-3, 200.0)
    first = f(1.0)
    assert first == pytest.approx(f.taps[0])  # zeros before the first sample
    out = [f((-1.0) ** k) for k in range(1, 60)]
    assert max(abs(x) for x in out[10:]) < 0.01  # -40 dB at f_s/2
    assert LowPassFir(1e-3, 50.0).delay == 10


@pytest.mark.parametrize("cutoff", ["500 Hz", "800 Hz"])
def test_cutoff_at_or_above_nyquist_is_refused(cutoff: str) -> None:
    import yaml

    doc = yaml.safe_load((ROOT / "configs/paper.yaml").read_text())
    doc["observer"]["acceleration"] = "lowpass"
    doc["observer"]["lowpass_cutoff"] = cutoff
    with pytest.raises(ConfigError, match=r"^x.yaml: observer.lowpass_cutoff: .* below the Nyquist frequency 500 Hz"):
        parse_config(doc, "x.yaml")
    doc["observer"]["lowpass_cutoff"] = "200 Hz"
    ok = parse_config(doc, "x.yaml")
    with pytest.raises(ConfigError, match=r"^--rate: observer.lowpass_cutoff: 200 Hz .* 150 Hz"):
        with_overrides(ok, rate=300.0)


def _run(cfg: Config, pipeline: EstimationPipeline) -> np.ndarray:
    """θ̂l of every observer over the stored 1 kHz run, fed as the loop feeds the pipeline."""
    run = load(1000.0)
    sm, sl = scales(cfg)
    cm = [sm.rad_to_counts(float(t)) for t in run.x[:, 2]]
    cl = [sl.rad_to_counts(float(t)) for t in run.x[:, 0]]
    n = len(run.tau)
    est = []
    for k in range(n + 1):
        est.append([e.theta_l for e in pipeline.estimate(cm[k], cl[k])[4]])
        # the torque over [t_k, t_{k+1}) was commanded in cycle k−1
        pipeline.commanded(float(run.tau[k + 1]) if k + 1 < n else 0.0)
    return np.array(est)


def _rmse_vs_truth(est: np.ndarray, i: int) -> float:
    truth = load(1000.0).x[:, 0]
    return float(np.sqrt(np.mean((est[1000:, i] - truth[1000:]) ** 2)))


class _DelayIgnored(SecondDifference):
    """The low-pass applied to the second difference as if it had no delay (the plain pipeline steps with it)."""

    def __init__(self, dt: float, fir: LowPassFir) -> None:
        super().__init__(dt)
        self.fir = fir

    def at(self, theta: float, h: float) -> tuple[float, float]:
        a, h_mid = super().at(theta, h)
        return self.fir(a), h_mid


@pytest.fixture(scope="module")
def rmse() -> dict[str, float]:
    sm, sl = scales(CFG)
    lp = _lowpass()
    plain = _run(CFG, EstimationPipeline(build_observers(CFG), sm, sl, 1e-3, make_lowpass(CFG)))
    accounted = _run(lp, EstimationPipeline(build_observers(lp), sm, sl, 1e-3, make_lowpass(lp)))
    ignored_p = EstimationPipeline(build_observers(lp), sm, sl, 1e-3)
    ignored_p._accel = _DelayIgnored(1e-3, LowPassFir(1e-3, 200.0))  # type: ignore[misc]
    ignored = _run(lp, ignored_p)
    i = CFG.observer.run.index("proposed")
    out = {"plain": _rmse_vs_truth(plain, i), "accounted": _rmse_vs_truth(accounted, i),
           "ignored": _rmse_vs_truth(ignored, i)}
    print(f"\nproposed, RMSE vs true θl after 1 s: {out}")
    return out


def test_accounting_for_the_delay_matters(rmse: dict[str, float]) -> None:
    assert rmse["accounted"] < rmse["ignored"] / 10
    assert rmse["accounted"] < 5e-6  # rad, 200 Hz (measured 2.85e-6)


def test_plain_second_difference_is_better_on_this_rig(rmse: dict[str, float]) -> None:
    assert rmse["plain"] < rmse["accounted"] / 5  # measured 2.14e-7 against 2.85e-6 rad


def test_lowpass_blocks_equal_cycles() -> None:
    lp = _lowpass()
    sm, sl = scales(lp)
    rng = np.random.default_rng(4)
    cm = np.cumsum(rng.integers(-50, 51, 400))
    cl = cm + rng.integers(-9, 10, 400)
    tau = rng.normal(size=400)
    a = EstimationPipeline(build_observers(lp), sm, sl, 1e-3, make_lowpass(lp))
    want = []
    for k in range(400):
        want.append([(e.theta_l, e.omega_l, e.theta_m, e.omega_m) for e in a.estimate(int(cm[k]), int(cl[k]))[4]])
        a.commanded(float(tau[k]))
    b = EstimationPipeline(build_observers(lp), sm, sl, 1e-3, make_lowpass(lp))
    parts = [np.stack(b.estimate_block(cm[lo:hi], cl[lo:hi], tau[lo:hi])[2], axis=1)
             for lo, hi in ((0, 1), (1, 7), (7, 400))]
    assert np.array_equal(np.concatenate(parts).view(np.int64), np.array(want).view(np.int64))
