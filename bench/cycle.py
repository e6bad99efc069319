"""Cost of one master transaction (SYNC → both TPDO1 → both RPDO1) on ``udp_multicast``, and the bus budget.

The emulated rig runs as a ``sim-plant --lockstep`` child process on a port of its own (hop_limit=0, nothing
leaves the machine). Printed: wall time per transaction (includes the emulator's reply, i.e. its plant step),
the master's own CPU time per transaction (``time.thread_time_ns``), both as median / p99 / max in µs, and the
computed worst-case bus load of the configured cycle at 1 Mbit/s for 1 kHz and 2 kHz.

Usage: ``python bench/cycle.py [--cycles N] [--config configs/paper.yaml]``
"""

from __future__ import annotations

import argparse
import dataclasses
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import can
import numpy as np

from drivers.budget import budget
from drivers.bus import open_bus
from drivers.codec import make_rpdo1, make_tpdo1
from drivers.cycle import CycleCollector
from drivers.master import Master, master_can_ids
from drivers.monitor import Monitor, Port
from hil.config import load_config

ROOT = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class InstantDrives(can.BusABC):
    """A python-can bus whose two 'drives' answer a SYNC at once, in-process: the master's own cost, no I/O."""

    def __init__(self) -> None:
        super().__init__(channel="instant")
        self.queue: deque[can.Message] = deque()
        self.frames = [can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False)
                       for f in (make_tpdo1(1, 0x0237, 123, 5), make_tpdo1(2, 0x0237, -45, 0))]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == 0x080:
            self.queue.extend(self.frames)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False


def master_only(n: int) -> np.ndarray:
    """Per transaction (drain, SYNC, 2 TPDO1, 2 RPDO1) on :class:`InstantDrives`, ns."""
    bus = InstantDrives()
    port = Port(bus, time.monotonic_ns, None)
    monitor = Monitor((1, 2), 10**15)
    collector = CycleCollector(port, monitor, 1, 2, 10**8)
    monitor.start_consuming(time.monotonic_ns())
    rpdos = [make_rpdo1(n, 0x000F, 100) for n in (1, 2)]
    out = np.empty(n, dtype=np.int64)
    for k in range(n):
        t0 = time.perf_counter_ns()
        collector.transaction()
        for f in rpdos:
            port.send(f.arbitration_id, f.data)
        out[k] = time.perf_counter_ns() - t0
    bus.shutdown()
    return out


def stats(label: str, values_ns: np.ndarray) -> str:
    us = values_ns / 1e3
    return (f"{label:<34} median {np.median(us):8.1f} us   p99 {np.percentile(us, 99):8.1f} us   "
            f"max {us.max():8.1f} us")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    args = ap.parse_args()
    cfg = load_config(args.config)
    drives = dataclasses.replace(cfg.drives, heartbeat_timeout=2.0)
    port = free_udp_port()
    bus = open_bus(cfg.bus, port, master_can_ids(drives))
    child = subprocess.Popen([sys.executable, "-m", "sim_plant.cli", "--config", str(args.config),
                              "--can-interface", "udp_multicast", "--can-port", str(port), "--lockstep"],
                             cwd=ROOT, stdout=subprocess.PIPE, text=True)
    wall = np.empty(args.cycles, dtype=np.int64)
    cpu = np.empty(args.cycles, dtype=np.int64)
    try:
        assert child.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(child.stdout, selectors.EVENT_READ)
        if not sel.select(30.0) or child.stdout.readline().strip() != "ready":
            print("sim-plant did not start", file=sys.stderr)
            return 1
        # Lockstep: a long deadline, the transaction returns as soon as both TPDO1 are in.
        with Master(bus, drives, cfg.encoder.resolution, cfg.loop.rate, 1.0, lockstep=True) as m:
            m.bring_up()
            for _ in range(200):  # warm-up
                m.sync_collect()
                m.command(0.0, 0.0)
            for k in range(args.cycles):
                c0, t0 = time.thread_time_ns(), time.monotonic_ns()
                s = m.sync_collect()
                m.command(0.1, 0.0)
                wall[k] = time.monotonic_ns() - t0
                cpu[k] = time.thread_time_ns() - c0
        print(f"udp_multicast, sim-plant --lockstep child process, {args.cycles} transactions "
              f"(missing {s.missing_count}, late {s.late_count}, duplicate {s.duplicate_count})")
        print(stats("wall time per transaction", wall))
        print(stats("master CPU time per transaction", cpu))
        print(f"ratio wall/CPU (median)             {np.median(wall) / np.median(cpu):.2f}")
        own = master_only(args.cycles)
        print(stats("master alone (instant in-process bus)", own))
        print(f"ratio udp wall / master alone (median) {np.median(wall) / np.median(own):.1f}")
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        child.wait(10.0)
        bus.shutdown()
    for rate in (1000.0, 2000.0):
        b = budget(rate, 1e6)
        verdict = "REFUSED (> 100 %)" if b.load > 1 else "warn (> 70 %)" if b.load > 0.7 else "ok"
        print(f"bus load at 1 Mbit/s, {rate:g} Hz: {b.describe()} -> {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
