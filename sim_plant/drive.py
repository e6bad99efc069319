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
- only 0x6060 ∈ {0, 10} is accepted; 0x6060, 0x6076 and 0x608F are locked while enabled; torque acts in the mode
  that 0x6061 shows; the PDOs follow CiA 301 (:mod:`sim_plant.pdo`), configurable in pre-operational;
- no EMCY and no SDO in *stopped*; a *silent* drive sends nothing at all and applies no torque;
- injected faults: ``reboot`` is a power-on reset (boot-up message, pre-operational, factory dictionary, torque
  0), ``quick_stop`` enters *quick stop active* from *operation enabled* as the drive's own input would.

The profile ``CIA402_DEFAULT`` (``emulator.drive_profile``) plays an off-the-shelf drive: see :mod:`sim_plant.quirks`.
"""

from __future__ import annotations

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
from drivers.od import DriveProfile, EmulatorClock, Obj, ObjectEntry, build_dictionary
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
from sim_plant import drive_keys as keys
from sim_plant.drive_keys import (
    K_CONTROLWORD,
    K_MAX_TORQUE,
    K_MODE,
    K_MODE_DISPLAY,
    K_POSITION,
    K_TARGET,
    K_TORQUE,
    K_VELOCITY,
)
from sim_plant.encoder import Encoder
from sim_plant.faults import NodeFaults, Outgoing, shape
from sim_plant.pdo import PDO_INDICES, PdoTable, RuntimePdo
from sim_plant.quirks import QUIRKS, Quirks
from sim_plant.sdo import SdoServer

__all__ = ["QUIRKS", "DriveNode", "Outgoing", "Quirks"]

S = Cia402State
CST = OperationMode.CYCLIC_SYNC_TORQUE
_ENABLED, _FAULT_REACTION = S.OPERATION_ENABLED, S.FAULT_REACTION_ACTIVE  # read at every SYNC: module constants
_OPERATIONAL = NmtState.OPERATIONAL
_NOT_PDO = frozenset({int(FunctionCode.NMT)})  # a frame of these IDs is never taken for an RPDO
_NEXT_STATE = cia402.next_state
SUPPORTED_MODES = frozenset({OperationMode.NONE, CST})
_STATE_LOCKED = frozenset({Obj.MODES_OF_OPERATION, Obj.RATED_TORQUE, Obj.ENCODER_RESOLUTION})
# Enabling transitions (2, 3, 3+4, 4, 16): a real drive takes milliseconds for them (power stage, brake).
_ENABLING = frozenset({(S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON), (S.READY_TO_SWITCH_ON, S.SWITCHED_ON),
                       (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED), (S.SWITCHED_ON, S.OPERATION_ENABLED),
                       (S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED)})


class DriveNode:
    """One emulated drive. Times: ``now_ns`` monotonic ns (heartbeat, delays); ``t`` plant seconds (faults)."""

    def __init__(self, cfg: DriveConfig, resolution: int, encoder: Encoder, watchdog_cycles: int,
                 faults: NodeFaults, profile: DriveProfile = DriveProfile.PROJECT,
                 clock: EmulatorClock = EmulatorClock.UNKNOWN) -> None:
        self.node = cfg.node_id
        self._sdo_rx = int(FunctionCode.SDO_RX) + self.node
        self.clock = clock  # 0x2F00: how the emulator keeps time (a master reads it to know it may run lockstep)
        self.cfg = cfg
        self.resolution = resolution
        self.encoder = encoder
        self.watchdog_cycles = watchdog_cycles
        self.faults = faults
        self.profile = profile
        self.quirks = QUIRKS[profile]
        self.entries = build_dictionary(newton_metre_to_mnm(cfg.rated_torque),
                                        torque_limit_permille(cfg.torque_limit, cfg.rated_torque), resolution,
                                        profile)
        self.values: dict[tuple[int, int], int] = {}
        self.sdo = SdoServer(self.node, self.entries, self.values, self._on_write, self.quirks.indicate_size)
        self.pdos = PdoTable(self.entries, self.values)
        self.nmt = NmtState.BOOT_UP
        self.state = S.NOT_READY_TO_SWITCH_ON
        self.torque = 0.0  # N m on the plant, over [k, k+1)
        self._pending: dict[tuple[int, int], int] = {}  # synchronous RPDO data received since the last SYNC
        self._rpdo_seen = False
        self._missed = 0
        self._next_heartbeat: int | None = None
        self._booted_once = False
        self._emit: list[Frame | None] = []  # frames produced while handling the current event
        self._now_ns = 0
        self._scale: AxisScale | None = None
        self._manufacturer = 0  # statusword bits 8, 14, 15 (quirk)
        self._syncs = 0  # SYNCs seen (the quirk's bits 14 and 15 count them)
        self._later: dict[str, tuple[int, int]] = {}  # "state" / "mode" → (value, due ns): delayed effects

    # ---- boot, NMT, heartbeat ------------------------------------------------------------------------------

    def _defaults(self, communication_only: bool) -> None:
        for key, entry in self.entries.items():
            if communication_only and not 0x1000 <= key[0] < 0x2000:
                continue
            value = entry.default
            if key in keys.COB_KEYS:
                value += self.node
            self.values[key] = value
        self.values[(Obj.EMULATOR_CLOCK, 0)] = self.clock
        self.pdos.invalidate()
        self._scale = None

    def power_on(self, now_ns: int) -> list[Frame]:
        """The emulator starts: :meth:`boot`, whose boot-up message a factory-default drive sent long ago."""
        frames = self.boot(now_ns)
        if self.quirks.announce_power_on:
            return frames
        return [f for f in frames if f.arbitration_id != FunctionCode.HEARTBEAT + self.node]

    def boot(self, now_ns: int, communication_only: bool = False) -> list[Frame]:
        """Power-on / reset: defaults, boot-up message, pre-operational (reset node also resets the drive)."""
        self._defaults(communication_only)
        out: list[Frame] = []
        if self.faults.silent:
            return out
        was_enabled = self.nmt is NmtState.OPERATIONAL and self.state is S.OPERATION_ENABLED
        self.nmt = NmtState.PRE_OPERATIONAL
        self._pending = {}
        self._restart_heartbeat(now_ns)
        out.append(codec.make_heartbeat(self.node, NmtState.BOOT_UP))
        if not communication_only:
            self._later.clear()
            self.torque = 0.0
            self.values[(Obj.ERROR_REGISTER, 0)] = 0
            if self.faults.boot_in_fault and not self._booted_once:  # straight into fault, never seen enabled-able
                out += self.fault(EmcyCode.DEVICE_HARDWARE)
                self._set_state(S.FAULT)
            else:
                self._set_state(S.SWITCH_ON_DISABLED)
        elif was_enabled:
            out += self.fault(EmcyCode.COMMUNICATION)
        self._booted_once = True
        return out

    def _restart_heartbeat(self, now_ns: int) -> None:
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat = now_ns + period if period > 0 else None

    def next_deadline_ns(self) -> int | None:
        """When :meth:`poll` next has something to do (heartbeat, a delayed transition), or ``None``."""
        if self.faults.silent:
            return None
        due = [d for _v, d in self._later.values()]
        if self._next_heartbeat is not None:
            due.append(self._next_heartbeat)
        return min(due, default=None)

    def poll(self, now_ns: int) -> list[Frame]:
        """Delayed effects that are due, and the heartbeat if due (every 0x1017 ms, in every NMT state)."""
        if self.faults.silent:
            return []
        out: list[Frame] = []
        if self._later:
            self._emit = []
            self._now_ns = now_ns
            self._apply_due(now_ns)
            out += [f for f in self._emit if f is not None]
        if self._next_heartbeat is None or now_ns < self._next_heartbeat:
            return out
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat += period
        if self._next_heartbeat <= now_ns:  # fell behind (e.g. a stalled process): no burst of heartbeats
            self._next_heartbeat = now_ns + period
        return [*out, codec.make_heartbeat(self.node, self.nmt)]

    def _apply_due(self, now_ns: int) -> None:
        mode = self._later.get("mode")
        if mode is not None and mode[1] <= now_ns:
            del self._later["mode"]
            self.values[keys.K_MODE_DISPLAY] = mode[0]
        state = self._later.get("state")
        if state is not None and state[1] <= now_ns:
            del self._later["state"]
            self._enter(S(state[0]))
        self._async_tpdos()

    def _nmt(self, command: NmtCommand, now_ns: int) -> list[Frame]:
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            return self.boot(now_ns, communication_only=command is NmtCommand.RESET_COMMUNICATION)
        new = {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
               NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[command]
        out: list[Frame] = []
        if self.nmt is NmtState.OPERATIONAL and new is not NmtState.OPERATIONAL:
            self._pending = {}
            self.nmt = new
            if self.state is S.OPERATION_ENABLED:  # abort connection option 1: fault
                out += self.fault(EmcyCode.COMMUNICATION)
        self.nmt = new
        if new is NmtState.OPERATIONAL:
            self.pdos.forget_sent()  # an event-driven TPDO sends its data once on entering operational
            out += self.pdos.event_frames()
        return out

    # ---- CiA 402 -----------------------------------------------------------------------------------------

    def _set_state(self, state: Cia402State) -> None:
        if state is S.OPERATION_ENABLED and self.state is not S.OPERATION_ENABLED:
            self._missed = 0
        self.state = state
        self.values[keys.K_STATUSWORD] = cia402.statusword(state) | self._manufacturer

    def _enter(self, state: Cia402State) -> None:
        """A transition takes effect; a CST enable without a cycle period faults (quirk)."""
        if (state is S.OPERATION_ENABLED and self.quirks.needs_cycle_period and self.values[keys.K_CYCLE_PERIOD] == 0
                and self.values[keys.K_MODE_DISPLAY] == CST):
            self._emit += self.fault(EmcyCode.PARAMETER)
            return
        self._set_state(state)

    def _controlword(self, controlword: int) -> None:
        values = self.values
        previous = values[K_CONTROLWORD]
        values[K_CONTROLWORD] = controlword
        if self._later:
            self._later.pop("state", None)  # a new command replaces one still taking effect
        state = _NEXT_STATE(self.state, controlword, previous)
        if state is self.state:
            return
        if state is S.SWITCH_ON_DISABLED and self.state is S.FAULT:
            self.values[(Obj.ERROR_REGISTER, 0)] = 0
            self._emit.append(self._emcy(EmcyCode.NO_ERROR, 0))  # error reset
        if self.quirks.transition_delay_ns and (self.state, state) in _ENABLING:
            self._later["state"] = (int(state), self._now_ns + self.quirks.transition_delay_ns)
            return
        self._enter(state)

    def _emcy(self, code: int, register: int) -> Frame | None:
        if self.faults.silent or self.nmt not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
            return None  # CiA 301: no EMCY in stopped
        return codec.make_emcy(self.node, code, register)

    def fault(self, code: int) -> list[Frame]:
        """Enter *fault reaction active* (torque 0) and send EMCY ``code``; no-op if already faulted."""
        if self.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return []
        register = keys.error_register_for(code)
        self.values[(Obj.ERROR_REGISTER, 0)] = register
        self._later.pop("state", None)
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
        """Unit conversion of this axis from the current 0x608F (the configured resolution where the drive has
        no 0x608F), 0x6076 and the configured sign and offset."""
        increments = self.values.get((Obj.ENCODER_RESOLUTION, 1), self.resolution)
        resolution = increments // max(1, self.values.get((Obj.ENCODER_RESOLUTION, 2), 1))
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
            self._set_mode(value)
        elif entry.index in PDO_INDICES:
            return self.pdos.write(entry, value, self.nmt is NmtState.OPERATIONAL)
        elif entry.index == Obj.CONTROLWORD:
            self._controlword(value)
        elif entry.index == Obj.HEARTBEAT_TIME:
            self.values[key] = value
            self._restart_heartbeat(self._now_ns)
        elif entry.index in (Obj.RATED_TORQUE, Obj.ENCODER_RESOLUTION):
            self._scale = None  # rebuilt from the committed value at the next SYNC
        return None

    def _set_mode(self, mode: int) -> None:
        if self.quirks.mode_delay_ns:
            self._later["mode"] = (mode, self._now_ns + self.quirks.mode_delay_ns)
        else:
            self.values[keys.K_MODE_DISPLAY] = mode

    # ---- frames ------------------------------------------------------------------------------------------

    def handle(self, arbitration_id: int, data: bytes, now_ns: int) -> list[Frame]:
        """React to one received frame (SYNC is :meth:`sync`, called by the emulator with the plant state)."""
        if self.faults.silent:
            return []
        self._now_ns = now_ns
        if self.nmt is _OPERATIONAL and arbitration_id not in _NOT_PDO and arbitration_id != self._sdo_rx:
            pdo = self.pdos.rpdo(arbitration_id)  # the cyclic case first: one of this drive's RPDOs, or another's
            return [] if pdo is None else self._rpdo(pdo, data)
        if arbitration_id == FunctionCode.NMT:
            try:
                command, node = codec.parse_nmt(data)
            except ValueError:
                return []  # malformed NMT: ignored, as drives do
            self._emit = []
            if node in (0, self.node):
                self._emit += self._nmt(command, now_ns)
        elif arbitration_id == FunctionCode.SDO_RX + self.node:
            if self.nmt not in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
                return []
            self._emit = []  # a write may emit first (an EMCY), then comes the SDO answer
            self._emit.append(self.sdo.handle(data))
            self._async_tpdos()
        elif self.nmt is NmtState.OPERATIONAL and (pdo := self.pdos.rpdo(arbitration_id)) is not None:
            return self._rpdo(pdo, data)
        else:
            return []
        return [f for f in self._emit if f is not None]

    def _rpdo(self, pdo: RuntimePdo, data: bytes) -> list[Frame]:
        """Take an RPDO: a synchronous one waits for the next SYNC (the cyclic case: nothing to send)."""
        if len(data) != pdo.size:
            emcy = self._emcy(EmcyCode.PDO_LENGTH, int(ErrorRegister.GENERIC | ErrorRegister.COMMUNICATION))
            return [] if emcy is None else [emcy]
        self._rpdo_seen = True
        received = zip(pdo.layout.keys, pdo.layout.struct.unpack(data), strict=True)
        if pdo.synchronous:
            self._pending.update(received)
            return []
        self._emit = []
        self._apply(dict(received))
        self._async_tpdos()
        return [f for f in self._emit if f is not None]

    def _apply(self, received: dict[tuple[int, int], int]) -> None:
        """Take the objects of an RPDO: the controlword drives the state machine, the mode its delay."""
        for key, value in received.items():
            if key == K_CONTROLWORD:
                self._controlword(value)
            elif key == K_MODE:
                if value in SUPPORTED_MODES and self.state is not S.OPERATION_ENABLED:
                    self.values[key] = value
                    self._set_mode(value)
            else:
                self.values[key] = value

    def sync(self, theta: float, omega: float, t: float, now_ns: int) -> list[Outgoing]:
        """SYNC at plant time ``t`` with this axis' true angle and speed: :meth:`sample`, then :meth:`activate`."""
        out = self.sample(theta, omega, t, now_ns)
        return out + self.activate()

    def sample(self, theta: float, omega: float, t: float, now_ns: int) -> list[Outgoing]:
        """The first half of a SYNC, what goes on the bus at once: fault events, the encoder, the synchronous TPDOs.

        The emulator sends these frames of both drives before it does anything else (:meth:`activate`, the truth
        log, the next period's integration): the SYNC → TPDO time is the drives' reply time on the real rig.
        """
        faults = self.faults
        if faults.silent:
            return []
        self._now_ns = now_ns
        out: list[Outgoing] = []
        if faults.pending:
            self._emit = []
            for spec in faults.events(t):
                if spec.kind is FaultKind.SILENT:
                    self.torque = 0.0  # a dead drive applies no torque
                    return []
                if spec.kind is FaultKind.EMCY:
                    self._emit += self.fault(spec.code)
                elif spec.kind is FaultKind.ENCODER_GLITCH:
                    self.encoder.glitch(spec.counts)
                elif spec.kind is FaultKind.LEAVE_ENABLED and self.state is S.OPERATION_ENABLED:
                    self._set_state(S.SWITCH_ON_DISABLED)
                elif spec.kind is FaultKind.QUICK_STOP and self.state is S.OPERATION_ENABLED:
                    self._set_state(S.QUICK_STOP_ACTIVE)  # its own limit switch or quick-stop input: torque 0
                elif spec.kind is FaultKind.REBOOT:  # a power dip or the drive's watchdog: it starts from scratch
                    self._emit += self.boot(now_ns)
            out = [Outgoing(f) for f in self._emit if f is not None]
        scale = self._scale
        if scale is None:
            scale = self.scale()
        encoder, values = self.encoder, self.values
        encoder.scale = scale
        values[K_POSITION] = encoder.sample(theta)
        values[K_VELOCITY] = max(INT32_MIN, min(INT32_MAX, scale.speed_to_counts(omega)))
        if self.quirks.manufacturer_bits:
            self._syncs += 1
            self._manufacturer = (0x0100 if values[K_TORQUE] else 0) | ((self._syncs >> 5) & 3) << 14
            values[keys.K_STATUSWORD] = cia402.statusword(self.state) | self._manufacturer
        if self.nmt is _OPERATIONAL and (frames := self.pdos.sync_frames()):
            action = faults.tpdo_action(t) if faults.shapes_tpdos else None
            out += [Outgoing(f) for f in frames] if not action else shape(action, frames, faults.delay)
        return out

    def activate(self) -> list[Outgoing]:
        """The second half of a SYNC: the fault reaction shown → fault, then the RPDO received since the last SYNC,
        the watchdog (the torque for [k, k+1)) and the event-driven TPDOs."""
        if self.faults.silent:
            return []
        if self.state is _FAULT_REACTION:  # the reaction (torque off) has been shown once: done
            self._set_state(S.FAULT)
        self._emit = []
        scale = self._scale
        self._activate(self.scale() if scale is None else scale)
        self._async_tpdos()
        emit = self._emit
        return [Outgoing(f) for f in emit if f is not None] if emit else []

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

    def _async_tpdos(self) -> None:
        """Event-driven TPDOs (0xFE/0xFF) whose data changed go out now (operational only)."""
        if self.nmt is NmtState.OPERATIONAL and self.pdos.runtime().event_tx:
            self._emit += self.pdos.event_frames()

    def _activate(self, scale: AxisScale) -> None:
        """Apply the RPDOs received since the last SYNC, run the watchdog, set the torque for [k, k+1)."""
        if self._pending:
            pending, self._pending = self._pending, {}
            self._apply(pending)
        values = self.values
        enabled = self.state is _ENABLED
        if enabled:
            self._missed = 0 if self._rpdo_seen else self._missed + 1
            if self._missed >= self.watchdog_cycles:
                self._emit += self.fault(EmcyCode.RPDO_TIMEOUT)
                enabled = False  # fault reaction active
        self._rpdo_seen = False
        permille = 0
        if enabled and values[K_MODE_DISPLAY] == CST:
            limit = values[K_MAX_TORQUE]
            permille = max(-limit, min(limit, values[K_TARGET]))
        values[K_TORQUE] = permille
        self.torque = scale.permille_to_torque(permille)
