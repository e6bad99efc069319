"""Replay speed (a multiple of real time) and peak memory on a 1 kHz run log of ≥ 60 s.

    /work/venv/bin/python bench/replay.py [--log PATH] [--duration 60]

With ``--log`` of a ``hil run --emulate`` log (e.g. ``hil run --config configs/paper.yaml --emulate --lockstep
--duration 60 --log /tmp/r60.mcap``) the replay against its truth log beside it is timed too.

Without ``--log`` the log is SYNTHESISED once and cached in /tmp (``hil run --emulate --lockstep --duration 60``
stops after ≈ 32 s on this loaded 2-core machine: the drives' heartbeat consumer times out). The synthesis is
the loop without CAN: the emulator's plant (``sim_plant.plant.Plant``), the PID on the sine of configs/paper.yaml,
‰ torque quantisation and the CiA 402 two-period torque delay, encoders quantised to 2^23 counts, the estimates
of the shared :class:`hil.run.pipeline.EstimationPipeline`, and five 8-byte frames a cycle (SYNC, 2 TPDO, 2 RPDO),
all through :class:`hil.log.runlog.RunLog` — so the replay can (and does) check bit-identity on it.

Targets (issue 6): ≥ 100× real time, goal 200×; the log is streamed (peak memory does not grow with the log
beyond the per-cycle series kept for the plots: 16 bytes/cycle of timing + 8 bytes/cycle per plotted trace).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # bench/*.py must not shadow the standard library

from hil.analysis.replay import replay, scales  # noqa: E402
from hil.config import load_config  # noqa: E402
from hil.log.columns import TOPIC_COLUMNS, decode_columns  # noqa: E402
from hil.log.read import RunLogReader  # noqa: E402
from hil.log.runlog import RunLog, config_metadata  # noqa: E402
from hil.log.schemas import TOPIC_CYCLE  # noqa: E402
from hil.run.controller import Pid  # noqa: E402
from hil.run.pipeline import EstimationPipeline, build_observers, make_lowpass  # noqa: E402
from hil.run.trajectory import make_trajectory  # noqa: E402
from sim_plant.plant import Plant  # noqa: E402

CONFIG = ROOT / "configs/paper.yaml"


@dataclass(frozen=True, slots=True)
class Frame:
    arbitration_id: int
    dlc: int
    data: bytes
    bus_timestamp: float


def synthesise(path: Path, duration: float) -> None:
    """Write a realistic 1 kHz run log of ``duration`` seconds at ``path`` (see the module docstring)."""
    cfg = load_config(CONFIG)
    rate = cfg.loop.rate
    dt = 1.0 / rate
    names = cfg.observer.run
    sm, sl = scales(cfg)
    pipeline = EstimationPipeline(build_observers(cfg), sm, sl, dt, make_lowpass(cfg))
    pid = Pid.from_config(cfg.controller, dt)
    ref = make_trajectory(cfg.controller.trajectory)
    plant = Plant(cfg.plant)
    overrides = json.dumps({"rate": None, "duration": duration, "mode": "lockstep"})
    meta = {"config": {**config_metadata(cfg), "yaml": CONFIG.read_text(encoding="utf-8"), "overrides": overrides},
            "observer": {"gain": ",".join(repr(g) for g in cfg.observer.gain), "run": ",".join(names)},
            "run": {"emulate": "synthesised", "mode": "lockstep", "rate_hz": repr(rate)}}
    n = round(duration * rate)
    period = round(1e9 * dt)
    applying = [0.0, 0.0]  # torque commanded one and two cycles ago [N m]
    with RunLog(path, names, meta, t0_ns=0, queue_size=1 << 22, overwrite=True) as log:
        for k in range(n):
            th_l, _wl, th_m, _wm = plant.state
            cm, cl = sm.rad_to_counts(th_m), sl.rad_to_counts(th_l)
            theta_m, theta_l, acc_l, _tau, est = pipeline.estimate(cm, cl)
            t = k * dt
            r = ref.value(t)
            pm = sm.torque_to_permille(pid.update(r, theta_m))
            tau_sent = sm.permille_to_torque(pm)
            pipeline.commanded(tau_sent)
            t_ns = k * period
            log.cycle(t_ns, (k, t, cm, cl, theta_m, theta_l, acc_l, r, tau_sent, applying[1]), est,
                      0, 150_000 + (k * 7919) % 40_000)
            for cid, data in ((0x080, b""), (0x181, (cm & 0xFFFFFFFF).to_bytes(4, "little") + b"\x27\x06\0\0"),
                              (0x182, (cl & 0xFFFFFFFF).to_bytes(4, "little") + b"\x27\x06\0\0"),
                              (0x201, (pm & 0xFFFF).to_bytes(2, "little") + b"\x0f\0"), (0x202, b"\0\0\x0f\0")):
                log.frame(t_ns, Frame(cid, len(data), data, t_ns * 1e-9), cid != 0x080 and cid < 0x200)
            plant.advance(dt, applying[1], 0.0)  # SYNC k → k+1 under the command of cycle k−1
            applying = [tau_sent, applying[0]]
        if log.dropped:
            raise SystemExit(f"bench: the synthesised log dropped {log.dropped} items")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, help="a run log to replay (default: synthesise one, cached in /tmp)")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of the synthesised log")
    args = ap.parse_args()
    log = args.log
    if log is None:
        log = Path(f"/tmp/hil-bench-replay-{args.duration:g}s.mcap")
        if not log.exists():
            t = time.perf_counter()
            synthesise(log, args.duration)
            print(f"synthesised {log} in {time.perf_counter() - t:.1f} s")
    reader = RunLogReader(log)
    fields = reader.fields()
    print(f"log: {log}  {log.stat().st_size / 1e6:.1f} MB  cycles {reader.statistics().message_counts[TOPIC_CYCLE]}")

    t = time.perf_counter()
    n_lib = sum(1 for _ in reader.cycles())
    lib = time.perf_counter() - t
    t = time.perf_counter()
    n_cols = sum(len(decode_columns(d, fields)["t_ns"]) for d in reader.message_data(TOPIC_COLUMNS))
    cols = time.perf_counter() - t
    assert n_lib == n_cols
    print(f"read+decode every cycle: /hil/cycle through the mcap library {1e6 * lib / n_lib:.1f} us/cycle, "
          f"/hil/columns through the message index {1e6 * cols / n_cols:.2f} us/cycle, ratio {lib / cols:.0f}")

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for label in ("cold: first replay in this process, numba's start-up (~0.5 s) included", "warm"):
        cpu = time.process_time()
        res = replay(log)
        cpu = time.process_time() - cpu
        sim = res.cycles / res.rate
        print(f"replay (4 observers, recorded configuration), {label}: {res.cycles} cycles = {sim:.1f} s of log in "
              f"{res.wall_s:.3f} s wall: {sim / res.wall_s:.1f}x real time (target 100x, goal 200x), "
              f"{1e6 * res.wall_s / res.cycles:.2f} us/cycle; on CPU time {sim / cpu:.1f}x; "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    truth = log.with_name(log.stem + ".truth.mcap")  # a `hil run --emulate` log has its truth log beside it
    if truth.exists():
        rt = replay(log, truth=truth)
        print(f"replay with the truth log {truth.name}: {rt.cycles / rt.rate / rt.wall_s:.1f}x real time "
              f"({1e6 * rt.wall_s / rt.cycles:.2f} us/cycle, {rt.scores.truth_cycles} cycles scored against the truth)")
    print(f"bit-identical: {all(i.identical for i in res.identity.values())} "
          f"({', '.join(f'{k} {v.mismatched}/{v.compared}' for k, v in res.identity.items())} mismatched)")
    res1 = replay(log, observers=["rigid"])
    print(f"replay of the rigid baseline only: {res1.cycles / res1.rate / res1.wall_s:.1f}x real time "
          f"({1e6 * res1.wall_s / res1.cycles:.1f} us/cycle: the read/decode/score floor)")
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    replay(log, observers=["rigid"])
    _cur, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"peak Python allocations during a replay (tracemalloc): {peak / 1e6:.1f} MB for a "
          f"{log.stat().st_size / 1e6:.1f} MB log ({peak / res1.cycles:.0f} B/cycle); "
          f"ru_maxrss {rss0 / 1e3:.0f} MB before, {rss1 / 1e3:.0f} MB after the replays")
    return 0


if __name__ == "__main__":
    sys.exit(main())
