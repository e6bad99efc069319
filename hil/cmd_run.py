"""``hil run``: bring the drives up, run the fixed-rate loop, shut down safely, print the summary.

Order matters: the bus budget is checked before any bus I/O; the bus is opened before the log file is created
(so a missing interface leaves nothing behind); on any fault the drives are brought to zero torque and disabled
before anything else happens (logging the reason comes after).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import can

from drivers.budget import check_budget
from drivers.bus import open_bus
from drivers.master import Master, master_can_ids
from drivers.monitor import FrameRecord
from hil.candump import export_candump
from hil.config import Config, EmulatorMode, load_config, with_overrides
from hil.controller import Pid, make_load_torque
from hil.emulate import EmulatorProcess, free_udp_port
from hil.loop import EXIT_CODES, HilLoop, LoopStats, SafeStop, StopReason
from hil.mcaplog import EventKind, NullLog, RunLog, config_metadata
from hil.pipeline import build_observers
from hil.signals import SignalGuard, StopRequested
from hil.summary import print_summary, summarise
from hil.timing import freeze_the_heap, pin_loop, prefer_the_loop_thread
from hil.trajectory import make_trajectory
from observer.errors import (
    ConfigError,
    DriveError,
    DriveFault,
    DriveTimeoutError,
    HilError,
    LogError,
    ObserverDesignError,
)
from sim_plant.faults import parse_faults

LOCKSTEP_DEADLINE = 1.0  # s: TPDO window against a lockstep emulator (it never loses frames, only delays them)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the HIL loop on the rig or on the emulated rig")
    p.add_argument("--config", required=True, type=Path, help="YAML configuration")
    p.add_argument("--emulate", action="store_true", help="start the emulated rig (sim-plant) on a private bus")
    p.add_argument("--duration", type=float, help="seconds to run (default: loop.duration)")
    p.add_argument("--rate", type=float, help="loop rate in Hz (default: loop.rate)")
    p.add_argument("--log", type=Path, help="MCAP log path (default: runs/<timestamp>.mcap)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing log")
    p.add_argument("--no-log", action="store_true", help="no MCAP log (to measure what logging costs the loop)")
    p.add_argument("--candump", type=Path, metavar="PATH",
                   help="also write the run's frames as a candump log (python-can .log format) after the run")
    p.add_argument("--summary-json", type=Path, metavar="PATH", help="also write the summary as JSON")
    p.add_argument("--fault", action="append", default=None, metavar="SPEC",
                   help="emulator fault to inject (repeatable; with --emulate)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_const", const=EmulatorMode.LOCKSTEP, dest="mode",
                      help="emulator advances one period per SYNC; the loop does not wait (deterministic)")
    mode.add_argument("--wall-clock", action="store_const", const=EmulatorMode.WALL_CLOCK, dest="mode",
                      help="real-time loop on absolute deadlines; the emulator follows real time")
    p.set_defaults(func=run)


def _resolve(args: argparse.Namespace) -> Config:
    if args.fault and not args.emulate:
        raise ConfigError("--fault: only with --emulate")
    cfg = load_config(args.config)
    nodes = (cfg.drives.motor.node_id, cfg.drives.load.node_id)
    for spec in parse_faults(tuple(cfg.emulator.faults) + tuple(args.fault or ())):  # here, not in the child
        if spec.node not in nodes:
            raise ConfigError(f"--fault {spec.text!r}: node {spec.node} is not a drive (nodes {nodes[0]}, {nodes[1]})")
    return with_overrides(cfg, rate=args.rate, duration=args.duration, mode=args.mode,
                          faults=tuple(args.fault or ()))


def _log_path(args: argparse.Namespace) -> Path:
    if args.log is not None:
        path = Path(args.log)
    else:
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{stamp}.mcap"
        path.parent.mkdir(exist_ok=True)
    if path.exists() and not args.overwrite:
        raise ConfigError(f"--log: {path} exists (use --overwrite to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ConfigError(f"--log: cannot write into {parent}")
    return path


def truth_path_for(log: Path) -> Path:
    """Where the emulator's truth log of a run sits: beside the run log."""
    return log.with_name(log.stem + ".truth.mcap")


@dataclass(frozen=True, slots=True)
class SessionResult:
    """How one run ended: the stop reason, its message, the loop's statistics, and a log failure if any."""

    reason: StopReason
    message: str
    stats: LoopStats
    log_error: str = ""


def run_session(cfg: Config, bus: can.BusABC, log_path: Path | None, metadata: Mapping[str, Mapping[str, str]],
                guard: SignalGuard, *, lockstep: bool, tpdo_deadline: float, overwrite: bool = False,
                peer_exit: Callable[[], int | None] | None = None,
                progress: Callable[[float, int, int], None] | None = None,
                announce: Callable[[str], None] | None = None,
                helper_cpus: frozenset[int] | None = None) -> SessionResult:
    """Log, bring-up, loop, safe shutdown on an open bus — the body of ``hil run``, also run in-process by tests.

    On every exit path the drives get zero torque on the next SYNC, are disabled and NMT-stopped
    (:meth:`Master.shutdown`) before the reason is logged; the log is then closed. Signals are polled through
    ``guard`` (they raise only during bring-up). ``peer_exit`` returns the emulator's exit code once it has died.
    """
    dt = 1.0 / cfg.loop.rate
    observers = list(zip(cfg.observer.run, build_observers(cfg), strict=True))
    log: RunLog | NullLog = (NullLog() if log_path is None  # LogError at open: nothing left behind
                             else RunLog(log_path, cfg.observer.run, metadata, overwrite=overwrite, cpus=helper_cpus))

    def sink(r: FrameRecord) -> None:
        log.frame(r.t_ns, r, r.is_rx)

    master = Master(bus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, tpdo_deadline, frame_sink=sink,
                    lockstep=lockstep)
    loop = HilLoop(cfg, master, observers, Pid.from_config(cfg.controller, dt),
                   make_trajectory(cfg.controller.trajectory), make_load_torque(cfg.controller), log,
                   lockstep=lockstep, stop_requested=lambda: _signal_reason(guard.received), progress=progress)
    reason, message = StopReason.COMPLETED, ""
    log.event(time.monotonic_ns(), EventKind.START, f"bring-up of nodes {cfg.drives.motor.node_id}, "
              f"{cfg.drives.load.node_id} on {cfg.bus.interface} {cfg.bus.channel}")
    try:
        if guard.received is not None:  # a signal during set-up: never start the drives
            raise StopRequested(guard.received)
        guard.raising = True
        if announce is not None:
            announce("bring-up")
        master.bring_up()
        guard.raising = False
        log.event(time.monotonic_ns(), EventKind.STATE, "drives in operation enabled; loop starts")
        reason = loop.run(cfg.loop.duration)
    except StopRequested as exc:
        reason, message = _signal_reason(exc.signum) or StopReason.SIGINT, str(exc)
    except SafeStop as exc:
        reason, message = exc.reason, str(exc)
    except DriveTimeoutError as exc:
        reason, message = StopReason.DRIVE_LOST, str(exc)
    except DriveFault as exc:
        reason, message = StopReason.DRIVE_FAULT, str(exc)
    except DriveError as exc:  # BusError included: python-can raised
        reason, message = StopReason.BUS_ERROR, str(exc)
    finally:
        guard.raising = False
        master.shutdown()  # zero torque, disable, NMT stop — before logging or anything else
    code = peer_exit() if peer_exit is not None else None
    if code is not None and reason is not StopReason.COMPLETED:
        message += f" (the emulator process exited with code {code})"
    if reason is StopReason.COMPLETED:
        log.event(time.monotonic_ns(), EventKind.STOP, f"completed {loop.stats.cycles} cycles")
    else:
        message = message or f"stopped by {reason.name}"
        log.event(time.monotonic_ns(), EventKind.SAFE_STOP,
                  f"{reason.name}: {message}; shutdown statuswords {_hex(master.shutdown_statuswords)}")
    log_error = ""
    try:
        log.close()
    except LogError as exc:
        log_error = str(exc)
    return SessionResult(reason, message, loop.stats, log_error)


def run(args: argparse.Namespace) -> int:
    cfg = _resolve(args)
    budget = check_budget(cfg.loop.rate, cfg.bus.bitrate)  # before any bus I/O; > 100 % is a ConfigError
    if args.no_log and args.candump:
        raise ConfigError("--candump: needs the run log (not with --no-log)")
    log_path = None if args.no_log else _log_path(args)
    truth_path = truth_path_for(log_path) if args.emulate and log_path is not None else None
    if truth_path is not None and truth_path.exists():
        if not args.overwrite:
            raise ConfigError(f"--log: {truth_path} exists (use --overwrite to replace it)")
        truth_path.unlink()
    from observer.design import DesignMethod, design  # cvxpy: seconds to import, only once the input is valid

    try:
        cert = design(cfg.plant, DesignMethod.CERTIFY, epsilon=cfg.observer.epsilon, rate=cfg.loop.rate,
                      gain=cfg.observer.gain)
        cert_meta = {"certified": "true", "margin": repr(cert.certificate.margin)}
    except ObserverDesignError as exc:
        cert_meta = {"certified": "false", "reason": str(exc)}
    lockstep = cfg.emulator.mode is EmulatorMode.LOCKSTEP
    prefer_the_loop_thread()
    helper_cpus = pin_loop(cfg.loop)
    freeze_the_heap()
    metadata = {
        "config": {**config_metadata(cfg), "yaml": Path(args.config).read_text(encoding="utf-8"),
                   "overrides": json.dumps({"rate": args.rate, "duration": args.duration,
                                            "mode": None if args.mode is None else args.mode.name.lower()})},
        "observer": {"gain": ",".join(repr(g) for g in cfg.observer.gain), "run": ",".join(cfg.observer.run),
                     **cert_meta},
        "run": {"emulate": str(bool(args.emulate)), "mode": cfg.emulator.mode.name.lower(),
                "rate_hz": repr(cfg.loop.rate), "bus_load": repr(budget.load),
                "truth_log": truth_path.name if truth_path else ""},
    }
    with SignalGuard() as guard:
        try:
            result = _run_with_emulator(args, cfg, log_path, truth_path, metadata, guard, lockstep, helper_cpus)
        except StopRequested as exc:  # a signal while the emulator was starting: nothing was brought up
            print(f"hil run: {exc} during set-up; nothing was started", file=sys.stderr)
            return EXIT_CODES[_signal_reason(exc.signum) or StopReason.SIGINT]
    reason, message = result.reason, result.message
    if result.log_error:
        if reason is StopReason.COMPLETED:
            reason, message = StopReason.LOG_ERROR, result.log_error
        print(f"hil run: log: {result.log_error}", file=sys.stderr)
    summary = summarise(cfg, result.stats, budget, log_path, truth_path, reason, message)
    print_summary(summary)
    if args.candump is not None and log_path is not None:
        n = export_candump(log_path, args.candump)
        print(f"candump trace: {args.candump} ({n} frames)")
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary, indent=1, default=str), encoding="utf-8")
    if reason is not StopReason.COMPLETED:
        print(f"hil run: safe stop: {reason.name}: {message}", file=sys.stderr)
    return EXIT_CODES[reason]


def _run_with_emulator(args: argparse.Namespace, cfg: Config, log_path: Path | None, truth_path: Path | None,
                       metadata: Mapping[str, Mapping[str, str]], guard: SignalGuard, lockstep: bool,
                       helper_cpus: frozenset[int] | None) -> SessionResult:
    """Start the emulator (``--emulate``), open the bus, run the session; undo all of it in reverse order."""
    with ExitStack() as stack:
        port = cfg.bus.port
        emulator: EmulatorProcess | None = None
        if args.emulate:
            port = port or free_udp_port()
            emulator = stack.enter_context(EmulatorProcess(args.config, port, cfg.emulator.mode, cfg.loop.rate,
                                                           truth_path, cfg.emulator.faults,
                                                           cancelled=lambda: guard.received, cpus=helper_cpus))
        bus = open_bus(cfg.bus, port if cfg.bus.interface == "udp_multicast" else None, master_can_ids(cfg.drives))
        stack.callback(bus.shutdown)
        # In lockstep the plant waits for each SYNC, so a slow CPU delays frames but never loses them: a long
        # collection window keeps the run deterministic.
        result = run_session(cfg, bus, log_path, metadata, guard, lockstep=lockstep,
                             tpdo_deadline=LOCKSTEP_DEADLINE if lockstep else cfg.loop.tpdo_deadline,
                             overwrite=args.overwrite, peer_exit=None if emulator is None else emulator.exit_code,
                             progress=_progress(cfg.loop.duration), announce=_announce, helper_cpus=helper_cpus)
        sys.stderr.write("\n")
    # Leaving the block closed the bus and then the emulator (its truth log is complete now).
    return result


def _announce(phase: str) -> None:
    sys.stderr.write(f"hil run: {phase}\n")
    sys.stderr.flush()


def _hex(words: tuple[int | None, int | None]) -> str:
    return ", ".join("none" if w is None else f"0x{w:04X}" for w in words)


def _signal_reason(signum: int | None) -> StopReason | None:
    import signal

    if signum is None:
        return None
    return StopReason.SIGTERM if signum == signal.SIGTERM else StopReason.SIGINT


def _progress(duration: float):  # type: ignore[no-untyped-def]
    def show(t: float, cycles: int, missed: int) -> None:
        sys.stderr.write(f"\rhil run: {t:6.1f} / {duration:.1f} s  cycles {cycles}  missed {missed}")
        sys.stderr.flush()

    return show


__all__ = ["LOCKSTEP_DEADLINE", "HilError", "SessionResult", "add_parser", "run", "run_session", "truth_path_for"]
