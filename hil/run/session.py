"""One run on an open bus: the run log, bring-up, the loop, the safe shutdown — the body of ``hil run``.

Order matters: on any fault the drives are brought to zero torque and disabled before anything else happens
(logging the reason comes after). Tests run it in process against an emulator on a ``virtual`` bus.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import can

from drivers.bringup import BringUpReport
from drivers.bus import SYNC_ID
from drivers.dbc import config_frames
from drivers.errors import BusOffError, DriveError, DriveFault, DriveResetError, DriveTimeoutError, TxQueueFullError
from drivers.identity import DriveIdentity
from drivers.master import Master
from hil.config import Config
from hil.log.candump import channel_name
from hil.log.errors import LogError
from hil.log.live import LiveOptions
from hil.log.runlog import EventKind, NullLog, RunLog
from hil.log.space import split_cycles
from hil.run.accelerometer import SENSOR_FIELDS, make_sensor_input
from hil.run.controller import Experiment, Pid, make_load_torque
from hil.run.loop import TIMING_FIELDS, HilLoop, LoopStats, SafeStop, StopReason, log_notes
from hil.run.pipeline import build_observers
from hil.run.signals import SignalGuard, StopRequested
from hil.run.trajectory import make_trajectory
from hil.timing import RunClock

LOCKSTEP_DEADLINE = 1.0  # s: TPDO window against a lockstep emulator (it never loses frames, only delays them)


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
    identities: tuple[DriveIdentity, ...] = ()  # as read at bring-up (motor, load; fewer if it failed early)
    warnings: tuple[str, ...] = ()  # bring-up's


def run_session(cfg: Config, bus: can.BusABC, log_path: Path | None, metadata: Mapping[str, Mapping[str, str]],
                guard: SignalGuard, *, lockstep: bool, tpdo_deadline: float, overwrite: bool = False,
                peer_exit: Callable[[], int | None] | None = None,
                progress: Callable[[float, int, int], None] | None = None,
                announce: Callable[[str], None] | None = None,
                helper_cpus: frozenset[int] | None = None, sync_echo: bool = False, clock: RunClock | None = None,
                live: LiveOptions | None = None, log: RunLog | NullLog | None = None, run_id: str = "",
                experiment: Experiment | None = None) -> SessionResult:
    """Log, bring-up, loop, safe shutdown on an open bus — the body of ``hil run``, also run in-process by tests.

    On every exit path the drives get zero torque on the next SYNC, are disabled and NMT-stopped
    (:meth:`Master.shutdown`) before the reason is logged; the log is then closed. Signals are polled through
    ``guard`` (they raise only during bring-up). ``peer_exit`` returns the emulator's exit code once it has died.
    ``sync_echo``: the bus was opened to deliver the master's own SYNC back (:func:`drivers.bus.open_bus`), whose
    timestamp is the SYNC's wire time, the sample instant of the estimation. ``clock`` is the run's (default: started
    now); ``live`` serves the run from the log's writer process.
    ``log`` replaces the run log at ``log_path`` (``hil study`` keeps the cycle records in memory).
    ``experiment`` replaces the configured reference with its own, adds its feed-forward torque and bounds the run
    by its envelope (``hil identify``).
    With ``log.split`` the log writer cuts the run log into parts named after ``log_path``
    (:mod:`hil.log.split`), each carrying ``run_id``.
    """
    dt = 1.0 / cfg.loop.rate
    clock = RunClock.start() if clock is None else clock
    observers = list(zip(cfg.observer.run, build_observers(cfg), strict=True))
    if log is None:
        log = (NullLog() if log_path is None  # LogError at open: nothing left behind
               else RunLog(log_path, cfg.observer.run, metadata, clock=clock,
                           extra_fields=(*TIMING_FIELDS, *(SENSOR_FIELDS if make_sensor_input(cfg) else ())),
                           can_channel=channel_name(cfg.bus.interface, cfg.bus.channel),
                           frames=config_frames(cfg.drives, cfg.encoder.resolution), live=live,
                           overwrite=overwrite, cpus=helper_cpus, split_cycles=split_cycles(cfg), run_id=run_id,
                           min_free=round(cfg.log.min_free), lossless=lockstep))

    # A log that drops the frames (--no-log, a study's case) gets none: a record per frame is ~8 % of a lockstep run.
    # The echo of the master's own SYNC is the same frame on the bus, not another: /can/frames keeps the one sent (a
    # candump trace shows each frame once); its bus timestamp is the cycle's sync_wire.
    master = Master(bus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, tpdo_deadline, clock=clock.monotonic,
                    frame_sink=None if isinstance(log, NullLog) else log.frame_sink(echo_of=SYNC_ID), lockstep=lockstep,
                    sync_echo=sync_echo,
                    sensor=cfg.sensors.accelerometer, tx_full_cycles=cfg.safety.tx_full_cycles)
    if experiment is None:
        pid = Pid.from_config(cfg.controller, dt)
        reference = make_trajectory(cfg.controller.trajectory)
    else:
        pid, reference = experiment.pid, experiment.reference
    loop = HilLoop(cfg, master, observers, pid, reference, make_load_torque(cfg.controller), log,
                   lockstep=lockstep, stop_requested=lambda: signal_reason(guard.received), progress=progress,
                   feedforward=None if experiment is None else experiment.feedforward,
                   envelope=None if experiment is None else experiment.envelope)
    reason, message = StopReason.COMPLETED, ""
    logged = False
    acc = cfg.sensors.accelerometer
    log.event(clock.now(), EventKind.START, f"bring-up of nodes {cfg.drives.motor.node_id}, "
              f"{cfg.drives.load.node_id}{'' if acc is None else f', accelerometer {acc.node_id}'} on "
              f"{cfg.bus.interface} {cfg.bus.channel}")
    try:
        if guard.received is not None:  # a signal during set-up: never start the drives
            raise StopRequested(guard.received)
        guard.raising = True
        if announce is not None:
            announce("bring-up")
        master.bring_up()
        guard.raising = False
        log_bringup(log, master.report, cfg, clock.now())
        logged = True
        if master.sensor_identity is not None:
            log.event(clock.now(), EventKind.INFO, master.sensor_identity.describe())
        log.event(clock.now(), EventKind.STATE, "drives in operation enabled; loop starts")
        reason = loop.run(cfg.loop.duration)
    except StopRequested as exc:
        reason, message = signal_reason(exc.signum) or StopReason.SIGINT, str(exc)
    except SafeStop as exc:
        reason, message = exc.reason, str(exc)
    except DriveTimeoutError as exc:
        reason, message = StopReason.DRIVE_LOST, str(exc)
    except DriveResetError as exc:
        reason, message = StopReason.DRIVE_RESET, str(exc)
    except BusOffError as exc:
        reason, message = StopReason.BUS_OFF, str(exc)
    except TxQueueFullError as exc:
        reason, message = StopReason.TX_QUEUE_FULL, str(exc)
    except DriveFault as exc:
        reason, message = StopReason.DRIVE_FAULT, str(exc)
    except DriveError as exc:  # BusError included: python-can raised
        reason, message = StopReason.BUS_ERROR, str(exc)
    finally:
        guard.raising = False
        master.shutdown()  # zero torque, disable, NMT stop — before logging or anything else
    log_notes(log, master.notes)  # what the last cycle and the shutdown noted (e.g. the bus-off's error frame)
    if not logged:  # bring-up failed or was interrupted: what it found still goes into the log
        log_bringup(log, master.report, cfg, clock.now())
    code = peer_exit() if peer_exit is not None else None
    if code is not None and reason is not StopReason.COMPLETED:
        message += f" (the emulator process exited with code {code})"
    receiver = master.collector.sensor
    if receiver is not None and receiver.overloads:  # its range clipped these: y₂ was wrong there
        log.event(clock.now(), EventKind.FAULT, f"accelerometer: {receiver.overloads} samples clipped at "
                  f"its range of {acc.range if acc else 0:g} (sensors.accelerometer.range)")
    if reason is StopReason.COMPLETED:
        log.event(clock.now(), EventKind.STOP, f"completed {loop.stats.cycles} cycles")
    else:
        message = message or f"stopped by {reason.name}"
        log.event(clock.now(), EventKind.SAFE_STOP,
                  f"{reason.name}: {message}; shutdown statuswords {_hex(master.shutdown_statuswords)}")
    log_error = ""
    try:
        log.close()
    except LogError as exc:
        log_error = str(exc)
    report = master.report
    loop.stats.bus = master.port.health.as_dict()
    return SessionResult(reason, message, loop.stats, log_error, tuple(report.identities.values()),
                         tuple(w for _t, w in report.warnings))


def log_bringup(log: RunLog | NullLog, report: BringUpReport, cfg: Config, now: int) -> None:
    """Identities (events and one metadata record per drive), the PDO plan carried out, and the warnings."""
    roles = {cfg.drives.motor.node_id: "motor", cfg.drives.load.node_id: "load"}
    for node, ident in report.identities.items():
        log.event(now, EventKind.INFO, f"identity {ident.describe()}")
        log.metadata(f"drive_{roles.get(node, node)}", {"role": str(roles.get(node, "")), **ident.as_record()})
    for node, lines in report.pdo_lines.items():
        for line in lines:
            log.event(now, EventKind.INFO, f"node {node} PDO: {line}")
    for t_ns, text in report.warnings:
        log.event(t_ns, EventKind.WARNING, text)


def _hex(words: tuple[int | None, int | None]) -> str:
    return ", ".join("none" if w is None else f"0x{w:04X}" for w in words)


def signal_reason(signum: int | None) -> StopReason | None:
    import signal

    if signum is None:
        return None
    return StopReason.SIGTERM if signum == signal.SIGTERM else StopReason.SIGINT
