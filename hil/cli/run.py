"""``hil run``: the command line of a run — arguments, the emulator, the summary and the exit code.

The session itself (bring-up, loop, safe shutdown) is :func:`hil.run.session.run_session`. Order matters: the
bus budget and the disk space are checked before any bus I/O; the bus is opened before the log file is created
(so a missing interface leaves nothing behind).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import socket
import sys
import uuid
from collections.abc import Mapping
from contextlib import ExitStack
from pathlib import Path

import can

from drivers.budget import check_budget
from drivers.bus import open_bus
from drivers.faultbus import with_full_queue
from drivers.master import Master, master_can_ids
from drivers.od import EmulatorClock
from drivers.sensor_codec import SENSOR_TPDO1_FORMAT
from drivers.settings import BusInterface
from hil.analysis.summary import print_summary, summarise
from hil.cli.busopts import add_bus_options, bus_from_args
from hil.cli.commands import help_of
from hil.cli.confirm import confirm, describe
from hil.cli.exitcodes import EXIT_CODES
from hil.config import (
    Config,
    CpuPin,
    EmulatorMode,
    differing_keys,
    emulated_plant,
    load_config,
    with_overrides,
    with_plant_file,
)
from hil.config.faults import FaultSpec, parse_faults, tx_full_windows
from hil.log import space
from hil.log.candump import export_candump
from hil.log.errors import LogError
from hil.log.live import DEFAULT_PORT, DEFAULT_RATE, LiveOptions
from hil.log.live import HOST as LIVE_HOST
from hil.log.runlog import config_metadata
from hil.log.split import existing_parts, part_path
from hil.log.truthsync import align_truth
from hil.run.emulate import EmulatorProcess, emulator_cpu, free_udp_port
from hil.run.loop import StopReason
from hil.run.pipeline import check_designs
from hil.run.session import LOCKSTEP_DEADLINE, SessionResult, run_session, signal_reason, truth_path_for
from hil.run.signals import SignalGuard, StopRequested
from hil.timing import (
    CpuLatencyRequest,
    RunClock,
    freeze_the_heap,
    pin_loop,
    prefer_the_loop_thread,
    realtime_loop,
)
from observer.errors import ConfigError, ObserverDesignError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help=help_of("run"))
    p.add_argument("--config", required=True, type=Path, help="YAML configuration")
    p.add_argument("--plant", type=Path, metavar="FILE",
                   help="merge FILE's plant: over the configuration's (e.g. hil identify's identified.yaml): the "
                        "model the observers carry; an emulated rig keeps the plant it simulates")
    p.add_argument("--emulate", action="store_true", help="start the emulated rig (sim-plant) on a private bus")
    p.add_argument("--emulator-process", action="store_true",
                   help="with --emulate --lockstep: the emulated rig as a process of its own on udp_multicast, as "
                        "on the clock (default in lockstep: in this process, over an in-process link)")
    p.add_argument("--duration", type=float,
                   help="seconds to run, or inf: until Ctrl-C / SIGTERM (default: loop.duration)")
    p.add_argument("--rate", type=float, help="loop rate in Hz (default: loop.rate)")
    p.add_argument("--log", type=Path, help="MCAP log path (default: runs/<timestamp>.mcap)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing log")
    p.add_argument("--split", metavar="SIZE|TIME",
                   help="write the logs in parts NAME-0001.mcap, … of this time or size, e.g. '10 min', '500 MB', "
                        "none (default: log.split)")
    p.add_argument("--no-log", action="store_true", help="no MCAP log (to measure what logging costs the loop)")
    p.add_argument("--candump", type=Path, metavar="PATH",
                   help="also write the run's frames as a candump log (python-can .log format) after the run")
    p.add_argument("--summary-json", type=Path, metavar="PATH", help="also write the summary as JSON")
    p.add_argument("--live", type=int, nargs="?", const=DEFAULT_PORT, default=None, metavar="PORT",
                   help=f"serve the run to Foxglove over a WebSocket on 127.0.0.1:PORT (default {DEFAULT_PORT}), "
                        "from the log writer process")
    p.add_argument("--live-rate", type=float, default=DEFAULT_RATE, metavar="HZ",
                   help=f"/hil/cycle messages a second sent live (default {DEFAULT_RATE:g}; every cycle: the loop rate)")
    p.add_argument("--fault", action="append", default=None, metavar="SPEC",
                   help="emulator fault to inject (repeatable; with --emulate)")
    add_bus_options(p)
    p.add_argument("-y", "--yes", action="store_true",
                   help="without --emulate: start without asking (the rig's summary is still printed)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_const", const=EmulatorMode.LOCKSTEP, dest="mode",
                      help="emulator advances one period per SYNC; the loop does not wait (deterministic)")
    mode.add_argument("--wall-clock", action="store_const", const=EmulatorMode.WALL_CLOCK, dest="mode",
                      help="real-time loop on absolute deadlines; the emulator follows real time")
    p.set_defaults(func=run)


def _resolve(args: argparse.Namespace) -> tuple[Config, tuple[FaultSpec, ...]]:
    """The configuration with the command line's overrides, and the faults given by ``--fault`` (the emulator child
    reads those of the config file itself)."""
    if args.fault and not args.emulate:
        raise ConfigError("--fault: only with --emulate")
    if args.emulator_process and not args.emulate:
        raise ConfigError("--emulator-process: only with --emulate")
    cfg = bus_from_args(load_config(args.config), args)
    if args.plant is not None:
        cfg = with_plant_file(cfg, args.plant)
    if not args.emulate:
        _check_real_bus(cfg, args)
    elif cfg.bus.interface is not BusInterface.UDP_MULTICAST:
        raise ConfigError(f"--emulate: the emulator runs on udp_multicast, the bus is {cfg.bus.interface} "
                          f"{cfg.bus.channel} (use -i udp_multicast -c 239.x.y.z, or a config like configs/paper.yaml)")
    nodes = (cfg.drives.motor.node_id, cfg.drives.load.node_id)
    extra = parse_faults(tuple(args.fault or ()))  # here, not in the child
    for spec in cfg.emulator.faults + extra:
        if not spec.on_bus and spec.node not in nodes:
            raise ConfigError(f"--fault {spec.text!r}: node {spec.node} is not a drive (nodes {nodes[0]}, {nodes[1]})")
    mode = args.mode
    if not args.emulate:  # emulator.mode is the emulator's: a far end it did not start keeps its own time
        mode = EmulatorMode.WALL_CLOCK if args.mode is None or cfg.bus.interface is BusInterface.SOCKETCAN else mode
    return with_overrides(cfg, rate=args.rate, duration=args.duration, mode=mode, faults=extra,
                          split=args.split), extra


def _check_real_bus(cfg: Config, args: argparse.Namespace) -> None:
    """Without --emulate: a bus only the emulator can be on is a mistake; lockstep needs a lockstep emulator."""
    b = cfg.bus
    if b.interface is BusInterface.VIRTUAL or (b.interface is BusInterface.UDP_MULTICAST and not b.port):
        where = "a virtual bus" if b.interface is BusInterface.VIRTUAL else f"udp_multicast {b.channel} without a port"
        raise ConfigError(f"bus: {where} is the emulator's private bus, and nothing else is on it: "
                          f"did you mean --emulate? (or give --port of a running sim-plant)")
    if b.interface is BusInterface.SOCKETCAN and args.mode is EmulatorMode.LOCKSTEP:
        raise ConfigError("--lockstep: only against the emulator (a real rig runs on absolute deadlines)")
    if not args.yes and not sys.stdin.isatty():
        raise ConfigError("refusing to move a real rig without confirmation: no terminal (give --yes)")


def _log_path(args: argparse.Namespace, split: bool) -> Path:
    if args.log is not None:
        path = Path(args.log)
    else:
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{stamp}.mcap"
        path.parent.mkdir(exist_ok=True)
    for f in _files_of(path, split, args.emulate):
        if f.exists() and not args.overwrite:
            raise ConfigError(f"--log: {f} exists (use --overwrite to replace it)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ConfigError(f"--log: cannot write into {parent}")
    return path


def _files_of(log: Path, split: bool, emulate: bool) -> list[Path]:
    """The files a run named ``log`` writes that may exist already (with a split: every part of an earlier run);
    the truth log's only with the emulator."""
    truth = [truth_path_for(log)] if emulate else []
    if not split:
        return [log, *truth]
    return [*existing_parts(log), *(p for t in truth for p in existing_parts(t))]


def _check_disk(cfg: Config, log_path: Path | None, truth: bool, candump: Path | None) -> None:
    """Refuse a run whose logs cannot fit (ConfigError: one line, both figures); warn when tight; for an unbounded
    run say how long the disk lasts."""
    verdicts = space.check(space.targets(cfg, log_path, truth, candump), cfg.loop.duration, cfg.log.min_free)
    for v in verdicts:
        if not v.fits:
            raise ConfigError(f"disk: {v.line()}")
    for v in verdicts:
        if math.isinf(v.need) or v.tight:
            print(f"hil run: disk{'' if math.isinf(v.need) else ' (tight)'}: {v.line()}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    cfg, extra_faults = _resolve(args)
    sensor_tpdos = (SENSOR_TPDO1_FORMAT.size,) if cfg.sensors.accelerometer is not None else ()
    budget = check_budget(cfg.loop.rate, cfg.bus.bitrate, cfg.drives.pdo, sensor_tpdos)  # before any bus I/O
    if args.no_log and args.candump:
        raise ConfigError("--candump: needs the run log (not with --no-log)")
    live = _live(args, cfg)
    n_split = space.split_cycles(cfg)
    log_path = None if args.no_log else _log_path(args, n_split > 0)
    truth_path = truth_path_for(log_path) if args.emulate and log_path is not None else None
    _check_disk(cfg, log_path, truth_path is not None, args.candump)
    if log_path is not None and math.isinf(cfg.loop.duration) and n_split == 0:
        print("hil run: note: an unbounded run in one file — its writer keeps the file's chunk index in memory "
              "(≈ 140 MB an hour, bench/soak.py); log.split (e.g. --split '10 min') bounds it", file=sys.stderr)
    check_designs(cfg)  # before the emulator starts and any file is written
    if log_path is not None and args.overwrite:  # only once the run is known to fit: a refusal changes nothing
        for f in _files_of(log_path, n_split > 0, args.emulate)[0 if n_split else 1:]:  # (an unsplit log: in place)
            f.unlink(missing_ok=True)
    run_id = uuid.uuid4().hex
    from hil.run.certificates import certify  # only once the input is valid

    try:
        cert = certify(cfg.plant, cfg.observer.gain, cfg.loop.rate)
        cert_meta = {"certified": "true", "margin": repr(cert.certificate.margin)}
    except ObserverDesignError as exc:
        cert_meta = {"certified": "false", "reason": str(exc)}
    lockstep = cfg.emulator.mode is EmulatorMode.LOCKSTEP
    prefer_the_loop_thread()
    # The emulated rig in this process, in lockstep: nothing waits on the clock, so with loop.cpu auto nothing is
    # pinned and the two log writers may run on the loop's CPU whenever it waits for them (confined to the other
    # CPU, they were what a 60 s run waited for). With an emulator process the layout stays the clock's.
    helper_cpus = None if _in_process(args, lockstep) and cfg.loop.pin is CpuPin.AUTO else pin_loop(cfg.loop)
    if not lockstep and (refused := realtime_loop(cfg.loop)):  # in lockstep nothing waits on the clock
        print(f"hil run: {refused}", file=sys.stderr)
    freeze_the_heap()
    metadata = {
        "config": {**config_metadata(cfg), "yaml": Path(args.config).read_text(encoding="utf-8"),
                   "overrides": json.dumps({"rate": args.rate, "duration": args.duration,
                                            "mode": None if args.mode is None else args.mode.name.lower(),
                                            **({"plant": dict(cfg.plant_file.keys), "plant_file": cfg.plant_file.path}
                                               if cfg.plant_file else {})})},
        "observer": {"gain": ",".join(repr(g) for g in cfg.observer.gain), "run": ",".join(cfg.observer.run),
                     **cert_meta},
        "run": {"emulate": str(bool(args.emulate)), "mode": cfg.emulator.mode.name.lower(),
                "emulated_plant_differs": ",".join(differing_keys(cfg.plant, emulated_plant(cfg))) if args.emulate
                else "",
                "emulator": ("" if not args.emulate else "process" if args.emulator_process or not lockstep
                             else "in_process"),
                "rate_hz": repr(cfg.loop.rate), "bus_load": repr(budget.load),
                "truth_log": truth_path.name if truth_path else "", "run_id": run_id, "split_cycles": str(n_split)},
    }
    clock = RunClock.start()  # one clock for the run log, the truth log and the candump export
    with SignalGuard() as guard, CpuLatencyRequest(None if lockstep else cfg.loop.cpu_latency) as qos:
        if qos.refused:
            print(f"hil run: {qos.refused}", file=sys.stderr)
        held = cfg.loop.cpu_latency if qos.held else None
        metadata["run"]["cpu_latency_us"] = "not held" if held is None else repr(round(held * 1e6))
        try:
            result = _run_with_emulator(args, cfg, extra_faults, log_path, truth_path, metadata, guard, lockstep,
                                        helper_cpus, clock, live, run_id)
        except StopRequested as exc:  # a signal while the emulator was starting: nothing was brought up
            print(f"hil run: {exc} during set-up; nothing was started", file=sys.stderr)
            return EXIT_CODES[signal_reason(exc.signum) or StopReason.SIGINT]
    if log_path is not None and truth_path is not None and not result.log_error:
        pairs = (zip(existing_parts(log_path), existing_parts(truth_path), strict=False) if n_split
                 else [(log_path, truth_path)] if truth_path.exists() else [])
        for run_part, truth_part in pairs:  # part by part: the same cycles in both (hil.log.split)
            try:
                align_truth(run_part, truth_part)
            except LogError as exc:  # the emulator's own file stays: on the run's clock, only not moved to the cycles
                print(f"hil run: truth log: {exc}", file=sys.stderr)
    reason, message = result.reason, result.message
    if result.log_error:
        if reason is StopReason.COMPLETED:
            reason, message = StopReason.LOG_ERROR, result.log_error
        print(f"hil run: log: {result.log_error}", file=sys.stderr)
    summary = summarise(cfg, result.stats, budget, log_path, truth_path, reason, message, result.identities,
                        result.warnings, split=n_split > 0,
                        plant_differs=differing_keys(cfg.plant, emulated_plant(cfg)) if args.emulate else ())
    print_summary(summary)
    if args.candump is not None and log_path is not None:
        n = export_candump(log_path if n_split == 0 else part_path(log_path, 1), args.candump)
        print(f"candump trace: {args.candump} ({n} frames)")
    if args.summary_json is not None:
        args.summary_json.write_text(json.dumps(summary.as_json(), indent=1, default=str), encoding="utf-8")
    if reason is not StopReason.COMPLETED:
        print(f"hil run: safe stop: {reason.name}: {message}", file=sys.stderr)
    return EXIT_CODES[reason]


def _live(args: argparse.Namespace, cfg: Config) -> LiveOptions | None:
    if args.live is None:
        return None
    if args.no_log:
        raise ConfigError("--live: served by the run log's writer process (not with --no-log)")
    if not 1 <= args.live <= 65535:
        raise ConfigError(f"--live: port must be in [1, 65535], got {args.live}")
    if not args.live_rate > 0:
        raise ConfigError(f"--live-rate: must be > 0 Hz, got {args.live_rate:g}")
    with socket.socket() as probe:  # before anything starts: a port in use is bad input (the writer checks again)
        try:
            probe.bind((LIVE_HOST, args.live))
        except OSError as exc:
            raise ConfigError(f"--live: cannot serve on {LIVE_HOST}:{args.live}: {exc.strerror or exc}") from None
    return LiveOptions.at_rate(args.live, cfg.loop.rate, args.live_rate)


def _run_with_emulator(args: argparse.Namespace, cfg: Config, extra_faults: tuple[FaultSpec, ...],
                       log_path: Path | None, truth_path: Path | None, metadata: Mapping[str, Mapping[str, str]],
                       guard: SignalGuard, lockstep: bool, helper_cpus: frozenset[int] | None, clock: RunClock,
                       live: LiveOptions | None, run_id: str) -> SessionResult:
    """Start the emulator (``--emulate``), open the bus, run the session; undo all of it in reverse order."""
    if _in_process(args, lockstep):
        return _run_in_process(args, cfg, extra_faults, log_path, truth_path, metadata, guard, helper_cpus, clock,
                               live, run_id)
    with ExitStack() as stack:
        port = cfg.bus.port
        emulator: EmulatorProcess | None = None
        if args.emulate:
            port = port or free_udp_port()
            emulator = stack.enter_context(EmulatorProcess(args.config, port, cfg.emulator.mode, cfg.loop.rate,
                                                           truth_path, extra_faults,
                                                           cancelled=lambda: guard.received, cpus=helper_cpus,
                                                           channel=cfg.bus.channel, clock=clock,
                                                           truth_split=space.split_cycles(cfg), run_id=run_id,
                                                           cpu=emulator_cpu(cfg.emulator.cpu, cfg.emulator.mode,
                                                                            helper_cpus)))
        bus = open_bus(cfg.bus, port if cfg.bus.interface is BusInterface.UDP_MULTICAST else None,
                       master_can_ids(cfg.drives, cfg.sensors.accelerometer), sync_echo=True)
        stack.callback(bus.shutdown)
        if emulator is not None:  # the emulated rig's tx_full: the master's own sends fail (ENOBUFS)
            bus = with_full_queue(bus, tx_full_windows(cfg.emulator.faults), cfg.loop.rate)
        if emulator is None:  # a real rig (or an emulator it did not start): show what will move, ask first
            lockstep = _confirm(args, cfg, bus, guard)
            metadata = {**metadata, "run": {**metadata["run"], "mode": "lockstep" if lockstep else "wall_clock"}}
        # In lockstep the plant waits for each SYNC, so a slow CPU delays frames but never loses them: a long
        # collection window keeps the run deterministic.
        result = run_session(cfg, bus, log_path, metadata, guard, lockstep=lockstep,
                             tpdo_deadline=LOCKSTEP_DEADLINE if lockstep else cfg.loop.tpdo_deadline,
                             overwrite=args.overwrite, peer_exit=None if emulator is None else emulator.exit_code,
                             progress=_progress(cfg.loop.duration), announce=_announce, helper_cpus=helper_cpus,
                             sync_echo=True, clock=clock, live=live, run_id=run_id)
        sys.stderr.write("\n")
    # Leaving the block closed the bus and then the emulator (its truth log is complete now).
    return result


def _in_process(args: argparse.Namespace, lockstep: bool) -> bool:
    """The emulated rig runs in this process: ``--emulate --lockstep`` without ``--emulator-process``."""
    return bool(args.emulate) and lockstep and not args.emulator_process


def _run_in_process(args: argparse.Namespace, cfg: Config, extra_faults: tuple[FaultSpec, ...],
                    log_path: Path | None, truth_path: Path | None, metadata: Mapping[str, Mapping[str, str]],
                    guard: SignalGuard, helper_cpus: frozenset[int] | None, clock: RunClock,
                    live: LiveOptions | None, run_id: str) -> SessionResult:
    """``--emulate --lockstep``: the emulated rig in this process, as a study's case runs it
    (:func:`hil.study.inprocess.emulator_in_process`): the same frames through the same bus seam, without a
    socket, a second process or a context switch per frame. The plant waits for each SYNC, so nothing here runs
    on the clock; the emulator reads the configuration file as ``sim-plant`` would (``--plant`` is the
    observers' model, not the rig's)."""
    from hil.study.inprocess import emulator_in_process  # the one module of hil that imports the emulator

    emulated = load_config(args.config)
    with emulator_in_process(emulated, truth_log=truth_path, faults=extra_faults, rate=cfg.loop.rate, clock=clock,
                             truth_split=space.split_cycles(cfg), run_id=run_id) as link:
        # the emulated rig's tx_full: the master's own sends fail (ENOBUFS)
        bus = with_full_queue(link, tx_full_windows(cfg.emulator.faults), cfg.loop.rate)
        result = run_session(cfg, bus, log_path, metadata, guard, lockstep=True, tpdo_deadline=LOCKSTEP_DEADLINE,
                             overwrite=args.overwrite, progress=_progress(cfg.loop.duration), announce=_announce,
                             helper_cpus=helper_cpus, sync_echo=True, clock=clock, live=live, run_id=run_id)
        sys.stderr.write("\n")
    return result


def _confirm(args: argparse.Namespace, cfg: Config, bus: can.BusABC, guard: SignalGuard) -> bool:
    """Bring-up's first steps (boot-up, NMT pre-operational, identity: nothing moves) by a master of its own, then
    the operator's go-ahead. Ctrl-C at the prompt ends the run here (StopRequested).

    Returns whether the run goes in lockstep: only against a ``sim-plant`` whose drives say (0x2F00, read from the
    emulator's identity only) that they wait for each SYNC, and not with ``--wall-clock``; ``--lockstep`` against
    any other far end is refused (ConfigError, exit 2) before anything moves.
    """
    guard.raising = True
    try:
        master = Master(bus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, cfg.loop.tpdo_deadline)
        identities = master.prepare()
        clocks = master.far_end_clocks()
        peer = all(c is EmulatorClock.LOCKSTEP for c in clocks.values())
        if args.mode is EmulatorMode.LOCKSTEP and not peer:
            seen = ", ".join(f"node {n} {c.name.lower()}" for n, c in clocks.items())
            raise ConfigError(f"--lockstep: the far end is not a lockstep emulator (0x2F00 clock: {seen}); a rig or "
                              f"a wall-clock sim-plant runs on the clock (leave out --lockstep)")
        confirm(describe(cfg, identities), assume_yes=args.yes, interactive=sys.stdin.isatty(),
                show=lambda line: print(line, file=sys.stderr, flush=True), ask=input)
    finally:
        guard.raising = False
    return peer and args.mode is not EmulatorMode.WALL_CLOCK


def _announce(phase: str) -> None:
    sys.stderr.write(f"hil run: {phase}\n")
    sys.stderr.flush()


def _progress(duration: float):  # type: ignore[no-untyped-def]
    total = " s (until Ctrl-C)" if math.isinf(duration) else f" / {duration:.1f} s"

    def show(t: float, cycles: int, missed: int) -> None:
        sys.stderr.write(f"\rhil run: {t:6.1f}{total}  cycles {cycles}  missed {missed}")
        sys.stderr.flush()

    return show


__all__ = ["add_parser", "run"]
