"""Record-at-a-time references for the column reader's scores: the JSON messages, one dict at a time.

The service reads its logs through :mod:`hil.log.columns_read` (numpy blocks); these walk the JSON records the
other way (``RunLogReader.messages`` / the mcap library's own reader), so tests compare two implementations.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from hil.analysis.scoring import Scores
from hil.log.errors import LogError
from hil.log.truth import TOPIC as TRUTH_TOPIC
from hil.run.metrics import ErrorStats

__all__ = ["TRUTH_TOPIC", "TruthAligner", "read_truth", "score"]


class TruthAligner:
    """The true link angle at a cycle: truth record i is SYNC i, and cycle k was sampled at SYNC ``k``.

    Matched by the ``cycle`` field, not by position (cycles may be missing from a run log). Cycles must increase.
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
          truth: Iterable[Mapping[str, Any]] | None = None) -> Scores:
    """Errors accumulated over /hil/cycle records (and, aligned by SYNC index, /plant/truth records) after
    ``settle`` seconds, one sample at a time."""
    s = Scores(tuple(observers), {n: ErrorStats() for n in observers},
               {n: ErrorStats() for n in observers} if truth is not None else {})
    keys = [f"{n}_theta_l" for n in observers]
    aligner = TruthAligner(truth) if truth is not None else None
    for c in cycles:
        true_l = aligner.theta_l(int(c["cycle"])) if aligner is not None else math.nan
        if c["t"] < settle:
            continue
        for key, n in zip(keys, observers, strict=True):
            s.vs_encoder[n].add(c[key] - c["theta_l"])
            if not math.isnan(true_l):
                s.vs_truth[n].add(c[key] - true_l)
    s.truth_cycles = aligner.matched if aligner is not None else 0
    return s


def read_truth(path: Path) -> list[dict[str, Any]]:
    """All ``/plant/truth`` records of an MCAP file through the mcap library, each with its ``log_time`` [ns]."""
    out = []
    try:
        with open(path, "rb") as f:
            for _schema, _channel, message in make_reader(f).iter_messages(topics=[TRUTH_TOPIC]):
                record = json.loads(message.data)
                record["log_time"] = message.log_time
                out.append(record)
    except (OSError, ValueError) as exc:
        raise LogError(f"{path}: cannot read truth log: {exc}") from None
    return out
