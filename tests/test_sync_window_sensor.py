"""The collection window on bus timestamps (drivers.cycle, ``sync_echo``) for the accelerometer's TPDO1: the same
rules as the drives' (tests/test_sync_window.py) — stamped in [SYNC on the wire, + deadline] is this cycle's however
late the master reads it, stamped before the echo is an earlier SYNC's, a lost echo loses no answer and the master
still waits for the sensor's."""

from __future__ import annotations

from drivers.cycle import CycleCollector, CycleSample
from drivers.sensor import SensorReceiver
from drivers.sensor_codec import SENSOR_TPDO1_FORMAT
from tests.test_sync_window import ECHO, Answer, ScriptedBus
from tests.test_sync_window import collect as collect_drives

Step = tuple[int, float, int, float]  # COB-ID, bus stamp after the send [s], counts, hold before the read [s]
SENSOR_COB = 0x183


class SensorScriptedBus(ScriptedBus):
    """The drives' scripted bus (tests/test_sync_window.py), and the sensor's TPDO1 (5 bytes) on 0x183."""

    def payload(self, a: Answer) -> bytes:
        return SENSOR_TPDO1_FORMAT.pack(a.counts, 0) if a.cob == SENSOR_COB else super().payload(a)


def collect(script: list[list[Step]], deadline: float) -> tuple[list[CycleSample], CycleCollector, float]:
    steps = [[Answer(*a) for a in step] for step in script]
    return collect_drives(steps, deadline, SensorScriptedBus(steps), SensorReceiver(3))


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
