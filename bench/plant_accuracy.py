"""Per-period accuracy of the emulator's plant against scipy Radau, and the cost of ``Plant.advance``.

Issue 3's rule: over 10 s of a PID-tracked 1 rad 0.5 Hz sine from rest, starting every period from the plant's own
state with that period's torques, Radau (rtol 1e-11, atol 1e-15; tests/reference.py ``radau_step_deflection``) and
the plant must agree to ≤ 1e-9 rad in link position and ≤ 1 % of the peak shaft deflection in deflection.

Radau costs ~0.02 s median, up to ~1 s per 1 ms period here; the full check (``--stride 1``, the default: both
configs, 20,000 periods) took 227 s + 179 s wall on two workers when written. ``--stride N`` checks every period
of the hard windows (first 50 ms, ±20 ms around every motor velocity reversal) and every N-th period elsewhere.

Usage::

    python bench/plant_accuracy.py [--stride 1] [--duration 10] [--workers 2] [--configs paper soft_shaft]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # tests.reference is not an installed package

from hil.config import load_config  # noqa: E402
from observer.params import PlantParams  # noqa: E402
from sim_plant.plant import Plant  # noqa: E402
from tests.reference import pid_sine_track, radau_step_deflection  # noqa: E402

LINK_LIMIT = 1e-9
DEFLECTION_SHARE = 0.01


class _TimedPlant:
    """A :class:`Plant` that records the wall time and the sub-steps of every ``advance``."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.seconds: list[float] = []
        self.substeps: list[int] = []

    @property
    def state(self) -> tuple[float, float, float, float]:
        return self.plant.state

    def advance(self, dt: float, tau_m: float, tau_l: float) -> None:
        n0 = self.plant.steps + self.plant.rejected
        t0 = time.perf_counter()
        self.plant.advance(dt, tau_m, tau_l)
        self.seconds.append(time.perf_counter() - t0)
        self.substeps.append(self.plant.steps + self.plant.rejected - n0)


def _check(args: tuple[PlantParams, np.ndarray, np.ndarray, float]) -> tuple[float, float, float]:
    p, x, x_next, tau = args
    t0 = time.perf_counter()
    ref, delta = radau_step_deflection(p, x, 1e-3, tau, 0.0)
    return abs(float(x_next[0] - ref[0])), abs(float(x_next[2] - x_next[0]) - delta), time.perf_counter() - t0


def _summary(name: str, values: np.ndarray, periods: np.ndarray, run_x: np.ndarray, unit: str) -> str:
    i = int(np.argmax(values))
    k = int(periods[i])
    return (f"  {name}: max {values[i]:.3e} {unit} at period {k} (t = {k * 1e-3:.3f} s, ωm = {run_x[k, 3]:+.4f} rad/s)"
            f", median {np.median(values):.3e}, p99 {np.percentile(values, 99):.3e}")


def run_config(path: Path, n: int, stride: int, workers: int) -> bool:
    p = load_config(path).plant
    timed = _TimedPlant(Plant(p))
    run = pid_sine_track(timed, n)
    us = np.array(timed.seconds) * 1e6
    sub = np.array(timed.substeps)
    delta = run.x[:, 2] - run.x[:, 0]
    peak = float(np.abs(delta).max())
    w_m = run.x[:, 3]
    reversals = [k for k in range(1, n) if w_m[k - 1] * w_m[k] < 0.0]
    hard = set(range(min(50, n)))
    for r in reversals:
        hard.update(range(max(0, r - 20), min(n, r + 20)))
    periods = np.array(sorted(hard | set(range(0, n, stride))))
    print(f"{path.name}: {n} periods of 1 ms, {len(reversals)} motor velocity reversals at t = "
          f"{', '.join(f'{r * 1e-3:.3f}' for r in reversals)} s; peak deflection {peak:.4e} rad")
    print(f"  advance(1 ms): mean {us.mean():.1f} µs, median {np.median(us):.1f} µs, p90 {np.percentile(us, 90):.1f} µs, "
          f"p99 {np.percentile(us, 99):.1f} µs, max {us.max():.0f} µs; sub-steps per period mean {sub.mean():.2f}, median "
          f"{np.median(sub):.0f}, p99 {np.percentile(sub, 99):.0f}, max {sub.max()}, rejected {timed.plant.rejected} "
          f"of {timed.plant.steps + timed.plant.rejected}")
    jobs = [(p, run.x[k], run.x[k + 1], float(run.tau[k])) for k in periods]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
        res = np.array(list(pool.map(_check, jobs, chunksize=8)))
    wall = time.perf_counter() - t0
    e_l, e_d, cost = res[:, 0], res[:, 1], res[:, 2]
    in_hard = np.array([k in hard for k in periods])
    print(f"  checked {len(periods)} periods ({int(in_hard.sum())} in hard windows, stride {stride} elsewhere); "
          f"Radau {np.median(cost):.3f} s median, {cost.max():.2f} s max per period, {wall:.0f} s wall on {workers}")
    print(_summary("link position error", e_l, periods, run.x, "rad"))
    print(_summary("deflection error   ", e_d, periods, run.x, "rad"))
    print(f"  deflection error / peak deflection: max {e_d.max() / peak:.3e} (limit {DEFLECTION_SHARE})")
    for label, mask in (("hard windows", in_hard), ("elsewhere", ~in_hard)):
        if mask.any():
            print(f"  {label:12s}: link max {e_l[mask].max():.3e}, median {np.median(e_l[mask]):.3e}; "
                  f"deflection max {e_d[mask].max():.3e}, median {np.median(e_d[mask]):.3e}")
    ok = bool(e_l.max() <= LINK_LIMIT and e_d.max() <= DEFLECTION_SHARE * peak)
    print(f"  margin: link {LINK_LIMIT / max(e_l.max(), 1e-300):.0f}×, deflection "
          f"{DEFLECTION_SHARE * peak / max(e_d.max(), 1e-300):.0f}× → {'PASS' if ok else 'FAIL'}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stride", type=int, default=1, help="check every N-th period outside the hard windows")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of the tracked sine")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--configs", nargs="+", default=["paper", "soft_shaft"])
    a = ap.parse_args()
    n = round(a.duration * 1000)
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    results = [run_config(ROOT / "configs" / f"{c}.yaml", n, max(1, a.stride), a.workers) for c in a.configs]
    return 0 if all(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
