"""The master's endpoint on the bus and its consumers of heartbeat and EMCY.

:class:`Port` is the only object of the master that touches the python-can bus: every frame sent or received
passes through it, is handed to the optional ``frame_sink`` (MCAP ``/can/frames``) and every python-can error is
re-raised as :class:`BusError` (``raise … from``). :class:`Monitor` keeps, per node, the last heartbeat (time and
NMT state) and the last EMCY, and counts frames it has to ignore.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import can

from drivers.codec import Emcy, EmcyCode, FunctionCode, NmtState, parse_emcy
from drivers.errors import BusError, DriveFault, DriveTimeoutError


@dataclass(frozen=True, slots=True)
class FrameRecord:
    """One frame as seen by the master. ``bus_timestamp`` [s] is python-can's (0.0 for frames sent)."""

    t_ns: int  # master's monotonic clock
    bus_timestamp: float
    arbitration_id: int
    dlc: int
    data: bytes
    is_rx: bool
    is_extended: bool = False  # 29-bit identifier (the master sends only 11-bit ones; a bus may carry others)
    is_error: bool = False  # an error frame reported by the interface


FrameSink = Callable[[FrameRecord], None]


class Port:
    """Send and receive classic CAN frames; record each one; wrap python-can errors."""

    __slots__ = ("_bus", "_clock", "_sink")

    def __init__(self, bus: can.BusABC, clock: Callable[[], int], frame_sink: FrameSink | None) -> None:
        self._bus = bus
        self._clock = clock
        self._sink = frame_sink

    @property
    def clock(self) -> Callable[[], int]:
        return self._clock

    def send(self, arbitration_id: int, data: bytes) -> int:
        """Send one frame; return the clock [ns] just before it went to the bus."""
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        t = self._clock()
        try:
            self._bus.send(msg)
        except (can.CanError, OSError) as exc:
            raise BusError(f"CAN send of 0x{arbitration_id:03X} [{data.hex(' ')}] failed: {exc}") from exc
        if self._sink is not None:
            self._sink(FrameRecord(t, 0.0, arbitration_id, len(data), data, False))
        return t

    def recv(self, timeout: float) -> tuple[can.Message, int] | None:
        """Next received frame and its receive clock [ns], or None after ``timeout`` [s] (0 = poll)."""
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
        return msg, t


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
            raise DriveFault(f"node {node}: heartbeat reports NMT {state.name}, expected OPERATIONAL", node)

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
