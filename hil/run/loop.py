"""The fixed-rate HIL loop: one drivers transaction, the estimation pipeline, PID, safety checks, RPDO.

Absolute deadlines on the monotonic clock (t_k = t_0 + k·Δt): a late cycle is counted and logged, and the schedule
does not drift. It moves on only after a SYNC that went out more than half a period late
(``RESCHEDULE_AFTER``): the next deadline is then one period after that SYNC, t_0 ← t_SYNC,k − k·Δt. A SYNC
producer keeps the communication cycle period (CiA 301, 0x1006), which the drives synchronise to; catching up on
the old schedule would send the missed periods' SYNCs back to back instead (seen here: after a 50 ms stall, SYNCs
0.5–2.6 ms apart for 1.7 s). The reference is taken at k·Δt, so it does not jump either: it resumes where the stall
left it. In lockstep the emulator advances exactly one period per SYNC and the loop does not wait at all.

Sample instants (:class:`SampleClock`): the drives sample when the SYNC is on the wire, so the estimation runs on
the SYNC's wire time (the bus timestamp of its echo, ``CycleSample.sync_wire``), not on the deadline: h_k is the
difference of two wire times — exactly Δt in lockstep. A missing or late TPDO is a gap for the estimation
(:class:`hil.run.pipeline.Gap`): the observers bridge it; the PID holds the axis' last position, for at most
``safety.tpdo_holdover`` (a time, checked in whole periods: :func:`tolerated_age_ns`), then a safe stop.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from drivers.cycle import AxisSample
from drivers.master import CycleSample, Master
from drivers.monitor import Note, NoteLevel
from drivers.sensor import SensorSample
from hil.config import Config
from hil.log.runlog import EventKind, NullLog, RunLog
from hil.run.accelerometer import make_sensor_input
from hil.run.controller import Envelope, Pid
from hil.run.metrics import ErrorStats, LatencyHistogram
from hil.run.pipeline import EstimationPipeline, Gap, make_lowpass
from hil.run.reasons import StopReason
from hil.run.trajectory import Trajectory
from hil.timing import wait_until
from observer.discrete import Estimate, Observer
from observer.errors import HilError

S = TypeVar("S", AxisSample, SensorSample)

# of a period: a SYNC sent later than this after its deadline moves the schedule on (module docstring)
RESCHEDULE_AFTER = 0.5


class SafeStop(HilError):
    """Raised inside a cycle to end the run through the safe stop."""

    def __init__(self, reason: StopReason, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class LoopStats:
    """Running accumulators of one run: counts, timing histograms (ns), errors against the encoder.

    Fixed size: nothing here grows with the number of cycles (the summary at the end is built from it).
    """

    cycles: int = 0
    missed: int = 0
    held_over: int = 0
    late: int = 0  # TPDOs that came after their window (discarded)
    duplicate: int = 0
    wrong_dlc: int = 0
    unknown: int = 0  # frames from nodes that are not ours
    at_limit: int = 0  # cycles whose torque command sat at the controller's limit (a demo that chatters there)
    lateness: LatencyHistogram = field(default_factory=LatencyHistogram)  # wake lateness [ns]
    compute: LatencyHistogram = field(default_factory=LatencyHistogram)  # compute time [ns]
    vs_encoder: dict[str, ErrorStats] = field(default_factory=dict)  # in the order of the loop's estimates
    bus: dict[str, int] = field(default_factory=dict)  # the bus's health at the end (drivers.monitor.BusHealth)

    def record(self, late_ns: int, compute_ns: int, estimates: Sequence[Estimate] | None, theta_l: float) -> None:
        """One cycle's bookkeeping (all of it, in the loop): timing, and with ``estimates`` (the cycle is scored)
        each observer's error θ̂l − θl against the load encoder."""
        self.lateness.record(late_ns)
        self.compute.record(compute_ns)
        self.cycles += 1
        if estimates is not None:
            for e, st in zip(estimates, self.vs_encoder.values(), strict=True):
                st.add(e.theta_l - theta_l)


# The /hil/cycle fields the loop adds to the run log's (RunLog extra_fields), in this order.
TIMING_FIELDS = ("sync_wire", "wire_late_us", "h", "gap")


class SampleClock:
    """h_k = t_k − t_{k−1} of the cycles' sample instants, t_k the SYNC's wire time (plus the drives' constant
    latency, which cancels).

    Lockstep: Δt exactly. Wall-clock: the difference of the two SYNCs' echo timestamps (bus clock, exact in
    float64); a cycle without an echo takes the interval of the master's send times instead, and the next one too
    (its predecessor has no wire time).
    """

    __slots__ = ("_dt", "_lockstep", "_prev_ns", "_prev_wire")

    def __init__(self, dt: float, lockstep: bool) -> None:
        self._dt = dt
        self._lockstep = lockstep
        self._prev_ns: int | None = None
        self._prev_wire = math.nan

    def interval(self, sample: CycleSample) -> float:
        """h [s] from the previous cycle's SYNC to this one's (Δt for the first)."""
        if self._lockstep:
            return self._dt
        wire, prev_wire = sample.sync_wire, self._prev_wire
        prev_ns, self._prev_ns, self._prev_wire = self._prev_ns, sample.sync_time_ns, wire
        if prev_ns is None:
            return self._dt
        if not (math.isnan(wire) or math.isnan(prev_wire)):
            return wire - prev_wire
        return (sample.sync_time_ns - prev_ns) * 1e-9


class HilLoop:
    """Runs the cycle at ``cfg.loop.rate`` until ``duration`` (``inf``: until a signal) or a safe stop.

    Parameters
    ----------
    cfg : Config
    master : Master
        Brought up, in operation enabled.
    observers : sequence of (name, Observer)
    pid, reference, load_torque
        The controller and its reference trajectory (rad) and the load torque profile (N m).
    log : RunLog
    lockstep : bool
        Do not wait for deadlines (the emulator advances one period per SYNC).
    stop_requested : callable
        Polled once per cycle; returns a StopReason (SIGINT/SIGTERM) or None.
    settle : float
        Errors are accumulated after this many seconds (the observers' slowest mode is ≈ 1 s).
    """

    def __init__(self, cfg: Config, master: Master, observers: Sequence[tuple[str, Observer]], pid: Pid,
                 reference: Trajectory, load_torque: Trajectory, log: RunLog | NullLog, *, lockstep: bool,
                 stop_requested: Callable[[], StopReason | None], settle: float = 1.0,
                 progress: Callable[[float, int, int], None] | None = None,
                 feedforward: Trajectory | None = None, envelope: Envelope | None = None) -> None:
        self.cfg = cfg
        self.feedforward = feedforward
        self.envelope = envelope
        self.master = master
        self.observers = tuple(observers)
        self.pid = pid
        self.reference = reference
        self.load_torque = load_torque
        self.log = log
        self.lockstep = lockstep
        self.stop_requested = stop_requested
        self.settle = settle
        self.progress = progress
        self.dt = 1.0 / cfg.loop.rate
        self.stats = LoopStats(vs_encoder={name: ErrorStats() for name, _ in observers})

    def run(self, duration: float) -> StopReason:
        """Run ``duration`` seconds of cycles (``math.inf``: until SIGINT/SIGTERM or a fault).

        Raises :class:`SafeStop` (or a DriveError) on a fault.
        """
        cfg = self.cfg
        period_ns = round(1e9 * self.dt)
        cycles = itertools.count() if math.isinf(duration) else range(round(duration * cfg.loop.rate))
        wait = cfg.loop.wait
        margin_ns = round(cfg.loop.spin_margin * 1e9)
        holdover_ns = round(cfg.safety.tpdo_holdover * 1e9)
        following = cfg.safety.following_error
        limit = self.pid.torque_limit
        sm = self.master.scale_motor
        names = [n for n, _ in self.observers]
        pipeline = EstimationPipeline([o for _, o in self.observers], sm, self.master.scale_load, self.dt,
                                      make_lowpass(cfg), make_sensor_input(cfg))
        stats = self.stats
        stats.vs_encoder = {n: stats.vs_encoder[n] for n in names}  # the order of the estimates
        settle_k = round(self.settle * cfg.loop.rate)
        hold_m = _AxisHoldOver("motor", holdover_ns, period_ns)
        hold_l = _AxisHoldOver("load", holdover_ns, period_ns)
        # the accelerometer (y₂ or not, its TPDO is supervised like a drive's once it is on the bus)
        hold_a = (_HoldOver[SensorSample]("accelerometer", holdover_ns, period_ns) if self.master.sensor is not None
                  else None)
        sensor_extra = make_sensor_input(cfg) is not None
        instants = SampleClock(self.dt, self.lockstep)
        log_cycle = self.log.cycle
        progress = self.progress
        progress_every = max(1, round(cfg.loop.rate))
        clock = time.monotonic_ns
        t0 = clock() + period_ns
        reschedule_ns = round(RESCHEDULE_AFTER * period_ns)
        record = stats.record
        ff = self.feedforward
        env = self.envelope
        start_m: float | None = None
        notes = self.master.notes
        for k in cycles:
            deadline = t0 + k * period_ns
            woke = clock() if self.lockstep else wait_until(deadline, wait, margin_ns)
            late = 0 if self.lockstep else woke - deadline
            if late > period_ns:
                stats.missed += 1
            if progress is not None and k % progress_every == 0:
                progress(k * self.dt, k, stats.missed)
            reason = self.stop_requested()
            if reason is not None:
                return reason
            if self.log.failed:
                raise SafeStop(StopReason.LOG_ERROR, f"log writer failed: {self.log.failed}")
            if self.log.disk_low:
                raise SafeStop(StopReason.DISK_FULL, self.log.disk_low)

            sample: CycleSample = self.master.sync_collect()
            got = clock()  # compute time runs from here: waiting for the drives is not computation
            if notes:
                log_notes(self.log, notes)
            if sample.sync_time_ns - deadline > reschedule_ns and not self.lockstep:
                t0 = sample.sync_time_ns - k * period_ns  # the next SYNC one period after this one, not at once
                self.log.event(got, EventKind.OVERRUN,
                               f"cycle {k}: SYNC sent {(sample.sync_time_ns - deadline) / 1e3:.0f} us late (woke "
                               f"{late / 1e3:.0f} us late); the schedule moves on from it")
            m, ld = sample.motor, sample.load
            h = instants.interval(sample)
            h_ns = period_ns if self.lockstep else round(h * 1e9)
            if (sample.late_count != stats.late or sample.duplicate_count != stats.duplicate
                    or sample.wrong_dlc_count != stats.wrong_dlc or sample.unknown_count != stats.unknown):
                self._anomaly(sample, k)
            gap = Gap.NONE
            if m.missing:
                stats.held_over += 1
                gap |= Gap.MOTOR
                held_m = hold_m.held(k, h_ns, got, self.log, self.master.tx_full_streak)
            else:
                held_m = hold_m.fresh(m, h_ns)
            if ld.missing:
                stats.held_over += 1
                gap |= Gap.LOAD
                held_l = hold_l.held(k, h_ns, got, self.log, self.master.tx_full_streak)
            else:
                held_l = hold_l.fresh(ld, h_ns)
            held_a: SensorSample | None = None
            if hold_a is not None and sample.sensor is not None:
                if sample.sensor.missing:
                    stats.held_over += 1
                    gap |= Gap.ACCEL
                    held_a = hold_a.held(k, h_ns, got, self.log, self.master.tx_full_streak)
                else:
                    held_a = hold_a.fresh(sample.sensor, h_ns)
            if held_m is None or held_l is None or (hold_a is not None and held_a is None):
                # The drives' first answers are still on the way (the first period after bring-up is the
                # slowest): no sample, no estimate, no cycle record; hold the rig at zero torque.
                self.master.command(0.0, 0.0)
                pipeline.commanded(0.0)
                continue
            m, ld = held_m, held_l

            t = k * self.dt
            counts_a = 0 if held_a is None else held_a.counts
            theta_m, theta_l, acc_l, _tau_used, estimates = pipeline.estimate(m.position, ld.position, h, gap,
                                                                              counts_a)

            ref = self.reference.value(t)
            # across a motor gap the PID gets the motor position extrapolated at its last velocity: a held one
            # reads as a stop, and the derivative term would kick the torque (kd·ω: 1.5 N m at 3 rad/s)
            theta_c = sm.counts_to_rad(hold_m.extrapolated()) if sample.motor.missing else theta_m
            if abs(ref - theta_c) > following:
                raise SafeStop(StopReason.FOLLOWING_ERROR,
                               f"following error {ref - theta_c:+.4f} rad exceeds {following:.4f} rad at t={t:.3f} s")
            tau = self.pid.update(ref, theta_c) if ff is None else self.pid.update(ref, theta_c, ff.value(t))
            if tau == limit or tau == -limit:
                stats.at_limit += 1
            if env is not None:
                start_m = theta_m if start_m is None else start_m
                self._check_envelope(env, theta_m - start_m, tau, t)
            pm, _pl = self.master.command(tau, self.load_torque.value(t))
            tau_sent = sm.permille_to_torque(pm)
            pipeline.commanded(tau_sent)

            compute = clock() - got
            # a held-over load position is no encoder sample: not scored
            record(late, compute, estimates if k >= settle_k and not sample.load.missing else None, theta_l)
            wire_late = sample.sync_wire_ns - (woke if self.lockstep else deadline)
            log_cycle(sample.sync_time_ns, (k, t, m.position, ld.position, theta_m, theta_l, acc_l, ref, tau_sent,
                                            sm.permille_to_torque(m.torque_permille)), estimates, late, compute,
                      (sample.sync_wire, wire_late * 1e-3, h, int(gap),
                       *((counts_a, pipeline.encoder_acc) if sensor_extra else ())))
        return StopReason.COMPLETED

    @staticmethod
    def _check_envelope(env: Envelope, moved: float, tau: float, t: float) -> None:
        if abs(moved) > env.window:
            raise SafeStop(StopReason.ENVELOPE, f"the motor moved {moved:+.4f} rad from its start, outside the "
                                                f"experiment's window of {env.window:g} rad, at t={t:.3f} s")
        if abs(tau) >= env.torque_limit:
            raise SafeStop(StopReason.ENVELOPE, f"the torque demand reached the experiment's limit of "
                                                f"{env.torque_limit:g} N m at t={t:.3f} s")

    def _anomaly(self, sample: CycleSample, k: int) -> None:
        """Count and log TPDOs that were late, duplicated, of a wrong DLC, or frames from unknown nodes."""
        st = self.stats
        new = (("late TPDO", sample.late_count - st.late), ("duplicate TPDO", sample.duplicate_count - st.duplicate),
               ("TPDO of wrong DLC", sample.wrong_dlc_count - st.wrong_dlc),
               ("frame from an unknown node", sample.unknown_count - st.unknown))
        st.late, st.duplicate = sample.late_count, sample.duplicate_count
        st.wrong_dlc, st.unknown = sample.wrong_dlc_count, sample.unknown_count
        text = ", ".join(f"{n} {what}" for what, n in new if n)
        self.log.event(sample.sync_time_ns, EventKind.FAULT, f"cycle {k}: ignored {text}")


_NOTE_KINDS = {NoteLevel.INFO: EventKind.INFO, NoteLevel.WARNING: EventKind.WARNING, NoteLevel.ERROR: EventKind.FAULT}


def log_notes(log: RunLog | NullLog, notes: list[Note]) -> None:
    """The master's notes (error frames, transmit retries, statusword bits) into ``/hil/events``; empties them."""
    for t_ns, level, text in notes:
        log.event(t_ns, _NOTE_KINDS[level], text)
    notes.clear()


def tolerated_age_ns(limit_ns: int, period_ns: int) -> int:
    r"""The age [ns] of a held sample past which the run stops: the hold-over in whole periods of the loop, and
    half a period for the jitter of the sample instants,

    .. math:: a_{max} = \lfloor L / T \rfloor\,T + T/2 .

    The age is counted on the real sample instants (a loop that is itself late counts its lateness), but the
    check runs once a cycle, so a hold-over resolves to a count of missing cycles: 5 ms at 1 kHz lets 5 cycles in a
    row go without a fresh TPDO and stops at the 6th. Compared with :math:`L` itself, 5 periods of 1 ms on
    jittered instants (5.00 ± 0.05 ms) stopped a run or not by a few µs of SYNC jitter.
    """
    return (limit_ns // period_ns) * period_ns + period_ns // 2


class _HoldOver(Generic[S]):
    """A missing TPDO is replaced by the node's last sample (for the log; the estimation sees a gap) while that
    sample is at most ``limit_ns`` old (in whole periods, :func:`tolerated_age_ns`); then a safe stop. The age
    counts the intervals h of the cycles since."""

    __slots__ = ("age_ns", "last", "limit_ns", "name", "tolerated_ns")

    def __init__(self, name: str, limit_ns: int, period_ns: int) -> None:
        self.name = name
        self.limit_ns = limit_ns
        self.tolerated_ns = tolerated_age_ns(limit_ns, period_ns)
        self.age_ns = 0
        self.last: S | None = None

    def fresh(self, sample: S, h_ns: int) -> S:
        self.age_ns = 0
        self.last = sample
        return sample

    def held(self, k: int, h_ns: int, t_ns: int, log: RunLog | NullLog, tx_full: int = 0) -> S | None:
        """The sample to use instead, or None while no TPDO has come yet (the loop then commands zero torque).

        ``tx_full``: cycles in a row whose SYNC or RPDOs the transmit queue refused (``Master.tx_full_streak``); a
        hold-over that runs out then names the queue, since a cycle whose SYNC never went out has no TPDO to lose."""
        self.age_ns += h_ns
        age, limit = f"{self.age_ns * 1e-6:.3g} ms", f"{self.limit_ns * 1e-6:.3g} ms"
        if self.age_ns > self.tolerated_ns:
            lost = f"{self.name} TPDO missing for {age} (hold-over {limit})"
            if tx_full:
                raise SafeStop(StopReason.TX_QUEUE_FULL, f"{lost}: the CAN transmit queue stayed full (ENOBUFS), "
                                                         f"SYNC or RPDOs not sent for the last {tx_full} cycles")
            raise SafeStop(StopReason.TPDO_LOST, lost)
        if self.last is None:
            log.event(t_ns, EventKind.STATE, f"cycle {k}: waiting for the first {self.name} TPDO ({age} of {limit})")
            return None
        log.event(t_ns, EventKind.HELD_OVER, f"cycle {k}: {self.name} TPDO missing, held over ({age} of {limit})")
        return self.last


class _AxisHoldOver(_HoldOver[AxisSample]):
    r""":class:`_HoldOver` of a drive; :meth:`extrapolated` is the position the controller takes across the gap, at
    the last measured velocity: :math:`p_k + v\,a` with :math:`v = (p_k - p_j)/(t_k - t_j)` over the last two samples
    and :math:`a` the age.
    """

    __slots__ = ("velocity",)

    def __init__(self, name: str, limit_ns: int, period_ns: int) -> None:
        super().__init__(name, limit_ns, period_ns)
        self.velocity = 0.0  # counts/ns between the last two samples

    def fresh(self, sample: AxisSample, h_ns: int) -> AxisSample:
        if self.last is not None:
            self.velocity = (sample.position - self.last.position) / (self.age_ns + h_ns)
        return super().fresh(sample, h_ns)

    def extrapolated(self) -> int:
        """The position [counts] now, from the last sample at the last velocity."""
        assert self.last is not None
        return self.last.position + round(self.velocity * self.age_ns)
