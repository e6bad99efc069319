"""The CANopen master for the two servo drives (motor and load) over python-can.

The same code drives the real rig (SocketCAN) and the emulator (``virtual`` / ``udp_multicast``); only the bus
differs. Life cycle::

    with Master(bus, cfg.drives, cfg.encoder.resolution, cfg.loop.rate, cfg.loop.tpdo_deadline) as m:
        m.bring_up()                      # drivers.bringup: boot-up, NMT, SDO configuration, CiA 402 enable
        while running:
            s = m.sync_collect()          # drivers.cycle: SYNC, both TPDOs until sync + tpdo_deadline
            m.command(tau_m, tau_l)       # both RPDOs (enable operation + target torque ‰), once per cycle
    # shutdown() on every exit path: zero torque, shutdown, disable voltage (by RPDO + SYNC), NMT stop

The cyclic TPDO and RPDO of each drive are those of ``drives.pdo`` (default TPDO1 / RPDO1, the CST mapping);
bring-up configures them (:mod:`drivers.pdo`). What bring-up found (identities, warnings) is in ``report``.

Torque: ‰ = round(1000·sign·sat(τ)/τ_rated), sat at ±torque_limit, τ_rated read from 0x6076 at bring-up.
Against a lockstep emulator pass ``lockstep=True`` and a long ``tpdo_deadline`` (say 1 s): a healthy transaction
still returns as soon as both TPDO1 are in, and scheduling stalls of a loaded machine cannot drop frames.
The master does not own the bus (the caller opens and closes it, see :func:`drivers.bus.open_bus` and
:func:`master_can_ids`).
"""

from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable
from types import TracebackType

import can

from drivers import bringup
from drivers import sensor as sensor_link
from drivers.codec import ControlWord, FunctionCode, NmtCommand, cob_id, make_sync
from drivers.cycle import AxisSample, CycleCollector, CycleSample
from drivers.errors import DriveError, TxQueueFullError
from drivers.identity import DriveIdentity, emulator_clock, read_identity
from drivers.monitor import FrameRecord, FrameSink, Monitor, Note, NoteLevel, Port
from drivers.od import EmulatorClock
from drivers.pdo import cyclic_layout
from drivers.sdo_client import SdoClient
from drivers.sensor import SensorIdentity, SensorReceiver
from drivers.sensor_codec import AccelerometerConfig
from drivers.settings import DrivesConfig
from drivers.units import AxisScale, seconds_to_ns
from observer.errors import ConfigError, HilError

__all__ = ["AxisSample", "CycleSample", "FrameRecord", "Master", "Phase", "master_can_ids"]

log = logging.getLogger(__name__)

# Shutdown over the cyclic channel (an RPDO1 is applied at the SYNC after it): zero torque, shutdown, disable
# voltage, and one more SYNC to see the final statusword.
_SHUTDOWN_STEPS = (ControlWord.ENABLE_OPERATION, ControlWord.SHUTDOWN, ControlWord.DISABLE_VOLTAGE,
                   ControlWord.DISABLE_VOLTAGE)


_SYNC = make_sync()
SHUTDOWN_TX_PATIENCE_NS = 100_000_000  # a full transmit queue is waited for this long per shutdown frame


class Phase(enum.IntEnum):
    CREATED = 0
    BRINGING_UP = 1
    CYCLIC = 2
    SHUT_DOWN = 3
    PREPARED = 4  # boot-up seen, NMT pre-operational, identities read: nothing moves yet


def master_can_ids(drives: DrivesConfig, sensor: AccelerometerConfig | None = None) -> tuple[int, ...]:
    """COB-IDs the master receives (kernel filters): the cyclic TPDO, EMCY, SDO answer and heartbeat of both
    drives, and TPDO1, EMCY, SDO answer and heartbeat of an accelerometer."""
    drive_ids = tuple(i for d in (drives.motor, drives.load)
                      for i in (cyclic_layout(drives.pdo, d.node_id).tpdo_cob, cob_id(FunctionCode.EMCY, d.node_id),
                                cob_id(FunctionCode.SDO_TX, d.node_id), cob_id(FunctionCode.HEARTBEAT, d.node_id)))
    if sensor is None:
        return drive_ids
    return drive_ids + tuple(cob_id(f, sensor.node_id) for f in (FunctionCode.TPDO1, FunctionCode.EMCY,
                                                                FunctionCode.SDO_TX, FunctionCode.HEARTBEAT))


class Master:
    """Two-drive CANopen master; a context manager whose exit always calls :meth:`shutdown`.

    Parameters
    ----------
    bus : can.BusABC
        An open bus (not closed here).
    drives : DrivesConfig
        Node IDs, limits, directions, offsets and timeouts.
    resolution : int
        Encoder counts per revolution expected from 0x608F.
    rate : float
        Cycle rate [Hz]; bring-up writes its period to 0x1006 / 0x60C2.
    tpdo_deadline : float
        Collection window after SYNC [s]; must lie inside the period 1/rate unless ``lockstep``.
    lockstep : bool
        The peer is a lockstep emulator: the window may be longer than the period (the master then simply waits
        for the emulator; a healthy run returns as soon as both TPDO1 are in, whatever the deadline).
    clock : callable
        Monotonic clock [ns] used for every deadline and timestamp.
    frame_sink : callable, optional
        Receives a :class:`FrameRecord` for every frame sent and received; must be cheap.
    sync_echo : bool
        The bus delivers the master's own SYNC back (:func:`drivers.bus.open_bus` with ``sync_echo``): each
        transaction also waits for it, for the SYNC's wire time (:mod:`drivers.cycle`).
    sensor : AccelerometerConfig, optional
        An accelerometer node on the bus: brought up with the drives (:mod:`drivers.sensor`), its TPDO collected
        in every transaction (``CycleSample.sensor``), its heartbeat consumed like theirs.
    tx_full_cycles : int
        Cycles in a row with a frame the full transmit queue did not take in time (retried within the cycle's
        slack, :class:`drivers.monitor.Port`) before :meth:`command` raises :class:`TxQueueFullError`.

    Notes
    -----
    What the run should log besides its cycles (error frames, retries, statusword bits) collects in
    :attr:`notes`; the loop empties it.
    """

    def __init__(self, bus: can.BusABC, drives: DrivesConfig, resolution: int, rate: float, tpdo_deadline: float,
                 *, clock: Callable[[], int] = time.monotonic_ns, frame_sink: FrameSink | None = None,
                 lockstep: bool = False, sync_echo: bool = False,
                 sensor: AccelerometerConfig | None = None, tx_full_cycles: int = 3) -> None:
        if not rate > 0:
            raise ConfigError(f"master: loop rate must be positive, got {rate!r} Hz")
        if not (tpdo_deadline > 0 and (lockstep or tpdo_deadline < 1.0 / rate)):
            raise ConfigError(f"master: tpdo_deadline {tpdo_deadline * 1e6:.0f} us must lie inside the period "
                              f"{1e6 / rate:.0f} us")
        if drives.motor.node_id == drives.load.node_id:
            raise ConfigError(f"master: motor and load share node ID {drives.motor.node_id}")
        if resolution < 1:
            raise ConfigError(f"master: encoder resolution must be >= 1, got {resolution}")
        if tx_full_cycles < 1:
            raise ConfigError(f"master: tx_full_cycles must be >= 1, got {tx_full_cycles}")
        self.tx_full_cycles = tx_full_cycles
        self._tx_bad = 0  # cycles in a row with a frame not sent
        self.drives = drives
        self.resolution = resolution
        self.period_ns = seconds_to_ns(1.0 / rate)
        self.port = Port(bus, clock, frame_sink)
        nodes = (drives.motor.node_id, drives.load.node_id)
        if sensor is not None and sensor.node_id in nodes:
            raise ConfigError(f"master: the accelerometer's node ID {sensor.node_id} is a drive's")
        self.sensor = sensor
        self.monitor = Monitor(nodes + ((sensor.node_id,) if sensor else ()), seconds_to_ns(drives.heartbeat_timeout))
        self._sdo = tuple(SdoClient(self.port, n, drives.sdo_timeout, self.monitor.dispatch) for n in nodes)
        self._sensor_sdo = (None if sensor is None
                            else SdoClient(self.port, sensor.node_id, drives.sdo_timeout, self.monitor.dispatch))
        self.sensor_identity: SensorIdentity | None = None
        self.collector = CycleCollector(self.port, self.monitor, nodes[0], nodes[1], seconds_to_ns(tpdo_deadline),
                                        drives.pdo, sync_echo,
                                        None if sensor is None else SensorReceiver(sensor.node_id), self.period_ns)
        self._rpdo = tuple((layout.rpdo_cob, layout.pack_rpdo) for layout in (cyclic_layout(drives.pdo, n)
                                                                               for n in nodes))
        self.rate = rate
        self.report = bringup.BringUpReport(self.port.clock)
        self.phase = Phase.CREATED
        self._scales: tuple[AxisScale, AxisScale] | None = None
        self._await_command = False
        self.shutdown_statuswords: tuple[int | None, int | None] = (None, None)

    # ---- life cycle ------------------------------------------------------------------------------------------

    def __enter__(self) -> Master:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.shutdown()

    def prepare(self) -> tuple[DriveIdentity, DriveIdentity]:
        """The first steps of bring-up, which move nothing: boot-up or heartbeat (else NMT reset communication),
        NMT pre-operational, the identities by SDO. Returns them (motor, load), e.g. for a confirmation."""
        if self.phase is not Phase.CREATED:
            raise DriveError(f"master: prepare() in phase {self.phase.name}, expected CREATED")
        self.phase = Phase.BRINGING_UP
        d, port, nodes = self.drives, self.port, tuple(self.monitor.watch)
        bringup.wait_for_nodes(port, self.monitor, d.boot_timeout)
        bringup.send_nmt(port, NmtCommand.ENTER_PRE_OPERATIONAL, nodes)
        for sdo in self._sdo:
            self.report.identities[sdo.node] = read_identity(sdo)
        self.phase = Phase.PREPARED
        return self.report.identities[nodes[0]], self.report.identities[nodes[1]]

    def bring_up(self) -> None:
        """Boot-up, NMT, SDO configuration and CiA 402 enable of both drives (see :mod:`drivers.bringup`)."""
        if self.phase is Phase.CREATED:
            self.prepare()
        if self.phase is not Phase.PREPARED:
            raise DriveError(f"master: bring_up() in phase {self.phase.name}, expected CREATED or PREPARED")
        self.phase = Phase.BRINGING_UP
        d, port, nodes = self.drives, self.port, tuple(self.monitor.watch)
        self._scales = (bringup.configure(self._sdo[0], d.motor, d, self.resolution, self.rate, self.report),
                        bringup.configure(self._sdo[1], d.load, d, self.resolution, self.rate, self.report))
        if self.sensor is not None and self._sensor_sdo is not None:
            self.sensor_identity, self.report.pdo_lines[self.sensor.node_id] = sensor_link.configure(
                self._sensor_sdo, self.sensor, d.heartbeat)
        bringup.send_nmt(port, NmtCommand.START, nodes)
        bringup.enable(self._sdo, self.monitor, d.state_timeout)  # the drives; a sensor has no CiA 402 states
        self.monitor.start_consuming(port.clock())
        self.phase = Phase.CYCLIC

    def far_end_clocks(self) -> dict[int, EmulatorClock]:
        """After :meth:`prepare`: per drive, how the far end keeps time — the emulator's 0x2F00, asked of a node
        whose identity is the emulator's only; ``UNKNOWN`` for any other drive (no SDO is sent to it). Only when
        both say ``LOCKSTEP`` may a master run in lockstep without ``--emulate``."""
        if self.phase is not Phase.PREPARED:
            raise DriveError(f"master: far_end_clocks() in phase {self.phase.name}, expected PREPARED")
        return {sdo.node: emulator_clock(sdo, self.report.identities[sdo.node]) for sdo in self._sdo}

    @property
    def tx_full_streak(self) -> int:
        """Cycles in a row whose SYNC or RPDOs the transmit queue refused, the current one included once its SYNC
        was refused (a cycle without a sample: its TPDOs cannot come)."""
        return self._tx_bad + int(self._await_command and self.collector.tx_failed)

    @property
    def notes(self) -> list[Note]:
        """Error frames, transmit retries and statusword bits noted since the caller last emptied this list."""
        return self.port.health.notes

    @property
    def scale_motor(self) -> AxisScale:
        return self._scale(0)

    @property
    def scale_load(self) -> AxisScale:
        return self._scale(1)

    def _scale(self, i: int) -> AxisScale:
        if self._scales is None:
            raise DriveError("master: axis scales are known only after bring_up() read 0x6076")
        return self._scales[i]

    # ---- cyclic phase ----------------------------------------------------------------------------------------

    def sync_collect(self) -> CycleSample:
        """Send SYNC and collect both TPDO1 until ``sync + tpdo_deadline``, never later."""
        if self.phase is not Phase.CYCLIC:
            raise DriveError(f"master: sync_collect() in phase {self.phase.name}, expected CYCLIC")
        if self._await_command:
            raise DriveError(f"master: cycle {self.collector.cycle} got no command() before the next sync_collect()")
        sample = self.collector.transaction()
        self._await_command = True
        return sample

    def command(self, tau_motor: float, tau_load: float) -> tuple[int, int]:
        """Send both RPDO1 (enable operation, target torque ‰); return the ‰ actually sent (saturated)."""
        if not self._await_command:
            raise DriveError("master: command() must follow sync_collect(), exactly once per cycle")
        assert self._scales is not None
        pm = self._scales[0].torque_to_permille(tau_motor)
        pl = self._scales[1].torque_to_permille(tau_load)
        self._await_command = False
        col = self.collector
        try:
            self._send_rpdos(ControlWord.ENABLE_OPERATION, pm, pl)
        except TxQueueFullError as exc:
            col.tx_failed = True
            self.notes.append((self.port.clock(), NoteLevel.WARNING, f"cycle {col.cycle}: RPDO missed: {exc}"))
        if col.tx_failed:
            self._tx_bad += 1
            if self._tx_bad >= self.tx_full_cycles:
                raise TxQueueFullError(f"the CAN transmit queue stayed full (ENOBUFS) for {self._tx_bad} cycles in "
                                       f"a row (safety.tx_full_cycles {self.tx_full_cycles}): SYNC or RPDOs not "
                                       f"sent since cycle {col.cycle - self._tx_bad + 1}")
        else:
            self._tx_bad = 0
        return pm, pl

    def _send_rpdos(self, controlword: ControlWord, permille_motor: int, permille_load: int) -> None:
        """Both RPDOs; the second is tried even when the queue refused the first (then the first's error)."""
        (cob_m, pack_m), (cob_l, pack_l) = self._rpdo
        try:
            self.port.send(cob_m, pack_m(controlword, permille_motor))
        except TxQueueFullError:
            self.port.send(cob_l, pack_l(controlword, permille_load))
            raise
        self.port.send(cob_l, pack_l(controlword, permille_load))

    # ---- shutdown --------------------------------------------------------------------------------------------

    def shutdown(self) -> None:
        """Zero torque, controlword shutdown then disable voltage, NMT stop. Idempotent; raises no project error.

        The controlwords go by RPDO1, each followed by a SYNC (a synchronous RPDO is applied at the next SYNC),
        paced at the loop period; no SDO, so a dead drive cannot stall it. Errors are logged, not raised, so
        that they cannot mask the exception that led here.
        """
        if self.phase in (Phase.CREATED, Phase.PREPARED, Phase.SHUT_DOWN):  # nothing enabled: nothing to undo
            self.phase = Phase.SHUT_DOWN
            return
        self.phase = Phase.SHUT_DOWN
        self.monitor.strict = False
        self._await_command = False
        clock = self.port.clock
        sample: CycleSample | None = None
        silent = False
        try:
            for cw in _SHUTDOWN_STEPS:
                self.port.tx_until_ns = clock() + SHUTDOWN_TX_PATIENCE_NS  # a full queue: zero torque still first
                self._send_rpdos(cw, 0, 0)
                if silent:  # nobody answered the last SYNC: do not wait a whole window per step for a dead peer
                    t_sync = self.port.send(_SYNC.arbitration_id, _SYNC.data)
                    self._sleep_until(t_sync + self.period_ns, clock)
                    continue
                sample = self.collector.transaction(supervise=False, tx_patience_ns=SHUTDOWN_TX_PATIENCE_NS)
                silent = sample.motor.missing and sample.load.missing
                self._sleep_until(sample.sync_time_ns + self.period_ns, clock)
        except HilError as exc:
            log.warning("master shutdown: %s", exc)
        finally:
            try:
                bringup.send_nmt(self.port, NmtCommand.STOP, tuple(self.monitor.watch))
            except HilError as exc:
                log.warning("master shutdown: NMT stop: %s", exc)
        if sample is not None:
            self.shutdown_statuswords = (None if sample.motor.missing else sample.motor.statusword,
                                         None if sample.load.missing else sample.load.statusword)

    @staticmethod
    def _sleep_until(t_ns: int, clock: Callable[[], int]) -> None:
        dt = t_ns - clock()
        if dt > 0:
            time.sleep(dt * 1e-9)
