"""``udp_multicast`` filters applied to every queued frame (:class:`drivers.bus.FilteringUdpBus`), on real sockets.

python-can filters a ``udp_multicast`` frame after reading it, and ``recv(0)`` returns None at the first frame its
filters refuse. The group loops every datagram back to every socket, so the master's own RPDOs sit in its queue
ahead of the next SYNC's echo and answers; a master preempted past its window (the emulator runs above it on its
CPU) made its one look at the queue, met its own RPDO and took the cycle for a gap — the cause of the stopped
wall-clock runs whose last cycles had neither the SYNC's echo nor an answer (issue 17).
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

from drivers.bus import SYNC_ID, FilteringUdpBus, open_bus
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
    assert isinstance(receiver, FilteringUdpBus)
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


@contextmanager
def preempted_rig(cfg: Config, bus: can.BusABC, port: int) -> Iterator[tuple[Master, threading.Event]]:
    """A wall-clock emulator thread and a master on ``bus`` (udp_multicast ``port``); setting the event makes the
    master sleep 8 ms right after it hands its next SYNC over — past its window, as a preempted master is."""
    ebus = open_bus(UDP, port=port)
    emu = Emulator(cfg, ebus, mode=EmulatorMode.WALL_CLOCK, rate=RATE)
    armed = threading.Event()

    def sink(r: FrameRecord) -> None:
        if not r.is_rx and r.arbitration_id == SYNC_ID and armed.is_set():
            armed.clear()
            time.sleep(8e-3)

    stop = threading.Event()
    emu.start(time.monotonic_ns())
    thread = threading.Thread(target=emu.serve, kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        with Master(bus, cfg.drives, cfg.encoder.resolution, RATE, WINDOW, frame_sink=sink,
                    sync_echo=True) as master:
            master.bring_up()
            yield master, armed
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
        with preempted_rig(cfg, bus, port) as (master, armed):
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
