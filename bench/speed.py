"""The waits of issue 30, each as the command a user types, timed in one sitting: real-time factors.

    .venv/bin/python bench/speed.py [--runs 3] [--duration 60] [--replay-log PATH] [--config configs/paper.yaml]

1. ``hil --help``: wall seconds (target ≤ 0.3 s).
2. ``hil run --config … --emulate --lockstep --duration 60`` (logging on, a log in a temporary directory), start to
   summary: wall seconds and the real-time factor of each run (target ≥ 5×); the median, min and max.
3. ``hil replay LOG`` of a 10-minute 1 kHz run log with its truth log beside it (``--replay-log``; else one is
   made first with ``hil run … --duration 600``, itself timed: a 600 s lockstep run end to end): wall seconds and
   the real-time factor of each replay (target ≥ 100×, ≤ 6 s).
4. The lockstep session in process, as a study's case runs it (``hil.study.inprocess.run_lockstep``, no log
   files): the real-time factor, best of ``--runs`` (target ≥ 30×), and the CPU time per cycle.

Each command runs in a process of its own, one after the other; the machine's load average is printed before and
after (on this shared 2-core VM the same command varies by ±30 % from one minute to the next: compare figures
taken in one sitting).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HIL = [sys.executable, "-m", "hil.cli"]


def _timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit code {proc.returncode}: {proc.stderr.strip()[-400:]}")
    return wall


def _spread(xs: list[float]) -> str:
    return f"median {statistics.median(xs):.2f}, min {min(xs):.2f}, max {max(xs):.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of the end-to-end lockstep runs")
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    ap.add_argument("--replay-log", type=Path, help="a 10-minute run log (its .truth.mcap beside it)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")

    helps = [_timed([*HIL, "--help"]) for _ in range(args.runs)]
    print(f"hil --help: {' '.join(f'{s:.2f}' for s in helps)} s ({_spread(helps)})   target <= 0.3 s")

    with tempfile.TemporaryDirectory() as tmp:
        walls = [_timed([*HIL, "run", "--config", str(args.config), "--emulate", "--lockstep", "--duration",
                         str(args.duration), "--log", str(Path(tmp) / "e2e.mcap"), "--overwrite"])
                 for _ in range(args.runs)]
        factors = [args.duration / w for w in walls]
        print(f"hil run --emulate --lockstep --duration {args.duration:g}, start to summary: "
              f"{' '.join(f'{w:.2f}' for w in walls)} s = {' '.join(f'{f:.1f}x' for f in factors)} "
              f"({_spread(factors)})   target >= 5x")

        log = args.replay_log
        if log is None:
            log = Path(tmp) / "ten.mcap"
            wall = _timed([*HIL, "run", "--config", str(args.config), "--emulate", "--lockstep", "--duration", "600",
                           "--log", str(log)])
            print(f"hil run --emulate --lockstep --duration 600 (the replay's log): {wall:.1f} s = "
                  f"{600 / wall:.1f}x, {log.stat().st_size / 1e6:.0f} MB")
        replays = [_timed([*HIL, "replay", str(log), "--out", str(Path(tmp) / f"replay{i}")])
                   for i in range(args.runs)]
        rf = [600 / w for w in replays]
        print(f"hil replay of a 10-minute log with its truth: {' '.join(f'{w:.2f}' for w in replays)} s = "
              f"{' '.join(f'{f:.0f}x' for f in rf)} ({_spread(rf)})   target >= 100x")

    code = ("import dataclasses, sys, time; from pathlib import Path; from hil.config import load_config; "
            "from hil.study.inprocess import run_lockstep; "
            f"c = load_config(Path({str(args.config)!r})); "
            "c = dataclasses.replace(c, loop=dataclasses.replace(c.loop, duration=5.0)); "
            "w = dataclasses.replace(c, loop=dataclasses.replace(c.loop, duration=0.3)); run_lockstep(w, w); "
            "out = []\n"
            f"for _ in range({args.runs}):\n"
            "    t, p = time.perf_counter(), time.process_time(); r = run_lockstep(c, c)\n"
            "    out.append((time.perf_counter() - t, time.process_time() - p, r.cycles))\n"
            "print(' '.join(f'{w!r},{p!r},{n}' for w, p, n in out))")
    got = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    runs = [tuple(float(v) for v in item.split(",")) for item in got.stdout.split()]
    best = min(runs)
    print(f"lockstep session in process (5 s, run_lockstep): {' '.join(f'{5 / w:.1f}x' for w, _p, _n in runs)} "
          f"(best {5 / best[0]:.1f}x; {1e6 * best[1] / best[2]:.0f} us CPU a cycle)   target >= 30x")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
