"""``hil doctor``'s look at a rig: read-only (SDO uploads, listening), then what bring-up would do and whether it
would succeed — for both drives and, when the configuration has one, the accelerometer (:func:`inspect_sensor`:
its identity as :func:`drivers.sensor.configure` checks it, its TPDO1 planned by the same :func:`drivers.pdo.plan`,
the objects it maps, its heartbeat).

Nothing here sends an NMT command, a SYNC, a PDO or an SDO download: the drives are left exactly as found. The
plan is :func:`drivers.pdo.plan` and :func:`drivers.bringup.cycle_period_writes`, the very functions bring-up
executes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from drivers import pdo
from drivers.bringup import cycle_period_writes
from drivers.codec import Cia402State, FunctionCode, NmtState, decode_statusword, make_sdo_upload_request, parse_sdo
from drivers.errors import DriveError, DriveTimeoutError
from drivers.identity import DriveIdentity, read_identity
from drivers.monitor import Monitor, Port
from drivers.od import I8, U8, U16, U32, Obj
from drivers.pdo import PdoKey, PdoState, SdoWrite
from drivers.sdo_client import SdoClient
from drivers.sensor import SensorIdentity, check_identity
from drivers.sensor_codec import SENSOR_PDOS, SENSOR_TPDO1, AccelerometerConfig, AccelMeasures, AiStatus
from drivers.settings import RPDO_NEEDS, TPDO_NEEDS, DriveConfig, DrivesConfig
from drivers.units import mnm_to_newton_metre, seconds_to_ms, seconds_to_ns, torque_limit_permille

SUPPORTED_MODES = 0x6502  # CiA 402 supported drive modes, u32; bit 9 = cyclic synchronous torque
CST_BIT = 1 << 9
HEARTBEAT_WAIT_MAX = 3.0  # s: the longest doctor listens for a heartbeat it was told to expect
SCAN_TIMEOUT = 0.02  # s per node ID of --scan


@dataclass
class NodeReport:
    """Everything doctor read from one node, the plan for it, and what stands in bring-up's way."""

    node: int
    role: str  # motor, load or accelerometer
    answered: bool = False
    nmt: NmtState | None = None
    identity: DriveIdentity | None = None
    rated_torque: float = 0.0  # N*m bring-up would scale with (the drive's 0x6076, else the configured one)
    heartbeat_ms: int | None = None  # 0x1017 as found
    in_fault: bool = False
    values: dict[str, str] = field(default_factory=dict)  # label → value as printed
    pdos: dict[PdoKey, PdoState | None] = field(default_factory=dict)
    plan: list[str] = field(default_factory=list)
    writes: list[SdoWrite] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def _opt(value: int | None, fmt: Callable[[int], str]) -> str:
    return "absent" if value is None else fmt(value)


def inspect(sdo: SdoClient, monitor: Monitor, drive: DriveConfig, role: str, drives: DrivesConfig,
            resolution: int, rate: float) -> NodeReport:
    """Read one configured node and plan its bring-up; a silent node is one problem, not an exception."""
    r = NodeReport(sdo.node, role)
    if not _identify(sdo, monitor, r):
        return r
    try:
        _read_objects(sdo, r, drive, drives, resolution)
        _plan(sdo, r, drive, drives, rate)
    except DriveError as exc:  # e.g. an object that aborts with something other than "absent"
        r.problems.append(str(exc))
    return r


def _identify(sdo: SdoClient, monitor: Monitor, r: NodeReport) -> bool:
    """Read the identity into ``r``; False (and the problem noted) if the node does not answer."""
    n = sdo.node
    try:
        r.identity = read_identity(sdo)
    except DriveTimeoutError:
        if monitor.watch[n].nmt_state is NmtState.STOPPED:
            r.nmt = NmtState.STOPPED
            r.problems.append(f"node {n} ({r.role}): in NMT stopped (its heartbeat says so), where it answers no SDO: "
                              f"doctor cannot read it without changing its state (bring-up sends NMT "
                              f"pre-operational first; or power-cycle the {'sensor' if r.role == 'accelerometer' else 'drive'})")
        else:
            r.problems.append(f"node {n} ({r.role}): no SDO answer (not on the bus, another node ID or bitrate, or "
                              f"in NMT stopped without heartbeat)")
        return False
    r.answered = True
    return True


def inspect_sensor(sdo: SdoClient, monitor: Monitor, cfg: AccelerometerConfig, drives: DrivesConfig) -> NodeReport:
    """Read the accelerometer and plan its bring-up (:func:`drivers.sensor.configure`), as :func:`inspect` a drive."""
    n = sdo.node
    r = NodeReport(n, "accelerometer")
    if not _identify(sdo, monitor, r):
        return r
    ident = r.identity
    assert ident is not None
    try:
        fields = (ident.device_type, ident.vendor_id, ident.product_code, ident.revision, ident.serial)
        absent = [name for name, v in zip(("0x1000", "0x1018:01", "0x1018:02", "0x1018:03", "0x1018:04"), fields,
                                          strict=True) if v is None]
        if absent:
            r.problems.append(f"node {n}: {', '.join(absent)} absent: bring-up reads the accelerometer's identity")
        elif (problem := check_identity(SensorIdentity(n, *(v or 0 for v in fields)), cfg)) is not None:
            r.problems.append(problem)
        for m in SENSOR_TPDO1.objects:
            value = sdo.read_optional(m.index, m.subindex, m.dtype)
            name = f"AI {'status' if m.index == Obj.AI_STATUS else 'value'} (0x{m.index:04X}:{m.subindex})"
            r.values[name] = "absent" if value is None else _ai_text(m.index, value, cfg)
            if value is None:
                r.problems.append(f"node {n}: {m.name} 0x{m.index:04X}:{m.subindex:02X} absent: its TPDO1 cannot "
                                  f"map it")
        heartbeat = r.heartbeat_ms = sdo.read_optional(Obj.HEARTBEAT_TIME, 0, U16)
        r.values["heartbeat (0x1017)"] = _opt(heartbeat, lambda x: f"{x} ms" if x else "0 (none)")
        if heartbeat is None:
            r.problems.append(f"node {n}: producer heartbeat time 0x1017 absent: the run needs heartbeats")
        r.pdos = pdo.read_pdos(sdo, SENSOR_PDOS, full=True)
        writes, lines, problems = pdo.plan(SENSOR_PDOS, n, r.pdos)
        r.problems += problems
        r.writes = list(writes)
        r.plan += [f"would {line}" if not line.startswith(("TPDO", "RPDO")) else line for line in lines]
        r.plan.append(f"would write 0x1017 = {seconds_to_ms(drives.heartbeat)} ms")
    except DriveError as exc:
        r.problems.append(str(exc))
    return r


def _ai_text(index: int, value: int, cfg: AccelerometerConfig) -> str:
    if index == Obj.AI_STATUS:
        flags = [f.name.lower().replace("_", " ") for f in AiStatus if f and f.name and value & f]
        return f"0x{value:02X} ({', '.join(flags) or 'valid'})"
    unit = "m/s^2" if cfg.measures is AccelMeasures.TANGENTIAL else "rad/s^2"
    return f"{value} counts = {value * cfg.scale:.6g} {unit}"


def _read_objects(sdo: SdoClient, r: NodeReport, drive: DriveConfig, drives: DrivesConfig, resolution: int) -> None:
    n, v = sdo.node, r.values
    ident = r.identity
    assert ident is not None
    if not ident.is_cia402:
        r.problems.append(f"node {n}: device type 0x1000 is {_opt(ident.device_type, lambda x: f'0x{x:08X}')}, "
                          f"not a CiA 402 drive; check drives.{r.role}.node_id")
    sw = sdo.read_optional(Obj.STATUSWORD, 0, U16)
    v["CiA 402 state"] = _opt(sw, lambda x: f"{decode_statusword(x).name} (statusword 0x{x:04X})")
    if sw is None:
        r.problems.append(f"node {n}: statusword 0x6041 absent")
    elif decode_statusword(sw) in (Cia402State.FAULT, Cia402State.FAULT_REACTION_ACTIVE):
        r.in_fault = True
        r.warnings.append(f"node {n}: in FAULT now; bring-up will send a fault reset")
    mode = sdo.read_optional(Obj.MODES_DISPLAY, 0, I8)
    v["mode (0x6061)"] = _opt(mode, str)
    if sdo.read_optional(Obj.MODES_OF_OPERATION, 0, I8) is None or mode is None:
        r.problems.append(f"node {n}: modes of operation 0x6060 / display 0x6061 absent: cannot select CST")
    modes = sdo.read_optional(SUPPORTED_MODES, 0, U32)
    if modes is not None and not modes & CST_BIT:
        r.problems.append(f"node {n}: supported drive modes 0x6502 = 0x{modes:08X}: no cyclic synchronous torque")
    inc = sdo.read_optional(Obj.ENCODER_RESOLUTION, 1, U32)
    rev = sdo.read_optional(Obj.ENCODER_RESOLUTION, 2, U32) if inc is not None else None
    v["encoder (0x608F)"] = "absent" if inc is None or rev is None else f"{inc} increments / {rev} rev"
    if inc is None or rev is None:
        r.warnings.append(f"node {n}: 0x608F absent: bring-up will use encoder.resolution = {resolution} counts/rev")
    elif rev <= 0 or inc != resolution * rev:
        r.problems.append(f"node {n}: encoder resolution 0x608F is {inc} increments / {rev} rev, configured "
                          f"{resolution} counts/rev")
    rated = sdo.read_optional(Obj.RATED_TORQUE, 0, U32)
    v["rated torque (0x6076)"] = _opt(rated, lambda x: f"{mnm_to_newton_metre(x):g} N*m")
    rated_nm = r.rated_torque = drive.rated_torque if rated is None or rated <= 0 else mnm_to_newton_metre(rated)
    if rated is None:
        r.warnings.append(f"node {n}: 0x6076 absent: bring-up will use drives.{r.role}.rated_torque = "
                          f"{drive.rated_torque:g} N*m")
    elif abs(rated_nm - drive.rated_torque) > 0.5e-3:
        r.warnings.append(f"node {n}: rated torque 0x6076 is {rated_nm:g} N*m, configured {drive.rated_torque:g} N*m")
    if drive.torque_limit > 32.767 * rated_nm:
        r.problems.append(f"node {n}: torque limit {drive.torque_limit:g} N*m exceeds the per-mille range of "
                          f"{rated_nm:g} N*m")
    v["max torque (0x6072)"] = _opt(sdo.read_optional(Obj.MAX_TORQUE, 0, U16), lambda x: f"{x} permille")
    heartbeat = r.heartbeat_ms = sdo.read_optional(Obj.HEARTBEAT_TIME, 0, U16)
    v["heartbeat (0x1017)"] = _opt(heartbeat, lambda x: f"{x} ms" if x else "0 (none)")
    if heartbeat is None:
        r.problems.append(f"node {n}: producer heartbeat time 0x1017 absent: the run needs heartbeats")
    v["cycle period (0x1006)"] = _opt(sdo.read_optional(Obj.CYCLE_PERIOD, 0, U32), lambda x: f"{x} us")
    value = sdo.read_optional(Obj.INTERPOLATION_PERIOD, 1, U8)
    index = sdo.read_optional(Obj.INTERPOLATION_PERIOD, 2, I8) if value is not None else None
    v["interpolation (0x60C2)"] = "absent" if value is None or index is None else f"{value} x 10^{index} s"
    for m in (*RPDO_NEEDS, *TPDO_NEEDS):
        if (m.index, m.subindex) != (Obj.STATUSWORD, 0) and sdo.read_optional(m.index, m.subindex, m.dtype) is None:
            r.problems.append(f"node {n}: {m.name} 0x{m.index:04X} absent: the cycle cannot map it")
    r.pdos = pdo.read_pdos(sdo, drives.pdo.node_pdos(), full=True)


def _plan(sdo: SdoClient, r: NodeReport, drive: DriveConfig, drives: DrivesConfig, rate: float) -> None:
    n = sdo.node
    writes, lines, problems = pdo.plan(drives.pdo.node_pdos(), n, r.pdos)
    r.problems += problems
    r.writes = list(writes)
    r.plan += [f"would {line}" if not line.startswith(("TPDO", "RPDO")) else line for line in lines]
    for w in cycle_period_writes(rate):
        if sdo.read_optional(w.index, w.subindex, w.dtype) is None:
            r.plan.append(f"would skip {w.step}: 0x{w.index:04X}:{w.subindex:02X} absent")
        else:
            r.plan.append(f"would write 0x{w.index:04X}:{w.subindex:02X} = {w.value} ({w.step})")
            r.writes.append(w)
    r.plan.append("would write 0x6060 = 10 (cyclic synchronous torque) and wait for 0x6061 to show it")
    ms = seconds_to_ms(drives.heartbeat)
    permille = torque_limit_permille(drive.torque_limit, r.rated_torque)
    r.plan.append(f"would write 0x1017 = {ms} ms, 0x6072 = {permille} permille ({drive.torque_limit:g} N*m), "
                  f"0x6071 = 0")


def listen(port: Port, monitor: Monitor, reports: list[NodeReport]) -> None:
    """Wait (at most 1.5 heartbeat periods, ≤ 3 s) for the heartbeat of every node whose 0x1017 announces one;
    then note each node's NMT state as its last heartbeat gave it."""
    periods = {r.node: r.heartbeat_ms for r in reports if r.heartbeat_ms}
    due = [n for n in periods if not monitor.watch[n].heard]
    if due:
        wait = min(HEARTBEAT_WAIT_MAX, 1.5e-3 * max(periods[n] or 0 for n in due) + 0.05)
        end = port.clock() + seconds_to_ns(wait)
        while any(not monitor.watch[n].heard for n in due) and (left := end - port.clock()) > 0:
            got = port.recv(left * 1e-9)
            if got is not None:
                monitor.dispatch(*got)
        while (got := port.recv(0.0)) is not None:  # queued in time, not read yet: one last look
            monitor.dispatch(*got)
    for r in reports:
        w = monitor.watch[r.node]
        r.nmt = w.nmt_state


def scan(port: Port, dispatch: Callable[..., None], nodes: range = range(1, 128),
         timeout: float = SCAN_TIMEOUT) -> list[int]:
    """Node IDs that answer an SDO upload of 0x1000 (any answer, an abort too), one ID at a time."""
    found = []
    for node in nodes:
        f = make_sdo_upload_request(node, Obj.DEVICE_TYPE, 0)
        deadline = port.send(f.arbitration_id, f.data) + seconds_to_ns(timeout)
        while True:
            # after the deadline, one last look at what is queued (an answer in time that was not read yet)
            left = deadline - port.clock()
            got = port.recv(max(0.0, left * 1e-9))
            if got is None:
                break
            msg, t = got
            if msg.arbitration_id == FunctionCode.SDO_TX + node and len(msg.data) == 8:
                try:
                    ans = parse_sdo(bytes(msg.data), server=False)
                except ValueError:
                    continue
                if ans.index == Obj.DEVICE_TYPE:
                    found.append(node)
                    break
            else:
                dispatch(msg, t)
    return found
