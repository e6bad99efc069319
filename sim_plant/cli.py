"""``sim-plant``: the emulated two-drive rig on a CAN bus, until SIGINT/SIGTERM.

Prints ``ready`` (flushed) once listening. Exit codes: 0 clean stop, 1 run-time fault, 2 bad input; errors are
one line. ``udp_multicast`` is opened only through :func:`drivers.bus.open_bus` (``hop_limit=0``).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from drivers.bus import open_bus
from hil.config import INTERFACES, EmulatorMode, load_config, with_bus
from hil.config.faults import parse_faults
from hil.log.dist import dist_version
from hil.log.errors import LogError
from hil.timing import freeze_the_heap
from observer.errors import ConfigError, HilError
from sim_plant.emulator import Emulator

PROG = "sim-plant"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Emulated CiA 402 two-drive elastic-joint rig on a CAN bus.")
    p.add_argument("--version", action="version", version=f"{PROG} {dist_version()}")
    p.add_argument("--config", required=True, type=Path, help="YAML configuration (plant, drives, encoder, loop)")
    # python-can's tools spell them -i/-c/-b; --can-* are the older names, kept
    p.add_argument("-i", "--interface", "--can-interface", dest="interface", choices=INTERFACES,
                   help="python-can interface (default: bus.interface of the config)")
    p.add_argument("-c", "--channel", "--can-channel", dest="channel",
                   help="channel (default: bus.channel of the config)")
    p.add_argument("-b", "--bitrate", type=float, help="bitrate [bit/s] (default: bus.bitrate of the config)")
    p.add_argument("--port", "--can-port", dest="port", type=int,
                   help="UDP port for udp_multicast, one per run (default: bus.port of the config)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const=EmulatorMode.LOCKSTEP,
                      help="advance the plant exactly 1/rate per SYNC (deterministic)")
    mode.add_argument("--wall-clock", dest="mode", action="store_const", const=EmulatorMode.WALL_CLOCK,
                      help="advance the plant by the real time elapsed between SYNCs")
    p.add_argument("--rate", type=float, help="SYNC rate [Hz] for lockstep (default: loop.rate of the config)")
    p.add_argument("--truth-log", type=Path, help="write the true plant state at every SYNC to this MCAP file")
    p.add_argument("--clock-offset-ns", type=int, metavar="NS",
                   help="the run's clock, epoch minus monotonic ns, for the truth log's log_time (default: now's)")
    p.add_argument("--truth-split", type=int, default=0, metavar="CYCLES",
                   help="write the truth log in parts of this many SYNCs (NAME-0001.truth.mcap, …; hil run's log.split)")
    p.add_argument("--run-id", default="", help="the run's id, written into every part of a split truth log")
    p.add_argument("--cpu", type=int, metavar="N",
                   help="move to CPU N once the truth log's writer has started (the writer keeps the CPUs this began on)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, e.g. drop_tpdo:node=1,fraction=0.1 (repeatable)")
    return p


def run(args: argparse.Namespace) -> int:
    cfg = with_bus(load_config(args.config), interface=args.interface, channel=args.channel, bitrate=args.bitrate,
                   port=args.port)
    bus_cfg, port = cfg.bus, cfg.bus.port
    if bus_cfg.interface == "udp_multicast" and port == 0:
        raise ConfigError("--port: udp_multicast needs a port of its own for every run (none given, bus.port is 0)")
    if args.rate is not None and not args.rate > 0:
        raise ConfigError(f"--rate: must be > 0 Hz, got {args.rate}")
    if args.truth_split < 0:
        raise ConfigError(f"--truth-split: must be >= 0, got {args.truth_split}")
    faults = parse_faults(args.fault)
    if args.cpu is not None:
        check_cpu(args.cpu)
    if args.truth_log is not None and not args.truth_log.parent.is_dir():
        raise ConfigError(f"--truth-log: directory {str(args.truth_log.parent)!r} does not exist")
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    bus = open_bus(bus_cfg, port=port or None)
    try:
        try:
            emu = Emulator(cfg, bus, mode=args.mode, truth_log=args.truth_log, faults=faults, rate=args.rate,
                           clock_offset_ns=args.clock_offset_ns, truth_split=args.truth_split, run_id=args.run_id)
        except LogError as exc:
            raise ConfigError(str(exc)) from None
        with emu:
            if args.cpu is not None:
                os.sched_setaffinity(0, {args.cpu})
            if emu.mode is EmulatorMode.WALL_CLOCK:
                realtime_priority(cfg.emulator.rt_priority)
            freeze_the_heap()  # before "ready": no full collection while SYNCs wait
            print("ready", flush=True)
            emu.serve(stop)
            emu.drain()  # frames that came before the stop still count (an RPDO is a command received)
            # Stopped while a drive is still enabled (hil died without shutting down: SIGTERM by
            # PR_SET_PDEATHSIG): the master is gone, so the RPDO watchdog expires before the rig powers off.
            emu.expire_watchdog(time.monotonic_ns())
    finally:
        bus.shutdown()
    return 0


def check_cpu(cpu: int) -> None:
    """``--cpu``: this process may run on that CPU (tried, then undone: the writer must start where it started)."""
    first = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, {cpu})
    except (OSError, ValueError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise ConfigError(f"--cpu: CPU {cpu} is not available to this process ({why})") from None
    os.sched_setaffinity(0, first)


def realtime_priority(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` (0: leave the process alone) for the emulator's receive path: it blocks in its
    receive call and wakes for a SYNC at once, ahead of whatever else runs on its CPU — the rig's drives answer
    in microseconds, whatever the PC does. A busy-waiting process must not have it (RT throttling stalls it);
    this one sleeps between frames. Returns whether it was set (not permitted: normal scheduling, said on stderr).
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        print(f"{PROG}: SCHED_FIFO {priority} not permitted ({exc}); normal scheduling", file=sys.stderr)
        return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # No other thread may hold the GIL for 5 ms while a SYNC waits (see hil.timing.prefer_the_loop_thread).
    sys.setswitchinterval(1e-4)
    try:
        return run(args)
    except HilError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ConfigError) else 1  # bad input, else a run-time fault


if __name__ == "__main__":
    sys.exit(main())
