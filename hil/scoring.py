"""Link-position errors of every observer against the load encoder and the emulator's true link angle.

Shared by the ``hil run`` summary and ``hil replay``: one implementation of the paper's metric. Errors count after
``settle`` seconds (the observers' slowest error mode is ≈ 1 s with Table 2's gain), beside the rigid baseline.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hil.metrics import ErrorStats

TRUTH_TOPIC = "/plant/truth"


@dataclass
class Scores:
    """ErrorStats per observer: against the load encoder, and against the truth when there is one."""

    observers: tuple[str, ...]
    vs_encoder: dict[str, ErrorStats] = field(default_factory=dict)
    vs_truth: dict[str, ErrorStats] = field(default_factory=dict)
    truth_cycles: int = 0

    def table(self, counts_per_rad: float) -> dict[str, Any]:
        out: dict[str, Any] = {"vs_load_encoder": {n: s.as_dict(counts_per_rad) for n, s in self.vs_encoder.items()}}
        if self.vs_truth:
            out["vs_true_link_angle"] = {n: s.as_dict(counts_per_rad) for n, s in self.vs_truth.items()}
        return out


def score(cycles: Iterable[Mapping[str, Any]], observers: Sequence[str], settle: float,
          truth: Iterable[Mapping[str, Any]] | None = None) -> Scores:
    """Accumulate errors over a stream of /hil/cycle records (and, aligned by SYNC index, /plant/truth records).

    Cycle k of the loop is SYNC k of the emulator (no SYNC is sent before the loop starts), so the k-th truth
    record is the true state at the instant the k-th cycle's encoders were sampled.
    """
    s = Scores(tuple(observers), {n: ErrorStats() for n in observers},
               {n: ErrorStats() for n in observers} if truth is not None else {})
    keys = [f"{n}_theta_l" for n in observers]
    enc = [s.vs_encoder[n] for n in observers]
    tru = [s.vs_truth[n] for n in observers] if truth is not None else []
    truth_iter = iter(truth) if truth is not None else None
    for c in cycles:
        true_l = math.nan
        if truth_iter is not None:
            rec = next(truth_iter, None)
            if rec is not None:
                true_l = float(rec["theta_l"])
                s.truth_cycles += 1
        if c["t"] < settle:
            continue
        theta_l = c["theta_l"]
        for key, e in zip(keys, enc, strict=True):
            e.add(c[key] - theta_l)
        if truth_iter is not None and not math.isnan(true_l):
            for key, e in zip(keys, tru, strict=True):
                e.add(c[key] - true_l)
    return s
