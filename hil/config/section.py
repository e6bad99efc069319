"""Reading one mapping of the YAML document: typed, unit-checked values and one-line errors naming the key.

Physical values are written ``"<number> <unit>"`` (see ``drivers.units``); they are converted here and nowhere else.
"""

from __future__ import annotations

import difflib
import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NoReturn

from drivers.units import TWO_PI, parse_quantity
from observer.errors import ConfigError


class ValueKind(enum.Enum):
    """What a key holds, as the configuration reference names it."""

    QUANTITY = "quantity"
    QUANTITIES = "list of quantities"
    NUMBER = "number"
    INTEGER = "integer"
    STRING = "string"
    CHOICE = "choice"
    MAPPING = "mapping"
    VALUE = "value"  # read raw: the loader checks it itself (a list of names, a split spec, …)


@dataclass(frozen=True)
class KeyRead:
    """One key as the loader read it: the configuration reference is made of these (:mod:`hil.config.reference`).

    ``dim`` is the unit's dimension (``drivers.units``), ``default`` the text a missing key takes (None: the key
    is required), ``bounds`` the check the reader applied ("> 0", "[1, 127]", "one of: …")."""

    key: str
    kind: ValueKind
    dim: str | None = None
    default: object = None
    bounds: str = ""


class Section:
    """Reads one mapping; remembers which keys were used so unknown ones can be reported.

    ``trace``, when given, collects a :class:`KeyRead` for every key read (shared with the sections below)."""

    def __init__(self, src: str, path: str, data: object, trace: dict[str, KeyRead] | None = None) -> None:
        self.src = src
        self.path = path
        self.trace = trace
        if not isinstance(data, Mapping):
            self.fail(path or "<top>", f"expected a mapping, got {type(data).__name__}")
        self.data: Mapping[Any, Any] = data
        self.used: set[str] = set()

    def _note(self, name: str, kind: ValueKind, dim: str | None = None, default: object = None,
              bounds: str = "") -> None:
        if self.trace is not None:
            key = self.key(name)
            if key not in self.trace or self.trace[key].kind is ValueKind.VALUE:
                self.trace[key] = KeyRead(key, kind, dim, default, bounds)

    def fail(self, key: str, why: str) -> NoReturn:
        # One line always: a key or value from the file may itself contain newlines.
        raise ConfigError(f"{self.src}: {key}: {why}".replace("\n", "\\n"))

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: object = ...) -> Any:
        self.used.add(name)
        if self.trace is not None and self.key(name) not in self.trace:
            self._note(name, ValueKind.VALUE, default=None if default is ... else default)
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
        self._note(name, ValueKind.QUANTITY, dim, default, "> 0" if positive else ">= 0" if nonneg else "")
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
        self._note(name, ValueKind.NUMBER, default=default)
        value = self.raw(name, ... if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(self.key(name), f"expected a number, got {value!r}")
        return float(value)

    def integer(self, name: str, default: int | None = None, lo: int | None = None, hi: int | None = None) -> int:
        bounds = (f"[{lo}, {hi}]" if lo is not None and hi is not None else f">= {lo}" if lo is not None
                  else f"<= {hi}" if hi is not None else "")
        self._note(name, ValueKind.INTEGER, default=default, bounds=bounds)
        value = self.raw(name, ... if default is None else default)
        if isinstance(value, str):
            try:
                si, dim = parse_quantity(value)
            except ValueError as exc:
                self.fail(self.key(name), str(exc))
            if dim == "resolution":  # counts/rad in SI; a resolution is a whole number of counts per revolution
                si = round(si * TWO_PI, 6)
            if dim not in ("counts", "cycles", "resolution", "dimensionless") or si != int(si):
                self.fail(self.key(name), f"expected a whole number of counts/cycles, got {value!r}")
            value = int(si)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(self.key(name), f"expected an integer, got {value!r}")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            self.fail(self.key(name), f"must be in [{lo}, {hi}], got {value}")
        return value

    def string(self, name: str, default: str | None = None) -> str:
        self._note(name, ValueKind.STRING, default=default)
        value = self.raw(name, ... if default is None else default)
        if not isinstance(value, str):
            self.fail(self.key(name), f"expected a string, got {value!r}")
        return value

    def choice(self, name: str, enum_type: type[enum.IntEnum], default: str | None = None) -> Any:
        self._note(name, ValueKind.CHOICE, default=default,
                   bounds="one of: " + ", ".join(m.name.lower() for m in enum_type))
        value = self.string(name, default)
        try:
            return enum_type[value.upper()]
        except KeyError:
            options = ", ".join(m.name.lower() for m in enum_type)
            self.fail(self.key(name), f"unknown value {value!r} (one of: {options})")

    def quantities(self, name: str, dim: str) -> tuple[float, ...]:
        self._note(name, ValueKind.QUANTITIES, dim)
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

    def section(self, name: str, default: object = ...) -> Section:
        self._note(name, ValueKind.MAPPING, default=None if default is ... else default)
        return Section(self.src, self.key(name), self.raw(name, default), self.trace)

    def done(self) -> None:
        for k in self.data:
            if k not in self.used:
                hint = difflib.get_close_matches(str(k), sorted(self.used), n=1)
                extra = f" (did you mean {hint[0]!r}?)" if hint else ""
                name = k if isinstance(k, str) and k.isidentifier() else repr(k)
                self.fail(self.key(name), f"unknown key{extra}")
