"""Injection of the parsed fault specs (:mod:`hil.config.faults`): per node into the emulated drives
(:class:`NodeFaults`), and the bus's error frames (:class:`BusFaults`)."""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from drivers.codec import Frame
from drivers.errframe import BUS_OFF_FRAME, ERROR_FRAMES
from hil.config.faults import UNLIMITED, FaultKind, FaultSpec


class TpdoAction(enum.IntFlag):
    """What the fault layer does to one TPDO (flags combine)."""

    SEND = 0
    DROP = 1
    DELAY = 2
    WRONG_DLC = 4
    DUPLICATE = 8


_ONE_SHOT = frozenset({FaultKind.SILENT, FaultKind.EMCY, FaultKind.ENCODER_GLITCH, FaultKind.LEAVE_ENABLED,
                       FaultKind.REBOOT, FaultKind.QUICK_STOP})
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
        self.shapes_tpdos = any(s.kind in _TPDO_FLAG for s in self.specs)  # tpdo_action can be other than SEND

    @property
    def boot_in_fault(self) -> bool:
        return any(s.kind is FaultKind.BOOT_IN_FAULT for s in self.specs)

    @property
    def delay(self) -> float:
        return max((s.delay for s in self.specs if s.kind is FaultKind.DELAY_TPDO), default=0.0)

    @property
    def pending(self) -> bool:
        """One-shot faults are configured: :meth:`events` has something to look at."""
        return self._pending_events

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
        if not self.shapes_tpdos:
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


MAX_BURST = 10  # error frames per SYNC at most (after a long gap between SYNCs, not a burst of the whole gap)


class BusFaults:
    """The error frames the master's controller reports (``error_frames``, ``bus_off``), stepped once per SYNC
    with its plant time: ``error_frames`` sends one frame per 1/rate since ``at`` (the first at ``at``)."""

    def __init__(self, specs: Sequence[FaultSpec]) -> None:
        self.specs = tuple(s for s in specs if s.kind in (FaultKind.ERROR_FRAMES, FaultKind.BUS_OFF))
        self._sent = [0] * len(self.specs)
        self.pending = bool(self.specs)

    def frames(self, t: float) -> list[Frame]:
        out: list[Frame] = []
        for i, s in enumerate(self.specs):
            if t < s.at - 1e-12:
                continue
            if s.kind is FaultKind.BUS_OFF:
                due = 1
            else:
                due = math.floor((t - s.at) * s.rate + 1e-9) + 1
                if s.count != UNLIMITED:
                    due = min(due, s.count)
            n = min(due - self._sent[i], MAX_BURST)
            if n > 0:
                frame = BUS_OFF_FRAME if s.kind is FaultKind.BUS_OFF else ERROR_FRAMES[s.error_class]
                out += [frame] * n
                self._sent[i] = due
        return out


class Outgoing(NamedTuple):
    """A frame to send, ``delay_ns`` after now (fault injection delays TPDOs). A tuple: built at every SYNC."""

    frame: Frame
    delay_ns: int = 0


def shape(action: TpdoAction, frames: Sequence[Frame], delay: float) -> list[Outgoing]:
    """What the fault layer makes of one SYNC's TPDOs under ``action`` (``delay`` [s] for DELAY)."""
    if not action:
        return [Outgoing(f) for f in frames]
    if action & TpdoAction.DROP:
        return []
    if action & TpdoAction.WRONG_DLC:
        frames = [Frame(f.arbitration_id, f.data[:-1]) for f in frames]
    delay_ns = round(delay * 1e9) if action & TpdoAction.DELAY else 0
    return [Outgoing(f, delay_ns) for f in frames for _ in range(2 if action & TpdoAction.DUPLICATE else 1)]
