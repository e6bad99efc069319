"""YAML configuration → frozen, validated dataclasses in SI units (:mod:`hil.config.model`).

The one configuration loader of the project; ``sim_plant`` imports it too, so it depends on nothing else in
``hil``. Every error is a one-line :class:`ConfigError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from pathlib import Path
from typing import Any

import yaml

from drivers.od import DriveProfile
from drivers.settings import BusConfig, BusInterface, DriveConfig, DrivesConfig
from drivers.units import PERMILLE_SPAN, bits_to_bytes, parse_quantity
from hil.config.faults import FaultSpec, parse_fault
from hil.config.model import (
    OBSERVER_NAMES,
    AccelFilter,
    Config,
    ControllerConfig,
    CpuPin,
    EmulatorConfig,
    EmulatorCpu,
    EmulatorMode,
    EncoderConfig,
    FitOptions,
    FrfExperiment,
    FrictionExperiment,
    IdentifyConfig,
    LinkConfig,
    LogConfig,
    LoopConfig,
    ObserverConfig,
    PlantSource,
    SafetyConfig,
    TrajectoryConfig,
    TrajectoryKind,
    ValidationExperiment,
    WaitStrategy,
)
from hil.config.pdo import parse_pdo
from hil.config.section import KeyRead, Section
from hil.config.sensors import parse_sensors
from observer.errors import ConfigError
from observer.kinds import ObserverKind
from observer.params import PlantParams

INTERFACES = tuple(i.value for i in BusInterface)  # the python-can interfaces this project supports


# Every key of ``plant:`` with its dimension and bound (positive: > 0; nonneg: >= 0); mu_k is a plain number in
# (0, 1). One table for the full section, the partial ones (``emulator.plant``, ``--plant FILE``) and the docs.
PLANT_KEYS: dict[str, tuple[str, str]] = {
    "J_m": ("inertia", "positive"), "J_l": ("inertia", "positive"), "D": ("damping", "nonneg"),
    "k1": ("stiffness", "positive"), "k2": ("cubic_stiffness", "nonneg"), "theta_B": ("angle", "positive"),
    "f_v": ("damping", "nonneg"), "f_c": ("torque", "nonneg"), "mu_k": ("dimensionless", "open_unit"),
    "alpha": ("inverse_speed", "positive"), "beta": ("inverse_speed", "nonneg"), "mgl": ("torque", "nonneg"),
}
PLANT_DEFAULTS = {"mgl": "0 N*m"}


def _plant_value(s: Section, name: str) -> float:
    dim, bound = PLANT_KEYS[name]
    if bound == "open_unit":
        value = s.number(name)
        if not 0.0 < value < 1.0:
            s.fail(s.key(name), f"must be in (0, 1), got {value}")
        return value
    return s.quantity(name, dim, default=PLANT_DEFAULTS.get(name), positive=bound == "positive",
                      nonneg=bound == "nonneg")


def _plant(s: Section) -> PlantParams:
    p = PlantParams(**{name: _plant_value(s, name) for name in PLANT_KEYS})
    s.done()
    return p


def plant_overrides(s: Section) -> tuple[tuple[str, float], ...]:
    """A partial ``plant:`` section (``emulator.plant``, the ``plant:`` of ``--plant FILE``): the keys it sets, in
    SI units, checked as the full section checks them."""
    out = []
    for name in s.data:
        if name not in PLANT_KEYS:
            hint = difflib.get_close_matches(str(name), list(PLANT_KEYS), n=1)
            s.fail(s.key(str(name)), "unknown plant key" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        out.append((str(name), _plant_value(s, str(name))))
    s.done()
    return tuple(out)


def merged_plant(base: PlantParams, overrides: tuple[tuple[str, float], ...]) -> PlantParams:
    """``base`` with the keys of a partial plant section replaced."""
    return dataclasses.replace(base, **dict(overrides)) if overrides else base


def emulated_plant(cfg: Config) -> PlantParams:
    """The plant the emulator simulates: ``plant:`` with ``emulator.plant``'s keys over it (the observers keep
    ``plant:``)."""
    return merged_plant(cfg.plant, cfg.emulator.plant)


def differing_keys(a: PlantParams, b: PlantParams) -> tuple[str, ...]:
    """The plant keys whose values differ between ``a`` and ``b``, in the table's order."""
    return tuple(k for k in PLANT_KEYS if getattr(a, k) != getattr(b, k))


def with_plant_file(cfg: Config, path: str | Path) -> Config:
    """``--plant FILE``: the configuration with the ``plant:`` section of FILE (e.g. ``hil identify``'s
    ``identified.yaml``, partial or whole) merged over its own. The emulated plant does not change: with no
    ``emulator.plant`` the emulator keeps simulating the file's own ``plant:``."""
    src = str(path)
    data = read_yaml(path)
    top = Section(src, "", data)
    keys = plant_overrides(top.section("plant"))
    for name in top.data:
        if name != "plant":
            top.used.add(str(name))  # identified.yaml also says where it came from: only plant: is merged
    if not keys:
        raise ConfigError(f"{src}: plant: sets no key")
    emulator = cfg.emulator
    if not emulator.plant:  # the emulator keeps what it simulated (the plant: of the file it reads)
        emulator = dataclasses.replace(emulator, plant=tuple((k, getattr(cfg.plant, k)) for k in PLANT_KEYS))
    return dataclasses.replace(cfg, plant=merged_plant(cfg.plant, keys), emulator=emulator,
                               plant_file=PlantSource(src, keys))


def _trajectory(s: Section, unit_dim: str) -> TrajectoryConfig:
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
        # a trapezoid of torque ramps in N*m/s (its "speed") and N*m/s^2, one of angle in rad/s and rad/s^2
        rate, rate2 = ("speed", "acceleration") if unit_dim == "angle" else ("torque_rate", "torque_rate^2")
        t = TrajectoryConfig(kind, offset, distance=s.quantity("distance", unit_dim),
                             v_max=s.quantity("v_max", rate, positive=True),
                             a_max=s.quantity("a_max", rate2, positive=True),
                             dwell=s.quantity("dwell", "time", nonneg=True))
    s.done()
    return t


def _drive(s: Section) -> DriveConfig:
    d = DriveConfig(
        node_id=s.integer("node_id", lo=1, hi=127),
        rated_torque=s.quantity("rated_torque", "torque", positive=True),
        torque_limit=s.quantity("torque_limit", "torque", positive=True),
        direction=s.integer("direction", default=1),
        offset=s.quantity("offset", "angle", default="0 rad"),
    )
    if d.direction not in (1, -1):
        s.fail(s.key("direction"), f"must be 1 or -1, got {d.direction}")
    if d.torque_limit > PERMILLE_SPAN * d.rated_torque:
        s.fail(s.key("torque_limit"), "exceeds the i16 per-mille range of the rated torque")
    s.done()
    return d


def _link(s: Section) -> LinkConfig:
    """``observer.link``: the tracking band, memory and prior of the ``link`` observer (checked by its design)."""
    d = LinkConfig()
    link = LinkConfig(band_low=s.quantity("band_low", "frequency", f"{d.band_low} Hz", positive=True),
                      band_high=s.quantity("band_high", "frequency", f"{d.band_high} Hz", positive=True),
                      memory=s.quantity("memory", "time", f"{d.memory} s", nonneg=True),
                      uncertainty=s.quantity("uncertainty", "dimensionless", f"{100 * d.uncertainty:g} %",
                                             positive=True))
    if link.band_low > 0.5 * link.band_high:
        s.fail(s.key("band_low"), f"must be at most half of band_high ({link.band_high:g} Hz)")
    s.done()
    return link


def parse_config(data: object, source: str = "<config>", trace: dict[str, KeyRead] | None = None) -> Config:
    """Validate an already-parsed YAML document (see :func:`load_config`); ``trace`` collects every key read."""
    top = Section(source, "", data, trace)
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
        run=tuple(ObserverKind(r) for r in run),
        acceleration=s.choice("acceleration", AccelFilter, "second_difference"),
        lowpass_cutoff=s.quantity("lowpass_cutoff", "frequency", "200 Hz", positive=True),
        link=_link(s.section("link", {})),
    )
    if not observer.epsilon > 0:
        s.fail(s.key("epsilon"), f"must be > 0, got {observer.epsilon}")
    s.done()

    s = top.section("loop")
    loop = LoopConfig(
        rate=s.quantity("rate", "frequency", positive=True),
        duration=_duration(s),
        wait=s.choice("wait", WaitStrategy, "sleep_spin"),
        spin_margin=s.quantity("spin_margin", "time", "200 us", nonneg=True),
        tpdo_deadline=s.quantity("tpdo_deadline", "time", positive=True),
        **_cpu(s),
        rt_priority=s.integer("rt_priority", default=0, lo=0, hi=99),
        cpu_latency=_cpu_latency(s),
    )
    if loop.rt_priority and loop.wait is WaitStrategy.SPIN:
        s.fail(s.key("rt_priority"), "with wait: spin the kernel's RT throttling stalls the loop ~50 ms every second "
                                     "(REFERENCE.md §4): use wait: sleep_spin or sleep")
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
                          tpdo_holdover=_holdover(s, loop.rate),
                          tx_full_cycles=s.integer("tx_full_cycles", default=3, lo=1, hi=1000))
    s.done()

    s = top.section("bus")
    interface = s.string("interface")
    channel = str(s.raw("channel"))
    bitrate = s.quantity("bitrate", "bitrate", positive=True)
    port = s.integer("port", default=0, lo=0, hi=65535)
    if interface not in INTERFACES:
        s.fail(s.key("interface"), f"unsupported interface {interface!r} ({', '.join(INTERFACES)})")
    bus = BusConfig(BusInterface(interface), channel, bitrate, port)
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
        pdo=parse_pdo(s),
        sample_latency=s.quantity("sample_latency", "time", "0 us", nonneg=True),
    )
    if drives.motor.node_id == drives.load.node_id:
        s.fail(s.key("load.node_id"), f"duplicates the motor's node ID {drives.motor.node_id}")
    if drives.heartbeat > 65.535:
        s.fail(s.key("heartbeat"), "exceeds 65535 ms (object 0x1017 is u16)")
    s.done()

    sensors = parse_sensors(top.section("sensors", {}), drives)
    if observer.acceleration is AccelFilter.ACCELEROMETER and sensors.accelerometer is None:
        raise ConfigError(f"{source}: observer.acceleration: accelerometer needs a sensors.accelerometer section")

    s = top.section("emulator", {})
    faults = s.raw("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        s.fail(s.key("faults"), f"expected a list of fault specs, got {faults!r}")
    specs = []
    for i, text in enumerate(faults):
        try:
            specs.append(parse_fault(text))
        except ConfigError as exc:
            s.fail(f"{s.key('faults')}[{i}]", str(exc))
    emulator = EmulatorConfig(mode=s.choice("mode", EmulatorMode, "lockstep"), faults=tuple(specs),
                              seed=s.integer("seed", default=1, lo=0),
                              drive_profile=s.choice("drive_profile", DriveProfile, "project"),
                              rt_priority=s.integer("rt_priority", default=20, lo=0, hi=99),
                              cpu=s.choice("cpu", EmulatorCpu, "loop"),
                              reply_time=s.quantity("reply_time", "time", "250 us", positive=True),
                              plant=plant_overrides(s.section("plant", {})),
                              torque_noise=s.quantity("torque_noise", "torque", "0 N*m", nonneg=True))
    if emulator.plant:
        try:
            merged_plant(plant, emulator.plant)
        except (TypeError, ValueError) as exc:  # pragma: no cover - the keys are checked above
            s.fail(s.key("plant"), str(exc))
    if not drives.sample_latency < emulator.reply_time < loop.tpdo_deadline:
        s.fail(s.key("reply_time"), f"{emulator.reply_time * 1e6:g} us must lie after drives.sample_latency "
                                    f"({drives.sample_latency * 1e6:g} us: a drive answers once it has sampled) and "
                                    f"inside loop.tpdo_deadline ({loop.tpdo_deadline * 1e6:g} us)")
    s.done()

    s = top.section("log", {})
    try:
        split_time, split_size = parse_split(s.raw("split", "none"))
    except ValueError as exc:
        s.fail(s.key("split"), str(exc))
    log = LogConfig(split_time, split_size, bits_to_bytes(s.quantity("min_free", "data size", "64 MB", nonneg=True)))
    s.done()
    identify = _identify(top.section("identify", {}), loop.rate, controller.torque_limit)
    top.done()
    return Config(source, plant, encoder, observer, loop, controller, safety, bus, drives, emulator, sensors, log,
                  identify)


def _identify(s: Section, rate: float, torque_limit: float) -> IdentifyConfig:
    """``identify:``: the experiments of ``hil identify``, every key optional."""
    d = IdentifyConfig()
    limit = s.quantity("torque_limit", "torque", f"{torque_limit} N*m", positive=True)
    if limit > torque_limit:
        s.fail(s.key("torque_limit"), f"{limit:g} N*m exceeds controller.torque_limit ({torque_limit:g} N*m)")
    f, df = s.section("friction", {}), d.friction
    friction = FrictionExperiment(
        speed_min=f.quantity("speed_min", "speed", f"{df.speed_min} rad/s", positive=True),
        speed_max=f.quantity("speed_max", "speed", f"{df.speed_max} rad/s", positive=True),
        levels=f.integer("levels", df.levels, lo=2, hi=64),
        plateau=f.quantity("plateau", "time", f"{df.plateau} s", positive=True),
        settle=f.quantity("settle", "time", f"{df.settle} s", nonneg=True),
        acceleration=f.quantity("acceleration", "acceleration", f"{df.acceleration} rad/s^2", positive=True),
        bandwidth=f.quantity("bandwidth", "frequency", f"{df.bandwidth} Hz", positive=True))
    if friction.bandwidth >= 0.1 * rate:
        f.fail(f.key("bandwidth"), f"must be below a tenth of loop.rate ({0.1 * rate:g} Hz)")
    if not friction.speed_min < friction.speed_max:
        f.fail(f.key("speed_min"), f"must be below speed_max ({friction.speed_max:g} rad/s)")
    if not friction.settle < friction.plateau:
        f.fail(f.key("settle"), f"must be shorter than the plateau ({friction.plateau:g} s)")
    f.done()
    r, dr = s.section("frf", {}), d.frf
    frf = FrfExperiment(
        band_low=r.quantity("band_low", "frequency", f"{dr.band_low} Hz", positive=True),
        band_high=r.quantity("band_high", "frequency", f"{min(dr.band_high, 0.45 * rate):g} Hz", positive=True),
        resolution=r.quantity("resolution", "frequency", f"{dr.resolution} Hz", positive=True),
        periods=r.integer("periods", dr.periods, lo=2, hi=1000),
        amplitude=r.quantity("amplitude", "torque", f"{dr.amplitude} N*m", positive=True),
        drift=r.quantity("drift", "speed", f"{dr.drift} rad/s", nonneg=True),
        settle=r.quantity("settle", "time", f"{dr.settle} s", positive=True),
        kp=r.quantity("kp", "stiffness", f"{dr.kp} N*m/rad", nonneg=True),
        kd=r.quantity("kd", "damping", f"{dr.kd} N*m*s/rad", nonneg=True))
    if not frf.resolution <= frf.band_low < frf.band_high <= 0.5 * rate:
        r.fail(r.key("band_high"), f"needs resolution <= band_low < band_high <= Nyquist ({0.5 * rate:g} Hz), got "
                                   f"{frf.resolution:g}, {frf.band_low:g}, {frf.band_high:g} Hz")
    period = rate / frf.resolution
    if abs(period - round(period)) > 1e-9 * period:
        r.fail(r.key("resolution"), f"the multisine's period (1/{frf.resolution:g} Hz) must be a whole number of "
                                    f"loop periods at {rate:g} Hz")
    r.done()
    v, dv = s.section("validation", {}), d.validation
    validation = ValidationExperiment(
        duration=v.quantity("duration", "time", f"{dv.duration} s", positive=True),
        amplitude=v.quantity("amplitude", "angle", f"{dv.amplitude} rad", positive=True))
    v.done()
    t, dt = s.section("fit", {}), d.fit
    fit = FitOptions(segment=t.quantity("segment", "time", f"{dt.segment} s", positive=True),
                     starts=t.integer("starts", dt.starts, lo=1, hi=50),
                     max_interval=t.quantity("max_interval", "dimensionless", f"{100 * dt.max_interval:g} %",
                                             positive=True))
    t.done()
    out = IdentifyConfig(window=s.quantity("window", "angle", f"{d.window} rad", positive=True),
                         torque_limit=limit, friction=friction, frf=frf, validation=validation, fit=fit)
    if out.validation.amplitude >= out.window:
        v.fail(v.key("amplitude"), f"must lie inside identify.window ({out.window:g} rad)")
    s.done()
    return out


def with_bus(cfg: Config, *, interface: str | None = None, channel: str | None = None,
             bitrate: float | None = None, port: int | None = None) -> Config:
    """The configuration with the bus options of the command line (``-i -c -b --port``, as python-can's tools)."""
    bus = cfg.bus
    if interface is not None:
        if interface not in INTERFACES:
            raise ConfigError(f"-i/--interface: unsupported interface {interface!r} ({', '.join(INTERFACES)})")
        bus = dataclasses.replace(bus, interface=BusInterface(interface))
    if channel is not None:
        if not channel:
            raise ConfigError("-c/--channel: empty")
        bus = dataclasses.replace(bus, channel=channel)
    if bitrate is not None:
        if not bitrate > 0:
            raise ConfigError(f"-b/--bitrate: must be > 0 bit/s, got {bitrate:g}")
        bus = dataclasses.replace(bus, bitrate=float(bitrate))
    if port is not None:
        if not 0 <= port <= 65535:
            raise ConfigError(f"--port: must be in [0, 65535], got {port}")
        bus = dataclasses.replace(bus, port=port)
    return dataclasses.replace(cfg, bus=bus)


def _holdover(s: Section, rate: float) -> float:
    """``safety.tpdo_holdover``: a time (``5 ms``). The count of cycles it was before (``3 cycles``, in the
    configurations recorded in older run logs) reads as that many loop periods: the same stop, at the N+1-th cycle."""
    value = s.raw("tpdo_holdover", "5 ms")
    if isinstance(value, str):
        try:
            si, dim = parse_quantity(value)
        except ValueError as exc:
            s.fail(s.key("tpdo_holdover"), str(exc))
        if dim == "cycles" and si >= 0 and si == int(si):
            return si / rate
    if isinstance(value, int | float) and not isinstance(value, bool):
        s.fail(s.key("tpdo_holdover"), f"needs a unit of time (e.g. '5 ms'), got {value!r}")
    return s.quantity("tpdo_holdover", "time", "5 ms", nonneg=True)


def _cpu_latency(s: Section) -> float | None:
    """``loop.cpu_latency``: none, or the longest wake-up latency the CPUs may have during the run (e.g. 0 us)."""
    value = s.raw("cpu_latency", "none")
    if isinstance(value, str) and value.strip().lower() == "none":
        return None
    latency = s.quantity("cpu_latency", "time", nonneg=True)
    if latency > 2e-3:
        s.fail(s.key("cpu_latency"), f"{value} is longer than the idle states it would rule out (<= 2 ms, or none)")
    return latency


def _duration(s: Section) -> float:
    """``loop.duration``: a time, or ``inf`` (until SIGINT/SIGTERM)."""
    value = s.raw("duration", "10 s")
    if value == math.inf or (isinstance(value, str) and value.strip().lower() in ("inf", ".inf")):
        return math.inf
    return s.quantity("duration", "time", positive=True)


def parse_split(value: object) -> tuple[float, float]:
    """``log.split`` / ``--split``: ``none``, a time (``"10 min"``) or a size (``"500 MB"``) → (s, bytes).

    Raises ValueError with a short reason.
    """
    if value is None or value is False or (isinstance(value, str) and value.strip().lower() in ("none", "off")):
        return 0.0, 0.0
    si, dim = parse_quantity(value)
    if dim not in ("time", "data size"):
        raise ValueError(f"expected a time such as '10 min' or a size such as '500 MB', got {value!r}")
    if not si > 0:
        raise ValueError(f"must be > 0, got {value!r}")
    return (si, 0.0) if dim == "time" else (0.0, bits_to_bytes(si))


def _cpu(s: Section) -> dict[str, Any]:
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


def _gain(s: Section) -> tuple[float, float, float, float]:
    value = s.raw("gain")
    dims = ("frequency", "frequency^2", "frequency", "frequency^2")
    if not isinstance(value, list) or len(value) != 4:
        s.fail(s.key("gain"), f"expected 4 entries [1/s, 1/s^2, 1/s, 1/s^2], got {value!r}")
    out = []
    for i, (item, dim) in enumerate(zip(value, dims, strict=True)):
        try:
            si, got = parse_quantity(item)
        except ValueError as exc:
            s.fail(f"{s.key('gain')}[{i}]", str(exc))
        if got != dim:
            s.fail(f"{s.key('gain')}[{i}]", f"unit of {item!r} is a {got}, expected {'1/s' if dim == 'frequency' else '1/s^2'}")
        out.append(si)
    return (out[0], out[1], out[2], out[3])


def read_yaml(path: str | Path) -> object:
    """``yaml.safe_load`` of a file, every failure a one-line ConfigError naming it."""
    src = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not a UTF-8 text file") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{src}: not valid YAML{where}") from None


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML configuration file (``yaml.safe_load`` only)."""
    return parse_config(read_yaml(path), str(path))


def with_overrides(cfg: Config, *, rate: float | None = None, duration: float | None = None,
                   mode: EmulatorMode | None = None, faults: tuple[FaultSpec, ...] = (),
                   split: str | None = None) -> Config:
    """The configuration with command-line overrides applied (``hil run``; replay applies the recorded ones).

    ``duration`` may be ``math.inf``; ``split`` is ``--split`` (see :func:`parse_split`).
    """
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
    log = cfg.log
    if split is not None:
        try:
            split_time, split_size = parse_split(split)
        except ValueError as exc:
            raise ConfigError(f"--split: {exc}") from None
        log = dataclasses.replace(log, split_time=split_time, split_size=split_size)
    return dataclasses.replace(cfg, loop=loop, emulator=emulator, log=log)
