r"""One emulated CiA 402 servo drive on the CAN bus: NMT slave, heartbeat, SDO server, PDOs on SYNC, watchdog.

The node is pure logic: it takes received frames and SYNC events and returns the frames to send; the
emulator owns the bus and the plant. Synchronous semantics (transmission type 1): at SYNC k the drive samples
its encoder and sends TPDO1 (statusword, position actual, torque actual over [k−1, k)), then activates the
RPDO1 received since SYNC k−1, so a command sent after SYNC k acts over [k+1, k+2): one period of delay.
Torque acts only in *operation enabled* with 0x6060 = 10 (CST):

.. math:: \tau = \mathrm{sign}\cdot\mathrm{sat}_{\pm T_{max}}(T_{target})\,\tau_{rated}/1000

Behaviour chosen where CiA 402 leaves options (documented here, tested in ``tests/test_drive_*.py``):

- faults (RPDO watchdog 0x8250, injected EMCY, boot in fault 0x5000, leaving NMT *operational* while enabled
  0x8100 = abort-connection option 1) zero the torque, send EMCY (error register: generic + the class bit of the
  code) and enter *fault reaction active*, which the next TPDO shows once before *fault*; the fault reset
  (rising edge of controlword bit 7) sends the EMCY "error reset" (code 0) and clears 0x1001;
- quick stop behaves as quick-stop option code 6: zero torque, stay in *quick stop active* until *enable
  operation* (16) or *disable voltage* (12); 0x000F in *ready to switch on* does transitions 3 and 4 at once;
- statusword = the reference pattern | bit 4 (voltage enabled, when powered) | bit 9 (remote);
- torque is decided at each SYNC and held over the period (state changes between SYNCs act from the next one);
- only 0x6060 ∈ {0, 10} is accepted; 0x6060, 0x6076 and 0x608F are locked while enabled; the PDO objects may
  change only in pre-operational and only to the fixed CST mapping (or its COB-ID valid bit);
- no EMCY and no SDO in *stopped*; a *silent* drive sends nothing at all and applies no torque.
"""

from __future__ import annotations

from typing import NamedTuple

from drivers import codec
from drivers.codec import (
    Cia402State,
    EmcyCode,
    ErrorRegister,
    Frame,
    FunctionCode,
    NmtCommand,
    NmtState,
    OperationMode,
    SdoAbort,
)
from drivers.od import RPDO1_MAPPING, TPDO1_MAPPING, Obj, ObjectEntry, build_dictionary
from drivers.settings import DriveConfig
from drivers.units import (
    INT32_MAX,
    INT32_MIN,
    PERMILLE_SPAN,
    AxisScale,
    mnm_to_newton_metre,
    ms_to_ns,
    newton_metre_to_mnm,
    torque_limit_permille,
)
from hil.config.faults import FaultKind
from sim_plant import cia402
from sim_plant.encoder import Encoder
from sim_plant.faults import NodeFaults, TpdoAction
from sim_plant.sdo import SdoServer

S = Cia402State
CST = OperationMode.CYCLIC_SYNC_TORQUE
SUPPORTED_MODES = frozenset({OperationMode.NONE, CST})
PDO_INVALID = 0x8000_0000  # COB-ID bit 31: PDO does not exist / is not valid
_STATE_LOCKED = frozenset({Obj.MODES_OF_OPERATION, Obj.RATED_TORQUE, Obj.ENCODER_RESOLUTION})
_PDO_COMM = frozenset({Obj.RPDO1_COMM, Obj.TPDO1_COMM, Obj.RPDO1_MAPPING, Obj.TPDO1_MAPPING})


class Outgoing(NamedTuple):
    """A frame to send, ``delay_ns`` after now (fault injection delays TPDOs). A tuple: built at every SYNC."""

    frame: Frame
    delay_ns: int = 0


# Plain-int dictionary keys of the objects touched at every SYNC (an int hashes faster than an IntEnum member).
K_STATUSWORD = (int(Obj.STATUSWORD), 0)
K_CONTROLWORD = (int(Obj.CONTROLWORD), 0)
K_MODE = (int(Obj.MODES_OF_OPERATION), 0)
K_POSITION = (int(Obj.POSITION_ACTUAL), 0)
K_VELOCITY = (int(Obj.VELOCITY_ACTUAL), 0)
K_TARGET = (int(Obj.TARGET_TORQUE), 0)
K_MAX_TORQUE = (int(Obj.MAX_TORQUE), 0)
K_TORQUE = (int(Obj.TORQUE_ACTUAL), 0)
K_TPDO_COB = (int(Obj.TPDO1_COMM), 1)
K_RPDO_COB = (int(Obj.RPDO1_COMM), 1)


def error_register_for(code: int) -> int:
    """Error register 0x1001 for an EMCY code: generic bit plus the class bit of the code's first digit."""
    classes = {0x2: ErrorRegister.CURRENT, 0x3: ErrorRegister.VOLTAGE, 0x4: ErrorRegister.TEMPERATURE,
               0x8: ErrorRegister.COMMUNICATION}
    return int(ErrorRegister.GENERIC | classes.get(code >> 12, ErrorRegister.GENERIC))


class DriveNode:
    """One emulated drive. Times: ``now_ns`` monotonic ns (heartbeat, delays); ``t`` plant seconds (faults)."""

    def __init__(self, cfg: DriveConfig, resolution: int, encoder: Encoder, watchdog_cycles: int,
                 faults: NodeFaults) -> None:
        self.node = cfg.node_id
        self.cfg = cfg
        self.encoder = encoder
        self.watchdog_cycles = watchdog_cycles
        self.faults = faults
        self.entries = build_dictionary(newton_metre_to_mnm(cfg.rated_torque),
                                        torque_limit_permille(cfg.torque_limit, cfg.rated_torque), resolution)
        self.values: dict[tuple[int, int], int] = {}
        self.sdo = SdoServer(self.node, self.entries, self.values, self._on_write)
        self.nmt = NmtState.BOOT_UP
        self.state = S.NOT_READY_TO_SWITCH_ON
        self.torque = 0.0  # N m on the plant, over [k, k+1)
        self._pending: codec.Rpdo1 | None = None
        self._rpdo_seen = False
        self._missed = 0
        self._next_heartbeat: int | None = None
        self._booted_once = False
        self._emit: list[Frame | None] = []  # frames produced while handling the current event
        self._now_ns = 0
        self._scale: AxisScale | None = None

    # ---- boot, NMT, heartbeat ------------------------------------------------------------------------------

    def _defaults(self, communication_only: bool) -> None:
        for key, entry in self.entries.items():
            if communication_only and not 0x1000 <= key[0] < 0x2000:
                continue
            value = entry.default
            if key in (K_RPDO_COB, K_TPDO_COB):
                value += self.node
            self.values[key] = value
        self._scale = None

    def boot(self, now_ns: int, communication_only: bool = False) -> list[Frame]:
        """Power-on / reset: defaults, boot-up message, pre-operational (reset node also resets the drive)."""
        self._defaults(communication_only)
        out: list[Frame] = []
        if self.faults.silent:
            return out
        was_enabled = self.nmt is NmtState.OPERATIONAL and self.state is S.OPERATION_ENABLED
        self.nmt = NmtState.PRE_OPERATIONAL
        self._pending = None
        self._restart_heartbeat(now_ns)
        out.append(codec.make_heartbeat(self.node, NmtState.BOOT_UP))
        if not communication_only:
            self._set_state(S.SWITCH_ON_DISABLED)
            self.torque = 0.0
            self.values[(Obj.ERROR_REGISTER, 0)] = 0
            if self.faults.boot_in_fault and not self._booted_once:
                out += self.fault(EmcyCode.DEVICE_HARDWARE)
                self._set_state(S.FAULT)
        elif was_enabled:
            out += self.fault(EmcyCode.COMMUNICATION)
        self._booted_once = True
        return out

    def _restart_heartbeat(self, now_ns: int) -> None:
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat = now_ns + period if period > 0 else None

    def next_deadline_ns(self) -> int | None:
        """When :meth:`poll` next has something to send (the heartbeat), or ``None``."""
        return None if self.faults.silent else self._next_heartbeat

    def poll(self, now_ns: int) -> list[Frame]:
        """Heartbeat if due (every 0x1017 ms, in every NMT state)."""
        if self.faults.silent or self._next_heartbeat is None or now_ns < self._next_heartbeat:
            return []
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat += period
        if self._next_heartbeat <= now_ns:  # fell behind (e.g. a stalled process): no burst of heartbeats
            self._next_heartbeat = now_ns + period
        return [codec.make_heartbeat(self.node, self.nmt)]

    def _nmt(self, command: NmtCommand, now_ns: int) -> list[Frame]:
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            return self.boot(now_ns, communication_only=command is NmtCommand.RESET_COMMUNICATION)
        new = {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
               NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[command]
        out: list[Frame] = []
        if self.nmt is NmtState.OPERATIONAL and new is not NmtState.OPERATIONAL:
            self._pending = None
            self.nmt = new
            if self.state is S.OPERATION_ENABLED:  # abort connection option 1: fault
                out += self.fault(EmcyCode.COMMUNICATION)
        self.nmt = new
        return out

    # ---- CiA 402 -----------------------------------------------------------------------------------------

    def _set_state(self, state: Cia402State) -> None:
        if state is S.OPERATION_ENABLED and self.state is not S.OPERATION_ENABLED:
            self._missed = 0
        self.state = state
        self.values[K_STATUSWORD] = cia402.statusword(state)

    def _controlword(self, controlword: int) -> None:
        previous = self.values[K_CONTROLWORD]
        state = cia402.next_state(self.state, controlword, previous)
        if state is S.SWITCH_ON_DISABLED and self.state is S.FAULT:
            self.values[(Obj.ERROR_REGISTER, 0)] = 0
            self._emit.append(self._emcy(EmcyCode.NO_ERROR, 0))  # error reset
        self._set_state(state)
        self.values[K_CONTROLWORD] = controlword

    def _emcy(self, code: int, register: int) -> Frame | None:
        if self.faults.silent or self.nmt not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            return None  # CiA 301: no EMCY in stopped
        return codec.make_emcy(self.node, code, register)

    def fault(self, code: int) -> list[Frame]:
        """Enter *fault reaction active* (torque 0) and send EMCY ``code``; no-op if already faulted."""
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return []
        register = error_register_for(code)
        self.values[(Obj.ERROR_REGISTER, 0)] = register
        self._set_state(S.FAULT_REACTION_ACTIVE)
        self.torque = 0.0
        frame = self._emcy(code, register)
        return [] if frame is None else [frame]

    def scale(self) -> AxisScale:
        """The cached :meth:`make_scale` (rebuilt after writes to 0x6076 / 0x608F and after resets)."""
        if self._scale is None:
            self._scale = self.make_scale()
        return self._scale

    def make_scale(self) -> AxisScale:
        """Unit conversion of this axis from the current 0x608F, 0x6076 and the configured sign and offset."""
        resolution = self.values[(Obj.ENCODER_RESOLUTION, 1)] // max(1, self.values[(Obj.ENCODER_RESOLUTION, 2)])
        rated = mnm_to_newton_metre(self.values[(Obj.RATED_TORQUE, 0)])
        return AxisScale.of_drive(resolution, self.cfg, rated_torque=rated, torque_limit=PERMILLE_SPAN * rated)

    # ---- SDO ---------------------------------------------------------------------------------------------

    def _on_write(self, entry: ObjectEntry, value: int) -> SdoAbort | None:
        key = (entry.index, entry.subindex)
        if entry.index in _STATE_LOCKED and self.state is S.OPERATION_ENABLED:
            return SdoAbort.DEVICE_STATE
        if entry.index == Obj.MODES_OF_OPERATION:
            if value not in SUPPORTED_MODES:
                return SdoAbort.OUT_OF_RANGE
            self.values[(Obj.MODES_DISPLAY, 0)] = value
        elif entry.index in _PDO_COMM:
            if self.nmt is NmtState.OPERATIONAL:
                return SdoAbort.DEVICE_STATE
            return self._check_pdo_comm(entry, key, value)
        elif entry.index == Obj.CONTROLWORD:
            self._controlword(value)
        elif entry.index == Obj.HEARTBEAT_TIME:
            self.values[key] = value
            self._restart_heartbeat(self._now_ns)
        elif entry.index in (Obj.RATED_TORQUE, Obj.ENCODER_RESOLUTION):
            self._scale = None  # rebuilt from the committed value at the next SYNC
        return None

    def _check_pdo_comm(self, entry: ObjectEntry, key: tuple[int, int], value: int) -> SdoAbort | None:
        """Only the fixed CST mapping exists: mapping entries keep their values; sub 0 may be 0 or full."""
        if entry.index in (Obj.RPDO1_MAPPING, Obj.TPDO1_MAPPING):
            fixed = RPDO1_MAPPING if entry.index == Obj.RPDO1_MAPPING else TPDO1_MAPPING
            if entry.subindex == 0:
                return None if value in (0, len(fixed)) else SdoAbort.OUT_OF_RANGE
            if self.values[(entry.index, 0)] != 0:
                return SdoAbort.DEVICE_STATE  # CiA 301: disable the mapping (sub 0 = 0) before editing it
            return None if value == entry.default else SdoAbort.OUT_OF_RANGE
        if entry.subindex == 1:  # COB-ID: only the valid bit may change
            return None if value & ~PDO_INVALID == self.values[key] & ~PDO_INVALID else SdoAbort.OUT_OF_RANGE
        return None if value == 1 else SdoAbort.OUT_OF_RANGE  # transmission type: synchronous, every SYNC

    # ---- frames ------------------------------------------------------------------------------------------

    def handle(self, arbitration_id: int, data: bytes, now_ns: int) -> list[Frame]:
        """React to one received frame (SYNC is :meth:`sync`, called by the emulator with the plant state)."""
        if self.faults.silent:
            return []
        self._emit = []
        self._now_ns = now_ns
        if arbitration_id == FunctionCode.NMT:
            try:
                command, node = codec.parse_nmt(data)
            except ValueError:
                return []  # malformed NMT: ignored, as drives do
            if node in (0, self.node):
                self._emit += self._nmt(command, now_ns)
        elif arbitration_id == FunctionCode.SDO_RX + self.node:
            if self.nmt in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
                self._emit.append(self.sdo.handle(data))
        elif arbitration_id == self.values[K_RPDO_COB] and self.nmt is NmtState.OPERATIONAL:
            try:
                self._pending = codec.parse_rpdo1(data)
                self._rpdo_seen = True
            except ValueError:
                self._emit.append(self._emcy(EmcyCode.PDO_LENGTH, int(ErrorRegister.GENERIC
                                                                     | ErrorRegister.COMMUNICATION)))
        return [f for f in self._emit if f is not None]

    def sync(self, theta: float, omega: float, t: float, now_ns: int) -> list[Outgoing]:
        """SYNC at plant time ``t`` with this axis' true angle and speed: fault events, TPDO1, activation, watchdog."""
        if self.faults.silent:
            return []
        self._emit = []
        self._now_ns = now_ns
        for spec in self.faults.events(t):
            if spec.kind is FaultKind.SILENT:
                self.torque = 0.0  # a dead drive applies no torque
                return []
            if spec.kind is FaultKind.EMCY:
                self._emit += self.fault(spec.code)
            elif spec.kind is FaultKind.ENCODER_GLITCH:
                self.encoder.glitch(spec.counts)
            elif spec.kind is FaultKind.LEAVE_ENABLED and self.state is S.OPERATION_ENABLED:
                self._set_state(S.SWITCH_ON_DISABLED)
        out = [Outgoing(f) for f in self._emit if f is not None]
        scale = self.encoder.scale = self.scale()
        self.values[K_POSITION] = self.encoder.sample(theta)
        self.values[K_VELOCITY] = max(INT32_MIN, min(INT32_MAX, scale.speed_to_counts(omega)))
        if self.nmt is NmtState.OPERATIONAL and not self.values[K_TPDO_COB] & PDO_INVALID:
            out += self._tpdo(t)
        if self.state is S.FAULT_REACTION_ACTIVE:  # the reaction (torque off) has been shown once: done
            self._set_state(S.FAULT)
        self._emit = []
        self._activate(scale)
        out += [Outgoing(f) for f in self._emit if f is not None]
        return out

    def tick_without_sync(self) -> list[Frame]:
        """A period passed without SYNC (the master is gone): the RPDO watchdog counts it; no TPDO is sent.

        After ``watchdog_cycles`` such periods (or SYNCs without RPDO) the drive faults with EMCY 0x8250 and
        the torque is zero from then on.
        """
        if self.faults.silent:
            return []
        self._emit = []
        self._activate(self.scale())
        if self.state is S.FAULT_REACTION_ACTIVE:
            self._set_state(S.FAULT)
        return [f for f in self._emit if f is not None]

    @property
    def applying_torque(self) -> bool:
        """Enabled in CST: the drive would apply a target torque (the watchdog has something to guard)."""
        return self.state is S.OPERATION_ENABLED and self.nmt is NmtState.OPERATIONAL

    def _tpdo(self, t: float) -> list[Outgoing]:
        frame = codec.make_tpdo1(self.node, self.values[K_STATUSWORD], self.values[K_POSITION],
                                 self.values[K_TORQUE])
        action = self.faults.tpdo_action(t)
        if not action:
            return [Outgoing(frame)]
        if action & TpdoAction.DROP:
            return []
        if action & TpdoAction.WRONG_DLC:
            frame = Frame(frame.arbitration_id, frame.data[:-1])
        delay = round(self.faults.delay * 1e9) if action & TpdoAction.DELAY else 0
        return [Outgoing(frame, delay)] * (2 if action & TpdoAction.DUPLICATE else 1)

    def _activate(self, scale: AxisScale) -> None:
        """Apply the RPDO received since the last SYNC, run the watchdog, set the torque for [k, k+1)."""
        if self._pending is not None:
            self._controlword(self._pending.controlword)
            self.values[K_TARGET] = self._pending.target_torque
            self._pending = None
        if self.state is S.OPERATION_ENABLED:
            self._missed = 0 if self._rpdo_seen else self._missed + 1
            if self._missed >= self.watchdog_cycles:
                self._emit += self.fault(EmcyCode.RPDO_TIMEOUT)
        self._rpdo_seen = False
        permille = 0
        if self.state is S.OPERATION_ENABLED and self.values[K_MODE] == CST:
            limit = self.values[K_MAX_TORQUE]
            permille = max(-limit, min(limit, self.values[K_TARGET]))
        self.values[K_TORQUE] = permille
        self.torque = scale.permille_to_torque(permille)
