"""The fault-spec grammar of the emulated drives (``emulator.faults``, ``sim-plant --fault``), parsed once into
typed :class:`FaultSpec` records; the emulator injects them (``sim_plant.faults``).

Spec syntax (config ``emulator.faults`` or ``sim-plant --fault``): ``kind:key=value,key=value``, e.g.
``drop_tpdo:node=1,fraction=0.1``, ``drop_tpdo:node=2,at=2.0,count=5``, ``delay_tpdo:node=1,us=800``,
``wrong_dlc:node=2,at=1.0``, ``silent:node=1,at=3.0``, ``emcy:node=1,at=2.0,code=0x2300``,
``encoder_glitch:node=2,at=1.5,counts=1000``, ``duplicate_tpdo:node=1,at=1.0``, ``boot_in_fault:node=1``,
``leave_enabled:node=1,at=2.0``. Times ``at`` are seconds of plant time; ``count`` is a number of TPDOs
(default 1 for one-shot kinds, unlimited for ``drop_tpdo`` with ``fraction`` and for ``delay_tpdo``).

The bus's own faults, the real bus's first troubles (no ``node``: they are the bus's):

- ``error_frames:at=1,rate=100Hz[,class=warning][,count=N]`` — the master's controller reports error frames at
  ``rate`` (``class`` one of ``bus_error``, ``warning``, ``passive``; :data:`drivers.errframe.ERROR_FRAMES`);
- ``bus_off:at=2`` — the controller reports bus-off;
- ``tx_full:at=2,duration=20ms`` — the master's sends fail with ``ENOBUFS`` for ``duration``, in its bus seam
  (:class:`drivers.faultbus.FullQueueBus`; not in the emulator, which only hears the master's frames).

And two of a drive's: ``reboot:node=2,at=2`` (it resets: boot-up message, pre-operational, factory PDOs) and
``quick_stop:node=1,at=2`` (it enters *quick stop active* on its own: zero torque). Rates take ``Hz``, durations
``s``, ``ms`` or ``us``.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errframe import ERROR_FRAMES
from observer.errors import ConfigError


class FaultKind(enum.IntEnum):
    DROP_TPDO = 1
    DELAY_TPDO = 2
    WRONG_DLC = 3
    SILENT = 4
    EMCY = 5
    ENCODER_GLITCH = 6
    DUPLICATE_TPDO = 7
    BOOT_IN_FAULT = 8
    LEAVE_ENABLED = 9
    ERROR_FRAMES = 10
    BUS_OFF = 11
    TX_FULL = 12
    REBOOT = 13
    QUICK_STOP = 14


BUS_KINDS = frozenset({FaultKind.ERROR_FRAMES, FaultKind.BUS_OFF, FaultKind.TX_FULL})  # no node: the bus's
BUS = 0  # FaultSpec.node of a bus fault


UNLIMITED = -1

# Keys each kind accepts besides ``node`` and ``at``.
KEYS: dict[FaultKind, frozenset[str]] = {
    FaultKind.DROP_TPDO: frozenset({"fraction", "count"}),
    FaultKind.DELAY_TPDO: frozenset({"us", "count"}),
    FaultKind.WRONG_DLC: frozenset({"count"}),
    FaultKind.SILENT: frozenset(),
    FaultKind.EMCY: frozenset({"code"}),
    FaultKind.ENCODER_GLITCH: frozenset({"counts"}),
    FaultKind.DUPLICATE_TPDO: frozenset({"count"}),
    FaultKind.BOOT_IN_FAULT: frozenset(),
    FaultKind.LEAVE_ENABLED: frozenset(),
    FaultKind.ERROR_FRAMES: frozenset({"rate", "class", "count"}),
    FaultKind.BUS_OFF: frozenset(),
    FaultKind.TX_FULL: frozenset({"duration"}),
    FaultKind.REBOOT: frozenset(),
    FaultKind.QUICK_STOP: frozenset(),
}
_UNITS = {"rate": {"hz": 1.0, "": 1.0}, "duration": {"s": 1.0, "ms": 1e-3, "us": 1e-6}}


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One parsed fault. ``at`` [s of plant time]; ``delay`` [s]; ``count`` TPDOs or error frames (``UNLIMITED`` =
    -1); ``rate`` [Hz] and ``error_class`` of error frames; ``duration`` [s] of a full transmit queue; ``node`` is
    :data:`BUS` for the bus's own faults."""

    kind: FaultKind
    node: int
    at: float = 0.0
    count: int = 1
    fraction: float = 1.0
    delay: float = 0.0
    code: int = 0x1000
    counts: int = 0
    text: str = ""
    rate: float = 0.0
    duration: float = 0.0
    error_class: str = ""

    @property
    def on_bus(self) -> bool:
        return self.kind in BUS_KINDS


def _number(spec: str, key: str, value: str) -> float:
    try:
        x = float(int(value, 0)) if value.lower().startswith("0x") else float(value)
    except ValueError:
        raise ConfigError(f"fault {spec!r}: {key}={value!r} is not a number") from None
    if not math.isfinite(x):
        raise ConfigError(f"fault {spec!r}: {key}={value!r} is not finite")
    return x


def _quantity(spec: str, key: str, value: str) -> float:
    """A rate [Hz] or duration [s] with its unit (``100Hz``, ``20ms``; a rate may go without)."""
    text = value.strip().lower()
    units = _UNITS[key]
    for unit in sorted(units, key=len, reverse=True):
        if unit and text.endswith(unit):
            return _number(spec, key, text[: -len(unit)].strip()) * units[unit]
    if "" in units:
        return _number(spec, key, text)
    raise ConfigError(f"fault {spec!r}: {key}={value!r} needs a unit ({', '.join(u for u in units if u)})")


def _integer(spec: str, key: str, value: str) -> int:
    try:
        return int(value, 0)
    except ValueError:
        raise ConfigError(f"fault {spec!r}: {key}={value!r} is not an integer") from None


def parse_fault(spec: str) -> FaultSpec:
    """Parse one fault spec; a bad spec raises a one-line :class:`ConfigError` naming it."""
    head, _, rest = spec.strip().partition(":")
    try:
        kind = FaultKind[head.strip().upper()]
    except KeyError:
        options = ", ".join(k.name.lower() for k in FaultKind)
        raise ConfigError(f"fault {spec!r}: unknown kind {head!r} (one of: {options})") from None
    values: dict[str, str] = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not value.strip():
            raise ConfigError(f"fault {spec!r}: expected key=value, got {item!r}")
        if key not in KEYS[kind] | {"node", "at"}:
            allowed = ", ".join(sorted(KEYS[kind] | {"node", "at"}))
            raise ConfigError(f"fault {spec!r}: unknown key {key!r} for {kind.name.lower()} (allowed: {allowed})")
        if key in values:
            raise ConfigError(f"fault {spec!r}: key {key!r} given twice")
        values[key] = value.strip()
    if kind in BUS_KINDS:
        if "node" in values:
            raise ConfigError(f"fault {spec!r}: {kind.name.lower()} is the bus's, not a node's (no node=)")
        node = BUS
    elif "node" not in values:
        raise ConfigError(f"fault {spec!r}: missing node=<id>")
    else:
        node = _integer(spec, "node", values["node"])
        if not 1 <= node <= 127:
            raise ConfigError(f"fault {spec!r}: node must be in [1, 127], got {node}")
    at = _number(spec, "at", values.get("at", "0"))
    if at < 0:
        raise ConfigError(f"fault {spec!r}: at must be >= 0, got {at}")
    fraction = _number(spec, "fraction", values.get("fraction", "1"))
    if not 0.0 <= fraction <= 1.0:
        raise ConfigError(f"fault {spec!r}: fraction must be in [0, 1], got {fraction}")
    unlimited_default = ((kind is FaultKind.DROP_TPDO and "fraction" in values) or kind is FaultKind.DELAY_TPDO
                         or kind is FaultKind.ERROR_FRAMES)
    count = _integer(spec, "count", values["count"]) if "count" in values else (UNLIMITED if unlimited_default else 1)
    if count < 1 and count != UNLIMITED:
        raise ConfigError(f"fault {spec!r}: count must be >= 1, got {count}")
    delay = _number(spec, "us", values.get("us", "0")) / 1e6
    if kind is FaultKind.DELAY_TPDO and not delay > 0:
        raise ConfigError(f"fault {spec!r}: delay_tpdo needs us=<microseconds> > 0")
    code = _integer(spec, "code", values.get("code", "0x1000"))
    if not 0x1000 <= code <= 0xFFFF:
        raise ConfigError(f"fault {spec!r}: code must be an EMCY error code in [0x1000, 0xFFFF], got 0x{code:X}")
    counts = _integer(spec, "counts", values.get("counts", "0"))
    if kind is FaultKind.ENCODER_GLITCH and counts == 0:
        raise ConfigError(f"fault {spec!r}: encoder_glitch needs counts=<n> != 0")
    rate = _quantity(spec, "rate", values["rate"]) if "rate" in values else 0.0
    if kind is FaultKind.ERROR_FRAMES and not rate > 0:
        raise ConfigError(f"fault {spec!r}: error_frames needs rate=<Hz> > 0")
    duration = _quantity(spec, "duration", values["duration"]) if "duration" in values else 0.0
    if kind is FaultKind.TX_FULL and not duration > 0:
        raise ConfigError(f"fault {spec!r}: tx_full needs duration=<time> > 0 (e.g. duration=20ms)")
    error_class = values.get("class", "warning" if kind is FaultKind.ERROR_FRAMES else "")
    if kind is FaultKind.ERROR_FRAMES and error_class not in ERROR_FRAMES:
        raise ConfigError(f"fault {spec!r}: class={error_class!r} is not one of {', '.join(ERROR_FRAMES)}")
    return FaultSpec(kind, node, at, count, fraction, delay, code, counts, spec.strip(), rate, duration, error_class)


def parse_faults(specs: Sequence[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(s) for s in specs)


def tx_full_windows(specs: Sequence[FaultSpec]) -> tuple[tuple[float, float], ...]:
    """(at [s of plant time], duration [s]) of each ``tx_full`` fault: the windows of the master's full transmit
    queue (:class:`drivers.faultbus.FullQueueBus`)."""
    return tuple((f.at, f.duration) for f in specs if f.kind is FaultKind.TX_FULL)
