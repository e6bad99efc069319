"""The configuration as frozen dataclasses in SI units, and the enums of its choices.

Built once by :func:`hil.config.load_config` and passed down; nothing mutates it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from drivers.od import DriveProfile
from drivers.sensor_codec import SensorsConfig
from drivers.settings import BusConfig, DrivesConfig
from hil.config.faults import FaultSpec
from observer.kinds import ObserverKind
from observer.params import PlantParams


class WaitStrategy(enum.IntEnum):
    """How the loop waits for its next absolute deadline."""

    SLEEP = 0
    SLEEP_SPIN = 1
    SPIN = 2


class CpuPin(enum.IntEnum):
    """Where the loop's process runs (``loop.cpu``): its helpers — the emulator, the log writer — get the others."""

    AUTO = 0  # the highest-numbered CPU this process may use, when it may use two or more; else no pinning
    NONE = 1  # no pinning
    CPU = 2  # the CPU ``loop.cpu`` names


class EmulatorCpu(enum.IntEnum):
    """Where a wall-clock emulator started by ``hil run --emulate`` runs (``emulator.cpu``); in lockstep, where
    nothing waits on the clock, it always runs on the helpers' CPUs."""

    LOOP = 0  # the loop's CPU, above the loop (emulator.rt_priority): a host stall of that CPU stops both alike
    OTHERS = 1  # the helpers' CPUs, beside the log writers


class AccelFilter(enum.IntEnum):
    """Where the link acceleration y₂ comes from: the load encoder (differenced twice, optionally low-passed) or an
    accelerometer on the link (``sensors.accelerometer``; the load encoder is then only a reference)."""

    SECOND_DIFFERENCE = 0
    LOWPASS = 1
    ACCELEROMETER = 2


class EmulatorMode(enum.IntEnum):
    LOCKSTEP = 0
    WALL_CLOCK = 1


class TrajectoryKind(enum.IntEnum):
    NONE = 0
    SINE = 1
    MULTISINE = 2
    STEPS = 3
    TRAPEZOID = 4


NO_SENSORS = SensorsConfig()  # frozen: one shared instance is safe
OBSERVER_NAMES = tuple(k.value for k in ObserverKind)


@dataclass(frozen=True, slots=True)
class EncoderConfig:
    resolution: int  # counts/rev
    noise: float  # standard deviation [counts], emulator only


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """The ``link`` observer's tracking of J_l/k1 (:mod:`observer.discrete.link`)."""

    band_low: float = 5.0  # Hz: the tracking band's high-pass corner
    band_high: float = 30.0  # Hz: its low-pass corner
    memory: float = 5.0  # s: the fit's forgetting time constant (0: J_l/k1 not tracked)
    uncertainty: float = 0.2  # the stated relative uncertainty of the model's J_l/k1 (the prior's weight)


@dataclass(frozen=True, slots=True)
class ObserverConfig:
    epsilon: float
    gain: tuple[float, float, float, float]  # L [1/s, 1/s^2, 1/s, 1/s^2]
    run: tuple[ObserverKind, ...]
    acceleration: AccelFilter
    lowpass_cutoff: float  # Hz
    link: LinkConfig = LinkConfig()


@dataclass(frozen=True, slots=True)
class LoopConfig:
    rate: float  # Hz
    duration: float  # s; math.inf: until SIGINT/SIGTERM
    wait: WaitStrategy
    spin_margin: float  # s, SLEEP_SPIN sleeps until deadline − margin, then spins
    tpdo_deadline: float  # s after SYNC by which both TPDOs must be in
    pin: CpuPin = CpuPin.AUTO  # see CpuPin
    cpu: int = 0  # the loop's CPU when pin is CpuPin.CPU
    rt_priority: int = 0  # SCHED_FIFO priority of the loop's process (0: normal); not with wait: spin
    cpu_latency: float | None = None  # s: PM QoS wake-up latency asked of the CPUs for the run (None: not asked)


@dataclass(frozen=True, slots=True)
class TrajectoryConfig:
    """Reference for the motor position (or a load torque profile).

    SINE: offset + Σ amplitude·sin(2π f t); MULTISINE uses ``amplitudes``/``frequencies``;
    STEPS: ``levels`` held for ``dwell`` each, joined by smooth (quintic) transitions of ``transition``;
    TRAPEZOID: moves of ``distance`` at ``v_max``/``a_max``, back and forth, with ``dwell`` between.
    Angles in rad (torques in N m for a load profile), frequencies in Hz, times in s.
    """

    kind: TrajectoryKind
    offset: float = 0.0
    amplitudes: tuple[float, ...] = ()
    frequencies: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()
    dwell: float = 0.0
    transition: float = 0.0
    distance: float = 0.0
    v_max: float = 0.0
    a_max: float = 0.0


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    kp: float  # N m/rad
    ki: float  # N m/(rad s)
    kd: float  # N m s/rad
    torque_limit: float  # N m
    trajectory: TrajectoryConfig
    load_torque: TrajectoryConfig


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    following_error: float  # rad
    tpdo_holdover: float  # s: the longest an axis may go without a fresh TPDO, in whole loop periods
    tx_full_cycles: int = 3  # cycles in a row whose SYNC or RPDO a full transmit queue (ENOBUFS) kept back: a stop


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    mode: EmulatorMode
    faults: tuple[FaultSpec, ...]  # parsed once; each keeps its text (FaultSpec.text) for the emulator child
    seed: int
    drive_profile: DriveProfile = DriveProfile.PROJECT  # the emulated drives' dictionary and behaviour
    # SCHED_FIFO priority of the emulator process in wall-clock mode (1..99; 0: normal scheduling). It blocks in
    # its receive call, so a real-time priority costs no CPU; it answers a SYNC at once whatever else runs there.
    rt_priority: int = 20
    cpu: EmulatorCpu = EmulatorCpu.LOOP
    # s after a SYNC by which an emulated drive's answer is on the wire, however late the process sends it
    # (wall-clock; sim_plant.emulator, drivers.bus.UdpWireBus)
    reply_time: float = 250e-6
    # ``emulator.plant``: keys of ``plant:`` the emulated rig has other values of (SI), the observers keeping
    # ``plant:`` (hil.config.loader.emulated_plant); empty: the emulator simulates ``plant:`` itself
    plant: tuple[tuple[str, float], ...] = ()
    # N m: standard deviation of a white disturbance on each enabled drive's applied torque, drawn per period
    torque_noise: float = 0.0


@dataclass(frozen=True, slots=True)
class LogConfig:
    """``log:`` — how the run's logs are cut into parts and how much of their disk is kept free."""

    split_time: float = 0.0  # s of run per part (0: not by time)
    split_size: float = 0.0  # bytes of run log per part (0: not by size), turned into cycles by hil.log.space
    min_free: float = 64e6  # bytes the run-log writer keeps free on its filesystem (below: the run stops)


@dataclass(frozen=True, slots=True)
class FrictionExperiment:
    """``identify.friction``: constant-velocity plateaus of the motor, log-spaced, each speed both ways."""

    speed_min: float = 0.02  # rad/s: the creep speed
    speed_max: float = 30.0  # rad/s: the top speed
    levels: int = 14
    plateau: float = 1.5  # s: the longest plateau (shorter where the window is the limit)
    settle: float = 0.3  # s: dropped at the start of each plateau
    acceleration: float = 500.0  # rad/s^2 between plateaus
    bandwidth: float = 8.0  # Hz: the PD loop the plateaus run under (gains from the configured J_m + J_l)


@dataclass(frozen=True, slots=True)
class FrfExperiment:
    """``identify.frf``: a Schroeder multisine torque on a PD position loop that moves the motor back and forth at
    ``drift`` (so that its friction stays on one side of zero speed while a period is measured).

    Each reversal flips the motor's friction by 2 f_c, a step the PD loop rings from at its rigid-body mode
    (√(k_p/J_Σ) ≈ 7 Hz, decaying at k_d/(2J_Σ)). Whatever is left of that ringing in a measured period is not
    periodic: its leakage made the coherence, not the H₁ estimate, fall (on the soft shaft with f_c × 1.5, k_d 0.05 and
    0.5 s of settling, 0.14 at 5 Hz and 0.12 at 45 Hz). k_d 0.1 and 0.6 s of settling, the most a leg at 15 rad/s has
    within 0.8 × ``identify.window``, leave e^{-6} of it: the motor's coherence is ≥ 0.95 outside ±10 % of the
    anti-resonance (``bench/identify.py``). A slower drift leaves more time but brings the legs' speeds, which the
    multisine swings by ±3.5 rad/s, nearer friction's negative slope: at 12 rad/s one leg in eight broke into a
    friction-induced vibration (:func:`hil.identify.frf.estimate` leaves such a period out)."""

    band_low: float = 5.0  # Hz: above the position loop's crossover (below it the loop cancels the excitation)
    band_high: float = 450.0  # Hz (at most 0.45 of the loop rate)
    resolution: float = 1.0  # Hz: the line spacing, the inverse of the multisine's period
    periods: int = 8  # averaged, one per leg of the back-and-forth motion
    amplitude: float = 0.15  # N m: RMS of the multisine torque (more makes k2 harden the shaft at its resonance)
    drift: float = 15.0  # rad/s: the speed of each leg (0: the motor held at its start)
    settle: float = 0.6  # s: of each leg before its measured period (the reversal's ringing decays in it)
    kp: float = 10.0  # N m/rad: the position loop
    kd: float = 0.1  # N m s/rad


@dataclass(frozen=True, slots=True)
class ValidationExperiment:
    """``identify.validation``: a record no fit uses (a multisine position reference under the run's PID)."""

    duration: float = 10.0  # s
    amplitude: float = 1.0  # rad: the reference's largest excursion


@dataclass(frozen=True, slots=True)
class FitOptions:
    """``identify.fit``: the grey-box fit."""

    segment: float = 0.02  # s: each segment is simulated from its start (angles measured, speeds fitted)
    starts: int = 3  # least-squares starts (the first from the FRF, the others scattered around it)
    max_interval: float = 0.1  # the largest relative 95 % half-interval of a parameter that is written


@dataclass(frozen=True, slots=True)
class IdentifyConfig:
    """``identify:`` — the experiments of ``hil identify`` and their safety envelope."""

    window: float = 30.0  # rad: the motor stays within this of where the experiment starts
    torque_limit: float = 0.0  # N m: the experiments' torque limit (0: controller.torque_limit)
    friction: FrictionExperiment = FrictionExperiment()
    frf: FrfExperiment = FrfExperiment()
    validation: ValidationExperiment = ValidationExperiment()
    fit: FitOptions = FitOptions()


@dataclass(frozen=True, slots=True)
class PlantSource:
    """Where ``plant:`` was merged from (``--plant FILE``): the file and the keys it set (SI)."""

    path: str
    keys: tuple[tuple[str, float], ...]


@dataclass(frozen=True, slots=True)
class Config:
    source: str
    plant: PlantParams
    encoder: EncoderConfig
    observer: ObserverConfig
    loop: LoopConfig
    controller: ControllerConfig
    safety: SafetyConfig
    bus: BusConfig
    drives: DrivesConfig
    emulator: EmulatorConfig
    sensors: SensorsConfig = NO_SENSORS
    log: LogConfig = LogConfig()
    identify: IdentifyConfig = IdentifyConfig()
    plant_file: PlantSource | None = None  # --plant FILE
