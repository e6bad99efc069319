"""The JSON of the run log's per-cycle messages, byte for byte what ``json.dumps(doc, separators=(",", ":"))``
writes, at a fraction of its cost (the writer process encodes six of them a cycle; bench/breakdown.py).

``json.dumps`` writes a float as ``float.__repr__`` and an int as ``int.__repr__``. A value that is not finite (NaN,
±inf: not JSON) is written as ``null``. Writing the numbers was most of the writer process's time: ``float.__repr__``
takes ≈ 0.8 µs on this project's 2-core VM, and a /hil/cycle message has 35 of them. :func:`number_array` writes them
with orjson (one C call for the whole message) and brings orjson's notation to Python's where the two differ:

- both write the shortest digits that read back as the same double; only the notation differs;
- an exponent: Python writes at least two digits (``1e-07``), orjson as few as it needs (``1e-7``);
- [1e-5, 1e-4): Python writes an exponent (``1.5e-05``), orjson fixed notation (``0.000015``): such a number is
  written again by ``float.__repr__`` (read back exactly, as orjson's digits round-trip).

Whether that gives Python's text is checked once at import on numbers at every boundary of both notations
(:data:`FAST`); if not (another orjson), every message is written by :func:`dumps` itself.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from typing import Any

import orjson

_SEPARATORS = (",", ":")
_EXPONENT_END = frozenset(b",]")  # what follows a one-digit exponent in orjson's array
_SMALL_FIXED = re.compile(rb"[\[,]-?0\.0000\d+")  # [1e-5, 1e-4) in orjson's fixed notation, with the byte before it


def _python_small(m: re.Match[bytes]) -> bytes:
    text = m.group()
    return text[:1] + repr(float(text[1:])).encode()


def _number_array(values: Sequence[Any]) -> bytes | None:
    try:
        s = orjson.dumps(values)
    except (orjson.JSONEncodeError, TypeError):  # e.g. an int beyond 64 bits
        return None
    # (find, not ``in``: bytes.__contains__ first tries its argument as an int and formats a TypeError)
    if s.find(b"e-") >= 0:
        head, *tails = s.split(b"e-")
        s = b"e-".join([head, *[b"0" + t if t[1] in _EXPONENT_END else t for t in tails]])
    if s.find(b"0.0000") >= 0:
        s = _SMALL_FIXED.sub(_python_small, s)
    return s


def _agrees() -> bool:
    """:func:`_number_array` writes Python's text on both sides of each boundary of either notation."""
    probes = [0.0, -0.0, 0.1, 1.0, 1e-4, 9.999999999999999e-05, 1.5e-05, 1e-05, 9.99e-06, 1e-07, 1e-10, 1e-100,
              5e-324, 2.2250738585072014e-308, 9999999999999998.0, 1e16, 1.2345678901234568e17, 1e22,
              1.7976931348623157e308, 123456.789, 2**63 - 1, -(2**63), 7]
    probes += [-p for p in probes]
    expected = "[" + ",".join(map(repr, probes)) + "]"
    return _number_array(probes) == expected.encode() and _number_array([math.nan, math.inf]) == b"[null,null]"


FAST = _agrees()


def number_array(values: Sequence[Any]) -> bytes | None:
    """``[v0,v1,…]``: each int or float (or list of them) as ``json.dumps`` writes it, a non-finite float as
    ``null``, in one C call (see the module docstring); None where this cannot be done (an int beyond 64 bits,
    another orjson)."""
    return _number_array(values) if FAST else None


def dumps(doc: dict[str, Any]) -> bytes:
    """Compact JSON; NaN/±inf (not JSON) become null."""
    s = json.dumps(doc, separators=_SEPARATORS)
    if "NaN" in s or "Infinity" in s:
        s = json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in doc.items()},
                       separators=_SEPARATORS)
    return s.encode()


def frame_doc(t: float, t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool, ext: bool,
              err: bool) -> dict[str, Any]:
    """A ``/can/frames`` message as a document (``hil.CanFrame``)."""
    return {"t": t, "t_ns": t_ns, "bus_timestamp": ts, "id": can_id, "dlc": dlc, "data": list(data), "is_rx": rx,
            "is_extended": ext, "is_error": err}


_FRAME = (b'{"t":%s,"t_ns":%d,"bus_timestamp":%s,"id":%d,"dlc":%d,"data":%s,"is_rx":%s,"is_extended":%s,'
          b'"is_error":%s}')
_BOOL = (b"false", b"true")


def frame_json(t: float, t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool, ext: bool,
               err: bool) -> bytes:
    """``dumps(frame_doc(...))``, the fast way."""
    numbers = number_array((t, ts, list(data)))
    if numbers is not None:
        t_text, ts_text, data_text = numbers[1:-1].split(b",", 2)
        return _FRAME % (t_text, t_ns, ts_text, can_id, dlc, data_text, _BOOL[bool(rx)], _BOOL[bool(ext)],
                         _BOOL[bool(err)])
    return dumps(frame_doc(t, t_ns, ts, can_id, dlc, data, rx, ext, err))


class ObjectJson:
    """A JSON object of fixed keys, in order: ``encode(values)`` is ``dumps(dict(zip(keys, values)))`` for values
    that are ints and floats."""

    def __init__(self, keys: Sequence[str]) -> None:
        self.keys = tuple(keys)
        for k in self.keys:  # plain names: the template writes them as they are, nothing escaped
            if json.dumps(k) != f'"{k}"':
                raise ValueError(f"key {k!r} needs escaping in JSON")
            if ":" in k:
                raise ValueError(f"key {k!r} holds a colon")
            if "%" in k:  # the template's placeholders
                raise ValueError(f"key {k!r} holds a %")
        self._numbers = ("{" + ",".join(f'"{k}":%s' for k in self.keys) + "}").encode()  # number_array's texts

    def encode(self, values: Sequence[float | int]) -> bytes:
        numbers = number_array(values)
        if numbers is not None and len(self.keys) > 0:
            return self._numbers % tuple(numbers[1:-1].split(b","))
        return dumps(dict(zip(self.keys, values, strict=True)))


class CycleJson:
    """``/hil/cycle`` messages of one log: ``{"t_ns": …, <field>: …, <observer>_err: …}`` in that order.

    Parameters
    ----------
    fields : sequence of str
        The record's fields, in order.
    errs : sequence of (str, int, int)
        Each added key with the indices of the two values it is the difference of (estimate − load encoder).
    """

    def __init__(self, fields: Sequence[str], errs: Sequence[tuple[str, int, int]]) -> None:
        self._object = ObjectJson(("t_ns", *fields, *(name for name, _, _ in errs)))
        self.keys = self._object.keys
        self._errs = tuple((i, j) for _, i, j in errs)

    def encode(self, t_ns: int, values: Sequence[float | int]) -> bytes:
        """``dumps({"t_ns": t_ns, **fields, **errs})``, the fast way."""
        return self._object.encode((t_ns, *values, *[values[i] - values[j] for i, j in self._errs]))
