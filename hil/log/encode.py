"""The JSON of the run log's per-cycle messages, byte for byte what ``json.dumps(doc, separators=(",", ":"))``
writes, at a fraction of its cost (the writer process encodes six of them a cycle; bench/breakdown.py).

``json.dumps`` writes a float as ``float.__repr__`` and an int as ``int.__repr__``; so does ``%r``. The templates
below are built once per log from its field names. A value that is not finite (NaN, ±inf: not JSON) is written as
``null``: the template's ``nan``, ``inf`` and ``-inf`` after a key's colon are replaced (no key holds a colon, so
no key is touched). A lockstep run in process has a NaN in every /hil/cycle message (``sync_wire``: no echo); a
second ``json.dumps`` for those took a fifth of the writer process's time.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from typing import Any

_SEPARATORS = (",", ":")
_NON_FINITE = re.compile(r"(?<=:)(?:nan|-?inf)(?=[,}])")  # a value of a template written with %r


def dumps(doc: dict[str, Any]) -> bytes:
    """Compact JSON; NaN/±inf (not JSON) become null."""
    s = json.dumps(doc, separators=_SEPARATORS)
    if "NaN" in s or "Infinity" in s:
        s = json.dumps({k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in doc.items()},
                       separators=_SEPARATORS)
    return s.encode()


def finite_text(text: str) -> bool:
    """No NaN or ±inf written by %r ("nan", "inf"); a key that holds those letters only sends a message down the
    slow path, never a wrong one out."""
    return "nan" not in text and "inf" not in text


def frame_doc(t: float, t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool, ext: bool,
              err: bool) -> dict[str, Any]:
    """A ``/can/frames`` message as a document (``hil.CanFrame``)."""
    return {"t": t, "t_ns": t_ns, "bus_timestamp": ts, "id": can_id, "dlc": dlc, "data": list(data), "is_rx": rx,
            "is_extended": ext, "is_error": err}


def frame_json(t: float, t_ns: int, ts: float, can_id: int, dlc: int, data: bytes, rx: bool, ext: bool,
               err: bool) -> bytes:
    """``dumps(frame_doc(...))``, the fast way."""
    s = (f'{{"t":{t!r},"t_ns":{t_ns!r},"bus_timestamp":{ts!r},"id":{can_id!r},"dlc":{dlc!r},'
         f'"data":[{",".join(map(str, data))}],"is_rx":{"true" if rx else "false"},'
         f'"is_extended":{"true" if ext else "false"},"is_error":{"true" if err else "false"}}}')
    return s.encode() if finite_text(s) else dumps(frame_doc(t, t_ns, ts, can_id, dlc, data, rx, ext, err))


class ObjectJson:
    """A JSON object of fixed keys, in order: ``encode(values)`` is ``dumps(dict(zip(keys, values)))``."""

    def __init__(self, keys: Sequence[str]) -> None:
        self.keys = tuple(keys)
        for k in self.keys:  # the template writes keys as they are: JSON needs nothing escaped in them
            if json.dumps(k) != f'"{k}"':
                raise ValueError(f"key {k!r} needs escaping in JSON")
            if ":" in k:  # so that only a value follows a colon (the non-finite values' replacement)
                raise ValueError(f"key {k!r} holds a colon")
        self._template = "{" + ",".join(f'"{k}":%r' for k in self.keys) + "}"

    def encode(self, values: Sequence[Any]) -> bytes:
        s = self._template % tuple(values)
        return s.encode() if finite_text(s) else _NON_FINITE.sub("null", s).encode()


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

    def encode(self, t_ns: int, values: Sequence[Any]) -> bytes:
        """``dumps({"t_ns": t_ns, **fields, **errs})``, the fast way."""
        return self._object.encode((t_ns, *values, *[values[i] - values[j] for i, j in self._errs]))
