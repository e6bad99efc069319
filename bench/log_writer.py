"""Run-log cost as the loop sees it: producer-side call cost, loop wake lateness with logging off vs on, and
the writer process's chunk-close time for several chunk sizes. Prints figures (ratios for on/off in one run).

    .venv/bin/python bench/log_writer.py [--duration 10] [--frames 5]

A 1 kHz loop sleeps to absolute deadlines (time.sleep, like WaitStrategy.SLEEP) and per cycle makes one
``cycle()`` and ``--frames`` ``frame()`` calls with realistic values (4 observers).
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import can

from hil.log.runlog import RunLog

OBSERVERS = ("proposed", "conventional", "rigid", "luenberger")


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def _run(duration: float, n_frames: int, log: RunLog | None, rate: float = 1000.0) -> dict[str, list[float]]:
    rng = random.Random(1)
    period = round(1e9 / rate)
    n = round(duration * rate)
    late: list[float] = []
    c_cost: list[float] = []
    f_cost: list[float] = []
    frames = [can.Message(arbitration_id=0x181 + i, data=bytes(rng.randrange(256) for _ in range(8)),
                          is_extended_id=False, timestamp=time.time()) for i in range(n_frames)]
    clock, pc = time.monotonic_ns, time.perf_counter_ns
    t0 = clock() + period
    for k in range(n):
        deadline = t0 + k * period
        rest = deadline - clock()
        if rest > 0:
            time.sleep(rest * 1e-9)
        woke = clock()
        late.append((woke - deadline) * 1e-3)
        head = (k, k * 1e-3, rng.randrange(1 << 23), rng.randrange(1 << 23), rng.random(), rng.random(),
                rng.gauss(0, 100), rng.random(), rng.gauss(0, 3), rng.gauss(0, 3))
        ests = [(rng.random(), rng.random(), rng.random(), rng.random()) for _ in OBSERVERS]
        if log is not None:
            a = pc()
            log.cycle(woke, head, ests, woke - deadline, 150_000)
            b = pc()
            for m in frames:
                log.frame(woke, m, True)
            c = pc()
            c_cost.append((b - a) * 1e-3)
            f_cost.append((c - b) * 1e-3 / max(1, n_frames))
    return {"late": late, "cycle": c_cost, "frame": f_cost}


def _row(name: str, xs: list[float]) -> str:
    return (f"  {name:<28} p50 {statistics.median(xs):8.2f}  p99 {_pct(xs, 0.99):8.2f}  "
            f"p99.9 {_pct(xs, 0.999):8.2f}  max {max(xs):8.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run")
    ap.add_argument("--frames", type=int, default=5, help="frame() calls per cycle (SYNC + 2 TPDO + 2 RPDO)")
    ap.add_argument("--chunk-kib", type=int, nargs="+", default=[64, 128, 256, 1024])
    args = ap.parse_args()
    print(f"bench/logging.py: 1 kHz, {args.duration:g} s per run, 1 cycle + {args.frames} frames per cycle, "
          f"{len(OBSERVERS)} observers, Python {sys.version.split()[0]}, {os.cpu_count()} CPUs, "
          f"switch interval {sys.getswitchinterval() * 1e3:g} ms")
    off = _run(args.duration, args.frames, None)
    p99_off = _pct(off["late"], 0.99)
    print("loop wake lateness [us], logging off:")
    print(_row("plain sleep loop", off["late"]))
    with tempfile.TemporaryDirectory() as tmp:
        for kib in args.chunk_kib:
            path = Path(tmp) / f"bench_{kib}.mcap"
            with RunLog(path, OBSERVERS, {"config": {"yaml": "bench"}}, chunk_size=kib * 1024,
                        flush_interval=1.0) as log:
                on = _run(args.duration, args.frames, log)
                backlog, dropped = log.queued, log.dropped  # bytes the pipe had not taken, items dropped
                t_close = time.perf_counter()
            t_close = time.perf_counter() - t_close
            closes = [c * 1e-6 for c in log.chunk_close_ns]
            size = path.stat().st_size
            print(f"chunk_size {kib} KiB: file {size / 1e6:.2f} MB = {size / args.duration / 1e3:.0f} kB/s "
                  f"compressed, {len(closes)} chunks ({len(closes) / args.duration:.1f}/s), dropped {dropped}, "
                  f"backlog at the end {backlog} bytes, close() {t_close * 1e3:.0f} ms")
            print(_row("wake lateness [us]", on["late"]))
            print(f"  {'p99 lateness on/off':<28} {_pct(on['late'], 0.99) / p99_off:.2f}   "
                  f"max on/off {max(on['late']) / max(off['late']):.2f}")
            print(_row("cycle() call [us]", on["cycle"]))
            print(_row("frame() call [us] (each)", on["frame"]))
            if closes:
                print(f"  {'chunk close [ms]':<28} p50 {statistics.median(closes):8.3f}  "
                      f"p99 {_pct(closes, 0.99):8.3f}  max {max(closes):8.3f}")
    _writer_cost(args.frames)


def _writer_cost(n_frames: int) -> None:
    """The writer process's work per item, from one direct pass over packed records (hil.log.writer.LogFile)."""
    from hil.log import wire as logwire
    from hil.log.schemas import cycle_fields
    from hil.log.wire import Kind
    from hil.log.writer import LogFile

    rng = random.Random(2)
    fields = cycle_fields(OBSERVERS)
    layout = logwire.cycle_struct(fields)
    with tempfile.TemporaryDirectory() as tmp:
        header = {"path": str(Path(tmp) / "w.mcap"), "overwrite": True, "observers": list(OBSERVERS),
                  "fields": list(fields), "t0_ns": 0, "chunk_size": 1 << 30, "flush_interval": 1e6,
                  "queue_size": 1, "library": "bench", "metadata": {}, "clock_offset_ns": 0, "can_channel": "bench",
                  "frames": []}
        log = LogFile(header)
        n = 2000
        cycles = [logwire.make_cycle(layout, k, (k, k * 1e-3, rng.randrange(1 << 23), rng.randrange(1 << 23),
                                                 *(rng.random() for _ in range(6 + 4 * len(OBSERVERS))),
                                                 1.0, 150.0))[logwire.HEAD.size:] for k in range(n)]
        frame = logwire.make_frame(0, time.time(), 0x181, 8, bytes(8), True)[logwire.HEAD.size:]
        t = time.perf_counter_ns()
        for c in cycles:
            log.add(Kind.CYCLE, c)
        t_c = (time.perf_counter_ns() - t) / n * 1e-3
        t = time.perf_counter_ns()
        for _ in range(n):
            log.add(Kind.FRAME, frame)
        t_f = (time.perf_counter_ns() - t) / n * 1e-3
        log.finish({"cycles": 0, "frames": 0, "events": 0, "t_ns": n})
    print(f"writer process: {t_c:.1f} us per cycle record (JSON, columns, MCAP), {t_f:.1f} us per frame; "
          f"{(t_c + n_frames * t_f) / 1e3 * 100:.1f} % of one core at 1 kHz (SCHED_IDLE, off the loop's GIL)")


if __name__ == "__main__":
    main()
