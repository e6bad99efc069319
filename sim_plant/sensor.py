"""The emulated accelerometer on the bus: a CiA 301 device (NMT slave, heartbeat, SDO server, TPDO1 on SYNC).

Pure logic like :class:`sim_plant.drive.DriveNode`: frames and SYNC events in, frames out; the emulator owns the bus
and the plant, and hands every SYNC the plant's low-passed link acceleration (:mod:`sim_plant.accel_model`). Its
object dictionary is :func:`drivers.sensor_codec.build_sensor_dictionary`.

Behaviour chosen where CiA 301 leaves options (tested in ``tests/test_accel_sensor.py``):

- the sensor samples at every SYNC in every NMT state (the noise process runs on); its TPDOs go out only in
  *operational*, as the drives' do (:class:`sim_plant.pdo.PdoTable`: a synchronous type 0..240 on SYNC; event-driven
  0xFE/0xFF are accepted but never sent here);
- PDO objects change only outside *operational*, under the drives' CiA 301 rules (:mod:`sim_plant.pdo`);
- faults from ``emulator.faults`` for its node: ``silent``, ``drop_tpdo``, ``delay_tpdo``, ``wrong_dlc``,
  ``duplicate_tpdo`` as for a drive (:func:`sim_plant.faults.shape`); ``emcy`` sends the EMCY and marks the samples
  not valid from then on.
"""

from __future__ import annotations

from drivers import codec
from drivers.codec import EmcyCode, ErrorRegister, Frame, FunctionCode, NmtCommand, NmtState, SdoAbort
from drivers.od import Obj, ObjectEntry
from drivers.sensor_codec import AiStatus, build_sensor_dictionary
from drivers.units import ms_to_ns
from hil.config.faults import FaultKind
from sim_plant.accel_model import AccelerometerModel
from sim_plant.drive_keys import COB_KEYS
from sim_plant.faults import NodeFaults, Outgoing, shape
from sim_plant.pdo import PDO_INDICES, PdoTable
from sim_plant.sdo import SdoServer

K_PV = (int(Obj.AI_PROCESS_VALUE), 1)
K_STATUS = (int(Obj.AI_STATUS), 1)


class AccelerometerNode:
    """One emulated accelerometer. Times: ``now_ns`` monotonic ns (heartbeat, delays); ``t`` plant seconds."""

    def __init__(self, node: int, model: AccelerometerModel, faults: NodeFaults) -> None:
        self.node = node
        self.model = model
        self.faults = faults
        self.entries = build_sensor_dictionary()
        self.values: dict[tuple[int, int], int] = {}
        self.sdo = SdoServer(node, self.entries, self.values, self._on_write)
        self.pdos = PdoTable(self.entries, self.values)
        self.nmt = NmtState.BOOT_UP
        self.torque = 0.0  # a sensor applies none (the emulator asks every node)
        self._faulted = False
        self._next_heartbeat: int | None = None
        self._now_ns = 0
        self.samples = 0
        self.last: tuple[int, AiStatus] = (0, AiStatus.NOT_VALID)

    # ---- boot, NMT, heartbeat ------------------------------------------------------------------------------

    def power_on(self, now_ns: int) -> list[Frame]:
        """The emulator starts: :meth:`boot` (the sensor announces itself, as it does after power-on)."""
        return self.boot(now_ns)

    def boot(self, now_ns: int, communication_only: bool = False) -> list[Frame]:
        """Power-on / reset: defaults, boot-up message, pre-operational."""
        for key, entry in self.entries.items():
            if communication_only and not 0x1000 <= key[0] < 0x2000:
                continue
            self.values[key] = entry.default + (self.node if key in COB_KEYS else 0)
        self.pdos.invalidate()
        if self.faults.silent:
            return []
        self.nmt = NmtState.PRE_OPERATIONAL
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat = now_ns + period if period > 0 else None
        return [codec.make_heartbeat(self.node, NmtState.BOOT_UP)]

    def next_deadline_ns(self) -> int | None:
        return None if self.faults.silent else self._next_heartbeat

    def poll(self, now_ns: int) -> list[Frame]:
        """Heartbeat if due (every 0x1017 ms, in every NMT state)."""
        if self.faults.silent or self._next_heartbeat is None or now_ns < self._next_heartbeat:
            return []
        period = ms_to_ns(self.values[(Obj.HEARTBEAT_TIME, 0)])
        self._next_heartbeat += period
        if self._next_heartbeat <= now_ns:
            self._next_heartbeat = now_ns + period
        return [codec.make_heartbeat(self.node, self.nmt)]

    @property
    def applying_torque(self) -> bool:
        return False

    def tick_without_sync(self) -> list[Frame]:
        return []

    # ---- SDO: the PDO rules of CiA 301 (the drives' own) ----------------------------------------------------

    def _on_write(self, entry: ObjectEntry, value: int) -> SdoAbort | None:
        if entry.index == Obj.HEARTBEAT_TIME:
            period = ms_to_ns(value)
            self._next_heartbeat = self._now_ns + period if period > 0 else None
            return None
        if entry.index not in PDO_INDICES:
            return None
        return self.pdos.write(entry, value, self.nmt is NmtState.OPERATIONAL)

    # ---- frames ------------------------------------------------------------------------------------------

    def handle(self, arbitration_id: int, data: bytes, now_ns: int) -> list[Frame]:
        """React to one received frame (SYNC is :meth:`sync`)."""
        if self.faults.silent:
            return []
        self._now_ns = now_ns
        if arbitration_id == FunctionCode.NMT:
            try:
                command, node = codec.parse_nmt(data)
            except ValueError:
                return []
            if node not in (0, self.node):
                return []
            if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
                return self.boot(now_ns, communication_only=command is NmtCommand.RESET_COMMUNICATION)
            self.nmt = {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
                        NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[command]
            if self.nmt is NmtState.OPERATIONAL:
                self.pdos.runtime()  # the PDO view built now, not on the first SYNC's reply path (~20 µs)
            return []
        if arbitration_id == FunctionCode.SDO_RX + self.node and self.nmt in (NmtState.PRE_OPERATIONAL,
                                                                               NmtState.OPERATIONAL):
            answer = self.sdo.handle(data)
            return [] if answer is None else [answer]
        return []

    def sync(self, filtered: float, t: float, dt: float, now_ns: int) -> list[Outgoing]:
        """SYNC at plant time ``t``, ``dt`` [s] after the previous one: sample ``filtered`` (the sensor's low-pass
        of ω̇l [rad/s²]) and send TPDO1 when it is due."""
        if self.faults.silent:
            return []
        self._now_ns = now_ns
        out: list[Outgoing] = []
        for spec in self.faults.events(t):
            if spec.kind is FaultKind.SILENT:
                return []
            if spec.kind is FaultKind.EMCY and self.nmt in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL):
                self._faulted = True
                register = int(ErrorRegister.GENERIC)
                self.values[(Obj.ERROR_REGISTER, 0)] = register
                out.append(Outgoing(codec.make_emcy(self.node, spec.code or EmcyCode.GENERIC, register)))
        counts, status = self.model.sample(filtered, dt)
        if self._faulted:
            status |= AiStatus.NOT_VALID
        self.values[K_PV] = counts
        self.values[K_STATUS] = int(status)
        self.samples += 1
        self.last = (counts, status)
        if self.nmt is not NmtState.OPERATIONAL or not (frames := self.pdos.sync_frames()):
            return out
        return out + shape(self.faults.tpdo_action(t), frames, self.faults.delay)
