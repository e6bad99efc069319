r"""The time-domain grey-box fit: the emulator's own plant integrator (:mod:`sim_plant.simulate`) run under the
recorded torques, its encoder angles against the recorded ones.

The records are cut into segments of ``identify.fit.segment``; each is simulated from the state at its start — the
angles as the encoders read them, the two speeds free parameters of that segment (started at central differences)
— so a simulation error cannot grow over a whole record, as an open-loop simulation of a free rigid body under
friction would. The residuals are

.. math:: r = \big(\theta_{l}^{sim} - \theta_{l}^{enc},\ \theta_{m}^{sim} - \theta_{m}^{enc}\big)/q

over every sample of every segment, q one encoder count. ``scipy.optimize.least_squares`` (trust-region reflective)
minimises them over the plant parameters that are free — J_m, J_l, D, k1, k2, θ_B, each on a log scale around its
start — and the segments' speeds, with the Jacobian's sparsity given (a segment's speeds move its residuals only),
from the FRF's estimate and then from up to ``starts − 1`` points scattered ×U(0.7, 1.4) around it, until one ends
no lower than the best (by ``AGREE``): that start confirms the basin; friction is held at the friction map's fit.
The standard errors are the cluster-robust sandwich over segments
(:func:`hil.identify.stats.cluster_covariance`): within a segment the simulation error persists from sample to
sample, between segments (each from its own measured start) it does not. The held friction is itself an estimate
(covariance Σ_φ): its share is added as in a two-step estimator (Murphy and Topel),

.. math:: V_\theta \leftarrow V_\theta + G\,\Sigma_\varphi G^T,\qquad
          G = -(J^TJ)^{-1}J^T J_\varphi,

J_φ = ∂r/∂φ by central differences at the optimum (two simulations per friction parameter). Without it the
intervals of J_l and D held the truth in 16 of 20 seeds of torque noise (bench/identify.py --part coverage).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from hil.identify.record import Record
from hil.identify.stats import Estimate, cluster_covariance
from observer.params import PlantParams
from sim_plant.plant import Tolerance
from sim_plant.simulate import simulate_segments

DYNAMIC = ("J_m", "J_l", "D", "k1", "k2", "theta_B")
SUM = "J_m+J_l"  # a free parameter that scales both inertias by one factor (a shaft too rigid to split them)
# Looser than the emulator's own (1e-9 rad, 1e-10 rad, 1e-6 rad/s): 2x faster, its error 1e-8 rad over a segment
# is 1 % of a count, and the finite-difference steps (1e-3 in log p) move the angles far more than it.
FIT_TOLERANCE = Tolerance(theta=1e-8, deflection=1e-9, omega=1e-5)
DIFF_STEP = 1e-3
HELD_STEP = 1e-3  # relative central-difference step in a held parameter (as DIFF_STEP in log p)
AGREE = 0.01  # a further start whose cost is not this share below the best one's ends the starts
MAX_SAMPLES = 10_000  # of all segments together: the fit's cost is linear in them


@dataclass(frozen=True, slots=True)
class Segments:
    """Where the segments lie in the concatenated records, and what is measured there."""

    starts: np.ndarray
    lengths: np.ndarray
    theta_l: np.ndarray  # the concatenated records' encoder angles
    theta_m: np.ndarray
    tau_m: np.ndarray
    omega0: np.ndarray  # (S, 2): ωl, ωm at each start, from central differences
    dt: float
    quantum: float

    @property
    def samples(self) -> int:
        return int(self.lengths.sum())


@dataclass(frozen=True, slots=True)
class GreyBoxFit:
    params: PlantParams
    estimates: tuple[Estimate, ...]  # of the free parameters
    free: tuple[str, ...]
    rms_counts: float  # the residuals' RMS [counts]
    segments: int
    samples: int
    starts: int
    converged: bool
    message: str
    cpu_s: float
    nfev: int


def segments(records: Sequence[Record], seconds: float, max_samples: int = MAX_SAMPLES) -> Segments:
    """Cut the records into segments of ``seconds`` over their valid samples (evenly thinned to ``max_samples``)."""
    dt = records[0].dt
    length = max(4, round(seconds / dt))
    th_l, th_m, tau, starts = [], [], [], []
    offset = 0
    for rec in records:
        n = rec.theta_m.shape[0]
        ok = rec.valid
        k = 1
        while k + length + 1 <= n:
            if ok[k - 1:k + length + 1].all():
                starts.append(offset + k)
                k += length
            else:
                k += 1
        th_l.append(rec.theta_l)
        th_m.append(rec.theta_m)
        tau.append(rec.tau)
        offset += n
    if not starts:
        raise ValueError("no segment of both encoders without a gap")
    st = np.asarray(starts)
    if st.shape[0] * length > max_samples:
        keep = np.linspace(0, st.shape[0] - 1, max(1, max_samples // length)).round().astype(int)
        st = st[np.unique(keep)]
    tl, tm = np.concatenate(th_l), np.concatenate(th_m)
    w0 = np.stack([(tl[st + 1] - tl[st - 1]) / (2 * dt), (tm[st + 1] - tm[st - 1]) / (2 * dt)], axis=1)
    return Segments(st, np.full(st.shape[0], length), tl, tm, np.concatenate(tau), w0, dt, records[0].quantum)


class _Problem:
    def __init__(self, seg: Segments, base: PlantParams, free: tuple[str, ...]) -> None:
        self.seg = seg
        self.base = base
        self.free = free
        self.p0 = np.array([max(base.J_m + base.J_l if k == SUM else getattr(base, k), 1e-12) for k in free])
        n_res = 2 * seg.samples
        rows = np.concatenate([np.arange(s, s + n) for s, n in zip(np.cumsum(np.r_[0, seg.lengths[:-1]]),
                                                                  seg.lengths, strict=True)])
        self.index = seg.starts.repeat(seg.lengths) + (rows - np.repeat(np.cumsum(np.r_[0, seg.lengths[:-1]]),
                                                                       seg.lengths)) + 1
        sparsity = lil_matrix((n_res, len(free) + 2 * seg.starts.shape[0]), dtype=int)
        sparsity[:, :len(free)] = 1
        pos = 0
        for i, n in enumerate(seg.lengths):
            for half in (0, seg.samples):
                sparsity[half + pos:half + pos + n, len(free) + 2 * i:len(free) + 2 * i + 2] = 1
            pos += n
        self.sparsity = sparsity.tocsr()
        self.zeros = np.zeros_like(seg.tau_m)

    def params(self, x: np.ndarray) -> PlantParams:
        values = self.p0 * np.exp(x[:len(self.free)])
        out = {}
        for k, v, v0 in zip(self.free, values, self.p0, strict=True):
            if k == SUM:
                out["J_m"], out["J_l"] = self.base.J_m * v / v0, self.base.J_l * v / v0
            else:
                out[k] = float(v)
        return dataclasses.replace(self.base, **out)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        seg = self.seg
        w = x[len(self.free):].reshape(-1, 2)
        x0s = np.stack([seg.theta_l[seg.starts], w[:, 0], seg.theta_m[seg.starts], w[:, 1]], axis=1)
        out, _failed = simulate_segments(self.params(x), seg.starts, seg.lengths, x0s, seg.tau_m, self.zeros, seg.dt,
                                         FIT_TOLERANCE)
        sim = out[self.index]
        r = np.concatenate([sim[:, 0] - seg.theta_l[self.index], sim[:, 1] - seg.theta_m[self.index]]) / seg.quantum
        return np.where(np.isfinite(r), r, 1e6)  # a failed integration: far from anything measured

    def x0(self, scale: np.ndarray | None = None) -> np.ndarray:
        z = np.zeros(len(self.free)) if scale is None else np.log(scale)
        return np.concatenate([z, self.seg.omega0.ravel()])


def fit(seg: Segments, start: PlantParams, free: tuple[str, ...], starts: int, seed: int = 0,
        held: tuple[tuple[str, ...], np.ndarray] | None = None) -> GreyBoxFit:
    """Fit the ``free`` dynamic parameters (see the module docstring); the others stay as in ``start``.
    ``held``: names of held parameters that are estimates themselves, and their covariance (their units)."""
    t0 = time.process_time()
    prob = _Problem(seg, start, free)
    rng = np.random.default_rng(seed)
    best = None
    nfev = 0
    nk = len(free)
    for i in range(starts):
        x0 = prob.x0(None if i == 0 else rng.uniform(0.7, 1.4, nk))
        # first the segments' speeds alone, at the start's parameters: central differences miss a resonance's
        # share of them, and from those speeds the parameters' least squares found no basin (2650 counts RMS on
        # the soft shaft, against 0.8 at the truth with fitted speeds)
        z = x0[:nk]
        v = least_squares(lambda w, z=z: prob.residuals(np.concatenate([z, w])), x0[nk:], method="trf",
                          jac_sparsity=prob.sparsity[:, nk:], diff_step=DIFF_STEP, x_scale="jac", max_nfev=20)
        nfev += v.nfev
        r = least_squares(prob.residuals, np.concatenate([z, v.x]), method="trf", jac_sparsity=prob.sparsity,
                          diff_step=DIFF_STEP, x_scale="jac", max_nfev=100)
        nfev += r.nfev
        if best is not None and r.cost > best.cost * (1.0 - AGREE):
            best = r if r.cost < best.cost else best
            break  # a scattered start that ends no lower confirms the basin: the further ones would too
        best = r
    assert best is not None
    params = prob.params(best.x)
    jac = best.jac.tocsr() if hasattr(best.jac, "tocsr") else best.jac
    jtj = np.asarray((jac.T @ jac).todense()) if hasattr(jac, "todense") else jac.T @ jac
    # per segment: its residual rows (in both halves) times theirs of J
    scores = []
    pos = 0
    res = best.fun
    for n in seg.lengths:
        rows = np.r_[pos:pos + n, seg.samples + pos:seg.samples + pos + n]
        scores.append(np.asarray(jac[rows].T @ res[rows]).ravel())
        pos += n
    cov = cluster_covariance(jtj, np.asarray(scores))
    if held is not None and held[0]:
        g = _held_sensitivity(seg, start, free, best.x, jac, jtj, held[0])
        cov[:nk, :nk] += g @ held[1] @ g.T
    ests = []
    for i, k in enumerate(free):
        value = params.J_m + params.J_l if k == SUM else getattr(params, k)
        ests.append(Estimate(k, value, float(value * math.sqrt(max(cov[i, i], 0.0)))))
    rms = float(np.sqrt(np.mean(res**2)))
    return GreyBoxFit(params, tuple(ests), free, rms, int(seg.starts.shape[0]), seg.samples, starts,
                      bool(best.status > 0), str(best.message), time.process_time() - t0, nfev)


def _held_sensitivity(seg: Segments, start: PlantParams, free: tuple[str, ...], x: np.ndarray, jac,  # type: ignore[no-untyped-def]
                      jtj: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """G = d x̂ / d φ of the free parameters (log scale) for the held ``names`` φ: −(JᵀJ)⁻¹ Jᵀ J_φ."""
    cols = []
    for name in names:
        v = getattr(start, name)
        h = HELD_STEP * max(abs(v), 1e-12)
        plus = _Problem(seg, dataclasses.replace(start, **{name: v + h}), free).residuals(x)
        minus = _Problem(seg, dataclasses.replace(start, **{name: v - h}), free).residuals(x)
        cols.append((plus - minus) / (2 * h))
    j_phi = np.stack(cols, axis=1)
    dx = -np.linalg.pinv(jtj) @ np.asarray(jac.T @ j_phi)
    return dx[:len(free)]


def simulate(seg: Segments, p: PlantParams) -> np.ndarray:
    """(θl, θm) simulated from each segment's start with the plant ``p`` held: the start angles as measured, the
    start speeds estimated (as MATLAB's ``compare`` estimates initial conditions; the parameters are not touched)."""
    prob = _Problem(seg, p, ())
    r = least_squares(prob.residuals, prob.x0(), method="trf", jac_sparsity=prob.sparsity, diff_step=DIFF_STEP,
                      x_scale="jac", max_nfev=30)
    w = r.x.reshape(-1, 2)
    x0s = np.stack([seg.theta_l[seg.starts], w[:, 0], seg.theta_m[seg.starts], w[:, 1]], axis=1)
    out, _ = simulate_segments(p, seg.starts, seg.lengths, x0s, seg.tau_m, np.zeros_like(seg.tau_m), seg.dt,
                               FIT_TOLERANCE)
    return out


def nrmse_fit(measured: np.ndarray, simulated: np.ndarray) -> float:
    """MATLAB ``compare``'s fit %: 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) over the finite samples."""
    ok = np.isfinite(simulated) & np.isfinite(measured)
    y, yh = measured[ok], simulated[ok]
    return float(100.0 * (1.0 - np.linalg.norm(y - yh) / np.linalg.norm(y - y.mean())))
