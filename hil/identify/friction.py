r"""The friction map: the mean motor torque on each constant-velocity plateau, and friction (2) fitted to it.

At constant speed the shaft twists no further and the load side carries no torque (the model has no load-side
friction), so the mean motor torque over a plateau is F_m at the plateau's speed. What remains of an acceleration
over the window is taken out by the momentum balance

.. math:: \bar F = \bar\tau - J_\Sigma\,\frac{\omega(t_1) - \omega(t_0)}{t_1 - t_0},

with J_Σ = J_m + J_l of the configured plant (the correction is a small fraction of the friction; the speeds at
the window's ends are central differences of the motor encoder averaged over ±10 samples). Each plateau's
standard error comes from ten sub-blocks of its window.

The model of a plateau's torque is the mean of F_m over the motor's speeds during it (the encoder's difference
over each period), not F_m at its mean speed: at creep speeds the loop's lag settles slowly (friction's slope,
α·f_c = 7.5 N m s/rad at rest, damps it), the speed drifts along the plateau, and F_m of the mean speed was 3–6 %
above the mean torque where tanh(αω) bends. That needs speeds the encoder resolves: on a soft shaft the Stribeck
slope, negative at a few rad/s, can excite the shaft's resonance (friction-induced vibration: on
``configs/soft_shaft.yaml`` the motor's speed swings between
0 and 19 rad/s at ~130 Hz), and F_m of the mean speed is then 6 % off the mean torque. The momentum balance holds
whatever the motion, but a vibration at 130 Hz sampled at 1 kHz is not resolved well enough for the mean of F_m
over it, where F_m changes by 1 N m within 0.2 rad/s of zero speed. So a plateau whose speed ripple — the RMS of
the speed about its 20 ms moving mean — exceeds ``VIBRATION`` of its speed is left out of the fit and reported.

The fit is weighted least squares of

.. math:: F_m(\omega) = f_v\,\omega + f_c\big(\mu_k + (1-\mu_k)\,\mathrm{sech}(\beta\omega)\big)\tanh(\alpha\omega)

over (f_c, f_v, μ_k, α, β) — positive ones on a log scale, μ_k on a logit scale — by ``scipy.optimize.least_squares``
(trust-region reflective) from the configured values and from ``starts − 1`` points scattered around them; the best
is kept, with standard errors from (JᵀJ)⁻¹s² (the plateaus are independent) and Student's t with n − 5 degrees of
freedom for the interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from hil.config import Config
from hil.identify.design import Design
from hil.identify.record import Record
from hil.identify.stats import Z95, Estimate, covariance
from observer.errors import ConfigError
from observer.params import PlantParams

NAMES = ("f_c", "f_v", "mu_k", "alpha", "beta")
_BLOCKS = 10
VIBRATION = 0.25  # of a plateau's speed: the ripple above which it is left out (see the module docstring)
_RIPPLE_WINDOW = 0.02  # s
_EDGE = 10  # samples either side of a window's end for its speed


@dataclass(frozen=True, slots=True)
class FrictionMap:
    speed: np.ndarray  # rad/s, the mean speed of each plateau
    torque: np.ndarray  # N m, the friction torque measured there
    se: np.ndarray  # N m, its standard error
    ripple: np.ndarray  # rad/s, the RMS of the motor's speed about its 20 ms moving mean
    speeds: tuple[np.ndarray, ...]  # rad/s, the motor's speed over each period of each plateau
    vibrating: np.ndarray  # bool: left out of the fit (ripple > VIBRATION of the speed)

    def model(self, params: dict[str, float] | PlantParams, use: np.ndarray | None = None) -> np.ndarray:
        """The model's torque of each plateau (of those ``use`` marks): the mean of F_m over its speeds."""
        keep = np.ones(len(self.speeds), dtype=bool) if use is None else use
        chosen = [v for v, u in zip(self.speeds, keep, strict=True) if u]
        f = friction_curve(params, np.concatenate(chosen))
        lengths = np.array([v.shape[0] for v in chosen])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        return np.add.reduceat(f, starts) / lengths


@dataclass(frozen=True, slots=True)
class FrictionFit:
    map: FrictionMap
    estimates: tuple[Estimate, ...]
    residuals: np.ndarray  # N m, measured minus fitted, per plateau
    rms: float  # N m
    starts: int
    converged: bool
    cov: np.ndarray  # covariance of (f_c, f_v, mu_k, alpha, beta) [their units], as NAMES (no Student widening)

    def value(self, name: str) -> float:
        return next(e.value for e in self.estimates if e.name == name)


def friction_curve(p: PlantParams | dict[str, float], omega: np.ndarray) -> np.ndarray:
    """F_m(ω) of (2) for an array of speeds (the same formula as :func:`observer.model.friction`)."""
    g = (lambda k: getattr(p, k)) if isinstance(p, PlantParams) else p.__getitem__
    w = np.asarray(omega, dtype=float)
    sech = 1.0 / np.cosh(np.clip(g("beta") * w, -700, 700))
    return g("f_v") * w + g("f_c") * (g("mu_k") + (1 - g("mu_k")) * sech) * np.tanh(g("alpha") * w)


def friction_map(rec: Record, d: Design, cfg: Config, j_sum: float | None = None) -> FrictionMap:
    """Speed, friction torque and standard error of each plateau of the friction experiment; ``j_sum`` [kg m^2] for
    the momentum balance (default: the configured J_m + J_l; ``hil.identify.pipeline`` maps again with the fitted)."""
    j_sum = cfg.plant.J_m + cfg.plant.J_l if j_sum is None else j_sum
    dt = rec.dt
    speeds, torques, ses, ripples, samples = [], [], [], [], []
    for pl in d.plateaus:
        a, b = pl.start - rec.first_cycle, pl.stop - rec.first_cycle
        if a - _EDGE - 1 < 0 or b + _EDGE + 1 >= rec.theta_m.shape[0]:
            continue
        if not rec.valid[a - _EDGE - 1:b + _EDGE + 2].all():
            continue  # a gap in the window: the plateau is not used
        th = rec.theta_m
        speed = (th[b] - th[a]) / ((b - a) * dt)
        w0 = (th[a + _EDGE] - th[a - _EDGE]) / (2 * _EDGE * dt)
        w1 = (th[b + _EDGE] - th[b - _EDGE]) / (2 * _EDGE * dt)
        tau = rec.tau[a:b]
        mean = float(tau.mean()) - j_sum * (w1 - w0) / ((b - a) * dt)
        blocks = np.array_split(tau, _BLOCKS)
        se = float(np.std([blk.mean() for blk in blocks], ddof=1) / math.sqrt(_BLOCKS))
        v = np.diff(th[a:b + 1]) / dt
        n_avg = max(1, round(_RIPPLE_WINDOW / dt))
        smooth = np.convolve(v, np.ones(n_avg) / n_avg, mode="valid")
        ripple = float(np.sqrt(np.mean((v[n_avg // 2:n_avg // 2 + smooth.shape[0]] - smooth) ** 2)))
        speeds.append(speed)
        torques.append(mean)
        ses.append(se)
        ripples.append(ripple)
        samples.append(v)
    sp = np.asarray(speeds)
    # the floor: an encoder's rounding alone makes a ripple of ~q/(Δt√6)
    vib = np.asarray(ripples) > np.maximum(VIBRATION * np.abs(sp), 2 * rec.quantum / dt)
    used = sp[~vib]
    if used.shape[0] < len(NAMES) + 1:
        raise ConfigError(f"{rec.source}: the friction record has {used.shape[0]} usable plateaus ({int(vib.sum())} "
                          f"vibrating), the fit needs at least {len(NAMES) + 1}")
    if not (np.any(used > 0) and np.any(used < 0)):
        raise ConfigError(f"{rec.source}: the friction record has usable plateaus in one direction only")
    return FrictionMap(sp, np.asarray(torques), np.asarray(ses), np.asarray(ripples), tuple(samples), vib)


def _to_params(z: np.ndarray) -> dict[str, float]:
    return {"f_c": math.exp(z[0]), "f_v": math.exp(z[1]), "mu_k": 1.0 / (1.0 + math.exp(-z[2])),
            "alpha": math.exp(z[3]), "beta": math.exp(z[4])}


def _to_z(p: dict[str, float]) -> np.ndarray:
    mu = min(max(p["mu_k"], 1e-6), 1 - 1e-6)
    return np.array([math.log(max(p["f_c"], 1e-12)), math.log(max(p["f_v"], 1e-12)), math.log(mu / (1 - mu)),
                     math.log(max(p["alpha"], 1e-12)), math.log(max(p["beta"], 1e-12))])


def fit_friction(fmap: FrictionMap, prior: PlantParams, starts: int, seed: int = 0) -> FrictionFit:
    """Weighted least squares of (2) to the map, from the prior and ``starts − 1`` scattered points."""
    floor = 1e-4 * max(1.0, float(np.abs(fmap.torque).max()))  # a noise-free emulator gives SEs of ~0
    use = ~fmap.vibrating
    w = 1.0 / np.maximum(fmap.se[use], floor)
    speed, torque = fmap.speed[use], fmap.torque[use]

    def resid(z: np.ndarray) -> np.ndarray:
        return (fmap.model(_to_params(z), use) - torque) * w

    base = _to_z({k: getattr(prior, k) for k in NAMES})
    # the prior may have f_v or beta at 0: start such a parameter at a small share of the others
    if prior.f_v <= 0:
        base[1] = math.log(0.01 * max(prior.f_c, 1e-3) / max(float(np.abs(fmap.speed).max()), 1e-3))
    if prior.beta <= 0:
        base[4] = math.log(1.0 / max(float(np.abs(fmap.speed).max()), 1e-3))
    rng = np.random.default_rng(seed)
    best = None
    for i in range(starts):
        z0 = base if i == 0 else base + np.log(rng.uniform(0.5, 2.0, base.shape[0]))
        r = least_squares(resid, z0, method="trf", x_scale="jac", max_nfev=2000)
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    n, k = speed.shape[0], len(NAMES)
    cov_z = covariance(best.jac, best.fun, n - k)
    # s² has n − k degrees of freedom: the interval is Student's, written as a standard error that Z95 scales to it
    widen = float(student_t.ppf(0.975, max(1, n - k))) / Z95
    p = _to_params(best.x)
    # d p / d z: exp for the log-scaled ones, μ(1 − μ) for the logit
    grad = np.array([p["f_c"], p["f_v"], p["mu_k"] * (1 - p["mu_k"]), p["alpha"], p["beta"]])
    ests = tuple(Estimate(name, p[name], float(widen * grad[i] * math.sqrt(max(cov_z[i, i], 0.0))))
                 for i, name in enumerate(NAMES))
    fitted = fmap.model(p)
    res = fmap.torque - fitted
    cov = grad[:, None] * cov_z * grad[None, :]
    return FrictionFit(fmap, ests, res, float(np.sqrt(np.mean(res**2))), starts, bool(best.success), cov)
