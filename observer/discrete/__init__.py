"""Discrete observers on the sample instants behind one interface (see :mod:`observer.discrete.base` for the semantics)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from observer.discrete.base import Estimate, Observer
from observer.discrete.implicit import ImplicitObserver, Nonlinearity, RigidObserver
from observer.errors import ConfigError
from observer.kinds import ObserverKind
from observer.params import PlantParams

__all__ = ["Estimate", "ImplicitObserver", "Nonlinearity", "Observer", "ObserverKind", "RigidObserver",
           "make_observer"]

_NONLINEARITY = {
    ObserverKind.PROPOSED: Nonlinearity.FULL,
    ObserverKind.CONVENTIONAL: Nonlinearity.STIFFNESS_ONLY,
    ObserverKind.LUENBERGER: Nonlinearity.LINEAR,
}


def make_observer(kind: ObserverKind, params: PlantParams, gain: Sequence[float], dt: float) -> Observer:
    """Build the observer ``kind`` with gain L = ``gain`` [1/s, 1/s², 1/s, 1/s²] at sample period ``dt`` [s].

    The rigid baseline ignores ``gain``. Raises :class:`ConfigError` for a gain that is not 4 finite numbers
    or a period that is not finite and > 0.
    """
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"observer: dt must be a finite period > 0 s, got {dt!r}")
    if len(gain) != 4 or not all(math.isfinite(float(g)) for g in gain):
        raise ConfigError(f"observer: gain must be 4 finite numbers [1/s, 1/s^2, 1/s, 1/s^2], got {list(gain)!r}")
    name = ObserverKind(kind).name.lower()
    if kind == ObserverKind.RIGID:
        return RigidObserver(name, dt)
    return ImplicitObserver(name, params, gain, dt, _NONLINEARITY[ObserverKind(kind)])
