"""The emulator after a stall: how many cycles go without a TPDO when its process is stopped for S ms.

Run ``python bench/catchup.py [--config configs/paper.yaml] [--stalls 3,4,4.5,5] [--repeat 5]`` from the repository
root. A ``sim-plant --wall-clock`` child (as ``hil run --emulate`` starts it: on the helper CPUs, at its
``emulator.rt_priority``) serves a 1 kHz master over ``udp_multicast`` (hop_limit=0). Every 300 ms the master stops
the child with SIGSTOP for S ms (what a host that takes the emulator's vCPU away does to it) and goes on sending a
SYNC each period. Printed per S: the cycles in a row without both TPDOs inside their window (``loop.tpdo_deadline``
after the SYNC was sent), and how long after SIGCONT the first TPDO on time came: the catch-up, the time the
emulator needs for the SYNCs and RPDOs queued while it was stopped. With ``safety.tpdo_holdover`` 5 ms at 1 kHz a
run stops at the 6th missing cycle in a row (``hil.run.loop.tolerated_age_ns``).
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[0] = str(ROOT)  # the repository, not bench/, first on the path

from bench.emulator import GROUP, Child, as_message, bring_up, wait_tpdos  # noqa: E402
from drivers import codec  # noqa: E402
from drivers.bus import open_bus  # noqa: E402
from drivers.settings import BusConfig, BusInterface  # noqa: E402
from hil.config import load_config  # noqa: E402
from hil.run.emulate import free_udp_port  # noqa: E402

SPACING = 0.3  # s between stalls: the emulator is long caught up


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    p.add_argument("--stalls", default="3,4,4.5,5", help="stall lengths [ms], comma-separated")
    p.add_argument("--repeat", type=int, default=5, help="stalls of each length")
    args = p.parse_args()
    cfg = load_config(args.config)
    stalls = [float(s) * 1e-3 for s in args.stalls.split(",")]
    plan = [s for s in stalls for _ in range(args.repeat)]
    period, window = 1.0 / cfg.loop.rate, cfg.loop.tpdo_deadline
    port = free_udp_port()
    bus = open_bus(BusConfig(BusInterface.UDP_MULTICAST, GROUP, 1e6, 0), port=port)
    child = Child(args.config, port, "--wall-clock")
    runs: dict[float, list[int]] = {s: [] for s in stalls}
    resumes: dict[float, list[float]] = {s: [] for s in stalls}
    try:
        bring_up(bus)
        every = round(SPACING / period)
        cycles = every * (len(plan) + 1)
        start = time.perf_counter() + 0.05
        stopped_at = resume_at = None
        stall = 0.0
        missing_run = 0
        for k in range(cycles):
            target = start + k * period
            pause = target - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            if resume_at is not None and time.perf_counter() >= resume_at:
                os.kill(child.proc.pid, signal.SIGCONT)
                stopped_at, resume_at = resume_at, None
            bus.send(as_message(codec.make_sync()))
            got = wait_tpdos(bus, target + window)
            if len(got) < 2:
                missing_run += 1
            elif stopped_at is not None:  # the first cycle with both TPDOs after a stall
                runs[stall].append(missing_run)
                resumes[stall].append(time.perf_counter() - stopped_at)
                stopped_at, missing_run = None, 0
            else:
                missing_run = 0
            cw = 0x0F if k >= 2 else (0x06, 0x07)[k]
            bus.send(as_message(codec.make_rpdo1(1, cw, 0)))
            bus.send(as_message(codec.make_rpdo1(2, cw, 0)))
            if k and k % every == 0 and k // every <= len(plan) and resume_at is None and stopped_at is None:
                stall = plan[k // every - 1]
                missing_run = 0
                os.kill(child.proc.pid, signal.SIGSTOP)
                resume_at = time.perf_counter() + stall
    finally:
        os.kill(child.proc.pid, signal.SIGCONT)
        child.stop()
        bus.shutdown()
    print(f"sim-plant --wall-clock at {cfg.loop.rate:g} Hz, TPDO window {window * 1e6:.0f} us; "
          f"load average {os.getloadavg()[0]:.2f}")
    for s in stalls:
        r, t = runs[s], resumes[s]
        if not r:
            print(f"stopped {s * 1e3:g} ms: no stall recovered")
            continue
        print(f"stopped {s * 1e3:g} ms: cycles in a row without TPDO {sorted(r)} (6 or more stops a run); "
              f"first TPDO on time {1e3 * statistics.median(t):.2f} ms after SIGCONT (median; max "
              f"{1e3 * max(t):.2f})")


if __name__ == "__main__":
    main()
