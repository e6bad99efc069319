"""``report.json`` and ``report.md`` of a replay: errors per observer, the paper's comparison, loop statistics.

The paper's figures (Lee, Kim, Kuc 2022): link-position RMSE 124.84 (conventional) and 7.8889 (proposed), units
not given, ratio 124.84 / 7.8889 ≈ 15.8. Ours are link-position RMSEs after the settling time,

.. math:: \\mathrm{RMSE} = \\sqrt{\\tfrac{1}{N}\\textstyle\\sum_k (\\hat\\theta_{l,k} - \\theta_{l,k})^2}

against the load encoder (the paper's metric) and against the true link angle, in rad, arcsec and counts.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from hil.analysis.replay import ReplayResult

PAPER = {"conventional": 124.84, "proposed": 7.8889, "units": "not given"}
PAPER_RATIO = PAPER["conventional"] / PAPER["proposed"]  # type: ignore[operator]
TARGET_RATIO = 10.0  # issue 6: conventional/proposed on the paper's metric with a 2^23-count encoder
_KEYS = (("vs_load_encoder", "against the load encoder (the paper's metric)"),
         ("vs_true_link_angle", "against the true link angle (truth log)"))


def _ratio(table: dict[str, dict[str, float]], num: str, den: str) -> float | None:
    if num in table and den in table and table[den]["rmse_rad"] > 0:
        return table[num]["rmse_rad"] / table[den]["rmse_rad"]
    return None


def build_report(res: ReplayResult, plots: list[Path]) -> dict[str, Any]:
    """The report as a JSON-ready dict (NaN → None)."""
    errors = res.scores.table(res.counts_per_rad)
    if not res.scores.vs_truth:
        errors.pop("vs_true_link_angle", None)
    ratios: dict[str, dict[str, float | None]] = {}
    for key, _title in _KEYS:
        if key in errors:
            t = errors[key]
            ratios[key] = {f"{n}/proposed": _ratio(t, n, "proposed") for n in res.observers if n != "proposed"}
    paper_metric = ratios.get("vs_load_encoder", {}).get("conventional/proposed")
    loop = res.loop.as_json()
    return {
        "log": str(res.log), "truth_log": None if res.truth_log is None else str(res.truth_log),
        "truncated": res.truncated, "replayed_cycles": res.cycles, "duration_s": res.duration, "rate_hz": res.rate,
        "configuration": {"recorded": res.recorded_config, "lockstep": res.lockstep, "observers": list(res.observers),
                          "gains": {n: list(g) for n, g in res.gains.items()}, "acceleration": res.acceleration},
        "window": {"from_s": res.window[0], "to_s": res.window[1],
                   "note": "observers run from the first cycle; only errors inside the window are scored"},
        "errors": errors, "ratios": ratios,
        "paper": {**PAPER, "ratio": PAPER_RATIO},
        "target": {"ratio_min": TARGET_RATIO, "ratio": paper_metric,
                   "met": paper_metric is not None and paper_metric >= TARGET_RATIO},
        "bit_identity": {n: {"compared": i.compared, "mismatched": i.mismatched, "max_abs_diff": i.max_abs_diff,
                             "identical": i.identical} for n, i in res.identity.items()},
        "loop": loop, "plots": [p.name for p in plots], "replay_wall_s": res.wall_s,
    }


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def _f(x: float | None, fmt: str = ".4g") -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def markdown(rep: dict[str, Any]) -> str:
    """The report as Markdown tables."""
    w = rep["window"]
    lines = [f"# Replay of `{rep['log']}`", ""]
    if rep["truncated"]:
        lines += ["**The log ends early (no footer / no summary: the run crashed); replayed what is there.**", ""]
    cfg = rep["configuration"]
    lines += [f"- cycles replayed: {rep['replayed_cycles']} ({rep['duration_s']:.3f} s at {rep['rate_hz']:g} Hz)",
              f"- configuration: {'as recorded' if cfg['recorded'] else 'changed (--config/--observers/--gain)'}",
              f"- link acceleration y2: {cfg['acceleration']}",
              f"- scored window: {w['from_s']:g} s to {w['to_s']:g} s ({w['note']})",
              f"- truth log: {rep['truth_log'] or 'none'}", ""]
    lines += ["| observer | gain L1, L2, L3, L4 | bit-identical to the log |", "|---|---|---|"]
    for n, g in cfg["gains"].items():
        b = rep["bit_identity"].get(n)
        ident = "not logged" if b is None else (
            "yes" if b["identical"] else f"no: {b['mismatched']} of {b['compared']} cycles, max {_f(b['max_abs_diff'])}")
        gain = "— (the rigid baseline has no gain)" if n == "rigid" else ", ".join(f"{x:g}" for x in g)
        lines.append(f"| {n} | {gain} | {ident} |")
    lines.append("")
    for key, title in _KEYS:
        table = rep["errors"].get(key)
        if not table:
            continue
        rigid = table.get("rigid", {}).get("rmse_rad")
        lines += [f"## Link-position error {title}", "",
                  "| observer | RMSE [rad] | RMSE [arcsec] | RMSE [counts] | max [rad] | max [arcsec] | max [counts] "
                  "| rigid/this |", "|---|---|---|---|---|---|---|---|"]
        for n, e in table.items():
            rr = rigid / e["rmse_rad"] if rigid and e["rmse_rad"] and n != "rigid" else None
            lines.append(f"| {n} | {_f(e['rmse_rad'])} | {_f(e['rmse_arcsec'])} | {_f(e['rmse_counts'])} "
                         f"| {_f(e['max_rad'])} | {_f(e['max_arcsec'])} | {_f(e['max_counts'])} | {_f(rr, '.3g')} |")
        lines.append("")
    p = rep["paper"]
    lines += ["## The paper's comparison", "", "| | conventional | proposed | conventional/proposed |",
              "|---|---|---|---|",
              f"| paper (units {p['units']}) | {p['conventional']:g} | {p['proposed']:g} | {p['ratio']:.1f} |"]
    for key, title in _KEYS:
        t = rep["errors"].get(key, {})
        if "conventional" in t and "proposed" in t:
            lines.append(f"| this run, {title} [arcsec] | {_f(t['conventional']['rmse_arcsec'])} "
                         f"| {_f(t['proposed']['rmse_arcsec'])} | {_f(rep['ratios'][key].get('conventional/proposed'), '.1f')} |")
    tg = rep["target"]
    lines += ["", f"Target: ratio ≥ {tg['ratio_min']:g} on the paper's metric — measured {_f(tg['ratio'], '.1f')}: "
              f"{'met' if tg['met'] else 'NOT met'}.", ""]
    lp = rep["loop"]
    lines += ["## Loop statistics of the run", "",
              f"cycles {lp['cycles']}, missed {lp['missed']} (overrun events {lp['overrun_events']}); "
              f"{'SAFE STOP: ' if lp['safe_stop'] else 'end: '}{lp['end']}", "",
              "| | p50 [µs] | p99 [µs] | max [µs] |", "|---|---|---|---|"]
    for k, title in (("late_us", "wake lateness"), ("compute_us", "compute time")):
        q = lp[k]
        if k == "late_us" and cfg.get("lockstep"):
            lines.append(f"| {title} | — | — | — (lockstep: the loop does not wait, zero by construction) |")
            continue
        lines.append(f"| {title} | {_f(q['p50'], '.1f')} | {_f(q['p99'], '.1f')} | {_f(q['max'], '.1f')} |")
    lines += ["", "## Plots", ""] + [f"![{name}]({name})" for name in rep["plots"]] + [""]
    return "\n".join(lines)


def write_report(res: ReplayResult, plots: list[Path], out: Path) -> dict[str, Any]:
    """Write ``out/report.json`` and ``out/report.md``; returns the report dict."""
    rep = _clean(build_report(res, plots))
    (out / "report.json").write_text(json.dumps(rep, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    (out / "report.md").write_text(markdown(rep), encoding="utf-8")
    return rep
