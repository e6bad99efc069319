"""A real lockstep run with the emulated rig in this process: one case of a study, and ``hil run --emulate
--lockstep`` (:func:`emulator_in_process`) — the one module of ``hil`` that imports the emulator (on the clock
``hil run`` starts it as a process; the import-linter contract names this exception).

The run is :func:`hil.run.session.run_session`, the body of ``hil run`` — the same master, bring-up, loop,
controller, observers and shutdown — against :class:`sim_plant.emulator.Emulator` (its plant, drives and
encoders) over python-can frames. No thread, no process, no socket: the master's bus is a
:class:`LockstepLink`, which hands every frame the master sends to the emulator at once, in this thread, and
gives the master what the emulator sent back. In lockstep the plant advances exactly one period per SYNC and
the order of frames is the order they were sent, so the run is the run ``hil run --emulate --lockstep`` makes
over ``udp_multicast``; the cycle and truth records stay in memory, cut into the blocks its run log holds, and
are scored by the same :func:`hil.analysis.scoring.score_blocks` as that run's summary: the same RMSEs to the
last bit.

Between master and emulator the frames go over an in-process pair of python-can buses (:func:`link_pair`) or
python-can's own ``virtual`` interface (:attr:`Transport.VIRTUAL`): the same frames and results either way, but
``virtual`` deep-copies each frame into a locked queue, which made a case 1.8–2.2× slower here (bench/study.py).
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import logging
import math
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from drivers.codec import FunctionCode
from hil.analysis.scoring import SETTLE, score_blocks
from hil.config import Config, EmulatorMode
from hil.config.faults import FaultSpec
from hil.log.columns import BLOCK
from hil.log.columns_read import Columns
from hil.log.runlog import NullLog, RunLog
from hil.log.schemas import CYCLE_HEAD
from hil.log.truth import FIELDS as TRUTH_FIELDS
from hil.log.truth import TruthSink
from hil.run.controller import Experiment
from hil.run.loop import TIMING_FIELDS, StopReason
from hil.run.session import SessionResult, run_session
from hil.run.signals import SignalGuard
from hil.timing import RunClock
from sim_plant.emulator import Emulator

# The emulator answers in the thread that waits for it: a TPDO is there the moment its SYNC has been sent, an SDO
# answer the moment its request has, a heartbeat whenever one is due. So a TPDO window, an SDO, state or boot
# timeout or a heartbeat timeout can only run out on a stall of the whole process (a loaded Dask worker: stalls
# past hil run's 1 s TPDO window and its 200 ms SDO timeout were seen at loads of 3-10 on 2 cores, and each
# held-over sample changes the result). The in-process run allows this long for all of them; a clean lockstep run
# depends on none, and a case whose run still held a sample over is reported, not scored.
STALL_TOLERANCE = 10.0  # s
_IDLE = 0.05  # s: the longest sleep while the master waits and the emulator has nothing due
_T, _THETA_L = CYCLE_HEAD.index("t"), CYCLE_HEAD.index("theta_l")
_TRUTH_THETA_L = TRUTH_FIELDS.index("theta_l")
_GAP = TIMING_FIELDS.index("gap")


class Transport(enum.IntEnum):
    """What carries the frames between the master and the in-process emulator."""

    LINK = 0  # :func:`link_pair`: each frame handed over as it is, no copy, no lock
    VIRTUAL = 1  # python-can's ``virtual`` interface on a channel of its own


class LinkEnd(can.BusABC):
    """One end of an in-process pair of buses (:func:`link_pair`): a frame sent here is received at the other end,
    in order, none lost. Single-threaded by design (no lock): both ends belong to one thread.

    The message object itself goes over (stamped, marked received): the senders here — the master's port and the
    emulator — build a new one for every frame and never touch it again. No filters: :meth:`recv` is direct.
    """

    def __init__(self, name: str, echo: frozenset[int] = frozenset()) -> None:
        self._rx: collections.deque[can.Message] = collections.deque()
        self.peer: LinkEnd | None = None
        self.echo = echo  # the identifiers of the frames this end also receives itself (as a bus echoes them)
        super().__init__(channel=name)
        self.channel_info = f"in-process link {name}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        got = self.deliver(msg)
        assert self.peer is not None  # deliver() raises without one
        self.peer._rx.append(got)

    def deliver(self, msg: can.Message) -> can.Message:
        """``msg`` sent here as the other end receives it: stamped, marked received (this end's echo first)."""
        peer = self.peer
        if peer is None:
            raise can.CanOperationError(f"{self.channel_info}: no other end")
        msg.timestamp = stamp = time.time()
        if msg.arbitration_id in self.echo:  # first: on a bus the echo is there before any answer to the frame
            self._rx.append(can.Message(timestamp=stamp, arbitration_id=msg.arbitration_id, data=msg.data,
                                        is_extended_id=msg.is_extended_id, is_rx=True, channel=self.channel_info))
        msg.is_rx = True
        msg.channel = peer.channel_info
        return msg

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame received, or None at once (the other end runs in this thread: waiting cannot help)."""
        return self._rx.popleft() if self._rx else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(0.0), False

    def shutdown(self) -> None:
        self.peer = None
        super().shutdown()


def link_pair(echo: frozenset[int] = frozenset()) -> tuple[LinkEnd, LinkEnd]:
    """(master end, emulator end) of a fresh in-process link; the master also receives its own frames of ``echo``."""
    a, b = LinkEnd("master", echo), LinkEnd("emulator")
    a.peer, b.peer = b, a
    return a, b


def virtual_pair() -> tuple[can.BusABC, can.BusABC]:
    """(master end, emulator end) on a fresh python-can ``virtual`` channel."""
    channel = f"study-{uuid.uuid4().hex}"
    return can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)


class LockstepLink(can.BusABC):
    """The master's bus, with the emulator served from it: each frame sent is handled by the emulator before
    :meth:`send` returns; :meth:`recv` also sends what the emulator has due (heartbeats, delayed frames) and, when
    nothing is there, sleeps until the emulator's next deadline or the caller's timeout. No filters (the master
    sets none): :meth:`recv` is direct."""

    def __init__(self, master_end: can.BusABC, emulator_end: can.BusABC, emulator: Emulator) -> None:
        self._end = master_end
        self._emulator_end = emulator_end
        self._emulator = emulator
        # over link_pair: the frames the master sends skip the emulator end's queue, which then never holds one (the
        # emulator handled each before send returned), so the order of everything is the same
        self._direct = master_end if isinstance(master_end, LinkEnd) and master_end.peer is emulator_end else None
        super().__init__(channel="lockstep")
        self.channel_info = f"lockstep link to the in-process emulator over {master_end.channel_info}"
        emulator.start(time.monotonic_ns())  # power on: the boot-up messages are waiting for the master

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._direct is not None:  # the emulator takes the frame as its end would have received it, at once
            self._emulator.handle(self._direct.deliver(msg), time.monotonic_ns())
            return
        self._end.send(msg, timeout)
        emulator_end, handle = self._emulator_end, self._emulator.handle
        while (got := emulator_end.recv(0.0)) is not None:
            handle(got, time.monotonic_ns())

    def recv(self, timeout: float | None = None) -> can.Message | None:
        end_bus = self._end
        msg = end_bus.recv(0.0)
        if msg is not None:
            return msg
        if timeout == 0.0:  # a look, not a wait (the master drains before each SYNC): what the emulator has due
            self._emulator.flush(time.monotonic_ns())
            return end_bus.recv(0.0)
        end = None if timeout is None else time.monotonic_ns() + round(timeout * 1e9)
        emu = self._emulator
        while True:
            now = time.monotonic_ns()
            emu.flush(now)
            msg = end_bus.recv(0.0)
            if msg is not None or (end is not None and now >= end):
                return msg
            wake = now + round(_IDLE * 1e9)
            for deadline in (emu.next_deadline_ns(), end):
                if deadline is not None:
                    wake = min(wake, deadline)
            time.sleep(max(0.0, (wake - now) * 1e-9))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._end.shutdown()
        self._emulator_end.shutdown()


class CycleRecords(NullLog):
    """The run log of an in-process case: keeps what scoring reads of each /hil/cycle record (cycle, t, θl and each
    observer's θ̂l), drops the rest; :meth:`blocks` gives them as the run log's column blocks would."""

    def __init__(self, observers: Sequence[str]) -> None:
        self.keys = tuple(f"{n}_theta_l" for n in observers)
        self._cycle: list[int] = []
        self._gap: list[int] = []  # the loop's gap marks (hil.run.pipeline.Gap), the last of its extra fields
        self._rows: list[tuple[float, ...]] = []  # t, θl, θ̂l of each observer

    def cycle(self, t_ns: int, head: Sequence[float], estimates: Sequence[Any], late_ns: int, compute_ns: int,
              extra: Sequence[float] = ()) -> None:
        self._cycle.append(int(head[0]))
        self._gap.append(int(extra[_GAP]))
        self._rows.append((head[_T], head[_THETA_L], *[e.theta_l for e in estimates]))

    def blocks(self) -> Iterator[Columns]:
        """``BLOCK`` records a block, the way the run-log writer cuts its /hil/columns messages."""
        cycles = np.asarray(self._cycle, dtype=np.int64)
        gaps = np.asarray(self._gap, dtype=np.int64)
        values = np.asarray(self._rows, dtype=np.float64).reshape(len(self._rows), 2 + len(self.keys))
        for i in range(0, len(self._rows), BLOCK):
            block: Columns = {"cycle": cycles[i:i + BLOCK], "t": values[i:i + BLOCK, 0],
                              "theta_l": values[i:i + BLOCK, 1], "gap": gaps[i:i + BLOCK]}
            for j, key in enumerate(self.keys):
                block[key] = values[i:i + BLOCK, 2 + j]
            yield block


class TruthRecords:
    """The truth log of an in-process case (a :class:`hil.log.truth.TruthSink`): the true θl of every SYNC."""

    def __init__(self) -> None:
        self._theta_l: list[float] = []

    def write(self, t_ns: int, publish_ns: int, values: tuple[float, ...]) -> None:
        self._theta_l.append(values[_TRUTH_THETA_L])

    def close(self) -> None:
        pass

    def theta_l(self) -> Callable[[np.ndarray], np.ndarray]:
        """θl at SYNC ``cycles`` (NaN past the last record), as :class:`hil.log.columns_read.TruthByCycle` gives."""
        theta = np.asarray(self._theta_l, dtype=np.float64)

        def at(cycles: np.ndarray) -> np.ndarray:
            out = np.full(cycles.shape[0], math.nan)
            ok = (cycles >= 0) & (cycles < theta.shape[0])
            out[ok] = theta[cycles[ok]]
            return out

        return at


@dataclass(frozen=True, slots=True)
class LockstepResult:
    """How a case's run ended, its cycles, and each observer's link-position RMSE [rad] after :data:`SETTLE`."""

    reason: StopReason
    message: str
    cycles: int
    rmse_enc: dict[str, float]
    rmse_true: dict[str, float]
    wall_s: float
    held_over: int = 0  # samples the loop held over for a missing TPDO
    late: int = 0  # TPDOs that came after their window
    warnings: tuple[str, ...] = ()  # bring-up's

    @property
    def completed(self) -> bool:
        return self.reason is StopReason.COMPLETED


def _tolerant(observed: Config) -> Config:
    """``observed`` with the stall tolerance of an in-process run (see :data:`STALL_TOLERANCE`)."""
    d = observed.drives
    return dataclasses.replace(observed, drives=dataclasses.replace(
        d, heartbeat_timeout=max(d.heartbeat_timeout, STALL_TOLERANCE), sdo_timeout=max(d.sdo_timeout, STALL_TOLERANCE),
        state_timeout=max(d.state_timeout, STALL_TOLERANCE), boot_timeout=max(d.boot_timeout, STALL_TOLERANCE)))


def session_in_process(observed: Config, emulated: Config, log_path: Path | None,
                       metadata: Mapping[str, Mapping[str, str]], *, log: RunLog | NullLog | None = None,
                       truth: TruthSink | None = None, experiment: Experiment | None = None,
                       transport: Transport = Transport.LINK, overwrite: bool = False) -> SessionResult:
    """:func:`hil.run.session.run_session` in lockstep against the emulator of ``emulated`` in this process: the
    run log at ``log_path`` (or ``log``), the truth to ``truth``; ``experiment`` as ``hil identify`` gives it."""
    cfg = _tolerant(observed)
    master_end, emulator_end = link_pair() if transport is Transport.LINK else virtual_pair()
    emu = Emulator(emulated, emulator_end, truth_sink=truth, rate=cfg.loop.rate)
    link = LockstepLink(master_end, emulator_end, emu)
    bringup_log = logging.getLogger("drivers.bringup")
    level = bringup_log.level
    # Bring-up's warnings (the same for every case, e.g. an object the emulated drives lack) are in the result;
    # on a worker's stderr they would only bury the study's progress.
    bringup_log.setLevel(logging.ERROR)
    try:
        return run_session(cfg, link, log_path, metadata, SignalGuard(), lockstep=True,
                           tpdo_deadline=STALL_TOLERANCE, log=log, experiment=experiment, overwrite=overwrite)
    finally:
        bringup_log.setLevel(level)
        emu.close()
        link.shutdown()


@contextmanager
def emulator_in_process(emulated: Config, *, truth_log: Path | None, faults: tuple[FaultSpec, ...], rate: float,
                        clock: RunClock, truth_split: int = 0, run_id: str = "") -> Iterator[LockstepLink]:
    """``hil run --emulate --lockstep``'s bus: the emulated rig of ``emulated`` (the configuration file as
    ``sim-plant`` would read it) in this process, its truth log written at ``truth_log`` on the run's ``clock``.

    The master's own SYNC comes back to it, as the multicast group echoes it (its stamp is the cycle's
    ``sync_wire``). Leaving the block closes the link and then the emulator: its truth log is complete.
    """
    master_end, emulator_end = link_pair(echo=frozenset({int(FunctionCode.SYNC)}))
    with Emulator(emulated, emulator_end, mode=EmulatorMode.LOCKSTEP, truth_log=truth_log, faults=faults,
                  rate=rate, clock_offset_ns=clock.offset_ns, truth_split=truth_split, run_id=run_id) as emu:
        link = LockstepLink(master_end, emulator_end, emu)
        try:
            yield link
        finally:
            link.shutdown()


def run_lockstep(observed: Config, emulated: Config, transport: Transport = Transport.LINK) -> LockstepResult:
    """One lockstep run: the observers and controller configured by ``observed``, the rig by ``emulated``.

    The two differ only in ``plant`` (a model mismatch); the emulator takes its rate from ``observed``.
    """
    truth = TruthRecords()
    cycles = CycleRecords(observed.observer.run)
    t0 = time.perf_counter()
    result = session_in_process(observed, emulated, None, {}, log=cycles, truth=truth, transport=transport)
    wall = time.perf_counter() - t0
    names = observed.observer.run
    s = score_blocks(cycles.blocks(), names, SETTLE, truth.theta_l())
    # against the encoder: the loop's own running errors, as hil run's summary (bit for bit the same figure)
    return LockstepResult(result.reason, result.message, result.stats.cycles,
                          {n: result.stats.vs_encoder[n].rmse for n in names},
                          {n: s.vs_truth[n].rmse for n in names}, wall, result.stats.held_over,
                          result.stats.late, result.warnings)
