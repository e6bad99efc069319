"""The fixed-rate HIL loop: one drivers transaction, the estimation pipeline, PID, safety checks, RPDO.

Absolute deadlines on the monotonic clock (t_k = t_0 + k·Δt): a late cycle is counted and logged, and the schedule
never drifts. In lockstep the emulator advances exactly one period per SYNC and the loop does not wait at all.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from drivers.cycle import AxisSample
from drivers.master import CycleSample, Master
from hil.config import Config
from hil.log.runlog import EventKind, NullLog, RunLog
from hil.run.controller import Pid
from hil.run.metrics import ErrorStats
from hil.run.pipeline import EstimationPipeline, make_lowpass
from hil.run.trajectory import Trajectory
from hil.timing import wait_until
from observer.discrete import Observer
from observer.errors import HilError


class StopReason(enum.IntEnum):
    """Why the loop ended; anything but COMPLETED is a safe stop."""

    COMPLETED = 0
    SIGINT = 1
    SIGTERM = 2
    DRIVE_FAULT = 3
    TPDO_LOST = 4
    FOLLOWING_ERROR = 5
    BUS_ERROR = 6
    LOG_ERROR = 7
    DRIVE_LOST = 8  # a drive's heartbeat stopped (or the emulator process died)




class SafeStop(HilError):
    """Raised inside a cycle to end the run through the safe stop."""

    def __init__(self, reason: StopReason, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass
class LoopStats:
    """Per-cycle timing (ns) and estimation error statistics of one run."""

    cycles: int = 0
    missed: int = 0
    held_over: int = 0
    late: int = 0  # TPDOs that came after their window (discarded)
    duplicate: int = 0
    wrong_dlc: int = 0
    unknown: int = 0  # frames from nodes that are not ours
    late_ns: list[int] = field(default_factory=list)
    compute_ns: list[int] = field(default_factory=list)
    vs_encoder: dict[str, ErrorStats] = field(default_factory=dict)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.late_ns, dtype=np.int64), np.asarray(self.compute_ns, dtype=np.int64)


class HilLoop:
    """Runs the cycle at ``cfg.loop.rate`` until ``duration`` or a safe stop.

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
                 progress: Callable[[float, int, int], None] | None = None) -> None:
        self.cfg = cfg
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
        """Run ``duration`` seconds of cycles. Raises :class:`SafeStop` (or a DriveError) on a fault."""
        cfg = self.cfg
        period_ns = round(1e9 * self.dt)
        n_cycles = round(duration * cfg.loop.rate)
        wait = cfg.loop.wait
        margin_ns = round(cfg.loop.spin_margin * 1e9)
        holdover = cfg.safety.tpdo_holdover
        following = cfg.safety.following_error
        sm = self.master.scale_motor
        names = [n for n, _ in self.observers]
        pipeline = EstimationPipeline([o for _, o in self.observers], sm, self.master.scale_load, self.dt,
                                      make_lowpass(cfg))
        stats = self.stats
        vs_enc = [stats.vs_encoder[n] for n in names]
        settle_k = round(self.settle * cfg.loop.rate)
        hold_m, hold_l = _HoldOver("motor", holdover), _HoldOver("load", holdover)
        log_cycle = self.log.cycle
        progress = self.progress
        progress_every = max(1, round(cfg.loop.rate))
        clock = time.monotonic_ns
        t0 = clock() + period_ns
        for k in range(n_cycles):
            deadline = t0 + k * period_ns
            woke = clock() if self.lockstep else wait_until(deadline, wait, margin_ns)
            late = 0 if self.lockstep else woke - deadline
            if late > period_ns:
                stats.missed += 1
                self.log.event(woke, EventKind.OVERRUN, f"cycle {k} woke {late / 1e3:.0f} us late")
            if progress is not None and k % progress_every == 0:
                progress(k * self.dt, k, stats.missed)
            reason = self.stop_requested()
            if reason is not None:
                return reason
            if self.log.failed:
                raise SafeStop(StopReason.LOG_ERROR, f"log writer failed: {self.log.failed}")

            sample: CycleSample = self.master.sync_collect()
            got = clock()  # compute time runs from here: waiting for the drives is not computation
            m, ld = sample.motor, sample.load
            if (sample.late_count != stats.late or sample.duplicate_count != stats.duplicate
                    or sample.wrong_dlc_count != stats.wrong_dlc or sample.unknown_count != stats.unknown):
                self._anomaly(sample, k)
            if m.missing:
                stats.held_over += 1
                held_m = hold_m.held(k, got, self.log)
            else:
                held_m = hold_m.fresh(m)
            if ld.missing:
                stats.held_over += 1
                held_l = hold_l.held(k, got, self.log)
            else:
                held_l = hold_l.fresh(ld)
            if held_m is None or held_l is None:
                # The drives' first answers are still on the way (the first period after bring-up is the
                # slowest): no sample, no estimate, no cycle record; hold the rig at zero torque.
                self.master.command(0.0, 0.0)
                pipeline.commanded(0.0)
                continue
            m, ld = held_m, held_l

            t = k * self.dt
            theta_m, theta_l, acc_l, _tau_used, estimates = pipeline.estimate(m.position, ld.position)

            ref = self.reference.value(t)
            if abs(ref - theta_m) > following:
                raise SafeStop(StopReason.FOLLOWING_ERROR,
                               f"following error {ref - theta_m:+.4f} rad exceeds {following:.4f} rad at t={t:.3f} s")
            tau = self.pid.update(ref, theta_m)
            pm, _pl = self.master.command(tau, self.load_torque.value(t))
            tau_sent = sm.permille_to_torque(pm)
            pipeline.commanded(tau_sent)

            compute = clock() - got
            stats.late_ns.append(late)
            stats.compute_ns.append(compute)
            stats.cycles += 1
            if k >= settle_k:
                for e, st in zip(estimates, vs_enc, strict=True):
                    st.add(e.theta_l - theta_l)
            log_cycle(sample.sync_time_ns, (k, t, m.position, ld.position, theta_m, theta_l, acc_l, ref, tau_sent,
                                            sm.permille_to_torque(m.torque_permille)), estimates, late, compute)
        return StopReason.COMPLETED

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


class _HoldOver:
    """A missing TPDO is replaced by the axis' last sample for at most ``limit`` cycles in a row, then a safe stop."""

    __slots__ = ("last", "limit", "name", "run")

    def __init__(self, name: str, limit: int) -> None:
        self.name = name
        self.limit = limit
        self.run = 0
        self.last: AxisSample | None = None

    def fresh(self, sample: AxisSample) -> AxisSample:
        self.run = 0
        self.last = sample
        return sample

    def held(self, k: int, t_ns: int, log: RunLog | NullLog) -> AxisSample | None:
        """The sample to use instead, or None while no TPDO has come yet (the loop then commands zero torque)."""
        self.run += 1
        if self.run > self.limit:
            raise SafeStop(StopReason.TPDO_LOST,
                           f"{self.name} TPDO missing for {self.run} cycles (hold-over {self.limit})")
        if self.last is None:
            log.event(t_ns, EventKind.STATE, f"cycle {k}: waiting for the first {self.name} TPDO ({self.run}/{self.limit})")
            return None
        log.event(t_ns, EventKind.FAULT, f"cycle {k}: {self.name} TPDO missing, held over ({self.run}/{self.limit})")
        return self.last

