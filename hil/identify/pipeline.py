"""The whole identification: friction map → FRF → identifiability → grey-box fit → validation → design.

Pure computation on the records (:func:`identify`); the command (:mod:`hil.cli.identify`) runs the experiments
and writes what this returns (:mod:`hil.identify.report`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from hil.config import Config
from hil.identify import greybox
from hil.identify.design import ExperimentKind, design
from hil.identify.frf import Features, FrequencyResponse, estimate, features
from hil.identify.friction import NAMES as FRICTION_NAMES
from hil.identify.friction import FrictionFit, fit_friction, friction_map
from hil.identify.identifiability import SPLIT, Verdict, statistical, structural
from hil.identify.record import Record
from hil.identify.stats import Estimate
from observer.errors import ConfigError, HilError
from observer.model import friction_and_slope_c, friction_coefficients
from observer.params import PlantParams

# s: the validation record is simulated in segments of at most this long, each from its measured angles and estimated
# speeds (at 1 s, a stick-slip phase of f_c x 1.5 made the simulation from central-difference speeds diverge: -50 %)
VALIDATION_SEGMENT = 0.2
HORIZON_EFOLDS = 5.0  # a segment is at most this many e-folding times 1/λ of the friction's open-loop divergence
EXCITED = 0.05  # |S_ur|/S_rr below this on a line: the applied torque did not carry the excitation there


class FitError(HilError, ArithmeticError):
    """The fit did not converge: nothing is written."""


@dataclass(frozen=True, slots=True)
class Validation:
    fit_motor: float  # NRMSE fit % of θm
    fit_load: float
    prior_fit_motor: float  # the same with the configured plant
    prior_fit_load: float
    horizon: float  # s: each segment is simulated this long from its measured start
    divergence: float  # 1/s: λ of validation_horizon, the fastest open-loop growth along the record
    t: np.ndarray
    theta_m: np.ndarray
    theta_l: np.ndarray
    sim_m: np.ndarray
    sim_l: np.ndarray


@dataclass(frozen=True, slots=True)
class Identification:
    prior: PlantParams
    identified: PlantParams  # every key: fitted where determined, configured where not
    written: dict[str, Estimate]  # the keys identified.yaml sets
    kept: dict[str, str]  # key → why it is kept at the configured value
    verdicts: tuple[Verdict, ...]
    friction: FrictionFit
    frf: FrequencyResponse
    features: Features
    greybox: greybox.GreyBoxFit
    validation: Validation | None
    cpu_s: float



def identify(cfg: Config, records: dict[ExperimentKind, Record]) -> Identification:
    """Fit the plant to the records (friction and FRF needed; validation used when there).

    On one BLAS thread: the fit's linear algebra is small, and OpenBLAS's threads spin between its calls (on the
    300 Hz plant with f_c × 1.5: 67 s of CPU in 42 s on two threads, 34 s in 34 s on one)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _identify(cfg, records)


def _identify(cfg: Config, records: dict[ExperimentKind, Record]) -> Identification:
    t0 = time.process_time()
    for need in (ExperimentKind.FRICTION, ExperimentKind.FRF):
        if need not in records:
            raise ConfigError(f"the {need.label} record is missing (run --experiment {need.label}, or give its log "
                              "with --from)")
    prior = cfg.plant
    opts = cfg.identify.fit
    # 1. friction, held from here on
    fmap = friction_map(records[ExperimentKind.FRICTION], design(cfg, ExperimentKind.FRICTION), cfg)
    ffit = fit_friction(fmap, prior, opts.starts)
    kept: dict[str, str] = {}
    written: dict[str, Estimate] = {}
    verdicts: list[Verdict] = []
    fric = {}
    for v, e in zip(statistical(ffit.estimates, opts.max_interval), ffit.estimates, strict=True):
        verdicts.append(v)
        if v.determined and ffit.converged:
            fric[e.name] = e.value
            written[e.name] = e
        else:
            kept[e.name] = v.reason if ffit.converged else "the friction fit did not converge"
    start = dataclasses.replace(prior, **fric)
    # 2. the FRF, with the friction taken out
    d_frf = design(cfg, ExperimentKind.FRF)
    fr = estimate(records[ExperimentKind.FRF], d_frf, start)
    weak = np.abs(_torque_share(records[ExperimentKind.FRF], d_frf, fr)) < EXCITED
    if weak.any():
        f = fr.f[weak]
        raise ConfigError(f"{records[ExperimentKind.FRF].source}: no excitation at {f.min():g}–{f.max():g} Hz "
                          f"({int(weak.sum())} lines: the applied torque carried < {100 * EXCITED:g} % of the multisine)")
    feats = features(fr)
    if feats.j_m is not None and feats.j_l is not None and feats.k1 is not None:
        start = dataclasses.replace(start, J_m=feats.j_m, J_l=feats.j_l, k1=feats.k1)
    else:  # a rigid shaft at this rate: the mass line scales both inertias
        s = feats.j_total / (prior.J_m + prior.J_l)
        start = dataclasses.replace(start, J_m=prior.J_m * s, J_l=prior.J_l * s)
    # 3. what the records cannot determine
    dyn = [records[ExperimentKind.FRF], records[ExperimentKind.FRICTION]]
    struct = structural(dyn, start, feats.resonance, cfg.loop.rate)
    verdicts.extend(struct)
    free = ["J_m", "J_l", "D"]
    for v in struct:
        if v.name == SPLIT:  # only the sum: one factor on both inertias
            free = [greybox.SUM if k == "J_m" else k for k in free if k != "J_l"]
            continue
        if v.name in free and not v.determined:
            free.remove(v.name)
        if v.determined:
            if v.name not in free:
                free.append(v.name)
        else:
            kept[v.name] = v.reason
            start = dataclasses.replace(start, **{v.name: getattr(prior, v.name)})
    # 4. the grey-box fit; what its intervals do not determine goes back to the configured value, and it runs again
    seg = greybox.segments(dyn, opts.segment)
    held = _held_friction(ffit, written)
    fit = greybox.fit(seg, start, tuple(free), opts.starts, held=held)
    stat = statistical(fit.estimates, opts.max_interval)
    undetermined = [v for v in stat if not v.determined]
    if undetermined:  # (a first fit with a flat direction may stop at its evaluation limit: the refit decides)
        for v in undetermined:
            kept[v.name] = v.reason
            names = ("J_m", "J_l") if v.name == greybox.SUM else (v.name,)
            start = dataclasses.replace(start, **{k: getattr(prior, k) for k in names})
        free = [k for k in free if k not in kept]
        first = fit
        fit = greybox.fit(seg, start, tuple(free), opts.starts, held=held) if free else first
        stat = [*undetermined, *statistical(fit.estimates, opts.max_interval)]
    verdicts.extend(stat)
    if not fit.converged:
        raise FitError(f"the grey-box fit did not converge ({fit.message}; residual {fit.rms_counts:.3g} counts RMS "
                       f"over {fit.samples} samples): nothing written")
    ffit, written, kept = _refit_friction(cfg, records, fit.params, ffit, written, kept, verdicts)
    for e in fit.estimates:
        if e.name == greybox.SUM and e.name not in kept:  # the sum only: neither inertia is written
            for k in ("J_m", "J_l"):
                kept[k] = (f"only J_m + J_l = {e.value:.6g} kg m^2 (95 %: ±{100 * e.relative:.2g} %) is determined (the "
                           "shaft is rigid to these records): set the two so that they sum to it")
            start = dataclasses.replace(start, J_m=prior.J_m, J_l=prior.J_l)
        elif e.name not in kept:
            written[e.name] = e
    identified = dataclasses.replace(prior, **{k: e.value for k, e in written.items()})
    val = _validate(cfg, records.get(ExperimentKind.VALIDATION), identified, prior)
    return Identification(prior, identified, written, kept, tuple(verdicts), ffit, fr, feats, fit, val,
                          time.process_time() - t0)


def _held_friction(ffit: FrictionFit, written: dict[str, Estimate]) -> tuple[tuple[str, ...], np.ndarray]:
    """The friction parameters the grey-box fit holds at their estimates, and their covariance."""
    idx = [i for i, k in enumerate(FRICTION_NAMES) if k in written]
    return tuple(FRICTION_NAMES[i] for i in idx), ffit.cov[np.ix_(idx, idx)]


def _refit_friction(cfg: Config, records: dict[ExperimentKind, Record], fitted: PlantParams, first: FrictionFit,
                    written: dict[str, Estimate], kept: dict[str, str], verdicts: list[Verdict]
                    ) -> tuple[FrictionFit, dict[str, Estimate], dict[str, str]]:
    """The friction map again with the fitted J_m + J_l in its momentum balance (the first used the configured one,
    which may be 40 % off: the plateaus' residual accelerations then bias the map), and its fit again."""
    fmap = friction_map(records[ExperimentKind.FRICTION], design(cfg, ExperimentKind.FRICTION), cfg,
                        j_sum=fitted.J_m + fitted.J_l)
    ffit = fit_friction(fmap, dataclasses.replace(cfg.plant, **{e.name: e.value for e in first.estimates}),
                        cfg.identify.fit.starts)
    written = {k: v for k, v in written.items() if k not in FRICTION_NAMES}
    kept = {k: v for k, v in kept.items() if k not in FRICTION_NAMES}
    verdicts[:] = [v for v in verdicts if v.name not in FRICTION_NAMES]
    for v, e in zip(statistical(ffit.estimates, cfg.identify.fit.max_interval), ffit.estimates, strict=True):
        verdicts.append(v)
        if v.determined and ffit.converged:
            written[e.name] = e
        else:
            kept[e.name] = v.reason if ffit.converged else "the friction fit did not converge"
    return ffit, written, kept


def _torque_share(rec: Record, d, fr: FrequencyResponse) -> np.ndarray:  # type: ignore[no-untyped-def]
    """|S_ur|/S_rr per line: 1 where the applied torque carried the excitation."""
    p = d.period
    r_full = np.concatenate([[0.0], d.excitation[:-1]])
    at = np.asarray([np.arange(w, w + p) for w in d.windows])
    r = r_full[at]
    u = rec.tau[at - rec.first_cycle]
    bins = np.rint(d.lines * p * rec.dt).astype(int)
    fr_, fu = (np.fft.rfft(x - x.mean(axis=1, keepdims=True), axis=1)[:, bins] for x in (r, u))
    return np.abs(np.mean(fu * np.conj(fr_), axis=0)) / np.maximum(np.mean(np.abs(fr_) ** 2, axis=0), 1e-300)


def validation_horizon(p: PlantParams, rec: Record) -> tuple[float, float]:
    r"""(horizon [s], λ [1/s]) of the validation's simulation. Past the Stribeck peak friction's slope is negative,
    and an open-loop simulation there (the recorded torques, no controller) amplifies any error of the model by
    e^{λt} with

    .. math:: \lambda = \max\Big(0,\ \max_k \frac{-F_m'(\omega_k)}{J_m + J_l}\Big)

    over the speeds ω_k the record's motor went through (the rigid body: stick-slip is slow beside the shaft).
    The horizon is ``HORIZON_EFOLDS``/λ, at most ``VALIDATION_SEGMENT``, as MATLAB's ``compare`` takes a k-step
    prediction horizon for a plant that is not stable open loop. On the 300 Hz plant with f_c × 1.5, λ = 53/s:
    f_c 0.33 % off alone put the fit over 0.2 s segments at 93 % (one segment through the peak grew to 0.14 rad)
    and the true plant at 99.9999 %; over 0.094 s the identified plant's is 99.9 %.
    """
    speed = np.diff(rec.theta_m)[rec.valid[1:] & rec.valid[:-1]] / rec.dt
    k = friction_coefficients(p)  # F_m' of the observers' and the plant's one implementation
    steepest = max((-friction_and_slope_c(k, float(w))[1] for w in np.unique(speed)), default=0.0)
    lam = max(0.0, steepest) / (p.J_m + p.J_l)
    horizon = VALIDATION_SEGMENT if lam == 0.0 else min(VALIDATION_SEGMENT, HORIZON_EFOLDS / lam)
    return max(horizon, 4 * rec.dt), lam


def _validate(cfg: Config, rec: Record | None, identified: PlantParams, prior: PlantParams) -> Validation | None:
    if rec is None:
        return None
    horizon, lam = validation_horizon(identified, rec)
    seg = greybox.segments([rec], horizon, max_samples=10**9)
    sim = greybox.simulate(seg, identified)
    sim0 = greybox.simulate(seg, prior)
    idx = np.concatenate([np.arange(s + 1, s + n + 1) for s, n in zip(seg.starts, seg.lengths, strict=True)])
    fit_m = greybox.nrmse_fit(seg.theta_m[idx], sim[idx, 1])
    fit_l = greybox.nrmse_fit(seg.theta_l[idx], sim[idx, 0])
    p_m = greybox.nrmse_fit(seg.theta_m[idx], sim0[idx, 1])
    p_l = greybox.nrmse_fit(seg.theta_l[idx], sim0[idx, 0])
    t = (rec.first_cycle + idx) * rec.dt
    return Validation(fit_m, fit_l, p_m, p_l, horizon, lam, t, seg.theta_m[idx], seg.theta_l[idx], sim[idx, 1], sim[idx, 0])


def rel_error(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else math.inf


__all__ = ["FRICTION_NAMES", "FitError", "Identification", "Validation", "identify"]
