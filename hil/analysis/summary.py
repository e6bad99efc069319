"""The results summary printed at the end of ``hil run`` (and returned as a dict for tests)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from drivers.budget import Budget
from drivers.units import counts_per_rad
from hil.analysis.scoring import score_log
from hil.config import Config
from hil.log.columns_read import open_truth
from hil.log.errors import LogError
from hil.log.read import RunLogReader
from hil.run.loop import LoopStats, StopReason
from hil.run.metrics import percentiles_us


def summarise(cfg: Config, stats: LoopStats, budget: Budget, log_path: Path | None, truth_path: Path | None,
              reason: StopReason, message: str) -> dict[str, Any]:
    late, compute = stats.arrays()
    per_rad = counts_per_rad(cfg.encoder.resolution)
    out: dict[str, Any] = {
        "stop": reason.name, "message": message, "cycles": stats.cycles, "missed": stats.missed,
        "held_over": stats.held_over, "rate_hz": cfg.loop.rate, "bus_load": budget.load,
        "late_us": percentiles_us(late), "compute_us": percentiles_us(compute), "log": str(log_path) if log_path else "None",
    }
    truth_ok = truth_path is not None and truth_path.exists()
    if log_path is None:  # --no-log: only the loop's own running errors against the encoder
        out["errors"] = {"vs_load_encoder": {n: e.as_dict(per_rad) for n, e in stats.vs_encoder.items()}}
        return out
    try:
        reader = RunLogReader(log_path)
        truth = open_truth(truth_path) if truth_ok and truth_path else None
        scores = score_log(reader, cfg.observer.run, 1.0, truth)
        out["errors"] = scores.table(per_rad)
        out["truth_log"] = str(truth_path) if truth_ok else None
    except LogError as exc:
        out["errors"] = {}
        out["log_error"] = str(exc)
    return out


def print_summary(s: dict[str, Any]) -> None:
    lat, comp = s["late_us"], s["compute_us"]
    print(f"run: {s['stop'].lower()}  cycles {s['cycles']}  missed {s['missed']}  held-over TPDOs {s['held_over']}  "
          f"rate {s['rate_hz']:.0f} Hz  bus load {100 * s['bus_load']:.1f} %")
    print(f"wake lateness  p50 {lat['p50']:.1f} us  p99 {lat['p99']:.1f} us  max {lat['max']:.1f} us")
    print(f"compute time   p50 {comp['p50']:.1f} us  p99 {comp['p99']:.1f} us  max {comp['max']:.1f} us")
    for title, key in (("against the load encoder (the paper's metric)", "vs_load_encoder"),
                       ("against the true link angle (truth log)", "vs_true_link_angle")):
        table = s["errors"].get(key)
        if not table:
            continue
        print(f"link-position RMSE after 1 s, {title}:")
        rigid = table.get("rigid", {}).get("rmse_rad")
        for name, e in table.items():
            ratio = f"  rigid/this {rigid / e['rmse_rad']:.2f}" if rigid and e["rmse_rad"] > 0 and name != "rigid" else ""
            print(f"  {name:<13} {e['rmse_rad']:.3e} rad  {e['rmse_arcsec']:.3e} arcsec  {e['rmse_counts']:.3e} counts"
                  f"  (max {e['max_rad']:.2e} rad){ratio}")
        if "proposed" in table and "conventional" in table and table["proposed"]["rmse_rad"] > 0:
            print(f"  conventional/proposed {table['conventional']['rmse_rad'] / table['proposed']['rmse_rad']:.1f}"
                  "  (paper: 124.84 / 7.8889 = 15.8, units not given)")
    if "log_error" in s:
        print(f"log: {s['log_error']}")
    if s["log"] != "None":
        print(f"log: {s['log']}" + (f"  truth: {s['truth_log']}" if s.get("truth_log") else ""))
