"""One master transaction per control cycle: SYNC out, both TPDO1 in before a deadline, typed samples out.

Per cycle k (all times on the master's monotonic clock, ns)::

    drain   frames already queued (answers to SYNC k−1 that came after its collection ended)
    t_k     SYNC sent
    collect until both TPDO1 (and, with ``sync_echo``, the echo of the SYNC) are in or t_k + tpdo_deadline,
            whichever is first — never later; with ``sync_echo`` then one look at what is already queued

With ``sync_echo`` the window is judged on the bus's timestamps, not on when this process read a frame: a TPDO1
belongs to SYNC k when it is stamped inside [wire time of SYNC k, + tpdo_deadline]. A master preempted for a
while still takes the answers that were on time; one stamped after the window is late whenever it is read. An
answer read before the echo is judged by its stamp too (``udp_multicast`` may queue the answers ahead of the
looped-back SYNC, which is stamped when it was sent). An echo that never comes is not waited for once both answers
are in, and the answers are judged against the instant the SYNC was handed over.

The SYNC's wire time: the drives sample when the SYNC is on the bus, not when the master handed it to its socket.
The echo of the master's own SYNC carries that instant as its bus timestamp (SocketCAN with own messages received:
the kernel's stamp of the transmitted frame; ``udp_multicast``: the kernel's receive stamp of the looped-back
datagram, the very value every other socket of the group gets; ``virtual`` with own messages: the sender's clock)
— ``CycleSample.sync_wire`` [s, the bus's clock], NaN when no echo came in the window. It also tells a late
answer to SYNC k−1 that arrives in window k from the answer to SYNC k (TPDO1 has no SYNC counter): its bus
timestamp is earlier than the SYNC echo's (or it is received before the echo: the bus delivers the echo once the
SYNC is on the wire, and no drive answers a SYNC before that), and it is counted late, not taken as this cycle's
sample.

Flags of an :class:`AxisSample`: ``missing`` — no valid TPDO1 of this axis in the window (the fields then hold the
last values received); ``duplicate`` — a second TPDO1 of the same axis for one SYNC (the first one is kept);
``late`` — a TPDO1 outside its window (received after it closed, or with ``sync_echo`` stamped outside it;
discarded; found while draining before SYNC k, it is flagged on sample k). Without a SYNC counter and without
the SYNC's echo a frame for SYNC k−1 that arrives inside window k cannot be told from the answer to SYNC k: it is
taken as such, and the real answer then counts as a duplicate. Frames from unknown nodes and TPDOs with a wrong
DLC are counted and ignored. Heartbeat and EMCY go to the :class:`Monitor`
(which raises in the cyclic phase); a statusword other than *operation enabled* raises :class:`DriveFault` naming
the CiA 402 state it shows (*quick stop active*, *fault reaction active*, *fault* …), in the cycle of that TPDO.
The statusword's warning (bit 7) and internal limit active (bit 11) are noted for ``/hil/events`` when they change.

A SYNC that the transmit queue does not take within the cycle's slack (``tx_slack_ns`` from the transaction's
start: :class:`drivers.monitor.Port` retries it) leaves the cycle without a sample (both axes missing) and sets
``tx_failed``, which the master counts (``Master.command``).

"TPDO1" stands for the cyclic TPDO of ``drives.pdo`` (TPDO1 by default); its COB-ID and layout come from
:func:`drivers.pdo.cyclic_layout`.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

from drivers.codec import (
    Cia402State,
    FunctionCode,
    cob_id,
    decode_statusword,
    make_sync,
)
from drivers.errors import DriveFault, TxQueueFullError
from drivers.monitor import Monitor, NoteLevel, Port
from drivers.pdo import CyclicLayout, cyclic_layout
from drivers.sensor import Reception, SensorReceiver, SensorSample
from drivers.settings import PdoConfig
from drivers.units import CountUnwrapper


# The two records of every cycle are named tuples: immutable like a frozen dataclass, but built by tuple's own
# constructor; a frozen dataclass's __init__ (object.__setattr__ per field) took 5 µs of a ~90 µs lockstep cycle.
class AxisSample(NamedTuple):
    """One drive's TPDO of one transaction."""

    counts: int  # raw int32 position actual 0x6064
    position: int  # unwrapped counts (seamless across the int32 wrap)
    statusword: int
    torque_permille: int  # torque actual 0x6077 [‰ of rated]
    rx_time_ns: int  # master clock when the TPDO1 was received
    missing: bool
    late: bool
    duplicate: bool


class CycleSample(NamedTuple):
    """One transaction. The ``*_count`` fields are totals since bring-up (both axes)."""

    cycle: int
    sync_time_ns: int  # master clock just before the SYNC was handed to the bus
    sync_wire: float  # bus timestamp [s] of the SYNC's echo: its instant on the wire; NaN without an echo
    sync_wire_ns: int  # the same instant on the master clock (sync_time_ns without an echo)
    motor: AxisSample
    load: AxisSample
    missing_count: int
    late_count: int
    duplicate_count: int
    unknown_count: int
    wrong_dlc_count: int
    sensor: SensorSample | None = None  # the accelerometer's TPDO, when there is one (drivers.sensor)


class _Axis:
    """Receive state of one axis."""

    __slots__ = ("counts", "data", "duplicate", "flags", "got", "late", "node", "position", "rx_ns", "size", "stamp",
                 "statusword", "torque", "unpack", "unwrap")

    def __init__(self, node: int, layout: CyclicLayout) -> None:
        self.node = node
        self.size = layout.tpdo_size
        self.unpack = layout.unpack
        self.unwrap = CountUnwrapper()
        self.counts = self.position = self.statusword = self.torque = self.rx_ns = 0
        self.flags = 0  # the statusword's warning and internal-limit bits as last seen
        self.got = self.late = self.duplicate = False
        self.data = bytearray()  # this cycle's TPDO, decoded once the window is closed (the unwrapper sees it once)
        self.stamp = 0.0  # its bus timestamp [s]

    def take(self) -> None:
        """Decode the TPDO accepted for this cycle."""
        sw, counts, torque = self.unpack(self.data)
        self.statusword = sw
        self.counts = counts
        self.position = self.unwrap(counts)
        self.torque = torque

    def sample(self) -> AxisSample:
        return AxisSample(self.counts, self.position, self.statusword, self.torque, self.rx_ns,
                          not self.got, self.late, self.duplicate)


_SYNC = make_sync()
_TPDO, _HEARTBEAT, _EMCY, _ECHO, _SENSOR = 1, 2, 3, 4, 5
# s: an echo stamped this much before the master's clock read at its send is not of this SYNC (bus stamps are
# CLOCK_REALTIME like time.time(), rounded to 0.24 µs in python-can's float; the previous SYNC's echo is a period
# older)
ECHO_SLACK = 50e-6
_ENABLED_MASK, _ENABLED_VALUE = 0x6F, 0x27
_WARNING, _INTERNAL_LIMIT = 0x0080, 0x0800
_FLAGS = _WARNING | _INTERNAL_LIMIT
TX_SLACK = 0.9  # of the period from a transaction's start: its frames must be out by then (the next SYNC is due)


class CycleCollector:
    """Runs :meth:`transaction`; holds the unwrappers and the counters."""

    def __init__(self, port: Port, monitor: Monitor, motor_node: int, load_node: int, tpdo_deadline_ns: int,
                 pdo: PdoConfig | None = None, sync_echo: bool = False,
                 sensor: SensorReceiver | None = None, period_ns: int = 1_000_000) -> None:
        self.port = port
        self.tx_slack_ns = round(TX_SLACK * period_ns)
        self.tx_failed = False  # a frame of this cycle did not go out (a full transmit queue)
        self.sync_echo = sync_echo  # wait for the echo of the SYNC too (the bus delivers the master's own frames)
        self._wire = math.nan  # bus timestamp of this cycle's SYNC echo
        self._sent_rt = 0.0  # the bus clock (time.time) just before this cycle's SYNC was handed over
        self.sensor = sensor
        self.monitor = monitor
        self.deadline_ns = tpdo_deadline_ns
        self._deadline_s = tpdo_deadline_ns * 1e-9
        self.echo_lost = 0  # cycles whose SYNC echo did not come (their TPDOs judged against the send instant)
        cfg = PdoConfig() if pdo is None else pdo
        self.motor = _Axis(motor_node, cyclic_layout(cfg, motor_node))
        self.load = _Axis(load_node, cyclic_layout(cfg, load_node))
        self.cycle = 0
        self.missing = self.late = self.duplicate = 0
        self._route: dict[int, tuple[int, _Axis | None, int]] = {FunctionCode.SYNC: (_ECHO, None, 0)}
        for ax in (self.motor, self.load):
            n = ax.node
            self._route[cyclic_layout(cfg, n).tpdo_cob] = (_TPDO, ax, n)
            self._route[cob_id(FunctionCode.HEARTBEAT, n)] = (_HEARTBEAT, None, n)
            self._route[cob_id(FunctionCode.EMCY, n)] = (_EMCY, None, n)
        if sensor is not None:
            n = sensor.node
            self._route[sensor.tpdo_id] = (_SENSOR, None, n)
            self._route[cob_id(FunctionCode.HEARTBEAT, n)] = (_HEARTBEAT, None, n)
            self._route[cob_id(FunctionCode.EMCY, n)] = (_EMCY, None, n)

    def _handle(self, aid: int, data: bytearray, t: int, open_window: bool, stamp: float) -> None:
        route = self._route.get(aid)
        mon = self.monitor
        if route is None:
            mon.unknown_frames += 1
            return
        kind, ax, node = route
        if kind == _ECHO:  # the master is the only SYNC producer: this is its own SYNC, back from the bus
            # this cycle's: the first one stamped after the master handed the SYNC over (an echo of an earlier SYNC
            # can still be queued: one that came after the drain, or on a bus that filters after reading, as
            # python-can's virtual does, one behind a refused frame that ended it), however late it is read — the
            # stamp decides, as for the answers
            if math.isnan(self._wire) and stamp >= self._sent_rt - ECHO_SLACK:
                self._wire = stamp
                for a in (self.motor, self.load):  # taken before the echo: stamped before it, an earlier SYNC's
                    if a.got and a.stamp < stamp:
                        a.got = False
                        a.late = True
                        self.late += 1
                if self.sensor is not None and self.sensor.drop_before(stamp):
                    self.late += 1
            return
        if kind == _HEARTBEAT:
            mon.on_heartbeat(node, data, t)
            return
        if kind == _EMCY:
            mon.on_emcy(node, data)
            return
        if kind == _SENSOR:
            assert self.sensor is not None
            got = self.sensor.accept(data, t, self._in_window(stamp) if self.sync_echo else open_window, stamp)
            if got is Reception.WRONG_DLC:
                mon.wrong_dlc += 1
            elif got is Reception.LATE:
                self.late += 1
            elif got is Reception.DUPLICATE:
                self.duplicate += 1
            return
        assert ax is not None
        if len(data) != ax.size:
            mon.wrong_dlc += 1
            return
        if not (self._in_window(stamp) if self.sync_echo else open_window):
            ax.late = True
            self.late += 1
            return
        if ax.got:
            ax.duplicate = True
            self.duplicate += 1
            return
        ax.got = True
        ax.data = data
        ax.stamp = stamp
        ax.rx_ns = t

    def _in_window(self, stamp: float) -> bool:
        """A TPDO belongs to this cycle's SYNC when the bus stamped it inside [SYNC on the wire, + deadline].

        The bus timestamp is when the frame arrived, not when this process got round to reading it: a master
        preempted for a while still takes the answers that were on time (and only those). Before the echo is in
        (or when it was lost) the reference is the bus clock read just before the SYNC was handed over; an answer
        taken that way and stamped before the echo that comes later is an earlier SYNC's (dropped on the echo).
        Frames found while draining before the SYNC are passed with ``stamp`` 0: late for their own window.
        """
        ref = self._sent_rt if math.isnan(self._wire) else self._wire
        return ref <= stamp <= ref + self._deadline_s

    def transaction(self, supervise: bool = True, tx_patience_ns: int = 0) -> CycleSample:
        """Drain, SYNC, collect until both TPDO1 are in or the deadline passes; see the module docstring.

        ``supervise=False`` (shutdown) skips the heartbeat and statusword checks: a dead drive must not keep
        the other one from being disabled. ``tx_patience_ns`` replaces the cycle's slack for the SYNC (shutdown).
        """
        port, motor, load = self.port, self.motor, self.load
        motor.late = motor.duplicate = load.late = load.duplicate = False
        sensor = self.sensor
        if sensor is not None:
            sensor.late = sensor.duplicate = False
        while (got := port.recv(0.0)) is not None:
            self._handle(got[0].arbitration_id, got[0].data, got[1], False, 0.0)
        motor.got = load.got = False
        if sensor is not None:
            sensor.got = sensor.valid = False
        self._wire = math.nan
        echo = not self.sync_echo  # True: not waited for
        clock = port.clock
        port.tx_until_ns = clock() + (tx_patience_ns or self.tx_slack_ns)
        self.tx_failed = False
        self._sent_rt = rt = time.time()  # the bus clock (that of the echo's stamp) beside the master's
        try:
            t_sync = port.send(_SYNC.arbitration_id, _SYNC.data)
            deadline = t_sync + self.deadline_ns
        except TxQueueFullError as exc:  # no SYNC, no answers: a cycle without a sample
            self.tx_failed = True
            port.health.notes.append((clock(), NoteLevel.WARNING, f"cycle {self.cycle}: SYNC not sent: {exc}"))
            t_sync = deadline = clock()
        while not (motor.got and load.got and echo and (sensor is None or sensor.got)):
            remaining = deadline - clock()
            if remaining <= 0:
                break
            if motor.got and load.got and (sensor is None or sensor.got):  # all in, no echo yet: look, do not wait
                remaining = 0
            got = port.recv(remaining * 1e-9)
            if got is None:
                break
            msg, t = got
            self._handle(msg.arbitration_id, msg.data, t, t <= deadline, msg.timestamp)
            echo = echo or not math.isnan(self._wire)
        if self.sync_echo:
            # what is already queued may have arrived in time (the bus stamp says so) while this process was not
            # running: one look at the queue, without waiting
            while not (motor.got and load.got and (sensor is None or sensor.got)) and (got := port.recv(0.0)) is not None:
                self._handle(got[0].arbitration_id, got[0].data, got[1], True, got[0].timestamp)
            self.echo_lost += math.isnan(self._wire)
        for ax in (motor, load):
            if ax.got:
                ax.take()
        if sensor is not None:
            sensor.take()
        self.cycle += 1
        self.missing += (not motor.got) + (not load.got) + (sensor is not None and not sensor.valid)
        if supervise:
            self.monitor.check_heartbeats(clock())
            for ax in (motor, load):
                if ax.got:
                    if ax.statusword & _ENABLED_MASK != _ENABLED_VALUE:
                        self._left_enabled(ax)
                    if ax.statusword & _FLAGS != ax.flags:
                        self._flags_changed(ax)
        mon = self.monitor
        wire = self._wire
        wire_ns = t_sync if math.isnan(wire) else t_sync + round((wire - rt) * 1e9)
        return CycleSample(self.cycle, t_sync, wire, wire_ns, motor.sample(), load.sample(), self.missing, self.late,
                           self.duplicate, mon.unknown_frames, mon.wrong_dlc,
                           None if sensor is None else sensor.sample())

    def _flags_changed(self, ax: _Axis) -> None:
        new = ax.statusword & _FLAGS
        changed = [f"{name} {'set' if new & bit else 'cleared'}" for bit, name in
                   ((_WARNING, "warning (bit 7)"), (_INTERNAL_LIMIT, "internal limit active (bit 11)"))
                   if (new ^ ax.flags) & bit]
        ax.flags = new
        self.port.health.notes.append((self.port.clock(), NoteLevel.WARNING if new else NoteLevel.INFO,
                                       f"node {ax.node}: statusword 0x{ax.statusword:04X} in cycle {self.cycle}: "
                                       f"{', '.join(changed)}"))

    def _left_enabled(self, ax: _Axis) -> None:
        state = decode_statusword(ax.statusword)
        emcy = self.monitor.watch[ax.node].emcy
        raise DriveFault(f"node {ax.node}: statusword 0x{ax.statusword:04X} ({state.name}) in cycle {self.cycle}, "
                         f"expected {Cia402State.OPERATION_ENABLED.name}{self.monitor.emcy_note(ax.node)}",
                         ax.node, emcy.error_code if emcy else 0, emcy.error_register if emcy else 0)
