"""The cases of a study: the grid's full factorial and the Monte Carlo samples, each as the two configurations of
one lockstep run — what the observers are told (``observed``) and what the emulator is (``emulated``).

A case sets configuration keys in the configuration's YAML document and has the one configuration loader read it,
so a key or a value is accepted exactly when ``hil run`` would accept it in the file. Keys under ``plant.`` change
the emulated plant only: the observers keep the configured model, which is what a model mismatch is. Every other
key changes the whole case. ``loop.rate`` is applied as ``hil run --rate`` does (the TPDO window follows it).

Monte Carlo: each drawn key has its own random stream, seeded by the spec's seed and the key's name, so adding a
key or more samples leaves the draws of the others as they were. A drawn value is written back in SI units.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import itertools
import math
import warnings
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.budget import BusLoadWarning, check_budget
from drivers.units import TWO_PI, format_si, parse_quantity
from hil.analysis.scoring import SETTLE
from hil.config import Config, EmulatorMode, emulated_plant, parse_config, with_overrides
from hil.study.spec import GAIN_AXIS, Draw, DrawAt, DrawKind, StudySpec
from observer.errors import ConfigError

Value = float | str  # a varied key's value in the results: SI number, or the choice / gain name as written


class CaseKind(enum.IntEnum):
    GRID = 0
    MONTE_CARLO = 1


@dataclass(frozen=True, slots=True)
class Case:
    """One case: its name, kind, the values set (as written into the YAML) and their SI values (the results)."""

    name: str
    kind: CaseKind
    settings: tuple[tuple[str, Any], ...]
    values: tuple[tuple[str, Value], ...]
    observed: Config
    emulated: Config


def get_path(doc: Mapping[str, Any], key: str) -> Any:
    """The value at a dotted key of a YAML document, or None where the document does not give it."""
    node: Any = doc
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def set_path(doc: dict[str, Any], key: str, value: Any) -> None:
    """Set a dotted key in a YAML document, creating missing mappings (the loader then judges the key)."""
    parts = key.split(".")
    node = doc
    for i, part in enumerate(parts[:-1]):
        nxt = node.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{'.'.join(parts[:i + 1])}: is a value in the configuration, not a section "
                              f"(so {key} does not exist)")
        node = nxt
    node[parts[-1]] = value


def si_value(value: Any) -> Value:
    """The results' value of a setting: a quantity in SI (a resolution in counts per revolution, the whole number
    the loader makes of it), a number as is, anything else as written."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            si, dim = parse_quantity(value)
        except ValueError:
            return value
        return round(si * TWO_PI, 6) if dim == "resolution" else si
    return str(value)


class Builder:
    """Builds a case's configurations from the base document; every error names the spec key and the value."""

    def __init__(self, doc: Mapping[str, Any], config_source: str, spec: StudySpec) -> None:
        if not isinstance(doc, dict):
            raise ConfigError(f"{config_source}: expected a mapping at the top")
        self.doc = doc
        self.config_source = config_source
        self.spec = spec
        self.base = parse_config(copy.deepcopy(doc), config_source)
        self.gains = dict(spec.gains)

    def build(self, name: str, kind: CaseKind, settings: tuple[tuple[str, Any], ...], where: str) -> Case:
        observed_doc = copy.deepcopy(self.doc)
        emulated_doc = observed_doc  # a second document only when a plant key differs
        rate: float | None = None
        src = f"{self.spec.source}: {where} (on {self.config_source})"
        try:
            for key, value in settings:
                if key == GAIN_AXIS:
                    set_path(observed_doc, "observer.gain", list(self.gains[value]))
                elif key == "loop.rate":
                    rate = _quantity(value, "frequency", "loop.rate")
                elif key.startswith("plant."):
                    if emulated_doc is observed_doc:
                        emulated_doc = copy.deepcopy(observed_doc)
                    set_path(emulated_doc, key, value)
                    if key[len("plant."):] in ((emulated_doc.get("emulator") or {}).get("plant") or {}):
                        set_path(emulated_doc, f"emulator.{key}", value)  # the study's value, not emulator.plant's
                else:
                    set_path(observed_doc, key, value)
                    if emulated_doc is not observed_doc:
                        set_path(emulated_doc, key, value)
            observed = parse_config(observed_doc, src)
            # the emulated rig: plant: with emulator.plant over it (hil.config.emulated_plant), the study's keys on top
            plant = emulated_plant(parse_config(emulated_doc, src) if emulated_doc is not observed_doc else observed)
            observed = with_overrides(observed, rate=rate, duration=self.spec.duration, mode=EmulatorMode.LOCKSTEP)
            if self.spec.observers is not None:
                observed = dataclasses.replace(
                    observed, observer=dataclasses.replace(observed.observer, run=self.spec.observers))
            with warnings.catch_warnings():  # a heavy bus load is no concern of an in-process case ...
                warnings.simplefilter("ignore", BusLoadWarning)
                check_budget(observed.loop.rate, observed.bus.bitrate)  # ... but hil run refuses an impossible one
        except ConfigError as exc:
            msg = str(exc)
            raise ConfigError(msg if msg.startswith(self.spec.source) else f"{src}: {msg}") from None
        values = tuple((k, v if k == GAIN_AXIS else si_value(v)) for k, v in settings)
        return Case(name, kind, settings, values, observed,
                    dataclasses.replace(observed, plant=plant, emulator=dataclasses.replace(observed.emulator, plant=())))

    def check_unit(self, key: str, value: Any, where: str) -> None:
        """A value for a key the configuration writes with a unit must have a unit of the same dimension."""
        base = get_path(self.doc, key)
        try:
            _, dim = parse_quantity(base)
        except ValueError:
            return  # not a quantity in the configuration (or not given there): the loader judges the value
        try:
            _, got = parse_quantity(value)
        except ValueError as exc:
            raise ConfigError(f"{self.spec.source}: {where}: {value!r} needs its unit, as the configuration's "
                              f"{base!r} ({exc})") from None
        if got != dim:
            raise ConfigError(f"{self.spec.source}: {where}: unit of {value!r} is a {got}, the configuration's "
                              f"{base!r} is a {dim}")


def build_cases(doc: Mapping[str, Any], config_source: str, spec: StudySpec) -> list[Case]:
    """Every case of the study, checked: each grid value and draw bound alone first (so an error names it), then
    every case as it will run. Raises one :class:`ConfigError`."""
    b = Builder(doc, config_source, spec)
    if spec.duration is None and not b.base.loop.duration > SETTLE:
        raise ConfigError(f"{spec.source}: duration: the configuration's loop.duration {b.base.loop.duration:g} s "
                          f"does not exceed the {SETTLE:g} s after which errors count; give a longer `duration:`")
    for axis in spec.grid:
        for i, v in enumerate(axis.values):
            where = f"grid.{axis.key}[{i}]"
            if axis.key != GAIN_AXIS:
                b.check_unit(axis.key, v, where)
            b.build("check", CaseKind.GRID, ((axis.key, v),), f"{where} = {v!r}")
    for d in spec.draws:
        for bound, v in (("low", d.low), ("high", d.high)):
            setting = _draw_setting(b, d, v)
            b.build("check", CaseKind.MONTE_CARLO, ((d.key, setting),), f"random.{d.key} ({bound}: {setting!r})")
    draw_values = {d.key: _draws(b, d) for d in spec.draws}
    cases = []
    grid = list(itertools.product(*(a.values for a in spec.grid)))
    for i, combo in enumerate(grid if spec.grid else []):
        settings = tuple(zip((a.key for a in spec.grid), combo, strict=True))
        where = "grid " + ", ".join(f"{k}={v}" for k, v in settings)
        cases.append(b.build(f"grid-{i + 1:0{_width(len(grid))}d}", CaseKind.GRID, settings, where))
    at_grid = spec.draws_at is DrawAt.EVERY_GRID_CASE
    for j in range(spec.samples):
        drawn = tuple((d.key, draw_values[d.key][j]) for d in spec.draws)
        name = f"mc-{j + 1:0{_width(spec.samples)}d}"
        if not at_grid:
            cases.append(b.build(name, CaseKind.MONTE_CARLO, drawn, f"random sample {j + 1}"))
            continue
        for i, combo in enumerate(grid):
            settings = tuple(zip((a.key for a in spec.grid), combo, strict=True)) + drawn
            cases.append(b.build(f"{name}-g{i + 1:0{_width(len(grid))}d}", CaseKind.MONTE_CARLO, settings,
                                 f"random sample {j + 1} at grid case {i + 1}"))
    return cases


def _width(n: int) -> int:
    return max(4, len(str(n)))


def _quantity(value: Any, dim: str, key: str) -> float:
    try:
        si, got = parse_quantity(value)
    except ValueError as exc:
        raise ConfigError(f"{key}: {exc}") from None
    if got != dim:
        raise ConfigError(f"{key}: unit of {value!r} is a {got}, expected a {dim}")
    if not si > 0:
        raise ConfigError(f"{key}: must be > 0, got {value!r}")
    return si


def _draws(b: Builder, d: Draw) -> list[Any]:
    """The spec's ``samples`` settings of one key: uniform in [low, high] (SCALE: a factor on the configured value)."""
    stream = np.random.SeedSequence(b.spec.seed, spawn_key=(zlib.crc32(d.key.encode()),))
    u = np.random.default_rng(stream).random(b.spec.samples)
    if d.kind is DrawKind.SCALE:
        base = get_path(b.doc, d.key)
        if base is None:
            raise ConfigError(f"{b.spec.source}: random.{d.key}: scale needs a value in the configuration "
                              f"({b.config_source} does not give {d.key})")
        return [_draw_setting(b, d, float(d.low) + (float(d.high) - float(d.low)) * float(x)) for x in u]
    lo, hi = _si_bound(b, d, d.low), _si_bound(b, d, d.high)
    if lo[1] != hi[1]:
        raise ConfigError(f"{b.spec.source}: random.{d.key}.uniform: {d.low!r} and {d.high!r} differ in dimension")
    if lo[0] > hi[0]:
        raise ConfigError(f"{b.spec.source}: random.{d.key}: low {d.low!r} exceeds high {d.high!r}")
    return [_write(lo[0] + (hi[0] - lo[0]) * float(x), lo[1]) for x in u]


def _draw_setting(b: Builder, d: Draw, x: Any) -> Any:
    """The value written for a draw ``x``: SCALE — x times the configured value; UNIFORM — x itself (a bound)."""
    if d.kind is DrawKind.UNIFORM:
        b.check_unit(d.key, x, f"random.{d.key}.uniform")
        return x
    base = get_path(b.doc, d.key)
    if isinstance(base, bool) or base is None:
        raise ConfigError(f"{b.spec.source}: random.{d.key}: scale needs a number or a value with a unit in the "
                          f"configuration, got {base!r}")
    if isinstance(base, int | float):
        return float(base) * float(x)
    try:
        si, dim = parse_quantity(base)
    except ValueError:
        raise ConfigError(f"{b.spec.source}: random.{d.key}: scale needs a number or a value with a unit in the "
                          f"configuration, got {base!r}") from None
    return format_si(si * float(x), dim)


def _si_bound(b: Builder, d: Draw, v: Any) -> tuple[float, str | None]:
    """A UNIFORM bound in SI and its dimension (None: a plain number)."""
    if isinstance(v, bool) or not isinstance(v, int | float | str):
        raise ConfigError(f"{b.spec.source}: random.{d.key}.uniform: expected numbers or values with units, got {v!r}")
    if isinstance(v, str):
        b.check_unit(d.key, v, f"random.{d.key}.uniform")
        try:
            si, dim = parse_quantity(v)
        except ValueError as exc:
            raise ConfigError(f"{b.spec.source}: random.{d.key}.uniform: {exc}") from None
        return si, dim
    if not math.isfinite(v):
        raise ConfigError(f"{b.spec.source}: random.{d.key}.uniform: {v!r} is not finite")
    b.check_unit(d.key, v, f"random.{d.key}.uniform")
    return float(v), None


def _write(si: float, dim: str | None) -> Any:
    return si if dim is None else format_si(si, dim)
