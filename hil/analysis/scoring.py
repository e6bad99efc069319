"""Link-position errors of every observer against the load encoder and the emulator's true link angle.

Shared by the ``hil run`` summary and ``hil replay``: one implementation of the paper's metric. Errors count after
``settle`` seconds (the observers' slowest error mode is ≈ 1 s with Table 2's gain), beside the rigid baseline.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hil.log.truth import TOPIC as TRUTH_TOPIC  # the emulator's truth log names its topics
from hil.log.truth import TOPIC_COLUMNS as TRUTH_COLUMNS_TOPIC
from hil.run.metrics import ErrorStats

__all__ = ["TRUTH_COLUMNS_TOPIC", "TRUTH_TOPIC", "Scores", "TruthAligner", "score"]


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


class TruthAligner:
    """The true link angle at a cycle: truth record i is SYNC i, and cycle k was sampled at SYNC ``k``.

    Cycles may be missing from the run log (the loop logs no record while it waits for the very first TPDOs), so
    records are matched by the ``cycle`` field, not by position. Cycles must come in increasing order.
    """

    __slots__ = ("_it", "_next", "_rec", "matched")

    def __init__(self, truth: Iterable[Mapping[str, Any]]) -> None:
        self._it = iter(truth)
        self._next = 0  # index of the record that next(self._it) returns
        self._rec: Mapping[str, Any] | None = None
        self.matched = 0

    def theta_l(self, cycle: int) -> float:
        """θl of truth record ``cycle``, NaN when the truth log has no such record."""
        while self._next <= cycle:
            self._rec = next(self._it, None)
            if self._rec is None:
                return math.nan
            self._next += 1
        if self._rec is None or self._next != cycle + 1:
            return math.nan
        self.matched += 1
        return float(self._rec["theta_l"])


def score(cycles: Iterable[Mapping[str, Any]], observers: Sequence[str], settle: float,
          truth: Iterable[Mapping[str, Any]] | None = None, *, truth_by_row: bool = False) -> Scores:
    """Accumulate errors over a stream of /hil/cycle records (and, aligned by SYNC index, /plant/truth records).

    Cycle k of the loop is SYNC k of the emulator (no SYNC is sent before the loop starts), so truth record k is
    the true state at the instant cycle k's encoders were sampled (see :class:`TruthAligner`). With
    ``truth_by_row`` the truth rows are already aligned with ``cycles``, one each (replay aligns them itself).
    """
    s = Scores(tuple(observers), {n: ErrorStats() for n in observers},
               {n: ErrorStats() for n in observers} if truth is not None else {})
    keys = [f"{n}_theta_l" for n in observers]
    enc = [s.vs_encoder[n] for n in observers]
    tru = [s.vs_truth[n] for n in observers] if truth is not None else []
    aligner = TruthAligner(truth) if truth is not None and not truth_by_row else None
    rows = iter(truth) if truth is not None and truth_by_row else None
    matched = 0
    for c in cycles:
        if aligner is not None:
            true_l = aligner.theta_l(int(c["cycle"]))
        elif rows is not None:
            rec = next(rows, None)
            true_l = math.nan if rec is None else float(rec["theta_l"])
            matched += rec is not None
        else:
            true_l = math.nan
        if c["t"] < settle:
            continue
        theta_l = c["theta_l"]
        for key, e in zip(keys, enc, strict=True):
            e.add(c[key] - theta_l)
        if truth is not None and not math.isnan(true_l):
            for key, e in zip(keys, tru, strict=True):
                e.add(c[key] - true_l)
    s.truth_cycles = aligner.matched if aligner is not None else matched
    return s
