"""The master's endpoint on the bus and its consumers of heartbeat and EMCY.

:class:`Port` is the only object of the master that touches the python-can bus: every frame sent or received
passes through it, is handed to the optional ``frame_sink`` (MCAP ``/can/frames``) and every python-can error is
re-raised as :class:`BusError` (``raise … from``). :class:`Monitor` keeps, per node, the last heartbeat (time and
NMT state) and the last EMCY, and counts frames it has to ignore.

The bus's own trouble goes to :class:`BusHealth`:

- an **error frame** (:mod:`drivers.errframe`) is never handed to a consumer: it is counted by severity, noted
  for ``/hil/events`` and, for a bus-off, raised as :class:`BusOffError` at once, whatever the phase;
- a **full transmit queue** (``ENOBUFS``: python-can's ``CanOperationError`` with that code, or its "Transmit
  buffer full" after a send timeout) is retried until ``Port.tx_until_ns`` — the cycle's slack, which the cycle
  sets — each retry counted; a frame still not out then raises :class:`TxQueueFullError`, which the cycle counts
  as a missed send. A send that succeeds takes the same path as before: one ``bus.send``.
"""

from __future__ import annotations

import enum
import errno
import time
from collections.abc import Callable
from typing import NamedTuple

import can

from drivers.codec import Emcy, EmcyCode, FunctionCode, NmtState, parse_emcy
from drivers.errframe import Severity, parse_error_frame
from drivers.errors import BusError, BusOffError, DriveFault, DriveResetError, DriveTimeoutError, TxQueueFullError


class FrameRecord(NamedTuple):
    """One frame as seen by the master. ``bus_timestamp`` [s] is python-can's (0.0 for frames sent).

    A named tuple: immutable, and built by tuple's own constructor at every frame sent and received (a frozen
    dataclass's __init__ took 1.2 µs of it); its fields are in the order of the run log's frame record
    (:func:`hil.log.wire.make_frame`).
    """

    t_ns: int  # master's monotonic clock
    bus_timestamp: float
    arbitration_id: int
    dlc: int
    data: bytes
    is_rx: bool
    is_extended: bool = False  # 29-bit identifier (the master sends only 11-bit ones; a bus may carry others)
    is_error: bool = False  # an error frame reported by the interface


FrameSink = Callable[[FrameRecord], None]


class NoteLevel(enum.IntEnum):
    """How a :class:`BusHealth` note goes into ``/hil/events``."""

    INFO = 0
    WARNING = 1
    ERROR = 2


Note = tuple[int, NoteLevel, str]  # (master clock [ns], level, text)
ACYCLIC_PATIENCE_NS = 10_000_000  # outside the cycle (bring-up, SDO): how long a full transmit queue is waited for
NOTE_EVERY_NS = 1_000_000_000  # error frames of one severity are noted at most this often (the rest counted)
RETRY_PAUSE = 50e-6  # s between attempts at a full queue (a classic frame takes 50-130 us on the wire at 1 Mbit/s)


def queue_full(exc: BaseException) -> bool:
    """The send failed because the transmit queue is full (ENOBUFS), not because the interface is gone."""
    if isinstance(exc, can.CanOperationError):
        return exc.error_code == errno.ENOBUFS or str(exc).startswith("Transmit buffer full")
    return isinstance(exc, OSError) and exc.errno == errno.ENOBUFS


class BusHealth:
    """Error frames and transmit retries of one master; ``notes`` waits for the loop to log it (and empty it)."""

    __slots__ = ("_last", "_unnoted", "bus_off", "error_frames", "last_counters", "notes", "passive", "tx_missed",
                 "tx_retries", "warnings")

    def __init__(self) -> None:
        self.error_frames = self.warnings = self.passive = self.bus_off = 0
        self._last: tuple[Severity, int] | None = None  # the last noted error frame's severity and time
        self._unnoted = 0  # error frames since then
        self.tx_retries = 0  # attempts after the first at a full transmit queue
        self.tx_missed = 0  # frames that could not go out in their cycle
        self.last_counters: tuple[int, int] | None = None  # (tx, rx) error counters, where the interface reports them
        self.notes: list[Note] = []

    def on_error_frame(self, arbitration_id: int, data: bytes | bytearray, t_ns: int) -> None:
        ef = parse_error_frame(arbitration_id, data)
        self.error_frames += 1
        if ef.tx_errors is not None and ef.rx_errors is not None:
            self.last_counters = (ef.tx_errors, ef.rx_errors)
        sev = ef.severity
        if sev is Severity.BUS_OFF:
            self.bus_off += 1
            self.notes.append((t_ns, NoteLevel.ERROR, f"CAN error frame: {ef.describe()}"))
            raise BusOffError(f"the CAN controller went bus-off ({ef.describe()}): nothing reaches the drives")
        if sev is Severity.PASSIVE:
            self.passive += 1
        elif sev is Severity.WARNING:
            self.warnings += 1
        # a noisy bus sends hundreds a second: a note when the severity changes, else one a second with the count
        last = self._last
        if last is not None and last[0] is sev and t_ns - last[1] < NOTE_EVERY_NS:
            self._unnoted += 1
            return
        more = f" ({self._unnoted} more since the last note)" if self._unnoted else ""
        self._last, self._unnoted = (sev, t_ns), 0
        level = NoteLevel.WARNING if sev >= Severity.WARNING else NoteLevel.INFO
        self.notes.append((t_ns, level, f"CAN error frame: {ef.describe()}{more}"))

    def as_dict(self) -> dict[str, int]:
        return {"error_frames": self.error_frames, "error_warning": self.warnings, "error_passive": self.passive,
                "bus_off": self.bus_off, "tx_retries": self.tx_retries, "tx_missed": self.tx_missed}


class Port:
    """Send and receive classic CAN frames; record each one; wrap python-can errors; see the module docstring
    for error frames and a full transmit queue (``tx_until_ns``: 0 outside the cycle)."""

    __slots__ = ("_bus", "_clock", "_sink", "health", "tx_until_ns")

    def __init__(self, bus: can.BusABC, clock: Callable[[], int], frame_sink: FrameSink | None) -> None:
        self._bus = bus
        self._clock = clock
        self._sink = frame_sink
        self.health = BusHealth()
        self.tx_until_ns = 0

    @property
    def clock(self) -> Callable[[], int]:
        return self._clock

    def send(self, arbitration_id: int, data: bytes) -> int:
        """Send one frame; return the clock [ns] just before it went to the bus.

        Raises
        ------
        TxQueueFullError
            The transmit queue stayed full until ``tx_until_ns``.
        BusError
            python-can raised anything else.
        """
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        t = self._clock()
        try:
            self._bus.send(msg)
        except (can.CanError, OSError) as exc:
            if not queue_full(exc):
                raise BusError(f"CAN send of 0x{arbitration_id:03X} [{data.hex(' ')}] failed: {exc}") from exc
            t = self._retry(msg, t, exc)
        if self._sink is not None:
            self._sink(FrameRecord(t, 0.0, arbitration_id, len(data), data, False))
        return t

    def _retry(self, msg: can.Message, t: int, first: BaseException) -> int:
        """Send ``msg`` again until it goes out or ``tx_until_ns`` passes; return the clock of the attempt that
        went out."""
        until = self.tx_until_ns or t + ACYCLIC_PATIENCE_NS
        clock, health = self._clock, self.health
        exc = first
        while (now := clock()) < until:
            time.sleep(min(RETRY_PAUSE, (until - now) * 1e-9))
            health.tx_retries += 1
            t = clock()
            try:
                self._bus.send(msg)
                return t
            except (can.CanError, OSError) as again:
                if not queue_full(again):
                    raise BusError(f"CAN send of 0x{msg.arbitration_id:03X} failed: {again}") from again
                exc = again
        health.tx_missed += 1
        raise TxQueueFullError(f"CAN transmit queue full (ENOBUFS): 0x{msg.arbitration_id:03X} "
                               f"[{bytes(msg.data).hex(' ')}] not sent within its cycle ({exc})") from exc

    def recv(self, timeout: float) -> tuple[can.Message, int] | None:
        """Next received frame and its receive clock [ns], or None after ``timeout`` [s] (0 = poll).

        Error frames are taken here (:meth:`BusHealth.on_error_frame`, recorded like any frame) and not returned.
        """
        start = self._clock()
        while True:
            try:
                msg = self._bus.recv(timeout=timeout)
            except (can.CanError, OSError) as exc:
                raise BusError(f"CAN receive failed: {exc}") from exc
            if msg is None:
                return None
            t = self._clock()
            if self._sink is not None:
                self._sink(FrameRecord(t, msg.timestamp, msg.arbitration_id, msg.dlc, bytes(msg.data), True,
                                       msg.is_extended_id, msg.is_error_frame))
            if not msg.is_error_frame:
                return msg, t
            self.health.on_error_frame(msg.arbitration_id, msg.data, t)
            timeout = max(0.0, timeout - (t - start) * 1e-9)
            start = t


class NodeWatch:
    """What the master last heard from one node."""

    __slots__ = ("emcy", "heard", "last_heartbeat_ns", "nmt_state", "node")

    def __init__(self, node: int) -> None:
        self.node = node
        self.heard = False
        self.last_heartbeat_ns = 0
        self.nmt_state: NmtState | None = None
        self.emcy: Emcy | None = None


class Monitor:
    """Heartbeat and EMCY consumer for the two drives, plus counters of frames that are ignored.

    Heartbeat: a node silent for more than ``heartbeat_timeout_ns`` → :class:`DriveTimeoutError`.
    EMCY: an error code other than 0x0000 (error reset) → :class:`DriveFault` (node, code, register) when
    ``strict``; during bring-up it is only remembered (a drive that boots in fault is reset there).
    """

    def __init__(self, nodes: tuple[int, ...], heartbeat_timeout_ns: int) -> None:
        self.watch = {n: NodeWatch(n) for n in nodes}
        self.heartbeat_timeout_ns = heartbeat_timeout_ns
        self.strict = False
        self.unknown_frames = 0
        self.wrong_dlc = 0

    def on_heartbeat(self, node: int, data: bytes | bytearray, t_ns: int) -> None:
        w = self.watch.get(node)
        if w is None:
            self.unknown_frames += 1
            return
        if len(data) != 1:
            self.wrong_dlc += 1
            return
        try:
            state = NmtState(data[0] & 0x7F)
        except ValueError:
            self.unknown_frames += 1
            return
        w.heard = True
        w.last_heartbeat_ns = t_ns
        w.nmt_state = state
        if self.strict and state is not NmtState.OPERATIONAL:
            cob = FunctionCode.HEARTBEAT + node
            if state is NmtState.BOOT_UP:
                raise DriveResetError(f"node {node} rebooted: boot-up message 0x{cob:03X} [{bytes(data).hex()}] "
                                      f"during the run (it restarts pre-operational with its factory PDOs)", node)
            raise DriveResetError(f"node {node} left NMT OPERATIONAL: its heartbeat 0x{cob:03X} "
                                  f"[{bytes(data).hex()}] shows {state.name}", node)

    def on_emcy(self, node: int, data: bytes | bytearray) -> None:
        w = self.watch.get(node)
        if w is None:
            self.unknown_frames += 1
            return
        try:
            emcy = parse_emcy(bytes(data))
        except ValueError:
            self.wrong_dlc += 1
            return
        if emcy.error_code == EmcyCode.NO_ERROR:
            w.emcy = None
            return
        w.emcy = emcy
        if self.strict:
            raise DriveFault(f"node {node}: EMCY error code 0x{emcy.error_code:04X}, "
                             f"error register 0x{emcy.error_register:02X}", node, emcy.error_code,
                             emcy.error_register)

    def start_consuming(self, now_ns: int) -> None:
        """Enter the cyclic phase: heartbeat timers start now, EMCY and NMT-state changes raise."""
        for w in self.watch.values():
            w.last_heartbeat_ns = now_ns
        self.strict = True

    def check_heartbeats(self, now_ns: int) -> None:
        for w in self.watch.values():
            silent = now_ns - w.last_heartbeat_ns
            if silent > self.heartbeat_timeout_ns:
                raise DriveTimeoutError(f"node {w.node}: no heartbeat for {silent * 1e-6:.0f} ms "
                                        f"(consumer timeout {self.heartbeat_timeout_ns * 1e-6:.0f} ms)")

    def emcy_note(self, node: int) -> str:
        """', last EMCY 0x…' for error messages, or ''."""
        e = self.watch[node].emcy
        return "" if e is None else f", last EMCY 0x{e.error_code:04X} register 0x{e.error_register:02X}"

    def dispatch(self, msg: can.Message, t_ns: int) -> None:
        """Route a frame outside the cyclic collection: heartbeat and EMCY are consumed, the rest counted."""
        aid = msg.arbitration_id
        base, node = aid & 0x780, aid & 0x07F
        if base == FunctionCode.HEARTBEAT:
            self.on_heartbeat(node, msg.data, t_ns)
        elif base == FunctionCode.EMCY and node:
            self.on_emcy(node, msg.data)
        else:
            self.unknown_frames += 1
