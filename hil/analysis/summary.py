"""The results summary printed at the end of ``hil run`` (and written by ``--summary-json``).

Built from the run's running accumulators (:class:`hil.run.loop.LoopStats`: counts, timing histograms, errors
against the encoder), so its cost does not grow with the run. Only the errors against the true link angle need
the logs — the truth is the emulator's, the estimates the loop's: they are streamed block by block through both
(constant memory), part after part for a split run (:mod:`hil.log.parts`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.budget import Budget
from drivers.identity import DriveIdentity
from drivers.units import counts_per_rad
from hil.analysis.scoring import SETTLE, score_log
from hil.config import Config
from hil.log.columns_read import open_truth
from hil.log.errors import LogError
from hil.log.parts import open_run
from hil.log.split import existing_parts, part_path
from hil.run.accelerometer import describe_source
from hil.run.loop import LoopStats, StopReason

ErrorTable = dict[str, dict[str, dict[str, float]]]  # "vs_load_encoder" / "vs_true_link_angle" → observer → figures


@dataclass(frozen=True, slots=True)
class RunSummary:
    """How a run ended, its timing, and each observer's link-position errors after 1 s."""

    stop: str  # StopReason name
    message: str
    cycles: int
    missed: int
    held_over: int
    rate_hz: float
    bus_load: float  # fraction of the bit rate
    late_us: dict[str, float]  # p50 / p99 / p999 / max wake lateness [µs]
    compute_us: dict[str, float]  # the same of the compute time
    log: Path | None
    errors: ErrorTable
    truth_log: Path | None = None
    log_error: str | None = None  # the run log could not be read back
    drives: tuple[dict[str, str], ...] = ()  # each drive's role and identity as bring-up read it
    drive_lines: tuple[str, ...] = ()  # the same, one line each
    warnings: tuple[str, ...] = ()  # what bring-up worked around (e.g. an optional object a drive lacks)
    acceleration: str = ""  # where y₂ came from (hil.run.accelerometer.describe_source)
    log_parts: tuple[Path, ...] = ()  # a split log's files (``log`` is the first)
    at_limit: int = 0  # cycles with the torque command at the controller's limit
    plant_differs: tuple[str, ...] = ()  # the emulated plant's keys that differ from the observers' model
    bus: tuple[tuple[str, int], ...] = ()  # error frames and transmit retries (drivers.monitor.BusHealth.as_dict)

    def as_json(self) -> dict[str, Any]:
        """The ``--summary-json`` document (``log`` "None" without a log; ``truth_log`` only with a readable log,
        ``log_error`` only when it was not)."""
        out: dict[str, Any] = {
            "stop": self.stop, "message": self.message, "cycles": self.cycles, "missed": self.missed,
            "held_over": self.held_over, "rate_hz": self.rate_hz, "bus_load": self.bus_load, "late_us": self.late_us,
            "compute_us": self.compute_us, "log": str(self.log), "errors": self.errors,
            "drives": list(self.drives), "warnings": list(self.warnings),
            "acceleration": self.acceleration, "at_limit": self.at_limit,
            "at_limit_share": self.at_limit / self.cycles if self.cycles else 0.0,
            "emulated_plant_differs": list(self.plant_differs), "bus": dict(self.bus),
        }
        if self.log_parts:
            out["log_parts"] = [str(p) for p in self.log_parts]
        if self.log_error is not None:
            out["log_error"] = self.log_error
        elif self.log is not None:
            out["truth_log"] = None if self.truth_log is None else str(self.truth_log)
        return out


def summarise(cfg: Config, stats: LoopStats, budget: Budget, log_path: Path | None, truth_path: Path | None,
              reason: StopReason, message: str, drives: Sequence[DriveIdentity] = (),
              warnings: Sequence[str] = (), *, split: bool = False, plant_differs: Sequence[str] = ()) -> RunSummary:
    """The summary from the run's accumulators (timing histograms, errors against the encoder); against the truth
    log too when it exists (``split``: the logs are in parts named after ``log_path`` and ``truth_path``).
    ``drives`` and ``warnings``: what bring-up read and worked around; ``plant_differs``: the keys in which the
    emulated plant is not the model the observers carry (``emulator.plant``, ``--plant``)."""
    per_rad = counts_per_rad(cfg.encoder.resolution)
    parts = tuple(existing_parts(log_path)) if split and log_path is not None else ()
    log = parts[0] if parts else log_path
    head = (reason.name, message, stats.cycles, stats.missed, stats.held_over, cfg.loop.rate, budget.load,
            stats.lateness.percentiles_us(), stats.compute.percentiles_us(), log)
    roles = {cfg.drives.motor.node_id: "motor", cfg.drives.load.node_id: "load"}
    bringup: dict[str, Any] = {
        "drives": tuple({"role": roles.get(d.node, ""), **d.as_record()} for d in drives),
        "drive_lines": tuple(f"{roles.get(d.node, '?')} {d.describe()}" for d in drives),
        "acceleration": describe_source(cfg),
        "warnings": tuple(warnings), "at_limit": stats.at_limit, "plant_differs": tuple(plant_differs),
        "bus": tuple(stats.bus.items())}
    errors: ErrorTable = {"vs_load_encoder": {n: e.as_dict(per_rad) for n, e in stats.vs_encoder.items()}}
    truth = part_path(truth_path, 1) if split and truth_path is not None else truth_path
    if log is None or truth is None or not truth.exists() or not log.exists():
        return RunSummary(*head, errors, log_parts=parts, **bringup)
    try:
        scores = score_log(open_run(log), cfg.observer.run, SETTLE, open_truth(truth))
    except LogError as exc:
        return RunSummary(*head, errors, log_error=str(exc), log_parts=parts, **bringup)
    if any(e.n for e in scores.vs_truth.values()):
        errors["vs_true_link_angle"] = {n: e.as_dict(per_rad) for n, e in scores.vs_truth.items()}
    return RunSummary(*head, errors, truth_log=truth, log_parts=parts, **bringup)


RIGID_NOTE = ("rigid/this: the rigid baseline's RMSE (theta_l taken as theta_m) over this observer's; above 1 the "
              "observer beats assuming a rigid shaft")


SATURATED_SHARE = 5.0  # % of cycles at the torque limit above which the summary flags the figures as a saturated demo's
INTEGRATED_NOTE = ("integrated: y2 integrated twice from the start, no correction (L1 = L2 = 0); where y2 is the "
                   "load encoder's second difference it reproduces the encoder, so beating it there means nothing")


def _us(q: dict[str, float], period_us: float) -> str:
    """p50/p99/p99.9/max in µs; a value above the period is flagged (that cycle took longer than the loop allows)."""
    keys = ("p50", "p99", "p999", "max")
    out = "  ".join(f"{k if k != 'p999' else 'p99.9'} {q[k]:.1f} us" for k in keys)
    over = [k for k in keys if q[k] > period_us]
    return out + (f"  ** {', '.join(over)} above the period ({period_us:.0f} us) **" if over else "")


def print_summary(s: RunSummary) -> None:
    for line in s.drive_lines:
        print(f"drive {line}")
    lat, comp = s.late_us, s.compute_us
    period_us = 1e6 / s.rate_hz
    print(f"run: {s.stop.lower()}  cycles {s.cycles}  missed {s.missed}  held-over TPDOs {s.held_over}  "
          f"rate {s.rate_hz:.0f} Hz  bus load {100 * s.bus_load:.1f} %")
    if any(n for _k, n in s.bus):
        print("CAN bus  " + "  ".join(f"{k.replace('_', ' ')} {n}" for k, n in s.bus))
    if s.cycles == 0:
        print("wake lateness  no samples (no cycle ran)\ncompute time   no samples (no cycle ran)")
    else:
        print(f"wake lateness  {_us(lat, math.inf)}")
        print(f"compute time   {_us(comp, period_us)}")
    if s.cycles:
        share = 100.0 * s.at_limit / s.cycles
        print(f"torque at the controller's limit in {share:.1f} % of cycles"
              + ("  ** the figures below are of a saturated controller **" if share > SATURATED_SHARE else ""))
    print(f"link acceleration y2: {s.acceleration}")
    if s.plant_differs:
        print(f"the emulated plant differs from the observers' model in {', '.join(s.plant_differs)} "
              "(emulator.plant / --plant)")
    for title, key in (("against the load encoder (the paper's metric)", "vs_load_encoder"),
                       ("against the true link angle (truth log)", "vs_true_link_angle")):
        table = s.errors.get(key)
        if not table:
            continue
        print(f"link-position RMSE after 1 s, {title}:")
        rigid = table.get("rigid", {}).get("rmse_rad")
        ratios = False
        for name, e in table.items():
            if e.get("samples", 1) == 0:
                print(f"  {name:<13} no samples (the run ended within the 1 s settling time)")
                continue
            ratio = ""
            if rigid and math.isfinite(rigid) and e["rmse_rad"] > 0 and name != "rigid":
                ratio, ratios = f"  rigid/this {rigid / e['rmse_rad']:.2f}", True
            print(f"  {name:<13} {e['rmse_rad']:.3e} rad  {e['rmse_arcsec']:.3e} arcsec  {e['rmse_counts']:.3e} counts"
                  f"  (max {e['max_rad']:.2e} rad){ratio}")
        if ratios:
            print(f"  {RIGID_NOTE}")
        if "integrated" in table:
            print(f"  {INTEGRATED_NOTE}")
        if "proposed" in table and "conventional" in table and table["proposed"]["rmse_rad"] > 0:
            print(f"  conventional/proposed {table['conventional']['rmse_rad'] / table['proposed']['rmse_rad']:.1f}"
                  "  (paper: 124.84 / 7.8889 = 15.8, units not given)")
    if s.log_error is not None:
        print(f"log: {s.log_error}")
    if s.log is not None:
        log = f"{s.log} … {s.log_parts[-1].name} ({len(s.log_parts)} parts)" if len(s.log_parts) > 1 else str(s.log)
        print(f"log: {log}" + (f"  truth: {s.truth_log}" if s.truth_log else ""))
