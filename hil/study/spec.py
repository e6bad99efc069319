"""The study spec (``hil study --spec STUDY.yaml``): YAML → a frozen :class:`StudySpec`, checked key by key.

::

    duration: 5 s                       # every case (default: the configuration's loop.duration); > 1 s
    observers: [proposed, conventional] # optional: observer.run of every case
    gains:                              # optional: named gains, a grid axis "gain" (sets observer.gain)
      table2: [324.77 1/s, 302.86 1/s^2, 160.21 1/s, 667.88 1/s^2]
    grid:                               # full factorial over configuration keys, values as the config writes them
      loop.rate: [500 Hz, 1000 Hz]
      observer.acceleration: [second_difference, lowpass]
    random:                             # Monte Carlo: samples at the base values of the grid keys
      samples: 200
      seed: 1
      at: base                          # or every_grid_case: each sample at every grid combination
      plant.k1: {scale: [0.8, 1.2]}     # uniform factor on the configured value
      encoder.noise: {uniform: [0 counts, 2 counts]}   # uniform between two values (units as the config's)

Only the structure is checked here; whether a key exists and a value fits it is the configuration loader's
verdict, asked per value by :mod:`hil.study.cases` before anything runs.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hil.analysis.scoring import SETTLE
from hil.config import OBSERVER_NAMES
from hil.config.section import Section
from observer.errors import ConfigError
from observer.kinds import ObserverKind

GAIN_AXIS = "gain"  # the grid axis of the named gains
# Keys the spec sets otherwise (or that an in-process lockstep study fixes), with what to write instead.
RESERVED = {
    "loop.duration": "give it as `duration:`",
    "observer.run": "give the observers as `observers:`",
    "observer.gain": "name the gains under `gains:` (a grid axis `gain`)",
    "emulator.mode": "every case is a lockstep run",
}
RESERVED_SECTIONS = {"bus": "every case runs in process, on no bus of the configuration"}


class DrawAt(enum.IntEnum):
    """Where the Monte Carlo samples run (``random.at``)."""

    BASE = 0  # at the configuration's values of the grid keys
    EVERY_GRID_CASE = 1  # each sample at every grid combination (e.g. one plant, every acceleration source)


class DrawKind(enum.IntEnum):
    """How a Monte Carlo key is drawn."""

    SCALE = 0  # a uniform factor on the configured value
    UNIFORM = 1  # uniform between two values


@dataclass(frozen=True, slots=True)
class Axis:
    """One grid axis: a configuration key (or :data:`GAIN_AXIS`) and its values as written in the spec."""

    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True, slots=True)
class Draw:
    """One Monte Carlo key: factors (SCALE) or values as written (UNIFORM) ``low`` ≤ x ≤ ``high``."""

    key: str
    kind: DrawKind
    low: Any
    high: Any


@dataclass(frozen=True, slots=True)
class StudySpec:
    source: str
    duration: float | None  # s; None: the configuration's loop.duration
    observers: tuple[ObserverKind, ...] | None
    gains: tuple[tuple[str, tuple[Any, ...]], ...]  # name → the 4 entries as written
    grid: tuple[Axis, ...]
    draws: tuple[Draw, ...]
    samples: int
    seed: int
    draws_at: DrawAt = DrawAt.BASE

    @property
    def keys(self) -> tuple[str, ...]:
        """Every varied key, grid first, in spec order (the results' columns)."""
        return tuple(a.key for a in self.grid) + tuple(d.key for d in self.draws)


def load_spec(path: str | Path) -> StudySpec:
    """Read and check a study spec (``yaml.safe_load``); every error is one :class:`ConfigError` naming the key."""
    src = str(path)
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{src}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{src}: not a UTF-8 text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise ConfigError(f"{src}: not valid YAML{f' at line {mark.line + 1}' if mark else ''}") from None
    return parse_spec(data, src)


def parse_spec(data: object, source: str = "<spec>") -> StudySpec:
    top = Section(source, "", data)
    duration = top.quantity("duration", "time", positive=True) if top.has("duration") else None
    if duration is not None and not duration > SETTLE:
        top.fail("duration", f"must exceed the {SETTLE:g} s after which errors count, got {duration:g} s")
    observers = _observers(top) if top.has("observers") else None
    gains = _gains(top.section("gains")) if top.has("gains") else ()
    grid = _grid(top.section("grid"), gains) if top.has("grid") else ()
    if gains and not top.has("grid"):
        grid = (Axis(GAIN_AXIS, tuple(n for n, _ in gains)),)
    draws: tuple[Draw, ...] = ()
    samples, seed = 0, 1
    draws_at = DrawAt.BASE
    if top.has("random"):
        r = top.section("random")
        samples = r.integer("samples", lo=1)
        seed = r.integer("seed", default=1, lo=0)
        draws_at = r.choice("at", DrawAt, "base")
        draws = tuple(_draw(r, k) for k in r.data if k not in ("samples", "seed", "at"))
        if not draws:
            r.fail("random", "names no key to draw")
        r.done()
    top.done()
    if not grid and not draws:
        top.fail("grid", "missing: a study needs a grid or a random part")
    for key in (a.key for a in grid if a.key != GAIN_AXIS):
        if key in (d.key for d in draws):
            top.fail(f"random.{key}", "is a grid key too")
    if draws_at is DrawAt.EVERY_GRID_CASE and not grid:
        top.fail("random.at", "every_grid_case needs a grid")
    return StudySpec(source, duration, observers, gains, grid, draws, samples, seed, draws_at)


def check_key(s: Section, where: str, key: object) -> str:
    """A varied key must be a dotted configuration path the study may change."""
    if not isinstance(key, str) or not key or any(not part.isidentifier() for part in key.split(".")):
        s.fail(where, f"expected a configuration key such as 'loop.rate', got {key!r}")
    if key in RESERVED:
        s.fail(where, f"cannot be varied: {RESERVED[key]}")
    section = key.split(".")[0]
    if section in RESERVED_SECTIONS:
        s.fail(where, f"cannot be varied: {RESERVED_SECTIONS[section]}")
    return key


def _observers(top: Section) -> tuple[ObserverKind, ...]:
    value = top.raw("observers")
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        top.fail("observers", f"expected a list of observer names, got {value!r}")
    for v in value:
        if v not in OBSERVER_NAMES:
            top.fail("observers", f"unknown observer {v!r} (one of: {', '.join(OBSERVER_NAMES)})")
    if len(set(value)) != len(value):
        top.fail("observers", "lists an observer twice")
    return tuple(ObserverKind(v) for v in value)


def _gains(s: Section) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    out = []
    for name in s.data:
        if not isinstance(name, str) or not name.isidentifier():
            s.fail(s.path, f"expected gain names such as 'table2', got {name!r}")
        value = s.raw(name)
        if not isinstance(value, list) or len(value) != 4:
            s.fail(s.key(name), f"expected 4 entries [1/s, 1/s^2, 1/s, 1/s^2], got {value!r}")
        out.append((name, tuple(value)))
    if not out:
        s.fail(s.path, "empty: name at least one gain")
    s.done()
    return tuple(out)


def _grid(s: Section, gains: tuple[tuple[str, tuple[Any, ...]], ...]) -> tuple[Axis, ...]:
    axes = []
    for key in s.data:
        check_key(s, s.key(str(key)), key)
        if key == GAIN_AXIS:
            s.fail(s.key(key), "is the axis of `gains:` (name the gains there)")
        values = s.raw(key)
        if not isinstance(values, list) or not values:
            s.fail(s.key(key), f"expected a non-empty list of values, got {values!r}")
        if any(v is None for v in values):
            s.fail(s.key(key), f"an empty value in {values!r}")
        axes.append(Axis(key, tuple(values)))
    if not axes and not gains:
        s.fail(s.path, "empty: give at least one key with its values")
    s.done()
    if gains:
        axes.append(Axis(GAIN_AXIS, tuple(n for n, _ in gains)))
    return tuple(axes)


def _draw(r: Section, key: object) -> Draw:
    where = r.key(str(key))
    check_key(r, where, key)
    assert isinstance(key, str)
    d = r.section(key)
    kinds = [k for k in DrawKind if d.has(k.name.lower())]
    if len(kinds) != 1:
        d.fail(where, f"expected {{scale: [low, high]}} or {{uniform: [low, high]}}, got {d.data!r}")
    kind = kinds[0]
    name = kind.name.lower()
    bounds = d.raw(name)
    if not isinstance(bounds, list) or len(bounds) != 2:
        d.fail(d.key(name), f"expected [low, high], got {bounds!r}")
    low, high = bounds
    if kind is DrawKind.SCALE:
        for b in bounds:
            if isinstance(b, bool) or not isinstance(b, int | float) or not math.isfinite(b) or b <= 0:
                d.fail(d.key(name), f"factors must be positive numbers, got {bounds!r}")
        if low > high:
            d.fail(d.key(name), f"low {low} exceeds high {high}")
    d.done()
    return Draw(key, kind, low, high)
