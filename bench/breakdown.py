"""Where a lockstep cycle's time goes, and a replay's: the stdlib profiler's own time grouped by part.

    .venv/bin/python bench/breakdown.py [--duration 10] [--config configs/paper.yaml] [--replay LOG.mcap]

1. Lockstep: one in-process lockstep session (``hil.study.inprocess.session_in_process``, the emulator over the
   in-process link, the run log written as ``hil run`` writes it), profiled with ``cProfile``; each function's own
   time (tottime) is put in the part its module belongs to — the master (``drivers``), the emulator (``sim_plant``),
   the log hand-over (``hil.log``), the estimation (``observer``, ``hil.run.pipeline``, ``hil.run.acceleration``),
   the PID (``hil.run.controller``, ``hil.run.trajectory``), the loop's bookkeeping (``hil.run.loop``,
   ``hil.run.metrics``), python-can, and the rest — as µs per cycle and share. The profiler's own cost inflates
   every call alike; the unprofiled CPU time per cycle is printed beside it.
2. Replay (with ``--replay``): what ``hil replay LOG`` does, in this process, its phases timed on the wall clock —
   start-up (the imports ``hil replay`` needs), the replay proper (open, read the columns, estimate again, score,
   in blocks), the plots, the report.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # the project, not bench/, first on the path

PARTS = (  # (part, path fragments of its modules), first match wins
    ("master (drivers)", ("/drivers/",)),
    ("emulator (sim_plant)", ("/sim_plant/",)),
    ("in-process link", ("/hil/study/inprocess",)),
    ("log hand-over (hil.log)", ("/hil/log/",)),
    ("estimation", ("/observer/", "/hil/run/pipeline", "/hil/run/acceleration", "/hil/run/accelerometer")),
    ("PID and reference", ("/hil/run/controller", "/hil/run/trajectory")),
    ("loop bookkeeping", ("/hil/run/loop", "/hil/run/metrics", "/hil/timing")),
    ("python-can", ("/can/",)),
)


def part_of(filename: str) -> str:
    for name, frags in PARTS:
        if any(f in filename for f in frags):
            return name
    return "other (builtins, numpy, stdlib)"


def lockstep(config: Path, duration: float) -> None:
    from hil.config import load_config
    from hil.study.inprocess import session_in_process
    from tests.faults.harness import metadata

    cfg = load_config(config)
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, duration=duration))
    with tempfile.TemporaryDirectory() as d:
        warm = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, duration=0.5))
        session_in_process(warm, warm, Path(d) / "warm.mcap", metadata(warm), overwrite=True)
        t0, c0 = time.perf_counter(), time.process_time()
        r = session_in_process(cfg, cfg, Path(d) / "plain.mcap", metadata(cfg), overwrite=True)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        cycles = r.stats.cycles
        prof = cProfile.Profile()
        prof.enable()
        session_in_process(cfg, cfg, Path(d) / "profiled.mcap", metadata(cfg), overwrite=True)
        prof.disable()
    st = pstats.Stats(prof)
    totals: dict[str, float] = {}
    calls = 0
    for (filename, _line, _fn), (_cc, nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        totals[part_of(filename)] = totals.get(part_of(filename), 0.0) + tt
        calls += nc
    whole = sum(totals.values())
    print(f"## lockstep, {config.name}, {duration:g} s = {cycles} cycles (in process, run log on)\n")
    print(f"unprofiled: {wall:.2f} s wall = {duration / wall:.1f}x real time, {1e6 * cpu / cycles:.1f} us CPU a cycle; "
          f"profiled: {calls / cycles:.0f} Python calls a cycle\n")
    print("| part | us a cycle (profiled) | share |\n|---|---|---|")
    for name, tt in sorted(totals.items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {1e6 * tt / cycles:.1f} | {100 * tt / whole:.1f} % |")
    print()


def replay(log: Path) -> None:
    t0 = time.perf_counter()
    from hil.analysis import plots, report
    from hil.analysis import replay as rp
    from hil.cli import replay as cli  # noqa: F401

    marks = [("start-up (imports)", time.perf_counter() - t0)]
    from hil.run.session import truth_path_for

    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        truth = truth_path_for(log)
        t = time.perf_counter()
        res = rp.replay(log, truth=truth if truth.exists() else None)
        marks.append(("open, read, estimate again, score", time.perf_counter() - t))
        t = time.perf_counter()
        pngs = plots.write_plots(res, out)
        marks.append(("plots", time.perf_counter() - t))
        t = time.perf_counter()
        report.write_report(res, pngs, out)
        marks.append(("report", time.perf_counter() - t))
    total = sum(s for _n, s in marks)
    print(f"## replay of {log} ({res.duration:.0f} s of log): {total:.2f} s = {res.duration / total:.0f}x\n")
    print("| phase | s | share |\n|---|---|---|")
    for name, s in marks:
        print(f"| {name} | {s:.2f} | {100 * s / total:.1f} % |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    ap.add_argument("--replay", type=Path, help="also a replay of this log")
    args = ap.parse_args()
    lockstep(args.config, args.duration)
    if args.replay is not None:
        replay(args.replay)
    return 0


if __name__ == "__main__":
    sys.exit(main())
