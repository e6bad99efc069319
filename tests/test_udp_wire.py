"""The emulated CAN wire on ``udp_multicast`` (:class:`drivers.bus.UdpWireBus`), on real sockets.

Filters: python-can filters a ``udp_multicast`` frame after reading it, and ``recv(0)`` returns None at the first
frame its filters refuse. The group loops every datagram back to every socket, so the master's own RPDOs sit in its
queue ahead of the next SYNC's echo and answers; a master preempted past its window (the emulator runs above it on
its CPU) made its one look at the queue, met its own RPDO and took the cycle for a gap — the cause of the stopped
wall-clock runs whose last cycles had neither the SYNC's echo nor an answer (issue 17).

Wire time: an emulated drive's answer is stamped no later than its SYNC's stamp + ``emulator.reply_time``, when a
drive would have had it on the wire. A stall that takes the CPU from the emulator and the master alike right after
a SYNC then costs no sample (a rig's drives are hardware), and an answer to SYNC k−1 sent after SYNC k is stamped
before SYNC k's echo: counted late, never taken for SYNC k's sample.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from can.interfaces.udp_multicast import UdpMulticastBus
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.bus import SYNC_ID, UdpWireBus, open_bus
from drivers.codec import Frame
from drivers.cycle import CycleSample
from drivers.master import FrameRecord, Master, master_can_ids
from drivers.settings import BusConfig, BusInterface
from hil.config import Config, EmulatorMode, load_config
from hil.run.emulate import free_udp_port
from sim_plant.emulator import Emulator
from tests.drive_master import PAPER

GROUP = "239.74.163.2"
UDP = BusConfig(BusInterface.UDP_MULTICAST, GROUP, 1e6, 0)
PASSING = (0x181, 0x182, SYNC_ID)


def _frame(can_id: int) -> can.Message:
    return can.Message(arbitration_id=can_id, data=can_id.to_bytes(2, "little"), is_extended_id=False)


@pytest.fixture(scope="module")
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    port = free_udp_port()
    sender, receiver = open_bus(UDP, port=port), open_bus(UDP, port=port, can_ids=PASSING)
    assert isinstance(receiver, UdpWireBus)
    yield sender, receiver
    sender.shutdown()
    receiver.shutdown()
    receiver.shutdown()  # twice: safe


def _drain(bus: can.BusABC) -> None:
    while bus.recv(0.0) is not None:
        pass
    time.sleep(0.005)
    while bus.recv(0.0) is not None:
        pass


def test_a_look_at_the_queue_finds_what_passes_behind_what_does_not(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """An RPDO (refused) ahead of a TPDO (passes): recv(0) returns the TPDO; python-can's own bus returns None."""
    sender, receiver = pair
    _drain(receiver)
    port = free_udp_port()
    plain = UdpMulticastBus(GROUP, port, hop_limit=0,
                            can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in PASSING])
    plain_sender = open_bus(UDP, port=port)
    try:
        for bus in (sender, plain_sender):
            bus.send(_frame(0x201))
            bus.send(_frame(0x181))
        time.sleep(0.01)
        got = receiver.recv(0.0)
        assert got is not None and got.arbitration_id == 0x181
        assert receiver.recv(0.0) is None
        assert plain.recv(0.0) is None  # python-can: refused head, None although 0x181 is queued
        again = plain.recv(0.0)
        assert again is not None and again.arbitration_id == 0x181
    finally:
        plain.shutdown()
        plain_sender.shutdown()


def test_a_timed_receive_waits_at_most_its_timeout_among_refused_frames(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Refused frames arriving every millisecond do not stretch recv(0.02) past its 20 ms."""
    sender, receiver = pair
    _drain(receiver)
    stop = threading.Event()

    def chatter() -> None:
        while not stop.is_set():
            sender.send(_frame(0x201))
            time.sleep(1e-3)

    thread = threading.Thread(target=chatter, daemon=True)
    thread.start()
    try:
        start = time.monotonic()
        assert receiver.recv(0.02) is None
        assert 0.02 <= time.monotonic() - start < 0.2
    finally:
        stop.set()
        thread.join(1.0)
    _drain(receiver)


@settings(max_examples=30, deadline=None)
@given(ids=st.lists(st.sampled_from((0x080, 0x181, 0x182, 0x201, 0x202, 0x601, 0x701)), max_size=12))
def test_draining_yields_exactly_the_passing_frames_in_order(pair: tuple[can.BusABC, can.BusABC],
                                                             ids: list[int]) -> None:
    sender, receiver = pair
    for i in ids:
        sender.send(_frame(i))
    time.sleep(0.005)
    got = []
    while (msg := receiver.recv(0.0)) is not None:
        got.append(msg.arbitration_id)
    assert got == [i for i in ids if i in PASSING]


# ---- the master's cycle, preempted past its window with its own RPDOs queued ahead -------------------------------

RATE = 100.0  # Hz: a window of 5 ms that a thread emulator answers in, however loaded the machine
WINDOW = 5e-3


class StalledEmulator(Emulator):
    """An emulator that handles its next SYNC ``stall`` [s] late (its CPU taken away), and with ``kernel_stamps``
    sends its answers without their wire time (the control: the kernel's stamps only)."""

    stall = 0.0
    kernel_stamps = False

    def _sync(self, now_ns: int, stamp: float) -> None:
        if self.stall:
            time.sleep(self.stall)
            self.stall = 0.0
            now_ns = time.monotonic_ns()
        super()._sync(now_ns, stamp)

    def _send(self, frame: Frame, wire: float = 0.0) -> None:
        super()._send(frame, 0.0 if self.kernel_stamps else wire)


@contextmanager
def preempted_rig(cfg: Config, bus: can.BusABC, port: int, pause: float = 8e-3, window: float = WINDOW,
                  rate: float = RATE) -> Iterator[tuple[Master, threading.Event, StalledEmulator]]:
    """A wall-clock emulator thread and a master on ``bus`` (udp_multicast ``port``, ``rate`` [Hz], TPDO window
    ``window`` [s]); setting the event makes the master sleep ``pause`` [s] right after it hands its next SYNC over
    — past its window, as a preempted master is."""
    ebus = open_bus(UDP, port=port)
    emu = StalledEmulator(cfg, ebus, mode=EmulatorMode.WALL_CLOCK, rate=rate)
    armed = threading.Event()

    def sink(r: FrameRecord) -> None:
        if not r.is_rx and r.arbitration_id == SYNC_ID and armed.is_set():
            armed.clear()
            time.sleep(pause)

    stop = threading.Event()
    emu.start(time.monotonic_ns())
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        with Master(bus, cfg.drives, cfg.encoder.resolution, rate, window, frame_sink=sink,
                    sync_echo=True) as master:
            master.bring_up()
            yield master, armed, emu
    finally:
        stop.set()
        thread.join(5.0)
        emu.close()
        ebus.shutdown()


def _preempted_cycle(cfg: Config, filtering: bool) -> tuple[bool, bool, float]:
    """Cycles with torque commands, then one preempted past its window: (motor missing, load missing, SYNC wire)."""
    port = free_udp_port()
    ids = (*master_can_ids(cfg.drives), SYNC_ID)
    bus: can.BusABC = (open_bus(UDP, port=port, can_ids=master_can_ids(cfg.drives), sync_echo=True) if filtering
                       else UdpMulticastBus(GROUP, port, hop_limit=0, can_filters=[
                           {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]))
    try:
        with preempted_rig(cfg, bus, port) as (master, armed, _):
            for _ in range(10):
                master.sync_collect()
                master.command(0.01, 0.0)  # two RPDOs, looped back to the master's own socket
                time.sleep(1.0 / RATE)
            armed.set()
            sample = master.sync_collect()
            master.command(0.0, 0.0)
            return sample.motor.missing, sample.load.missing, sample.sync_wire
    finally:
        bus.shutdown()


@pytest.fixture(scope="module")
def cfg() -> Config:
    c = load_config(PAPER)
    return dataclasses.replace(c, drives=dataclasses.replace(c.drives, heartbeat_timeout=1.0))


def test_a_master_preempted_past_its_window_takes_the_answers_queued_behind_its_rpdos(cfg: Config) -> None:
    """The answers came in time (the bus stamps say so) and sit behind the master's own RPDOs: taken, echo and all."""
    motor_missing, load_missing, wire = _preempted_cycle(cfg, filtering=True)
    assert not motor_missing and not load_missing
    assert wire == wire  # the echo was read: a wire time, not NaN


def test_with_python_cans_own_bus_the_same_cycle_was_a_gap(cfg: Config) -> None:
    """The control: python-can's bus with the same filters stops at the refused RPDO — no echo, no answer."""
    motor_missing, load_missing, wire = _preempted_cycle(cfg, filtering=False)
    assert motor_missing and load_missing
    assert wire != wire  # NaN: the echo was not read either


# ---- wire time ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [-5e-3, -1e-6, None, 5e-3])
def test_a_frame_is_stamped_no_later_than_its_sender_says_it_was_on_the_wire(pair: tuple[can.BusABC, can.BusABC],
                                                                             offset: float | None) -> None:
    """t_bus = min(t_rx, t_wire) for t_wire > 0: a wire time in the past is the stamp; none (0), or one after the
    kernel's receive stamp, leaves the kernel's."""
    sender, receiver = pair
    _drain(receiver)
    before = time.time()
    msg = _frame(0x181)
    msg.timestamp = 0.0 if offset is None else before + offset
    sender.send(msg)
    got = receiver.recv(1.0)
    after = time.time()
    assert got is not None and got.arbitration_id == 0x181
    if offset is not None and offset < 0:
        assert got.timestamp == before + offset
    else:
        assert before <= got.timestamp <= after  # the kernel's receive stamp


@contextmanager
def warmed_rig(cfg: Config, kernel_stamps: bool, rate: float = RATE, window: float = WINDOW, pause: float = 8e-3
               ) -> Iterator[tuple[Master, threading.Event, StalledEmulator]]:
    """:func:`preempted_rig` on a bus of its own, its emulator with or without wire time, after 5 cycles at rest."""
    port = free_udp_port()
    bus = open_bus(UDP, port=port, can_ids=master_can_ids(cfg.drives), sync_echo=True)
    try:
        with preempted_rig(cfg, bus, port, pause=pause, window=window, rate=rate) as (master, armed, emu):
            emu.kernel_stamps = kernel_stamps
            for _ in range(5):
                master.sync_collect()
                master.command(0.0, 0.0)
                time.sleep(1.0 / rate)
            yield master, armed, emu
    finally:
        bus.shutdown()


def _stalled_after_sync(cfg: Config, kernel_stamps: bool) -> tuple[bool, bool]:
    """The CPU taken from master and emulator alike right after a SYNC: the emulator handles it 6 ms late (past the
    5 ms window), the master looks at its queue 15 ms after. (motor missing, load missing)."""
    with warmed_rig(cfg, kernel_stamps, pause=15e-3) as (master, armed, emu):
        emu.stall = 6e-3
        armed.set()
        sample = master.sync_collect()
        master.command(0.0, 0.0)
        return sample.motor.missing, sample.load.missing


def test_a_stall_of_master_and_emulator_after_the_sync_costs_no_sample(cfg: Config) -> None:
    """The answers were sent 6 ms after the SYNC, stamped with their wire time (+250 us): taken."""
    assert _stalled_after_sync(cfg, kernel_stamps=False) == (False, False)


def test_with_the_kernels_stamps_the_same_stall_was_a_gap(cfg: Config) -> None:
    """The control: stamped when sent, 6 ms after the SYNC, past the window."""
    assert _stalled_after_sync(cfg, kernel_stamps=True) == (True, True)


def _answered_after_the_next_sync(cfg: Config, kernel_stamps: bool) -> tuple[CycleSample, CycleSample, CycleSample]:
    """The emulator handles SYNC k−1 26 ms late, after the master (not stalled: 50 Hz, window 16 ms) has sent SYNC k
    at 20 ms; it then answers both, ~6 ms into window k. The samples of k−1, k and k+1."""
    rate, window = 50.0, 16e-3  # margins of ~6 ms and ~10 ms for the threads' scheduling on a loaded machine
    with warmed_rig(cfg, kernel_stamps, rate=rate, window=window) as (master, _, emu):
        emu.stall = 26e-3
        samples = []
        for pause in (1.0 / rate - window, 1.0 / rate, 0.0):
            samples.append(master.sync_collect())
            master.command(0.0, 0.0)
            time.sleep(pause)
        return samples[0], samples[1], samples[2]


def test_an_answer_sent_after_the_next_sync_is_late_not_that_syncs_sample(cfg: Config) -> None:
    """SYNC k−1's answers, sent ~6 ms after SYNC k, carry SYNC k−1's wire time: late in window k; SYNC k's taken."""
    before, sample, after = _answered_after_the_next_sync(cfg, kernel_stamps=False)
    assert before.motor.missing and before.load.missing
    assert not sample.motor.missing and not sample.load.missing
    assert sample.late_count - before.late_count == 2  # SYNC k−1's, in window k
    assert after.late_count == sample.late_count and not after.motor.missing and not after.load.missing


def test_with_the_kernels_stamps_that_answer_was_taken_for_the_next_syncs(cfg: Config) -> None:
    """The control: stamped inside window k, SYNC k−1's answers are taken for SYNC k's, and SYNC k's own are left
    over, counted late before SYNC k+1."""
    before, sample, after = _answered_after_the_next_sync(cfg, kernel_stamps=True)
    assert before.motor.missing and before.load.missing
    assert not sample.motor.missing and not sample.load.missing
    assert sample.late_count == before.late_count
    assert after.late_count - sample.late_count == 2
