"""Fault specifications for the emulated drives, and their per-node injection.

Spec syntax (config ``emulator.faults`` or ``sim-plant --fault``): ``kind:key=value,key=value``, e.g.
``drop_tpdo:node=1,fraction=0.1``, ``drop_tpdo:node=2,at=2.0,count=5``, ``delay_tpdo:node=1,us=800``,
``wrong_dlc:node=2,at=1.0``, ``silent:node=1,at=3.0``, ``emcy:node=1,at=2.0,code=0x2300``,
``encoder_glitch:node=2,at=1.5,counts=1000``, ``duplicate_tpdo:node=1,at=1.0``, ``boot_in_fault:node=1``,
``leave_enabled:node=1,at=2.0``. Times ``at`` are seconds of plant time; ``count`` is a number of TPDOs
(default 1 for one-shot kinds, unlimited for ``drop_tpdo`` with ``fraction`` and for ``delay_tpdo``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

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


class TpdoAction(enum.IntFlag):
    """What the fault layer does to one TPDO (flags combine)."""

    SEND = 0
    DROP = 1
    DELAY = 2
    WRONG_DLC = 4
    DUPLICATE = 8


UNLIMITED = -1

# Keys each kind accepts besides ``node`` and ``at``.
_KEYS: dict[FaultKind, frozenset[str]] = {
    FaultKind.DROP_TPDO: frozenset({"fraction", "count"}),
    FaultKind.DELAY_TPDO: frozenset({"us", "count"}),
    FaultKind.WRONG_DLC: frozenset({"count"}),
    FaultKind.SILENT: frozenset(),
    FaultKind.EMCY: frozenset({"code"}),
    FaultKind.ENCODER_GLITCH: frozenset({"counts"}),
    FaultKind.DUPLICATE_TPDO: frozenset({"count"}),
    FaultKind.BOOT_IN_FAULT: frozenset(),
    FaultKind.LEAVE_ENABLED: frozenset(),
}


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """One parsed fault. ``at`` [s of plant time]; ``delay`` [s]; ``count`` TPDOs (``UNLIMITED`` = -1)."""

    kind: FaultKind
    node: int
    at: float = 0.0
    count: int = 1
    fraction: float = 1.0
    delay: float = 0.0
    code: int = 0x1000
    counts: int = 0
    text: str = ""


def _number(spec: str, key: str, value: str) -> float:
    try:
        x = float(int(value, 0)) if value.lower().startswith("0x") else float(value)
    except ValueError:
        raise ConfigError(f"fault {spec!r}: {key}={value!r} is not a number") from None
    if not math.isfinite(x):
        raise ConfigError(f"fault {spec!r}: {key}={value!r} is not finite")
    return x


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
        if key not in _KEYS[kind] | {"node", "at"}:
            allowed = ", ".join(sorted(_KEYS[kind] | {"node", "at"}))
            raise ConfigError(f"fault {spec!r}: unknown key {key!r} for {kind.name.lower()} (allowed: {allowed})")
        if key in values:
            raise ConfigError(f"fault {spec!r}: key {key!r} given twice")
        values[key] = value.strip()
    if "node" not in values:
        raise ConfigError(f"fault {spec!r}: missing node=<id>")
    node = _integer(spec, "node", values["node"])
    if not 1 <= node <= 127:
        raise ConfigError(f"fault {spec!r}: node must be in [1, 127], got {node}")
    at = _number(spec, "at", values.get("at", "0"))
    if at < 0:
        raise ConfigError(f"fault {spec!r}: at must be >= 0, got {at}")
    fraction = _number(spec, "fraction", values.get("fraction", "1"))
    if not 0.0 <= fraction <= 1.0:
        raise ConfigError(f"fault {spec!r}: fraction must be in [0, 1], got {fraction}")
    unlimited_default = (kind is FaultKind.DROP_TPDO and "fraction" in values) or kind is FaultKind.DELAY_TPDO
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
    return FaultSpec(kind, node, at, count, fraction, delay, code, counts, spec.strip())


def parse_faults(specs: Sequence[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault(s) for s in specs)


_ONE_SHOT = frozenset({FaultKind.SILENT, FaultKind.EMCY, FaultKind.ENCODER_GLITCH, FaultKind.LEAVE_ENABLED})
_TPDO_FLAG = {FaultKind.DROP_TPDO: TpdoAction.DROP, FaultKind.DELAY_TPDO: TpdoAction.DELAY,
              FaultKind.WRONG_DLC: TpdoAction.WRONG_DLC, FaultKind.DUPLICATE_TPDO: TpdoAction.DUPLICATE}


class NodeFaults:
    """The faults of one node, stepped once per SYNC with the plant time ``t`` of that SYNC."""

    def __init__(self, specs: Sequence[FaultSpec], rng: np.random.Generator) -> None:
        self.specs = tuple(specs)
        self._left = [s.count for s in self.specs]
        self._fired = [False] * len(self.specs)
        self._rng = rng
        self.silent = False
        self._pending_events = any(s.kind in _ONE_SHOT for s in self.specs)
        self._tpdo_faults = any(s.kind in _TPDO_FLAG for s in self.specs)

    @property
    def boot_in_fault(self) -> bool:
        return any(s.kind is FaultKind.BOOT_IN_FAULT for s in self.specs)

    @property
    def delay(self) -> float:
        return max((s.delay for s in self.specs if s.kind is FaultKind.DELAY_TPDO), default=0.0)

    def events(self, t: float) -> list[FaultSpec]:
        """One-shot faults (silent, emcy, encoder glitch, leave enabled) that fire at this SYNC."""
        out: list[FaultSpec] = []
        if not self._pending_events:
            return out
        for i, s in enumerate(self.specs):
            if s.kind in _ONE_SHOT and not self._fired[i] and t >= s.at - 1e-12:
                self._fired[i] = True
                if s.kind is FaultKind.SILENT:
                    self.silent = True
                out.append(s)
        return out

    def tpdo_action(self, t: float) -> TpdoAction:
        """What happens to this SYNC's TPDO. Counts are consumed only by TPDOs actually affected."""
        action = TpdoAction.SEND
        if not self._tpdo_faults:
            return action
        for i, s in enumerate(self.specs):
            flag = _TPDO_FLAG.get(s.kind)
            if flag is None or self._left[i] == 0 or t < s.at - 1e-12:
                continue
            if s.kind is FaultKind.DROP_TPDO and s.fraction < 1.0 and self._rng.random() >= s.fraction:
                continue
            if self._left[i] > 0:
                self._left[i] -= 1
            action |= flag
        return action
