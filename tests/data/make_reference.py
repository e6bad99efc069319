"""Generate the stored reference trajectories used by ``tests/test_observers.py``.

The plant (1)-(3) of ``configs/paper.yaml`` (Table 1, J_l = J_m) is integrated by scipy Radau
(``tests.reference.pid_sine_run``) under the PID kp 20, ki 50, kd 0.5, ±10 N m tracking 1 rad at 0.5 Hz from
rest, the torque held over each period; the PID reads the motor encoder quantised to 2^23 counts/rev, as on
the rig. Each file holds the true state at every sample and the torque of every period, so the tests can
(a) re-integrate any stored period independently and (b) run the observers on it.

Run from the repository root (takes a few minutes)::

    PYTHONPATH=. /work/venv/bin/python tests/data/make_reference.py [RATE ...]
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.units import TWO_PI, UNITS, AxisScale
from hil.config import load_config
from observer.discrete import Observer, make_observer
from observer.kinds import PAPER_KINDS
from observer.params import PlantParams
from tests.reference import jittered_instants, pid_sine_run, pid_sine_run_at

HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent.parent / "configs" / "paper.yaml"
RESOLUTION = 1 << 23
RTOL = 1e-9
ATOL = 1e-12  # atol 1e-14 stalls Radau (>10 min for one period) at the first velocity reversal
# (rate [Hz], duration [s]): the 6 s at 1 kHz; shorter runs at 500 Hz and 10 kHz (stability checks).
RUNS = ((1000.0, 6.0), (500.0, 2.0), (10000.0, 1.5))
# The same PID at 1 kHz on jittered sample instants (tests.reference.jittered_instants): the wall-clock case.
JITTER_RUN = (1000.0, 4.0, 20261217)  # rate [Hz], duration [s], seed
JITTER_FILE = HERE / "paper_pid_sine_1000hz_jitter.npz"


def file_name(rate: float) -> Path:
    """Path of the stored run at ``rate``."""
    return HERE / f"paper_pid_sine_{int(rate)}hz.npz"


def main() -> None:
    """Generate every run of RUNS and the jittered run, or only those named on the command line (rates, ``jitter``)."""
    p = load_config(CONFIG).plant
    if not sys.argv[1:] or "jitter" in sys.argv[1:]:
        make_jitter_run(p)
    wanted = {float(a) for a in sys.argv[1:] if a != "jitter"}
    if "jitter" in sys.argv[1:] and not wanted:
        return
    for rate, duration in RUNS:
        if wanted and rate not in wanted:
            continue
        t0 = time.perf_counter()
        run = pid_sine_run(p, rate=rate, duration=duration, resolution=RESOLUTION, rtol=RTOL, atol=ATOL)
        np.savez_compressed(
            file_name(rate), x=run.x, tau=run.tau, rate=rate, duration=duration, resolution=RESOLUTION,
            rtol=RTOL, atol=ATOL,
            plant=np.array([p.J_m, p.J_l, p.D, p.k1, p.k2, p.theta_B, p.f_v, p.f_c, p.mu_k, p.alpha, p.beta, p.mgl]),
        )
        print(f"{file_name(rate).name}: {len(run.tau)} periods in {time.perf_counter() - t0:.1f} s")


def make_jitter_run(p: PlantParams) -> None:
    """JITTER_RUN: the PID run on jittered instants, stored with its instants ``t``."""
    rate, duration, seed = JITTER_RUN
    t0 = time.perf_counter()
    run = pid_sine_run_at(p, jittered_instants(rate, duration, seed), rate=rate, resolution=RESOLUTION, rtol=RTOL,
                          atol=ATOL)
    np.savez_compressed(
        JITTER_FILE, t=run.t, x=run.x, tau=run.tau, rate=rate, duration=duration, seed=seed, resolution=RESOLUTION,
        rtol=RTOL, atol=ATOL,
        plant=np.array([p.J_m, p.J_l, p.D, p.k1, p.k2, p.theta_B, p.f_v, p.f_c, p.mu_k, p.alpha, p.beta, p.mgl]),
    )
    print(f"{JITTER_FILE.name}: {len(run.tau)} periods in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()


# --- evaluation of the observers on a stored run (used by tests/test_observers.py and bench/observer_step.py) ---


@dataclass(frozen=True, slots=True)
class Stored:
    """One stored run: true state x (N+1, 4) at t_k = k/rate, torque tau (N,) held over [t_k, t_k+1)."""

    rate: float
    x: np.ndarray
    tau: np.ndarray
    resolution: int
    rtol: float
    atol: float
    plant: np.ndarray


def load(rate: float) -> Stored:
    """Read the stored run at ``rate`` (run this script first if it is missing)."""
    with np.load(file_name(rate)) as z:
        return Stored(float(z["rate"]), z["x"], z["tau"], int(z["resolution"]), float(z["rtol"]),
                      float(z["atol"]), z["plant"])


def quantise(theta: np.ndarray, resolution: int) -> np.ndarray:
    """Encoder reading in rad: the nearest count (``AxisScale`` is the one conversion)."""
    scale = AxisScale(resolution=resolution, rated_torque=1.0, torque_limit=1.0)
    return np.array([scale.counts_to_rad(scale.rad_to_counts(float(t))) for t in theta])


def second_difference(theta_l: np.ndarray, dt: float) -> np.ndarray:
    """a_k = (θl_k − 2θl_{k−1} + θl_{k−2})/Δt² for k = 1..N, with θl_{−1} := θl_0 (start from rest)."""
    prev = np.concatenate(([theta_l[0]], theta_l[:-1]))
    return (theta_l[1:] - 2.0 * theta_l[:-1] + prev[:-1]) / (dt * dt)


def run_observer(obs: Observer, theta_m: np.ndarray, acc_l: np.ndarray, tau: np.ndarray,
                 x0: np.ndarray) -> np.ndarray:
    """Estimates (N+1, 4) at t_0..t_N; step k gets θm_k, a_k and the torque held over [t_{k−1}, t_k)."""
    obs.reset([float(v) for v in x0])
    out = np.empty((len(theta_m), 4))
    out[0] = x0
    for k in range(1, len(theta_m)):
        e = obs.step(float(theta_m[k]), float(acc_l[k - 1]), float(tau[k - 1]))
        out[k] = (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
    return out


@dataclass(frozen=True, slots=True)
class Row:
    """Link-position RMSE after the first second [rad] of each estimator, for one encoder and metric."""

    encoder: str
    metric: str
    rmse: dict[str, float]


def observer_table(run: Stored, p: PlantParams, gain: tuple[float, ...], skip: float = 1.0) -> list[Row]:
    """The three rows of the issue's table (and the 2^20 row of REFERENCE.md) for every estimator."""
    dt = 1.0 / run.rate
    th_l, th_m = run.x[:, 0], run.x[:, 2]
    k0 = round(skip * run.rate)
    rows = []
    for res in (None, run.resolution, 1 << 20):
        ml = th_l if res is None else quantise(th_l, res)
        mm = th_m if res is None else quantise(th_m, res)
        acc = second_difference(ml, dt)
        est = {kind.name.lower(): run_observer(make_observer(kind, p, gain, dt), mm, acc, run.tau, run.x[0])[:, 0]
               for kind in PAPER_KINDS}
        label = "unquantised" if res is None else f"2^{res.bit_length() - 1} counts/rev"
        refs = [("true", th_l)] if res is None else [("load encoder", ml)]
        if res == run.resolution:
            refs.append(("true", th_l))
        for metric, ref in refs:
            rmse = {n: float(np.sqrt(np.mean((e[k0:] - ref[k0:]) ** 2))) for n, e in est.items()}
            rows.append(Row(label, metric, rmse))
    return rows


def format_table(rows: list[Row], resolution: int) -> str:
    """Rows in rad, arcsec and counts of ``resolution`` per rev, with the conventional/proposed ratio."""
    arcsec = UNITS["arcsec"][1]
    count = TWO_PI / resolution
    names = [k.name.lower() for k in PAPER_KINDS]
    lines = [f"{'encoder':<18}{'vs':<14}" + "".join(f"{n:>36}" for n in names) + f"{'conv/prop':>11}"]
    for r in rows:
        cells = "".join(f"{v:>12.3e} rad{v / arcsec:>10.3e} as{v / count:>8.4f} ct" for v in
                        (r.rmse[n] for n in names))
        lines.append(f"{r.encoder:<18}{r.metric:<14}{cells}{r.rmse['conventional'] / r.rmse['proposed']:>10.1f}x")
    return "\n".join(lines)
