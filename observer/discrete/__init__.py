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
           "kind_gain", "make_observer"]

_NONLINEARITY = {
    ObserverKind.PROPOSED: Nonlinearity.FULL,
    ObserverKind.CONVENTIONAL: Nonlinearity.STIFFNESS_ONLY,
    ObserverKind.LUENBERGER: Nonlinearity.LINEAR,
    ObserverKind.INTEGRATED: Nonlinearity.LINEAR,  # its link side needs no motor model: the cheapest one
}


def kind_gain(kind: ObserverKind, gain: Sequence[float]) -> tuple[float, float, float, float]:
    """The gain ``kind`` runs with: ``gain`` itself, or for ``integrated`` its motor side only (L1 = L2 = 0, so
    that the link side is y2 integrated twice from the start: fed the load encoder's second difference, it
    reproduces the encoder)."""
    g = tuple(float(x) for x in gain)
    if kind == ObserverKind.INTEGRATED:
        return 0.0, 0.0, g[2], g[3]
    return g[0], g[1], g[2], g[3]


def make_observer(kind: ObserverKind, params: PlantParams, gain: Sequence[float], dt: float) -> Observer:
    """Build the observer ``kind`` with gain L = ``gain`` [1/s, 1/s², 1/s, 1/s²] at sample period ``dt`` [s].

    The rigid baseline ignores ``gain``. Raises :class:`ConfigError` for a gain that is not 4 finite numbers
    or a period that is not finite and > 0.
    """
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"observer: dt must be a finite period > 0 s, got {dt!r}")
    if len(gain) != 4 or not all(math.isfinite(float(g)) for g in gain):
        raise ConfigError(f"observer: gain must be 4 finite numbers [1/s, 1/s^2, 1/s, 1/s^2], got {list(gain)!r}")
    name = ObserverKind(kind).value
    if kind == ObserverKind.RIGID:
        return RigidObserver(name, dt)
    if kind == ObserverKind.LINK:
        raise ConfigError("observer: link is built from its design (observer.discrete.link.design_link)")
    return ImplicitObserver(name, params, kind_gain(kind, gain), dt, _NONLINEARITY[ObserverKind(kind)])
