"""Bring-up of the two drives: boot-up, NMT, SDO configuration and the CiA 402 enable sequence.

Sequence (every failure names the node, the state or object, what was expected and what was seen):

1. Wait for a boot-up or heartbeat of each node. A node still silent after ``boot_timeout/2`` is sent one NMT
   *reset communication* (a drive powered before the master started, or one without heartbeat, then announces
   itself with a boot-up); silent after ``boot_timeout`` → :class:`DriveTimeoutError`.
2. NMT *enter pre-operational*; then per drive, by SDO:
   identity (0x1000 must be a CiA 402 drive; 0x1018, 0x1008–0x100A where present);
   the PDOs (:mod:`drivers.pdo`: the CiA 301 procedure, or only a check with ``pdo_setup: verify``);
   0x1006 ← the cycle period [µs] and 0x60C2 ← (value, power of ten) [s], each skipped with a warning if absent;
   0x6060 ← 10 (CST), then 0x6061 polled until it shows 10 (at most ``state_timeout``);
   0x6076 read (absent: the configured rated torque, with a warning);
   0x608F:1/2 read, must equal the configured resolution (absent: the configured one, with a warning);
   0x1017 ← heartbeat [ms]; 0x6072 ← torque limit [‰] (absent: a warning, the master's saturation remains);
   0x6071 ← 0.
3. NMT *start*; CiA 402: a drive in *fault* gets a fault reset (0x0000 then 0x0080, a rising edge of bit 7), one
   in *quick stop active* a disable voltage; then shutdown → switch on → enable operation, both drives step by
   step, each step polled until it shows (bounded by ``state_timeout``: drives take milliseconds). The
   statusword is read by SDO (0x6041): no SYNC is needed, so the drives see no cyclic traffic until the master's
   first transaction.

Warnings and identities are collected in a :class:`BringUpReport` (the run logs them to ``/hil/events`` and its
metadata) and go to the ``logging`` module.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from drivers import pdo
from drivers.codec import (
    Cia402State,
    ControlWord,
    NmtCommand,
    OperationMode,
    decode_statusword,
    make_nmt,
)
from drivers.errors import DriveError, DriveTimeoutError, SdoAbortError
from drivers.identity import DriveIdentity, check_cia402, read_identity
from drivers.monitor import Monitor, Port
from drivers.od import I8, I16, U8, U16, U32, Obj
from drivers.pdo import SdoWrite
from drivers.sdo_client import SdoClient
from drivers.settings import DriveConfig, DrivesConfig
from drivers.units import (
    AxisScale,
    interpolation_period,
    mnm_to_newton_metre,
    seconds_to_ms,
    seconds_to_ns,
    seconds_to_us,
    torque_limit_permille,
)
from observer.errors import ConfigError

POLL_INTERVAL = 1e-3  # s between statusword / mode reads while a change is pending
RESET_AFTER = 0.2  # s of silence at bring-up before an NMT reset communication

log = logging.getLogger(__name__)


@dataclass
class BringUpReport:
    """What bring-up found out, filled as it goes (so a bring-up that fails still tells what it saw)."""

    clock: Callable[[], int]
    identities: dict[int, DriveIdentity] = field(default_factory=dict)
    warnings: list[tuple[int, str]] = field(default_factory=list)  # (clock ns, text)
    pdo_lines: dict[int, list[str]] = field(default_factory=dict)

    def warn(self, text: str) -> None:
        log.warning("%s", text)
        self.warnings.append((self.clock(), text))


def send_nmt(port: Port, command: NmtCommand, nodes: Sequence[int]) -> None:
    for node in nodes:
        f = make_nmt(command, node)
        port.send(f.arbitration_id, f.data)


def wait_for_nodes(port: Port, monitor: Monitor, boot_timeout: float) -> None:
    """Step 1: return when every node has sent a boot-up or a heartbeat."""
    clock = port.clock
    start = clock()
    # A drive that was powered before the master started sends no boot-up (and no heartbeat until 0x1017 is
    # set): after a short silence it gets an NMT reset communication, which makes it announce itself again.
    reset_at = start + seconds_to_ns(min(boot_timeout / 2, RESET_AFTER))
    deadline = start + seconds_to_ns(boot_timeout)
    reset_sent = False
    while True:
        missing = [n for n, w in monitor.watch.items() if not w.heard]
        if not missing:
            return
        now = clock()
        if now >= deadline:
            # what is already queued came in time (this process may have been kept from reading it): one look
            while (got := port.recv(0.0)) is not None:
                monitor.dispatch(*got)
            missing = [n for n, w in monitor.watch.items() if not w.heard]
            if not missing:
                return
            raise DriveTimeoutError(
                f"node {', '.join(map(str, missing))}: no boot-up or heartbeat within {boot_timeout:g} s"
                f"{' (NMT reset communication sent)' if reset_sent else ''}")
        if not reset_sent and now >= reset_at:
            send_nmt(port, NmtCommand.RESET_COMMUNICATION, missing)
            reset_sent = True
        until = reset_at if not reset_sent else deadline
        got = port.recv(max(0.0, (until - now) * 1e-9))
        if got is not None:
            monitor.dispatch(*got)


def cycle_period_writes(rate: float) -> list[SdoWrite]:
    """0x1006 [µs] and 0x60C2 :01 / :02 for a cycle of ``rate`` [Hz]."""
    value, index = interpolation_period(1.0 / rate)
    us = seconds_to_us(1.0 / rate)
    return [SdoWrite(Obj.CYCLE_PERIOD, 0, U32, us, f"communication cycle period {us} us"),
            SdoWrite(Obj.INTERPOLATION_PERIOD, 1, U8, value, f"interpolation period value {value}"),
            SdoWrite(Obj.INTERPOLATION_PERIOD, 2, I8, index, f"interpolation period index {index}")]


def write_cycle_period(sdo: SdoClient, rate: float, report: BringUpReport) -> None:
    """Write 0x1006 and 0x60C2 where the drive has them (some refuse a cyclic mode until 0x1006 is set)."""
    skip: set[int] = set()
    for w in cycle_period_writes(rate):
        if w.index in skip:
            continue
        try:
            sdo.write(w.index, w.subindex, w.dtype, w.value)
        except SdoAbortError as exc:
            if not exc.absent:
                raise
            skip.add(w.index)
            report.warn(f"node {sdo.node}: 0x{w.index:04X}:{w.subindex:02X} absent, {w.step} not written")


def set_mode(sdo: SdoClient, mode: OperationMode, state_timeout: float) -> None:
    """0x6060 ← ``mode``, then poll 0x6061 until it shows it (drives switch modes some ms after the write)."""
    sdo.write(Obj.MODES_OF_OPERATION, 0, I8, mode)
    deadline = sdo.port.clock() + seconds_to_ns(state_timeout)
    while (shown := sdo.read(Obj.MODES_DISPLAY, 0, I8)) != mode:
        if sdo.port.clock() >= deadline:
            raise DriveTimeoutError(f"node {sdo.node}: modes of operation display 0x6061 is {shown} "
                                    f"{state_timeout:g} s after 0x6060 = {int(mode)} ({mode.name})")
        time.sleep(POLL_INTERVAL)


def configure(sdo: SdoClient, drive: DriveConfig, drives: DrivesConfig, resolution: int, rate: float,
              report: BringUpReport) -> AxisScale:
    """Step 2 for one node (NMT pre-operational already sent). Returns its scale with the rated torque read."""
    n = sdo.node
    identity = report.identities.get(n) or read_identity(sdo)  # prepare() may have read it already
    report.identities[n] = identity
    check_cia402(identity)
    _writes, report.pdo_lines[n] = pdo.configure(sdo, drives.pdo.node_pdos())
    write_cycle_period(sdo, rate, report)
    set_mode(sdo, OperationMode.CYCLIC_SYNC_TORQUE, drives.state_timeout)
    rated = _rated_torque(sdo, drive, report)
    _check_resolution(sdo, resolution, report)
    sdo.write(Obj.HEARTBEAT_TIME, 0, U16, seconds_to_ms(drives.heartbeat))
    try:
        sdo.write(Obj.MAX_TORQUE, 0, U16, torque_limit_permille(drive.torque_limit, rated))
    except SdoAbortError as exc:
        if not exc.absent:
            raise
        report.warn(f"node {n}: max torque 0x6072 absent: the torque limit is the master's saturation only")
    sdo.write(Obj.TARGET_TORQUE, 0, I16, 0)
    return AxisScale.of_drive(resolution, drive, rated_torque=rated)


def _rated_torque(sdo: SdoClient, drive: DriveConfig, report: BringUpReport) -> float:
    """0x6076 [N·m] — the drive's value scales the per mille; absent: the configured one."""
    n = sdo.node
    rated_mnm = sdo.read_optional(Obj.RATED_TORQUE, 0, U32)
    if rated_mnm is None:
        report.warn(f"node {n}: rated torque 0x6076 absent: using the configured {drive.rated_torque:g} N*m "
                    f"(drives.*.rated_torque) for the per-mille torques")
        return drive.rated_torque
    if rated_mnm <= 0:
        raise DriveError(f"node {n}: rated torque 0x6076 is {rated_mnm} mN*m, expected > 0")
    rated = mnm_to_newton_metre(rated_mnm)
    if abs(rated - drive.rated_torque) > 0.5e-3:  # the drive's value is used; the config is only a reminder
        report.warn(f"node {n}: rated torque 0x6076 is {rated:g} N*m, configured {drive.rated_torque:g} N*m; "
                    f"using the drive's")
    if drive.torque_limit > 32.767 * rated:
        raise ConfigError(f"node {n}: torque limit {drive.torque_limit:g} N*m exceeds the i16 per-mille range of "
                          f"the drive's rated torque {rated:g} N*m")
    return rated


def _check_resolution(sdo: SdoClient, resolution: int, report: BringUpReport) -> None:
    n = sdo.node
    increments = sdo.read_optional(Obj.ENCODER_RESOLUTION, 1, U32)
    revolutions = sdo.read_optional(Obj.ENCODER_RESOLUTION, 2, U32) if increments is not None else None
    if increments is None or revolutions is None:
        report.warn(f"node {n}: position encoder resolution 0x608F absent: using the configured "
                    f"{resolution} counts/rev (encoder.resolution)")
        return
    if revolutions <= 0 or increments != resolution * revolutions:
        raise ConfigError(f"node {n}: encoder resolution 0x608F is {increments} increments / {revolutions} rev, "
                          f"configured {resolution} counts/rev")


def read_state(sdo: SdoClient) -> tuple[Cia402State, int]:
    sw = sdo.read(Obj.STATUSWORD, 0, U16)
    return decode_statusword(sw), sw


def transition(sdos: Sequence[SdoClient], monitor: Monitor, controlword: ControlWord, target: Cia402State,
               state_timeout: float) -> None:
    """Write ``controlword`` to every drive, then wait until each reads ``target`` (0x6041 by SDO)."""
    for sdo in sdos:
        sdo.write(Obj.CONTROLWORD, 0, U16, controlword)
    for sdo in sdos:
        wait_state(sdo, monitor, target, state_timeout, f"{controlword.name} (0x{controlword:04X})")


def wait_state(sdo: SdoClient, monitor: Monitor, target: Cia402State, state_timeout: float, after: str) -> None:
    deadline = sdo.port.clock() + seconds_to_ns(state_timeout)
    while True:
        state, sw = read_state(sdo)
        if state is target:
            return
        if sdo.port.clock() >= deadline:
            raise DriveTimeoutError(
                f"node {sdo.node}: after {after} expected CiA 402 {target.name}, statusword 0x{sw:04X} "
                f"({state.name}) after {state_timeout:g} s{monitor.emcy_note(sdo.node)}")
        time.sleep(POLL_INTERVAL)


def enable(sdos: Sequence[SdoClient], monitor: Monitor, state_timeout: float) -> None:
    """Step 3 after NMT start: fault reset where needed, then shutdown → switch on → enable operation."""
    for sdo in sdos:
        state, _ = read_state(sdo)
        if state is Cia402State.FAULT_REACTION_ACTIVE:
            wait_state(sdo, monitor, Cia402State.FAULT, state_timeout, "fault reaction")
            state = Cia402State.FAULT
        if state is Cia402State.FAULT:
            sdo.write(Obj.CONTROLWORD, 0, U16, ControlWord.DISABLE_VOLTAGE)
            sdo.write(Obj.CONTROLWORD, 0, U16, ControlWord.FAULT_RESET)
            wait_state(sdo, monitor, Cia402State.SWITCH_ON_DISABLED, state_timeout, "FAULT_RESET (0x0080)")
        elif state is Cia402State.QUICK_STOP_ACTIVE:
            sdo.write(Obj.CONTROLWORD, 0, U16, ControlWord.DISABLE_VOLTAGE)
            wait_state(sdo, monitor, Cia402State.SWITCH_ON_DISABLED, state_timeout, "DISABLE_VOLTAGE (0x0000)")
        elif state is Cia402State.NOT_READY_TO_SWITCH_ON:
            wait_state(sdo, monitor, Cia402State.SWITCH_ON_DISABLED, state_timeout, "power-up")
    transition(sdos, monitor, ControlWord.SHUTDOWN, Cia402State.READY_TO_SWITCH_ON, state_timeout)
    transition(sdos, monitor, ControlWord.SWITCH_ON, Cia402State.SWITCHED_ON, state_timeout)
    transition(sdos, monitor, ControlWord.ENABLE_OPERATION, Cia402State.OPERATION_ENABLED, state_timeout)
