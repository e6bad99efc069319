"""Link-position errors of every observer against the load encoder and the emulator's true link angle.

Shared by the ``hil run`` summary (the estimates logged online) and ``hil replay`` (the replayed ones): one
implementation of the paper's metric, on column blocks of :mod:`hil.log.columns_read`. Errors count in a window
(the summary: after 1 s, the observers' slowest error mode with Table 2's gain), beside the rigid baseline:

.. math:: e_k = \\hat\\theta_{l,k} - \\theta_{l,k}, \\qquad
          \\mathrm{RMSE} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum_{k \\in W} e_k^2}
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hil.log.columns_read import CYCLES, Columns, TruthByCycle, batches, column_blocks
from hil.log.parts import Reader
from hil.run.metrics import ErrorStats
from hil.run.pipeline import Gap

__all__ = ["SETTLE", "Scores", "score_blocks", "score_log"]

SETTLE = 1.0  # s: the run summary's errors count from here (the observers' slowest error mode is ≈ 1 s)


@dataclass
class Scores:
    """ErrorStats per observer: against the load encoder, and against the truth when there is one."""

    observers: tuple[str, ...]
    vs_encoder: dict[str, ErrorStats] = field(default_factory=dict)
    vs_truth: dict[str, ErrorStats] = field(default_factory=dict)
    truth_cycles: int = 0

    @classmethod
    def empty(cls, observers: Sequence[str], truth: bool) -> Scores:
        names = tuple(observers)
        return cls(names, {n: ErrorStats() for n in names}, {n: ErrorStats() for n in names} if truth else {})

    def add_block(self, t: np.ndarray, theta_l: np.ndarray, estimates: Iterable[np.ndarray],
                  true_l: np.ndarray | None, window: tuple[float, float], gap: np.ndarray | None = None) -> None:
        """One block of cycles: times ``t`` [s], load encoder θl, each observer's θ̂l (in :attr:`observers`
        order), the true θl (NaN where the truth log has no record; None: no truth log), the gap marks (None: a
        log from before them). A cycle without a load sample has no encoder value to score against (the logged θl
        is the last one held over); against the truth it counts."""
        if true_l is not None:
            self.truth_cycles += int(np.count_nonzero(~np.isnan(true_l)))
        scored = (t >= window[0]) & (t <= window[1])
        if not scored.any():
            return
        have_truth = scored & ~np.isnan(true_l) if true_l is not None else scored
        sampled = scored & ((gap & Gap.LOAD) == 0) if gap is not None else scored
        enc = theta_l[sampled]
        for name, e in zip(self.observers, estimates, strict=True):
            self.vs_encoder[name].add_array(e[sampled] - enc)
            if true_l is not None:
                self.vs_truth[name].add_array(e[have_truth] - true_l[have_truth])

    def table(self, counts_per_rad: float) -> dict[str, Any]:
        out: dict[str, Any] = {"vs_load_encoder": {n: s.as_dict(counts_per_rad) for n, s in self.vs_encoder.items()}}
        if self.vs_truth:
            out["vs_true_link_angle"] = {n: s.as_dict(counts_per_rad) for n, s in self.vs_truth.items()}
        return out


def score_log(reader: Reader, observers: Sequence[str], settle: float,
              truth: Reader | None = None, batch: int = 2000) -> Scores:
    """The errors of the estimates logged online (fields ``<observer>_theta_l``) after ``settle`` seconds, read
    through the column reader, the truth aligned by SYNC index (:class:`hil.log.columns_read.TruthByCycle`)."""
    aligner = TruthByCycle(truth) if truth is not None else None
    keys = tuple(f"{n}_theta_l" for n in observers)
    gaps = ("gap",) if "gap" in reader.fields() else ()
    return score_blocks(column_blocks(reader, CYCLES, ("cycle", "t", "theta_l", *keys, *gaps)), observers, settle,
                        None if aligner is None else aligner.theta_l, batch)


def score_blocks(blocks: Iterable[Columns], observers: Sequence[str], settle: float,
                 true_theta_l: Callable[[np.ndarray], np.ndarray] | None = None, batch: int = 2000) -> Scores:
    """:func:`score_log` of cycle records given as column blocks (``cycle``, ``t``, ``theta_l``,
    ``<observer>_theta_l`` and, if there, ``gap``); ``true_theta_l`` maps cycles to the true θl (NaN where
    unknown). The same blocks (as a run log holds them, :data:`hil.log.columns.BLOCK` records each) give the same
    errors to the last bit: ``hil study`` scores its in-process runs so."""
    s = Scores.empty(observers, true_theta_l is not None)
    keys = [f"{n}_theta_l" for n in s.observers]
    window = (settle, math.inf)
    for b in batches(iter(blocks), batch):
        true_l = true_theta_l(b["cycle"]) if true_theta_l is not None else None
        s.add_block(b["t"], b["theta_l"], [b[k] for k in keys], true_l, window, b.get("gap"))
    return s
