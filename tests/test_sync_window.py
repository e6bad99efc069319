"""The collection window on bus timestamps (drivers.cycle, ``sync_echo``): which TPDO1 belongs to which SYNC.

A scripted python-can bus answers each SYNC with frames whose bus timestamps are given relative to the SYNC's
send, and may hold a frame back before the master reads it (the master's process preempted). The rules: a TPDO1
stamped in [SYNC on the wire, + deadline] is this cycle's however late the master reads it; one stamped before the
SYNC's echo is an earlier SYNC's answer (late); one stamped after the window is late; a lost echo does not make the
answers late, and the master does not wait out the window for it.
"""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass

import can

from drivers.cycle import CycleCollector, CycleSample
from drivers.monitor import Monitor, Port
from drivers.sensor import SensorReceiver

ECHO = 0x080


@dataclass(frozen=True)
class Answer:
    cob: int
    stamp: float  # bus timestamp [s] after the SYNC was handed over
    counts: int = 0
    hold: float = 0.0  # s the master takes before it reads this frame (preempted)


def tpdo(node: int, stamp: float, counts: int, hold: float = 0.0) -> Answer:
    return Answer(0x180 + node, stamp, counts, hold)


class ScriptedBus(can.BusABC):
    """Answers the n-th SYNC with ``script[n]``, stamped on the bus clock (time.time, as python-can's)."""

    def __init__(self, script: list[list[Answer]]) -> None:
        self.script = collections.deque(script)
        self.queue: collections.deque[tuple[can.Message, float]] = collections.deque()
        super().__init__(channel="scripted")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id != ECHO:
            return
        t = time.time()
        for a in self.script.popleft():
            data = self.payload(a)
            self.queue.append((can.Message(arbitration_id=a.cob, data=data, is_extended_id=False,
                                           timestamp=t + a.stamp), a.hold))

    def payload(self, a: Answer) -> bytes:
        """The frame's data: the echo's none, a drive's TPDO1 statusword 0x0237, the counts, torque 0."""
        if a.cob == ECHO:
            return b""
        return bytes.fromhex("37 02") + a.counts.to_bytes(4, "little", signed=True) + bytes(2)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.queue:
            time.sleep(min(timeout or 0.0, 1e-3))
            return None, True
        msg, hold = self.queue.popleft()
        time.sleep(hold)
        return msg, True


def collect(script: list[list[Answer]], deadline: float, bus: ScriptedBus | None = None,
            sensor: SensorReceiver | None = None) -> tuple[list[CycleSample], CycleCollector, float]:
    """Run one transaction per step of ``script`` (on ``bus``, by default a :class:`ScriptedBus` of it)."""
    bus = ScriptedBus(script) if bus is None else bus
    nodes = (1, 2) if sensor is None else (1, 2, sensor.node)
    col = CycleCollector(Port(bus, time.monotonic_ns, None), Monitor(nodes, 10**10), 1, 2, round(deadline * 1e9),
                         sync_echo=True, sensor=sensor)
    t0 = time.monotonic()
    samples = [col.transaction(supervise=False) for _ in script]  # no heartbeats scripted
    elapsed = time.monotonic() - t0
    bus.shutdown()
    return samples, col, elapsed


def test_answers_on_time_are_taken_and_the_echo_is_the_wire_time() -> None:
    (s,), col, _ = collect([[Answer(ECHO, 5e-6), tpdo(1, 1e-4, 11), tpdo(2, 1.2e-4, 22)]], 5e-4)
    assert (s.motor.counts, s.load.counts, s.motor.missing, s.load.missing, s.late_count) == (11, 22, False, False, 0)
    assert math.isfinite(s.sync_wire) and col.echo_lost == 0


def test_an_answer_read_after_the_deadline_but_stamped_inside_it_is_taken() -> None:
    """The load's TPDO1 arrived 150 µs after the SYNC; the master read it 3 ms later (first frame held)."""
    (s,), _, _ = collect([[Answer(ECHO, 5e-6), tpdo(1, 1e-4, 11, hold=3e-3), tpdo(2, 1.5e-4, 22)]], 5e-4)
    assert (s.motor.counts, s.load.counts, s.motor.missing, s.load.missing, s.late_count) == (11, 22, False, False, 0)


def test_an_answer_stamped_after_the_window_is_late() -> None:
    (s,), _, _ = collect([[Answer(ECHO, 5e-6), tpdo(1, 1e-4, 11), tpdo(2, 8e-4, 22)]], 5e-4)
    assert (s.motor.missing, s.load.missing, s.load.late, s.late_count) == (False, True, True, 1)


def test_an_answer_to_an_earlier_sync_is_late_and_the_real_one_is_taken() -> None:
    """Stamped before the echo: queued before it (stamped 200 µs before the SYNC), or after the master's send
    but before the echo came (taken at first, then dropped when the echo shows it is older)."""
    script = [[tpdo(1, -2e-4, 10), Answer(ECHO, 5e-6), tpdo(1, 1e-4, 11), tpdo(2, 1.2e-4, 22)],
              [tpdo(2, 2e-6, 20), Answer(ECHO, 6e-6), tpdo(1, 1e-4, 12), tpdo(2, 1.2e-4, 23)]]
    (s1, s2), _, _ = collect(script, 5e-4)
    assert (s1.motor.counts, s1.motor.late, s1.load.counts, s1.late_count) == (11, True, 22, 1)
    assert (s2.load.counts, s2.load.late, s2.load.missing, s2.motor.counts, s2.late_count) == (23, True, False, 12, 2)
    assert s1.duplicate_count == s2.duplicate_count == 0


def test_a_lost_echo_neither_loses_the_answers_nor_waits_out_the_window() -> None:
    """No echo (a frame the bus did not deliver back): the answers stamped after the send are taken, the wire
    time is the send's (NaN), the loss is counted — and a 2 s lockstep window is not waited out for the echo."""
    (s, s2), col, elapsed = collect([[tpdo(1, 1e-4, 11), tpdo(2, 1.2e-4, 22)],
                                     [Answer(ECHO, 5e-6), tpdo(1, 1e-4, 12), tpdo(2, 1.2e-4, 23)]], 2.0)
    assert (s.motor.counts, s.load.counts, s.motor.missing, s.load.missing, s.late_count) == (11, 22, False, False, 0)
    assert math.isnan(s.sync_wire) and s.sync_wire_ns == s.sync_time_ns
    assert (s2.motor.counts, s2.load.counts, s2.late_count) == (12, 23, 0) and math.isfinite(s2.sync_wire)
    assert col.echo_lost == 1
    assert elapsed < 1.0, elapsed


def test_an_echo_read_after_the_deadline_still_sets_the_wire_time_and_drops_an_older_answer() -> None:
    """The master was kept from running while it read the echo (3 ms): the echo is read after the deadline; its
    stamp still makes it this SYNC's, and the answer stamped before it is late (the rule that also asked for the echo
    to be read inside the window failed this once in a loaded suite: the old answer was taken)."""
    (s,), _, _ = collect([[tpdo(2, 2e-6, 20), Answer(ECHO, 6e-6, hold=3e-3), tpdo(1, 1e-4, 12), tpdo(2, 1.2e-4, 23)]],
                         5e-4)
    assert math.isfinite(s.sync_wire)
    assert (s.load.counts, s.load.late, s.motor.counts, s.late_count) == (23, True, 12, 1)


def test_an_answer_read_before_the_echo_but_stamped_after_it_is_taken() -> None:
    """udp_multicast queued the motor's answer ahead of the master's own looped-back SYNC (seen once in 54,464
    cycles of a lockstep soak on the previous rule, which took it as late: the loop waited 1 s for the motor and the
    emulator's RPDO watchdog ended the run with DRIVE_FAULT 0x8250). Judged by its stamp, it is this cycle's."""
    (s,), col, elapsed = collect([[tpdo(1, 3e-5, 11), Answer(ECHO, 5e-6), tpdo(2, 4e-5, 22)]], 1.0)
    assert (s.motor.counts, s.load.counts, s.motor.late, s.motor.missing, s.late_count) == (11, 22, False, False, 0)
    assert math.isfinite(s.sync_wire) and col.echo_lost == 0 and elapsed < 0.5
