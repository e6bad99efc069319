"""The emulated accelerometer on the bus: a CiA 301 device (NMT slave, heartbeat, SDO server, TPDO1 on SYNC).

Pure logic like :class:`sim_plant.drive.DriveNode`: frames and SYNC events in, frames out; the emulator owns the bus
and the plant, and hands every SYNC the plant's low-passed link acceleration (:mod:`sim_plant.accel_model`). Its
object dictionary is :func:`drivers.sensor_codec.build_sensor_dictionary`.

Behaviour chosen where CiA 301 leaves options (tested in ``tests/test_accel_sensor.py``):

- the sensor samples at every SYNC in every NMT state (the noise process runs on); TPDO1 goes out only in
  *operational*, with a valid COB-ID (bit 31 clear) and a synchronous transmission type n ∈ 1..240 (every n-th
  SYNC); 0xFE/0xFF (event-driven) are accepted but never sent here;
- PDO objects change only outside *operational*; the mapping only while the PDO is invalid, its entries only while
  0x1A00:00 = 0 (else abort 0x06040043), each entry an existing mappable object (else 0x06040041), the count only
  if the entries fit 8 bytes (else 0x06040042); the COB-ID only in its valid bit;
- faults from ``emulator.faults`` for its node: ``silent``, ``drop_tpdo``, ``delay_tpdo``, ``wrong_dlc``,
  ``duplicate_tpdo`` as for a drive; ``emcy`` sends the EMCY and marks the samples not valid from then on.
"""

from __future__ import annotations

from drivers import codec
from drivers.codec import EmcyCode, ErrorRegister, Frame, FunctionCode, NmtCommand, NmtState, SdoAbort
from drivers.od import PDO_INVALID, Obj, ObjectEntry
from drivers.sensor_codec import AiStatus, SensorObj, build_sensor_dictionary
from drivers.units import ms_to_ns
from hil.config.faults import FaultKind
from sim_plant.accel_model import AccelerometerModel
from sim_plant.drive import Outgoing
from sim_plant.faults import NodeFaults, TpdoAction
from sim_plant.sdo import SdoServer

K_PV = (SensorObj.AI_PROCESS_VALUE, 1)
K_STATUS = (SensorObj.AI_STATUS, 1)
K_TPDO_COB = (Obj.TPDO1_COMM, 1)
K_TPDO_TYPE = (Obj.TPDO1_COMM, 2)
K_MAP_COUNT = (Obj.TPDO1_MAPPING, 0)
_SYNC_TYPES = range(1, 241)


class AccelerometerNode:
    """One emulated accelerometer. Times: ``now_ns`` monotonic ns (heartbeat, delays); ``t`` plant seconds."""

    def __init__(self, node: int, model: AccelerometerModel, faults: NodeFaults) -> None:
        self.node = node
        self.model = model
        self.faults = faults
        self.entries = build_sensor_dictionary()
        self.values: dict[tuple[int, int], int] = {}
        self.sdo = SdoServer(node, self.entries, self.values, self._on_write)
        self.nmt = NmtState.BOOT_UP
        self.torque = 0.0  # a sensor applies none (the emulator asks every node)
        self._syncs = 0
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
            self.values[key] = entry.default + (self.node if key == K_TPDO_COB else 0)
        if self.faults.silent:
            return []
        self.nmt = NmtState.PRE_OPERATIONAL
        self._syncs = 0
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

    # ---- SDO: the PDO rules of CiA 301 ---------------------------------------------------------------------

    def _on_write(self, entry: ObjectEntry, value: int) -> SdoAbort | None:
        key = (entry.index, entry.subindex)
        if entry.index == Obj.HEARTBEAT_TIME:
            period = ms_to_ns(value)
            self._next_heartbeat = self._now_ns + period if period > 0 else None
            return None
        if entry.index not in (Obj.TPDO1_COMM, Obj.TPDO1_MAPPING):
            return None
        if self.nmt is NmtState.OPERATIONAL:
            return SdoAbort.DEVICE_STATE
        if key == K_TPDO_COB:  # only the valid bit may change
            return None if value & ~PDO_INVALID == self.values[key] & ~PDO_INVALID else SdoAbort.OUT_OF_RANGE
        if key == K_TPDO_TYPE:
            return None if value in _SYNC_TYPES or value in (0xFE, 0xFF) else SdoAbort.OUT_OF_RANGE
        if not self.values[K_TPDO_COB] & PDO_INVALID:
            return SdoAbort.INCOMPATIBLE  # the mapping of a valid PDO
        if entry.subindex == 0:
            if value > 8:
                return SdoAbort.OUT_OF_RANGE
            mapped = [self.values[(Obj.TPDO1_MAPPING, i + 1)] for i in range(value)]
            if any(self._mappable(m) is None for m in mapped):
                return SdoAbort.NOT_MAPPABLE
            return SdoAbort.PDO_TOO_LONG if sum(m & 0xFF for m in mapped) > 64 else None
        if self.values[K_MAP_COUNT] != 0:
            return SdoAbort.INCOMPATIBLE  # disable the mapping (sub 0 = 0) before editing it
        return None if value == 0 or self._mappable(value) is not None else SdoAbort.NOT_MAPPABLE

    def _mappable(self, mapping: int) -> ObjectEntry | None:
        e = self.entries.get((mapping >> 16, (mapping >> 8) & 0xFF))
        if e is None or not e.pdo_mappable or 8 * e.dtype.size != mapping & 0xFF:
            return None
        return e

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
        kind = self.values[K_TPDO_TYPE]
        if self.nmt is not NmtState.OPERATIONAL or self.values[K_TPDO_COB] & PDO_INVALID or kind not in _SYNC_TYPES:
            return out
        self._syncs += 1
        if self._syncs % kind:
            return out
        return out + self._tpdo(t)

    def _tpdo(self, t: float) -> list[Outgoing]:
        data = b"".join(self.entries[(m >> 16, (m >> 8) & 0xFF)].dtype.encode(self.values[(m >> 16, (m >> 8) & 0xFF)])
                        for m in (self.values[(Obj.TPDO1_MAPPING, i + 1)] for i in range(self.values[K_MAP_COUNT])))
        frame = Frame(self.values[K_TPDO_COB] & 0x7FF, data)
        action = self.faults.tpdo_action(t)
        if not action:
            return [Outgoing(frame)]
        if action & TpdoAction.DROP:
            return []
        if action & TpdoAction.WRONG_DLC:
            frame = Frame(frame.arbitration_id, frame.data[:-1])
        delay = round(self.faults.delay * 1e9) if action & TpdoAction.DELAY else 0
        return [Outgoing(frame, delay)] * (2 if action & TpdoAction.DUPLICATE else 1)
