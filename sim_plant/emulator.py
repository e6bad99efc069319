"""The emulated rig on the bus: two CiA 402 drive nodes around one :class:`~sim_plant.plant.Plant`, and the
accelerometer on its link when the configuration has one (:mod:`sim_plant.sensor`).

Per SYNC k, in this order: bring the plant to the SYNC's instant t_k with the torques active since SYNC k−1; sample
both encoders (and the accelerometer's low-pass) and send the TPDOs; then activate the RPDO commands received since
SYNC k−1 for [t_k, t_{k+1}), log the truth, and integrate the next period ahead (:meth:`Emulator._look_ahead`).
The motor drive measures (θm, ωm) and drives τm; the load drive measures (θl, ωl) and drives τl on the link.

The instants (wall-clock mode): on a CAN bus every node sees a SYNC within a bit time of its transmission, and a
CiA 402 drive samples when it sees it. The emulator therefore keeps the bus's time, not its own: t_k is the
SYNC's bus timestamp (python-can ``Message.timestamp``) — on ``udp_multicast`` the kernel's receive stamp of the
datagram, taken as the sender's ``sendto`` loops it back, and the same for every socket of the group (the master's
echo of its own SYNC carries the very same value); on ``virtual`` the sender's clock at ``send``; on SocketCAN
the kernel's. So the truth is sampled where the master's estimation puts its samples, whatever UDP's delivery
jitter and this process's scheduling, and h_k = t_k − t_{k−1} is the same float on both sides. In lockstep
t_k = kΔt exactly. A drive acting ``sample_latency`` after the SYNC (both sampling and applying its RPDO) shifts
every instant by that constant; the intervals, hence the plant, are the same.

The answers keep the bus's time too: a drive is hardware and answers every SYNC within its cycle, however late this
machine runs the emulator's process. Each TPDO carries the instant it would have been on the wire,
``emulator.reply_time`` after its SYNC (:class:`drivers.bus.UdpWireBus` stamps it so when it went out later). A
master judges an answer by its stamp, so an answer sent late after a stall that stopped this process and the
master alike is taken as it would be on a rig, and one sent after a later SYNC is stamped before that SYNC's echo
and counted late, never taken for that SYNC's sample.

:meth:`Emulator.serve` is a deadline loop on ``bus.recv(timeout)``: it wakes for the next frame, the next
heartbeat or delayed TPDO, and at least every ``STOP_CHECK`` seconds for the ``stop`` event (no polling of the
bus, no threads: the truth log is written by a process of its own, :mod:`hil.log.truthproc`). It may run in a
thread of its own for in-process tests.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Self

import can
import numpy as np

from drivers.codec import Frame, FunctionCode
from drivers.errors import BusError
from drivers.od import DriveProfile, EmulatorClock
from drivers.units import AxisScale
from hil.config import Config, EmulatorMode, emulated_plant
from hil.config.faults import FaultSpec
from hil.log.truth import TruthLog, TruthSink
from hil.timing import RunClock
from observer.errors import ConfigError
from sim_plant.accel_model import AccelerometerModel
from sim_plant.drive import DriveNode
from sim_plant.encoder import Encoder
from sim_plant.faults import BusFaults, NodeFaults, Outgoing
from sim_plant.plant import Plant, PlantError, PlantSnapshot, Tolerance
from sim_plant.sensor import AccelerometerNode

STOP_CHECK = 0.05  # s: longest sleep in serve(), so a stop event is seen promptly
# Without SYNC the plant does not advance, so a SYNC-counting RPDO watchdog would never fire once the master is
# gone. The emulator therefore also watches for silence on its own (wall) clock: after this long without a SYNC
# while a drive is enabled, it lets the watchdog expire in plant time — watchdog_cycles periods with the last
# torque held, then zero (see :meth:`Emulator.expire_watchdog`). Lockstep tolerates long stalls of a loaded
# master (the plant waits for it by design); wall-clock mode uses the configured periods, with a floor for the
# scheduling outliers of this VM (REFERENCE.md §4: ~6 ms; 100s of ms under load). The silent gap itself is
# not integrated: the plant advances only the watchdog periods, and a later SYNC measures from the expiry.
SILENCE_LOCKSTEP = 1.0  # s
# Wall-clock: the look-ahead stops this share of a period short of the next nominal SYNC, so that a SYNC a little
# early (after a late one) still finds the plant behind it and the reply path integrates only the short rest.
LOOK_AHEAD_SHORT = 0.1
SILENCE_WALL_CLOCK_FLOOR = 0.1  # s: above the stalls of a loaded 2-core VM, so a 60 s bench never trips it


_SYNC_ID = int(FunctionCode.SYNC)
_TPDO_FUNCTIONS = frozenset(int(f) for f in (FunctionCode.TPDO1, FunctionCode.TPDO2, FunctionCode.TPDO3,
                                              FunctionCode.TPDO4))


def _is_tpdo(frame: Frame) -> bool:
    """A TPDO (1-4) of any node: COB-ID 0x180/0x280/0x380/0x480 + node."""
    return frame.arbitration_id & 0x780 in _TPDO_FUNCTIONS


class Emulator:
    """The two-drive rig. Context manager; :meth:`close` is idempotent and leaves the truth log readable.

    Parameters
    ----------
    cfg : Config
        Plant, encoder, drives, loop rate, emulator section (mode, faults, seed).
    bus : can.BusABC
        Owned by the caller (not closed here).
    mode : EmulatorMode, optional
        Overrides ``cfg.emulator.mode``.
    truth_log : Path, optional
        MCAP file for the truth log.
    faults : sequence of FaultSpec
        Injected in addition to ``cfg.emulator.faults``.
    rate : float, optional
        SYNC rate [Hz] for lockstep, overriding ``cfg.loop.rate``.
    profile : DriveProfile, optional
        The drives' dictionary and behaviour (:mod:`sim_plant.quirks`), overriding ``cfg.emulator.drive_profile``.
    clock_offset_ns : int, optional
        The run's clock (:class:`hil.timing.RunClock`): the truth log's ``log_time`` is the monotonic time of each
        SYNC plus this. Default: a clock started now (``hil run`` passes its own, so that both logs share one).
    truth_sink : TruthSink, optional
        Takes the truth records instead of a file (``hil study`` runs the emulator in process and scores from memory).
    truth_split : int
        SYNCs per part of a split truth log (0: one file); ``run_id`` goes into every part.
    """

    def __init__(self, cfg: Config, bus: can.BusABC, *, mode: EmulatorMode | None = None,
                 truth_log: Path | None = None, faults: Sequence[FaultSpec] = (), rate: float | None = None,
                 profile: DriveProfile | None = None, clock_offset_ns: int | None = None,
                 truth_sink: TruthSink | None = None, truth_split: int = 0, run_id: str = "") -> None:
        self.cfg = cfg
        self.bus = bus
        self.mode = cfg.emulator.mode if mode is None else mode
        rate = cfg.loop.rate if rate is None else rate
        if not rate > 0:
            raise ConfigError(f"emulator rate must be > 0 Hz, got {rate!r}")
        self.period_ns = round(1e9 / rate)
        specs = cfg.emulator.faults + tuple(faults)
        acc = cfg.sensors.accelerometer
        ids = (cfg.drives.motor.node_id, cfg.drives.load.node_id, *(() if acc is None else (acc.node_id,)))
        for s in specs:
            if not s.on_bus and s.node not in ids:
                raise ConfigError(f"fault {s.text!r}: node {s.node} is not on the bus (nodes "
                                  f"{', '.join(map(str, ids))})")
        seeds = np.random.SeedSequence(cfg.emulator.seed).spawn(7)  # child i does not depend on the count
        profile = cfg.emulator.drive_profile if profile is None else profile
        self.drives: list[DriveNode] = []
        for i, dcfg in enumerate((cfg.drives.motor, cfg.drives.load)):
            scale = AxisScale.of_drive(cfg.encoder.resolution, dcfg)
            encoder = Encoder(scale, cfg.encoder.noise, np.random.default_rng(seeds[2 * i]))
            node_faults = NodeFaults([s for s in specs if s.node == dcfg.node_id],
                                     np.random.default_rng(seeds[2 * i + 1]))
            self.drives.append(DriveNode(dcfg, cfg.encoder.resolution, encoder, cfg.drives.watchdog_cycles,
                                         node_faults, profile,
                                         EmulatorClock.LOCKSTEP if self.mode is EmulatorMode.LOCKSTEP
                                         else EmulatorClock.WALL_CLOCK))
        self.motor, self.load = self.drives
        self.bus_faults = BusFaults(specs)  # the master's controller's error frames (tx_full is the master's seam)
        # The accelerometer (sim_plant.sensor): its low-pass is integrated with the plant, its noise seeded here.
        self.sensor: AccelerometerNode | None = None
        if acc is not None:
            self.sensor = AccelerometerNode(acc.node_id, AccelerometerModel(acc, np.random.default_rng(seeds[4])),
                                            NodeFaults([s for s in specs if s.node == acc.node_id],
                                                       np.random.default_rng(seeds[5])))
        self.nodes: list[DriveNode | AccelerometerNode] = [*self.drives, *(() if self.sensor is None
                                                                           else (self.sensor,))]
        # The same tolerances in both modes (compiled RODAS4: p99 ≈ 4 µs a period), so that the truth of a
        # wall-clock run is as exact as that of a lockstep one.
        # emulator.torque_noise: a drive's current loop does not apply exactly what it was told (child 6 of the seed)
        self._torque_noise = cfg.emulator.torque_noise
        self._noise_rng = np.random.default_rng(seeds[6])
        self.plant = Plant(emulated_plant(cfg), tolerance=Tolerance(),
                           sensor_time_constant=None if acc is None else acc.time_constant)
        # plant time [ns] at the last SYNC, plus the drives' latency (drives.sample_latency: they act that late)
        self.t_ns = round(cfg.drives.sample_latency * 1e9)
        self._ahead: tuple[PlantSnapshot, float] | None = None
        self._ahead_s = (self.period_ns * 1e-9 if self.mode is EmulatorMode.LOCKSTEP
                         else round(self.period_ns * (1.0 - LOOK_AHEAD_SHORT)) * 1e-9)
        self._instant: float | None = None  # wall-clock: bus time [s] of the last SYNC; None: none since start/expiry
        self._stamped = True  # the instants are bus timestamps (else the times the SYNCs were handled)
        self._base: tuple[float, int] = (0.0, 0)  # (bus time [s], t_ns) that t_ns is counted from
        self._sync_state = self.plant.state
        self.syncs = 0
        self.tau = (0.0, 0.0)  # (τm, τl) over the current SYNC interval [N m]
        self._last_sync_ns: int | None = None
        self._last_sync_wall_ns: int | None = None  # monotonic ns of the last SYNC (or watchdog expiry)
        silence = (SILENCE_LOCKSTEP if self.mode is EmulatorMode.LOCKSTEP
                   else max(SILENCE_WALL_CLOCK_FLOOR, cfg.drives.watchdog_cycles * self.period_ns * 1e-9))
        self.silence_ns = round(silence * 1e9)
        self.watchdog_expiries = 0
        self._reply_s = cfg.emulator.reply_time
        self._delayed: list[tuple[int, int, Frame]] = []
        self._seq = 0
        self._started = False
        self._closed = False
        offset = RunClock.start().offset_ns if clock_offset_ns is None else clock_offset_ns
        if truth_log is not None and truth_sink is not None:
            raise ConfigError("emulator: a truth log file or a truth sink, not both")
        self.truth: TruthSink | None = (TruthLog(truth_log, offset, split_cycles=truth_split, run_id=run_id,
                                                        lossless=self.mode is EmulatorMode.LOCKSTEP)
                                        if truth_log is not None else truth_sink)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop logging (drains and finishes the truth log). Idempotent; the bus stays open."""
        if self._closed:
            return
        self._closed = True
        self._delayed.clear()
        if self.truth is not None:
            self.truth.close()

    # ---- sending -----------------------------------------------------------------------------------------

    def _send(self, frame: Frame, wire: float = 0.0) -> None:
        """Send ``frame``; ``wire`` [s, the bus clock] is the instant it is on the emulated wire at the latest
        (:class:`drivers.bus.UdpWireBus`; 0: when it is sent)."""
        msg = can.Message(timestamp=wire, arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise BusError(f"emulator: cannot send 0x{frame.arbitration_id:03X}: {exc}") from exc

    def _send_error(self, frame: Frame) -> None:
        """An error frame, as the master's controller would report it (``Message.is_error_frame``)."""
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False,
                          is_error_frame=True)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            raise BusError(f"emulator: cannot send an error frame: {exc}") from exc

    def _send_later(self, frame: Frame, due_ns: int) -> None:
        self._seq += 1
        heapq.heappush(self._delayed, (due_ns, self._seq, frame))

    def flush(self, now_ns: int) -> None:
        """Send the delayed frames and heartbeats that are due at ``now_ns``."""
        while self._delayed and self._delayed[0][0] <= now_ns:
            self._send(heapq.heappop(self._delayed)[2])
        for node in self.nodes:
            for frame in node.poll(now_ns):
                self._send(frame)

    def next_deadline_ns(self) -> int | None:
        deadlines = [d for d in (node.next_deadline_ns() for node in self.nodes) if d is not None]
        if self._delayed:
            deadlines.append(self._delayed[0][0])
        return min(deadlines, default=None)

    # ---- frames ------------------------------------------------------------------------------------------

    def start(self, now_ns: int) -> None:
        """Power on both drives: boot-up messages, pre-operational. Called by the first serve()/handle()."""
        if self._started:
            return
        self._started = True
        self._last_sync_ns = now_ns
        for node in self.nodes:
            for frame in node.power_on(now_ns):
                self._send(frame)

    def handle(self, msg: can.Message, now_ns: int) -> None:
        """Process one received frame at monotonic time ``now_ns`` (deterministic in lockstep)."""
        if not self._started:
            self.start(now_ns)
        if self._closed or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return
        aid = msg.arbitration_id
        if aid == _SYNC_ID:
            self._sync(now_ns, msg.timestamp)
            return
        data = bytes(msg.data)
        for node in self.nodes:
            for frame in node.handle(aid, data, now_ns):
                self._send(frame)

    def _sync(self, now_ns: int, stamp: float) -> None:
        t_prev_ns = self.t_ns
        self._last_sync_ns = now_ns
        self._last_sync_wall_ns = now_ns
        if self.mode is EmulatorMode.LOCKSTEP:
            self._advance_by(self.period_ns * 1e-9)
            self.t_ns += self.period_ns
        else:
            self._to_instant(stamp if stamp > 0.0 else now_ns * 1e-9, stamp > 0.0)
        self.syncs += 1
        t = self.t_ns * 1e-9
        dt_s = (self.t_ns - t_prev_ns) * 1e-9  # since the last SYNC: the accelerometer's noise process steps by it
        th_l, w_l, th_m, w_m = self._sync_state = self.plant.state
        motor, load = self.motor, self.load
        # The reply path: the drives' TPDOs out first, then the accelerometer's (its sample is computed after the
        # drives' are on the wire), everything else after them. On the clock each answer is on the wire
        # emulator.reply_time after its SYNC's stamp at the latest, however late this process sends it.
        wire = stamp + self._reply_s if self.mode is EmulatorMode.WALL_CLOCK and stamp > 0.0 else 0.0
        if self.bus_faults.pending:  # ahead of the answers: the master sees them in this SYNC's window
            for frame in self.bus_faults.frames(t):
                self._send_error(frame)
        self._reply(motor.sample(th_m, w_m, t, now_ns) + load.sample(th_l, w_l, t, now_ns), now_ns, wire)
        if self.sensor is not None:
            self._reply(self.sensor.sync(self.plant.filtered_acceleration, t,
                                         dt_s if dt_s > 0.0 else self.period_ns * 1e-9, now_ns), now_ns, wire)
        if activated := motor.activate() + load.activate():
            self._reply(activated, now_ns)
        # the truth's ω̇l at t_k: with the load torque of the interval just ended
        alpha_l = self.plant.link_acceleration(self.tau[1]) if self.truth is not None else 0.0
        self.tau = (motor.torque, load.torque)
        if self._torque_noise > 0.0:
            n_m, n_l = self._noise_rng.normal(0.0, self._torque_noise, 2)
            self.tau = (self.tau[0] + n_m if motor.applying_torque else self.tau[0],
                        self.tau[1] + n_l if load.applying_torque else self.tau[1])
        if self.truth is not None:
            self.truth.write(self.t_ns, now_ns, (t, th_l, w_l, th_m, w_m, self.tau[0], self.tau[1], alpha_l))
        self._look_ahead()

    def _reply(self, outs: list[Outgoing], now_ns: int, wire: float = 0.0) -> None:
        """Send ``outs``: a TPDO on the wire by ``wire`` [s, the bus clock; 0: when sent]; a delayed one (a fault)
        ``delay_ns`` later, stamped when it goes out (it is late on a real bus too)."""
        for out in outs:
            if out.delay_ns > 0:
                self._send_later(out.frame, now_ns + out.delay_ns)
            else:
                self._send(out.frame, wire if wire and _is_tpdo(out.frame) else 0.0)  # lockstep: no test

    @property
    def state(self) -> tuple[float, float, float, float]:
        """The plant state (θl, ωl, θm, ωm) at the last SYNC — what the TPDOs reported; the plant itself is
        already integrated towards the next one (see :meth:`_look_ahead`)."""
        return self._sync_state

    def _advance(self, dt: float, continues: bool = False) -> None:
        try:
            self.plant.advance(dt, self.tau[0], self.tau[1], continues)
        except PlantError:
            raise
        except ArithmeticError as exc:  # e.g. an overflow in the model at a runaway speed
            raise PlantError(f"plant advance at t={self.t_ns * 1e-9:.6f} s failed: {exc!r} "
                             f"(state {self.plant.state}, torques {self.tau})") from exc

    def _look_ahead(self) -> None:
        """Integrate the period that has just begun right away, with the torques now in force.

        The torques of [t_k, t_k+1) are fixed at SYNC k (an RPDO received later acts from SYNC k+1), so most of the
        way to SYNC k+1 can be computed while the master works, and the TPDOs of SYNC k+1 then wait for little
        plant work (:meth:`_advance_by`). Lockstep integrates the whole period (Δt); wall-clock stops
        ``LOOK_AHEAD_SHORT`` of a period short, since the next SYNC's instant is not known yet.
        """
        self._ahead = (self.plant.snapshot(), self._ahead_s)
        self._advance(self._ahead_s)

    def _advance_by(self, h: float) -> None:
        """Bring the plant to ``h`` [s] after the previous SYNC, using the look-ahead of that SYNC.

        After the look-ahead the plant stands ``length`` past the previous SYNC: the rest h − length is integrated
        now; a SYNC earlier than that (rest < 0) takes the plant back to the previous SYNC and integrates h in
        full. In lockstep h = length: nothing is left to do (the same computation as integrating at the SYNC).
        """
        ahead, self._ahead = self._ahead, None
        if ahead is None:
            if h > 0.0:
                self._advance(h)
            return
        snap, length = ahead
        rest = h - length
        if rest > 0.0:
            self._advance(rest, continues=True)  # the look-ahead's torques: no step at its start
        elif rest < 0.0:
            self.plant.restore(snap)
            if h > 0.0:
                self._advance(h)

    def _to_instant(self, instant: float, stamped: bool) -> None:
        """Wall-clock: bring the plant to the SYNC at bus time ``instant`` [s] (h = instant − previous instant, a
        difference of two bus timestamps, exact in float64), and count plant time from it without drift.

        Without a bus timestamp (``stamped`` False) the time the frame was handled stands in; the two clocks are
        never mixed in one interval (a switch starts the count anew, as after a watchdog expiry).
        """
        last = self._instant if stamped == self._stamped else None
        self._instant = instant
        self._stamped = stamped
        if last is None or not instant > last:
            # the first SYNC, the first after a watchdog expiry or a switch of clocks, or a clock stepped back:
            # the plant's time goes on from here, after the look-ahead it has integrated already
            if self._ahead is not None:
                self.t_ns += round(self._ahead[1] * 1e9)
                self._ahead = None
            self._base = (instant, self.t_ns)
            return
        self._advance_by(instant - last)
        base_s, base_ns = self._base
        self.t_ns = base_ns + round((instant - base_s) * 1e9)

    def drain(self) -> None:
        """Handle every frame already received (without waiting): called once the serve loop has stopped."""
        while not self._closed and (msg := self.bus.recv(timeout=0.0)) is not None:
            self.handle(msg, time.monotonic_ns())

    def expire_watchdog(self, now_ns: int) -> bool:
        """The master went silent with a drive enabled: run SYNC-less periods until no drive applies torque.

        Each period advances the plant by 1/rate with the torques in force (as the real rig would move on) and
        counts on each drive's RPDO watchdog (:meth:`DriveNode.tick_without_sync`); the truth log gets one
        record per period, so it shows the torque held for ``watchdog_cycles`` periods, then zero. Returns
        whether anything was done.
        """
        if self._closed or not any(d.applying_torque for d in self.drives):
            return False
        self.watchdog_expiries += 1
        for _ in range(self.cfg.drives.watchdog_cycles + 1):
            if not any(d.applying_torque for d in self.drives) and self.tau == (0.0, 0.0):
                break
            self._advance_by(self.period_ns * 1e-9)
            self.t_ns += self.period_ns
            for drive in self.drives:
                for frame in drive.tick_without_sync():
                    self._send(frame)
            alpha_l = self.plant.link_acceleration(self.tau[1])
            self.tau = (self.motor.torque, self.load.torque)
            if self.truth is not None:
                th_l, w_l, th_m, w_m = self.plant.state
                self.truth.write(self.t_ns, now_ns, (self.t_ns * 1e-9, th_l, w_l, th_m, w_m, *self.tau, alpha_l))
        self._last_sync_wall_ns = now_ns
        self._instant = None  # the next SYNC (if any) starts the plant's time anew from the expiry
        self._last_sync_ns = now_ns
        return True

    def _check_silence(self, now_ns: int) -> None:
        last = self._last_sync_wall_ns
        if last is not None and now_ns - last >= self.silence_ns:
            self.expire_watchdog(now_ns)

    # ---- the loop ----------------------------------------------------------------------------------------

    def serve(self, stop: threading.Event | None = None, duration: float | None = None) -> None:
        """Run the bus loop until ``stop`` is set or ``duration`` [s] of wall-clock time has passed."""
        now = time.monotonic_ns()
        self.start(now)
        end = None if duration is None else now + round(duration * 1e9)
        while not (self._closed or (stop is not None and stop.is_set())):
            now = time.monotonic_ns()
            if end is not None and now >= end:
                break
            self.flush(now)
            self._check_silence(now)
            wake = now + round(STOP_CHECK * 1e9)
            for deadline in (self.next_deadline_ns(), end):
                if deadline is not None:
                    wake = min(wake, deadline)
            try:
                msg = self.bus.recv(timeout=max(0.0, (wake - now) * 1e-9))
            except can.CanError as exc:
                raise BusError(f"emulator: receive failed: {exc}") from exc
            if msg is not None:
                self.handle(msg, time.monotonic_ns())
