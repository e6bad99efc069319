"""Independent reference: the plant (1)-(3) integrated by scipy Radau under a discrete PID.

Written from the paper's equations directly (not through ``observer.model``) so that tests compare two
implementations. Torque is held constant over each control period (zero-order hold, as a drive applies it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.integrate import solve_ivp

from observer.params import PlantParams


def k_paper(p: PlantParams, th_l: float, th_m: float) -> float:
    """K(θl, θm) of (3), branch by branch as printed."""
    d = th_m - th_l
    if d < -p.theta_B:
        return -p.k1 * p.theta_B - p.k2 * p.theta_B**3 - (p.k1 + 3 * p.k2 * p.theta_B**2) * (-th_m + th_l - p.theta_B)
    if d > p.theta_B:
        return p.k1 * p.theta_B + p.k2 * p.theta_B**3 + (p.k1 + 3 * p.k2 * p.theta_B**2) * (th_m - th_l - p.theta_B)
    return p.k1 * d + p.k2 * d**3


def dk_paper(p: PlantParams, th_l: float, th_m: float) -> float:
    d = abs(th_m - th_l)
    return p.k1 + 3 * p.k2 * min(d, p.theta_B) ** 2


def fm_paper(p: PlantParams, w: float) -> float:
    """F_m(ω) of (2)."""
    return p.f_v * w + p.f_c * (p.mu_k + (1 - p.mu_k) / math.cosh(p.beta * w)) * math.tanh(p.alpha * w)


def dfm_paper(p: PlantParams, w: float, h: float = 1e-7) -> float:
    return (fm_paper(p, w + h) - fm_paper(p, w - h)) / (2 * h)


def rhs(p: PlantParams, tau_m: float, tau_l: float):  # type: ignore[no-untyped-def]
    def f(_t: float, x: np.ndarray) -> np.ndarray:
        th_l, w_l, th_m, w_m = x
        k = k_paper(p, th_l, th_m)
        g = p.mgl * math.sin(th_l)
        return np.array([
            w_l,
            (p.D * (w_m - w_l) + k - g + tau_l) / p.J_l,
            w_m,
            (p.D * (w_l - w_m) - k - fm_paper(p, w_m) + tau_m) / p.J_m,
        ])

    def jac(_t: float, x: np.ndarray) -> np.ndarray:
        th_l, _w_l, th_m, w_m = x
        dk = dk_paper(p, th_l, th_m)
        dg = p.mgl * math.cos(th_l)
        return np.array([
            [0, 1, 0, 0],
            [(-dk - dg) / p.J_l, -p.D / p.J_l, dk / p.J_l, p.D / p.J_l],
            [0, 0, 0, 1],
            [dk / p.J_m, p.D / p.J_m, -dk / p.J_m, (-p.D - dfm_paper(p, w_m)) / p.J_m],
        ])

    return f, jac


def radau_step(p: PlantParams, x0: np.ndarray, dt: float, tau_m: float, tau_l: float = 0.0,
               rtol: float = 1e-11, atol: float = 1e-15) -> np.ndarray:
    """State after ``dt`` from ``x0`` with constant torques, by Radau IIA."""
    f, jac = rhs(p, tau_m, tau_l)
    sol = solve_ivp(f, (0.0, dt), np.asarray(x0, float), method="Radau", rtol=rtol, atol=atol, jac=jac)
    if not sol.success:
        raise RuntimeError(sol.message)
    return np.asarray(sol.y[:, -1])


def radau_step_deflection(p: PlantParams, x0: np.ndarray, dt: float, tau_m: float, tau_l: float = 0.0,
                          rtol: float = 1e-11, atol: float = 1e-15) -> tuple[np.ndarray, float]:
    """Like :func:`radau_step`, but integrated in z = (θl, ωl, δ = θm − θl, ωm).

    Same equations, same Radau tolerances. In (θl, ωl, θm, ωm) the deflection is the difference of two angles of
    order 1, so k1·δ/J_m carries a rounding noise of k1·ulp(θ)/J_m ≈ 3e-7 rad/s² (Table 1); near a velocity reversal
    (|ω| → 0, tolerance → atol = 1e-15 rad/s) Radau then cuts its steps to ~1e-9 s and one period costs minutes
    (176 s measured). With δ a state of its own that rounding is gone.

    Returns
    -------
    x : (4,) state (θl, ωl, θm, ωm) after ``dt``
    delta : the deflection θm − θl after ``dt`` (without the cancellation of ``x[2] - x[0]``)
    """
    x0 = np.asarray(x0, float)

    def f(_t: float, z: np.ndarray) -> np.ndarray:
        th_l, w_l, d, w_m = z
        k = k_paper(p, 0.0, d)
        g = p.mgl * math.sin(th_l)
        return np.array([
            w_l,
            (p.D * (w_m - w_l) + k - g + tau_l) / p.J_l,
            w_m - w_l,
            (p.D * (w_l - w_m) - k - fm_paper(p, w_m) + tau_m) / p.J_m,
        ])

    def jac(_t: float, z: np.ndarray) -> np.ndarray:
        th_l, _w_l, d, w_m = z
        dk = dk_paper(p, 0.0, d)
        dg = p.mgl * math.cos(th_l)
        return np.array([
            [0, 1, 0, 0],
            [-dg / p.J_l, -p.D / p.J_l, dk / p.J_l, p.D / p.J_l],
            [0, -1, 0, 1],
            [0, p.D / p.J_m, -dk / p.J_m, (-p.D - dfm_paper(p, w_m)) / p.J_m],
        ])

    z0 = np.array([x0[0], x0[1], x0[2] - x0[0], x0[3]])
    sol = solve_ivp(f, (0.0, dt), z0, method="Radau", rtol=rtol, atol=atol, jac=jac)
    if not sol.success:
        raise RuntimeError(sol.message)
    z = sol.y[:, -1]
    return np.array([z[0], z[1], z[0] + z[2], z[3]]), float(z[2])


@dataclass
class Pid:
    """Discrete PID on motor position with clamping anti-windup (reference implementation for tests)."""

    kp: float = 20.0
    ki: float = 50.0
    kd: float = 0.5
    limit: float = 10.0
    integral: float = 0.0
    prev_error: float | None = None

    def __call__(self, error: float, dt: float) -> float:
        de = 0.0 if self.prev_error is None else (error - self.prev_error) / dt
        self.prev_error = error
        trial = self.integral + error * dt
        u = self.kp * error + self.ki * trial + self.kd * de
        if abs(u) <= self.limit:
            self.integral = trial
        else:
            u = math.copysign(self.limit, u)
        return u


@dataclass
class Run:
    t: np.ndarray  # (N+1,) sample instants [s]
    x: np.ndarray  # (N+1, 4) true state at each sample
    tau: np.ndarray  # (N,) motor torque held over [t_k, t_k+1)


def pid_sine_run(p: PlantParams, rate: float = 1000.0, duration: float = 6.0, amplitude: float = 1.0,
                 frequency: float = 0.5, resolution: int | None = 1 << 23, rtol: float = 1e-10,
                 atol: float = 1e-14) -> Run:
    """PID (kp 20, ki 50, kd 0.5, ±10 N m) tracking ``amplitude·sin(2π f t)`` from rest.

    The PID reads the motor encoder (quantised to ``resolution`` counts/rev, or exact with ``None``).
    """
    dt = 1.0 / rate
    n = round(duration * rate)
    x = np.zeros((n + 1, 4))
    tau = np.zeros(n)
    pid = Pid()
    for k in range(n):
        th_m = x[k, 2]
        if resolution is not None:
            th_m = round(th_m * resolution / (2 * math.pi)) * 2 * math.pi / resolution
        ref = amplitude * math.sin(2 * math.pi * frequency * k * dt)
        tau[k] = pid(ref - th_m, dt)
        x[k + 1] = radau_step(p, x[k], dt, tau[k], 0.0, rtol, atol)
    return Run(np.arange(n + 1) * dt, x, tau)


def jittered_instants(rate: float, duration: float, seed: int) -> np.ndarray:
    """Sample instants t_k = kΔt + j_k of a SYNC that leaves late: j_k = 20 µs·|N(0, 1)|, and in 2 % of the periods
    up to 400 µs more (a scheduling outlier); t_0 = 0. Increasing: h_k = t_k − t_{k−1} lies in (0.5Δt, 1.5Δt)."""
    rng = np.random.default_rng(seed)
    n = round(duration * rate)
    late = 20e-6 * np.abs(rng.standard_normal(n + 1))
    late += np.where(rng.random(n + 1) < 0.02, rng.uniform(0.0, 400e-6, n + 1), 0.0)
    late[0] = 0.0
    return np.arange(n + 1) / rate + late


def pid_sine_run_at(p: PlantParams, t: np.ndarray, rate: float = 1000.0, amplitude: float = 1.0,
                    frequency: float = 0.5, resolution: int | None = 1 << 23, rtol: float = 1e-10,
                    atol: float = 1e-14) -> Run:
    """:func:`pid_sine_run` on the sample instants ``t``: the drives sample at t_k and apply the torque from t_k to
    t_{k+1}; the PID runs at its nominal period 1/``rate`` on the k-th reference point, as the loop does."""
    dt = 1.0 / rate
    n = len(t) - 1
    x = np.zeros((n + 1, 4))
    tau = np.zeros(n)
    pid = Pid()
    for k in range(n):
        th_m = x[k, 2]
        if resolution is not None:
            th_m = round(th_m * resolution / (2 * math.pi)) * 2 * math.pi / resolution
        ref = amplitude * math.sin(2 * math.pi * frequency * k * dt)
        tau[k] = pid(ref - th_m, dt)
        x[k + 1] = radau_step(p, x[k], float(t[k + 1] - t[k]), tau[k], 0.0, rtol, atol)
    return Run(np.asarray(t, dtype=float), x, tau)


class Steppable(Protocol):
    """Anything advanced one control period at a time (``sim_plant.plant.Plant``)."""

    @property
    def state(self) -> tuple[float, float, float, float]: ...

    def advance(self, dt: float, tau_m: float, tau_l: float) -> None: ...


def pid_sine_track(plant: Steppable, n: int, rate: float = 1000.0, amplitude: float = 1.0, frequency: float = 0.5,
                   resolution: int | None = 1 << 23) -> Run:
    """Close the :class:`Pid` loop of :func:`pid_sine_run` around ``plant`` for ``n`` periods (no load torque).

    The plant integrates itself; this only records its state at every period boundary and the torques it was given.
    """
    dt = 1.0 / rate
    x = np.zeros((n + 1, 4))
    tau = np.zeros(n)
    x[0] = plant.state
    pid = Pid()
    for k in range(n):
        th_m = float(x[k, 2])
        if resolution is not None:
            th_m = round(th_m * resolution / (2 * math.pi)) * 2 * math.pi / resolution
        tau[k] = pid(amplitude * math.sin(2 * math.pi * frequency * k * dt) - th_m, dt)
        plant.advance(dt, float(tau[k]), 0.0)
        x[k + 1] = plant.state
    return Run(np.arange(n + 1) * dt, x, tau)
