"""The collection window on bus timestamps (drivers.cycle, ``sync_echo``) for the accelerometer's TPDO1: the same
rules as the drives' (tests/test_sync_window.py) — stamped in [SYNC on the wire, + deadline] is this cycle's however
late the master reads it, stamped before the echo is an earlier SYNC's, a lost echo loses no answer and the master
still waits for the sensor's."""

from __future__ import annotations

import collections
import time

import can

from drivers.cycle import CycleCollector, CycleSample
from drivers.monitor import Monitor, Port
from drivers.sensor import SensorReceiver
from drivers.sensor_codec import SENSOR_TPDO1_FORMAT

ECHO = 0x080
Answer = tuple[int, float, int, float]  # COB-ID, bus stamp after the send [s], counts, hold before the read [s]


class ScriptedBus(can.BusABC):
    """Answers the n-th SYNC with ``script[n]`` (drive TPDO1s 8 bytes, the sensor's 5), stamped on time.time."""

    def __init__(self, script: list[list[Answer]]) -> None:
        self.script = collections.deque(script)
        self.queue: collections.deque[tuple[can.Message, float]] = collections.deque()
        super().__init__(channel="scripted")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id != ECHO:
            return
        t = time.time()
        for cob, stamp, counts, hold in self.script.popleft():
            data = (b"" if cob == ECHO else SENSOR_TPDO1_FORMAT.pack(counts, 0) if cob == 0x183
                    else bytes.fromhex("37 02") + counts.to_bytes(4, "little", signed=True) + bytes(2))
            self.queue.append((can.Message(arbitration_id=cob, data=data, is_extended_id=False, timestamp=t + stamp),
                               hold))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.queue:
            time.sleep(min(timeout or 0.0, 1e-3))
            return None, True
        msg, hold = self.queue.popleft()
        time.sleep(hold)
        return msg, True


def collect(script: list[list[Answer]], deadline: float) -> tuple[list[CycleSample], CycleCollector, float]:
    bus = ScriptedBus(script)
    col = CycleCollector(Port(bus, time.monotonic_ns, None), Monitor((1, 2, 3), 10**10), 1, 2, round(deadline * 1e9),
                         sync_echo=True, sensor=SensorReceiver(3))
    t0 = time.monotonic()
    samples = [col.transaction(supervise=False) for _ in script]
    elapsed = time.monotonic() - t0
    bus.shutdown()
    return samples, col, elapsed


def _sensor(s: CycleSample) -> tuple[int, bool, bool]:
    assert s.sensor is not None
    return s.sensor.counts, s.sensor.missing, s.sensor.late


def test_a_sensor_answer_read_late_but_stamped_inside_the_window_is_taken() -> None:
    (s,), _, _ = collect([[(ECHO, 5e-6, 0, 0.0), (0x181, 1e-4, 11, 0.0), (0x182, 1.2e-4, 22, 3e-3),
                           (0x183, 1.4e-4, 33, 0.0)]], 5e-4)
    assert (*_sensor(s), s.missing_count, s.late_count) == (33, False, False, 0, 0)


def test_a_sensor_answer_stamped_after_the_window_is_late_and_held() -> None:
    (s1, s2), _, _ = collect([[(ECHO, 5e-6, 0, 0.0), (0x181, 1e-4, 11, 0.0), (0x182, 1e-4, 22, 0.0),
                               (0x183, 1e-4, 33, 0.0)],
                              [(ECHO, 5e-6, 0, 0.0), (0x181, 1e-4, 12, 0.0), (0x182, 1e-4, 23, 0.0),
                               (0x183, 8e-4, 34, 0.0)]], 5e-4)
    assert _sensor(s1) == (33, False, False)
    assert (*_sensor(s2), s2.missing_count, s2.late_count) == (33, True, True, 1, 1)  # the last value held


def test_a_sensor_answer_to_an_earlier_sync_is_late_and_the_real_one_is_taken() -> None:
    (s,), _, _ = collect([[(0x183, 2e-6, 30, 0.0), (ECHO, 6e-6, 0, 0.0), (0x181, 1e-4, 11, 0.0),
                           (0x182, 1e-4, 22, 0.0), (0x183, 1.2e-4, 31, 0.0)]], 5e-4)
    assert (*_sensor(s), s.late_count, s.duplicate_count) == (31, False, True, 1, 0)


def test_a_lost_echo_still_waits_for_the_sensor_but_not_out_the_window() -> None:
    """No echo, the drives' answers in first: the sensor's, 300 µs later, is still taken; a 2 s window is not
    waited out."""
    (s,), col, elapsed = collect([[(0x181, 1e-4, 11, 0.0), (0x182, 1e-4, 22, 0.0), (0x183, 4e-4, 33, 3e-4)]], 2.0)
    assert (*_sensor(s), s.motor.counts, s.load.counts, s.late_count) == (33, False, False, 11, 22, 0)
    assert col.echo_lost == 1 and elapsed < 1.0, elapsed
