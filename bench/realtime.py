"""The paper's result on the clock: N wall-clock runs of ``hil run --emulate`` against one lockstep run.

Run from the repository root::

    python bench/realtime.py [--config configs/paper.yaml] [--runs 10] [--duration 10] [--out DIR]

Each run is the command a user types (``hil run --config … --emulate --wall-clock --duration …``, logging on), in a
process of its own, one after the other. Printed per run: how it ended, the shares of missed cycles (woke more than
a period late) and of held-over TPDOs (of 2 per cycle), the cycles with a gap, and the link-position RMSE of the
proposed and the conventional observer against the load encoder (the paper's metric) and against the emulator's
true link angle, each as a ratio to the lockstep run of the same trajectory, and conventional/proposed; and the
proposed one against the truth on the cycles with both samples only (without the predictions across gaps). Then the
complete runs out of N and the medians over the complete runs. Last, per run, where its time went: the master's
largest lateness, the longest the master heard no TPDO (up to the last frame it sent) and the CPUs'
steal time over the run (``/proc/stat``, 10 ms ticks; the hypervisor ran something else, see bench/stalls.py).
The issue's targets (issue 17): N/N complete, proposed vs encoder within 10× of lockstep (≤ 2.5e-7 rad),
conventional/proposed ≥ 10. The machine's load average
is printed before and after: on a shared machine the figures are those of its load.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # the repository, not bench/, first on the path (as bench/observer_step.py)

from bench.stalls import steal_s  # noqa: E402
from hil.log.errors import LogError  # noqa: E402
from hil.log.read import RunLogReader  # noqa: E402
from hil.log.truth import TOPIC as TRUTH_TOPIC  # noqa: E402

OBSERVERS = ("proposed", "conventional")
TARGET_ENCODER = 2.5e-7  # rad, proposed vs load encoder (issue 17)


def run_once(config: Path, mode: str, duration: float, log: Path) -> dict[str, Any]:
    """One ``hil run``; its summary (JSON), exit code, wall time, and the count of cycles with a gap in its log."""
    summary = log.with_suffix(".json")
    summary.unlink(missing_ok=True)  # an --out used before: never read an earlier run's summary as this one's
    cmd = [sys.executable, "-m", "hil.cli", "run", "--config", str(config), "--emulate", f"--{mode}",
           "--duration", repr(duration), "--log", str(log), "--overwrite", "--summary-json", str(summary)]
    cpus = sorted(os.sched_getaffinity(0))
    stolen0 = [steal_s(c) for c in cpus]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    out: dict[str, Any] = {"code": proc.returncode, "wall_s": time.perf_counter() - t0,
                           "stolen_s": [steal_s(c) - s0 for c, s0 in zip(cpus, stolen0, strict=True)]}
    if not summary.exists():
        out["error"] = proc.stderr.strip().splitlines()[-1:] or ["no summary"]
        return out
    out.update(json.loads(summary.read_text(encoding="utf-8")))
    try:
        cycles = list(RunLogReader(log).cycles())
        out["gap_cycles"] = sum(1 for c in cycles if int(c.get("gap", 0)))
        out["silent_s"] = longest_silence(RunLogReader(log))
        truth = [rec for _t, rec in RunLogReader(log.with_name(log.stem + ".truth.mcap")).messages(TRUTH_TOPIC)]
        out["sampled_vs_truth"] = sampled_vs_truth(cycles, truth)
    except (OSError, ValueError, KeyError, LogError):
        out["gap_cycles"] = -1
    return out


def longest_silence(reader: RunLogReader) -> float:
    """The longest time [s] the master heard no TPDO (its clock, from the first TPDO to the last frame it sent)."""
    frames = list(reader.frames())
    heard = [f.t for f in frames if f.rx and 0x180 <= f.id < 0x200]
    if not heard:
        return math.nan
    end = max([f.t for f in frames if not f.rx], default=heard[-1])
    return max((b - a for a, b in itertools.pairwise([*heard, max(end, heard[-1])])), default=math.nan)


def sampled_vs_truth(cycles: list[dict[str, Any]], truth: list[dict[str, Any]]) -> float:
    """Proposed RMSE [rad] against the truth over the cycles after 1 s that have both samples (no gap): the
    estimate where the loop measured, without the predictions across gaps."""
    sq = [(c["proposed_theta_l"] - truth[c["cycle"]]["theta_l"]) ** 2 for c in cycles
          if c["t"] >= 1.0 and not int(c.get("gap", 0)) and c["cycle"] < len(truth)]
    return math.sqrt(sum(sq) / len(sq)) if sq else math.nan


def rmse(s: dict[str, Any], table: str, name: str) -> float:
    return float(s.get("errors", {}).get(table, {}).get(name, {}).get("rmse_rad", math.nan))


def figures(s: dict[str, Any]) -> dict[str, float]:
    """RMSE [rad] of proposed/conventional against encoder (enc) and truth (tru); proposed against the truth on
    the cycles without a gap (sampled)."""
    out = {f"{n}_{k}": rmse(s, t, n) for n in OBSERVERS for k, t in (("enc", "vs_load_encoder"),
                                                                        ("tru", "vs_true_link_angle"))}
    out["sampled"] = float(s.get("sampled_vs_truth", math.nan))
    return out


def median(values: list[float]) -> float:
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return math.nan
    return v[len(v) // 2] if len(v) % 2 else 0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", type=Path, help="directory for the logs (default: a temporary one, removed)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="realtime-") as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        print(f"{args.config.name}, {args.runs} wall-clock runs of {args.duration:g} s and one lockstep run; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
              f"{os.getloadavg()[2]:.2f}")
        lock = run_once(args.config, "lockstep", args.duration, out / "lockstep.mcap")
        ref = figures(lock)
        print(f"lockstep: {lock.get('stop', lock.get('error'))}, proposed {ref['proposed_enc']:.3e} rad vs encoder, "
              f"{ref['proposed_tru']:.3e} rad vs truth; conventional {ref['conventional_enc']:.3e} / "
              f"{ref['conventional_tru']:.3e} rad; conventional/proposed vs encoder "
              f"{ref['conventional_enc'] / ref['proposed_enc']:.1f}")
        print(f"{'run':>4} {'end':<16}{'missed':>8}{'held':>8}{'gaps':>6}   "
              f"{'proposed enc':>14}{'x lock':>8}{'truth':>11}{'x lock':>8}   "
              f"{'convent. enc':>13}{'x lock':>8}{'truth':>11}{'x lock':>8}{'conv/prop':>10}"
              f"{'prop. truth sampled':>21}{'x lock':>8}")
        rows = []
        for i in range(args.runs):
            s = run_once(args.config, "wall-clock", args.duration, out / f"wall{i}.mcap")
            f = figures(s)
            cycles = max(1, int(s.get("cycles", 0)))
            done = s.get("stop") == "COMPLETED"
            rows.append((done, s, f))
            end = s.get("stop", "no summary")
            print(f"{i:>4} {end:<16}{100 * s.get('missed', 0) / cycles:>7.2f}%{100 * s.get('held_over', 0) / (2 * cycles):>7.2f}%"
                  f"{s.get('gap_cycles', 0):>6}   "
                  f"{f['proposed_enc']:>14.3e}{f['proposed_enc'] / ref['proposed_enc']:>8.1f}"
                  f"{f['proposed_tru']:>11.3e}{f['proposed_tru'] / ref['proposed_tru']:>8.2f}   "
                  f"{f['conventional_enc']:>13.3e}{f['conventional_enc'] / ref['conventional_enc']:>8.2f}"
                  f"{f['conventional_tru']:>11.3e}{f['conventional_tru'] / ref['conventional_tru']:>8.2f}"
                  f"{f['conventional_enc'] / f['proposed_enc']:>10.1f}"
                  f"{f['sampled']:>21.3e}{f['sampled'] / ref['sampled']:>8.2f}")
        ok = [r for r in rows if r[0]]
        print(f"complete: {len(ok)}/{len(rows)}; load average now {os.getloadavg()[0]:.2f}")
        print("where the time went, per run: " + "; ".join(
            f"{i} {s.get('stop', '?')}: master late <= {s.get('late_us', {}).get('max', math.nan) / 1e3:.1f} ms, "
            f"drives silent <= {1e3 * s.get('silent_s', math.nan):.1f} ms, stolen "
            f"{'/'.join(f'{1e3 * x:.0f}' for x in s['stolen_s'])} ms" for i, (_d, s, _f) in enumerate(rows)))
        if ok:
            med = {k: median([r[2][k] for r in ok]) for k in ref}
            miss = median([r[1].get("missed", 0) / max(1, r[1]["cycles"]) for r in ok])
            held = median([r[1].get("held_over", 0) / max(1, 2 * r[1]["cycles"]) for r in ok])
            print(f"medians over the complete runs: missed {100 * miss:.3f} %, held over {100 * held:.3f} %; "
                  f"proposed {med['proposed_enc']:.3e} rad vs encoder ({med['proposed_enc'] / ref['proposed_enc']:.1f}x "
                  f"lockstep; target <= 10x, <= {TARGET_ENCODER:.1e} rad), {med['proposed_tru']:.3e} rad vs truth "
                  f"({med['proposed_tru'] / ref['proposed_tru']:.2f}x); conventional {med['conventional_enc']:.3e} / "
                  f"{med['conventional_tru']:.3e} rad; conventional/proposed vs encoder "
                  f"{med['conventional_enc'] / med['proposed_enc']:.1f} (target >= 10), vs truth "
                  f"{med['conventional_tru'] / med['proposed_tru']:.1f}; proposed vs truth on the cycles with both "
                  f"samples {med['sampled']:.3e} rad ({med['sampled'] / ref['sampled']:.2f}x lockstep)")


if __name__ == "__main__":
    main()
