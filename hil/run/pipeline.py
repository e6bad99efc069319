"""The estimation path of one cycle — counts → rad → link acceleration → every observer — shared by the online
loop and by replay, so that replay with the recorded configuration is bit-identical to the run.

Sample instants: cycle k's encoders were sampled h_k after cycle k−1's (the SYNC's wire time, plus the drives'
constant latency; exactly Δt in lockstep). Every step is that long (:mod:`observer.discrete.implicit`), and the
acceleration is the second difference on those instants (:class:`hil.run.acceleration.SecondDifference`).

Torque timing (CiA 402 synchronous semantics): the command sent after SYNC j is applied from SYNC j+1 to j+2, so
the torque that acted over [t_{k−1}, t_k) — what the observers take at sample k — is the command of cycle k−2.
It is fed in every cycle, gaps included.

Gaps (:class:`Gap`): a missing or late TPDO is no sample, never a repeated value.

- Motor sample missing: the observers step without the correction (:meth:`Observer.predict`).
- Load sample missing: the acceleration of the interval is not known before the next load sample. The cycle's
  estimate is a prediction — the committed state carried over the gap with the last acceleration held (and θm where
  it was measured) — and the observers' state stays where it was. When the load sample comes, the second difference
  spans the gap on its real instants (:meth:`SecondDifference.span`) and the observers step over each cycle of the
  gap with its acceleration, its torque and its motor sample if there was one, then over the current one.

Acceleration (``observer.acceleration``): the plain second difference a_k, whose inverse the observers' link side
is; or :class:`hil.run.acceleration.LowPassFir`, whose output ã_k estimates a_{k−d}. The delay is accounted for, not
ignored: the observers run d samples behind, stepping sample j = k − d with θm_j, ã_k and the torque of sample j
(inputs of one instant), and the estimate at t_k is that state carried forward over samples j+1..k with the
measured θm_i, their torques and ã_k held (a prediction; the observers' own state stays at sample j). Across a load
gap the low-pass gets the last acceleration again (the FIR needs one value a cycle; its link side is not an exact
inverse anyway), and the next sample's acceleration spans the gap.

Accelerometer (``observer.acceleration: accelerometer``, :mod:`hil.run.accelerometer`): y₂ is the sensor's sample,
its low-pass inverted over the interval h (ā_k, :class:`observer.discrete.measured.LowPassInverse`); the load encoder
is only the reference (its second difference goes to ``encoder_acc`` for the log, NaN in a load gap, spanning it
after), so a load gap changes nothing for the observers. A missing accelerometer sample (``Gap.ACCEL``) is its last
one held (the loop passes the last counts): ā_k = y_{k−1}, the last acceleration measured.
"""

from __future__ import annotations

import collections
import enum
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from drivers.units import AxisScale, counts_per_rad
from hil.config import AccelFilter, Config
from hil.config.sensors import observer_noise_std
from hil.run.acceleration import LowPassFir, SecondDifference
from hil.run.accelerometer import SensorInput
from observer.discrete import Estimate, Observer, ObserverKind, make_observer
from observer.discrete.link import LinkDesign, LinkObserver, design_link
from observer.discrete.measured import make_measured_observer

FloatArray = npt.NDArray[np.float64]
Pending = tuple[float, float, float, bool]  # a load gap's cycle: (h, θm, τ, θm measured)
Lagged = tuple[float, float, float, float, bool]  # low-pass: a sample not yet stepped (h, h̄, θm, τ, θm measured)


class Gap(enum.IntFlag):
    """Which samples a cycle lacks (its TPDO missing or late); the ``gap`` field of /hil/cycle."""

    NONE = 0
    MOTOR = 1
    LOAD = 2
    ACCEL = 4  # the accelerometer's sample (its last one held)


def build_observers(cfg: Config, names: Sequence[str] | None = None,
                    gains: dict[str, tuple[float, float, float, float]] | None = None) -> list[Observer]:
    """The configured observers (``observer.run``), each with the configured gain unless ``gains`` names one."""
    dt = 1.0 / cfg.loop.rate
    gains = gains or {}
    make = make_measured_observer if cfg.observer.acceleration is AccelFilter.ACCELEROMETER else make_observer
    out: list[Observer] = []
    for n in (names if names is not None else cfg.observer.run):
        kind = ObserverKind(n)
        if kind is ObserverKind.LINK:
            out.append(LinkObserver(kind.value, link_design(cfg), dt))
        else:
            out.append(make(kind, cfg.plant, gains.get(n, cfg.observer.gain), dt))
    return out


def check_designs(cfg: Config) -> None:
    """The designs :func:`build_observers` makes from the configuration (the ``link`` observer's), checked before
    any I/O: a refusal is one :class:`observer.errors.ObserverDesignError` and leaves nothing behind."""
    if ObserverKind.LINK in cfg.observer.run:
        link_design(cfg)


def link_design(cfg: Config) -> LinkDesign:
    """The ``link`` observer's design for this configuration: its acceleration noise is the accelerometer's σ_ā,
    or the load encoder's rounding through the second difference (σ_q·√6/Δt²), the motor encoder's rounding
    σ_q = (2π/resolution)/√12 (:func:`observer.discrete.link.design_link`; refuses with the failing condition)."""
    dt = 1.0 / cfg.loop.rate
    q = counts_per_rad(cfg.encoder.resolution) ** -1 / math.sqrt(12.0)
    accel = cfg.sensors.accelerometer
    if cfg.observer.acceleration is AccelFilter.ACCELEROMETER and accel is not None:
        sigma_acc = observer_noise_std(accel, cfg.loop.rate)[1]
    else:
        sigma_acc = q * math.sqrt(6.0) / (dt * dt)
    link = cfg.observer.link
    return design_link(cfg.plant, dt, sigma_acc, q, (link.band_low, link.band_high), link.memory, link.uncertainty)


def make_lowpass(cfg: Config) -> LowPassFir | None:
    """The configured acceleration low-pass, None for the plain second difference."""
    if cfg.observer.acceleration is AccelFilter.LOWPASS:
        return LowPassFir(1.0 / cfg.loop.rate, cfg.observer.lowpass_cutoff)
    return None


class EstimationPipeline:
    """Per cycle: :meth:`estimate` with the unwrapped encoder counts, then :meth:`commanded` with the torque sent.

    The first sample resets every observer to [θl_0, 0, θm_0, 0] (the run starts from rest) and returns that
    state; every later sample steps them (see :mod:`observer.discrete.base` for the sampling semantics, and the
    module docstring for gaps and for the low-pass ``lowpass``).
    """

    __slots__ = ("_acc", "_accel", "_delay", "_dt", "_enc_gap", "_lag", "_lp", "_obs", "_pending", "_sensor", "_sl",
                 "_sm", "_started", "encoder_acc")

    def __init__(self, observers: Sequence[Observer], scale_motor: AxisScale, scale_load: AxisScale,
                 dt: float, lowpass: LowPassFir | None = None, sensor: SensorInput | None = None) -> None:
        self._obs = tuple(observers)
        self._sm = scale_motor
        self._sl = scale_load
        self._dt = float(dt)
        self._accel = SecondDifference(dt)
        self._lp = lowpass
        self._lag: collections.deque[Lagged] = collections.deque()  # low-pass: samples j+1..k
        self._pending: list[Pending] = []  # the cycles of a load gap, not yet stepped
        self._acc = (0.0, 0.0)  # the last (a, h) of a load sample: held across a load gap
        self._delay = [0.0, 0.0]  # motor torque commanded in cycles k−1 and k−2 [N m]
        self._started = False
        self._sensor = sensor  # an accelerometer: y₂ from it, the load encoder only a reference
        self._enc_gap: list[float] = []  # with an accelerometer: the intervals of a load gap (for encoder_acc)
        self.encoder_acc = math.nan  # with an accelerometer: the load encoder's second difference [rad/s²]

    def estimate(self, counts_m: int, counts_l: int, h: float | None = None, gap: Gap = Gap.NONE,
                 counts_a: int = 0) -> tuple[float, float, float, float, list[Estimate]]:
        """(θm, θl, a_l, τ used, estimates) at this sample, ``h`` [s] after the previous one (None: Δt).

        ``gap`` names the axes whose counts are not a sample of this cycle (the loop passes the last ones held);
        a_l is NaN when the load sample is missing (the acceleration of that interval is not known yet). With an
        accelerometer a_l is its measurement y_k (``counts_a``) and the observers take ā_k (module docstring).
        """
        h = self._dt if h is None else h
        theta_m = self._sm.counts_to_rad(counts_m)
        theta_l = self._sl.counts_to_rad(counts_l)
        tau = self._delay[1]
        if self._sensor is not None:
            return self._measured(theta_m, theta_l, tau, h, gap, counts_a)
        if not self._started:  # the first sample starts everything (the loop waits for both axes' first TPDO)
            self._started = True
            acc_l = self._accel.at(theta_l, h)[0]
            x0 = (theta_l, 0.0, theta_m, 0.0)
            for o in self._obs:
                o.reset(x0)
            est = Estimate(theta_l, 0.0, theta_m, 0.0)
            return theta_m, theta_l, acc_l, tau, [est] * len(self._obs)
        if not gap:  # the usual cycle: no IntFlag arithmetic (a Python-level call each) on the hot path
            measured, load_gap = True, False
        else:
            measured, load_gap = not gap & Gap.MOTOR, bool(gap & Gap.LOAD)
        if self._lp is not None:
            return theta_m, theta_l, *self._delayed(theta_m, theta_l, tau, h, gap)
        if load_gap:
            self._pending.append((h, theta_m, tau, measured))
            return theta_m, theta_l, math.nan, tau, self._predicted()
        if self._pending:
            self._bridge(theta_l, h)
            acc_l, h_mid = self._acc[0], self._accel.last_mid
        else:
            acc_l, h_mid = self._accel.at(theta_l, h)
            self._acc = (acc_l, h)
        if measured:
            return theta_m, theta_l, acc_l, tau, [o.step_at(theta_m, acc_l, tau, h, h_mid) for o in self._obs]
        return theta_m, theta_l, acc_l, tau, [o.predict(acc_l, tau, h, h_mid) for o in self._obs]

    def _measured(self, theta_m: float, theta_l: float, tau: float, h: float, gap: Gap, counts_a: int
                  ) -> tuple[float, float, float, float, list[Estimate]]:
        """:meth:`estimate` on the accelerometer (module docstring)."""
        assert self._sensor is not None
        y, abar = self._sensor.at(counts_a, h)
        if gap and gap & Gap.LOAD:  # (no IntFlag arithmetic on a cycle without a gap)
            self._enc_gap.append(h)
            self.encoder_acc = math.nan
        elif self._enc_gap:
            self.encoder_acc = self._accel.span(self._enc_gap, theta_l, h)[-1][0]
            self._enc_gap.clear()
        else:
            self.encoder_acc = self._accel.at(theta_l, h)[0]
        if not self._started:
            self._started = True
            x0 = (theta_l, 0.0, theta_m, 0.0)
            for o in self._obs:
                o.reset(x0)
            return theta_m, theta_l, y, tau, [Estimate(theta_l, 0.0, theta_m, 0.0)] * len(self._obs)
        if gap and gap & Gap.MOTOR:
            return theta_m, theta_l, y, tau, [o.predict(abar, tau, h, h) for o in self._obs]
        return theta_m, theta_l, y, tau, [o.step_at(theta_m, abar, tau, h, h) for o in self._obs]

    def _bridge(self, theta_l: float, h: float) -> None:
        """The load sample after a gap: step every observer over the gap's cycles on the spanning second difference;
        leaves the current sample's (a, h̄) in ``_acc`` / ``_accel.last_mid`` for the caller's step."""
        pending = self._pending
        steps = self._accel.span([p[0] for p in pending], theta_l, h)
        for (hp, tm, tau, measured), (a, h_mid) in zip(pending, steps[:-1], strict=True):
            for o in self._obs:
                if measured:
                    o.step_at(tm, a, tau, hp, h_mid)
                else:
                    o.predict(a, tau, hp, h_mid)
        pending.clear()
        self._acc = (steps[-1][0], h)

    def _predicted(self) -> list[Estimate]:
        """The estimates across a load gap: the committed state carried over the gap's cycles with the last
        acceleration held; the observers' state stays where it was."""
        a, h_prev = self._acc
        out = []
        for o in self._obs:
            snap = o.snapshot()
            before = h_prev
            est = None
            for hp, tm, tau, measured in self._pending:
                h_mid = hp if hp == before else 0.5 * (hp + before)
                est = o.step_at(tm, a, tau, hp, h_mid) if measured else o.predict(a, tau, hp, h_mid)
                before = hp
            o.restore(snap)
            assert est is not None
            out.append(est)
        return out

    def _delayed(self, theta_m: float, theta_l: float, tau: float, h: float, gap: Gap
                 ) -> tuple[float, float, list[Estimate]]:
        """(ã_k, τ used, estimates at t_k) with the low-pass: step sample k − d, predict to k (module docstring)."""
        assert self._lp is not None
        if gap & Gap.LOAD:
            self._pending.append((h, theta_m, tau, False))
            acc, before = self._acc
            h_mid = h if h == before else 0.5 * (h + before)
        else:
            if self._pending:
                self._acc = (self._accel.span([p[0] for p in self._pending], theta_l, h)[-1][0], h)
                self._pending.clear()
                h_mid = self._accel.last_mid
            else:
                a, h_mid = self._accel.at(theta_l, h)
                self._acc = (a, h)
            acc = self._acc[0]
        acc_f = self._lp(acc)
        lag = self._lag
        lag.append((h, h_mid, theta_m, tau, not gap & Gap.MOTOR))
        if len(lag) > self._lp.delay:
            item = lag.popleft()
            for o in self._obs:
                _step_one(o, item, acc_f)
        out = []
        for o in self._obs:
            snap = o.snapshot()
            est = None
            for item in lag:
                est = _step_one(o, item, acc_f)
            o.restore(snap)
            assert est is not None
            out.append(est)
        return acc_f, tau, out

    def estimate_block(self, counts_m: npt.NDArray[np.int64], counts_l: npt.NDArray[np.int64],
                       tau_cmd: FloatArray, h: FloatArray | None = None, gap: npt.NDArray[np.int64] | None = None,
                       counts_a: npt.NDArray[np.int64] | None = None) -> tuple[FloatArray, FloatArray, list[FloatArray]]:
        """:meth:`estimate` then :meth:`commanded` for each of n cycles, at once (replay): (θm, θl, estimates),
        one (n, 4) array of (θl, ωl, θm, ωm) per observer; bit-identical to the cycle-by-cycle calls.

        The runs of cycles without a gap go to the observers' block step (:meth:`Observer.run`); the first sample,
        the gaps and the cycle that ends a load gap go cycle by cycle, as do all cycles with the low-pass.
        ``counts_a``: the accelerometer's counts (required with one; it goes cycle by cycle).
        """
        n = counts_m.shape[0]
        if self._sensor is not None:
            if counts_a is None:
                raise ValueError("estimate_block: an accelerometer pipeline needs counts_a")
            return self._block_measured(counts_m, counts_l, tau_cmd, h, gap, counts_a)
        hs = np.full(n, self._dt) if h is None else np.asarray(h, dtype=np.float64)
        gaps = np.zeros(n, dtype=np.int64) if gap is None else np.asarray(gap, dtype=np.int64)
        theta_m = self._sm.counts_to_rad_array(counts_m)
        theta_l = self._sl.counts_to_rad_array(counts_l)
        out = [np.empty((n, 4)) for _ in self._obs]
        flagged = np.flatnonzero(gaps)
        i = 0
        while i < n:
            if self._lp is not None or not self._started or self._pending or gaps[i]:
                _tm, _tl, _a, _t, est = self.estimate(int(counts_m[i]), int(counts_l[i]), float(hs[i]),
                                                      Gap(int(gaps[i])))
                self.commanded(float(tau_cmd[i]))
                for o, e in zip(out, est, strict=True):
                    o[i] = (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
                i += 1
                continue
            nxt = flagged[flagged > i]
            j = int(nxt[0]) if nxt.size else n
            self._run(theta_m[i:j], theta_l[i:j], tau_cmd[i:j], hs[i:j], [o[i:j] for o in out])
            i = j
        return theta_m, theta_l, out

    def _block_measured(self, counts_m: npt.NDArray[np.int64], counts_l: npt.NDArray[np.int64], tau_cmd: FloatArray,
                        h: FloatArray | None, gap: npt.NDArray[np.int64] | None, counts_a: npt.NDArray[np.int64]
                        ) -> tuple[FloatArray, FloatArray, list[FloatArray]]:
        """:meth:`estimate_block` on the accelerometer: cycle by cycle — 0.21 s for a 10 s log, ≈ 47× real time (the
        encoder path's block step: 0.03 s; both a few per cent of a whole replay; niced, loaded machine)."""
        n = counts_m.shape[0]
        hs = np.full(n, self._dt) if h is None else np.asarray(h, dtype=np.float64)
        gaps = np.zeros(n, dtype=np.int64) if gap is None else np.asarray(gap, dtype=np.int64)
        theta_m, theta_l = np.empty(n), np.empty(n)
        out = [np.empty((n, 4)) for _ in self._obs]
        for i in range(n):
            theta_m[i], theta_l[i], _a, _t, est = self.estimate(int(counts_m[i]), int(counts_l[i]), float(hs[i]),
                                                                Gap(int(gaps[i])), int(counts_a[i]))
            self.commanded(float(tau_cmd[i]))
            for o, e in zip(out, est, strict=True):
                o[i] = (e.theta_l, e.omega_l, e.theta_m, e.omega_m)
        return theta_m, theta_l, out

    def _run(self, theta_m: FloatArray, theta_l: FloatArray, tau_cmd: FloatArray, h: FloatArray,
             out: list[FloatArray]) -> None:
        """Cycles without a gap after the first sample, into ``out``: the block step of every observer."""
        acc_l, h_mid = self._accel.block_at(theta_l, h)
        self._acc = (float(acc_l[-1]), float(h[-1]))
        seq = np.concatenate(([self._delay[1], self._delay[0]], tau_cmd))  # the torque used at i is seq[i]
        self._delay = [float(seq[-1]), float(seq[-2])]
        for o, dst in zip(self._obs, out, strict=True):
            dst[:] = o.run(theta_m, acc_l, seq[:theta_m.shape[0]], h, h_mid)

    def commanded(self, tau_motor: float) -> None:
        """Record the motor torque [N m] actually sent this cycle (after saturation and ‰ quantisation)."""
        self._delay[1] = self._delay[0]
        self._delay[0] = tau_motor


def _step_one(o: Observer, item: Lagged, acc: float) -> Estimate:
    h, h_mid, tm, tau, measured = item
    return o.step_at(tm, acc, tau, h, h_mid) if measured else o.predict(acc, tau, h, h_mid)
