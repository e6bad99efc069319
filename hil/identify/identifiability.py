"""Which parameters the records cannot determine, and why, as numbers — decided before anything is written.

Two kinds of verdict:

- **structural**, from the records before the fit: the shaft's stiffness needs a resonance below Nyquist or a
  deflection of many counts; the cubic term needs deflections where it carries a share of the shaft's torque;
  the break point θ_B needs deflections on both sides of it;
- **statistical**, after the fit: a parameter whose 95 % interval is wider than ``identify.fit.max_interval`` of
  its value is not determined by these records.

A parameter with either verdict is reported and kept at its configured value; the fit is then repeated without it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hil.identify.record import Record
from hil.identify.stats import Estimate
from observer.model import phi_coefficients
from observer.params import PlantParams

MIN_DEFLECTION_COUNTS = 100  # below: half a count is more than 0.5 % of the largest deflection
MIN_CUBIC_SHARE = 0.01  # of the shaft torque (RMS), in the record where it is largest
MIN_BREAK_SHARE = 0.05  # of the samples on each side of θ_B
SPLIT = "J_m/J_l"  # the verdict on the inertias' split (the grey-box fit then fits their sum, hil.identify.greybox.SUM)


@dataclass(frozen=True, slots=True)
class Verdict:
    name: str
    determined: bool
    reason: str  # one sentence with its numbers


def _phi(p: PlantParams, delta: np.ndarray) -> np.ndarray:
    tb, k2, _k3, k3tb2, k2tb3 = phi_coefficients(p)
    return np.where(np.abs(delta) <= tb, k2 * delta**3, k3tb2 * delta - np.sign(delta) * k2tb3)


def structural(records: Sequence[Record], prior: PlantParams, resonance: float | None, rate: float
               ) -> list[Verdict]:
    """The verdicts on k1, k2 and θ_B from the records' deflections (δ = θm − θl as the encoders read it) and
    the resonance (the FRF's, or the prior's where the FRF has none below Nyquist)."""
    q = records[0].quantum
    deltas = [r.theta_m[r.valid] - r.theta_l[r.valid] for r in records]
    deltas = [d - d[0] for d in deltas if d.shape[0]]  # both encoders read 0 at rest: a mounting offset is not a twist
    largest = max(float(np.abs(d).max()) for d in deltas) / q
    nyquist = 0.5 * rate
    seen = resonance is not None
    f_r = resonance if resonance is not None else math.sqrt(prior.k1 * (1 / prior.J_m + 1 / prior.J_l)) / (2 * math.pi)
    which = "the FRF's" if seen else "the configured model's: the FRF has none below Nyquist"
    out = []
    if f_r > nyquist and largest < MIN_DEFLECTION_COUNTS:
        out.append(Verdict("k1", False, f"the resonance ({_hz(f_r)}, {which}) is above Nyquist ({_hz(nyquist)}) and the largest "
                                        f"deflection was {largest:.0f} counts: k1 is known to ±{50 / max(largest, 0.5):.1f} % "
                                        f"at best (half a count of {largest:.0f})"))
        # a shaft this rigid to the records hides what acts only through its twist
        relax = prior.D / prior.k1
        out.append(Verdict("D", False, f"the shaft is rigid to these records (k1): D acts on a twist of at most "
                                       f"{largest:.0f} counts, whose mode relaxes in D/k1 = {relax * 1e3:.2g} ms against a "
                                       f"period of {1e3 / rate:.3g} ms"))
        out.append(Verdict(SPLIT, False, "the shaft is rigid to these records (k1): the motor and the link move as one, "
                                         "so only J_m + J_l is determined; both are scaled by one factor (the "
                                         "configured split kept)"))
    else:
        where = "below" if f_r <= nyquist else "above"
        out.append(Verdict("k1", True, f"the resonance ({_hz(f_r)}, {which}) is {where} Nyquist ({_hz(nyquist)}); the largest "
                                       f"deflection was {largest:.0f} counts"))
    shares = []
    for d in deltas:
        shaft = prior.k1 * d + _phi(prior, d)
        rms = float(np.sqrt(np.mean(shaft**2)))
        shares.append(float(np.sqrt(np.mean(_phi(prior, d) ** 2))) / rms if rms > 0 else 0.0)
    share = max(shares)
    out.append(Verdict("k2", share >= MIN_CUBIC_SHARE and prior.k2 > 0,
                       f"the cubic term carries {100 * share:.3g} % of the shaft torque (RMS) in the record where it "
                       f"carries most (configured k2 = {prior.k2:.3g} N m/rad^3; needed: {100 * MIN_CUBIC_SHARE:g} %)"))
    flat = np.concatenate(deltas)
    beyond = float(np.mean(np.abs(flat) > prior.theta_B))
    ok = MIN_BREAK_SHARE <= beyond <= 1 - MIN_BREAK_SHARE and share >= MIN_CUBIC_SHARE
    out.append(Verdict("theta_B", ok, f"|δ| exceeded θ_B ({math.degrees(prior.theta_B):.3g} deg) in {100 * beyond:.3g} "
                                       f"% of the samples (needed: {100 * MIN_BREAK_SHARE:g}–{100 - 100 * MIN_BREAK_SHARE:g} "
                                       "%, with the cubic term's share above)"))
    return out


def statistical(estimates: Sequence[Estimate], max_interval: float) -> list[Verdict]:
    """A verdict per estimate: determined when its 95 % half-interval is within ``max_interval`` of its value."""
    out = []
    for e in estimates:
        rel = e.relative
        out.append(Verdict(e.name, rel <= max_interval,
                           f"95 % interval ±{100 * rel:.3g} % of the value (written when within "
                           f"±{100 * max_interval:g} %)"))
    return out


def _hz(f: float) -> str:
    return f"{f / 1e3:.3g} kHz" if f >= 1e3 else f"{f:.3g} Hz"
