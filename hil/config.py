"""YAML configuration → frozen, validated dataclasses in SI units.

This module is the one configuration loader of the project; ``sim_plant`` imports it too, so it depends on
nothing else in ``hil``. Every error is a one-line :class:`ConfigError` naming the file and the key.

Physical values are written ``"<number> <unit>"`` (see ``drivers.units.UNITS``); they are converted here and
nowhere else.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import yaml

from drivers.settings import BusConfig, DriveConfig, DrivesConfig
from drivers.units import parse_quantity
from observer.errors import ConfigError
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


class AccelFilter(enum.IntEnum):
    """How the link acceleration is taken from the load encoder."""

    SECOND_DIFFERENCE = 0
    LOWPASS = 1


class EmulatorMode(enum.IntEnum):
    LOCKSTEP = 0
    WALL_CLOCK = 1


class TrajectoryKind(enum.IntEnum):
    NONE = 0
    SINE = 1
    MULTISINE = 2
    STEPS = 3
    TRAPEZOID = 4


OBSERVER_NAMES = ("proposed", "conventional", "rigid", "luenberger")


@dataclass(frozen=True, slots=True)
class EncoderConfig:
    resolution: int  # counts/rev
    noise: float  # standard deviation [counts], emulator only


@dataclass(frozen=True, slots=True)
class ObserverConfig:
    epsilon: float
    gain: tuple[float, float, float, float]  # L [1/s, 1/s^2, 1/s, 1/s^2]
    run: tuple[str, ...]
    acceleration: AccelFilter
    lowpass_cutoff: float  # Hz


@dataclass(frozen=True, slots=True)
class LoopConfig:
    rate: float  # Hz
    duration: float  # s
    wait: WaitStrategy
    spin_margin: float  # s, SLEEP_SPIN sleeps until deadline − margin, then spins
    tpdo_deadline: float  # s after SYNC by which both TPDOs must be in
    pin: CpuPin = CpuPin.AUTO  # see CpuPin
    cpu: int = 0  # the loop's CPU when pin is CpuPin.CPU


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
    tpdo_holdover: int  # cycles


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    mode: EmulatorMode
    faults: tuple[str, ...]
    seed: int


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


class _Section:
    """Reads one mapping; remembers which keys were used so unknown ones can be reported."""

    def __init__(self, src: str, path: str, data: object) -> None:
        self.src = src
        self.path = path
        if not isinstance(data, Mapping):
            self.fail(path or "<top>", f"expected a mapping, got {type(data).__name__}")
        self.data: Mapping[Any, Any] = data
        self.used: set[str] = set()

    def fail(self, key: str, why: str) -> NoReturn:
        # One line always: a key or value from the file may itself contain newlines.
        raise ConfigError(f"{self.src}: {key}: {why}".replace("\n", "\\n"))

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: object = ...) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                # a misspelt key is reported as what it is (with the key it was meant to be), not as "missing"
                typo = difflib.get_close_matches(name, [str(k) for k in self.data if k not in self.used], n=1)
                if typo:
                    self.fail(self.key(typo[0]), f"unknown key (did you mean {name!r}?)")
                self.fail(self.key(name), "missing key")
            return default
        return self.data[name]

    def quantity(self, name: str, dim: str, default: str | None = None, positive: bool = False,
                 nonneg: bool = False) -> float:
        value = self.raw(name, ... if default is None else default)
        try:
            si, got = parse_quantity(value)
        except ValueError as exc:
            self.fail(self.key(name), str(exc))
        if got != dim:
            self.fail(self.key(name), f"unit of {value!r} is a {got}, expected a {dim}")
        if positive and not si > 0:
            self.fail(self.key(name), f"must be > 0, got {value!r}")
        if nonneg and si < 0:
            self.fail(self.key(name), f"must be >= 0, got {value!r}")
        return si

    def number(self, name: str, default: float | None = None) -> float:
        value = self.raw(name, ... if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(self.key(name), f"expected a number, got {value!r}")
        return float(value)

    def integer(self, name: str, default: int | None = None, lo: int | None = None, hi: int | None = None) -> int:
        value = self.raw(name, ... if default is None else default)
        if isinstance(value, str):
            try:
                si, dim = parse_quantity(value)
            except ValueError as exc:
                self.fail(self.key(name), str(exc))
            if dim not in ("counts", "cycles", "resolution", "dimensionless") or si != int(si):
                self.fail(self.key(name), f"expected a whole number of counts/cycles, got {value!r}")
            value = int(si)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(self.key(name), f"expected an integer, got {value!r}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            self.fail(self.key(name), f"must be in [{lo}, {hi}], got {value}")
        return value

    def string(self, name: str, default: str | None = None) -> str:
        value = self.raw(name, ... if default is None else default)
        if not isinstance(value, str):
            self.fail(self.key(name), f"expected a string, got {value!r}")
        return value

    def choice(self, name: str, enum_type: type[enum.IntEnum], default: str | None = None) -> Any:
        value = self.string(name, default)
        try:
            return enum_type[value.upper()]
        except KeyError:
            options = ", ".join(m.name.lower() for m in enum_type)
            self.fail(self.key(name), f"unknown value {value!r} (one of: {options})")

    def quantities(self, name: str, dim: str) -> tuple[float, ...]:
        value = self.raw(name)
        if not isinstance(value, list) or not value:
            self.fail(self.key(name), f"expected a non-empty list, got {value!r}")
        out = []
        for i, item in enumerate(value):
            try:
                si, got = parse_quantity(item)
            except ValueError as exc:
                self.fail(f"{self.key(name)}[{i}]", str(exc))
            if got != dim:
                self.fail(f"{self.key(name)}[{i}]", f"unit of {item!r} is a {got}, expected a {dim}")
            out.append(si)
        return tuple(out)

    def section(self, name: str, default: object = ...) -> _Section:
        return _Section(self.src, self.key(name), self.raw(name, default))

    def done(self) -> None:
        for k in self.data:
            if k not in self.used:
                hint = difflib.get_close_matches(str(k), sorted(self.used), n=1)
                extra = f" (did you mean {hint[0]!r}?)" if hint else ""
                name = k if isinstance(k, str) and k.isidentifier() else repr(k)
                self.fail(self.key(name), f"unknown key{extra}")


def _plant(s: _Section) -> PlantParams:
    mu_k = s.number("mu_k")
    if not 0.0 < mu_k < 1.0:
        s.fail(s.key("mu_k"), f"must be in (0, 1), got {mu_k}")
    p = PlantParams(
        J_m=s.quantity("J_m", "inertia", positive=True),
        J_l=s.quantity("J_l", "inertia", positive=True),
        D=s.quantity("D", "damping", nonneg=True),
        k1=s.quantity("k1", "stiffness", positive=True),
        k2=s.quantity("k2", "cubic_stiffness", nonneg=True),
        theta_B=s.quantity("theta_B", "angle", positive=True),
        f_v=s.quantity("f_v", "damping", nonneg=True),
        f_c=s.quantity("f_c", "torque", nonneg=True),
        mu_k=mu_k,
        alpha=s.quantity("alpha", "inverse_speed", positive=True),
        beta=s.quantity("beta", "inverse_speed", nonneg=True),
        mgl=s.quantity("mgl", "torque", default="0 N*m", nonneg=True),
    )
    s.done()
    return p


def _trajectory(s: _Section, unit_dim: str) -> TrajectoryConfig:
    kind = s.choice("kind", TrajectoryKind)
    offset = s.quantity("offset", unit_dim, default=f"0 {'rad' if unit_dim == 'angle' else 'N*m'}")
    t: TrajectoryConfig
    if kind is TrajectoryKind.NONE:
        t = TrajectoryConfig(kind, offset)
    elif kind is TrajectoryKind.SINE:
        t = TrajectoryConfig(kind, offset, amplitudes=(s.quantity("amplitude", unit_dim),),
                             frequencies=(s.quantity("frequency", "frequency", positive=True),))
    elif kind is TrajectoryKind.MULTISINE:
        amps = s.quantities("amplitudes", unit_dim)
        freqs = s.quantities("frequencies", "frequency")
        if len(amps) != len(freqs):
            s.fail(s.key("frequencies"), f"needs as many entries as amplitudes ({len(amps)}), got {len(freqs)}")
        t = TrajectoryConfig(kind, offset, amplitudes=amps, frequencies=freqs)
    elif kind is TrajectoryKind.STEPS:
        t = TrajectoryConfig(kind, offset, levels=s.quantities("levels", unit_dim),
                             dwell=s.quantity("dwell", "time", positive=True),
                             transition=s.quantity("transition", "time", positive=True))
    else:
        t = TrajectoryConfig(kind, offset, distance=s.quantity("distance", unit_dim),
                             v_max=s.quantity("v_max", "speed", positive=True),
                             a_max=s.quantity("a_max", "acceleration", positive=True),
                             dwell=s.quantity("dwell", "time", nonneg=True))
    s.done()
    return t


def _drive(s: _Section) -> DriveConfig:
    d = DriveConfig(
        node_id=s.integer("node_id", lo=1, hi=127),
        rated_torque=s.quantity("rated_torque", "torque", positive=True),
        torque_limit=s.quantity("torque_limit", "torque", positive=True),
        direction=s.integer("direction", default=1),
        offset=s.quantity("offset", "angle", default="0 rad"),
    )
    if d.direction not in (1, -1):
        s.fail(s.key("direction"), f"must be 1 or -1, got {d.direction}")
    if d.torque_limit > 32.767 * d.rated_torque:
        s.fail(s.key("torque_limit"), "exceeds the i16 per-mille range of the rated torque")
    s.done()
    return d


def parse_config(data: object, source: str = "<config>") -> Config:
    """Validate an already-parsed YAML document (see :func:`load_config`)."""
    top = _Section(source, "", data)
    plant = _plant(top.section("plant"))

    s = top.section("encoder")
    encoder = EncoderConfig(resolution=s.integer("resolution", lo=1),
                            noise=s.quantity("noise", "counts", "0 counts", nonneg=True))
    s.done()

    s = top.section("observer")
    gain = _gain(s)
    run = s.raw("run", list(OBSERVER_NAMES))
    if not isinstance(run, list) or not run or not all(isinstance(r, str) for r in run):
        s.fail(s.key("run"), f"expected a list of observer names, got {run!r}")
    for r in run:
        if r not in OBSERVER_NAMES:
            s.fail(s.key("run"), f"unknown observer {r!r} (one of: {', '.join(OBSERVER_NAMES)})")
    if len(set(run)) != len(run):
        s.fail(s.key("run"), "lists an observer twice")
    observer = ObserverConfig(
        epsilon=s.number("epsilon"),
        gain=gain,
        run=tuple(run),
        acceleration=s.choice("acceleration", AccelFilter, "second_difference"),
        lowpass_cutoff=s.quantity("lowpass_cutoff", "frequency", "200 Hz", positive=True),
    )
    if not observer.epsilon > 0:
        s.fail(s.key("epsilon"), f"must be > 0, got {observer.epsilon}")
    s.done()

    s = top.section("loop")
    loop = LoopConfig(
        rate=s.quantity("rate", "frequency", positive=True),
        duration=s.quantity("duration", "time", "10 s", positive=True),
        wait=s.choice("wait", WaitStrategy, "sleep_spin"),
        spin_margin=s.quantity("spin_margin", "time", "200 us", nonneg=True),
        tpdo_deadline=s.quantity("tpdo_deadline", "time", positive=True),
        **_cpu(s),
    )
    if loop.tpdo_deadline >= 1.0 / loop.rate:
        s.fail(s.key("tpdo_deadline"), f"must lie inside the loop period ({1e6 / loop.rate:.0f} us)")
    s.done()
    _check_lowpass(observer, loop.rate, source)

    s = top.section("controller")
    controller = ControllerConfig(
        kp=s.quantity("kp", "stiffness", nonneg=True),
        ki=s.quantity("ki", "integral_gain", nonneg=True),
        kd=s.quantity("kd", "damping", nonneg=True),
        torque_limit=s.quantity("torque_limit", "torque", positive=True),
        trajectory=_trajectory(s.section("trajectory"), "angle"),
        load_torque=_trajectory(s.section("load_torque", {"kind": "none"}), "torque"),
    )
    s.done()

    s = top.section("safety")
    safety = SafetyConfig(following_error=s.quantity("following_error", "angle", positive=True),
                          tpdo_holdover=s.integer("tpdo_holdover", lo=0))
    s.done()

    s = top.section("bus")
    bus = BusConfig(interface=s.string("interface"), channel=str(s.raw("channel")),
                    bitrate=s.quantity("bitrate", "bitrate", positive=True), port=s.integer("port", default=0, lo=0, hi=65535))
    if bus.interface not in ("virtual", "udp_multicast", "socketcan"):
        s.fail(s.key("interface"), f"unsupported interface {bus.interface!r} (virtual, udp_multicast, socketcan)")
    s.done()

    s = top.section("drives")
    drives = DrivesConfig(
        motor=_drive(s.section("motor")),
        load=_drive(s.section("load")),
        heartbeat=s.quantity("heartbeat", "time", "100 ms", positive=True),
        heartbeat_timeout=s.quantity("heartbeat_timeout", "time", "350 ms", positive=True),
        boot_timeout=s.quantity("boot_timeout", "time", "3 s", positive=True),
        sdo_timeout=s.quantity("sdo_timeout", "time", "200 ms", positive=True),
        state_timeout=s.quantity("state_timeout", "time", "500 ms", positive=True),
        watchdog_cycles=s.integer("watchdog_cycles", default=5, lo=1),
    )
    if drives.motor.node_id == drives.load.node_id:
        s.fail(s.key("load.node_id"), f"duplicates the motor's node ID {drives.motor.node_id}")
    if drives.heartbeat > 65.535:
        s.fail(s.key("heartbeat"), "exceeds 65535 ms (object 0x1017 is u16)")
    s.done()

    s = top.section("emulator", {})
    faults = s.raw("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        s.fail(s.key("faults"), f"expected a list of fault specs, got {faults!r}")
    emulator = EmulatorConfig(mode=s.choice("mode", EmulatorMode, "lockstep"), faults=tuple(faults),
                              seed=s.integer("seed", default=1, lo=0))
    s.done()
    top.done()
    return Config(source, plant, encoder, observer, loop, controller, safety, bus, drives, emulator)


def _cpu(s: _Section) -> dict[str, Any]:
    """``loop.cpu``: auto, none, or a CPU number."""
    value = s.raw("cpu", "auto")
    if isinstance(value, str) and value.lower() in ("auto", "none"):
        return {"pin": CpuPin[value.upper()], "cpu": 0}
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        s.fail(s.key("cpu"), f"expected auto, none or a CPU number >= 0, got {value!r}")
    return {"pin": CpuPin.CPU, "cpu": value}


def _check_lowpass(observer: ObserverConfig, rate: float, source: str) -> None:
    """A low-pass of the acceleration must cut below the loop's Nyquist frequency."""
    if observer.acceleration is AccelFilter.LOWPASS and not observer.lowpass_cutoff < rate / 2:
        raise ConfigError(f"{source}: observer.lowpass_cutoff: {observer.lowpass_cutoff:g} Hz must be below the "
                          f"Nyquist frequency {rate / 2:g} Hz of loop.rate {rate:g} Hz")


def _gain(s: _Section) -> tuple[float, float, float, float]:
    value = s.raw("gain")
    dims = ("rate", "rate2", "rate", "rate2")
    if not isinstance(value, list) or len(value) != 4:
        s.fail(s.key("gain"), f"expected 4 entries [1/s, 1/s^2, 1/s, 1/s^2], got {value!r}")
    out = []
    for i, (item, dim) in enumerate(zip(value, dims, strict=True)):
        try:
            si, got = parse_quantity(item)
        except ValueError as exc:
            s.fail(f"{s.key('gain')}[{i}]", str(exc))
        if got != dim:
            s.fail(f"{s.key('gain')}[{i}]", f"unit of {item!r} is a {got}, expected {'1/s' if dim == 'rate' else '1/s^2'}")
        out.append(si)
    return (out[0], out[1], out[2], out[3])


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML configuration file (``yaml.safe_load`` only)."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not a UTF-8 text file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{src}: not valid YAML{where}") from None
    return parse_config(data, src)


def with_overrides(cfg: Config, *, rate: float | None = None, duration: float | None = None,
                   mode: EmulatorMode | None = None, faults: tuple[str, ...] = ()) -> Config:
    """The configuration with command-line overrides applied (``hil run``; replay applies the recorded ones)."""
    loop = cfg.loop
    if rate is not None:
        if not rate > 0:
            raise ConfigError(f"--rate: must be > 0, got {rate}")
        loop = dataclasses.replace(loop, rate=float(rate))
        _check_lowpass(cfg.observer, loop.rate, "--rate")
        if loop.tpdo_deadline >= 1.0 / loop.rate:  # keep the collection window inside the period
            loop = dataclasses.replace(loop, tpdo_deadline=0.5 / loop.rate)
    if duration is not None:
        if not duration > 0:
            raise ConfigError(f"--duration: must be > 0, got {duration}")
        loop = dataclasses.replace(loop, duration=float(duration))
    emulator = cfg.emulator
    if mode is not None:
        emulator = dataclasses.replace(emulator, mode=mode)
    if faults:
        emulator = dataclasses.replace(emulator, faults=emulator.faults + tuple(faults))
    return dataclasses.replace(cfg, loop=loop, emulator=emulator)
