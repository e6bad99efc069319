"""Generate the stored accelerometer reference runs used by ``tests/test_measured_observer.py``.

The plant (1)-(3) and the sensor's first-order low-pass T ẏ = ω̇l − y are integrated together by scipy Radau (one
5-state system, ``tests.reference.rhs`` for the plant) under the PID of ``tests.reference.pid_sine_run`` (kp 20,
ki 50, kd 0.5, ±10 N m, tracking 1 rad at 0.5 Hz from rest, the motor encoder quantised to 2^23 counts/rev, the
torque held over each period). Each file holds, at every sample, the true state, the true link acceleration and the
low-passed one (the noise-free sensor), and the torque of every period.

Run from the repository root (a few minutes)::

    PYTHONPATH=. .venv/bin/python tests/data/make_accel_reference.py
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from hil.config import load_config
from observer.params import PlantParams
from tests.reference import Pid, dfm_paper, dk_paper, fm_paper, k_paper, rhs

HERE = Path(__file__).resolve().parent
CONFIGS = HERE.parent.parent / "configs"
RESOLUTION = 1 << 23
RTOL, ATOL = 1e-9, 1e-12
RATE = 1000.0
# (name, config, duration [s], sensor bandwidth [Hz])
RUNS = (("paper", "paper.yaml", 3.0, 1000.0), ("soft", "soft_shaft.yaml", 3.0, 1000.0),
        ("soft", "soft_shaft.yaml", 3.0, 100.0))


def file_name(name: str, bandwidth: float) -> Path:
    return HERE / f"accel_{name}_pid_sine_{int(bandwidth)}hz.npz"


@dataclass(frozen=True, slots=True)
class AccelRun:
    """x (N+1, 4) at t_k = k/rate; alpha, y (N+1,) true and low-passed ω̇l at t_k; tau (N,) over [t_k, t_k+1)."""

    rate: float
    bandwidth: float
    x: np.ndarray
    alpha: np.ndarray
    y: np.ndarray
    tau: np.ndarray


def load(name: str, bandwidth: float) -> AccelRun:
    with np.load(file_name(name, bandwidth)) as z:
        return AccelRun(float(z["rate"]), float(z["bandwidth"]), z["x"], z["alpha"], z["y"], z["tau"])


def step(p: PlantParams, z0: np.ndarray, dt: float, tau: float, tf: float) -> np.ndarray:
    """Plant and low-pass over ``dt`` with the torque ``tau`` held; z = (θl, ωl, θm, ωm, y).

    Integrated in (θl, ωl, δ = θm − θl, ωm, y), as :func:`tests.reference.radau_step_deflection` (in θm the
    deflection drowns in rounding and Radau stalls at the velocity reversals).
    """
    def g(_t: float, s: np.ndarray) -> np.ndarray:
        th_l, w_l, d, w_m, y = s
        k = k_paper(p, 0.0, d)
        acc = (p.D * (w_m - w_l) + k - p.mgl * math.sin(th_l)) / p.J_l
        return np.array([w_l, acc, w_m - w_l, (p.D * (w_l - w_m) - k - fm_paper(p, w_m) + tau) / p.J_m,
                         (acc - y) / tf])

    def gj(_t: float, s: np.ndarray) -> np.ndarray:
        th_l, _w_l, d, w_m, _y = s
        dk, dg = dk_paper(p, 0.0, d), p.mgl * math.cos(th_l)
        row2 = np.array([-dg, -p.D, dk, p.D]) / p.J_l
        return np.array([[0, 1, 0, 0, 0], [*row2, 0], [0, -1, 0, 1, 0],
                         [0, p.D / p.J_m, -dk / p.J_m, (-p.D - dfm_paper(p, w_m)) / p.J_m, 0],
                         [*(row2 / tf), -1.0 / tf]])

    s0 = np.array([z0[0], z0[1], z0[2] - z0[0], z0[3], z0[4]])
    sol = solve_ivp(g, (0.0, dt), s0, method="Radau", rtol=RTOL, atol=ATOL, jac=gj)
    if not sol.success:
        raise RuntimeError(sol.message)
    s1 = sol.y[:, -1]
    return np.array([s1[0], s1[1], s1[0] + s1[2], s1[3], s1[4]])


def main() -> None:
    for name, config, duration, bandwidth in RUNS:
        p = load_config(CONFIGS / config).plant
        tf = 1.0 / (2.0 * math.pi * bandwidth)
        dt = 1.0 / RATE
        n = round(duration * RATE)
        z = np.zeros((n + 1, 5))
        alpha = np.zeros(n + 1)
        tau = np.zeros(n)
        pid = Pid()
        t0 = time.perf_counter()
        for k in range(n):
            th_m = round(z[k, 2] * RESOLUTION / (2 * math.pi)) * 2 * math.pi / RESOLUTION
            tau[k] = pid(math.sin(2 * math.pi * 0.5 * k * dt) - th_m, dt)
            z[k + 1] = step(p, z[k], dt, float(tau[k]), tf)
            alpha[k + 1] = rhs(p, float(tau[k]), 0.0)[0](0.0, z[k + 1, :4])[1]  # left limit at t_k+1
            if (k + 1) % 500 == 0:
                print(f"  {name} {bandwidth:g} Hz: {k + 1}/{n} periods, {time.perf_counter() - t0:.0f} s", flush=True)
        np.savez_compressed(file_name(name, bandwidth), x=z[:, :4], y=z[:, 4], alpha=alpha, tau=tau, rate=RATE,
                            bandwidth=bandwidth, rtol=RTOL, atol=ATOL)
        print(f"{file_name(name, bandwidth).name}: {n} periods in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
