"""Bring-up of the two drives: boot-up, NMT, SDO configuration and the CiA 402 enable sequence.

Sequence (every failure names the node, the state or object, what was expected and what was seen):

1. Wait for a boot-up or heartbeat of each node. A node still silent after ``boot_timeout/2`` is sent one NMT
   *reset communication* (a running drive then announces itself with a boot-up); silent after ``boot_timeout``
   → :class:`DriveTimeoutError`.
2. NMT *enter pre-operational*; by SDO: 0x6060 ← 10 (CST), read 0x6076 (rated torque), 0x608F:1/2 (encoder
   increments / motor revolutions, must equal the configured resolution), verify 0x1600 and 0x1A00 against
   :data:`drivers.od.RPDO1_MAPPING` / :data:`TPDO1_MAPPING`, 0x1017 ← heartbeat [ms], 0x6072 ← torque limit [‰],
   0x6071 ← 0.
3. NMT *start*; CiA 402: a drive in *fault* gets a fault reset (0x0000 then 0x0080, a rising edge of bit 7), one
   in *quick stop active* a disable voltage; then shutdown → switch on → enable operation, both drives step by
   step, each step bounded by ``state_timeout``. The statusword is read by SDO (0x6041): no SYNC is needed,
   so the drives see no cyclic traffic until the master's first transaction.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence

from drivers.codec import (
    Cia402State,
    ControlWord,
    NmtCommand,
    OperationMode,
    decode_statusword,
    make_nmt,
)
from drivers.errors import DriveError, DriveTimeoutError
from drivers.monitor import Monitor, Port
from drivers.od import I8, I16, RPDO1_MAPPING, TPDO1_MAPPING, U8, U16, U32, Obj
from drivers.sdo_client import SdoClient
from drivers.settings import DriveConfig
from drivers.units import (
    AxisScale,
    mnm_to_newton_metre,
    seconds_to_ms,
    seconds_to_ns,
    torque_limit_permille,
)
from observer.errors import ConfigError

POLL_INTERVAL = 1e-3  # s between statusword reads while a transition is pending
RESET_AFTER = 0.2  # s of silence at bring-up before an NMT reset communication

log = logging.getLogger(__name__)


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


def configure(sdo: SdoClient, drive: DriveConfig, resolution: int, heartbeat: float) -> AxisScale:
    """Step 2 for one node (NMT pre-operational already sent). Returns its scale with the rated torque read."""
    n = sdo.node
    sdo.write(Obj.MODES_OF_OPERATION, 0, I8, OperationMode.CYCLIC_SYNC_TORQUE)
    rated_mnm = sdo.read(Obj.RATED_TORQUE, 0, U32)
    if rated_mnm <= 0:
        raise DriveError(f"node {n}: rated torque 0x6076 is {rated_mnm} mN*m, expected > 0")
    increments = sdo.read(Obj.ENCODER_RESOLUTION, 1, U32)
    revolutions = sdo.read(Obj.ENCODER_RESOLUTION, 2, U32)
    if revolutions <= 0 or increments != resolution * revolutions:
        raise ConfigError(f"node {n}: encoder resolution 0x608F is {increments} increments / {revolutions} rev, "
                          f"configured {resolution} counts/rev")
    verify_mapping(sdo, Obj.RPDO1_MAPPING, RPDO1_MAPPING)
    verify_mapping(sdo, Obj.TPDO1_MAPPING, TPDO1_MAPPING)
    sdo.write(Obj.HEARTBEAT_TIME, 0, U16, seconds_to_ms(heartbeat))
    rated = mnm_to_newton_metre(rated_mnm)
    if abs(rated - drive.rated_torque) > 0.5e-3:  # the drive's value is used; the config is only a reminder
        log.warning("node %d: rated torque 0x6076 is %g N*m, configured %g N*m; using the drive's", n, rated,
                    drive.rated_torque)
    sdo.write(Obj.MAX_TORQUE, 0, U16, torque_limit_permille(drive.torque_limit, rated))
    sdo.write(Obj.TARGET_TORQUE, 0, I16, 0)
    return AxisScale.of_drive(resolution, drive, rated_torque=rated)


def verify_mapping(sdo: SdoClient, index: int, expected: Sequence[int]) -> None:
    """The PDO mapping object ``index`` (count in :00, entries in :01…) must equal ``expected``."""
    count = sdo.read(index, 0, U8)
    seen = tuple(sdo.read(index, i + 1, U32) for i in range(min(count, 8)))
    if seen != tuple(expected):
        raise DriveError(f"node {sdo.node}: PDO mapping 0x{index:04X} is [{_hex(seen)}], "
                         f"expected [{_hex(expected)}]")


def _hex(entries: Sequence[int]) -> str:
    return ", ".join(f"0x{e:08X}" for e in entries)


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
