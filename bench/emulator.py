"""Emulator figures: lockstep speed (multiple of real time at 1 kHz) and wall-clock TPDO latency.

Run ``python bench/emulator.py [--config configs/paper.yaml] [--seconds 5]`` from the repository root. It prints:

1. lockstep, in process: a PD master drives :meth:`Emulator.handle` directly (emulator frames still go out on a
   python-can ``virtual`` bus); simulated seconds per wall second, and the share of that time spent in the plant;
2. lockstep, ``sim-plant`` child over ``udp_multicast`` (hop_limit=0): the master sends the next SYNC as soon as
   both TPDOs are in; simulated seconds per wall second;
3. wall-clock, ``sim-plant`` child at 1 kHz, once with zero torque (plant at rest: the emulator's own latency)
   and once under the PID (plant cost included): the delay from sending each SYNC to receiving each TPDO on the
   master side (two UDP hops plus the emulator's work: an upper bound of "TPDO sent after its SYNC"),
   percentiles and the share later than 200 µs, and the share of TPDOs that never came.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from drivers import codec
from drivers.bus import open_bus
from drivers.codec import Frame, NmtCommand
from drivers.settings import BusConfig, BusInterface
from hil.config import Config, EmulatorMode, load_config
from hil.run.emulate import free_udp_port
from hil.timing import pin_loop, place
from observer.errors import HilError
from sim_plant.cli import realtime_priority
from sim_plant.emulator import Emulator
from sim_plant.plant import Plant, PlantSnapshot

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2"


def as_message(f: Frame) -> can.Message:
    return can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False)


class Pid:
    """The config's PID on the motor encoder tracking 1 rad, 0.5 Hz (the issue's test motion) → permille."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.integral = 0.0
        self.previous: float | None = None

    def __call__(self, k: int, position_counts: int) -> int:
        c, dt = self.cfg.controller, 1.0 / self.cfg.loop.rate
        theta = position_counts * 2 * math.pi / self.cfg.encoder.resolution
        error = math.sin(2 * math.pi * 0.5 * k * dt) - theta
        self.integral += error * dt
        speed = 0.0 if self.previous is None else (theta - self.previous) / dt
        self.previous = theta
        tau = max(-c.torque_limit, min(c.torque_limit, c.kp * error + c.ki * self.integral - c.kd * speed))
        return round(1000 * tau / self.cfg.drives.motor.rated_torque)


class TimedPlant:
    """Wraps the emulator's plant to time :meth:`advance` separately from the rest of the SYNC handling."""

    def __init__(self, plant: Plant) -> None:
        self.inner = plant
        self.ns = 0

    @property
    def state(self) -> tuple[float, float, float, float]:
        return self.inner.state

    @property
    def filtered_acceleration(self) -> float:
        return self.inner.filtered_acceleration

    def link_acceleration(self, tau_l: float) -> float:
        return self.inner.link_acceleration(tau_l)

    def advance(self, dt: float, tau_m: float, tau_l: float, continues: bool = False) -> None:
        t0 = time.perf_counter_ns()
        self.inner.advance(dt, tau_m, tau_l, continues)
        self.ns += time.perf_counter_ns() - t0

    def snapshot(self) -> PlantSnapshot:
        return self.inner.snapshot()

    def restore(self, snap: PlantSnapshot) -> None:
        self.inner.restore(snap)


def lockstep_in_process(cfg: Config, seconds: float) -> None:
    emu_bus = can.Bus(interface="virtual", channel="bench", receive_own_messages=False)
    master = can.Bus(interface="virtual", channel="bench")
    with Emulator(cfg, emu_bus, mode=EmulatorMode.LOCKSTEP) as emu:
        plant = emu.plant
        timed = TimedPlant(plant)
        emu.plant = timed  # type: ignore[assignment]
        pid = Pid(cfg)
        emu.start(0)
        for n in (1, 2):
            emu.handle(as_message(codec.make_sdo_download(n, 0x6060, 0, b"\x0a")), 0)
        emu.handle(as_message(codec.make_nmt(NmtCommand.START, 0)), 0)
        sync = as_message(codec.make_sync())
        cycles = round(seconds * cfg.loop.rate)
        sync_ns = 0
        t0 = time.perf_counter_ns()
        for k in range(cycles):
            sync_t0 = time.perf_counter_ns()
            emu.handle(sync, 0)
            sync_ns += time.perf_counter_ns() - sync_t0
            position = 0
            while (m := master.recv(0)) is not None:
                if m.arbitration_id == 0x181:
                    position = codec.parse_tpdo1(bytes(m.data)).position
            cw = 0x0F if k >= 2 else (0x06, 0x07)[k]
            emu.handle(as_message(codec.make_rpdo1(1, cw, pid(k, position))), 0)
            emu.handle(as_message(codec.make_rpdo1(2, cw, 0)), 0)
        wall = (time.perf_counter_ns() - t0) * 1e-9
    master.shutdown()
    emu_bus.shutdown()
    us = 1e-3 / cycles
    print(f"lockstep in-process @ {cfg.loop.rate:.0f} Hz: {cycles / cfg.loop.rate:.1f} s simulated in {wall:.2f} s "
          f"-> {cycles / cfg.loop.rate / wall:.2f}x real time; per cycle {wall / cycles * 1e6:.0f} us: "
          f"plant.advance {timed.ns * us:.0f} us ({plant.steps / cycles:.1f} sub-steps, "
          f"{plant.rejected / cycles:.2f} rejected), rest of SYNC handling {(sync_ns - timed.ns) * us:.0f} us, "
          f"2 RPDOs + test master {(wall * 1e9 - sync_ns) * us:.0f} us; "
          f"emulator without the plant {cycles / cfg.loop.rate / (wall - timed.ns * 1e-9):.1f}x real time")


class LagEmulator(Emulator):
    """Records, per SYNC, the emulator's own share of the latency: from ``recv`` returning the SYNC to the first
    TPDO handed to the bus (monotonic clock; the kernel's and python-can's receive path are not in it)."""

    lags: list[float]
    _sync_ns = 0

    def _sync(self, now_ns: int, stamp: float) -> None:
        self._sync_ns = now_ns
        super()._sync(now_ns, stamp)
        self._sync_ns = 0

    def _send(self, frame: Frame, wire: float = 0.0) -> None:
        super()._send(frame, wire)
        if self._sync_ns:
            self.lags.append((time.monotonic_ns() - self._sync_ns) * 1e-9)
            self._sync_ns = 0


def child_main(config: Path, port: int, mode: EmulatorMode) -> None:
    """The emulator process of the wall-clock bench: like ``sim-plant``, plus the lag record printed on SIGTERM."""
    cfg = load_config(config)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda _s, _f: stop.set())
    bus = open_bus(dataclasses.replace(cfg.bus, interface=BusInterface.UDP_MULTICAST, channel=GROUP), port=port)
    with LagEmulator(cfg, bus, mode=mode) as emu:
        emu.lags = []
        realtime_priority(cfg.emulator.rt_priority)  # as sim-plant in wall-clock mode
        print("ready", flush=True)
        try:
            emu.serve(stop)
        except HilError as exc:
            print(f"emulator failed: {exc}", file=sys.stderr)
    bus.shutdown()
    print(json.dumps(emu.lags), flush=True)


HELPER_CPUS: frozenset[int] | None = None


class Child:
    def __init__(self, config: Path, port: int, mode: str) -> None:
        if mode == "--lag":
            cmd = [sys.executable, "-m", "bench.emulator", "--child-port", str(port), "--config", str(config)]
        else:
            cmd = [sys.executable, "-m", "sim_plant.cli", "--config", str(config), "--can-interface",
                   "udp_multicast", "--can-channel", GROUP, "--can-port", str(port), mode]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE)
        place(self.proc.pid, HELPER_CPUS)  # as hil run places its emulator: off the master's CPU
        assert self.proc.stdout is not None
        fd, buf, end = self.proc.stdout.fileno(), b"", time.monotonic() + 20
        while b"ready" not in buf and time.monotonic() < end:
            if select.select([fd], [], [], 1.0)[0]:
                buf += os.read(fd, 1024) or b"EOF"
                if buf.endswith(b"EOF"):
                    raise SystemExit("sim-plant did not start")

    def stop(self) -> bytes:
        """SIGTERM; what the child printed after 'ready'."""
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=30)
        return out


def bring_up(bus: can.BusABC) -> None:
    end = time.monotonic() + 5
    seen: set[int] = set()
    while seen != {0x701, 0x702} and time.monotonic() < end:  # boot-up
        m = bus.recv(0.5)
        if m is not None:
            seen.add(m.arbitration_id)
    for n in (1, 2):
        bus.send(as_message(codec.make_sdo_download(n, 0x6060, 0, b"\x0a")))
        while (m := bus.recv(2.0)) is not None and m.arbitration_id != 0x580 + n:
            pass
    bus.send(as_message(codec.make_nmt(NmtCommand.START, 0)))


def wait_tpdos(bus: can.BusABC, deadline: float) -> dict[int, tuple[int, int]]:
    got: dict[int, tuple[int, int]] = {}
    while len(got) < 2:
        m = bus.recv(max(0.0, deadline - time.perf_counter()))
        if m is None:
            break
        if m.arbitration_id in (0x181, 0x182):
            got[m.arbitration_id] = (time.perf_counter_ns(), codec.parse_tpdo1(bytes(m.data)).position)
    return got


def lockstep_udp(cfg: Config, config: Path, seconds: float) -> None:
    port = free_udp_port()
    bus = open_bus(BusConfig(BusInterface.UDP_MULTICAST, GROUP, 1e6, 0), port=port)
    child = Child(config, port, "--lockstep")
    try:
        bring_up(bus)
        cycles = round(seconds * cfg.loop.rate)
        position = 0
        pid = Pid(cfg)
        t0 = time.perf_counter()
        for k in range(cycles):
            bus.send(as_message(codec.make_sync()))
            got = wait_tpdos(bus, time.perf_counter() + 1.0)
            position = got.get(0x181, (0, position))[1]
            cw = 0x0F if k >= 2 else (0x06, 0x07)[k]
            bus.send(as_message(codec.make_rpdo1(1, cw, pid(k, position))))
            bus.send(as_message(codec.make_rpdo1(2, cw, 0)))
        wall = time.perf_counter() - t0
    finally:
        child.stop()
        bus.shutdown()
    print(f"lockstep sim-plant child over udp_multicast: {cycles / cfg.loop.rate:.1f} s simulated in {wall:.2f} s "
          f"-> {cycles / cfg.loop.rate / wall:.2f}x real time ({wall / cycles * 1e6:.0f} us per cycle incl. 2 hops)")


def wall_clock_udp(cfg: Config, config: Path, seconds: float, closed_loop: bool) -> None:
    port = free_udp_port()
    bus = open_bus(BusConfig(BusInterface.UDP_MULTICAST, GROUP, 1e6, 0), port=port)
    child = Child(config, port, "--lag")
    period = 1.0 / cfg.loop.rate
    out = b""
    delays: list[int] = []
    missing = 0
    try:
        bring_up(bus)
        cycles = round(seconds * cfg.loop.rate)
        start = time.perf_counter() + 0.05
        position = 0
        pid = Pid(cfg)
        for k in range(cycles):
            target = start + k * period
            pause = target - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
            sent = time.perf_counter_ns()
            bus.send(as_message(codec.make_sync()))
            got = wait_tpdos(bus, target + 0.9 * period)
            missing += 2 - len(got)
            delays += [t - sent for t, _ in got.values()]
            position = got.get(0x181, (0, position))[1]
            cw = 0x0F if k >= 2 else (0x06, 0x07)[k]
            bus.send(as_message(codec.make_rpdo1(1, cw, pid(k, position) if closed_loop else 0)))
            bus.send(as_message(codec.make_rpdo1(2, cw, 0)))
    finally:
        out = child.stop()
        bus.shutdown()
    lags = np.array(json.loads(out.strip().splitlines()[-1]) or [math.nan]) * 1e6
    d = np.array(delays) / 1e3 if delays else np.array([math.nan])
    total = 2 * cycles
    late = int(np.sum(d > 200.0)) + missing
    motion = "PID-tracked 1 rad 0.5 Hz sine" if closed_loop else "zero torque, plant at rest"
    print(f"wall-clock sim-plant child @ {cfg.loop.rate:.0f} Hz over udp_multicast, {motion}, {cycles} SYNCs: "
          f"SYNC->TPDO at the master p50 {np.percentile(d, 50):.0f} us, p99 {np.percentile(d, 99):.0f} us, "
          f"p99.9 {np.percentile(d, 99.9):.0f} us, max {d.max():.0f} us; "
          f"later than 200 us or missing: {late}/{total} = {100 * late / total:.2f} % (missing {missing})")
    print(f"    in the emulator, SYNC received -> first TPDO sent, {lags.size} SYNCs handled: "
          f"p50 {np.percentile(lags, 50):.0f} us, p99 {np.percentile(lags, 99):.0f} us, "
          f"p99.9 {np.percentile(lags, 99.9):.0f} us, max {lags.max():.0f} us; "
          f"later than 200 us: {100 * np.mean(lags > 200.0):.2f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "paper.yaml")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--child-port", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_port is not None:
        child_main(args.config, args.child_port, EmulatorMode.WALL_CLOCK)
        return
    cfg = load_config(args.config)
    global HELPER_CPUS
    HELPER_CPUS = pin_loop(cfg.loop)  # the master of this bench runs where hil's loop would (loop.cpu)
    print(f"master on CPU(s) {sorted(os.sched_getaffinity(0))}, sim-plant on {sorted(HELPER_CPUS or [])}")
    lockstep_in_process(cfg, args.seconds)
    lockstep_udp(cfg, args.config, args.seconds)
    wall_clock_udp(cfg, args.config, args.seconds, closed_loop=False)
    wall_clock_udp(cfg, args.config, args.seconds, closed_loop=True)


if __name__ == "__main__":
    main()
